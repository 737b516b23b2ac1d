"""The compiled model: the step of :mod:`mixflow.model.reference`, as loops, in numba.

``rollout_serial`` and ``rollout_parallel`` advance P independent copies of the model
(one per row of the state and control arrays) over the demand window; the parallel one
spreads the particles over threads with ``prange``. Both write the final state in
place, the total time spent per particle and, if asked, a per-step record with the
layout of :mod:`mixflow.model.records` (written at the named offsets of ``RecordOffsets``).

One step is a sequence of *stages*, in the order of the paper's sections (see :func:`_step`);
each stage reads the spec ``S`` (:class:`~mixflow.model.tables.KernelTables`: one record table per
index space, ``S.cell[g].slot0``), the particle's state and the work tables of earlier stages, and
fills its own. The work tables are records by index space too (``cell[g].total``, the dtypes
below), allocated once per particle; fewer, wider tables keep fewer pointers live in the loops,
and unsigned index fields skip the negative-index check. Stages are inlined into one compiled
``_one`` per particle, so a batch is still one compiled call; ``_one`` is compiled with
:class:`~mixflow.model.pipeline.KernelCompiler`, which removes the parameter copies that inlining
makes (each would cost a reference count per array passed, every step: see
:mod:`mixflow.model.pipeline`). The equations are those of :mod:`mixflow.model.equations`,
compiled here (a few on scalars, as noted where they are).

The same compiled code runs the compact model the MPC predicts with (:mod:`mixflow.model.compact`: the
vehicles kept by remaining path), whose tables have the same layout; a route's region legs are therefore
read through ``S.route_leg``, since merged legs are no longer a route's own consecutive ones.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mixflow.model import equations as _eq
from mixflow.model.pipeline import KernelCompiler
from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_COMPLETE, LEG_END_ONRAMP
from mixflow.model.tables import BOUNDARY, CELL, EXPRESSWAY, LEG, OD, RAMP, REGION, ROUTE, SLOT, KernelTables

__all__ = ["rollout_serial", "rollout_parallel"]

_MIN_SPEED = _eq.MIN_SPEED
_PHI_MIN = _eq.MIN_ADMITTED


# ---- eqs. (1)-(4), (12), (19) of mixflow.model.equations on scalars. np.minimum / np.maximum compile
# to three compares and three selects (their NaN rule); these give the same value for every input,
# NaN included (a NaN first operand is the result, else a NaN second one), in two compares and a select.
@njit(inline="always")
def _minimum(a, b):
    """np.minimum(a, b) on two floats."""
    return a if a <= b or a != a else b


@njit(inline="always")
def _maximum(a, b):
    """np.maximum(a, b) on two floats."""
    return a if a >= b or a != a else b


@njit(inline="always")
def _send(K, vf, cap):
    """Eqs. (1)-(2), as equations.ctm_sending: min(V_f K, C)."""
    return _minimum(vf * K, cap)


@njit(inline="always")
def _recv(K, w, kj, cap):
    """Eqs. (3)-(4), as equations.ctm_receiving: min(w (K_j - K), C)."""
    return _minimum(w * (kj - K), cap)


@njit(inline="always")
def _mcap(K, cb, kcb, kj, lam):
    """Eq. (12), as equations.merge_capacity: the merge bottleneck's capacity."""
    return _minimum(cb, cb * (1.0 - lam * (K - kcb) / (kj - kcb)))


@njit(inline="always")
def _rrecv(n, cmax, nmax):
    """Eq. (19), as equations.region_receiving: c_max (1 - n / n_max), never below zero."""
    return _maximum(cmax * (1.0 - n / nmax), 0.0)


# ---- work tables of one particle, one record per element of an index space (filled stage by stage
# within a step); besides them three arrays: tt_cum [g + 1], on_cls [o, j], off_cls [f, j] and weight


def _work_record(*fields):
    return np.dtype([(name, np.float64) for name in fields], align=True)


