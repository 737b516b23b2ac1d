"""The SUMO network built from a scenario (mixflow.plants.sumo.network), read back with sumolib."""

from __future__ import annotations

import copy
import json
import random
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mixflow.model.topology import kept_routes
from mixflow.plants.sumo import layout as sl
from mixflow.plants.sumo import network as sn
from mixflow.scenario import ScenarioError, load_scenario, parse_scenario

from .conftest import sumo_or_skip

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = {name: ROOT / "scenarios" / f"{name}.toml" for name in ("paper", "corridor3")}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """name -> (scenario, layout, sumolib net, net file): the packaged scenarios and a tree of regions."""
    sumo_or_skip()
    import sumolib

    out = {}
    cases = {name: load_scenario(path) for name, path in SCENARIOS.items()} | {"tree": _tree_scenario()}
    for name, sc in cases.items():
        net_file = sn.build_network(sc, tmp_path_factory.mktemp(name))
        out[name] = (sc, sn.layout(sc), sumolib.net.readNet(str(net_file), withPrograms=True), net_file)
    return out


@pytest.fixture(params=[*SCENARIOS, "tree"])
def case(request, built):
    return built[request.param]


# --------------------------------------------------------------------------- pure (no SUMO)


def test_layout_is_deterministic():
    sc = load_scenario(SCENARIOS["corridor3"])
    assert sn.plain_xml(sn.layout(sc)) == sn.plain_xml(sn.layout(sc))


def test_paper_layout_is_section_iii_c():
    sc = load_scenario(SCENARIOS["paper"])
    lay = sn.layout(sc)
    assert [(rg.grid, rg.spacing_m, rg.column) for rg in lay.regions.values()] == [(5, 500.0, 0), (5, 500.0, 1)]
    sr1, sr2 = lay.regions["SR1"], lay.regions["SR2"]
    assert sr2.x0 - (sr1.x0 + 4 * 500) == 500 and sr1.y0 == sr2.y0  # side by side, one block apart
    assert {cw.lanes for cw in lay.carriageways.values()} == {3}  # 6000 veh/h at 2000 veh/h/lane
    assert {o.lanes for o in lay.onramps.values()} == {2}  # 3000 veh/h
    assert len(lay.gates) == 2 and all(len(g.links) == 5 for g in lay.gates.values())
    assert sorted(lay.meter_tls) == ["SR1:E12", "SR1:E21", "SR2:E12", "SR2:E21"]


def test_nearby_streets_lie_within_the_trip_radius_of_their_region():
    """[plant.sumo] trip_radius_m: each street's candidates are its region's other streets whose middles lie within
    the radius (Manhattan), checked against the grid by hand: on the 500 m grid a street's middle is 250 m from a
    node, so within 600 m lie its near neighbours; below the nearest distance the
    nearest ones; None: no list (any street of the region)."""
    from mixflow.plants.sumo.places import nearby_streets

    lay = sn.layout(load_scenario(SCENARIOS["paper"]))
    streets = {r: list(g.edges) for r, g in lay.regions.items()}
    assert nearby_streets(lay, streets, None) == {}
    ends = {e["id"]: (e["from"], e["to"]) for e in lay.edges}

    def mid(e):
        a, b = (lay.nodes[n] for n in ends[e])
        return ((a["x"] + b["x"]) / 2, (a["y"] + b["y"]) / 2)

    near = nearby_streets(lay, streets, 600.0)
    for es in streets.values():
        for e in es:
            want = {f for f in es if f != e and abs(mid(f)[0] - mid(e)[0]) + abs(mid(f)[1] - mid(e)[1]) <= 600.0}
            assert set(near[e]) == want and want, (e, want)
            assert all(f in es for f in near[e])  # never a street of another region
    tight = nearby_streets(lay, streets, 100.0)  # below any street's distance: the nearest (the opposite way, 0 m)
    e = streets["SR1"][0]
    others = [f for f in streets["SR1"] if f != e]
    dmin = min(abs(mid(f)[0] - mid(e)[0]) + abs(mid(f)[1] - mid(e)[1]) for f in others)
    assert tight[e] and all(abs(mid(f)[0] - mid(e)[0]) + abs(mid(f)[1] - mid(e)[1]) == dmin for f in tight[e])


def _corridor_dict() -> dict:
    return tomllib.loads(SCENARIOS["corridor3"].read_text())


def _with_boundary_boundary(data: dict) -> dict:
    for r in data["regions"]:
        r["trip_lengths_m"]["boundary_boundary"] = 2000
    return data


