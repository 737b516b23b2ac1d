"""The compiled model: the step of :mod:`mixflow.model.reference`, as loops, in numba.

``rollout_serial`` and ``rollout_parallel`` advance P independent copies of the model
(one per row of the state and control arrays) over the demand window; the parallel one
spreads the particles over threads with ``prange``. Both write the final state in
place, the total time spent per particle and, if asked, a per-step record with the
layout of :mod:`mixflow.model.records` (written at the named offsets of ``RecordOffsets``).

One step is a sequence of *stages*, in the order of the paper's sections (see :func:`_step`);
each stage reads the spec ``S`` (:class:`~mixflow.model.spec.SpecArrays`), the particle's state
and the work arrays of earlier stages, and fills its own. The work arrays are grouped by
what they index (regions, legs, cells, ...) in the namedtuples below, allocated once per
particle. Stages are inlined into one compiled ``_one`` per particle, so a batch is still
one compiled call; ``_one`` is compiled with :class:`~mixflow.model.pipeline.KernelCompiler`,
which removes the parameter copies that inlining makes (each would cost a reference count per
array of ``S`` and of the work tuples, every step: see :mod:`mixflow.model.pipeline`).
The equations are those of :mod:`mixflow.model.equations`, compiled here.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit, prange

from mixflow.model import equations as _eq
from mixflow.model.pipeline import KernelCompiler
from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_COMPLETE, LEG_END_ONRAMP
from mixflow.model.tables import BOUNDARY, CELL, EXPRESSWAY, LEG, OD, RAMP, REGION, ROUTE, SLOT, KernelTables

__all__ = ["rollout_serial", "rollout_parallel"]

_MIN_SPEED = _eq.MIN_SPEED
_PHI_MIN = _eq.MIN_ADMITTED
_send = njit(inline="always")(_eq.ctm_sending)
_recv = njit(inline="always")(_eq.ctm_receiving)
_mcap = njit(inline="always")(_eq.merge_capacity)
_rrecv = njit(inline="always")(_eq.region_receiving)

# ---- work arrays of one particle, by index space (filled stage by stage within a step)
RegionWork = namedtuple(
    "RegionWork",
    (
        "acc",  # [r] n_i, the sum of its legs' n_i^y
        "speed",  # [r] v(n_i), eq. (13)
        "inv_speed",  # [r] 1 / v
        "receiving",  # [r] c_max (1 - n / n_max), eq. (19)
        "entering",  # [r] what wants to enter: u M over its boundaries and its off-ramps' sending flow
        "psi",  # [r] the share of that it admits
        "inflow",  # [r] what it admits (veh/s)
        "origin_want",  # [r] the origin queues of the routes starting in it (veh/s)
        "alpha",  # [r] the share of those admitted, keeping n <= n_max (36)
    ),
)
LegWork = namedtuple(
    "LegWork",
    (
        "demand",  # [l] n^y v / ATL, eqs. (14)-(17)
        "phi",  # [l] the share of it the leg's exit admits (1: trips that end)
        "dn",  # [l] dn^y / dt, eq. (18)
    ),
)
BoundaryWork = namedtuple(
    "BoundaryWork",
    (
        "demand",  # [b] u M: the perimeter-controlled demand of the legs leaving over it, eq. (19)
        "admitted",  # [b] u psi: the share of M that crosses
    ),
)
CellWork = namedtuple(
    "CellWork",
    (
        "total",  # [g] K, the sum over classes
        "sending",  # [g] sigma, eqs. (1), (12)
        "receiving",  # [g] delta, eq. (3)
        "room",  # [g] delta less what its on-ramp merges, eq. (8)
        "tt",  # [g] L_s / V, eqs. (11), (24)
        "tt_cum",  # [g + 1] cumulative tt: a stretch's time is a difference
    ),
)
SlotWork = namedtuple(
    "SlotWork",
    (
        "density",  # [s] K^y of the slot's class in its cell
        "flow",  # [s] Q^y leaving the cell
    ),
)
OnrampWork = namedtuple(
    "OnrampWork",
    (
        "total",  # [o] K
        "sending",  # [o] sigma, eq. (2)
        "receiving",  # [o] delta, eq. (4)
        "tt",  # [o] TT^r, eq. (22)
        "demand",  # [o] F: what the region's legs send to it, eqs. (16)-(17)
        "admitted",  # [o] the share of F it takes, eq. (20)
        "flow",  # [o] eta Q, eqs. (5)-(6)
        "cls_flow",  # [o, j] eta Q^y
    ),
)
OfframpWork = namedtuple(
    "OfframpWork",
    (
        "total",  # [f] K
        "sending",  # [f] sigma
        "receiving",  # [f] delta
        "tt",  # [f] TT^r, eq. (23)
        "cls_flow",  # [f, j] Q^y discharged into the region, eq. (7)
    ),
)
RouteWork = namedtuple(
    "RouteWork",
    (
        "time",  # [y] T_y, eqs. (21)-(31)
        "share",  # [y] the actual choice theta-bar, eq. (33)
        "q",  # [y] q^y, eq. (34)
        "entry",  # [y] S^y into the first cell, eq. (9) (routes starting upstream)
        "admit",  # [y] what leaves its origin queue this step (veh/s)
        "weight",  # [alternatives] logit weights of one OD, eq. (32)
    ),
)
ExpresswayWork = namedtuple(
    "ExpresswayWork",
    (
        "entry_share",  # [e] the share of its origin queues the first cell takes, eq. (9)
        "outflow",  # [e] what leaves its downstream end
    ),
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
    reg = RegionWork(e(nR), e(nR), e(nR), e(nR), e(nR), e(nR), e(nR), e(nR), e(nR))
    leg = LegWork(e(nLeg), e(nLeg), e(nLeg))
    bnd = BoundaryWork(e(nB), e(nB))
    cell = CellWork(e(nC), e(nC), e(nC), e(nC), e(nC), e(nC + 1))
    slot = SlotWork(e(nS), e(nS))
    onr = OnrampWork(e(nOn), e(nOn), e(nOn), e(nOn), e(nOn), e(nOn), e(nOn), e((nOn, n_onramp_cls)))
    offr = OfframpWork(e(nOff), e(nOff), e(nOff), e(nOff), e((nOff, n_offramp_cls)))
    route = RouteWork(e(nY), e(nY), e(nY), e(nY), e(nY), e(S.max_routes))
    exw = ExpresswayWork(e(nE), e(nE))
    return reg, leg, bnd, cell, slot, onr, offr, route, exw


# ---------------------------------------------------------------- III-B, III-A: the state at k
@njit(inline="always")
def _region_speeds(S, n, reg):
    """Eq. (13): each region's accumulation n_i = sum of its legs' n_i^y, and its speed v(n_i)."""
    for r in range(reg.acc.shape[0]):
        reg.acc[r] = 0.0
    for lg in range(n.shape[0]):
        reg.acc[S.leg[lg].region] += n[lg]
    for r in range(reg.acc.shape[0]):
        R = S.region[r]
        v = _v(reg.acc[r], R.vf, R.ncr, R.xi, R.gamma)
        reg.speed[r] = v
        reg.inv_speed[r] = 1.0 / v


@njit(inline="always")
def _mainline_cells(S, slot, cell):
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
                K += slot.density[sl]
            cell.total[g] = K
            cap = c1
            if bottleneck and c.onramp >= 0:
                cap = _mcap(K, x.cb, x.kcb, kj, x.lam)
            cell.sending[g] = _send(K, vf, cap)
            delta = _recv(K, w, kj, c1)
            cell.receiving[g] = delta
            cell.room[g] = delta
            cell.tt[g] = _ctt(ls, K, inv_vf, w, kj)
    cell.tt_cum[0] = 0.0
    for g in range(cell.tt.shape[0]):
        cell.tt_cum[g + 1] = cell.tt_cum[g] + cell.tt[g]


@njit(inline="always")
def _ramp_cells(S, Kon, Koff, onr, offr):
    """Eqs. (2), (4) and their off-ramp counterparts: each ramp cell's density, sending and
    receiving flow; eqs. (22), (23): its travel time."""
    for o in range(onr.total.shape[0]):
        K = 0.0
        for j in range(Kon.shape[1]):
            K += Kon[o, j]
        onr.total[o] = K
        rp = S.onramp[o]
        onr.sending[o] = _send(K, rp.vf, rp.c)
        onr.receiving[o] = _recv(K, rp.w, rp.kj, rp.c)
        onr.tt[o] = _ctt(rp.lr, K, 1.0 / rp.vf, rp.w, rp.kj)
    for f in range(offr.total.shape[0]):
        K = 0.0
        for j in range(Koff.shape[1]):
            K += Koff[f, j]
        offr.total[f] = K
        rp = S.offramp[f]
        offr.sending[f] = _send(K, rp.vf, rp.c)
        offr.receiving[f] = _recv(K, rp.w, rp.kj, rp.c)
        offr.tt[f] = _ctt(rp.lr, K, 1.0 / rp.vf, rp.w, rp.kj)


# ---------------------------------------------------------------- III-B: what the region exits admit
@njit(inline="always")
def _leg_exit_demand(S, n, reg, leg, bnd, onr):
    """Eqs. (14)-(17): each leg's exit demand (n^y / n) P(n) / ATL = n^y v / ATL, summed per
    boundary direction (M, before perimeter control) and per on-ramp (F)."""
    for b in range(bnd.demand.shape[0]):
        bnd.demand[b] = 0.0
    for o in range(onr.demand.shape[0]):
        onr.demand[o] = 0.0
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        m = n[lg] * reg.speed[L.region] * L.inv_atl
        leg.demand[lg] = m
        end = L.end
        if end == LEG_END_BOUNDARY:
            bnd.demand[L.exit] += m
        elif end == LEG_END_ONRAMP:
            onr.demand[L.exit] += m


@njit(inline="always")
def _exit_admission(S, ctrl, Koff, reg, leg, bnd, onr, offr):
    """Eqs. (19)-(20): what each region exit admits. An on-ramp takes F up to its receiving flow
    (20); a region takes the perimeter-controlled u M over its boundaries and its off-ramps'
    discharge up to c_max (1 - n / n_max) (19), the same share psi of each. Sets the share
    phi of its exit demand each leg's exit admits."""
    u0 = S.ctrl_u_start
    for o in range(onr.demand.shape[0]):
        onr.admitted[o] = _fifo(onr.demand[o], onr.receiving[o])
    for r in range(reg.acc.shape[0]):
        reg.receiving[r] = _rrecv(reg.acc[r], S.region[r].cmax, S.region[r].nmax)
        reg.entering[r] = 0.0
        reg.inflow[r] = 0.0
    for b in range(bnd.demand.shape[0]):
        bnd.demand[b] *= ctrl[u0 + b]
        reg.entering[S.boundary[b].to] += bnd.demand[b]
    for f in range(offr.sending.shape[0]):
        reg.entering[S.offramp[f].region] += offr.sending[f]
    for r in range(reg.acc.shape[0]):
        reg.psi[r] = _fifo(reg.entering[r], reg.receiving[r])
    for b in range(bnd.demand.shape[0]):
        to = S.boundary[b].to
        psi = reg.psi[to]
        bnd.admitted[b] = ctrl[u0 + b] * psi
        reg.inflow[to] += bnd.demand[b] * psi
    for f in range(offr.sending.shape[0]):  # eq. (7): the off-ramp's outflow, by class
        r = S.offramp[f].region
        if offr.total[f] > 0.0:
            ratio = offr.sending[f] * reg.psi[r] / offr.total[f]
            for j in range(Koff.shape[1]):
                offr.cls_flow[f, j] = ratio * Koff[f, j]
            reg.inflow[r] += offr.sending[f] * reg.psi[r]
        else:
            for j in range(Koff.shape[1]):
                offr.cls_flow[f, j] = 0.0
    for lg in range(leg.phi.shape[0]):
        L = S.leg[lg]
        if L.end == LEG_END_BOUNDARY:
            leg.phi[lg] = bnd.admitted[L.exit]
        elif L.end == LEG_END_ONRAMP:
            leg.phi[lg] = onr.admitted[L.exit]
        else:
            leg.phi[lg] = 1.0


