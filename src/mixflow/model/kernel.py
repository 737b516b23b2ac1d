"""The compiled model: the step of :mod:`mixflow.model.reference`, as loops, in numba.

``rollout_serial`` and ``rollout_parallel`` advance P independent copies of the model
(one per row of the state and control arrays) over the demand window; the parallel one
spreads them over threads with ``prange``. Both write the final state in place, the total
time spent per particle and, if asked, a per-step record with the layout of
:mod:`mixflow.model.records` (written at the named offsets of ``RecordOffsets``).

Particles advance in *blocks of W lanes*: every work table has a last axis of W, one column
per particle, and every stage's innermost loop runs over the lanes, so that W particles take
each element's load, index and arithmetic side by side (SIMD across particles). W is
``len(lanes)``, a tuple's length and so a constant the code is compiled for: the same source
runs one particle at a time (W = 1, plants) and swarms five or ten at a time
(:func:`mixflow.model.simulate.lanes_for`).
Each lane does exactly its particle's arithmetic, in the same order as any other W, so the results
do not depend on W, bit for bit (tests/test_lanes.py); where particles branch apart (an empty
cell, an off-ramp with no vehicles) the branch is taken per lane. A last block that the particles
do not fill repeats the last particle in its spare lanes and drops their results.

One step is a sequence of *stages*, in the order of the paper's sections (the loop of :func:`_steps`);
each stage reads the spec ``S`` (:class:`~mixflow.model.tables.KernelTables`: one record table per
index space, ``S.cell[g].slot0``), the block's state and the work tables of earlier stages, and
fills its own. A work table is ``table[element, field, lane]``, its fields named by the tuples
below (``cell[g, CW.total, ln]``), allocated once per block by ``_block_body``. Stages are inlined into
the step loop of ``_steps``, which a block calls once, so a batch is still one compiled call. The block
(``_block``: copy the particles' state into the lanes, run the step loop, copy it back) is compiled once per
lane count, and the rollouts call it through its address (:func:`_call_block`): neither the serial nor the
parallel rollout compiles the step again. ``_steps`` and ``_block`` are compiled with the pipelines of
:mod:`mixflow.model.pipeline`: one removes the parameter copies that inlining makes (each would cost a
reference count per array passed, every step), and ``_steps``' also marks its array arguments
``noalias``; lane counts above one are compiled with LLVM's SLP vectorizer on (:func:`_slp_vectorized`).
Together these make the lane loops SIMD instructions. The equations are those of :mod:`mixflow.model.equations`,
compiled here (a few on scalars, as noted where they are).

The same compiled code runs the compact model the MPC predicts with (:mod:`mixflow.model.compact`: the
vehicles kept by remaining path), whose tables have the same layout; a route's region legs are therefore
read through ``S.route_leg``, since merged legs are no longer a route's own consecutive ones.
"""

from __future__ import annotations

from collections import namedtuple
from contextlib import contextmanager

import numpy as np
from numba import njit, prange, typeof, types
from numba.core import cgutils
from numba.core import config as numba_config
from numba.core.errors import TypingError
from numba.extending import intrinsic

from mixflow.model import equations as _eq
from mixflow.model.pipeline import KernelCompiler, NoAliasKernelCompiler
from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_COMPLETE, LEG_END_ONRAMP
from mixflow.model.tables import BOUNDARY, CELL, EXPRESSWAY, LEG, OD, RAMP, REGION, ROUTE, SLOT, KernelTables

__all__ = ["rollout_serial", "rollout_parallel"]

_MIN_SPEED = _eq.MIN_SPEED
_PHI_MIN = _eq.MIN_ADMITTED


# ---- eqs. (1)-(4), (12), (19) of mixflow.model.equations on scalars. np.minimum / np.maximum compile
# to three compares and three selects (their NaN rule); these give the same value for every input,
# NaN included (a NaN first operand is the result, else a NaN second one), in two compares and a select.
@njit
def _minimum(a, b):
    """np.minimum(a, b) on two floats."""
    return a if a <= b or a != a else b


@njit
def _maximum(a, b):
    """np.maximum(a, b) on two floats."""
    return a if a >= b or a != a else b


@njit
def _send(K, vf, cap):
    """Eqs. (1)-(2), as equations.ctm_sending: min(V_f K, C)."""
    return _minimum(vf * K, cap)


@njit
def _recv(K, w, kj, cap):
    """Eqs. (3)-(4), as equations.ctm_receiving: min(w (K_j - K), C)."""
    return _minimum(w * (kj - K), cap)


@njit
def _mcap(K, cb, kcb, kj, lam):
    """Eq. (12), as equations.merge_capacity: the merge bottleneck's capacity."""
    return _minimum(cb, cb * (1.0 - lam * (K - kcb) / (kj - kcb)))


@njit
def _rrecv(n, cmax, nmax):
    """Eq. (19), as equations.region_receiving: c_max (1 - n / n_max), never below zero."""
    return _maximum(cmax * (1.0 - n / nmax), 0.0)


@njit
def _ctt(length, K, inv_vf, w, kj):
    """Eqs. (11), (22)-(24) on scalars: L / V with V = min(V_f, w (K_j - K) / K), one division.

    As :func:`mixflow.model.equations.cell_travel_time`, the speed of a jammed cell is floored at
    ``MIN_SPEED`` so that its time stays finite.
    """
    return length * min(max(inv_vf, K / max(w * (kj - K), 1e-300)), 1.0 / _MIN_SPEED)


@njit
def _v(n, vf, ncr, xi, gamma):
    """Eq. (13) on scalars (as equations.mfd_speed), skipping the power when gamma = 1."""
    x = max(n, 0.0) / ncr
    if gamma != 1.0:
        x = x**gamma
    return vf * np.exp(-xi * x)


@njit
def _v_trap(n, vf, ncr, n2, njam):
    """The trapezoidal MFD on scalars (as equations.trapezoid_speed): v_f up to n_cr, then v_f n_cr / n on the
    flat top, scaled by (n_jam - n) / (n_jam - n_2) past n_2; floored at the jam speed."""
    n = max(n, 0.0)
    top = vf * ncr * min(1.0, (njam - n) / (njam - n2))
    return max(min(vf, top / max(n, 1e-300)), _MIN_SPEED)


@njit
def _fifo(demand, supply):
    """The share of ``demand`` that ``supply`` admits: min(1, supply / demand)."""
    return supply / demand if demand > supply else 1.0


# ---- work tables of one block of W particles (the lanes), one row per element of an index space and one
# column per lane: table[element, field, lane], the field named by the tuples below (RW.acc is 0, ...), so that
# each stage's innermost loop runs over the lanes, W particles side by side doing the same arithmetic.


def _fields(name, *names):
    return namedtuple(name, names)(*range(len(names)))


