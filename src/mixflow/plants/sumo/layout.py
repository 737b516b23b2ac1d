"""The layout of a scenario's SUMO network (:mod:`mixflow.plants.sumo.network` builds it): its region grids,
gates, ramps and carriageways, which SUMO edge stands for what, and the edges a mixflow route passes."""

from __future__ import annotations

from dataclasses import dataclass, field

from mixflow.model.topology import ExpresswayLeg, RegionLeg, Route

__all__ = [
    "LANE_WIDTH_M",
    "RegionGrid",
    "Gate",
    "OnRamp",
    "OffRamp",
    "Carriageway",
    "Waypoint",
    "SumoLayout",
    "route_waypoints",
    "route_trip",
    "grid_ids",
]

LANE_WIDTH_M = 3.5  # (paper, III-C)


def grid_ids(rg: RegionGrid, i: int) -> list[str]:
    """The intersections of row ``i`` of a region's grid."""
    return [rg.node(i, j) for j in range(rg.grid)]


@dataclass
class RegionGrid:
    name: str
    grid: int
    spacing_m: float
    column: int
    x0: float
    y0: float
    edges: list[str] = field(default_factory=list)  # its streets: trip origins and destinations
    centre_edge: str = ""  # one street near the middle (a representative origin/destination)

    def node(self, i: int, j: int) -> str:
        return f"{self.name}/{i}_{j}"


@dataclass
class Gate:
    """The gate of one boundary direction: one traffic light over the links that cross it that way."""

    from_region: str
    to_region: str
    tls_id: str
    links: list[tuple[str, str]] = field(default_factory=list)  # (edge before the gate, edge after it)
    n_signal_links: int = 0  # the traffic light's links (lanes of every link)

    @property
    def link_indices(self) -> tuple[int, ...]:
        """Every index of the traffic light's state gates this direction."""
        return tuple(range(self.n_signal_links))

    @property
    def label(self) -> str:
        return f"{self.from_region}:{self.to_region}"


@dataclass
class OnRamp:
    region: str
    expressway: str
    cell: int
    queue_edge: str
    metered_edge: str
    meter_tls: str
    landing_node: str
    merge_edge: str  # the merging cell
    lanes: int

    @property
    def label(self) -> str:
        return f"{self.region}:{self.expressway}"


@dataclass
class OffRamp:
    expressway: str
    region: str
    cell: int
    edge: str
    landing_node: str
    diverge_edge: str  # the diverging cell
    lanes: int

    @property
    def label(self) -> str:
        return f"{self.expressway}:{self.region}"


@dataclass
class Carriageway:
    name: str
    edges: list[str]  # cell 1..L
    lanes: int
    speed_m_s: float
    cell_length_m: float

    @property
    def first_edge(self) -> str:
        return self.edges[0]

    @property
    def last_edge(self) -> str:
        return self.edges[-1]


@dataclass(frozen=True)
class Waypoint:
    """A place a route must pass: ``edges`` are the alternatives (any one will do), ``edge`` the one picked."""

    kind: str  # "region" | "boundary" | "onramp" | "cell" | "offramp"
    ref: str  # region, boundary "A:B", on-ramp "R:E", expressway, off-ramp "E:R"
    edges: tuple[str, ...]
    edge: str