# ---------------------------------------------------------------- IV: route choice
@njit(inline="always")
def _route_times(S, reg, leg, cell, onr, offr, route):
    """Eqs. (21)-(31): the travel time of every route of an OD pair with a choice. A region leg
    takes ATL / v (21), or ATL / (v phi) in the queue-aware reading (docs/model.md); an expressway
    leg its on-ramp (22), its mainline cells (24, a sum over cells) and its off-ramp (23)."""
    queue_aware = S.tt_queue_aware == 1
    for d in range(S.od.shape[0]):
        od = S.od[d]
        if od.nroutes == 1:
            continue
        for y in range(od.route0, od.route0 + od.nroutes):
            rt = S.route[y]
            t = 0.0
            for lg in range(rt.leg0, rt.leg0 + rt.nlegs):
                L = S.leg[lg]
                if queue_aware:  # the leg's vehicles leave at phi of the MFD rate: ATL / (v phi)
                    t += L.atl * reg.inv_speed[L.region] / max(leg.phi[lg], _PHI_MIN)
                else:  # (21)
                    t += L.atl * reg.inv_speed[L.region]
            if rt.exp >= 0:
                t += cell.tt_cum[rt.exp_b + 1] - cell.tt_cum[rt.exp_a]
                if rt.onramp >= 0:
                    t += onr.tt[rt.onramp]
                if rt.offramp >= 0:
                    t += offr.tt[rt.offramp]
            route.time[y] = t


