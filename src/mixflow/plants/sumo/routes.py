"""mixflow's routes as SUMO edges: a route becomes the shortest paths between its waypoints
(:func:`mixflow.plants.sumo.layout.route_waypoints`), of a boundary's links the one on the shortest way, cached
per (route, leg it starts from, origin street, destination street, entry cell); and back, a SUMO path to the
mixflow route of its OD pair that passes the same regions and expressways in order."""

from __future__ import annotations

from mixflow.model.spec import NetworkSpec
from mixflow.model.topology import ExpresswayLeg, RegionLeg, Route
from mixflow.plants.sumo.layout import route_waypoints
from mixflow.plants.sumo.places import Places

__all__ = ["Routes", "leg_index"]


def leg_index(spec: NetworkSpec, y: int, lg: int) -> int:
    """The position in ``spec.routes[y].legs`` of the spec's region leg ``lg``."""
    A = spec.arrays
    k = list(A.y_legs[y][: A.y_nlegs[y]]).index(lg)
    region_legs = [i for i, leg in enumerate(spec.routes[y].legs) if isinstance(leg, RegionLeg)]
    return region_legs[k]


class Routes:
    """The SUMO routes of one simulation (``tc``: libsumo, started): built on demand, added to SUMO once."""

    def __init__(self, tc, spec: NetworkSpec, lay, places: Places):
        self.tc, self.spec, self.lay, self.places = tc, spec, lay, places
        self._paths: dict[tuple[str, str], tuple[str, ...]] = {}
        self._ids: dict[tuple, str] = {}
        self.edges_of: dict[str, list[str]] = {}  # route id -> its edges

    def __len__(self) -> int:
        return len(self._ids)

    def path(self, a: str, b: str) -> tuple[str, ...]:
        """SUMO's shortest path from edge ``a`` to edge ``b`` (both included)."""
        key = (a, b)
        p = self._paths.get(key)
        if p is None:
            if a == b:
                p = (a,)
            else:
                p = tuple(self.tc.simulation.findRoute(a, b).edges)
                if not p:
                    raise RuntimeError(f"SUMO finds no path from edge {a} to edge {b}")
            self._paths[key] = p
        return p

    def _join(self, wps: list[str]) -> list[str]:
        edges = [wps[0]]
        for b in wps[1:]:
            if b == edges[-1]:
                continue
            edges.extend(self.path(edges[-1], b)[1:])
        return edges

    def edges(self, y: int, li: int, origin: str | None, dest: str | None, entry_cell: int | None = None):
        """SUMO edges of route ``y`` from its leg ``li`` on (that leg started inside its region or at
        mainline cell ``entry_cell``), from edge ``origin`` (default: the representative) to ``dest``."""
        rt = self.spec.routes[y]
        legs = list(rt.legs[li:])
        first = legs[0]
        if li > 0 and isinstance(first, RegionLeg):
            legs[0] = RegionLeg(first.region, "interior", None, first.end, first.end_ref)
        if entry_cell is not None:
            assert isinstance(first, ExpresswayLeg)
            legs[0] = ExpresswayLeg(
                first.expressway, entry_cell, False, first.exit_cell, first.to_offramp, first.exit_region
            )
        wps = route_waypoints(self.lay, Route(rt.nodes, tuple(legs)))
        picked = [w.edge for w in wps]
        if origin is not None:
            picked[0] = origin
        if dest is not None and wps[-1].kind == "region":
            picked[-1] = dest
        for k in range(1, len(wps) - 1):  # of a boundary's links, the one on the shortest way
            w = wps[k]
            if len(w.edges) > 1:
                nxt = picked[k + 1]
                best = min(
                    w.edges,
                    key=lambda e: (len(self.path(picked[k - 1], e)) + len(self.path(e, nxt)), w.edges.index(e)),
                )
                picked[k] = best
        return self._join(picked)

    def route_id(self, y: int, li: int, origin: str, dest: str | None, entry_cell: int | None = None) -> str:
        """The id of the SUMO route of :meth:`edges` (added to SUMO the first time)."""
        key = (y, li, origin, dest, entry_cell)
        rid = self._ids.get(key)
        if rid is None:
            rid = f"r{len(self._ids)}"
            edges = self.edges(y, li, origin, dest, entry_cell)
            self.tc.route.add(rid, edges)
            self._ids[key] = rid
            self.edges_of[rid] = edges
        return rid

    def dest_code(self, y: int) -> int:
        """Where route ``y`` ends: its region's index, or the number of regions plus its expressway's."""
        d = self.spec.routes[y].destination
        p = self.places
        return p.ridx[d] if d in p.ridx else p.nR + p.eidx[d]

    def leg_index(self, y: int, lg: int) -> int:
        return leg_index(self.spec, y, lg)

    def route_of_path(self, y0: int, edges) -> int:
        """The route of route ``y0``'s OD pair whose regions and expressways the SUMO path ``edges`` passes in
        order, or -1 (a path that is none of them: SUMO's rerouting may leave mixflow's route set)."""
        rt = self.spec.routes[y0]
        nodes: list[str] = []
        for e in edges:
            name = self.places.node_name(self.places.bucket_of.get(e, self.places.other))
            if name is not None and (not nodes or nodes[-1] != name):
                nodes.append(name)
        od = self.spec.od_pairs.index((rt.origin, rt.destination))
        for y in self.spec.od_route_index[od]:
            if list(self.spec.routes[y].nodes) == nodes:
                return int(y)
        return -1