@dataclass
class SumoLayout:
    """Nodes, edges, connections and signals of the SUMO network, and what each part stands for.

    ``edge_kind`` maps every edge to ``(kind, label)``: ``("region", R)`` a street of region R;
    ``("boundary_in", "A:B")`` / ``("boundary_out", "A:B")`` a boundary link before / after its gate
    (counted in A / in B); ``("onramp_queue", "R:E")`` / ``("onramp_metered", "R:E")`` an on-ramp's
    stretches before / after its meter; ``("offramp", "E:R")``; ``("cell", E)`` a mainline cell.
    Traffic-light ids: the grid intersections' are their node ids (:attr:`arterial_tls`), a
    boundary direction's gate ``gate/A/B``, an on-ramp's meter ``meter/R/E``; gates and meters start
    all green (``programs``: cycle and number of links), the intersections with netconvert's
    fixed-time plan of cycle ``signal_cycle_s``.
    """

    nodes: dict[str, dict] = field(default_factory=dict)  # id -> plain-XML node attributes
    edges: list[dict] = field(default_factory=list)  # plain-XML edge attributes
    connections: list[dict] = field(default_factory=list)
    programs: dict[str, tuple[float, int]] = field(default_factory=dict)  # gate/meter tls -> (cycle s, links)
    signal_cycle_s: float = 90.0
    half_offset: list[str] = field(default_factory=list)  # intersections whose plan starts half a cycle later
    regions: dict[str, RegionGrid] = field(default_factory=dict)
    gates: dict[tuple[str, str], Gate] = field(default_factory=dict)  # (from, to) -> gate
    carriageways: dict[str, Carriageway] = field(default_factory=dict)
    onramps: dict[tuple[str, str], OnRamp] = field(default_factory=dict)  # (region, expressway)
    offramps: dict[tuple[str, str], OffRamp] = field(default_factory=dict)  # (expressway, region)
    edge_kind: dict[str, tuple[str, str]] = field(default_factory=dict)  # edge -> (kind, what it belongs to)

    @property
    def arterial_tls(self) -> list[str]:
        return [nid for rg in self.regions.values() for i in range(rg.grid) for nid in grid_ids(rg, i)]

    @property
    def meter_tls(self) -> dict[str, str]:
        """On-ramp label ``R:E`` -> its meter's traffic-light id."""
        return {o.label: o.meter_tls for o in self.onramps.values()}

    @property
    def gate_tls(self) -> dict[str, str]:
        """Boundary direction ``A:B`` -> its gate's traffic-light id."""
        return {g.label: g.tls_id for g in self.gates.values()}


def route_waypoints(lay: SumoLayout, route: Route) -> list[Waypoint]:
    """The places in SUMO a mixflow route passes, in order: origin, ..., destination.

    A region's interior is any of its streets (picked: :attr:`RegionGrid.centre_edge`); a boundary
    any of its links in that direction (picked: the middle link's edge before the gate); an
    on-ramp its queue stretch; an expressway leg every cell from its entry (cell 1 or the merging
    cell) to its exit (the diverging cell or cell L), so that no trip leaves and rejoins the
    mainline through another region's ramps; an off-ramp its edge.
    """
    out: list[Waypoint] = []
    for leg in route.legs:
        if isinstance(leg, RegionLeg):
            rg = lay.regions[leg.region]
            if leg.start == "interior":
                out.append(Waypoint("region", rg.name, tuple(rg.edges), rg.centre_edge))
            if leg.end == "interior":
                out.append(Waypoint("region", rg.name, tuple(rg.edges), rg.centre_edge))
            elif leg.end == "boundary":
                gate = lay.gates[(leg.region, leg.end_ref)]
                ins = tuple(a for a, _ in gate.links)
                out.append(Waypoint("boundary", gate.label, ins, ins[len(ins) // 2]))
            else:
                o = lay.onramps[(leg.region, leg.end_ref)]
                out.append(Waypoint("onramp", o.label, (o.queue_edge,), o.queue_edge))
        else:
            assert isinstance(leg, ExpresswayLeg)
            cw = lay.carriageways[leg.expressway]
            for eid in cw.edges[leg.entry_cell - 1 : leg.exit_cell]:  # every cell: the leg stays on the mainline
                out.append(Waypoint("cell", cw.name, (eid,), eid))
            if leg.to_offramp:
                f = lay.offramps[(leg.expressway, leg.exit_region)]
                out.append(Waypoint("offramp", f.label, (f.edge,), f.edge))
    return out


def gateway_edges(lay: SumoLayout) -> frozenset[str]:
    """The edges that decide a mixflow route: every boundary link, on-ramp queue edge and off-ramp."""
    links = (a for g in lay.gates.values() for a, _ in g.links)
    ramps = [o.queue_edge for o in lay.onramps.values()] + [f.edge for f in lay.offramps.values()]
    return frozenset((*links, *ramps))


def route_trip(lay: SumoLayout, route: Route) -> tuple[str, str, list[str]]:
    """(from edge, to edge, via edges) of a SUMO trip that follows ``route``."""
    wps = [w.edge for w in route_waypoints(lay, route)]
    via = [e for k, e in enumerate(wps[1:-1], 1) if e != wps[k - 1]]
    return wps[0], wps[-1], via


# --------------------------------------------------------------------------- netconvert
