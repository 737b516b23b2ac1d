"""Importing a real SUMO network (mixflow.city): its expressway chains and ramps, and its streets in connected
regions, on a small hand-made network whose answer is known and on the Braunschweig network (../shared)."""

from __future__ import annotations

import gzip

import numpy as np
import pytest

from .conftest import ROOT, sumo_or_skip

BRUNSWICK = ROOT.parent / "shared" / "data" / "port_brunswick" / "osm.net.xml.gz"

TYPES = """<types>
  <type id="highway.motorway" priority="13" numLanes="2" speed="27.78"/>
  <type id="highway.motorway_link" priority="12" numLanes="1" speed="16.67"/>
  <type id="highway.secondary" priority="9" numLanes="1" speed="13.89"/>
</types>
"""


def _square(prefix: str, x0: float) -> tuple[list[str], list[tuple[str, str, str]]]:
    """Four street nodes in a 1 km square at x0 and its four streets both ways."""
    nodes = [f'<node id="{prefix}{i}" x="{x0 + dx}" y="{dy}"/>'
             for i, (dx, dy) in enumerate([(0, -500), (1000, -500), (0, -1500), (1000, -1500)])]  # fmt: skip
    pairs = [(0, 1), (1, 3), (3, 2), (2, 0)]
    edges = [(f"{prefix}{a}{prefix}{b}", f"{prefix}{a}", f"{prefix}{b}") for a, b in pairs]
    edges += [(f"{prefix}{b}{prefix}{a}", f"{prefix}{b}", f"{prefix}{a}") for a, b in pairs]
    return nodes, edges


def hand_made(folder, *, connector: bool = True, motorway: bool = True, typed: bool = True, ramps: bool = True):
    """Two 1 km street squares W (x 500..1500) and E (x 3000..4000), joined by a street w1 <-> e0; above them a
    4.5 km motorway each way (eastbound m0 -> m3 at y 0, westbound n3 -> n0 at y 30, three 1.5 km edges each);
    ramps: eastbound off at m1 to W, on at m2 from E; westbound off at n2 to E, on at n1 from W."""
    tools = sumo_or_skip()
    from mixflow.sumo_tools import netconvert

    wn, we = _square("w", 500.0)
    en, ee = _square("e", 3000.0)
    nodes = wn + en
    streets = we + ee + ([("w1e0", "w1", "e0"), ("e0w1", "e0", "w1")] if connector else [])
    edges = [f'<edge id="{i}" from="{a}" to="{b}" type="highway.secondary"/>' for i, a, b in streets]
    if motorway:
        nodes += [f'<node id="m{i}" x="{1500 * i}" y="0"/>' for i in range(4)]
        nodes += [f'<node id="n{i}" x="{1500 * i}" y="30"/>' for i in range(4)]
        edges += [f'<edge id="mw{i}{i + 1}" from="m{i}" to="m{i + 1}" type="highway.motorway"/>' for i in range(3)]
        edges += [f'<edge id="mw{i + 1}{i}" from="n{i + 1}" to="n{i}" type="highway.motorway"/>' for i in range(3)]
        links = [("off_eb", "m1", "w1"), ("on_eb", "e0", "m2"), ("off_wb", "n2", "e0"), ("on_wb", "w1", "n1")]
        edges += [f'<edge id="{i}" from="{a}" to="{b}" type="highway.motorway_link"/>' for i, a, b in links if ramps]
    if not typed:  # the same roads, their design given on each edge instead of a type
        design = {"highway.motorway": 'numLanes="2" speed="27.78"', "highway.motorway_link": 'numLanes="1" '
                  'speed="16.67"', "highway.secondary": 'numLanes="1" speed="13.89"'}  # fmt: skip
        edges = [e.replace(f'type="{t}"', d) for e in edges for t, d in design.items() if f'type="{t}"' in e]
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "city.typ.xml").write_text(TYPES)
    return netconvert(
        tools,
        folder,
        "city",
        {
            "nod": "<nodes>\n" + "\n".join(nodes) + "\n</nodes>\n",
            "edg": "<edges>\n" + "\n".join(edges) + "\n</edges>\n",
        },
        options=("-t", "city.typ.xml"),
    )


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    from mixflow.city.network import read_network

    return read_network(hand_made(tmp_path_factory.mktemp("city")))