def test_a_cycle_of_regions_is_refused():
    data = _with_boundary_boundary(_corridor_dict())
    data["boundaries"].append({"regions": ["East", "West"]})
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = parse_scenario(data, source="cycle.toml")
    with pytest.raises(ScenarioError, match=r"boundaries\[1\]: boundary Centre-East closes a cycle"):
        sn.layout(sc, source="cycle.toml")


def _tree_scenario():
    """West with two eastern neighbours (Centre and East): a tree, not a chain."""
    import warnings

    data = _with_boundary_boundary(_corridor_dict())
    data["boundaries"] = [{"regions": ["West", "Centre"]}, {"regions": ["West", "East"]}]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_scenario(data, source="tree.toml")


def test_a_tree_is_placed_in_columns():
    lay = sn.layout(_tree_scenario())
    assert [rg.column for rg in lay.regions.values()] == [0, 1, 1]
    c, e = lay.regions["Centre"], lay.regions["East"]
    assert c.x0 == e.x0 and e.y0 > c.y0 + (c.grid - 1) * c.spacing_m  # stacked in the column
    # West's east side is shared: rows 0, 2, 4 to Centre, rows 1, 3 to East
    assert len(lay.gates[("West", "Centre")].links) == 3 and len(lay.gates[("West", "East")].links) == 2


def test_region_overrides():
    data = _corridor_dict()
    data["plant"] = {"sumo": {"spacing_m": 300, "regions": [{"name": "Centre", "grid": 7, "spacing_m": 400}]}}
    lay = sn.layout(parse_scenario(data))
    assert [(rg.grid, rg.spacing_m) for rg in lay.regions.values()] == [(5, 300), (7, 400), (5, 300)]
    assert len(lay.gates[("West", "Centre")].links) == 5


# --------------------------------------------------------------------------- bad [plant.sumo] values


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "mixflow.cli", *args], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize(
    ("table", "field", "words"),
    [
        ("grid = 1", "plant.sumo.grid", "greater than or equal to 2"),
        ("spacing_m = nan", "plant.sumo.spacing_m", "finite"),
        ('spacing_m = "500 m"', "plant.sumo.spacing_m", "valid number"),
        ("gird = 5", "plant.sumo.gird", "did you mean 'grid'"),
        ("arterial_lanes = 0", "plant.sumo.arterial_lanes", "greater than or equal to 1"),
        ("trip_radius_m = 50", "plant.sumo.trip_radius_m", "greater than or equal to 100"),
        ('signals = "smart"', "plant.sumo.signals", "should match pattern"),
        ('signal_offsets = "green_wave"', "plant.sumo.signal_offsets", "should match pattern"),
        ('regions = [{name = "SR2", grid = 2}]', "plant.sumo.regions[0].grid", "'SR2' (regions[1]) has 4 ramps"),
        ('regions = [{name = "SR3", grid = 6}]', "plant.sumo.regions[0].name", "unknown region 'SR3'"),
        (
            'regions = [{name = "SR1"}, {name = "SR1", grid = 6}]',
            "plant.sumo.regions[1].name",
            "already given",
        ),
        ('regions = [{name = "SR1", spacing = 400}]', "plant.sumo.regions[0].spacing", "did you mean 'spacing_m'"),
    ],
)
def test_bad_plant_sumo_values(tmp_path, table, field, words):
    bad = tmp_path / "bad.toml"
    bad.write_text(SCENARIOS["paper"].read_text() + f"\n[plant.sumo]\n{table}\n")
    r = _cli("check", str(bad))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and f"{field}:" in lines[0] and words in lines[0], r.stderr


def test_sumo_net_command(tmp_path):
    sumo_or_skip()
    r = _cli("sumo-net", str(SCENARIOS["paper"]), "--out", str(tmp_path / "net"))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "net" / "paper.net.xml").exists() and "paper.net.xml" in r.stdout
    manifest = json.loads((tmp_path / "net" / "manifest.json").read_text())  # written last, every file in it
    on_disk = sorted(p.name for p in (tmp_path / "net").iterdir() if p.name != "manifest.json")
    assert sorted(manifest["files"]) == on_disk
    assert "sumo-net" in manifest["command"] and f"wrote {tmp_path / 'net'}/: " in r.stdout


# --------------------------------------------------------------------------- the built network


