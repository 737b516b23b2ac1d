"""The calibration network of Section III-C (Fig. 4), written as SUMO plain XML.

A 5x5 arterial grid (500 m between intersections, three lanes each way, lanes 3.5 m wide, all 25
intersections signalised) and two closed, grade-separated expressways, east-west and north-south,
both directions.  The expressways have their own nodes (none shared with the grid) and meet the grid
only through ramps; every ramp ends at its own mid-block node on an arterial street, so no arterial
junction gets more than one ramp (four ramps on one junction make an eight-leg junction).

Layout (coordinates in metres, right-hand traffic, the grid spans 0..2000 in x and y):

* east-west expressway: eastbound carriageway ``EB`` at y = 1240, westbound ``WB`` at y = 1260;
  north-south: northbound ``NB`` at x = 1260, southbound ``SB`` at x = 1240.  Each runs 700 m
  beyond the grid on both sides; its last edge (``X-<dir>-exit``) is where expressway trips end.
* every carriageway has three on-ramps (from the streets at 0, 1000 and 2000 m) and two off-ramps
  (to the streets at 500 and 1500 m), single-lane, 40 km/h, about 170 m long.  An on-ramp merges
  through a 200 m acceleration lane (a four-lane edge) that ends; an off-ramp diverges from the
  right lane.  Ramp landings are mid-block priority nodes 125 m from the grid line nearest the
  expressway (the streets crossing the expressway get two such nodes, one on each side).
* an induction loop sits on every on-ramp lane (these count the flow F of Section III-C).

This module only writes XML text (pure functions); :func:`build_network` runs ``netconvert``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from mixflow.plants.sumo.layout import LANE_WIDTH_M  # (paper, III-C): one lane width for both networks
from mixflow.sumo_xml import element_list

__all__ = [
    "GRID_N",
    "SPACING_M",
    "NetworkLayout",
    "layout",
    "plain_xml",
    "detectors_xml",
    "build_network",
    "is_arterial_edge",
    "is_onramp_edge",
    "CARRIAGEWAYS",
]

GRID_N = 5  # 5x5 intersections (paper, III-C)
SPACING_M = 500.0  # between adjacent intersections (paper, III-C)
ARTERIAL_LANES = 3  # each way (paper, III-C)
ARTERIAL_SPEED_M_S = 13.89  # chosen: 50 km/h urban limit
EXPRESSWAY_LANES = 3  # chosen, as the case study's 6000 veh/h mainline (VI-A)
EXPRESSWAY_SPEED_M_S = 22.22  # chosen: 80 km/h, the case study's V_f1 (VI-A)
RAMP_SPEED_M_S = 11.11  # chosen: 40 km/h, the case study's V_f2 (VI-A)
EXPRESSWAY_OFFSET_M = 250.0  # expressway axis lies midway between grid lines 2 and 3 (at 1250 m)
CARRIAGEWAY_HALF_GAP_M = 10.0  # the two carriageways 20 m apart
LANDING_OFFSET_M = 125.0  # ramp landing node: 125 m from the grid line nearest the expressway
RAMP_RUN_M = 120.0  # along-axis extent of a ramp
ACCEL_LANE_M = 200.0  # acceleration lane after each merge
OVERHANG_M = 700.0  # expressway beyond the grid on each side
ONRAMP_STREETS = (0, 2, 4)  # grid-line indices of streets with an on-ramp, per carriageway
OFFRAMP_STREETS = (1, 3)  # ... and with an off-ramp

# carriageway -> (axis of travel, sign of travel, lateral coordinate, lateral coordinate of the landings)
_AXIS = 2 * SPACING_M + EXPRESSWAY_OFFSET_M  # 1250
CARRIAGEWAYS: dict[str, tuple[str, int, float, float]] = {
    "EB": ("x", +1, _AXIS - CARRIAGEWAY_HALF_GAP_M, 2 * SPACING_M + LANDING_OFFSET_M),
    "WB": ("x", -1, _AXIS + CARRIAGEWAY_HALF_GAP_M, 3 * SPACING_M - LANDING_OFFSET_M),
    "NB": ("y", +1, _AXIS + CARRIAGEWAY_HALF_GAP_M, 3 * SPACING_M - LANDING_OFFSET_M),
    "SB": ("y", -1, _AXIS - CARRIAGEWAY_HALF_GAP_M, 2 * SPACING_M + LANDING_OFFSET_M),
}


@dataclass
class NetworkLayout:
    """Nodes and edges of the calibration network before netconvert."""

    nodes: dict[str, tuple[float, float, str]] = field(default_factory=dict)  # id -> (x, y, type)
    edges: list[dict] = field(default_factory=list)  # plain-XML edge attributes
    connections: list[dict] = field(default_factory=list)
    onramps: list[str] = field(default_factory=list)  # on-ramp edge ids
    offramps: list[str] = field(default_factory=list)
    exits: dict[str, str] = field(default_factory=dict)  # carriageway -> exit edge id
    arterial: list[str] = field(default_factory=list)  # arterial edge ids


def _g(i: int, j: int) -> str:
    return f"g{i}_{j}"


def is_arterial_edge(edge_id: str) -> bool:
    """Arterial edges are named ``A-...``; internal edges ``:g..``/``:m..`` belong to arterial junctions."""
    return edge_id.startswith("A-") or edge_id.startswith(":g") or edge_id.startswith(":m")


def is_onramp_edge(edge_id: str) -> bool:
    return edge_id.startswith("ON-")


def layout() -> NetworkLayout:
    """The node/edge layout of the calibration network (see the module docstring)."""
    lay = NetworkLayout()
    n = GRID_N
    s = SPACING_M
    for i in range(n):
        for j in range(n):
            lay.nodes[_g(i, j)] = (i * s, j * s, "traffic_light")

    # landing nodes: on the streets that cross each carriageway, between grid lines 2 and 3
    landing: dict[tuple[str, int], str] = {}  # (carriageway, street index) -> node id
    for cw, (axis, _sign, _lat, lat_land) in CARRIAGEWAYS.items():
        for k in range(n):
            nid = f"m{cw}{k}"
            xy = (k * s, lat_land) if axis == "x" else (lat_land, k * s)
            lay.nodes[nid] = (xy[0], xy[1], "priority")
            landing[(cw, k)] = nid

    # arterial streets as chains of nodes: street along x at y = j*s, street along y at x = i*s
    def chain(points: list[tuple[float, str]]) -> list[str]:
        return [nid for _, nid in sorted(points)]

    streets: list[list[str]] = []
    for j in range(n):  # east-west streets (cross the north-south expressway)
        pts = [(i * s, _g(i, j)) for i in range(n)]
        pts += [(lay.nodes[landing[(cw, j)]][0], landing[(cw, j)]) for cw in ("NB", "SB")]
        streets.append(chain(pts))
    for i in range(n):  # north-south streets (cross the east-west expressway)
        pts = [(j * s, _g(i, j)) for j in range(n)]
        pts += [(lay.nodes[landing[(cw, i)]][1], landing[(cw, i)]) for cw in ("EB", "WB")]
        streets.append(chain(pts))
    for st in streets:
        for a, b in zip(st, st[1:], strict=False):
            for u, v in ((a, b), (b, a)):
                eid = f"A-{u}-{v}"
                lay.edges.append(
                    dict(id=eid, **{"from": u, "to": v}, numLanes=ARTERIAL_LANES, speed=ARTERIAL_SPEED_M_S, priority=3)
                )
                lay.arterial.append(eid)

    for cw, (axis, sign, lat, _lat_land) in CARRIAGEWAYS.items():
        _carriageway(lay, cw, axis, sign, lat, landing)
    return lay


def _carriageway(lay: NetworkLayout, cw: str, axis: str, sign: int, lat: float, landing: dict) -> None:
    s = SPACING_M
    lo, hi = -OVERHANG_M, (GRID_N - 1) * s + OVERHANG_M
    start, end = (lo, hi) if sign > 0 else (hi, lo)
    # points along the axis: (position, node id, role)
    pts: list[tuple[float, str, str]] = [(start, f"x{cw}start", "start"), (end, f"x{cw}end", "end")]
    for k in ONRAMP_STREETS:
        p = k * s + sign * RAMP_RUN_M
        pts.append((p, f"x{cw}merge{k}", f"merge{k}"))
        pts.append((p + sign * ACCEL_LANE_M, f"x{cw}accel{k}", "accel"))
    for k in OFFRAMP_STREETS:
        pts.append((k * s - sign * RAMP_RUN_M, f"x{cw}div{k}", f"div{k}"))
    pts.sort(key=lambda t: sign * t[0])

    def xy(p: float) -> tuple[float, float]:
        return (p, lat) if axis == "x" else (lat, p)

    for p, nid, _role in pts:
        lay.nodes[nid] = (*xy(p), "priority")
    for idx, ((_pa, a, ra), (_pb, b, _rb)) in enumerate(zip(pts, pts[1:], strict=False)):
        lanes = EXPRESSWAY_LANES + (1 if ra.startswith("merge") else 0)
        eid = f"X-{cw}-exit" if idx == len(pts) - 2 else f"X-{cw}-{idx}"
        lay.edges.append(
            dict(
                id=eid,
                **{"from": a, "to": b},
                numLanes=lanes,
                speed=EXPRESSWAY_SPEED_M_S,
                priority=10,
                disallow="custom1",
            )
        )
        if ra.startswith("merge"):
            k = int(ra[5:])
            ramp = f"ON-{cw}-{k}"
            lay.edges.append(_ramp_edge(ramp, landing[(cw, k)], a, "custom1"))
            lay.onramps.append(ramp)
            prev = [e["id"] for e in lay.edges if e.get("to") == a and e["id"].startswith("X-")][0]
            for ln in range(EXPRESSWAY_LANES):
                lay.connections.append({"from": prev, "to": eid, "fromLane": ln, "toLane": ln + 1})
            lay.connections.append({"from": ramp, "to": eid, "fromLane": 0, "toLane": 0})
        if ra == "accel":  # the acceleration lane (lane 0 of the previous edge) ends here
            prev = [e["id"] for e in lay.edges if e.get("to") == a and e["id"].startswith("X-")][0]
            for ln in range(1, EXPRESSWAY_LANES + 1):
                lay.connections.append({"from": prev, "to": eid, "fromLane": ln, "toLane": ln - 1})
        if ra.startswith("div"):
            k = int(ra[3:])
            ramp = f"OFF-{cw}-{k}"
            # off-ramps exist but carry no calibration traffic (no expressway-origin demand in III-C)
            lay.edges.append(_ramp_edge(ramp, a, landing[(cw, k)], "custom1 custom2"))
            lay.offramps.append(ramp)
    lay.exits[cw] = f"X-{cw}-exit"


def _ramp_edge(eid: str, frm: str, to: str, disallow: str) -> dict:
    """A one-lane ramp edge from node ``frm`` to node ``to``."""
    edge = {"id": eid, "from": frm, "to": to, "numLanes": 1, "speed": RAMP_SPEED_M_S, "priority": 5}
    return edge | {"disallow": disallow}


def plain_xml(lay: NetworkLayout) -> tuple[str, str, str]:
    """Return the plain-XML node, edge and connection files (as text)."""
    nodes = ({"id": nid, "x": f"{x:.2f}", "y": f"{y:.2f}", "type": typ} for nid, (x, y, typ) in lay.nodes.items())
    return (
        element_list("nodes", "node", nodes),
        element_list("edges", "edge", lay.edges, {"width": LANE_WIDTH_M}),
        element_list("connections", "connection", lay.connections),
    )


def detectors_xml(lay: NetworkLayout, ramp_lengths: dict[str, float], period_s: float, out_file: str) -> str:
    """One induction loop per on-ramp lane (all on-ramps have one lane), halfway along the ramp."""
    lines = ["<additional>"]
    for r in lay.onramps:
        pos = ramp_lengths[r] / 2.0
        lines.append(
            f'    <inductionLoop id="loop_{r}" lane="{r}_0" pos="{pos:.2f}" period="{period_s:g}" file="{out_file}"/>'
        )
    lines.append("</additional>\n")
    return "\n".join(lines)


def build_network(workdir: Path, tools) -> Path:
    """Write the plain XML into ``workdir`` and run netconvert (:func:`mixflow.sumo_tools.netconvert`, the builder
    of every network mixflow writes; ``tools`` from :func:`mixflow.sumo_tools.find_sumo`); return the path of
    ``calib.net.xml``."""
    from mixflow.sumo_tools import netconvert

    nod, edg, con = plain_xml(layout())
    files = {"nod": nod, "edg": edg, "con": con}
    return netconvert(tools, workdir, "calib", files, ("--default.lanewidth", str(LANE_WIDTH_M)))