@pytest.fixture(scope="module")
def brunswick():
    if not BRUNSWICK.exists():
        pytest.skip(f"no {BRUNSWICK.name} here (../shared/data/port_brunswick)")
    pytest.importorskip("sumolib")
    from mixflow.city.network import read_network

    return read_network(BRUNSWICK)


def _ids(net, idx):
    return [net.edges[i] for i in idx]


def test_the_hand_made_network_has_its_expressway_and_ramps(small):
    from mixflow.city.expressway import expressways, find_ramps
    from mixflow.city.network import MOTORWAY, RAMP, STREET

    net = small
    assert net.rule == "highway types"
    kinds = {k: sorted(_ids(net, net.of_kind(k))) for k in (STREET, MOTORWAY, RAMP)}
    assert kinds[MOTORWAY] == sorted(["mw01", "mw12", "mw23", "mw10", "mw21", "mw32"])
    assert kinds[RAMP] == sorted(["off_eb", "on_eb", "off_wb", "on_wb"])
    assert len(kinds[STREET]) == 18
    ex = {net.edges[e.edges[0]]: e for e in expressways(net)}
    assert sorted(ex) == ["mw01", "mw32"]
    eb, wb = ex["mw01"], ex["mw32"]
    assert _ids(net, eb.edges) == ["mw01", "mw12", "mw23"] and _ids(net, wb.edges) == ["mw32", "mw21", "mw10"]
    assert eb.length_m == pytest.approx(4500.0, rel=0.02) and wb.length_m == pytest.approx(4500.0, rel=0.02)
    ramps, inter = find_ramps(net)
    assert inter == []
    # eastbound: off at the end of mw01 (1.5 km) to the streets leaving w1, on at the start of mw23 (3 km) from
    # the streets into e0; westbound: off at the end of mw32 into e0's streets, on at the start of mw10 from w1's
    (off,), (on,) = eb.off_ramps, eb.on_ramps
    assert (net.edges[off[0].motorway_edge], _ids(net, off[0].ramp_edges)) == ("mw01", ["off_eb"])
    assert sorted(_ids(net, off[0].street_edges)) == ["w1e0", "w1w0", "w1w3"]
    assert (net.edges[on[0].motorway_edge], _ids(net, on[0].ramp_edges)) == ("mw23", ["on_eb"])
    assert sorted(_ids(net, on[0].street_edges)) == ["e1e0", "e2e0", "w1e0"]
    assert off[1] == pytest.approx(net.length_m[eb.edges[0]]) and on[1] == pytest.approx(
        net.length_m[list(eb.edges[:2])].sum()
    )
    (woff,), (won,) = wb.off_ramps, wb.on_ramps
    assert _ids(net, woff[0].ramp_edges) == ["off_wb"] and _ids(net, won[0].ramp_edges) == ["on_wb"]
    assert woff[1] < won[1]


def test_without_types_the_motorway_is_found_by_its_design(tmp_path):
    from mixflow.city.expressway import expressways
    from mixflow.city.network import MOTORWAY, RAMP, read_network

    net = read_network(hand_made(tmp_path, typed=False))
    assert net.rule == "speed and lanes"
    assert sorted(_ids(net, net.of_kind(MOTORWAY))) == sorted(["mw01", "mw12", "mw23", "mw10", "mw21", "mw32"])
    assert sorted(_ids(net, net.of_kind(RAMP))) == sorted(["off_eb", "on_eb", "off_wb", "on_wb"])
    assert sorted(net.edges[e.edges[0]] for e in expressways(net)) == ["mw01", "mw32"]


def _check_partition(net, part):
    """Every street edge of the largest connected part in exactly one region, each region connected, and the
    boundaries exactly the cut: an edge of region a is in boundary a -> b iff a car turns from it into b."""
    from mixflow.city.network import STREET
    from mixflow.city.partition import _pieces, _street_links

    streets = net.of_kind(STREET)
    main = np.array([e for e in streets if e not in set(part.left_out)])
    assert np.all(part.region[main] >= 0) and np.all(part.region[list(part.left_out)] < 0)
    assert np.all(part.region[net.kind != STREET] == -1)
    assert sorted(np.unique(part.region[main])) == list(range(part.k))
    assert len(_pieces(main, part.region, _street_links(net, main))) == part.k  # one piece per region
    cut = {}
    for e in main:
        for j in net.succ[e]:
            if part.region[j] >= 0 and part.region[j] != part.region[e]:
                cut.setdefault((int(part.region[e]), int(part.region[j])), set()).add(int(e))
    assert {k: set(v) for k, v in part.boundaries.items()} == cut