@njit(inline="always")
def _route_choice(S, ctrl, dem_k, mu, eps, route):
    """Eqs. (32)-(34): the logit shares theta (32), the guidance theta-hat by stick breaking of the
    guidance variables, the actual choice theta + eps (theta-hat - theta) (33), the split q (34)."""
    g0 = S.ctrl_g_start
    w = route.weight
    for d in range(S.od.shape[0]):
        m = int(S.od[d].nroutes)
        y0 = int(S.od[d].route0)
        if m == 1:
            route.share[y0] = 1.0
            route.q[y0] = dem_k[d]
            continue
        tmin = np.inf
        for y in range(y0, y0 + m):
            if route.time[y] < tmin:
                tmin = route.time[y]
        zs = 0.0
        for jj in range(m):
            dt = route.time[y0 + jj] - tmin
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
            route.share[y0 + jj] = share
            route.q[y0 + jj] = share * dem_k[d]


@njit(inline="always")
def _time_spent(S, n, queue, cell, onr, offr):
    """Eq. (35)'s term of this step: T_s times the vehicles inside and queued at their origins."""
    inside = 0.0
    for lg in range(n.shape[0]):
        inside += n[lg]
    for g in range(cell.total.shape[0]):
        inside += cell.total[g] * S.cell[g].ls
    for o in range(onr.total.shape[0]):
        inside += onr.total[o] * S.onramp[o].lr
    for f in range(offr.total.shape[0]):
        inside += offr.total[f] * S.offramp[f].lr
    queued = 0.0
    for y in range(queue.shape[0]):
        queued += queue[y]
    return S.ts * (inside + queued)