REGION_WORK = _work_record(  # [r]
    "acc",  # n_i, the sum of its legs' n_i^y
    "speed",  # v(n_i), eq. (13)
    "inv_speed",  # 1 / v
    "receiving",  # c_max (1 - n / n_max), eq. (19)
    "entering",  # what wants to enter: u M over its boundaries and its off-ramps' sending flow
    "psi",  # the share of that it admits
    "inflow",  # what it admits (veh/s)
    "origin_want",  # the origin queues of the routes starting in it (veh/s)
    "alpha",  # the share of those admitted, keeping n <= n_max (36)
)
LEG_WORK = _work_record(  # [l]
    "demand",  # n^y v / ATL, eqs. (14)-(17)
    "phi",  # the share of it the leg's exit admits (1: trips that end)
    "dn",  # dn^y / dt, eq. (18)
    "time",  # its travel time: ATL / v (21), or ATL / (v phi) when queue-aware
)
BOUNDARY_WORK = _work_record(  # [b]
    "demand",  # u M: the perimeter-controlled demand of the legs leaving over it, eq. (19)
    "admitted",  # u psi: the share of M that crosses
)
CELL_WORK = _work_record(  # [g]
    "total",  # K, the sum over classes
    "sending",  # sigma, eqs. (1), (12)
    "receiving",  # delta, eq. (3)
    "room",  # delta less what its on-ramp merges, eq. (8)
    "tt",  # L_s / V, eqs. (11), (24)
)
SLOT_WORK = _work_record(  # [s]
    "density",  # K^y of the slot's class in its cell
    "flow",  # Q^y leaving the cell
)
ONRAMP_WORK = _work_record(  # [o]
    "total",  # K
    "sending",  # sigma, eq. (2)
    "receiving",  # delta, eq. (4)
    "tt",  # TT^r, eq. (22)
    "demand",  # F: what the region's legs send to it, eqs. (16)-(17)
    "admitted",  # the share of F it takes, eq. (20)
    "flow",  # eta Q, eqs. (5)-(6)
)
OFFRAMP_WORK = _work_record(  # [f]
    "total",  # K
    "sending",  # sigma
    "receiving",  # delta
    "tt",  # TT^r, eq. (23)
)
ROUTE_WORK = _work_record(  # [y]
    "time",  # T_y, eqs. (21)-(31)
    "share",  # the actual choice theta-bar, eq. (33)
    "q",  # q^y, eq. (34)
    "entry",  # S^y into the first cell, eq. (9) (routes starting upstream)
    "admit",  # what leaves its origin queue this step (veh/s)
)
EXPRESSWAY_WORK = _work_record(  # [e]
    "entry_share",  # the share of its origin queues the first cell takes, eq. (9)
    "outflow",  # what leaves its downstream end
)


@njit(inline="always")
def _ctt(length, K, inv_vf, w, kj):
    """Eqs. (11), (22)-(24) on scalars: L / V with V = min(V_f, w (K_j - K) / K), one division.

    As :func:`mixflow.model.equations.cell_travel_time`, the speed of a jammed cell is floored at
    ``MIN_SPEED`` so that its time stays finite.
    """
    return length * min(max(inv_vf, K / max(w * (kj - K), 1e-300)), 1.0 / _MIN_SPEED)


@njit(inline="always")
def _v(n, vf, ncr, xi, gamma):
    """Eq. (13) on scalars (as equations.mfd_speed), skipping the power when gamma = 1."""
    x = max(n, 0.0) / ncr
    if gamma != 1.0:
        x = x**gamma
    return vf * np.exp(-xi * x)


@njit(inline="always")
def _fifo(demand, supply):
    """The share of ``demand`` that ``supply`` admits: min(1, supply / demand)."""
    return supply / demand if demand > supply else 1.0


@njit(inline="always")
def _work(S, n_onramp_cls, n_offramp_cls):
    """Allocate one particle's work arrays (once: nothing is allocated inside the step loop)."""
    nR, nLeg, nB = S.region.shape[0], S.leg.shape[0], S.boundary.shape[0]
    nE, nC, nS = S.exp.shape[0], S.cell.shape[0], S.slot.shape[0]
    nOn, nOff, nY = S.onramp.shape[0], S.offramp.shape[0], S.route.shape[0]
    e = np.empty
    return (
        e(nR, REGION_WORK),
        e(nLeg, LEG_WORK),
        e(nB, BOUNDARY_WORK),
        e(nC, CELL_WORK),
        e(nC + 1),  # tt_cum: the cumulative cell times, a stretch's time is a difference
        e(nS, SLOT_WORK),
        e(nOn, ONRAMP_WORK),
        e((nOn, n_onramp_cls)),  # on_cls [o, j]: eta Q^y
        e(nOff, OFFRAMP_WORK),
        e((nOff, n_offramp_cls)),  # off_cls [f, j]: Q^y discharged into the region, eq. (7)
        e(nY, ROUTE_WORK),
        e(S.max_routes),  # weight: the logit weights of one OD, eq. (32)
        e(nE, EXPRESSWAY_WORK),
    )


