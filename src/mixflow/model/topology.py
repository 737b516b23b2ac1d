"""Routes enumerated from the scenario's topology (Section II-A, Table I).

A route is a sequence of nodes (region and expressway names). It is cut into *legs*:
a region leg is the stretch driven inside one region, between two of its key points
(its interior, a boundary with a neighbour, an on-ramp or an off-ramp: the path types
(alpha, beta) of Section III-B); an expressway leg runs from an entry (the upstream
end or an on-ramp) to an exit (an off-ramp or the downstream end).

The rules of Section II-A, generalised to any topology:

1. the expressway is used at most once per trip (one expressway leg at most);
2. a route never returns to a region it has already visited, nor to one it has
   driven past on the expressway (a region with a ramp strictly between the
   entry and the exit of the expressway leg counts as driven past).

For the paper's two regions and bidirectional expressway this yields the 20 routes
of Table I (rule 2 is why there is no SR1 -> SR2 -> E21).

On a larger network the allowed routes grow exponentially (a grid of 4 x 4 regions has
375,058), so :func:`kept_routes` keeps a bounded set per OD pair (``[routes]`` of the
scenario): the ``max_per_od`` fastest by free-flow time among those at most ``max_detour``
(relative) slower than the fastest. It finds them by an A* search per OD pair over partial
routes, in the order of their free-flow time so far plus a lower bound of the time left (from a
Dijkstra search backwards from the destination over the places a route can be and whether it
has used the expressway: rule 1 kept, rule 2 dropped). Finished routes therefore come out
fastest first, and the search stops at the first that is not kept, or once no partial route can
come within ``max_detour``; a pair that rule 1 alone makes unreachable (one expressway's
end to the other's) costs no search. :func:`all_routes` is the exhaustive
enumeration, kept as the reference the bounded search is tested against. Free-flow time: a
region leg takes its trip length over the region's v_f (ATL / v_f, eq. (21) at n = 0), a ramp
its length over its free-flow speed, the mainline L_s / V_f per cell driven (eqs. (22)-(24)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mixflow.scenario import Scenario

__all__ = [
    "RegionLeg",
    "ExpresswayLeg",
    "Route",
    "RouteChoiceSet",
    "all_routes",
    "choose_routes",
    "kept_routes",
    "free_flow_time",
    "od_routes",
    "region_neighbours",
]


@dataclass(frozen=True)
class RegionLeg:
    region: str
    start: str  # "interior" | "boundary" | "offramp"
    start_ref: str | None  # neighbour region (boundary) or expressway (offramp)
    end: str  # "interior" | "boundary" | "onramp"
    end_ref: str | None  # neighbour region (boundary) or expressway (onramp)

    @property
    def trip_length_key(self) -> str:
        return f"{self.start}_{self.end}"


@dataclass(frozen=True)
class ExpresswayLeg:
    expressway: str
    entry_cell: int  # 1-based mainline cell the vehicle enters (1 for the upstream end)
    from_onramp: bool
    exit_cell: int  # 1-based mainline cell the vehicle leaves from (L for the downstream end)
    to_offramp: bool
    exit_region: str | None


@dataclass(frozen=True)
class Route:
    nodes: tuple[str, ...]
    legs: tuple[RegionLeg | ExpresswayLeg, ...]

    @property
    def origin(self) -> str:
        return self.nodes[0]

    @property
    def destination(self) -> str:
        return self.nodes[-1]

    @property
    def label(self) -> str:
        return "->".join(self.nodes)


def region_neighbours(sc: Scenario) -> dict[str, list[str]]:
    """Each region's neighbours across a boundary, in the order the scenario lists its boundaries."""
    adj: dict[str, list[str]] = {r.name: [] for r in sc.regions}
    for b in sc.boundaries:
        a, c = b.regions
        adj[a].append(c)
        adj[c].append(a)
    return adj


def _graph(sc: Scenario):
    """(region names, expressway names, each region's neighbours in region order, expressways by name,
    each expressway's ramps as sorted (cell, region, "on" | "off"))."""
    region_names = [r.name for r in sc.regions]
    exp_names = [e.name for e in sc.expressways]
    adj = region_neighbours(sc)
    for r in adj:
        adj[r].sort(key=region_names.index)
    exps = {e.name: e for e in sc.expressways}
    ramps = {
        e.name: sorted(
            [(rp.cell, rp.region, "on") for rp in e.on_ramps] + [(rp.cell, rp.region, "off") for rp in e.off_ramps]
        )
        for e in sc.expressways
    }
    return region_names, exp_names, adj, exps, ramps