def test_carriageways(case):
    sc, lay, net, _ = case
    for e in sc.expressways:
        cw = lay.carriageways[e.name]
        lanes = max(1, round(e.mainline.capacity_veh_h / 2000))
        ramp_lanes = max(1, int(e.ramps.capacity_veh_h / 2000 + 0.5))
        merging = {rp.cell for rp in e.on_ramps}
        assert len(cw.edges) == e.cells
        for c, eid in enumerate(cw.edges, 1):
            edge = net.getEdge(eid)
            assert edge.getLength() == pytest.approx(e.cell_length_m, abs=0.01)
            assert edge.getSpeed() == pytest.approx(e.mainline.free_flow_speed_kmh / 3.6, abs=0.01)
            assert edge.getLaneNumber() == lanes + (ramp_lanes if c in merging else 0)
            if c > 1:  # grade separated: its nodes belong to this carriageway alone
                prev = net.getEdge(cw.edges[c - 2])
                assert prev.getToNode() is edge.getFromNode()
            for node in (edge.getFromNode(), edge.getToNode()):
                assert node.getType() != "traffic_light"
                assert not any(lay.edge_kind[x.getID()][0] in ("region", "boundary_in", "boundary_out")
                               for x in node.getIncoming() + node.getOutgoing())  # fmt: skip


def _region_of_node(lay, node) -> set[str]:
    return {
        lay.edge_kind[e.getID()][1]
        for e in node.getIncoming() + node.getOutgoing()
        if lay.edge_kind[e.getID()][0] == "region"
    }


def test_ramps_attach_to_their_regions_at_their_cells(case):
    sc, lay, net, _ = case
    for e in sc.expressways:
        cw = lay.carriageways[e.name]
        for rp in e.on_ramps:
            o = lay.onramps[(rp.region, e.name)]
            q, m = net.getEdge(o.queue_edge), net.getEdge(o.metered_edge)
            assert _region_of_node(lay, q.getFromNode()) == {rp.region}
            assert q.getFromNode().getType() == "priority"
            assert m.getToNode() is net.getEdge(cw.edges[rp.cell - 1]).getFromNode()  # merges into its cell
            assert q.getLength() + m.getLength() == pytest.approx(e.ramps.length_m, abs=0.01)
            assert q.getSpeed() == pytest.approx(e.ramps.free_flow_speed_kmh / 3.6, abs=0.01)
            assert m.getFromNode().getType() == "traffic_light"
            assert {c.getTo().getID() for cs in m.getOutgoing().values() for c in cs} == {cw.edges[rp.cell - 1]}
            meter = net.getTLS(o.meter_tls)
            assert {(c[0].getEdge().getID(), c[1].getEdge().getID()) for c in meter.getConnections()} == {
                (o.queue_edge, o.metered_edge)
            }
        for rp in e.off_ramps:
            f = lay.offramps[(e.name, rp.region)]
            edge = net.getEdge(f.edge)
            assert edge.getFromNode() is net.getEdge(cw.edges[rp.cell - 1]).getToNode()  # leaves from its cell
            assert edge.getLength() == pytest.approx(e.ramps.length_m, abs=0.01)
            land = edge.getToNode()
            assert _region_of_node(lay, land) == {rp.region}
            # the terminal is no signal, and the ramp has the right of way there
            assert land.getType() == "priority" and land.getID() not in {t.getID() for t in net.getTrafficLights()}
            states = [c.getState() for cs in edge.getOutgoing().values() for c in cs]
            assert states and set(states) == {"M"}
            # it diverges from the right lane(s)
            lanes = {c.getFromLane().getIndex() for c in net.getEdge(cw.edges[rp.cell - 1]).getOutgoing()[edge]}
            assert lanes == set(range(f.lanes))


def test_gates_control_only_their_direction(case):
    sc, lay, net, _ = case
    assert len(lay.gates) == 2 * len(sc.boundaries)
    for (a, b), gate in lay.gates.items():
        tls = net.getTLS(gate.tls_id)
        conns = tls.getConnections()  # (in lane, out lane, link index)
        assert sorted(c[2] for c in conns) == list(gate.link_indices)
        for lin, lout, _ in conns:
            e_in, e_out = lin.getEdge(), lout.getEdge()
            assert lay.edge_kind[e_in.getID()] == ("boundary_in", f"{a}:{b}")
            assert lay.edge_kind[e_out.getID()] == ("boundary_out", f"{a}:{b}")
            assert _region_of_node(lay, e_in.getFromNode()) == {a}
            assert _region_of_node(lay, e_out.getToNode()) == {b}
        prog = tls.getPrograms()["0"]
        assert all(len(p.state) == len(gate.link_indices) for p in prog.getPhases())