RW = _fields(  # regions [r]
    "RegionWork",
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
LW = _fields(  # region legs [l]
    "LegWork",
    "demand",  # n^y v / ATL, eqs. (14)-(17)
    "phi",  # the share of it the leg's exit admits (1: trips that end)
    "dn",  # dn^y / dt, eq. (18)
    "time",  # its travel time: ATL / v (21), or ATL / (v phi) when queue-aware
)
BW = _fields(  # boundary directions [b]
    "BoundaryWork",
    "demand",  # u M: the perimeter-controlled demand of the legs leaving over it, eq. (19)
    "admitted",  # u psi: the share of M that crosses
)
CW = _fields(  # mainline cells [g]
    "CellWork",
    "total",  # K, the sum over classes
    "sending",  # sigma, eqs. (1), (12)
    "receiving",  # delta, eq. (3)
    "room",  # delta less what its on-ramp merges, eq. (8)
    "tt",  # L_s / V, eqs. (11), (24)
)
SW = _fields(  # slots [s]: a class in a mainline cell
    "SlotWork",
    "density",  # K^y of the slot's class in its cell (the state, gathered from K for the block's run)
    "flow",  # Q^y leaving the cell
)
OW = _fields(  # on-ramps [o]
    "OnrampWork",
    "total",  # K
    "sending",  # sigma, eq. (2)
    "receiving",  # delta, eq. (4)
    "tt",  # TT^r, eq. (22)
    "demand",  # F: what the region's legs send to it, eqs. (16)-(17)
    "admitted",  # the share of F it takes, eq. (20)
    "flow",  # eta Q, eqs. (5)-(6)
)
FW = _fields(  # off-ramps [f]
    "OfframpWork",
    "total",  # K
    "sending",  # sigma
    "receiving",  # delta
    "tt",  # TT^r, eq. (23)
)
YW = _fields(  # routes [y]
    "RouteWork",
    "time",  # T_y, eqs. (21)-(31)
    "share",  # the actual choice theta-bar, eq. (33)
    "q",  # q^y, eq. (34)
    "entry",  # S^y into the first cell, eq. (9) (routes starting upstream)
    "admit",  # what leaves its origin queue this step (veh/s)
)
EW = _fields(  # expressway directions [e]
    "ExpresswayWork",
    "entry_share",  # the share of its origin queues the first cell takes, eq. (9)
    "outflow",  # what leaves its downstream end
)
if OW[:4] != FW[:4] or OW._fields[:4] != FW._fields[:4]:  # _ramp_cell_state fills either table
    raise RuntimeError("on- and off-ramp work tables must start with the same four fields")
#: lane vectors (one value per lane) are rows of ``tmp`` [row, lane]: rows 0 .. 3 are any stage's scratch, these
#: the step's own
KW = namedtuple("StepWork", ("tts", "err", "generated", "done", "exited"))(4, 5, 6, 7, 8)


@njit(inline="always")
def _work(S, W, n_onramp_cls, n_offramp_cls):
    """Allocate one block's work arrays (once: nothing is allocated inside the step loop)."""
    nR, nLeg, nB = S.region.shape[0], S.leg.shape[0], S.boundary.shape[0]
    nE, nC, nS = S.exp.shape[0], S.cell.shape[0], S.slot.shape[0]
    nOn, nOff, nY = S.onramp.shape[0], S.offramp.shape[0], S.route.shape[0]
    e = np.empty
    return (
        e((nR, len(RW), W)),
        e((nLeg, len(LW), W)),
        e((nB, len(BW), W)),
        e((nC, len(CW), W)),
        e((nC + 1, W)),  # tt_cum: the cumulative cell times, a stretch's time is a difference
        e((nS, len(SW), W)),
        e((nOn, len(OW), W)),
        e((nOn, n_onramp_cls, W)),  # on_cls [o, j]: eta Q^y
        e((nOff, len(FW), W)),
        e((nOff, n_offramp_cls, W)),  # off_cls [f, j]: Q^y discharged into the region, eq. (7)
        e((nY, len(YW), W)),
        e((S.max_routes, W)),  # weight: the logit weights of one OD, eq. (32)
        e((nE, len(EW), W)),
        e((KW.exited + 1, W)),  # tmp: lane vectors
    )


@njit(inline="always")
def _sum_slots(W, slot, field, s0, s1, out, i, f):
    """``out[i, f]`` = the sum of ``field`` over the slots s0 .. s1 - 1 (a cell's classes), lane by lane."""
    for ln in range(W):
        out[i, f, ln] = 0.0
    for sl in range(s0, s1):
        for ln in range(W):
            out[i, f, ln] += slot[sl, field, ln]


# ---------------------------------------------------------------- III-B, III-A: the state at k
@njit(inline="always")
def _region_speeds(S, W, n, reg):
    """Eq. (13) (or the trapezoid): each region's accumulation n_i = sum of its legs' n_i^y, and its speed v(n_i)."""
    for r in range(reg.shape[0]):
        for ln in range(W):
            reg[r, RW.acc, ln] = 0.0
    for lg in range(n.shape[0]):
        r = S.leg[lg].region
        for ln in range(W):
            reg[r, RW.acc, ln] += n[lg, ln]
    for r in range(reg.shape[0]):
        R = S.region[r]
        vf, ncr, xi, gamma = R.vf, R.ncr, R.xi, R.gamma
        if R.trap != 0.0:
            n2, njam = R.n2, R.njam
            for ln in range(W):
                v = _v_trap(reg[r, RW.acc, ln], vf, ncr, n2, njam)
                reg[r, RW.speed, ln] = v
                reg[r, RW.inv_speed, ln] = 1.0 / v
            continue
        for ln in range(W):
            v = _v(reg[r, RW.acc, ln], vf, ncr, xi, gamma)
            reg[r, RW.speed, ln] = v
            reg[r, RW.inv_speed, ln] = 1.0 / v


@njit(inline="always")
def _mainline_cells(S, W, slot, cell, tt_cum):
    """Eqs. (1), (3), (12): each mainline cell's density, sending flow (the merge bottleneck's
    capacity drop at on-ramp cells) and receiving flow; eqs. (11), (24): its travel time."""
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        vf, w, kj, c1, ls = x.vf1, x.w1, x.kj1, x.c1, x.ls
        cb, kcb, lam = x.cb, x.kcb, x.lam
        inv_vf = 1.0 / vf
        for g in range(x.first, x.end):
            c = S.cell[g]
            merge = x.bottleneck == 1 and c.onramp >= 0
            _sum_slots(W, slot, SW.density, c.slot0, c.slot1, cell, g, CW.total)
            for ln in range(W):
                K = cell[g, CW.total, ln]
                cap = _mcap(K, cb, kcb, kj, lam) if merge else c1
                cell[g, CW.sending, ln] = _send(K, vf, cap)
                delta = _recv(K, w, kj, c1)
                cell[g, CW.receiving, ln] = delta
                cell[g, CW.room, ln] = delta
                cell[g, CW.tt, ln] = _ctt(ls, K, inv_vf, w, kj)
    for ln in range(W):
        tt_cum[0, ln] = 0.0
    for g in range(cell.shape[0]):
        for ln in range(W):
            tt_cum[g + 1, ln] = tt_cum[g, ln] + cell[g, CW.tt, ln]


@njit(inline="always")
def _ramp_cell_state(W, ramps, K, work):
    """Eqs. (2), (4) and (22), or their off-ramp counterparts and (23), for one kind of ramp: each ramp
    cell's density (the sum of ``K`` [ramp, class, lane]), sending and receiving flow and travel time, into
    its work table (``OW.total`` .. ``OW.tt``, the same places as ``FW.total`` .. ``FW.tt``)."""
    for o in range(work.shape[0]):
        rp = ramps[o]
        for ln in range(W):
            work[o, OW.total, ln] = 0.0
        for j in range(K.shape[1]):
            for ln in range(W):
                work[o, OW.total, ln] += K[o, j, ln]
        for ln in range(W):
            Kr = work[o, OW.total, ln]
            work[o, OW.sending, ln] = _send(Kr, rp.vf, rp.c)
            work[o, OW.receiving, ln] = _recv(Kr, rp.w, rp.kj, rp.c)
            work[o, OW.tt, ln] = _ctt(rp.lr, Kr, 1.0 / rp.vf, rp.w, rp.kj)


@njit(inline="always")
def _ramp_cells(S, W, Kon, Koff, onr, offr):
    """Eqs. (2), (4) and their off-ramp counterparts: each ramp cell's density, sending and
    receiving flow; eqs. (22), (23): its travel time."""
    _ramp_cell_state(W, S.onramp, Kon, onr)
    _ramp_cell_state(W, S.offramp, Koff, offr)


# ---------------------------------------------------------------- III-B: what the region exits admit
@njit(inline="always")
def _leg_exit_demand(S, W, n, reg, leg, bnd, onr):
    """Eqs. (14)-(17): each leg's exit demand (n^y / n) P(n) / ATL = n^y v / ATL, summed per
    boundary direction (M, before perimeter control) and per on-ramp (F)."""
    for b in range(bnd.shape[0]):
        for ln in range(W):
            bnd[b, BW.demand, ln] = 0.0
    for o in range(onr.shape[0]):
        for ln in range(W):
            onr[o, OW.demand, ln] = 0.0
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        r, inv_atl, end, ex = L.region, L.inv_atl, L.end, L.exit
        for ln in range(W):
            leg[lg, LW.demand, ln] = n[lg, ln] * reg[r, RW.speed, ln] * inv_atl
        if end == LEG_END_BOUNDARY:
            for ln in range(W):
                bnd[ex, BW.demand, ln] += leg[lg, LW.demand, ln]
        elif end == LEG_END_ONRAMP:
            for ln in range(W):
                onr[ex, OW.demand, ln] += leg[lg, LW.demand, ln]


@njit(inline="always")
def _exit_admission(S, W, u, Koff, reg, leg, bnd, onr, offr, off_cls):
    """Eqs. (19)-(20): what each region exit admits. An on-ramp takes F up to its receiving flow
    (20); a region takes the perimeter-controlled u M over its boundaries and its off-ramps'
    discharge up to c_max (1 - n / n_max) (19), the same share psi of each. Sets the share
    phi of its exit demand each leg's exit admits."""
    u0 = S.ctrl_u_start
    for o in range(onr.shape[0]):
        for ln in range(W):
            onr[o, OW.admitted, ln] = _fifo(onr[o, OW.demand, ln], onr[o, OW.receiving, ln])
    for r in range(reg.shape[0]):
        cmax, nmax = S.region[r].cmax, S.region[r].nmax
        for ln in range(W):
            reg[r, RW.receiving, ln] = _rrecv(reg[r, RW.acc, ln], cmax, nmax)
            reg[r, RW.entering, ln] = 0.0
            reg[r, RW.inflow, ln] = 0.0
    for b in range(bnd.shape[0]):
        to = S.boundary[b].to
        for ln in range(W):
            bnd[b, BW.demand, ln] *= u[u0 + b, ln]
            reg[to, RW.entering, ln] += bnd[b, BW.demand, ln]
    for f in range(offr.shape[0]):
        r = S.offramp[f].region
        for ln in range(W):
            reg[r, RW.entering, ln] += offr[f, FW.sending, ln]
    for r in range(reg.shape[0]):
        for ln in range(W):
            reg[r, RW.psi, ln] = _fifo(reg[r, RW.entering, ln], reg[r, RW.receiving, ln])
    for b in range(bnd.shape[0]):
        to = S.boundary[b].to
        for ln in range(W):
            psi = reg[to, RW.psi, ln]
            bnd[b, BW.admitted, ln] = u[u0 + b, ln] * psi
            reg[to, RW.inflow, ln] += bnd[b, BW.demand, ln] * psi
    for f in range(offr.shape[0]):  # eq. (7): the off-ramp's outflow, by class
        r = S.offramp[f].region
        for ln in range(W):
            if offr[f, FW.total, ln] > 0.0:
                ratio = offr[f, FW.sending, ln] * reg[r, RW.psi, ln] / offr[f, FW.total, ln]
                for j in range(Koff.shape[1]):
                    off_cls[f, j, ln] = ratio * Koff[f, j, ln]
                reg[r, RW.inflow, ln] += offr[f, FW.sending, ln] * reg[r, RW.psi, ln]
            else:
                for j in range(Koff.shape[1]):
                    off_cls[f, j, ln] = 0.0
    queue_aware = S.tt_queue_aware == 1
    for lg in range(leg.shape[0]):
        L = S.leg[lg]
        r, atl, end, ex = L.region, L.atl, L.end, L.exit
        if end == LEG_END_BOUNDARY:
            for ln in range(W):
                leg[lg, LW.phi, ln] = bnd[ex, BW.admitted, ln]
        elif end == LEG_END_ONRAMP:
            for ln in range(W):
                leg[lg, LW.phi, ln] = onr[ex, OW.admitted, ln]
        else:
            for ln in range(W):
                leg[lg, LW.phi, ln] = 1.0
        # (21), for the route times: ATL / v, or ATL / (v phi) in the queue-aware reading (docs/model.md:
        # the leg's vehicles leave at phi of the MFD rate)
        if queue_aware:
            for ln in range(W):
                leg[lg, LW.time, ln] = atl * reg[r, RW.inv_speed, ln] / max(leg[lg, LW.phi, ln], _PHI_MIN)
        else:
            for ln in range(W):
                leg[lg, LW.time, ln] = atl * reg[r, RW.inv_speed, ln]


# ---------------------------------------------------------------- IV: route choice
@njit(inline="always")
def _route_times(S, W, reg, leg, tt_cum, onr, offr, route):
    """Eqs. (21)-(31): the travel time of every route of an OD pair with a choice. A region leg
    takes ATL / v (21), or ATL / (v phi) in the queue-aware reading (docs/model.md); an expressway
    leg its on-ramp (22), its mainline cells (24, a sum over cells) and its off-ramp (23)."""
    for d in range(S.od.shape[0]):
        od = S.od[d]
        if od.nroutes == 1:
            continue
        for y in range(od.route0, od.route0 + od.nroutes):
            rt = S.route[y]
            for ln in range(W):
                route[y, YW.time, ln] = 0.0
            for i in range(rt.leg0, rt.leg0 + rt.nlegs):
                lg = S.route_leg[i]
                for ln in range(W):
                    route[y, YW.time, ln] += leg[lg, LW.time, ln]  # (21), its legs' times set by _exit_admission
            if rt.exp >= 0:
                a, b = rt.exp_a, rt.exp_b + 1
                for ln in range(W):
                    route[y, YW.time, ln] += tt_cum[b, ln] - tt_cum[a, ln]
                if rt.onramp >= 0:
                    for ln in range(W):
                        route[y, YW.time, ln] += onr[rt.onramp, OW.tt, ln]
                if rt.offramp >= 0:
                    for ln in range(W):
                        route[y, YW.time, ln] += offr[rt.offramp, FW.tt, ln]


@njit(inline="always")
def _route_choice(S, W, u, dem_k, mu, eps, route, weight, tmp):
    """Eqs. (32)-(34): the logit shares theta (32), the guidance theta-hat by stick breaking of the
    guidance variables, the actual choice theta + eps (theta-hat - theta) (33), the split q (34)."""
    TMIN, ZSUM, REST = 0, 1, 2  # lane vectors in tmp
    g0 = S.ctrl_g_start
    for d in range(S.od.shape[0]):
        m = int(S.od[d].nroutes)
        y0 = int(S.od[d].route0)
        if m == 1:
            for ln in range(W):
                route[y0, YW.share, ln] = 1.0
                route[y0, YW.q, ln] = dem_k[d]
            continue
        for ln in range(W):
            tmp[TMIN, ln] = np.inf
            tmp[ZSUM, ln] = 0.0
            tmp[REST, ln] = 1.0
        for y in range(y0, y0 + m):
            for ln in range(W):
                t = route[y, YW.time, ln]
                tmp[TMIN, ln] = t if t < tmp[TMIN, ln] else tmp[TMIN, ln]
        for jj in range(m):
            for ln in range(W):
                dt = route[y0 + jj, YW.time, ln] - tmp[TMIN, ln]
                z = np.exp(-mu * dt) if dt > 0.0 else 1.0  # the fastest route's weight is 1
                weight[jj, ln] = z
                tmp[ZSUM, ln] += z
        goff = g0 + S.od[d].goff
        epsd, demd = eps[d], dem_k[d]
        for jj in range(m):
            last = jj == m - 1
            for ln in range(W):
                if last:
                    hat = tmp[REST, ln]
                else:
                    hat = tmp[REST, ln] * u[goff + jj, ln]
                    tmp[REST, ln] -= hat
                th = weight[jj, ln] / tmp[ZSUM, ln]
                share = th + epsd * (hat - th)
                route[y0 + jj, YW.share, ln] = share
                route[y0 + jj, YW.q, ln] = share * demd


@njit(inline="always")
def _time_spent(S, W, n, queue, cell, onr, offr, tmp):
    """Eq. (35)'s term of this step: T_s times the vehicles inside and queued at their origins (``tmp[KW.tts]``)."""
    QUEUED = 0  # a lane vector in tmp
    for ln in range(W):
        tmp[KW.tts, ln] = 0.0  # first what is inside
        tmp[QUEUED, ln] = 0.0
    for lg in range(n.shape[0]):
        for ln in range(W):
            tmp[KW.tts, ln] += n[lg, ln]
    for g in range(cell.shape[0]):
        ls = S.cell[g].ls
        for ln in range(W):
            tmp[KW.tts, ln] += cell[g, CW.total, ln] * ls
    for o in range(onr.shape[0]):
        lr = S.onramp[o].lr
        for ln in range(W):
            tmp[KW.tts, ln] += onr[o, OW.total, ln] * lr
    for f in range(offr.shape[0]):
        lr = S.offramp[f].lr
        for ln in range(W):
            tmp[KW.tts, ln] += offr[f, FW.total, ln] * lr
    for y in range(queue.shape[0]):
        for ln in range(W):
            tmp[QUEUED, ln] += queue[y, ln]
    for ln in range(W):
        tmp[KW.tts, ln] = S.ts * (tmp[KW.tts, ln] + tmp[QUEUED, ln])


@njit(inline="always")
def _join_queues(S, W, queue, route, tmp):
    """The demand q^y of the step joins its route's origin queue; sets what was generated (``tmp[KW.generated]``)."""
    ts = S.ts
    for ln in range(W):
        tmp[KW.generated, ln] = 0.0
    for y in range(queue.shape[0]):
        for ln in range(W):
            queue[y, ln] += route[y, YW.q, ln] * ts
            tmp[KW.generated, ln] += route[y, YW.q, ln] * ts


# ---------------------------------------------------------------- III-A: expressway flows
@njit(inline="always")
def _onramp_merge(S, W, u, Kon, onr, on_cls, cell, tmp):
    """Eqs. (5)-(6): each on-ramp sends min(sigma, delta of its cell) times eta, by class; what it
    sends is taken off the room its cell leaves the upstream cell, eq. (8)."""
    RATIO = 0  # a lane vector in tmp
    eta0 = S.ctrl_eta_start
    for o in range(onr.shape[0]):
        g = S.onramp[o].cell
        for ln in range(W):
            Q = min(onr[o, OW.sending, ln], cell[g, CW.receiving, ln]) * u[eta0 + o, ln]
            onr[o, OW.flow, ln] = Q
            cell[g, CW.room, ln] -= Q
            total = onr[o, OW.total, ln]
            tmp[RATIO, ln] = Q / total if total > 0.0 else 0.0
        for j in range(Kon.shape[1]):
            for ln in range(W):
                on_cls[o, j, ln] = tmp[RATIO, ln] * Kon[o, j, ln]


@njit(inline="always")
def _mainline_flows(S, W, slot, cell, offr, tmp):
    """Eqs. (1), (8) with FIFO diverges: a cell sends sigma, shared by class in proportion to
    density; if the next cell's room (8) or its off-ramp's receiving flow cannot take its part,
    every class of the cell is held back by the same factor (first in, first out). An empty cell
    (K <= 0) sends nothing."""
    RATIO, LEAVING, GOING_ON, HOLD = 0, 1, 2, 3  # lane vectors in tmp
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        last = x.last
        for g in range(x.first, x.end):
            c = S.cell[g]
            s0, s1, f = c.slot0, c.slot1, c.offramp
            for ln in range(W):
                tmp[RATIO, ln] = cell[g, CW.sending, ln] / cell[g, CW.total, ln]
                tmp[LEAVING, ln] = 0.0  # to the off-ramp
                tmp[GOING_ON, ln] = 0.0  # to the next cell
            for sl in range(s0, s1):
                leaves = S.slot[sl].offramp_cls >= 0
                for ln in range(W):
                    q = 0.0 if cell[g, CW.total, ln] <= 0.0 else tmp[RATIO, ln] * slot[sl, SW.density, ln]
                    slot[sl, SW.flow, ln] = q
                    if leaves:
                        tmp[LEAVING, ln] += q
                    else:
                        tmp[GOING_ON, ln] += q
            held = False
            for ln in range(W):
                p = 1.0
                if g != last:
                    p = min(p, _fifo(tmp[GOING_ON, ln], cell[g + 1, CW.room, ln]))
                if f >= 0:
                    p = min(p, _fifo(tmp[LEAVING, ln], offr[f, FW.receiving, ln]))
                # holding back multiplies by p < 1; an empty cell's zero flows stay as they are
                hold = p < 1.0 and not cell[g, CW.total, ln] <= 0.0
                tmp[HOLD, ln] = p if hold else 1.0
                held |= hold
            if held:  # (a lane not held back multiplies by 1: exact)
                for sl in range(s0, s1):
                    for ln in range(W):
                        slot[sl, SW.flow, ln] *= tmp[HOLD, ln]


@njit(inline="always")
def _upstream_entry(S, W, queue, cell, route, exw, tmp):
    """Eq. (9): the routes starting at a direction's upstream end enter its first cell from their
    queues, the same share of each, up to the cell's room."""
    WANT = 0  # a lane vector in tmp
    ts = S.ts
    for y in range(route.shape[0]):
        for ln in range(W):
            route[y, YW.entry, ln] = 0.0
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        y0, y1, first = x.orig_route0, x.orig_route1, x.first
        for ln in range(W):
            tmp[WANT, ln] = 0.0
        for y in range(y0, y1):
            for ln in range(W):
                tmp[WANT, ln] += queue[y, ln] / ts
        for ln in range(W):
            exw[e, EW.entry_share, ln] = _fifo(tmp[WANT, ln], cell[first, CW.room, ln])
        for y in range(y0, y1):
            for ln in range(W):
                route[y, YW.entry, ln] = queue[y, ln] / ts * exw[e, EW.entry_share, ln]


# ---------------------------------------------------------------- III-B: region flows
@njit(inline="always")
def _origin_admission(S, W, queue, reg, route):
    """Origin admission: a region takes its routes' origin queues while there is room left after
    this step's transfers into it, so that n <= n_max (36); the same share alpha of each."""
    ts = S.ts
    for r in range(reg.shape[0]):
        for ln in range(W):
            reg[r, RW.origin_want, ln] = 0.0
    for y in range(queue.shape[0]):
        r = S.route[y].origin_region
        if r >= 0:
            for ln in range(W):
                reg[r, RW.origin_want, ln] += queue[y, ln] / ts
    for r in range(reg.shape[0]):
        nmax = S.region[r].nmax
        for ln in range(W):
            space = max(nmax - reg[r, RW.acc, ln] - ts * reg[r, RW.inflow, ln], 0.0) / ts
            reg[r, RW.alpha, ln] = _fifo(reg[r, RW.origin_want, ln], space)
    for y in range(queue.shape[0]):
        r = S.route[y].origin_region
        if r >= 0:
            for ln in range(W):
                route[y, YW.admit, ln] = queue[y, ln] / ts * reg[r, RW.alpha, ln]
        else:
            for ln in range(W):
                route[y, YW.admit, ln] = route[y, YW.entry, ln]


# ---------------------------------------------------------------- the updates
@njit(inline="always")
def _update_regions(S, W, n, Kon, queue, reg, leg, bnd, onr, off_cls, route, exw, tmp):
    """Eq. (18): n^y += T_s (what enters - what leaves) per leg. A leg loses its trips completed
    (14), the admitted share of its transfers over a boundary (15), (19) (into the next leg) or
    onto an on-ramp (16), (17), (20) (into the ramp's class, the inflow of eq. (6)); it gains its
    origin queue's admission or an off-ramp's discharge (7). Sets the trips completed (veh/s, ``tmp[KW.done]``)."""
    ts = S.ts
    for ln in range(W):
        tmp[KW.done, ln] = 0.0
    for lg in range(n.shape[0]):
        for ln in range(W):
            leg[lg, LW.dn, ln] = 0.0
    for lg in range(n.shape[0]):
        L = S.leg[lg]
        end, ex = L.end, L.exit
        if end == LEG_END_COMPLETE:
            for ln in range(W):
                out = leg[lg, LW.demand, ln]
                tmp[KW.done, ln] += out
                leg[lg, LW.dn, ln] -= out
        elif end == LEG_END_BOUNDARY:
            nxt = L.next
            for ln in range(W):
                out = leg[lg, LW.demand, ln] * bnd[ex, BW.admitted, ln]
                leg[nxt, LW.dn, ln] += out
                leg[lg, LW.dn, ln] -= out
        else:
            j = L.onramp_cls
            lr = S.onramp[ex].lr
            for ln in range(W):
                out = leg[lg, LW.demand, ln] * onr[ex, OW.admitted, ln]
                Kon[ex, j, ln] += out * ts / lr  # (6) inflow
                leg[lg, LW.dn, ln] -= out
    for y in range(queue.shape[0]):
        rt = S.route[y]
        lg = rt.first_leg
        if lg >= 0:
            r = rt.origin_region
            for ln in range(W):
                leg[lg, LW.dn, ln] += route[y, YW.admit, ln]
                queue[y, ln] *= 1.0 - reg[r, RW.alpha, ln]  # exactly empty when all is admitted
        elif rt.origin_exp >= 0:
            e = rt.origin_exp
            for ln in range(W):
                queue[y, ln] *= 1.0 - exw[e, EW.entry_share, ln]
    for f in range(S.offramp.shape[0]):
        for j in range(S.offramp[f].ncls):
            lg = S.f_cls_leg[f, j]
            for ln in range(W):
                leg[lg, LW.dn, ln] += off_cls[f, j, ln]
    for lg in range(n.shape[0]):
        for ln in range(W):
            n[lg, ln] += ts * leg[lg, LW.dn, ln]  # (18)


@njit(inline="always")
def _update_expressway(S, W, Kon, Koff, slot, on_cls, off_cls, route, exw, tmp):
    """Eqs. (6), (7), (10): the ramps' and mainline cells' densities, class by class: off-ramp
    discharge (7), metered on-ramp outflow merging into its cell (6), (10), cell to cell and cell
    to off-ramp (10), (7), upstream entry (9). Sets what left the network (veh/s, ``tmp[KW.exited]``): the trips
    completed and the directions' outflows."""
    ts = S.ts
    for ln in range(W):
        tmp[KW.exited, ln] = tmp[KW.done, ln]
    for f in range(S.offramp.shape[0]):
        lr = S.offramp[f].lr
        for j in range(S.offramp[f].ncls):
            for ln in range(W):
                Koff[f, j, ln] -= off_cls[f, j, ln] * ts / lr  # (7) outflow
    for o in range(S.onramp.shape[0]):
        rp = S.onramp[o]
        lr, ls = rp.lr, rp.ls
        for j in range(rp.ncls):
            sl = S.o_cls_slot[o, j]
            for ln in range(W):
                q = on_cls[o, j, ln]
                Kon[o, j, ln] -= q * ts / lr  # (6) metered outflow
                slot[sl, SW.density, ln] += q * ts / ls  # (10) merge inflow
    for e in range(S.exp.shape[0]):
        c = S.cell[S.exp[e].last]
        _sum_slots(W, slot, SW.flow, c.slot0, c.slot1, exw, e, EW.outflow)
        for ln in range(W):
            tmp[KW.exited, ln] += exw[e, EW.outflow, ln]
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        fac = ts / x.ls
        lr = x.lr
        for g in range(x.first, x.end):
            c = S.cell[g]
            f = c.offramp
            for sl in range(c.slot0, c.slot1):
                j = S.slot[sl].offramp_cls
                nxt = S.slot[sl].next
                for ln in range(W):
                    slot[sl, SW.density, ln] -= slot[sl, SW.flow, ln] * fac
                if j >= 0:
                    for ln in range(W):
                        Koff[f, j, ln] += slot[sl, SW.flow, ln] * ts / lr  # (7) inflow
                elif nxt >= 0:
                    for ln in range(W):
                        slot[nxt, SW.density, ln] += slot[sl, SW.flow, ln] * fac  # (10)
    for e in range(S.exp.shape[0]):
        x = S.exp[e]
        ls = x.ls
        for y in range(x.orig_route0, x.orig_route1):
            sl = S.route[y].first_slot
            for ln in range(W):
                slot[sl, SW.density, ln] += route[y, YW.entry, ln] * ts / ls  # (9), (10)


# ---------------------------------------------------------------- the record
@njit(inline="always")
def _record_state(S, W, ro, rec, k, pid, n, queue, reg, leg, cell, onr, offr, route, tmp):
    """The record's state at k: accumulations, densities, origin queues, the shares chosen, the
    step's TTS and what each region exit holds back, n (1 - phi) on the legs to it."""
    for ln in range(W):
        if ln > 0 and pid[ln] == pid[ln - 1]:
            break  # a lane that repeats the one before it pads the last block: it is not recorded
        rk = rec[pid[ln], k]
        for i in range(rk.shape[0]):
            rk[i] = 0.0
        for r in range(reg.shape[0]):
            rk[ro.region_acc + r] = reg[r, RW.acc, ln]
        for g in range(cell.shape[0]):
            rk[ro.exp_acc + S.cell[g].exp] += cell[g, CW.total, ln] * S.cell[g].ls
            rk[ro.density + g] = cell[g, CW.total, ln] * 1000.0
        for o in range(onr.shape[0]):
            rk[ro.ramp_acc + S.onramp[o].exp] += onr[o, OW.total, ln] * S.onramp[o].lr
        for f in range(offr.shape[0]):
            rk[ro.ramp_acc + S.offramp[f].exp] += offr[f, FW.total, ln] * S.offramp[f].lr
        for y in range(queue.shape[0]):
            rk[ro.queue + S.route[y].origin_node] += queue[y, ln]
        i = ro.share
        for d in range(S.od.shape[0]):
            od = S.od[d]
            if od.nroutes > 1:
                for y in range(od.route0, od.route0 + od.nroutes):
                    rk[i] = route[y, YW.share, ln]
                    i += 1
        rk[ro.tts] = tmp[KW.tts, ln]
        n_onramps = onr.shape[0]
        for lg in range(n.shape[0]):
            L = S.leg[lg]
            if L.end == LEG_END_ONRAMP:
                rk[ro.held + L.exit] += n[lg, ln] * (1.0 - leg[lg, LW.phi, ln])
            elif L.end == LEG_END_BOUNDARY:
                rk[ro.held + n_onramps + L.exit] += n[lg, ln] * (1.0 - leg[lg, LW.phi, ln])


@njit(inline="always")
def _record_flows(S, W, ro, rec, k, pid, leg, bnd, onr, exw):
    """The record's flows during [k, k+1): per region its trips completed and M (14)-(15) and F
    (16)-(17), per boundary direction and on-ramp what crossed, per direction its outflow."""
    for ln in range(W):
        if ln > 0 and pid[ln] == pid[ln - 1]:
            break  # padding, as in _record_state
        rk = rec[pid[ln], k]
        for lg in range(leg.shape[0]):
            L = S.leg[lg]
            out = leg[lg, LW.demand, ln]
            end = L.end
            r = L.region
            if end == LEG_END_COMPLETE:
                rk[ro.region_done + r] += out
                rk[ro.region_M + r] += out
            elif end == LEG_END_BOUNDARY:
                b = L.exit
                out *= bnd[b, BW.admitted, ln]
                rk[ro.region_M + r] += out
                rk[ro.boundary_flow + b] += out
            else:
                out *= onr[L.exit, OW.admitted, ln]
                rk[ro.region_F + r] += out
        for o in range(onr.shape[0]):
            rk[ro.onramp_flow + o] = onr[o, OW.flow, ln]
        for e in range(exw.shape[0]):
            rk[ro.exp_out + e] = exw[e, EW.outflow, ln]


@njit(inline="always")
def _conservation_error(S, W, ro, rec, k, pid, n, Kon, Koff, queue, cum, slot, tmp):
    """Entered - exited - inside - queued after the update (recorded runs): 0 up to rounding (``tmp[KW.err]``)."""
    for ln in range(W):
        inside = 0.0
        for lg in range(n.shape[0]):
            inside += n[lg, ln]
        for sl in range(slot.shape[0]):
            inside += slot[sl, SW.density, ln] * S.cell[S.slot[sl].cell].ls
        for o in range(Kon.shape[0]):
            lr = S.onramp[o].lr
            for j in range(Kon.shape[1]):
                inside += Kon[o, j, ln] * lr
        for f in range(Koff.shape[0]):
            lr = S.offramp[f].lr
            for j in range(Koff.shape[1]):
                inside += Koff[f, j, ln] * lr
        queued = 0.0
        for y in range(queue.shape[0]):
            queued += queue[y, ln]
        tmp[KW.err, ln] = cum[0, ln] - cum[1, ln] - inside - queued
        rec[pid[ln], k, ro.cons_err] = tmp[KW.err, ln]


# ---------------------------------------------------------------- a block of W particles over the window
@njit(inline="always")
def _gather(S, pid, n, K, Kon, Koff, queue, cum, nb, slot, Konb, Koffb, queueb, cumb):
    """Copy the block's particles' state into its lanes: [element, lane]. (Element by element, here and in
    :func:`_scatter`: a slice assignment makes numba compile the string formatting of its shape-mismatch
    error, about 7 s of a cold start.)"""
    for ln in range(pid.shape[0]):
        p = pid[ln]
        for i in range(nb.shape[0]):
            nb[i, ln] = n[p, i]
        for i in range(Konb.shape[0]):
            for j in range(Konb.shape[1]):
                Konb[i, j, ln] = Kon[p, i, j]
        for i in range(Koffb.shape[0]):
            for j in range(Koffb.shape[1]):
                Koffb[i, j, ln] = Koff[p, i, j]
        for i in range(queueb.shape[0]):
            queueb[i, ln] = queue[p, i]
        for i in range(cumb.shape[0]):
            cumb[i, ln] = cum[p, i]
        for sl in range(S.slot.shape[0]):
            slot[sl, SW.density, ln] = K[p, S.slot[sl].cell, S.slot[sl].cls]


@njit(inline="always")
def _scatter(S, p0, n, K, Kon, Koff, queue, cum, nb, slot, Konb, Koffb, queueb, cumb):
    """Copy the lanes of the block's own particles (not the padding) back into the state."""
    for ln in range(min(nb.shape[1], n.shape[0] - p0)):
        p = p0 + ln
        for i in range(nb.shape[0]):
            n[p, i] = nb[i, ln]
        for i in range(Konb.shape[0]):
            for j in range(Konb.shape[1]):
                Kon[p, i, j] = Konb[i, j, ln]
        for i in range(Koffb.shape[0]):
            for j in range(Koffb.shape[1]):
                Koff[p, i, j] = Koffb[i, j, ln]
        for i in range(queueb.shape[0]):
            queue[p, i] = queueb[i, ln]
        for i in range(cumb.shape[0]):
            cum[p, i] = cumb[i, ln]
        for sl in range(S.slot.shape[0]):
            K[p, S.slot[sl].cell, S.slot[sl].cls] = slot[sl, SW.density, ln]


@njit(cache=True, error_model="numpy", pipeline_class=NoAliasKernelCompiler)
def _steps(S, lanes, ro, pid, state, work, ctrl, spc, dem, mu, eps, record, rec, sums):
    """Advance a block's lanes (``state``: its state, [element, lane]) over ``dem.shape[0]`` steps of T_s;
    add each lane's TTS (veh*s) to ``sums[0]`` and keep its max |conservation error| in ``sums[1]``.

    The loop's body is the step: its stages in the order of the paper's sections, all flows from the state
    at k, then applied. Each lane's TTS term goes to ``tmp[KW.tts]`` and, when recording, its conservation
    error after the step to ``tmp[KW.err]``. (The stages are called here rather than from a step function
    inlined into this one: numba inlines by copying the callee's IR with its scope, and a step made of
    inlined stages took half a minute to copy.) This is compiled apart from :func:`_block`, with every array
    argument ``noalias`` (:class:`~mixflow.model.pipeline.NoAliasKernelCompiler`): they are distinct
    allocations, and knowing it lets the compiler turn the lane loops into SIMD instructions."""
    W = len(lanes)
    n, Kon, Koff, queue, cum, u = state
    reg, leg, bnd, cell, tt_cum, slot, onr, on_cls, offr, off_cls, route, weight, exw, tmp = work
    tts_b, err_b = sums
    n_ctrl_steps = ctrl.shape[1]
    kc_now = -1
    ts = S.ts
    for k in range(dem.shape[0]):
        kc = min(k // spc, n_ctrl_steps - 1)
        if kc != kc_now:
            for ln in range(W):
                for i in range(u.shape[0]):
                    u[i, ln] = ctrl[pid[ln], kc, i]
            kc_now = kc
        dem_k = dem[k]
        _region_speeds(S, W, n, reg)  # III-B
        _mainline_cells(S, W, slot, cell, tt_cum)  # III-A
        _ramp_cells(S, W, Kon, Koff, onr, offr)
        _leg_exit_demand(S, W, n, reg, leg, bnd, onr)  # III-B
        _exit_admission(S, W, u, Koff, reg, leg, bnd, onr, offr, off_cls)
        _route_times(S, W, reg, leg, tt_cum, onr, offr, route)  # IV
        _route_choice(S, W, u, dem_k, mu, eps, route, weight, tmp)
        _time_spent(S, W, n, queue, cell, onr, offr, tmp)  # V-A, with the state at k
        if record:
            _record_state(S, W, ro, rec, k, pid, n, queue, reg, leg, cell, onr, offr, route, tmp)
        _join_queues(S, W, queue, route, tmp)
        _onramp_merge(S, W, u, Kon, onr, on_cls, cell, tmp)  # III-A
        _mainline_flows(S, W, slot, cell, offr, tmp)
        _upstream_entry(S, W, queue, cell, route, exw, tmp)
        _origin_admission(S, W, queue, reg, route)  # III-B
        _update_regions(S, W, n, Kon, queue, reg, leg, bnd, onr, off_cls, route, exw, tmp)
        _update_expressway(S, W, Kon, Koff, slot, on_cls, off_cls, route, exw, tmp)
        for ln in range(W):
            cum[0, ln] += tmp[KW.generated, ln]
            cum[1, ln] += ts * tmp[KW.exited, ln]
        if record:
            _record_flows(S, W, ro, rec, k, pid, leg, bnd, onr, exw)
            _conservation_error(S, W, ro, rec, k, pid, n, Kon, Koff, queue, cum, slot, tmp)
        for ln in range(W):
            tts_b[ln] += tmp[KW.tts, ln]
            e = abs(tmp[KW.err, ln])
            if not e <= err_b[ln] and err_b[ln] == err_b[ln]:  # NaN sticks: it must not pass as 0
                err_b[ln] = e


@njit(inline="always")
def _block_body(T, lanes, p0, ro, n_, K_, Kon_, Koff_, queue_, cum_, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """Advance particles p0 .. p0 + W - 1 (W = len(lanes), a constant the code is compiled for) over
    ``dem.shape[0]`` steps in place (:func:`_steps`); set their TTS (veh*s) and max |conservation error|.
    Lanes past the last particle repeat it (their results are dropped)."""
    S = _records(T)
    W = len(lanes)
    P = n_.shape[0]
    pid = np.empty(W, np.int64)
    for ln in range(W):
        pid[ln] = min(p0 + ln, P - 1)
    work = _work(S, W, Kon_.shape[2], Koff_.shape[2])
    slot, tmp = work[5], work[13]  # (in _work's order)
    # the block's state, particles side by side: [element, lane]
    n = np.empty((n_.shape[1], W))
    Kon = np.empty((Kon_.shape[1], Kon_.shape[2], W))
    Koff = np.empty((Koff_.shape[1], Koff_.shape[2], W))
    queue = np.empty((queue_.shape[1], W))
    cum = np.empty((2, W))
    _gather(S, pid, n_, K_, Kon_, Koff_, queue_, cum_, n, slot, Kon, Koff, queue, cum)
    u = np.empty((ctrl.shape[2], W))  # the controls of the current control step
    sums = (np.zeros(W), np.zeros(W))
    tmp[KW.err] = 0.0  # set by recorded steps only
    _steps(S, lanes, ro, pid, (n, Kon, Koff, queue, cum, u), work, ctrl, spc, dem, mu, eps, record, rec, sums)
    _scatter(S, p0, n_, K_, Kon_, Koff_, queue_, cum_, n, slot, Kon, Koff, queue, cum)
    for ln in range(min(W, P - p0)):
        tts[p0 + ln] = sums[0][ln]
        err[p0 + ln] = sums[1][ln]


@njit(cache=True, error_model="numpy", pipeline_class=KernelCompiler)
def _block(T, lanes, p0, ro, n_, K_, Kon_, Koff_, queue_, cum_, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """:func:`_block_body` as a function of its own, compiled once per lane count: what the rollouts call, through
    its address (:func:`_call_block`)."""
    _block_body(T, lanes, p0, ro, n_, K_, Kon_, Koff_, queue_, cum_, ctrl, spc, dem, mu, eps, record, rec, tts, err)


@njit(inline="always")
def _records(T):
    """The tables of :func:`mixflow.model.tables.kernel_arguments` with their bytes viewed as records again."""
    return KernelTables(
        T.ts, T.tt_queue_aware, T.ctrl_u_start, T.ctrl_eta_start, T.ctrl_g_start,
        T.region.view(REGION), T.leg.view(LEG), T.boundary.view(BOUNDARY), T.exp.view(EXPRESSWAY),
        T.cell.view(CELL), T.slot.view(SLOT), T.onramp.view(RAMP), T.offramp.view(RAMP), T.route.view(ROUTE),
        T.od.view(OD), T.o_cls_slot, T.f_cls_leg, T.max_routes, T.route_leg,
    )  # fmt: skip


@njit(cache=True, error_model="numpy", pipeline_class=KernelCompiler)
def _rollout_serial(block, T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """Advance every particle (row), ``len(lanes)`` at a time. State arrays are updated in place."""
    W = len(lanes)
    for b in range(-(-n.shape[0] // W)):
        _call_block(
            block, T, lanes, b * W, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err
        )


@njit(cache=True, parallel=True, error_model="numpy")
def _rollout_parallel(block, T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """As :func:`rollout_serial`, the blocks of particles spread over threads."""
    W = len(lanes)
    for b in prange(-(-n.shape[0] // W)):
        _call_block(
            block, T, lanes, b * W, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err
        )


@contextmanager
def _slp_vectorized(lanes):
    """numba compiles with LLVM's SLP vectorizer switched off (since numba 0.57, for miscompilations in the
    LLVM of the time); it is what turns a stage's unrolled lane loop into SIMD instructions, so the kernel is
    compiled with it on for more than one lane (one lane has no lane loops to vectorize and keeps numba's
    setting). The results are checked bit for bit against one lane, and to 1e-9 against the numpy
    reference, by the tests."""
    before = numba_config.SLP_VECTORIZE
    numba_config.SLP_VECTORIZE = 1 if len(lanes) > 1 else before
    try:
        yield
    finally:
        numba_config.SLP_VECTORIZE = before


def rollout_serial(T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """Advance every particle (row), ``len(lanes)`` at a time, in place: the state's arrays, ``tts`` [P]
    (veh*s), ``err`` [P] (max |conservation error|, recorded runs) and, if ``record``, ``rec`` [P, steps, width].
    Compiled on its first call for each lane count (with :func:`_slp_vectorized`), then from numba's cache."""
    block = block_address(T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err)
    with _slp_vectorized(lanes):
        _rollout_serial(
            block, T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err
        )


def rollout_parallel(T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err):
    """As :func:`rollout_serial`, the blocks of particles spread over threads."""
    block = block_address(T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err)
    with _slp_vectorized(lanes):
        _rollout_parallel(
            block, T, lanes, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err
        )


# ---- the block called through its address. A call of one numba function from another links the callee's code
# into the caller's and optimises and compiles it again there: with the block (and the step loop in it) called
# directly, each rollout (serial and parallel, for each lane count) compiled the whole step again, three times in
# all for the parallel one (its block function, the threads' function, the rollout). Called through its address,
# the block is compiled once per lane count and each rollout, a loop around the call, in a few seconds.


@intrinsic
def _call_block(typingctx, addr, T, lanes, p0, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec,
                tts, err):  # fmt: skip
    """``_block(T, lanes, p0, ...)``, the compiled :func:`_block` at ``addr`` (:func:`block_address`) called in
    numba's own calling convention, as a direct call would be, without its code linked into the caller's."""
    argtys = (T, lanes, p0, ro, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, tts, err)
    if argtys not in _block.overloads:  # block_address compiles it for the rollout's own argument types
        raise TypingError(f"_block is not compiled for the types it is called with here: {argtys}")

    def codegen(context, builder, signature, args):
        fnty = context.call_conv.get_function_type(types.none, argtys)
        fn = builder.inttoptr(args[0], fnty.as_pointer())
        status, _ = context.call_conv.call_function(builder, fn, types.none, argtys, args[1:])
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return context.get_dummy_value()

    return types.none(addr, *argtys), codegen


def block_types(args) -> tuple:
    """The argument types of the :func:`_block` a rollout with arguments ``args`` (``rollout_serial``'s, from
    ``T``) calls: the rollout's own, with the block's first particle ``p0`` (an int64) after ``lanes``."""
    t = tuple(typeof(a) for a in args)
    return t[:2] + (types.int64,) + t[2:]


_ADDRESSES: dict = {}  # the address of _block for each kind of rollout arguments, in this process
_TABLES: dict = {}  # id(T) -> (T, its key): T is kept, so its id is not another's while it is here


def _array_key(a) -> tuple:
    """What numba's type of an array depends on."""
    f = a.flags
    return a.dtype, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned


def _key(args) -> tuple:
    """A key that tells apart any two rollout arguments whose numba types differ (cheaper than typing them)."""
    T, lanes, ro = args[:3]
    hit = _TABLES.get(id(T))
    if hit is None or hit[0] is not T:
        if len(_TABLES) >= 16:
            _TABLES.clear()
        fields = tuple(_array_key(x) if isinstance(x, np.ndarray) else type(x) for x in T)
        hit = _TABLES[id(T)] = (T, (type(T), fields))
    return (hit[1], type(lanes), tuple(map(type, lanes)), type(ro), tuple(map(type, ro))) + tuple(
        _array_key(a) if isinstance(a, np.ndarray) else type(a) for a in args[3:]
    )


def block_address(*args) -> int:
    """The address of :func:`_block` compiled for a rollout with arguments ``args`` (``rollout_serial``'s: loaded
    from numba's cache, or compiled with :func:`_slp_vectorized`, on the first call in a process)."""
    key = _key(args)
    addr = _ADDRESSES.get(key)
    if addr is None:
        sig = block_types(args)
        with _slp_vectorized(args[1]):
            _block.compile(sig)
        cres = _block.overloads[sig]
        addr = _ADDRESSES[key] = cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name)
    return addr