# ---------------------------------------------------------------- III-B, III-A: the state at k
@njit(inline="always")
def _region_speeds(S, n, reg):
    """Eq. (13): each region's accumulation n_i = sum of its legs' n_i^y, and its speed v(n_i)."""
    for r in range(reg.shape[0]):
        reg[r].acc = 0.0
    for lg in range(n.shape[0]):
        reg[S.leg[lg].region].acc += n[lg]
    for r in range(reg.shape[0]):
        R = S.region[r]
        v = _v(reg[r].acc, R.vf, R.ncr, R.xi, R.gamma)
        reg[r].speed = v
        reg[r].inv_speed = 1.0 / v


@njit(inline="always")
def _mainline_cells(S, slot, cell, tt_cum):
    """Eqs. (1), (3), (12): each mainline cell's density, sending flow (the merge bottleneck's
    capacity drop at on-ramp cells) and receiving flow; eqs. (11), (24): its travel time."""
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        vf, w, kj, c1, ls = x.vf1, x.w1, x.kj1, x.c1, x.ls
        inv_vf = 1.0 / vf
        bottleneck = x.bottleneck == 1
        for g in range(x.first, x.end):
            c = S.cell[g]
            K = 0.0
            for sl in range(c.slot0, c.slot1):
                K += slot[sl].density
            cell[g].total = K
            cap = c1
            if bottleneck and c.onramp >= 0:
                cap = _mcap(K, x.cb, x.kcb, kj, x.lam)
            cell[g].sending = _send(K, vf, cap)
            delta = _recv(K, w, kj, c1)
            cell[g].receiving = delta
            cell[g].room = delta
            cell[g].tt = _ctt(ls, K, inv_vf, w, kj)
    tt_cum[0] = 0.0
    for g in range(cell.shape[0]):
        tt_cum[g + 1] = tt_cum[g] + cell[g].tt


@njit(inline="always")
def _ramp_cells(S, Kon, Koff, onr, offr):
    """Eqs. (2), (4) and their off-ramp counterparts: each ramp cell's density, sending and
    receiving flow; eqs. (22), (23): its travel time."""
    for o in range(onr.shape[0]):
        K = 0.0
        for j in range(Kon.shape[1]):
            K += Kon[o, j]
        onr[o].total = K
        rp = S.onramp[o]
        onr[o].sending = _send(K, rp.vf, rp.c)
        onr[o].receiving = _recv(K, rp.w, rp.kj, rp.c)
        onr[o].tt = _ctt(rp.lr, K, 1.0 / rp.vf, rp.w, rp.kj)
    for f in range(offr.shape[0]):
        K = 0.0
        for j in range(Koff.shape[1]):
            K += Koff[f, j]
        offr[f].total = K
        rp = S.offramp[f]
        offr[f].sending = _send(K, rp.vf, rp.c)
        offr[f].receiving = _recv(K, rp.w, rp.kj, rp.c)
        offr[f].tt = _ctt(rp.lr, K, 1.0 / rp.vf, rp.w, rp.kj)


# ---------------------------------------------------------------- III-B: what the region exits admit
@njit(inline="always")
def _leg_exit_demand(S, n, reg, leg, bnd, onr):
    """Eqs. (14)-(17): each leg's exit demand (n^y / n) P(n) / ATL = n^y v / ATL, summed per
    boundary direction (M, before perimeter control) and per on-ramp (F)."""
    for b in range(bnd.shape[0]):
        bnd[b].demand = 0.0
    for o in range(onr.shape[0]):
        onr[o].demand = 0.0
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        m = n[lg] * reg[L.region].speed * L.inv_atl
        leg[lg].demand = m
        end = L.end
        if end == LEG_END_BOUNDARY:
            bnd[L.exit].demand += m
        elif end == LEG_END_ONRAMP:
            onr[L.exit].demand += m