def all_routes(sc: Scenario) -> list[Route]:
    """Every route the rules above allow (exhaustive: exponential on large networks), ordered by origin,
    destination, length."""
    region_names, exp_names, adj, exps, ramps = _graph(sc)
    found: list[Route] = []

    def passed(e: str, a: float, b: float) -> set[str]:
        return {reg for cell, reg, _ in ramps[e] if a < cell < b}

    def region_walk(region, visited, used_exp, nodes, legs, start, start_ref):
        found.append(Route(tuple(nodes), tuple(legs + [RegionLeg(region, start, start_ref, "interior", None)])))
        for nb in adj[region]:
            if nb not in visited:
                leg = RegionLeg(region, start, start_ref, "boundary", nb)
                region_walk(nb, visited | {nb}, used_exp, nodes + [nb], legs + [leg], "boundary", region)
        if not used_exp:
            for e in exp_names:
                for cell, reg, kind in ramps[e]:
                    if kind == "on" and reg == region:
                        leg = RegionLeg(region, start, start_ref, "onramp", e)
                        exp_walk(e, cell, True, visited, nodes + [e], legs + [leg])

    def exp_walk(e, entry_cell, from_onramp, visited, nodes, legs):
        L = exps[e].cells
        a = entry_cell if from_onramp else 0
        # leave at the downstream end: the route ends on this expressway
        if not (passed(e, a, L + 1) & visited):
            leg = ExpresswayLeg(e, max(entry_cell, 1), from_onramp, L, False, None)
            found.append(Route(tuple(nodes), tuple(legs + [leg])))
        for cell, reg, kind in ramps[e]:
            if kind != "off" or cell <= a or reg in visited:
                continue
            p = passed(e, a, cell) - {reg}
            if p & visited:
                continue
            leg = ExpresswayLeg(e, max(entry_cell, 1), from_onramp, cell, True, reg)
            region_walk(reg, visited | p | {reg}, True, nodes + [reg], legs + [leg], "offramp", e)

    for r in region_names:
        region_walk(r, {r}, False, [r], [], "interior", None)
    for e in exp_names:
        exp_walk(e, 1, False, set(), [e], [])

    return _sorted(sc, found)


def _sorted(sc: Scenario, routes: list[Route]) -> list[Route]:
    """The order of `mixflow routes` and of the guidance shares: origin, destination, length, nodes."""
    order = {n: i for i, n in enumerate([r.name for r in sc.regions] + [e.name for e in sc.expressways])}
    return sorted(
        routes, key=lambda rt: (order[rt.origin], order[rt.destination], len(rt.nodes), [order[n] for n in rt.nodes])
    )


# ------------------------------------------------------------------------------------------ bounded route sets
def _speeds(sc: Scenario):
    regions = {r.name: r for r in sc.regions}
    exps = {e.name: e for e in sc.expressways}

    def region_leg(region: str, start: str, end: str) -> float:
        r = regions[region]
        tl = getattr(r.trip_lengths_m, f"{start}_{end}", None)
        return (tl or 0.0) / r.free_flow_speed_m_s  # a missing trip length is reported when the spec is compiled

    def ramp(e: str) -> float:
        x = exps[e]
        return x.ramps.length_m / (x.ramps.free_flow_speed_kmh / 3.6)

    def cells(e: str, a: int, b: int) -> float:
        x = exps[e]
        return (b - a + 1) * x.cell_length_m / (x.mainline.free_flow_speed_kmh / 3.6)

    return region_leg, ramp, cells


def free_flow_time(sc: Scenario, route: Route) -> float:
    """The route's travel time at free flow, s (see the module docstring)."""
    region_leg, ramp, cells = _speeds(sc)
    t = 0.0
    for leg in route.legs:
        if isinstance(leg, RegionLeg):
            t += region_leg(leg.region, leg.start, leg.end)
        else:
            t += cells(leg.expressway, leg.entry_cell, leg.exit_cell)
            t += ramp(leg.expressway) * (int(leg.from_onramp) + int(leg.to_offramp))
    return t


@dataclass(frozen=True)
class RouteChoiceSet:
    """What :func:`choose_routes` kept and cut, per OD pair with demand.

    routes     the kept routes, in the order of :func:`all_routes`
    times      free-flow time of each kept route, s (same order)
    cut        [(route, free-flow time, why)] for each OD pair with more than ``max_per_od`` routes within
               ``max_detour``, the fastest left out (where the search stopped), by origin
    bounds     the ``max_per_od`` and ``max_detour`` that were applied
    """

    routes: tuple[Route, ...]
    times: tuple[float, ...]
    cut: tuple[tuple[Route, float, str], ...]
    bounds: tuple[int, float]