@njit(inline="always")
def _join_queues(S, queue, route):
    """The demand q^y of the step joins its route's origin queue; returns what was generated."""
    gen = 0.0
    for y in range(queue.shape[0]):
        queue[y] += route.q[y] * S.ts
        gen += route.q[y] * S.ts
    return gen


# ---------------------------------------------------------------- III-A: expressway flows
@njit(inline="always")
def _onramp_merge(S, ctrl, Kon, onr, cell):
    """Eqs. (5)-(6): each on-ramp sends min(sigma, delta of its cell) times eta, by class; what it
    sends is taken off the room its cell leaves the upstream cell, eq. (8)."""
    eta0 = S.ctrl_eta_start
    for o in range(onr.total.shape[0]):
        g = S.onramp[o].cell
        Q = min(onr.sending[o], cell.receiving[g]) * ctrl[eta0 + o]
        onr.flow[o] = Q
        cell.room[g] -= Q
        ratio = Q / onr.total[o] if onr.total[o] > 0.0 else 0.0
        for j in range(Kon.shape[1]):
            onr.cls_flow[o, j] = ratio * Kon[o, j]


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
            if cell.total[g] <= 0.0:
                for sl in range(s0, s1):
                    slot.flow[sl] = 0.0
                continue
            ratio = cell.sending[g] / cell.total[g]
            leaving = 0.0  # to the off-ramp
            going_on = 0.0  # to the next cell
            for sl in range(s0, s1):
                q = ratio * slot.density[sl]
                slot.flow[sl] = q
                if S.slot[sl].offramp_cls >= 0:
                    leaving += q
                else:
                    going_on += q
            p = 1.0
            if g != last:
                p = min(p, _fifo(going_on, cell.room[g + 1]))
            f = c.offramp
            if f >= 0:
                p = min(p, _fifo(leaving, offr.receiving[f]))
            if p < 1.0:
                for sl in range(s0, s1):
                    slot.flow[sl] *= p


