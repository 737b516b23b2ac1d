"""The scenario's network in SUMO: one signalised grid per region, expressways, ramps, gates, meters.

What is built (all of it from the scenario and its ``[plant.sumo]`` table, whose defaults are the
Section III-C network: 5x5 intersections 500 m apart, three lanes each way, every intersection
signalised):

* **regions**: each an ``n x n`` arterial grid (``grid``, ``spacing_m``, per region where
  ``[[plant.sumo.regions]]`` says so), signals of cycle ``signal_cycle_s`` at every intersection:
  netconvert's fixed-time plan or its actuated one (``signals``), opposing approaches together or each
  approach alone (``signal_phases``), and the same offset everywhere or half a cycle at every other
  intersection (``signal_offsets = "alternate"``).  Its streets (edges named ``REGION/...``) are where
  region trips start and end.
* **placement**: regions are placed in columns by breadth-first search over the boundary graph
  (from the first region of each connected part, in file order): a region's neighbours further from
  the start go in the next column, to its east.  Supported: boundary graphs without cycles (a chain,
  as the paper's two regions or ``corridor3``'s three, or a tree); a cycle is refused with an error.
  A region with several eastern neighbours shares its east side among them (row ``k`` of its east
  side goes to neighbour ``k mod m``), so it needs at least as many rows as it has such neighbours.
  Parts that share no boundary are placed one above another.
* **boundaries**: for each boundary, street links from the west region's east-side intersections
  to the east region's west-side intersections, row by row, ``boundary_length_m`` long
  (default ``spacing_m``).  Each direction of each link passes a gate node (a traffic light); the
  gates of one boundary direction form one traffic light, ``gate/FROM/TO``, and every one of its
  link indices gates that direction (:attr:`Gate.link_indices`), so an actuator can set the
  direction's green fraction with one program.  The half before a gate counts to the region the
  vehicle leaves, the half after it to the region it enters (:attr:`SumoLayout.edge_kind`).
* **expressways**: each direction its own carriageway, grade separated (its own nodes, none shared
  with the grids), one edge per cell (``X/NAME/c``, ``c`` = 1..L) of exactly ``cell_length_m``,
  the mainline's free-flow speed, and ``max(1, round(capacity_veh_h / lane_capacity_veh_h))``
  lanes (2000 veh/h/lane by default: the case study's 6000 veh/h is three lanes, its ramps'
  3000 veh/h two).  The geometry is schematic (straight, north of the grids, placed so that the
  ramp cells lie as near as a straight line allows to their regions); lengths are set explicitly.
* **on-ramps** (at the upstream end of their cell, as the CTM's merging cell): a queue stretch from
  a landing node in the region, a ramp meter (a traffic light of its own, ``meter/REGION/EXPRESSWAY``),
  a metered stretch of ``min(metered_length_m, length_m / 2)``, and an explicit merge: the ramp's
  lanes become acceleration lanes of the merging cell (its edge has ``lanes + ramp lanes`` lanes;
  they end with the cell).  Ramps have the scenario's ``ramps.length_m`` (queue + metered stretch)
  and ``ramps.free_flow_speed_kmh``.
* **off-ramps** (at the downstream end of their cell): diverging from the right lane(s), one per ramp
  lane, to a landing node in the named region.  The landing is a priority junction, no signal, and
  the ramp has the higher priority there, so an off-ramp queue can only come from a full street,
  never from signal timing.
* every ramp lands on its own mid-block node of an east-west street of its region (the top street
  first, west to east, then the street below, ...), so no intersection gets a ramp leg.

Everything here is a pure function of the scenario except :func:`build_network`, which writes the
plain XML and runs ``netconvert``; the layout's types and the routes' edges: :mod:`mixflow.plants.sumo.layout`.
Generation is deterministic (file order everywhere).
"""

from __future__ import annotations

import math
from collections import deque
from pathlib import Path

from mixflow.model.topology import region_neighbours
from mixflow.plants.sumo.layout import (
    LANE_WIDTH_M,
    Carriageway,
    Gate,
    OffRamp,
    OnRamp,
    RegionGrid,
    SumoLayout,
)
from mixflow.scenario import Scenario, ScenarioError, sumo_config, sumo_problems
from mixflow.sumo_xml import element_list

__all__ = ["layout", "plain_xml", "build_network"]