@njit(inline="always")
def _exit_admission(S, ctrl, Koff, reg, leg, bnd, onr, offr, off_cls):
    """Eqs. (19)-(20): what each region exit admits. An on-ramp takes F up to its receiving flow
    (20); a region takes the perimeter-controlled u M over its boundaries and its off-ramps'
    discharge up to c_max (1 - n / n_max) (19), the same share psi of each. Sets the share
    phi of its exit demand each leg's exit admits."""
    u0 = S.ctrl_u_start
    for o in range(onr.shape[0]):
        onr[o].admitted = _fifo(onr[o].demand, onr[o].receiving)
    for r in range(reg.shape[0]):
        reg[r].receiving = _rrecv(reg[r].acc, S.region[r].cmax, S.region[r].nmax)
        reg[r].entering = 0.0
        reg[r].inflow = 0.0
    for b in range(bnd.shape[0]):
        bnd[b].demand *= ctrl[u0 + b]
        reg[S.boundary[b].to].entering += bnd[b].demand
    for f in range(offr.shape[0]):
        reg[S.offramp[f].region].entering += offr[f].sending
    for r in range(reg.shape[0]):
        reg[r].psi = _fifo(reg[r].entering, reg[r].receiving)
    for b in range(bnd.shape[0]):
        to = S.boundary[b].to
        psi = reg[to].psi
        bnd[b].admitted = ctrl[u0 + b] * psi
        reg[to].inflow += bnd[b].demand * psi
    for f in range(offr.shape[0]):  # eq. (7): the off-ramp's outflow, by class
        r = S.offramp[f].region
        if offr[f].total > 0.0:
            ratio = offr[f].sending * reg[r].psi / offr[f].total
            for j in range(Koff.shape[1]):
                off_cls[f, j] = ratio * Koff[f, j]
            reg[r].inflow += offr[f].sending * reg[r].psi
        else:
            for j in range(Koff.shape[1]):
                off_cls[f, j] = 0.0
    queue_aware = S.tt_queue_aware == 1
    for lg in range(leg.shape[0]):
        L = S.leg[lg]
        if L.end == LEG_END_BOUNDARY:
            phi = bnd[L.exit].admitted
        elif L.end == LEG_END_ONRAMP:
            phi = onr[L.exit].admitted
        else:
            phi = 1.0
        leg[lg].phi = phi
        # (21), for the route times: ATL / v, or ATL / (v phi) in the queue-aware reading (docs/model.md:
        # the leg's vehicles leave at phi of the MFD rate)
        if queue_aware:
            leg[lg].time = L.atl * reg[L.region].inv_speed / max(phi, _PHI_MIN)
        else:
            leg[lg].time = L.atl * reg[L.region].inv_speed


# ---------------------------------------------------------------- IV: route choice
@njit(inline="always")
def _route_times(S, reg, leg, tt_cum, onr, offr, route):
    """Eqs. (21)-(31): the travel time of every route of an OD pair with a choice. A region leg
    takes ATL / v (21), or ATL / (v phi) in the queue-aware reading (docs/model.md); an expressway
    leg its on-ramp (22), its mainline cells (24, a sum over cells) and its off-ramp (23)."""
    for d in range(S.od.shape[0]):
        od = S.od[d]
        if od.nroutes == 1:
            continue
        for y in range(od.route0, od.route0 + od.nroutes):
            rt = S.route[y]
            t = 0.0
            for i in range(rt.leg0, rt.leg0 + rt.nlegs):
                t += leg[S.route_leg[i]].time  # (21), its legs' times set by _exit_admission
            if rt.exp >= 0:
                t += tt_cum[rt.exp_b + 1] - tt_cum[rt.exp_a]
                if rt.onramp >= 0:
                    t += onr[rt.onramp].tt
                if rt.offramp >= 0:
                    t += offr[rt.offramp].tt
            route[y].time = t


@njit(inline="always")
def _route_choice(S, ctrl, dem_k, mu, eps, route, w):
    """Eqs. (32)-(34): the logit shares theta (32), the guidance theta-hat by stick breaking of the
    guidance variables, the actual choice theta + eps (theta-hat - theta) (33), the split q (34)."""
    g0 = S.ctrl_g_start
    for d in range(S.od.shape[0]):
        m = int(S.od[d].nroutes)
        y0 = int(S.od[d].route0)
        if m == 1:
            route[y0].share = 1.0
            route[y0].q = dem_k[d]
            continue
        tmin = np.inf
        for y in range(y0, y0 + m):
            if route[y].time < tmin:
                tmin = route[y].time
        zs = 0.0
        for jj in range(m):
            dt = route[y0 + jj].time - tmin
            z = np.exp(-mu * dt) if dt > 0.0 else 1.0  # the fastest route's weight is 1
            w[jj] = z
            zs += z
        rest = 1.0
        goff = g0 + S.od[d].goff
        for jj in range(m):
            if jj < m - 1:
                hat = rest * ctrl[goff + jj]
                rest -= hat
            else:
                hat = rest
            th = w[jj] / zs
            share = th + eps[d] * (hat - th)
            route[y0 + jj].share = share
            route[y0 + jj].q = share * dem_k[d]