@njit(inline="always")
def _upstream_entry(S, queue, cell, route, exw):
    """Eq. (9): the routes starting at a direction's upstream end enter its first cell from their
    queues, the same share of each, up to the cell's room."""
    ts = S.ts
    for y in range(route.entry.shape[0]):
        route.entry[y] = 0.0
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        y0, y1 = x.orig_route0, x.orig_route1
        want = 0.0
        for y in range(y0, y1):
            want += queue[y] / ts
        a = _fifo(want, cell.room[x.first])
        exw.entry_share[e] = a
        for y in range(y0, y1):
            route.entry[y] = queue[y] / ts * a


# ---------------------------------------------------------------- III-B: region flows
@njit(inline="always")
def _origin_admission(S, queue, reg, route):
    """Origin admission: a region takes its routes' origin queues while there is room left after
    this step's transfers into it, so that n <= n_max (36); the same share alpha of each."""
    ts = S.ts
    for r in range(reg.acc.shape[0]):
        reg.origin_want[r] = 0.0
    for y in range(queue.shape[0]):
        lg = S.route[y].first_leg
        if lg >= 0:
            reg.origin_want[S.leg[lg].region] += queue[y] / ts
    for r in range(reg.acc.shape[0]):
        space = max(S.region[r].nmax - reg.acc[r] - ts * reg.inflow[r], 0.0) / ts
        reg.alpha[r] = _fifo(reg.origin_want[r], space)
    for y in range(queue.shape[0]):
        lg = S.route[y].first_leg
        route.admit[y] = queue[y] / ts * reg.alpha[S.leg[lg].region] if lg >= 0 else route.entry[y]


# ---------------------------------------------------------------- the updates
@njit(inline="always")
def _update_regions(S, n, Kon, queue, reg, leg, bnd, onr, offr, route, exw):
    """Eq. (18): n^y += T_s (what enters - what leaves) per leg. A leg loses its trips completed
    (14), the admitted share of its transfers over a boundary (15), (19) (into the next leg) or
    onto an on-ramp (16), (17), (20) (into the ramp's class, the inflow of eq. (6)); it gains its
    origin queue's admission or an off-ramp's discharge (7). Returns the trips completed (veh/s)."""
    ts = S.ts
    done = 0.0
    for lg in range(n.shape[0]):
        leg.dn[lg] = 0.0
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        out = leg.demand[lg]
        end = L.end
        if end == LEG_END_COMPLETE:
            done += out
        elif end == LEG_END_BOUNDARY:
            out *= bnd.admitted[L.exit]
            leg.dn[L.next] += out
        else:
            o = L.exit
            out *= onr.admitted[o]
            Kon[o, L.onramp_cls] += out * ts / S.onramp[o].lr  # (6) inflow
        leg.dn[lg] -= out
    for y in range(queue.shape[0]):
        rt = S.route[y]
        lg = rt.first_leg
        if lg >= 0:
            leg.dn[lg] += route.admit[y]
            queue[y] *= 1.0 - reg.alpha[S.leg[lg].region]  # exactly empty when all is admitted
        elif rt.origin_exp >= 0:
            queue[y] *= 1.0 - exw.entry_share[rt.origin_exp]
    for f in range(S.offramp.shape[0]):
        for j in range(S.offramp[f].ncls):
            leg.dn[S.f_cls_leg[f, j]] += offr.cls_flow[f, j]
    for lg in range(n.shape[0]):
        n[lg] += ts * leg.dn[lg]  # (18)
    return done


