"""The scenario's initial state loaded into SUMO as vehicles at t = 0 (the plant's docstring says how)."""

from __future__ import annotations

import numpy as np

from mixflow.model.spec import NetworkSpec
from mixflow.model.topology import ExpresswayLeg
from mixflow.plants.sumo.routes import Routes

__all__ = ["MESO_SEGMENT_M", "insert_initial", "largest_remainder"]

MESO_SEGMENT_M = 98.0  # meso's segment length (SUMO's default)


def largest_remainder(x: np.ndarray, total: int) -> np.ndarray:
    """Non-negative integers proportional to ``x`` that sum to ``total``."""
    x = np.maximum(np.asarray(x, float), 0.0)
    if total <= 0 or x.sum() <= 0:
        return np.zeros(len(x), dtype=np.int64)
    q = x / x.sum() * total
    n = np.floor(q).astype(np.int64)
    rest = total - int(n.sum())
    if rest > 0:
        n[np.argsort(-(q - n), kind="stable")[:rest]] += 1
    return n


def insert_initial(tc, spec: NetworkSpec, lay, mode: str, routes: Routes, add, random_street, rng) -> None:
    """Add the initial state's vehicles: each region leg's share of its region's initial accumulation on random
    streets (in proportion to their lane length), each mainline cell's vehicles on its lanes, evenly spaced;
    ``add(vid, rid, y, origin_node, lane=, pos=)`` adds one, ``random_street(region, rng, avoid=)`` draws one."""
    from mixflow.model.state import initial_state

    A = spec.arrays
    nR = len(spec.region_names)
    st = initial_state(spec)
    nr0 = spec.initial["region_veh"]
    placed: dict[str, list[tuple[int, int, str | None, int, int | None]]] = {}  # edge -> vehicles
    # region legs
    for r, region in enumerate(spec.region_names):
        legs = np.flatnonzero(A.leg_region == r)
        if len(legs) == 0:
            continue
        counts = largest_remainder(st.n[0, legs], round(float(nr0[r])))
        node = spec.origin_nodes.index(region) if region in spec.origin_nodes else 0
        streets = list(lay.regions[region].edges)
        room = np.array([tc.lane.getLength(f"{e}_0") * tc.edge.getLaneNumber(e) for e in streets])
        room = room / room.sum()  # streets drawn in proportion to their lane length
        for lg, m in zip(legs, counts, strict=True):
            y = int(A.leg_route[lg])
            li = routes.leg_index(y, int(lg))
            for j in rng.choice(len(streets), size=int(m), p=room):
                e = streets[int(j)]
                dest = random_street(region, rng, avoid=e) if routes.dest_code(y) < nR else None
                placed.setdefault(e, []).append((y, li, dest, node, None))
    # mainline cells
    for g in range(len(A.g_exp)):
        e = int(A.g_exp[g])
        name = spec.expressway_names[e]
        total = round(float(spec.initial["density_veh_m"][e] * A.e_ls[e]))
        cls = [c for c in range(int(A.e_ncls[e])) if A.y_exp_a[A.c_route[e, c]] <= g <= A.y_exp_b[A.c_route[e, c]]]
        if total <= 0 or not cls:
            continue
        w = st.K[0, g, cls]
        counts = largest_remainder(w if w.sum() > 0 else np.ones(len(cls)), total)
        edge = lay.carriageways[name].edges[g - int(A.e_first[e])]
        node = spec.origin_nodes.index(name) if name in spec.origin_nodes else 0
        for c, m in zip(cls, counts, strict=True):
            y = int(A.c_route[e, c])
            li = next(i for i, leg in enumerate(spec.routes[y].legs) if isinstance(leg, ExpresswayLeg))
            for _ in range(int(m)):
                dest = random_street(spec.routes[y].destination, rng) if routes.dest_code(y) < nR else None
                placed.setdefault(edge, []).append((y, li, dest, node, g - int(A.e_first[e]) + 1))
    k = 0
    for edge, vehs in placed.items():
        lanes = tc.edge.getLaneNumber(edge)
        length = tc.lane.getLength(f"{edge}_0")
        kind = lay.edge_kind.get(edge, ("", ""))[0]
        lane0, nl = 0, lanes
        if kind == "cell":
            cw = lay.carriageways[lay.edge_kind[edge][1]]
            lane0, nl = lanes - cw.lanes, cw.lanes  # the mainline lanes (acceleration lanes are the rightmost)
        per_lane = -(-len(vehs) // nl)
        pos_of = [(i // nl + 0.5) * length / per_lane for i in range(len(vehs))]
        # evenly spaced, over the lanes. Micro: the ones furthest downstream first, so that each follows a
        # vehicle already there (it inserts a vehicle only where the one behind can still brake). Meso: one
        # vehicle per segment in turn, since a vehicle its segment cannot take holds back the rest of the edge
        order = list(reversed(range(len(vehs))))
        if mode == "meso":
            seg = [int(x // MESO_SEGMENT_M) for x in pos_of]
            rank = [sum(1 for j in range(i) if seg[j] == seg[i]) for i in range(len(vehs))]
            order.sort(key=lambda i: (rank[i], -pos_of[i]))
        for i in order:
            y, li, dest, node, cell = vehs[i]
            rid = routes.route_id(y, li, edge, dest, cell)
            pos = pos_of[i]
            add(f"i{k}", rid, y, node, lane=str(lane0 + i % nl), pos=f"{min(pos, length - 0.1):.2f}")
            k += 1
