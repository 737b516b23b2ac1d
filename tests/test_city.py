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


def hand_made(folder, *, connector: bool = True, motorway: bool = True, typed: bool = True):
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
        ramps = [("off_eb", "m1", "w1"), ("on_eb", "e0", "m2"), ("off_wb", "n2", "e0"), ("on_wb", "w1", "n1")]
        edges += [f'<edge id="{i}" from="{a}" to="{b}" type="highway.motorway_link"/>' for i, a, b in ramps]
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
        ("<routes/>", "no edge a passenger car may use"),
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