# the most partial routes the searches of one scenario may expand: `mixflow generate`'s 4 x 4 grid needs 5,840, its
# 5 x 5 14,630, its 7 x 7 60,677; a network past this would take minutes, and is refused with a message saying
# what to lower
MAX_PARTIAL_ROUTES = 500_000


class RouteSearchTooLarge(ValueError):
    """The bounded route search passed :data:`MAX_PARTIAL_ROUTES`."""


def choose_routes(sc: Scenario, ods: set[tuple[str, str]] | None = None) -> RouteChoiceSet:
    """The bounded route set of the scenario's ``[routes]`` (see the module docstring), for the OD pairs ``ods``
    (default: those with demand)."""
    import heapq
    import math

    cfg = sc.routes
    kmax, detour = int(cfg.max_per_od), float(cfg.max_detour)
    if ods is None:
        ods = {(d.origin, d.destination) for d in sc.demand}
    region_names, exp_names, adj, exps, ramps = _graph(sc)
    region_leg, ramp, cells = _speeds(sc)

    # the places a partial route can be: ("R", region, start, start_ref) or ("X", expressway, entry cell, from ramp);
    # a state is a place and whether the expressway was used; the states' moves under rule 1 but not rule 2 (for
    # the lower bounds), each (cost, next state or ("END", destination))
    def moves(state):
        place, used = state
        if place[0] == "R":
            _, r, start, sref = place
            yield region_leg(r, start, "interior"), ("END", r)
            for nb in adj[r]:
                yield region_leg(r, start, "boundary"), (("R", nb, "boundary", r), used)
            if used:  # the expressway at most once (rule 1)
                return
            for e in exp_names:
                for cell, reg, kind in ramps[e]:
                    if kind == "on" and reg == r:
                        yield region_leg(r, start, "onramp") + ramp(e), (("X", e, cell, True), True)
        else:
            _, e, entry, from_onramp = place
            L = exps[e].cells
            a = entry if from_onramp else 0
            yield cells(e, max(entry, 1), L), ("END", e)
            for cell, reg, kind in ramps[e]:
                if kind == "off" and cell > a:
                    yield cells(e, max(entry, 1), cell) + ramp(e), (("R", reg, "offramp", e), True)

    starts = [(("R", r, "interior", None), False) for r in region_names]
    starts += [(("X", e, 1, False), True) for e in exp_names]
    places, todo = set(), list(starts)
    back: dict = {}
    while todo:
        p = todo.pop()
        if p in places:
            continue
        places.add(p)
        for c, q in moves(p):
            back.setdefault(q, []).append((c, p))
            if q[0] != "END" and q not in places:
                todo.append(q)
    dests = sorted({d for _, d in ods})
    h: dict[str, dict] = {}  # h[d][state]: the least free-flow time from a state to d, rule 2 ignored
    for d in dests:
        dist = {("END", d): 0.0}
        heap = [(0.0, 0, ("END", d))]
        n = 0
        while heap:
            c, _, q = heapq.heappop(heap)
            if c > dist.get(q, math.inf):
                continue
            for w, p in back.get(q, ()):
                if c + w < dist.get(p, math.inf):
                    dist[p] = c + w
                    n += 1
                    heapq.heappush(heap, (c + w, n, p))
        h[d] = dist

    def children(t, place, nodes, legs, visited, used):
        """The partial routes one move longer (a finished route has place None), under the rules."""
        if place[0] == "R":
            _, region, s0, sref = place
            leg = RegionLeg(region, s0, sref, "interior", None)
            yield t + region_leg(region, s0, "interior"), None, nodes, (*legs, leg), visited, used
            for nb in adj[region]:
                if nb not in visited:
                    leg = RegionLeg(region, s0, sref, "boundary", nb)
                    yield (t + region_leg(region, s0, "boundary"), ("R", nb, "boundary", region), (*nodes, nb),
                           (*legs, leg), visited | {nb}, used)  # fmt: skip
            if not used:
                for e in exp_names:
                    for cell, reg, kind in ramps[e]:
                        if kind == "on" and reg == region:
                            leg = RegionLeg(region, s0, sref, "onramp", e)
                            yield (t + region_leg(region, s0, "onramp") + ramp(e), ("X", e, cell, True),
                                   (*nodes, e), (*legs, leg), visited, True)  # fmt: skip
        else:
            _, e, entry, from_onramp = place
            L = exps[e].cells
            a = entry if from_onramp else 0
            passed = {reg for cell, reg, _ in ramps[e] if a < cell < L + 1}
            if not (passed & visited):
                leg = ExpresswayLeg(e, max(entry, 1), from_onramp, L, False, None)
                yield t + cells(e, max(entry, 1), L), None, nodes, (*legs, leg), visited, True
            for cell, reg, kind in ramps[e]:
                if kind != "off" or cell <= a or reg in visited:
                    continue
                p = {r2 for c2, r2, _ in ramps[e] if a < c2 < cell} - {reg}
                if p & visited:
                    continue
                leg = ExpresswayLeg(e, max(entry, 1), from_onramp, cell, True, reg)
                yield (t + cells(e, max(entry, 1), cell) + ramp(e), ("R", reg, "offramp", e), (*nodes, reg),
                       (*legs, leg), visited | p | {reg}, True)  # fmt: skip

    kept: list[tuple[Route, float]] = []
    cut: list[tuple[Route, float, str]] = []
    expanded = 0
    names = region_names + exp_names
    # one A* search per OD pair: partial routes in the order of their time so far plus the lower bound of the
    # time left (h), so finished routes come out fastest first and the search stops at the first that is not kept
    for origin, dest in sorted(ods, key=lambda od: (names.index(od[0]), names.index(od[1]))):
        hd = h[dest]
        on_exp = origin not in adj  # a trip that starts on an expressway has used it
        start = ("X", origin, 1, False) if on_exp else ("R", origin, "interior", None)
        if (start, on_exp) not in hd:  # no route even without rule 2
            continue
        tie = 0
        # (lower bound, time, tie, place or None for a finished route, nodes, legs, visited, used_exp)
        visited0 = frozenset() if on_exp else frozenset([origin])
        heap = [(hd[start, on_exp], 0.0, tie, start, (origin,), (), visited0, on_exp)]
        best, count = None, 0
        while heap:
            f, t, _, place, nodes, legs, visited, used = heapq.heappop(heap)
            expanded += 1
            if expanded > MAX_PARTIAL_ROUTES:
                raise RouteSearchTooLarge(
                    f"the route search passed {MAX_PARTIAL_ROUTES:,} partial routes by {origin} -> {dest} (max_per_od "
                    f"= {kmax}, max_detour = {detour:g}); lower max_detour (or max_per_od) for a network this large"
                )
            if best is not None and f > best * (1.0 + detour) * (1.0 + 1e-12):
                break  # nothing left can come within max_detour of the fastest
            if place is None:  # a finished route, popped in the order of its free-flow time
                rt = Route(nodes, legs)
                if best is None:
                    best = t
                if count >= kmax:
                    cut.append((rt, t, f"more than max_per_od = {kmax} routes as fast or faster"))
                    break
                kept.append((rt, t))
                count += 1
                continue
            for t2, place2, nodes2, legs2, visited2, used2 in children(t, place, nodes, legs, visited, used):
                if place2 is None:
                    if nodes2[-1] != dest:
                        continue
                    f2 = t2
                else:
                    rest = hd.get((place2, used2))
                    if rest is None:  # dest cannot be reached from there
                        continue
                    f2 = t2 + rest
                tie += 1
                heapq.heappush(heap, (f2, t2, tie, place2, nodes2, legs2, visited2, used2))
    order = {rt: i for i, rt in enumerate(_sorted(sc, [rt for rt, _ in kept]))}
    kept.sort(key=lambda x: order[x[0]])
    cut.sort(key=lambda x: ((region_names + exp_names).index(x[0].origin), x[1]))
    return RouteChoiceSet(tuple(rt for rt, _ in kept), tuple(t for _, t in kept), tuple(cut), (kmax, detour))


#: the route sets of the last scenarios searched, by identity (a scenario is immutable): loading checks the
#: routes and compiling lays them out, one search for both
_SEARCHED: dict[int, tuple[Scenario, tuple[Route, ...]]] = {}
_SEARCHED_MAX = 8


def kept_routes(sc: Scenario) -> list[Route]:
    """The routes of the OD pairs with demand, at most ``[routes] max_per_od`` per pair within ``max_detour`` of
    the fastest (:func:`choose_routes`), in the order of :func:`all_routes`; searched once per scenario object."""
    hit = _SEARCHED.get(id(sc))
    if hit is not None and hit[0] is sc:
        return list(hit[1])
    routes = tuple(choose_routes(sc).routes)
    if len(_SEARCHED) >= _SEARCHED_MAX:
        _SEARCHED.pop(next(iter(_SEARCHED)))
    _SEARCHED[id(sc)] = (sc, routes)
    return list(routes)


def od_routes(routes: list[Route]) -> dict[tuple[str, str], list[Route]]:
    out: dict[tuple[str, str], list[Route]] = {}
    for rt in routes:
        out.setdefault((rt.origin, rt.destination), []).append(rt)
    return out
