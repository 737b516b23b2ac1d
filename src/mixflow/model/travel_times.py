"""Eqs. (21)-(31) on the numpy side: every route's estimated travel time from the state's totals.

Used by the numpy reference (:mod:`mixflow.model.reference`), the initial split of the
scenario's vehicles over routes (:func:`mixflow.model.state.initial_state`) and the MPC's
do-nothing guidance; the compiled kernel has its own loop version, cross-tested with this one.
"""

from __future__ import annotations

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.spec import NetworkSpec

__all__ = ["route_travel_times", "cell_params"]


def cell_params(A):
    """The mainline cells' V_f1, C_1, K_j1, w_1 and L_s, cell by cell (from their expressway)."""
    e = A.g_exp
    return A.e_vf1[e], A.e_c1[e], A.e_kj1[e], A.e_w1[e], A.e_ls[e]


def route_travel_times(spec: NetworkSpec, nr, Ktot, Kon_tot, Koff_tot, phi_leg=None):
    """Eqs. (21)-(31): estimated travel time of every route [P, n_routes] from the totals.

    A route's time is the sum over its legs: ATL / v(n) for each region leg (21), and
    for its expressway leg the on-ramp (22), the mainline cells it drives, each
    L_s / V (24, read as a sum over cells), and the off-ramp (23). The final arterial
    leg after an off-ramp is included (the gap in eqs. (27) and (30)). With the
    queue-aware reading and ``phi_leg`` [P, n_legs] (the share of its demand each leg's
    exit admits), a region leg takes ATL / (v phi) instead (docs/model.md); without
    ``phi_leg`` nothing is taken to be held back (phi = 1, eq. (21)).
    """
    A = spec.arrays
    P = nr.shape[0]
    v = eq.region_speeds(nr, A)  # [P, nR]
    ny = len(A.y_first_leg)
    T = np.zeros((P, ny))
    qa = bool(A.tt_queue_aware) and phi_leg is not None
    for y in range(ny):
        for j in range(A.y_nlegs[y]):
            lg = A.y_legs[y, j]
            if qa:
                T[:, y] += eq.queue_aware_time(A.leg_atl[lg], v[:, A.leg_region[lg]], phi_leg[:, lg])
            else:
                T[:, y] += A.leg_atl[lg] / v[:, A.leg_region[lg]]
    if len(A.g_exp):
        vf1, c1, kj1, w1, ls = cell_params(A)
        tt = eq.cell_travel_time(ls, Ktot, vf1, w1, kj1)  # [P, nCells]
        e_on, e_off = A.o_exp, A.f_exp
        tt_on = eq.cell_travel_time(A.e_lr[e_on], Kon_tot, A.e_vf2[e_on], A.e_w2[e_on], A.e_kj2[e_on])
        tt_off = eq.cell_travel_time(A.e_lr[e_off], Koff_tot, A.e_vf2[e_off], A.e_w2[e_off], A.e_kj2[e_off])
        for y in range(ny):
            if A.y_exp[y] < 0:
                continue
            T[:, y] += tt[:, A.y_exp_a[y] : A.y_exp_b[y] + 1].sum(1)
            if A.y_onramp[y] >= 0:
                T[:, y] += tt_on[:, A.y_onramp[y]]
            if A.y_offramp[y] >= 0:
                T[:, y] += tt_off[:, A.y_offramp[y]]
    return T