def _owner_ok(lay, edge_id: str, wp_from) -> bool:
    """Whether an edge strictly between two waypoints belongs to the leg that starts at ``wp_from``."""
    kind, what = lay.edge_kind[edge_id]
    if wp_from.kind == "cell":  # along the carriageway
        return kind == "cell" and what == wp_from.ref
    if wp_from.kind == "onramp":  # the queue stretch, then the metered one
        return kind == "onramp_metered" and what == wp_from.ref
    region = {"region": wp_from.ref, "boundary": wp_from.ref.split(":")[-1], "offramp": wp_from.ref.split(":")[-1]}
    r = region[wp_from.kind]
    return (kind == "region" and what == r) or (kind == "boundary_out" and what.split(":")[1] == r)


def test_every_route_is_routable_through_its_sequence(case):
    sc, lay, net, _ = case
    routes = kept_routes(sc)
    assert routes
    for rt in routes:
        wps = sl.route_waypoints(lay, rt)
        assert wps[0].kind in ("region", "cell") and wps[-1].kind in ("region", "cell")
        for a, b in zip(wps, wps[1:], strict=False):
            path, _cost = net.getShortestPath(net.getEdge(a.edge), net.getEdge(b.edge))
            assert path is not None, f"{rt.label}: no path from {a.edge} to {b.edge}"
            inner = [e.getID() for e in path[1:-1]]
            bad = [x for x in inner if not _owner_ok(lay, x, a)]
            assert not bad, f"{rt.label}: {a.edge} -> {b.edge} leaves its leg through {bad}"
        frm, to, via = sl.route_trip(lay, rt)
        assert frm == wps[0].edge and to == wps[-1].edge and all(v in net._id2edge for v in via)


def test_open_loop_meso_run(built, tmp_path):
    """A few hundred trips along every route, ten minutes of meso: all inserted, none teleported."""
    tools = sumo_or_skip()
    import sumolib

    from mixflow.sumo_tools import run_with_limit

    sc, lay, net, net_file = built["paper"]
    rng = random.Random(7)
    routes = kept_routes(sc)
    trips = ["<routes>"]
    n = 400
    for k in range(n):
        rt = routes[k % len(routes)]
        frm, to, via = sl.route_trip(lay, rt)
        if rt.legs[0].__class__.__name__ == "RegionLeg":  # a random street of the origin region
            frm = rng.choice(lay.regions[rt.origin].edges)
        via_attr = f' via="{" ".join(via)}"' if via else ""
        trips.append(f'    <trip id="v{k}" depart="{k * 600 / n:.1f}" from="{frm}" to="{to}"{via_attr}/>')
    trips.append("</routes>\n")
    (tmp_path / "trips.rou.xml").write_text("\n".join(trips))
    cmd = [
        tools.sumo, "-n", str(net_file), "-r", "trips.rou.xml", "--mesosim", "true", "--meso-junction-control", "true",
        "--begin", "0", "--end", "1800", "--seed", "1", "--no-step-log", "true",
        "--statistic-output", "stats.xml", "--time-to-teleport", "300",
    ]  # fmt: skip
    run_with_limit(cmd, tmp_path, tmp_path / "sumo.log", 120, env=tools.env())
    stats = {el.name: el for el in sumolib.xml.parse(str(tmp_path / "stats.xml"), ["vehicles", "teleports"])}
    veh, tele = stats["vehicles"], stats["teleports"]
    assert int(veh.loaded) == n and int(veh.inserted) == n and int(veh.waiting) == 0
    assert int(tele.total) == 0
    assert int(veh.running) < n // 20, f"{veh.running} of {n} trips still running at the end"
    # the mapping's copy of the network is the one built (same scenario -> same layout)
    assert sn.plain_xml(lay) == sn.plain_xml(sn.layout(copy.deepcopy(sc)))


def test_regions_without_boundaries_are_placed_apart():
    """A part that shares no boundary goes above the others; regions keep their file order."""
    data = _corridor_dict()
    data["boundaries"] = [{"regions": ["West", "East"]}]  # Centre alone, listed between them
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sc = parse_scenario(data)
    lay = sn.layout(sc)
    assert list(lay.regions) == ["West", "Centre", "East"]
    w, c, e = (lay.regions[n] for n in ("West", "Centre", "East"))
    assert (w.column, e.column, c.column) == (0, 1, 0) and w.y0 == e.y0 and c.y0 > w.y0 + 4 * w.spacing_m
    assert len(lay.gates[("West", "East")].links) == 5


