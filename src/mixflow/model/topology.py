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
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mixflow.scenario import Scenario

__all__ = ["RegionLeg", "ExpresswayLeg", "Route", "enumerate_routes", "od_routes", "routes_with_demand"]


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


def enumerate_routes(sc: Scenario) -> list[Route]:
    """All routes allowed by the rules above, ordered by origin, destination, length."""
    region_names = [r.name for r in sc.regions]
    exp_names = [e.name for e in sc.expressways]
    adj: dict[str, list[str]] = {r: [] for r in region_names}
    for b in sc.boundaries:
        a, c = b.regions
        adj[a].append(c)
        adj[c].append(a)
    for r in adj:
        adj[r].sort(key=region_names.index)
    exps = {e.name: e for e in sc.expressways}
    ramps = {
        e.name: sorted(
            [(rp.cell, rp.region, "on") for rp in e.on_ramps] + [(rp.cell, rp.region, "off") for rp in e.off_ramps]
        )
        for e in sc.expressways
    }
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

    order = {n: i for i, n in enumerate(region_names + exp_names)}
    found.sort(key=lambda rt: (order[rt.origin], order[rt.destination], len(rt.nodes), [order[n] for n in rt.nodes]))
    return found


def od_routes(routes: list[Route]) -> dict[tuple[str, str], list[Route]]:
    out: dict[tuple[str, str], list[Route]] = {}
    for rt in routes:
        out.setdefault((rt.origin, rt.destination), []).append(rt)
    return out


def routes_with_demand(sc: Scenario) -> list[Route]:
    """The routes of the OD pairs that have demand, in :func:`enumerate_routes` order."""
    ods = {(d.origin, d.destination) for d in sc.demand}
    return [rt for rt in enumerate_routes(sc) if (rt.origin, rt.destination) in ods]