ARTERIAL_PRIORITY = 3
RAMP_PRIORITY = 5  # above the streets: an off-ramp has right of way at its landing
MAINLINE_PRIORITY = 10
EXPRESSWAY_CLEARANCE_M = 400.0  # the first carriageway lies this far north of the northernmost grid
CARRIAGEWAY_GAP_M = 60.0
GATE_OFFSET_M = 4.0  # each direction's gate node lies this far to the right of the link's axis
COMPONENT_GAP_M = 1000.0


def _lanes(capacity_veh_h: float, lane_capacity_veh_h: float) -> int:
    return max(1, math.floor(capacity_veh_h / lane_capacity_veh_h + 0.5))


def _fail(source: str, field_: str, problem: str):
    raise ScenarioError(source, field_, problem)


# --------------------------------------------------------------------------- placement


def _place(sc: Scenario, source: str):
    """Column of each region, its western neighbour (parent), eastern neighbours (children), and the
    regions in breadth-first order (part by part)."""
    names = [r.name for r in sc.regions]
    adj = region_neighbours(sc)
    column: dict[str, int] = {}
    parent: dict[str, str | None] = {}
    children: dict[str, list[str]] = {n: [] for n in names}
    parts = 0
    order: list[str] = []
    for root in names:
        if root in column:
            continue
        parts += 1
        column[root], parent[root] = 0, None
        queue = deque([root])
        while queue:
            u = queue.popleft()
            order.append(u)
            for v in adj[u]:
                if v not in column:
                    column[v], parent[v] = column[u] + 1, u
                    children[u].append(v)
                    queue.append(v)
    if len(sc.boundaries) != len(names) - parts:
        for i, b in enumerate(sc.boundaries):
            a, c = b.regions
            if parent.get(a) != c and parent.get(c) != a:
                _fail(
                    source,
                    f"boundaries[{i}]",
                    f"boundary {a}-{c} closes a cycle of regions: the SUMO network places regions in columns "
                    "and supports boundary graphs without cycles (a chain or a tree)",
                )
    return column, parent, children, order