@njit(inline="always")
def _time_spent(S, n, queue, cell, onr, offr):
    """Eq. (35)'s term of this step: T_s times the vehicles inside and queued at their origins."""
    inside = 0.0
    for lg in range(n.shape[0]):
        inside += n[lg]
    for g in range(cell.shape[0]):
        inside += cell[g].total * S.cell[g].ls
    for o in range(onr.shape[0]):
        inside += onr[o].total * S.onramp[o].lr
    for f in range(offr.shape[0]):
        inside += offr[f].total * S.offramp[f].lr
    queued = 0.0
    for y in range(queue.shape[0]):
        queued += queue[y]
    return S.ts * (inside + queued)


@njit(inline="always")
def _join_queues(S, queue, route):
    """The demand q^y of the step joins its route's origin queue; returns what was generated."""
    gen = 0.0
    for y in range(queue.shape[0]):
        queue[y] += route[y].q * S.ts
        gen += route[y].q * S.ts
    return gen


# ---------------------------------------------------------------- III-A: expressway flows
@njit(inline="always")
def _onramp_merge(S, ctrl, Kon, onr, on_cls, cell):
    """Eqs. (5)-(6): each on-ramp sends min(sigma, delta of its cell) times eta, by class; what it
    sends is taken off the room its cell leaves the upstream cell, eq. (8)."""
    eta0 = S.ctrl_eta_start
    for o in range(onr.shape[0]):
        g = S.onramp[o].cell
        Q = min(onr[o].sending, cell[g].receiving) * ctrl[eta0 + o]
        onr[o].flow = Q
        cell[g].room -= Q
        ratio = Q / onr[o].total if onr[o].total > 0.0 else 0.0
        for j in range(Kon.shape[1]):
            on_cls[o, j] = ratio * Kon[o, j]


@njit(inline="always")
def _mainline_flows(S, slot, cell, offr):
    """Eqs. (1), (8) with FIFO diverges: a cell sends sigma, shared by class in proportion to
    density; if the next cell's room (8) or its off-ramp's receiving flow cannot take its part,
    every class of the cell is held back by the same factor (first in, first out)."""
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        last = x.last
        for g in range(x.first, x.end):
            c = S.cell[g]
            s0, s1 = c.slot0, c.slot1
            if cell[g].total <= 0.0:
                for sl in range(s0, s1):
                    slot[sl].flow = 0.0
                continue
            ratio = cell[g].sending / cell[g].total
            leaving = 0.0  # to the off-ramp
            going_on = 0.0  # to the next cell
            for sl in range(s0, s1):
                q = ratio * slot[sl].density
                slot[sl].flow = q
                if S.slot[sl].offramp_cls >= 0:
                    leaving += q
                else:
                    going_on += q
            p = 1.0
            if g != last:
                p = min(p, _fifo(going_on, cell[g + 1].room))
            f = c.offramp
            if f >= 0:
                p = min(p, _fifo(leaving, offr[f].receiving))
            if p < 1.0:
                for sl in range(s0, s1):
                    slot[sl].flow *= p


@njit(inline="always")
def _upstream_entry(S, queue, cell, route, exw):
    """Eq. (9): the routes starting at a direction's upstream end enter its first cell from their
    queues, the same share of each, up to the cell's room."""
    ts = S.ts
    for y in range(route.shape[0]):
        route[y].entry = 0.0
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        y0, y1 = x.orig_route0, x.orig_route1
        want = 0.0
        for y in range(y0, y1):
            want += queue[y] / ts
        a = _fifo(want, cell[x.first].room)
        exw[e].entry_share = a
        for y in range(y0, y1):
            route[y].entry = queue[y] / ts * a