@njit(inline="always")
def _update_expressway(S, Kon, Koff, slot, onr, offr, route, exw, done):
    """Eqs. (6), (7), (10): the ramps' and mainline cells' densities, class by class: off-ramp
    discharge (7), metered on-ramp outflow merging into its cell (6), (10), cell to cell and cell
    to off-ramp (10), (7), upstream entry (9). Returns what left the network (veh/s)."""
    ts = S.ts
    for f in range(S.offramp.shape[0]):
        lr = S.offramp[f].lr
        for j in range(S.offramp[f].ncls):
            Koff[f, j] -= offr.cls_flow[f, j] * ts / lr  # (7) outflow
    for o in range(S.onramp.shape[0]):
        rp = S.onramp[o]
        for j in range(rp.ncls):
            q = onr.cls_flow[o, j]
            Kon[o, j] -= q * ts / rp.lr  # (6) metered outflow
            slot.density[S.o_cls_slot[o, j]] += q * ts / rp.ls  # (10) merge inflow
    exited = done
    for e in range(S.exp.shape[0]):
        c = S.cell[S.exp[e].last]
        s = 0.0
        for sl in range(c.slot0, c.slot1):
            s += slot.flow[sl]
        exw.outflow[e] = s
        exited += s
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        fac = ts / x.ls
        lr = x.lr
        for g in range(x.first, x.end):
            c = S.cell[g]
            f = c.offramp
            for sl in range(c.slot0, c.slot1):
                q = slot.flow[sl]
                slot.density[sl] -= q * fac
                j = S.slot[sl].offramp_cls
                nxt = S.slot[sl].next
                if j >= 0:
                    Koff[f, j] += q * ts / lr  # (7) inflow
                elif nxt >= 0:
                    slot.density[nxt] += q * fac  # (10)
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        for y in range(x.orig_route0, x.orig_route1):
            slot.density[S.route[y].first_slot] += route.entry[y] * ts / x.ls  # (9), (10)
    return exited


# ---------------------------------------------------------------- the record
@njit(inline="always")
def _record_state(S, ro, rk, n, queue, reg, leg, cell, onr, offr, route, tts_k):
    """The record's state at k: accumulations, densities, origin queues, the shares chosen, the
    step's TTS and what each region exit holds back, n (1 - phi) on the legs to it."""
    for i in range(rk.shape[0]):
        rk[i] = 0.0
    for r in range(reg.acc.shape[0]):
        rk[ro.region_acc + r] = reg.acc[r]
    for g in range(cell.total.shape[0]):
        rk[ro.exp_acc + S.cell[g].exp] += cell.total[g] * S.cell[g].ls
        rk[ro.density + g] = cell.total[g] * 1000.0
    for o in range(onr.total.shape[0]):
        rk[ro.ramp_acc + S.onramp[o].exp] += onr.total[o] * S.onramp[o].lr
    for f in range(offr.total.shape[0]):
        rk[ro.ramp_acc + S.offramp[f].exp] += offr.total[f] * S.offramp[f].lr
    for y in range(queue.shape[0]):
        rk[ro.queue + S.route[y].origin_node] += queue[y]
    i = ro.share
    for d in range(S.od.shape[0]):
        od = S.od[d]
        if od.nroutes > 1:
            for y in range(od.route0, od.route0 + od.nroutes):
                rk[i] = route.share[y]
                i += 1
    rk[ro.tts] = tts_k
    n_onramps = onr.total.shape[0]
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        if L.end == LEG_END_ONRAMP:
            rk[ro.held + L.exit] += n[lg] * (1.0 - leg.phi[lg])
        elif L.end == LEG_END_BOUNDARY:
            rk[ro.held + n_onramps + L.exit] += n[lg] * (1.0 - leg.phi[lg])


@njit(inline="always")
def _record_flows(S, ro, rk, leg, bnd, onr, exw):
    """The record's flows during [k, k+1): per region its trips completed and M (14)-(15) and F
    (16)-(17), per boundary direction and on-ramp what crossed, per direction its outflow."""
    for lg in range(leg.demand.shape[0]):
        L = S.leg[lg]
        out = leg.demand[lg]
        end = L.end
        r = L.region
        if end == LEG_END_COMPLETE:
            rk[ro.region_done + r] += out
            rk[ro.region_M + r] += out
        elif end == LEG_END_BOUNDARY:
            b = L.exit
            out *= bnd.admitted[b]
            rk[ro.region_M + r] += out
            rk[ro.boundary_flow + b] += out
        else:
            out *= onr.admitted[L.exit]
            rk[ro.region_F + r] += out
    for o in range(onr.flow.shape[0]):
        rk[ro.onramp_flow + o] = onr.flow[o]
    for e in range(exw.outflow.shape[0]):
        rk[ro.exp_out + e] = exw.outflow[e]