def layout(sc: Scenario, *, source: str = "<scenario>") -> SumoLayout:  # noqa: C901 - one pass over the parts
    """The SUMO network of ``sc`` (see the module docstring); raise :class:`ScenarioError` where it cannot be built."""
    problems = sumo_problems(sc)
    if problems:
        raise ScenarioError(source, problems=problems)
    cfg = sumo_config(sc)
    over = {rc.name: rc for rc in cfg.regions}
    lay = SumoLayout(signal_cycle_s=cfg.signal_cycle_s)
    signal = {"type": "traffic_light"}
    if cfg.signals == "actuated":
        signal["tlType"] = "actuated"
    if cfg.signal_phases == "incoming":
        signal["tlLayout"] = "incoming"
    lanes_a = cfg.arterial_lanes
    speed_a = cfg.arterial_speed_kmh / 3.6
    blen = cfg.boundary_length_m if cfg.boundary_length_m is not None else cfg.spacing_m

    column, parent, children, order = _place(sc, source)
    size = {}
    for r in sc.regions:
        o = over.get(r.name)
        n = o.grid if o is not None and o.grid is not None else cfg.grid
        s = o.spacing_m if o is not None and o.spacing_m is not None else cfg.spacing_m
        size[r.name] = (n, s)
    for u, kids in children.items():
        if len(kids) > size[u][0]:
            _fail(
                source,
                "boundaries",
                f"region {u!r} has {len(kids)} neighbours east of it in the SUMO placement but only "
                f"{size[u][0]} rows to link them to; use a larger grid",
            )

    # x of each column, y of each region (stacked within its column; parts one above another)
    ncol = max(column.values()) + 1
    width = [0.0] * ncol
    for r in sc.regions:
        n, s = size[r.name]
        width[column[r.name]] = max(width[column[r.name]], (n - 1) * s)
    col_x = [0.0] * ncol
    for c in range(1, ncol):
        col_x[c] = col_x[c - 1] + width[c - 1] + blen
    part_base, col_top = 0.0, [0.0] * ncol
    placed = {}
    for name in order:
        n, s = size[name]
        c = column[name]
        if parent[name] is None and placed:  # a new part: above everything placed so far
            part_base = max(rg.y0 + (rg.grid - 1) * rg.spacing_m for rg in placed.values()) + COMPONENT_GAP_M
            col_top = [part_base] * ncol
        y0 = max(col_top[c], part_base)
        placed[name] = RegionGrid(name, n, s, c, col_x[c], y0)
        col_top[c] = y0 + (n - 1) * s + 2 * blen
    lay.regions = {r.name: placed[r.name] for r in sc.regions}  # in file order

    # ramps: each on its own mid-block of an east-west street (top street first, west to east)
    ramp_slot: dict[tuple[str, str, str], tuple[int, int]] = {}  # (kind, region, expressway) -> (i, j)
    used = {name: 0 for name in lay.regions}
    for e in sc.expressways:
        ramps = sorted(
            [(rp.cell, "on", rp.region) for rp in e.on_ramps] + [(rp.cell, "off", rp.region) for rp in e.off_ramps]
        )
        for _cell, kind, reg in ramps:
            n = lay.regions[reg].grid
            k = used[reg]
            used[reg] += 1
            ramp_slot[(kind, reg, e.name)] = (k % (n - 1), n - 1 - k // (n - 1))

    # streets
    for rg in lay.regions.values():
        n, s = rg.grid, rg.spacing_m
        for i in range(n):
            for j in range(n):
                lay.nodes[rg.node(i, j)] = {"x": rg.x0 + i * s, "y": rg.y0 + j * s, **signal}
                if cfg.signal_offsets == "alternate" and (i + j) % 2:
                    lay.half_offset.append(rg.node(i, j))
        landings = {ij for (kind, reg, _e), ij in ramp_slot.items() if reg == rg.name}
        for i, j in sorted(landings):
            lay.nodes[f"{rg.name}/m{i}_{j}"] = {"x": rg.x0 + (i + 0.5) * s, "y": rg.y0 + j * s, "type": "priority"}
        streets = []
        for j in range(n):  # east-west
            chain = []
            for i in range(n):
                chain.append(rg.node(i, j))
                if (i, j) in landings:
                    chain.append(f"{rg.name}/m{i}_{j}")
            streets.append(chain)
        for i in range(n):  # north-south
            streets.append([rg.node(i, j) for j in range(n)])
        c = (n - 1) // 2
        for chain in streets:
            for a, b in zip(chain, chain[1:], strict=False):
                for u, v in ((a, b), (b, a)):
                    eid = f"{u}-{v.split('/', 1)[1]}"
                    lay.edges.append(
                        {
                            "id": eid,
                            "from": u,
                            "to": v,
                            "numLanes": lanes_a,
                            "speed": _f(speed_a),
                            "priority": ARTERIAL_PRIORITY,
                        }
                    )
                    rg.edges.append(eid)
                    lay.edge_kind[eid] = ("region", rg.name)
                    if u == rg.node(c, c) and not rg.centre_edge and lay.nodes[v]["y"] == lay.nodes[u]["y"]:
                        if lay.nodes[v]["x"] > lay.nodes[u]["x"]:
                            rg.centre_edge = eid

    # boundaries: east side of the western region to the west side of the eastern one, row by row
    for b in sc.boundaries:
        a, c = b.regions
        west, east = (a, c) if parent.get(c) == a else (c, a)
        W, E = lay.regions[west], lay.regions[east]
        kids = children[west]
        m, t = len(kids), kids.index(east)
        if m == 1:
            pairs = [(k, k) for k in range(min(W.grid, E.grid))]
        else:  # the east side shared among the eastern neighbours: row k to neighbour k mod m
            pairs = [(k, k // m) for k in range(W.grid) if k % m == t and k // m < E.grid]
        for x, z in ((a, c), (c, a)):
            lay.gates[(x, z)] = Gate(x, z, f"gate/{x}/{z}")
        for kw, ke in pairs:
            wn, en = W.node(W.grid - 1, kw), E.node(0, ke)
            for u, v, x, z in ((wn, en, west, east), (en, wn, east, west)):
                gate = lay.gates[(x, z)]
                gid = f"B/{x}/{z}/{len(gate.links)}"
                ux, uy = lay.nodes[u]["x"], lay.nodes[u]["y"]
                vx, vy = lay.nodes[v]["x"], lay.nodes[v]["y"]
                dx, dy = vx - ux, vy - uy
                norm = math.hypot(dx, dy) or 1.0
                # the right of the direction of travel: (dy, -dx)
                gx = (ux + vx) / 2 + GATE_OFFSET_M * dy / norm
                gy = (uy + vy) / 2 - GATE_OFFSET_M * dx / norm
                lay.nodes[gid] = {"x": gx, "y": gy, "type": "traffic_light", "tl": gate.tls_id}
                e_in, e_out = f"{gid}/in", f"{gid}/out"
                for eid, fr, to in ((e_in, u, gid), (e_out, gid, v)):
                    lay.edges.append(
                        {
                            "id": eid,
                            "from": fr,
                            "to": to,
                            "numLanes": lanes_a,
                            "speed": _f(speed_a),
                            "priority": ARTERIAL_PRIORITY,
                            "length": _f(blen / 2),
                        }
                    )
                lay.edge_kind[e_in] = ("boundary_in", gate.label)
                lay.edge_kind[e_out] = ("boundary_out", gate.label)
                gate.links.append((e_in, e_out))
                gate.n_signal_links += lanes_a
        for x, z in ((a, c), (c, a)):
            lay.programs[lay.gates[(x, z)].tls_id] = (cfg.gate_cycle_s, lay.gates[(x, z)].n_signal_links)

    # expressways
    top = max(rg.y0 + (rg.grid - 1) * rg.spacing_m for rg in lay.regions.values())
    for ei, e in enumerate(sc.expressways):
        _carriageway(lay, e, ei, top, ramp_slot, cfg)
    return lay


def _centre_x(rg: RegionGrid) -> float:
    return rg.x0 + (rg.grid - 1) * rg.spacing_m / 2


def _carriageway(lay: SumoLayout, e, ei: int, top: float, ramp_slot: dict, cfg) -> None:  # noqa: C901
    L, ls = e.cells, e.cell_length_m
    lanes = _lanes(e.mainline.capacity_veh_h, cfg.lane_capacity_veh_h)
    r_lanes = _lanes(e.ramps.capacity_veh_h, cfg.lane_capacity_veh_h)
    vf, vr = e.mainline.free_flow_speed_kmh / 3.6, e.ramps.free_flow_speed_kmh / 3.6
    y = top + EXPRESSWAY_CLEARANCE_M + CARRIAGEWAY_GAP_M * ei
    # a straight line through the ramps' regions: direction by the sign of the cells' trend, offset by least squares
    pts = [((rp.cell - 0.5) * ls, _centre_x(lay.regions[rp.region])) for rp in [*e.on_ramps, *e.off_ramps]]
    sign = 1.0
    if len(pts) >= 2:
        mp = sum(p for p, _ in pts) / len(pts)
        mx = sum(x for _, x in pts) / len(pts)
        sign = -1.0 if sum((p - mp) * (x - mx) for p, x in pts) < 0 else 1.0
    x_start = sum(x - sign * p for p, x in pts) / len(pts) if pts else 0.0
    name = e.name
    node = [f"X/{name}/p{p}" for p in range(L + 1)]
    for p in range(L + 1):
        lay.nodes[node[p]] = {"x": x_start + sign * p * ls, "y": y, "type": "priority"}
    on = {rp.cell: rp.region for rp in e.on_ramps}
    off = {rp.cell: rp.region for rp in e.off_ramps}
    cells = [f"X/{name}/{c}" for c in range(1, L + 1)]

    def cell_lanes(c: int) -> int:
        return lanes + (r_lanes if c in on else 0)

    for c in range(1, L + 1):
        eid = cells[c - 1]
        lay.edges.append(
            {
                "id": eid,
                "from": node[c - 1],
                "to": node[c],
                "numLanes": cell_lanes(c),
                "speed": _f(vf),
                "priority": MAINLINE_PRIORITY,
                "length": _f(ls),
            }
        )
        lay.edge_kind[eid] = ("cell", name)
    lay.carriageways[name] = Carriageway(name, cells, lanes, vf, ls)

    metered = min(cfg.metered_length_m, e.ramps.length_m / 2)
    for c, reg in on.items():
        i, j = ramp_slot[("on", reg, name)]
        land = f"{reg}/m{i}_{j}"
        meter = f"ON/{reg}/{name}/meter"
        lx, ly = lay.nodes[land]["x"], lay.nodes[land]["y"]
        mx, my = lay.nodes[node[c - 1]]["x"], lay.nodes[node[c - 1]]["y"]
        frac = 1.0 - metered / e.ramps.length_m
        tls = f"meter/{reg}/{name}"
        lay.nodes[meter] = {"x": lx + frac * (mx - lx), "y": ly + frac * (my - ly), "type": "traffic_light", "tl": tls}
        q, mt = f"ON/{reg}/{name}/queue", f"ON/{reg}/{name}/metered"
        for eid, fr, to, length in ((q, land, meter, e.ramps.length_m - metered), (mt, meter, node[c - 1], metered)):
            lay.edges.append(
                {
                    "id": eid,
                    "from": fr,
                    "to": to,
                    "numLanes": r_lanes,
                    "speed": _f(vr),
                    "priority": RAMP_PRIORITY,
                    "length": _f(length),
                }
            )
        lay.edge_kind[q] = ("onramp_queue", f"{reg}:{name}")
        lay.edge_kind[mt] = ("onramp_metered", f"{reg}:{name}")
        lay.onramps[(reg, name)] = OnRamp(reg, name, c, q, mt, tls, land, cells[c - 1], r_lanes)
        lay.programs[tls] = (cfg.meter_cycle_s, r_lanes)
        for k in range(r_lanes):  # the ramp's lanes become the merging cell's acceleration lanes
            lay.connections.append({"from": mt, "to": cells[c - 1], "fromLane": k, "toLane": k})
    for c, reg in off.items():
        i, j = ramp_slot[("off", reg, name)]
        land = f"{reg}/m{i}_{j}"
        eid = f"OFF/{name}/{reg}"
        lay.edges.append(
            {
                "id": eid,
                "from": node[c],
                "to": land,
                "numLanes": r_lanes,
                "speed": _f(vr),
                "priority": RAMP_PRIORITY,
                "length": _f(e.ramps.length_m),
            }
        )
        lay.edge_kind[eid] = ("offramp", f"{name}:{reg}")
        lay.offramps[(name, reg)] = OffRamp(name, reg, c, eid, land, cells[c - 1], r_lanes)
        lay.nodes[land]["rightOfWay"] = "edgePriority"  # the ramp's links over the street's, whatever their turn
        for k in range(min(r_lanes, cell_lanes(c))):  # from the right lane(s), one per ramp lane
            lay.connections.append({"from": cells[c - 1], "to": eid, "fromLane": k, "toLane": k})
    # the mainline from cell to cell: past a merging cell's acceleration lanes, onto the next one's mainline
    for c in range(1, L):
        a_off = r_lanes if c in on else 0
        b_off = r_lanes if c + 1 in on else 0
        for k in range(lanes):
            lay.connections.append({"from": cells[c - 1], "to": cells[c], "fromLane": a_off + k, "toLane": b_off + k})


def _f(x: float) -> str:
    return f"{x:.6g}" if abs(x) < 1e6 else f"{x:.2f}"


# --------------------------------------------------------------------------- XML


def plain_xml(lay: SumoLayout) -> dict[str, str]:
    """The plain-XML files (``nod``, ``edg``, ``con``, ``tll``) as text, keyed by their suffix."""
    nodes = []
    for nid, a in lay.nodes.items():
        row = {"id": nid, "x": f"{a['x']:.2f}", "y": f"{a['y']:.2f}", "type": a["type"]}
        nodes.append(row | {key: a[key] for key in ("tl", "rightOfWay", "tlType", "tlLayout") if key in a})
    tll = ["<tlLogics>"]
    for tls, (cycle, n_links) in lay.programs.items():  # gates and meters: all green until a controller acts
        tll.append(f'    <tlLogic id="{tls}" type="static" programID="0" offset="0">')
        tll.append(f'        <phase duration="{cycle:g}" state="{"G" * n_links}"/>')
        tll.append("    </tlLogic>")
    tll.append("</tlLogics>\n")
    return {
        "nod": element_list("nodes", "node", nodes),
        "edg": element_list("edges", "edge", lay.edges, {"width": LANE_WIDTH_M}),
        "con": element_list("connections", "connection", lay.connections),
        "tll": "\n".join(tll),
    }


# --------------------------------------------------------------------------- routes


def build_network(
    scenario: Scenario,
    folder: str | Path,
    *,
    name: str | None = None,
    source: str = "<scenario>",
    timeout_s: float = 120.0,
) -> Path:
    """Write the plain XML of ``scenario``'s network into ``folder`` and run netconvert; return the ``.net.xml``.

    netconvert runs as :func:`mixflow.sumo_tools.netconvert` runs it for every network mixflow builds.
    Raises :class:`mixflow.sumo_tools.SumoMissing` without SUMO, ``RuntimeError`` if netconvert fails.
    """
    from mixflow.sumo_tools import find_sumo, netconvert

    tools = find_sumo()
    lay = layout(scenario, source=source)
    options = ("--default.lanewidth", str(LANE_WIDTH_M), "--tls.cycle.time", f"{lay.signal_cycle_s:g}")
    if lay.half_offset:  # netconvert shifts these intersections' plans by half a cycle
        options += ("--tls.half-offset", ",".join(lay.half_offset))
    return netconvert(tools, Path(folder), name or scenario.meta.name, plain_xml(lay), options, timeout_s)
