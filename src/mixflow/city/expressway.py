"""The expressway of an imported network: its motorway edges in direction chains, and the ramps between it and the
streets.

* A **direction chain** is a maximal run of motorway edges each of which leads to exactly one motorway edge,
  the next one leading back from only it: where motorways merge or split (an interchange) a chain ends.
* A **ramp** is a run of ramp edges (``highway.motorway_link``) between a motorway edge and the streets. Followed
  from a motorway edge's successors through ramp edges, a run that reaches a street is an **off-ramp** (it
  leaves at the end of that motorway edge); followed back from a motorway edge's predecessors, one that is fed
  by a street is an **on-ramp** (it joins at the start of that edge). A run with motorway at both ends and no
  street is an **interchange**, not a ramp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixflow.city.network import MOTORWAY, RAMP, STREET, StreetNetwork

__all__ = ["Ramp", "Expressway", "direction_chains", "find_ramps", "expressways"]


@dataclass(frozen=True)
class Ramp:
    """An on- or off-ramp: the motorway edge it joins (at its start) or leaves (at its end), its ramp edges, and
    the street edges at its other end (those feeding an on-ramp, those an off-ramp leads to)."""

    kind: str  # "on" or "off"
    motorway_edge: int
    ramp_edges: tuple[int, ...]
    street_edges: tuple[int, ...]
    length_m: float  # the longest run of its ramp edges


@dataclass(frozen=True)
class Expressway:
    """One direction chain, its ramps, and where along it (m from its start) each ramp joins or leaves."""

    edges: tuple[int, ...]
    length_m: float
    on_ramps: tuple[tuple[Ramp, float], ...]
    off_ramps: tuple[tuple[Ramp, float], ...]


def direction_chains(net: StreetNetwork) -> list[tuple[int, ...]]:
    """The motorway edges in maximal chains (see the module), each in driving order; longest first."""
    mw = net.kind == MOTORWAY
    msucc = [tuple(j for j in net.succ[i] if mw[j]) for i in range(len(net.edges))]
    mpred = [tuple(j for j in net.pred[i] if mw[j]) for i in range(len(net.edges))]

    def linked(i: int, j: int) -> bool:  # i -> j inside one chain
        return msucc[i] == (j,) and mpred[j] == (i,)

    seen: set[int] = set()
    chains = []
    starts = [i for i in np.flatnonzero(mw) if not (len(mpred[i]) == 1 and linked(mpred[i][0], i))]
    rest = [i for i in np.flatnonzero(mw) if i not in starts]
    for i in [*starts, *rest]:  # (the rest: edges of rings, with no start)
        if i in seen:
            continue
        chain = [i]
        seen.add(i)
        while len(msucc[chain[-1]]) == 1 and linked(chain[-1], msucc[chain[-1]][0]) and msucc[chain[-1]][0] not in seen:
            chain.append(msucc[chain[-1]][0])
            seen.add(chain[-1])
        chains.append(tuple(int(x) for x in chain))
    return sorted(chains, key=lambda c: (-float(net.length_m[list(c)].sum()), c))


def _run(net: StreetNetwork, first: tuple[int, ...], forward: bool) -> tuple[set[int], set[int], set[int]]:
    """From the ramp edges ``first``, every ramp edge reachable through ramp edges (forward or backward), and the
    street and motorway edges at the run's far ends. A ramp edge that reaches a street ends the run there: the
    links beyond it (a turn at the ramp's street end onto the other ramp of the junction) are not this ramp's."""
    nbr = net.succ if forward else net.pred
    ramps, streets, motorways = set(first), set(), set()
    todo = list(first)
    while todo:
        i = todo.pop()
        here = [j for j in nbr[i] if net.kind[j] == STREET]
        streets.update(here)
        for j in nbr[i]:
            k = net.kind[j]
            if k == RAMP and j not in ramps and not here:
                ramps.add(j)
                todo.append(j)
            elif k == MOTORWAY:
                motorways.add(j)
    return ramps, streets, motorways


def _longest(net: StreetNetwork, ramps: set[int]) -> float:
    """The longest path through ``ramps`` (a ramp's length: they form a small DAG; a cycle ends a path)."""
    best: dict[int, float] = {}

    def down(i: int, stack: frozenset) -> float:
        if i in best:
            return best[i]
        nxt = [down(j, stack | {i}) for j in net.succ[i] if j in ramps and j not in stack]
        best[i] = float(net.length_m[i]) + max(nxt, default=0.0)
        return best[i]

    return max((down(i, frozenset()) for i in ramps), default=0.0)


def find_ramps(net: StreetNetwork) -> tuple[list[Ramp], list[tuple[int, ...]]]:
    """The on- and off-ramps (see the module), and the interchanges' ramp edges."""
    out: list[Ramp] = []
    inter: list[tuple[int, ...]] = []
    for m in np.flatnonzero(net.kind == MOTORWAY):
        for kind, nbr, forward in (("off", net.succ, True), ("on", net.pred, False)):
            first = tuple(j for j in nbr[m] if net.kind[j] == RAMP)
            if not first:
                continue
            ramps, streets, _ = _run(net, first, forward)
            if streets:
                out.append(Ramp(kind, int(m), tuple(sorted(ramps)), tuple(sorted(streets)), _longest(net, ramps)))
            elif kind == "off":  # (an interchange is found from both its ends: once)
                inter.append(tuple(sorted(ramps)))
    return out, inter


def expressways(net: StreetNetwork) -> list[Expressway]:
    """Each direction chain with the ramps on it and their positions (m from the chain's start)."""
    ramps, _ = find_ramps(net)
    out = []
    for chain in direction_chains(net):
        starts = np.concatenate([[0.0], np.cumsum(net.length_m[list(chain)])])
        pos = {m: k for k, m in enumerate(chain)}
        on = tuple((r, float(starts[pos[r.motorway_edge]])) for r in ramps if r.kind == "on" and r.motorway_edge in pos)
        off = tuple(
            (r, float(starts[pos[r.motorway_edge] + 1])) for r in ramps if r.kind == "off" and r.motorway_edge in pos
        )
        out.append(Expressway(chain, float(starts[-1]), on, off))
    return out