def test_the_hand_made_squares_are_the_two_regions(small):
    from mixflow.city.partition import partition_streets

    net = small
    part = partition_streets(net, 2)
    _check_partition(net, part)
    sq = {p: [net.index[e] for e in net.edges if e[0] == p and e[1].isdigit() and e[2] == p] for p in "we"}
    assert len(sq["w"]) == len(sq["e"]) == 8
    assert len(set(part.region[sq["w"]])) == len(set(part.region[sq["e"]])) == 1
    assert part.region[sq["w"][0]] != part.region[sq["e"][0]]
    assert part.left_out == ()


def test_impossible_partitions_are_one_line_errors(tmp_path, small):
    from mixflow.city.network import CityError, read_network
    from mixflow.city.partition import partition_streets

    with pytest.raises(CityError, match=r"--regions 5 is more than the street graph allows: 18 connected .* at most 4"):
        partition_streets(small, 5)
    with pytest.raises(CityError, match="at least 1") as exc:
        partition_streets(small, 0)
    assert "\n" not in str(exc.value)
    apart = read_network(hand_made(tmp_path / "apart", connector=False))  # two squares, nothing between them
    with pytest.raises(CityError, match="disconnected: 50.0% of the street length"):
        partition_streets(apart, 2)


@pytest.mark.parametrize(
    ("text", "says"),
    [
        (None, "no such file"),
        ("not xml at all", "not a readable SUMO network"),
        ("<routes/>", "its root element is <routes>, not <net>"),
        ('<net version="1.20"/>', "no edge a passenger car may use"),
    ],
)
def test_unreadable_networks_are_one_line_errors(tmp_path, text, says):
    pytest.importorskip("sumolib")
    from mixflow.city.network import CityError, read_network

    p = tmp_path / "x.net.xml.gz"
    if text is not None:
        with gzip.open(p, "wt") as f:
            f.write(text)
    with pytest.raises(CityError, match=says) as exc:
        read_network(p)
    assert str(exc.value).startswith(str(p)) and "\n" not in str(exc.value)


def test_brunswick_has_four_directions_with_their_ramps(brunswick):
    from mixflow.city.expressway import expressways, find_ramps

    net = brunswick
    ex = expressways(net)
    assert len(ex) == 4  # the README's 4 direction chains of 4.0-6.9 km
    assert sorted(round(e.length_m / 100) for e in ex) == [40, 41, 68, 69]
    ramps, inter = find_ramps(net)
    assert sum(r.kind == "on" for r in ramps) == 4 and sum(r.kind == "off" for r in ramps) == 4
    assert len(inter) == 4  # the A2 / A391 interchange's links: motorway at both ends, no street
    assert all(len(e.on_ramps) == 1 and len(e.off_ramps) == 1 for e in ex)
    for e in ex:
        for r, pos in (*e.on_ramps, *e.off_ramps):
            assert 0 < pos < e.length_m and r.street_edges and 0 < r.length_m < 1000


@pytest.mark.parametrize("k", [2, 3, 4])
def test_brunswick_streets_fall_into_k_connected_regions(brunswick, k):
    from mixflow.city.partition import MAX_LEFT_OUT_SHARE, partition_streets

    net = brunswick
    part = partition_streets(net, k)
    _check_partition(net, part)
    out = net.length_m[list(part.left_out)].sum() / net.length_m[net.kind == 0].sum()
    assert 0 < out <= MAX_LEFT_OUT_SHARE  # a few car-park lanes and cut-off stubs
    assert all((b, a) in part.boundaries for a, b in part.boundaries)  # streets cross both ways


# --------------------------------------------------------------------------- mixflow import-sumo


TRIPS = [  # (from edge, to edge, count, depart of the first, spacing s): W -> E streets, the motorway's ends, ramps
    ("w0w1", "e1e3", 6, 0.0, 120.0),
    ("e3e1", "w2w0", 4, 30.0, 200.0),
    ("mw01", "e0e1", 3, 60.0, 300.0),  # the eastbound motorway's start to E: E1's upstream end -> E's region
    ("w3w1", "mw23", 2, 10.0, 600.0),  # W to the eastbound motorway's end
    ("w0w2", "w1w3", 5, 0.0, 60.0),  # within W
]


