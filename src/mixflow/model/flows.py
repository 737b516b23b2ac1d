"""Stages 1 and 1b of a model step on the numpy side: what follows from the state alone.

The regions' speeds (13), the cells' and ramps' demands and supplies (1)-(4), (12), and what each region exit
admits of its demand (14)-(20), all from the state at k and the perimeter rates; and from them every route's
estimated travel time as route choice sees it (:func:`route_times`, eqs. 21-31). The numpy reference step
(:mod:`mixflow.model.reference`) builds on these; the MPC reads :func:`route_times` for its do-nothing guidance.
The compiled kernel has its own loop version of all of it, cross-tested with this one.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_COMPLETE, LEG_END_ONRAMP, NetworkSpec
from mixflow.model.state import State
from mixflow.model.travel_times import cell_params, route_travel_times

__all__ = ["incidence", "state_flows", "route_times"]


def _onehot(idx, n):
    idx = np.asarray(idx)
    m = np.zeros((len(idx), n))
    ok = idx >= 0
    m[np.flatnonzero(ok), idx[ok]] = 1.0
    return m


@lru_cache(maxsize=32)
def incidence(spec: NetworkSpec):
    """One-hot incidence matrices of the network's index tables (legs to regions, exits, ...), so that the sums
    over index sets of the equations read as matrix products."""
    A = spec.arrays
    nR, nB, nOn = len(A.r_vf), len(A.b_from), len(A.o_exp)
    leg_end = A.leg_end
    return {
        "leg_region": _onehot(A.leg_region, nR),  # [nLeg, nR]
        "leg_b": _onehot(np.where(leg_end == LEG_END_BOUNDARY, A.leg_exit, -1), nB),  # [nLeg, nB]
        "leg_on": _onehot(np.where(leg_end == LEG_END_ONRAMP, A.leg_exit, -1), nOn),  # [nLeg, nOn]
        "b_to": _onehot(A.b_to, nR),  # [nB, nR]
        "b_from": _onehot(A.b_from, nR),
        "f_region": _onehot(A.f_region, nR),  # [nOff, nR]
        "o_region": _onehot(A.o_region, nR),
        "complete": (leg_end == LEG_END_COMPLETE).astype(float),
        "first_leg_region": _onehot(np.where(A.y_first_leg >= 0, A.leg_region[np.maximum(A.y_first_leg, 0)], -1), nR),
        "origin_node": _onehot(A.y_origin_node, len(spec.origin_nodes)),
    }


def state_flows(spec: NetworkSpec, st: State, u: np.ndarray) -> dict:
    """Stages 1 and 1b of a step: what follows from the state at k and the perimeter rates ``u``."""
    A = spec.arrays
    I = incidence(spec)

    # ---- 1. regions (13), cells and ramps (1)-(4), (12)
    nr = st.n @ I["leg_region"]  # [P, nR]
    v = eq.region_speeds(nr, A)
    Ktot = st.K.sum(2)
    Kon_tot = st.Kon.sum(2)
    Koff_tot = st.Koff.sum(2)
    vf1, c1, kj1, w1, ls = cell_params(A)
    cap = np.broadcast_to(c1, Ktot.shape).copy()
    merge = (A.g_onramp >= 0) & (A.e_bn[A.g_exp] == 1)
    if merge.any():
        e = A.g_exp[merge]
        cap[:, merge] = eq.merge_capacity(Ktot[:, merge], A.e_cb[e], A.e_kcb[e], kj1[merge], A.e_lam[e])
    sigma = eq.ctm_sending(Ktot, vf1, cap)  # (1), C_1 -> C_max at merges (12)
    delta = eq.ctm_receiving(Ktot, w1, kj1, c1)  # (3)
    eo, ef = A.o_exp, A.f_exp
    sigma_on = eq.ctm_sending(Kon_tot, A.e_vf2[eo], A.e_c2[eo])  # (2)
    delta_on = eq.ctm_receiving(Kon_tot, A.e_w2[eo], A.e_kj2[eo], A.e_c2[eo])  # (4)
    sigma_off = eq.ctm_sending(Koff_tot, A.e_vf2[ef], A.e_c2[ef])
    delta_off = eq.ctm_receiving(Koff_tot, A.e_w2[ef], A.e_kj2[ef], A.e_c2[ef])

    # ---- 1b. region exits (14)-(20): what each admits of its demand, from the state at k
    Mleg = eq.leg_outflow_demand(st.n, v[:, A.leg_region], A.leg_atl)  # (14)-(17)
    done = Mleg * I["complete"]  # (14) trips completed
    Db = (Mleg @ I["leg_b"]) * u  # u M per boundary direction (19)
    Fo = Mleg @ I["leg_on"]  # demand to each on-ramp (16)-(17)
    acc_on = eq.fifo_factor(Fo, delta_on)  # (20)
    R = eq.region_receiving(nr, A.r_cmax, A.r_nmax)  # (19)
    Din = Db @ I["b_to"] + sigma_off @ I["f_region"]
    psi = eq.fifo_factor(Din, R)  # shared by boundary inflow and off-ramp discharge
    b_flow = Db * psi[:, A.b_to]
    bleg = Mleg * (I["leg_b"] @ (u * psi[:, A.b_to]).T).T  # per-leg boundary transfer
    onleg = Mleg * (I["leg_on"] @ acc_on.T).T  # per-leg transfer to its on-ramp
    with np.errstate(invalid="ignore", divide="ignore"):
        share_off = np.where(Koff_tot[..., None] > 0, st.Koff / np.maximum(Koff_tot[..., None], 1e-300), 0.0)
    off_out = sigma_off[..., None] * share_off * psi[:, A.f_region][..., None]  # [P, nOff, Coff]
    phi_leg = np.ones_like(st.n)  # the share of its exit demand each leg's exit admits
    phi_leg = np.where(I["leg_b"].sum(1) > 0, (u * psi[:, A.b_to]) @ I["leg_b"].T, phi_leg)
    phi_leg = np.where(I["leg_on"].sum(1) > 0, acc_on @ I["leg_on"].T, phi_leg)

    return dict(locals())


def route_times(spec: NetworkSpec, st: State, controls=None) -> np.ndarray:
    """[P, n_routes] s: every route's estimated travel time at state ``st`` (eqs. 21-31, in the
    scenario's reading), as route choice sees it in the step from ``st``; ``controls`` [P, n_ctrl]
    (default all open) sets the perimeter rates that the queue-aware reading sees."""
    A = spec.arrays
    ctrl = np.ones((st.batch, spec.n_controls)) if controls is None else np.atleast_2d(controls)
    f = state_flows(spec, st, ctrl[:, A.ctrl_u_start : A.ctrl_eta_start])
    return route_travel_times(spec, f["nr"], f["Ktot"], f["Kon_tot"], f["Koff_tot"], f["phi_leg"])