# ---------------------------------------------------------------- III-B: region flows
@njit(inline="always")
def _origin_admission(S, queue, reg, route):
    """Origin admission: a region takes its routes' origin queues while there is room left after
    this step's transfers into it, so that n <= n_max (36); the same share alpha of each."""
    ts = S.ts
    for r in range(reg.shape[0]):
        reg[r].origin_want = 0.0
    for y in range(queue.shape[0]):
        r = S.route[y].origin_region
        if r >= 0:
            reg[r].origin_want += queue[y] / ts
    for r in range(reg.shape[0]):
        space = max(S.region[r].nmax - reg[r].acc - ts * reg[r].inflow, 0.0) / ts
        reg[r].alpha = _fifo(reg[r].origin_want, space)
    for y in range(queue.shape[0]):
        r = S.route[y].origin_region
        route[y].admit = queue[y] / ts * reg[r].alpha if r >= 0 else route[y].entry


# ---------------------------------------------------------------- the updates
@njit(inline="always")
def _update_regions(S, n, Kon, queue, reg, leg, bnd, onr, off_cls, route, exw):
    """Eq. (18): n^y += T_s (what enters - what leaves) per leg. A leg loses its trips completed
    (14), the admitted share of its transfers over a boundary (15), (19) (into the next leg) or
    onto an on-ramp (16), (17), (20) (into the ramp's class, the inflow of eq. (6)); it gains its
    origin queue's admission or an off-ramp's discharge (7). Returns the trips completed (veh/s)."""
    ts = S.ts
    done = 0.0
    for lg in range(n.shape[0]):
        leg[lg].dn = 0.0
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        out = leg[lg].demand
        end = L.end
        if end == LEG_END_COMPLETE:
            done += out
        elif end == LEG_END_BOUNDARY:
            out *= bnd[L.exit].admitted
            leg[L.next].dn += out
        else:
            o = L.exit
            out *= onr[o].admitted
            Kon[o, L.onramp_cls] += out * ts / S.onramp[o].lr  # (6) inflow
        leg[lg].dn -= out
    for y in range(queue.shape[0]):
        rt = S.route[y]
        lg = rt.first_leg
        if lg >= 0:
            leg[lg].dn += route[y].admit
            queue[y] *= 1.0 - reg[rt.origin_region].alpha  # exactly empty when all is admitted
        elif rt.origin_exp >= 0:
            queue[y] *= 1.0 - exw[rt.origin_exp].entry_share
    for f in range(S.offramp.shape[0]):
        for j in range(S.offramp[f].ncls):
            leg[S.f_cls_leg[f, j]].dn += off_cls[f, j]
    for lg in range(n.shape[0]):
        n[lg] += ts * leg[lg].dn  # (18)
    return done


@njit(inline="always")
def _update_expressway(S, Kon, Koff, slot, on_cls, off_cls, route, exw, done):
    """Eqs. (6), (7), (10): the ramps' and mainline cells' densities, class by class: off-ramp
    discharge (7), metered on-ramp outflow merging into its cell (6), (10), cell to cell and cell
    to off-ramp (10), (7), upstream entry (9). Returns what left the network (veh/s)."""
    ts = S.ts
    for f in range(S.offramp.shape[0]):
        lr = S.offramp[f].lr
        for j in range(S.offramp[f].ncls):
            Koff[f, j] -= off_cls[f, j] * ts / lr  # (7) outflow
    for o in range(S.onramp.shape[0]):
        rp = S.onramp[o]
        for j in range(rp.ncls):
            q = on_cls[o, j]
            Kon[o, j] -= q * ts / rp.lr  # (6) metered outflow
            slot[S.o_cls_slot[o, j]].density += q * ts / rp.ls  # (10) merge inflow
    exited = done
    for e in range(S.exp.shape[0]):
        c = S.cell[S.exp[e].last]
        s = 0.0
        for sl in range(c.slot0, c.slot1):
            s += slot[sl].flow
        exw[e].outflow = s
        exited += s
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        fac = ts / x.ls
        lr = x.lr
        for g in range(x.first, x.end):
            c = S.cell[g]
            f = c.offramp
            for sl in range(c.slot0, c.slot1):
                q = slot[sl].flow
                slot[sl].density -= q * fac
                j = S.slot[sl].offramp_cls
                nxt = S.slot[sl].next
                if j >= 0:
                    Koff[f, j] += q * ts / lr  # (7) inflow
                elif nxt >= 0:
                    slot[nxt].density += q * fac  # (10)
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        for y in range(x.orig_route0, x.orig_route1):
            slot[S.route[y].first_slot].density += route[y].entry * ts / x.ls  # (9), (10)
    return exited