@njit(inline="always")
def _conservation_error(S, n, Kon, Koff, queue, cum, slot):
    """Entered - exited - inside - queued after the update (recorded runs): 0 up to rounding."""
    inside = 0.0
    for lg in range(n.shape[0]):
        inside += n[lg]
    for sl in range(slot.density.shape[0]):
        inside += slot.density[sl] * S.cell[S.slot[sl].cell].ls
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
    S, ro, n, Kon, Koff, queue, cum, ctrl, dem_k, mu, eps, record, rk, reg, leg, bnd, cell, slot, onr, offr, route, exw
):
    """Advance one particle by one step T_s in place (all flows from the state at k, then applied);
    return (its TTS term, the conservation error after the step or 0 when not recording)."""
    _region_speeds(S, n, reg)  # III-B
    _mainline_cells(S, slot, cell)  # III-A
    _ramp_cells(S, Kon, Koff, onr, offr)
    _leg_exit_demand(S, n, reg, leg, bnd, onr)  # III-B
    _exit_admission(S, ctrl, Koff, reg, leg, bnd, onr, offr)
    _route_times(S, reg, leg, cell, onr, offr, route)  # IV
    _route_choice(S, ctrl, dem_k, mu, eps, route)
    tts_k = _time_spent(S, n, queue, cell, onr, offr)  # V-A, with the state at k
    if record:
        _record_state(S, ro, rk, n, queue, reg, leg, cell, onr, offr, route, tts_k)
    generated = _join_queues(S, queue, route)
    _onramp_merge(S, ctrl, Kon, onr, cell)  # III-A
    _mainline_flows(S, slot, cell, offr)
    _upstream_entry(S, queue, cell, route, exw)
    _origin_admission(S, queue, reg, route)  # III-B
    done = _update_regions(S, n, Kon, queue, reg, leg, bnd, onr, offr, route, exw)
    exited = _update_expressway(S, Kon, Koff, slot, onr, offr, route, exw, done)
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
    reg, leg, bnd, cell, slot, onr, offr, route, exw = _work(S, Kon.shape[1], Koff.shape[1])
    for sl in range(S.slot.shape[0]):  # gather the dense state into slots
        slot.density[sl] = K[S.slot[sl].cell, S.slot[sl].cls]
    n_ctrl_steps = ctrl.shape[0]
    tts = 0.0
    maxerr = 0.0
    for k in range(dem.shape[0]):
        kc = min(k // spc, n_ctrl_steps - 1)
        rk = rec[k] if record else rec[0]
        tts_k, err = _step(
            S, ro, n, Kon, Koff, queue, cum, ctrl[kc], dem[k], mu, eps, record, rk,
            reg, leg, bnd, cell, slot, onr, offr, route, exw,
        )  # fmt: skip
        tts += tts_k
        if not abs(err) <= maxerr and maxerr == maxerr:  # NaN sticks: it must not pass as 0
            maxerr = abs(err)
    for sl in range(S.slot.shape[0]):  # scatter the slots back into the dense state
        K[S.slot[sl].cell, S.slot[sl].cls] = slot.density[sl]
    return tts, maxerr


@njit(inline="always")
def _records(T):
    """The tables of :func:`mixflow.model.tables.kernel_arguments` with their bytes viewed as records again."""
    return KernelTables(
        T.ts, T.tt_queue_aware, T.ctrl_u_start, T.ctrl_eta_start, T.ctrl_g_start,
        T.region.view(REGION), T.leg.view(LEG), T.boundary.view(BOUNDARY), T.exp.view(EXPRESSWAY),
        T.cell.view(CELL), T.slot.view(SLOT), T.onramp.view(RAMP), T.offramp.view(RAMP), T.route.view(ROUTE),
        T.od.view(OD), T.o_cls_slot, T.f_cls_leg, T.max_routes,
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