def test_a_trip_radius_shortens_the_trips_within_a_region():
    """The paper's network, 10 minutes of NGNC in meso: with ``trip_radius_m = 600`` every trip that starts and
    ends in a region ends within 600 m (Manhattan, street middle to street middle) of its start (the choice is
    tested above), so the measured interior trips are shorter than without it, where they average about 2 km on
    the 2 km x 2 km grid (the trips done within 10 minutes a little less). Not 600 m: a route drives, with no
    U-turns, around a block to reach a street near its start heading the other way (measured 1.44 km against
    1.90 km in 10 minutes, 1.56 km against 2.06 km in 20), and no vehicle is lost either way."""
    sumo_or_skip()
    pytest.importorskip("libsumo")
    from mixflow.experiments.worker import RunRequest, execute
    from mixflow.scenario import scenario_to_dict
    from mixflow.scenario.edit import scale_demand_and_initial

    base = scale_demand_and_initial(scenario_to_dict(load_scenario(SCENARIOS["paper"])), 0.3, 600.0)
    lengths = {}
    for radius in (None, 600.0):
        d = copy.deepcopy(base)
        if radius is not None:
            d.setdefault("plant", {}).setdefault("sumo", {})["trip_radius_m"] = radius
        run = execute(RunRequest(d, "ngnc", plant_kind="sumo", seed=0, measure=True))
        m = run.measurements
        legs = [i for i, k in enumerate(m["leg_key"]) if k == "interior_interior"]
        done = sum(m["leg_completions"][i] for i in legs)
        assert done > 100 and run.result.conservation_error_veh == 0
        lengths[radius] = sum(m["leg_distance_m"][i] for i in legs) / done
    assert 1800.0 < lengths[None] < 2400.0 and lengths[600.0] < 0.85 * lengths[None], lengths


def test_signal_options_change_the_intersections_plans_as_stated(tmp_path):
    """signals, signal_phases and signal_offsets, read back from netconvert's .net.xml: the default is a
    fixed-time plan of opposing approaches together (a left turn yields, 'g') at offset 0 everywhere;
    "actuated" gives every intersection netconvert's actuated plan (phases with minDur and maxDur), "incoming"
    one green phase per approach with nothing yielding, "alternate" half a cycle's offset at every
    intersection (i + j odd) and none at the others; gates and meters stay the all-green static programs the
    actuators set."""
    import xml.etree.ElementTree as ET

    sumo_or_skip()
    from mixflow.scenario import scenario_to_dict

    base = scenario_to_dict(load_scenario(SCENARIOS["paper"]))
    plans = {}
    for key, sumo in (("default", {}), ("all", dict(signals="actuated", signal_phases="incoming",
                                                     signal_offsets="alternate", signal_cycle_s=80.0))):  # fmt: skip
        d = copy.deepcopy(base)
        d.setdefault("plant", {}).setdefault("sumo", {}).update(sumo)
        sc = parse_scenario(d)
        root = ET.parse(sn.build_network(sc, tmp_path / key, name="n")).getroot()
        plans[key] = (sn.layout(sc), {tl.get("id"): tl for tl in root.iter("tlLogic")})
    for key, (lay, tls) in plans.items():
        arterial = [tls[t] for t in lay.arterial_tls if len(tls[t].findall("phase")) > 1]  # (a bend: one phase)
        assert len(arterial) >= 2 * 21
        others = [t for t in tls if t.startswith(("gate/", "meter/"))]
        assert len(others) == 6 and all(tls[t].get("type") == "static" for t in others)
        rg = lay.regions["SR1"]
        for i in range(1, rg.grid - 1):  # the four-way intersections
            for j in range(1, rg.grid - 1):
                greens = [p.get("state") for p in tls[rg.node(i, j)].findall("phase") if "G" in p.get("state")]
                if key == "default":  # two green phases, opposing approaches together: their lefts yield
                    assert len(greens) == 2 and all("g" in st for st in greens), greens
                    continue
                served = [k for st in greens for k, c in enumerate(st) if c == "G"]  # each link in one phase
                assert len(greens) == 4 and len(served) == len(set(served)) == len(greens[0]), greens
        states = [p.get("state") for tl in arterial for p in tl.findall("phase")]
        if key == "default":
            assert {tl.get("type") for tl in arterial} == {"static"} and {tl.get("offset") for tl in arterial} == {"0"}
            continue
        assert {tl.get("type") for tl in arterial} == {"actuated"}
        green = [p for tl in arterial for p in tl.findall("phase") if "G" in p.get("state")]
        assert all(p.get("minDur") and p.get("maxDur") for p in green)
        assert not any("g" in s for s in states)  # each approach alone: nothing yields anywhere
        for i in range(rg.grid):
            for j in range(rg.grid):
                tl = tls[rg.node(i, j)]
                assert float(tl.get("offset")) == (40.0 if (i + j) % 2 else 0.0), rg.node(i, j)