# ---------------------------------------------------------------- the record
@njit(inline="always")
def _record_state(S, ro, rk, n, queue, reg, leg, cell, onr, offr, route, tts_k):
    """The record's state at k: accumulations, densities, origin queues, the shares chosen, the
    step's TTS and what each region exit holds back, n (1 - phi) on the legs to it."""
    for i in range(rk.shape[0]):
        rk[i] = 0.0
    for r in range(reg.shape[0]):
        rk[ro.region_acc + r] = reg[r].acc
    for g in range(cell.shape[0]):
        rk[ro.exp_acc + S.cell[g].exp] += cell[g].total * S.cell[g].ls
        rk[ro.density + g] = cell[g].total * 1000.0
    for o in range(onr.shape[0]):
        rk[ro.ramp_acc + S.onramp[o].exp] += onr[o].total * S.onramp[o].lr
    for f in range(offr.shape[0]):
        rk[ro.ramp_acc + S.offramp[f].exp] += offr[f].total * S.offramp[f].lr
    for y in range(queue.shape[0]):
        rk[ro.queue + S.route[y].origin_node] += queue[y]
    i = ro.share
    for d in range(S.od.shape[0]):
        od = S.od[d]
        if od.nroutes > 1:
            for y in range(od.route0, od.route0 + od.nroutes):
                rk[i] = route[y].share
                i += 1
    rk[ro.tts] = tts_k
    n_onramps = onr.shape[0]
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        if L.end == LEG_END_ONRAMP:
            rk[ro.held + L.exit] += n[lg] * (1.0 - leg[lg].phi)
        elif L.end == LEG_END_BOUNDARY:
            rk[ro.held + n_onramps + L.exit] += n[lg] * (1.0 - leg[lg].phi)


@njit(inline="always")
def _record_flows(S, ro, rk, leg, bnd, onr, exw):
    """The record's flows during [k, k+1): per region its trips completed and M (14)-(15) and F
    (16)-(17), per boundary direction and on-ramp what crossed, per direction its outflow."""
    for lg in range(leg.shape[0]):
        L = S.leg[lg]
        out = leg[lg].demand
        end = L.end
        r = L.region
        if end == LEG_END_COMPLETE:
            rk[ro.region_done + r] += out
            rk[ro.region_M + r] += out
        elif end == LEG_END_BOUNDARY:
            b = L.exit
            out *= bnd[b].admitted
            rk[ro.region_M + r] += out
            rk[ro.boundary_flow + b] += out
        else:
            out *= onr[L.exit].admitted
            rk[ro.region_F + r] += out
    for o in range(onr.shape[0]):
        rk[ro.onramp_flow + o] = onr[o].flow
    for e in range(exw.shape[0]):
        rk[ro.exp_out + e] = exw[e].outflow


@njit(inline="always")
def _conservation_error(S, n, Kon, Koff, queue, cum, slot):
    """Entered - exited - inside - queued after the update (recorded runs): 0 up to rounding."""
    inside = 0.0
    for lg in range(n.shape[0]):
        inside += n[lg]
    for sl in range(slot.shape[0]):
        inside += slot[sl].density * S.cell[S.slot[sl].cell].ls
    for o in range(Kon.shape[0]):
        lr = S.onramp[o].lr
        for j in range(Kon.shape[1]):
            inside += Kon[o, j] * lr
    for f in range(Koff.shape[0]):
        lr = S.offramp[f].lr
        for j in range(Koff.shape[1]):
            inside += Koff[f, j] * lr
    queued = 0.0
    for y in range(queue.shape[0]):
        queued += queue[y]
    return cum[0] - cum[1] - inside - queued