def _vehicles(d: dict) -> float:
    """A demand entry's vehicles: its piecewise-linear rate integrated by hand (trapezoids) over its points."""
    t, v = d["times_s"], d["rates_veh_s"]
    return sum(0.5 * (v[j] + v[j + 1]) * (t[j + 1] - t[j]) for j in range(len(t) - 1))


def _trips_file(path, extra=""):
    rows = []
    k = 0
    for frm, to, n, t0, dt in TRIPS:
        for j in range(n):
            rows.append((t0 + j * dt, f'<trip id="t{k}" depart="{t0 + j * dt:.2f}" from="{frm}" to="{to}"/>'))
            k += 1
    body = "\n".join(r for _, r in sorted(rows))
    path.write_text(f"<routes>\n{body}\n{extra}</routes>\n")
    return path


def test_import_of_the_hand_made_network_is_the_known_scenario(tmp_path, small):
    from mixflow.city.importer import import_sumo, write_import
    from mixflow.scenario import load_scenario

    net_path = small.path
    res = import_sumo(net_path, [_trips_file(tmp_path / "trips.xml")], 2, name="small")
    regions = {}
    for name, edges in res.layout["regions"].items():
        regions[name] = "w" if "w0w1" in edges else "e"
        assert ("e1e3" in edges) == (regions[name] == "e")
    by = {v: k for k, v in regions.items()}
    ex = {e["name"]: e for e in res.data["expressways"]}
    eb, wb = ex["E1"], ex["E2"]  # the chains, longest first, then by their first edge: mw01 before mw32
    assert res.layout["expressways"]["E1"] == ["mw01", "mw12", "mw23"]
    for e in (eb, wb):
        assert e["cells"] == 9 and e["cell_length_m"] == pytest.approx(500.0, rel=0.02)
    # eastbound: off at 1.5 km (the end of cell 3) into W, on at 3 km (the start of cell 7) from E
    assert eb["off_ramps"] == [{"region": by["w"], "cell": 3}] and eb["on_ramps"] == [{"region": by["e"], "cell": 7}]
    assert wb["off_ramps"] == [{"region": by["e"], "cell": 3}] and wb["on_ramps"] == [{"region": by["w"], "cell": 7}]
    assert res.data["boundaries"] == [{"regions": sorted(regions)}]
    totals = {}
    for d in res.data["demand"]:
        totals[(d["origin"], d["destination"])] = _vehicles(d)
    want = {(by["w"], by["e"]): 6, (by["e"], by["w"]): 4, ("E1", by["e"]): 3, (by["w"], "E1"): 2, (by["w"], by["w"]): 5}
    assert totals.keys() == want.keys()
    for od, n in want.items():
        assert totals[od] == pytest.approx(n, rel=1e-9), od
    assert res.report["trips_read"] == 20 and res.report["trips_unmapped"] == 0 and res.report["unroutable"] == {}
    paths = write_import(res, tmp_path / "small.toml")
    assert [p.name for p in paths] == ["small.toml", "small.layout.json", "small.net.xml.gz", "small.regions.png"]
    # the gates at the ends of the boundary approaches (w1e0 ends at e0, e0w1 at w1), the meters where the
    # streets feed the on-ramps (on_eb at e0, on_wb at w1): traffic lights added at e0 and w1, and nothing else
    sig = res.layout["signals"]
    assert (sig["gates"], sig["meters"], sig["added"]) == (["e0", "w1"], ["e0", "w1"], ["e0", "w1"])
    import sumolib

    before, after = sumolib.net.readNet(net_path), sumolib.net.readNet(str(tmp_path / "small.net.xml.gz"))
    assert {n.getID() for n in after.getNodes() if n.getType() == "traffic_light"} == {"e0", "w1"}
    assert {e.getID() for e in after.getEdges()} == {e.getID() for e in before.getEdges()}
    for e in before.getEdges():
        a = after.getEdge(e.getID())
        assert (a.getLaneNumber(), a.getSpeed()) == (e.getLaneNumber(), e.getSpeed())
        assert a.getLength() == pytest.approx(e.getLength(), abs=0.01) or e.getID() in sig["edge_lengths_changed_m"]
    sc = load_scenario(tmp_path / "small.toml")  # the file, as a user loads it
    assert [r.name for r in sc.regions] == ["R1", "R2"] and len(sc.expressways) == 2