# ---------------------------------------------------------------- one step, one particle
@njit(inline="always")
def _step(
    S, ro, n, Kon, Koff, queue, cum, ctrl, dem_k, mu, eps, record, rk,
    reg, leg, bnd, cell, tt_cum, slot, onr, on_cls, offr, off_cls, route, weight, exw,
):  # fmt: skip
    """Advance one particle by one step T_s in place (all flows from the state at k, then applied);
    return (its TTS term, the conservation error after the step or 0 when not recording)."""
    _region_speeds(S, n, reg)  # III-B
    _mainline_cells(S, slot, cell, tt_cum)  # III-A
    _ramp_cells(S, Kon, Koff, onr, offr)
    _leg_exit_demand(S, n, reg, leg, bnd, onr)  # III-B
    _exit_admission(S, ctrl, Koff, reg, leg, bnd, onr, offr, off_cls)
    _route_times(S, reg, leg, tt_cum, onr, offr, route)  # IV
    _route_choice(S, ctrl, dem_k, mu, eps, route, weight)
    tts_k = _time_spent(S, n, queue, cell, onr, offr)  # V-A, with the state at k
    if record:
        _record_state(S, ro, rk, n, queue, reg, leg, cell, onr, offr, route, tts_k)
    generated = _join_queues(S, queue, route)
    _onramp_merge(S, ctrl, Kon, onr, on_cls, cell)  # III-A
    _mainline_flows(S, slot, cell, offr)
    _upstream_entry(S, queue, cell, route, exw)
    _origin_admission(S, queue, reg, route)  # III-B
    done = _update_regions(S, n, Kon, queue, reg, leg, bnd, onr, off_cls, route, exw)
    exited = _update_expressway(S, Kon, Koff, slot, on_cls, off_cls, route, exw, done)
    cum[0] += generated
    cum[1] += S.ts * exited
    err = 0.0
    if record:
        _record_flows(S, ro, rk, leg, bnd, onr, exw)
        err = _conservation_error(S, n, Kon, Koff, queue, cum, slot)
        rk[ro.cons_err] = err
    return tts_k, err


@njit(cache=True, error_model="numpy", pipeline_class=KernelCompiler)
def _one(S, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec):
    """Advance one particle over ``dem.shape[0]`` steps in place; return (TTS veh*s, max |conservation error|)."""
    # unpacked once: unpacking a tuple of arrays in the step loop costs a reference per array
    reg, leg, bnd, cell, tt_cum, slot, onr, on_cls, offr, off_cls, route, weight, exw = _work(
        S, Kon.shape[1], Koff.shape[1]
    )
    for sl in range(S.slot.shape[0]):  # gather the dense state into slots
        slot[sl].density = K[S.slot[sl].cell, S.slot[sl].cls]
    n_ctrl_steps = ctrl.shape[0]
    tts = 0.0
    maxerr = 0.0
    for k in range(dem.shape[0]):
        kc = min(k // spc, n_ctrl_steps - 1)
        rk = rec[k] if record else rec[0]
        tts_k, err = _step(
            S, ro, n, Kon, Koff, queue, cum, ctrl[kc], dem[k], mu, eps, record, rk,
            reg, leg, bnd, cell, tt_cum, slot, onr, on_cls, offr, off_cls, route, weight, exw,
        )  # fmt: skip
        tts += tts_k
        if not abs(err) <= maxerr and maxerr == maxerr:  # NaN sticks: it must not pass as 0
            maxerr = abs(err)
    for sl in range(S.slot.shape[0]):  # scatter the slots back into the dense state
        K[S.slot[sl].cell, S.slot[sl].cls] = slot[sl].density
    return tts, maxerr


@njit(inline="always")
def _records(T):
    """The tables of :func:`mixflow.model.tables.kernel_arguments` with their bytes viewed as records again."""
    return KernelTables(
        T.ts, T.tt_queue_aware, T.ctrl_u_start, T.ctrl_eta_start, T.ctrl_g_start,
        T.region.view(REGION), T.leg.view(LEG), T.boundary.view(BOUNDARY), T.exp.view(EXPRESSWAY),
        T.cell.view(CELL), T.slot.view(SLOT), T.onramp.view(RAMP), T.offramp.view(RAMP), T.route.view(ROUTE),
        T.od.view(OD), T.o_cls_slot, T.f_cls_leg, T.max_routes, T.route_leg,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def rollout_serial(T, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """Advance every particle (row) in turn. State arrays are updated in place."""
    S = _records(T)
    for p in range(n.shape[0]):
        tts[p], err[p] = _one(
            S, ro, n[p], K[p], Kon[p], Koff[p], queue[p], cum[p], ctrl[p], spc, dem, mu, eps, record, rec[p]
        )


@njit(cache=True, parallel=True, error_model="numpy")
def rollout_parallel(T, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """As :func:`rollout_serial`, the particles spread over threads."""
    S = _records(T)
    for p in prange(n.shape[0]):
        tts[p], err[p] = _one(
            S, ro, n[p], K[p], Kon[p], Koff[p], queue[p], cum[p], ctrl[p], spc, dem, mu, eps, record, rec[p]
        )