def test_the_imported_scenario_runs_and_loses_no_vehicle(tmp_path, small, capsys):
    from mixflow.cli import main

    trips = _trips_file(tmp_path / "trips.xml")
    assert main(["import-sumo", small.path, "--routes", str(trips), "--regions", "2", "--out", str(tmp_path / "c.toml"),
                 "--no-plots", "--no-signals"]) == 0  # fmt: skip
    out = capsys.readouterr().out
    assert "2 on- and 2 off-ramps" in out and "20 trips read, 20 mapped to 5 OD pairs" in out, out
    assert main(["routes", str(tmp_path / "c.toml")]) == 0
    assert main(["run", str(tmp_path / "c.toml"), "--policy", "ngnc", "--out", str(tmp_path / "r"), "--no-plots",
                 "--no-progress"]) == 0  # fmt: skip
    import json

    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["vehicles_total"] == pytest.approx(20.0) and abs(s["conservation_error_veh"]) < 1e-9


@pytest.mark.parametrize(
    ("case", "says"),
    [
        ("no motorway", "no motorway (no highway.motorway edges)"),
        ("no ramps", "the motorway has no ramps to the streets"),
        ("too many regions", "--regions 9 is more than the street graph allows"),
        ("disconnected", "the street graph is disconnected"),
        ("unknown edge", "uses edge 'nowhere', which"),
        ("not sumo", "not a readable SUMO network"),
    ],
)
def test_bad_networks_and_routes_are_one_line_errors(tmp_path, case, says, capsys):
    from mixflow.cli import main

    kw = {"no motorway": {"motorway": False}, "no ramps": {"ramps": False}, "disconnected": {"connector": False}}
    net = hand_made(tmp_path / "n", **kw.get(case, {}))
    if case == "not sumo":
        net = tmp_path / "junk.net.xml"
        net.write_text("<html><body>not a network</body></html>")
    trips = _trips_file(tmp_path / "trips.xml", '<trip id="x" depart="5" from="nowhere" to="w0w1"/>\n'
                        if case == "unknown edge" else "")  # fmt: skip
    k = "9" if case == "too many regions" else "2"
    rc = main(["import-sumo", str(net), "--routes", str(trips), "--regions", k, "--out", str(tmp_path / "c.toml")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and says in err, err
    named = trips if case == "unknown edge" else net
    assert err.startswith(f"mixflow: {named}:"), err
    assert not (tmp_path / "c.toml").exists()


@pytest.mark.parametrize("k", [2, 3, 4])
def test_brunswick_imports_into_k_regions(brunswick, k, tmp_path):
    from mixflow.city.importer import import_sumo
    from mixflow.scenario import parse_scenario

    d = BRUNSWICK.parent
    routes = [d / "osm.passenger.trips.xml", d / "osm.truck.trips.xml"]
    res = import_sumo(BRUNSWICK, routes, k)
    _check_partition(res.net, res.part)
    rep = res.report
    assert rep["ramps_left_out"] == []  # every ramp assigned to a region
    assert sum(len(e["on_ramps"]) + len(e["off_ramps"]) for e in res.data["expressways"]) == 8
    assert rep["trips_read"] == 2725 + 322
    total = sum(_vehicles(dd) for dd in res.data["demand"])
    assert total == pytest.approx(rep["trips_mapped"] - sum(rep["unroutable"].values()), rel=1e-9)
    assert rep["trips_mapped"] + rep["trips_unmapped"] == rep["trips_read"]
    sc = parse_scenario(res.data)
    assert len(sc.regions) == k and len(sc.expressways) == 4
    lay_edges = [e for es in res.layout["regions"].values() for e in es]
    assert len(lay_edges) == len(set(lay_edges)) == int((res.part.region >= 0).sum())


def test_regions_from_the_users_map(tmp_path, small, capsys):
    """The user's own regions: each square one (the connector with the west), by CSV or JSON; a map that misses a
    street, names a motorway or makes a region of two parts is refused in one line."""
    import json

    from mixflow.city.network import STREET
    from mixflow.cli import main

    streets = [small.edges[i] for i in small.of_kind(STREET)]
    mine = {e: ("west" if e.startswith("w") else "east") for e in streets}
    (tmp_path / "map.csv").write_text("edge,region\n" + "".join(f"{e},{r}\n" for e, r in mine.items()))
    (tmp_path / "map.json").write_text(json.dumps(mine))
    trips = _trips_file(tmp_path / "trips.xml")
    for f in ("map.csv", "map.json"):
        out = tmp_path / f"{f}.toml"
        assert main(["import-sumo", small.path, "--routes", str(trips), "--regions-from", str(tmp_path / f),
                     "--out", str(out), "--no-plots"]) == 0, capsys.readouterr().err  # fmt: skip
        lay = json.loads(out.with_suffix(".layout.json").read_text())
        assert {k: sorted(v) for k, v in lay["regions"].items()} == {
            r: sorted(e for e, x in mine.items() if x == r) for r in ("west", "east")
        }
        # the connector's two directions: w1e0 (west, turning into the east) and e0w1 (east, into the west)
        assert lay["boundaries"] == {"west:east": ["w1e0"], "east:west": ["e0w1"]}
    capsys.readouterr()
    bad = {
        "missing": ({e: r for e, r in mine.items() if e != "w0w1"}, "1 street edges have no region, the first 'w0w1'"),
        "motorway": ({**mine, "mw01": "west"}, "edge 'mw01' is a motorway, not a street"),
        "unknown": ({**mine, "zz": "west"}, "edge 'zz' is not in"),
        "two parts": ({**mine, "w0w1": "east"}, "region 'east' is not connected"),
    }
    for case, (m, says) in bad.items():
        (tmp_path / "bad.json").write_text(json.dumps(m))
        rc = main(["import-sumo", small.path, "--routes", str(trips), "--regions-from", str(tmp_path / "bad.json"),
                   "--out", str(tmp_path / "bad.toml")])  # fmt: skip
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and says in err and str(tmp_path / "bad.json") in err, (case, err)
    rc = main(["import-sumo", small.path, "--routes", str(trips), "--out", str(tmp_path / "x.toml")])
    assert rc == 2 and "give --regions K or --regions-from FILE" in capsys.readouterr().err


def test_the_cells_put_the_ramps_on_their_edges():
    """A 5 km chain with ramps at 1,250 m and 2,500 m: 500 m cells would put the first mid-cell; 417 m cells (12,
    within 20% of 500: 9 to 12 cells) put both on cell edges. No cell shorter than T_s v_f."""
    from mixflow.city.build import _cells
    from mixflow.city.expressway import Expressway, Ramp

    r = Ramp("on", 0, (), (), 100.0)
    ex = Expressway((0,), 5000.0, ((r, 1250.0),), ((r, 2500.0),))
    assert _cells(ex, 500.0, 300.0) == 12
    assert _cells(Expressway((0,), 5000.0, (), ()), 500.0, 300.0) == 10  # no ramps: the count nearest 500 m
    assert 5000.0 / _cells(ex, 500.0, 700.0) >= 700.0  # CFL first


def test_routes_named_by_id_flows_and_broken_routes_files(tmp_path, small, capsys):
    """A vehicle naming a <route id>, flows by number, vehsPerHour, period and probability (their expected counts
    over begin .. end), and a routes file that is not XML: a one-line error naming it."""
    from mixflow.city.importer import import_sumo
    from mixflow.cli import main

    f = tmp_path / "r.xml"
    f.write_text(
        '<routes>\n<route id="we" edges="w0w1 w1e0 e0e1"/>\n'
        '<vehicle id="v" depart="10" route="we"/>\n'
        '<flow id="a" begin="0" end="600" number="6" from="w0w1" to="e1e3"/>\n'
        '<flow id="b" begin="0" end="1800" vehsPerHour="10" from="e3e1" to="w2w0"/>\n'
        '<flow id="c" begin="0" end="100" period="20" from="w0w2" to="w1w3"/>\n'
        '<flow id="d" begin="0" end="1000" probability="0.004" from="w0w2" to="w1w3"/>\n</routes>\n'
    )
    res = import_sumo(small.path, [f], 2)
    assert res.report["trips_read"] == pytest.approx(1 + 6 + 5 + 5 + 4)
    assert res.report["trips_mapped"] == pytest.approx(21)
    bad = tmp_path / "bad.xml"
    bad.write_text("<routes><trip id='x' depart='0' from='w0w1'</routes>")
    rc = main(["import-sumo", small.path, "--routes", str(bad), "--regions", "2", "--out", str(tmp_path / "o.toml")])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and f"{bad}: not a readable SUMO routes file" in err, err
