"""Readable numpy reference of one model step, vectorised over the batch axis.

This is the specification the compiled kernel (:mod:`mixflow.model.kernel`) is tested
against. It favours clarity over speed: sums over index sets are written with
one-hot incidence matrices.

One step k -> k+1 (all flows computed from the state at k, then applied):

1. region speeds (13) and cell/ramp demands and supplies (1)-(4), (12);
2. route travel times (21)-(31), logit choice (32), compliance (33), demand split (34);
3. the new demand joins the origin queues;
4. expressway flows: on-ramp merge with priority and metering (5), (6), (8); FIFO
   diverges to off-ramps; the upstream entry (9) from its queue;
5. region flows: trip completion (14), boundary transfer with perimeter control and
   the receiving limit (15), (19), transfer to on-ramps (16), (17), (20), off-ramp
   discharge into the region; origin demand admitted while there is room (n <= n_max);
6. conservation updates (6), (7), (10), (18) with forward Euler.
"""

from __future__ import annotations

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.flows import incidence, state_flows
from mixflow.model.records import record_layout
from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_ONRAMP, NetworkSpec
from mixflow.model.state import State
from mixflow.model.travel_times import route_travel_times

__all__ = ["step", "rollout"]


def route_demand(spec: NetworkSpec, T, ctrl, dem_k, mu, eps):
    """Eqs. (32)-(34): split each OD's demand over its routes [P, n_routes] (veh/s)."""
    A = spec.arrays
    P = T.shape[0]
    q = np.zeros((P, len(A.y_first_leg)))
    shares = np.zeros((P, len(A.y_first_leg)))
    g0 = int(A.ctrl_g_start)
    for d, routes in enumerate(spec.od_route_index):
        r = np.array(routes)
        if len(r) == 1:
            shares[:, r[0]] = 1.0
        else:
            theta = eq.logit_shares(T[:, r], mu)  # (32)
            goff = g0 + A.d_goff[d]
            theta_hat = eq.stick_breaking(ctrl[:, goff : goff + len(r) - 1])
            shares[:, r] = eq.compliance(theta, theta_hat, eps[d])  # (33)
        q[:, r] = shares[:, r] * dem_k[d]  # (34)
    return q, shares


def step(spec: NetworkSpec, st: State, ctrl: np.ndarray, dem_k: np.ndarray, mu: float, eps: float):
    """Advance every row of ``st`` by one step T_s; return ``(next_state, record)``."""
    A = spec.arrays
    I = incidence(spec)
    ts = float(A.ts)
    P = st.n.shape[0]
    u = ctrl[:, A.ctrl_u_start : A.ctrl_eta_start]  # [P, nB]
    eta = ctrl[:, A.ctrl_eta_start : A.ctrl_g_start]  # [P, nOn]
    f = state_flows(spec, st, u)  # ---- 1, 1b
    nr, Ktot, Kon_tot, Koff_tot = f["nr"], f["Ktot"], f["Kon_tot"], f["Koff_tot"]
    sigma, delta, sigma_on, delta_off = f["sigma"], f["delta"], f["sigma_on"], f["delta_off"]
    done, b_flow, bleg, onleg, off_out, phi_leg = (
        f["done"], f["b_flow"], f["bleg"], f["onleg"], f["off_out"], f["phi_leg"]
    )  # fmt: skip
    ls = f["ls"]
    eo, ef = A.o_exp, A.f_exp

    # ---- 2. route choice (21)-(34)
    T = route_travel_times(spec, nr, Ktot, Kon_tot, Koff_tot, phi_leg)
    q, shares = route_demand(spec, T, ctrl, dem_k, mu, eps)

    # ---- 3. arrivals join the origin queues
    queue = st.queue + q * ts

    # ---- 4. expressway flows
    nC = Ktot.shape[1]
    Q_on = np.minimum(sigma_on, delta[:, A.o_cell]) * eta  # (5) x eta, (6)
    room = delta.copy()  # what a cell can still take from upstream (8)
    room[:, A.o_cell] -= Q_on
    flow = np.zeros_like(st.K)  # [P, nCells, C] leaving each cell, by class
    with np.errstate(invalid="ignore", divide="ignore"):
        share_c = np.where(Ktot[..., None] > 0, st.K / np.maximum(Ktot[..., None], 1e-300), 0.0)
    D = sigma[..., None] * share_c  # class demand
    exits = A.g_cls_exits.astype(float)[None]  # [1, nCells, C]
    D_exit = (D * exits).sum(2)
    D_cont = (D * (1 - exits)).sum(2)
    last = np.zeros(nC, bool)
    last[A.e_last] = True
    room_next = np.full((P, nC), np.inf)
    nxt = np.flatnonzero(~last)
    room_next[:, nxt] = room[:, nxt + 1]
    room_off = np.full((P, nC), np.inf)
    has_off = A.g_offramp >= 0
    room_off[:, has_off] = delta_off[:, A.g_offramp[has_off]]
    phi = np.minimum(eq.fifo_factor(D_cont, room_next), eq.fifo_factor(D_exit, room_off))  # FIFO diverge
    flow = phi[..., None] * D
    # upstream entry (9), fed by the expressway-origin queues
    ny = queue.shape[1]
    entry = np.zeros((P, ny))
    keep = np.ones((P, ny))  # share of each origin queue left waiting
    for ei in range(len(A.e_first)):
        ys = np.flatnonzero(A.y_origin_exp == ei)
        if len(ys) == 0:
            continue
        want = queue[:, ys] / ts
        fac = eq.fifo_factor(want.sum(1), room[:, A.e_first[ei]])[:, None]
        entry[:, ys] = want * fac
        keep[:, ys] = 1.0 - fac

    # ---- 5. origin admission: room left after this step's transfers (keeps n <= n_max, (36))
    inflow_r = b_flow @ I["b_to"] + off_out.sum(2) @ I["f_region"]
    space = np.maximum(A.r_nmax - nr - ts * inflow_r, 0.0) / ts
    reg_orig = A.y_first_leg >= 0
    want = np.where(reg_orig, queue / ts, 0.0)
    alpha = eq.fifo_factor(want @ I["first_leg_region"], space)
    admit = want * (alpha @ I["first_leg_region"].T)
    keep = np.where(reg_orig, 1.0 - alpha @ I["first_leg_region"].T, keep)

    # ---- 6. updates
    dn = -(done + bleg + onleg)
    leg_ids = np.arange(st.n.shape[1])
    b_src = leg_ids[A.leg_end == LEG_END_BOUNDARY]
    dn[:, A.leg_next[b_src]] += bleg[:, b_src]
    firsts = np.flatnonzero(reg_orig)
    dn[:, A.y_first_leg[firsts]] += admit[:, firsts]
    for f in range(len(A.f_exp)):
        for j in range(A.f_ncls[f]):
            dn[:, A.f_cls_leg[f, j]] += off_out[:, f, j]
    n_new = st.n + ts * dn  # (18), forward Euler

    dK = -flow
    for g in nxt:
        e = A.g_exp[g]
        cont = 1 - A.g_cls_exits[g]
        dK[:, g + 1, :] += flow[:, g, :] * cont
    to_off = np.zeros_like(st.Koff)
    for g in np.flatnonzero(has_off):
        f = A.g_offramp[g]
        e = A.g_exp[g]
        for c in range(A.e_ncls[e]):
            if A.g_cls_exits[g, c]:
                to_off[:, f, A.c_offramp_cls[e, c]] += flow[:, g, c]
    with np.errstate(invalid="ignore", divide="ignore"):
        share_on = np.where(Kon_tot[..., None] > 0, st.Kon / np.maximum(Kon_tot[..., None], 1e-300), 0.0)
    on_out = Q_on[..., None] * share_on  # [P, nOn, Con]
    into_on = np.zeros_like(st.Kon)
    leg_ids_on = leg_ids[A.leg_end == LEG_END_ONRAMP]
    for lg in leg_ids_on:
        into_on[:, A.leg_exit[lg], A.leg_onramp_cls[lg]] += onleg[:, lg]
    for o in range(len(A.o_exp)):
        g = A.o_cell[o]
        e = A.o_exp[o]
        for j in range(A.o_ncls[o]):
            dK[:, g, A.o_cls_main[o, j]] += on_out[:, o, j]  # (10)
    for y in np.flatnonzero(A.y_origin_exp >= 0):
        e = A.y_origin_exp[y]
        dK[:, A.e_first[e], A.y_first_cls[y]] += entry[:, y]
    K_new = st.K + dK * (ts / ls)[None, :, None]  # (10)
    Kon_new = st.Kon + (into_on - on_out) * (ts / A.e_lr[eo])[None, :, None]  # (6)
    Koff_new = st.Koff + (to_off - off_out) * (ts / A.e_lr[ef])[None, :, None]  # (7)
    queue_new = queue * keep
    exp_out = flow[:, A.e_last, :].sum(2)  # [P, nE] leaving the downstream ends
    exited = done.sum(1) + exp_out.sum(1)
    cum_new = st.cum + np.stack([q.sum(1), exited], axis=1) * ts
    new = State(n=n_new, K=K_new, Kon=Kon_new, Koff=Koff_new, queue=queue_new, cum=cum_new)

    # ---- record (state at k, flows during [k, k+1))
    groups, cols, _ = record_layout(spec)
    rec = np.zeros((P, len(cols)))
    tot = st.totals(spec)
    rec[:, groups["region_acc"]] = nr
    ne = len(A.e_first)
    exp_acc = np.zeros((P, ne))
    ramp_acc = np.zeros((P, ne))
    for ei in range(ne):
        sl = slice(A.e_first[ei], A.e_last[ei] + 1)
        exp_acc[:, ei] = Ktot[:, sl].sum(1) * A.e_ls[ei]
        ramp_acc[:, ei] = (Kon_tot[:, eo == ei].sum(1) + Koff_tot[:, ef == ei].sum(1)) * A.e_lr[ei]
    rec[:, groups["exp_acc"]] = exp_acc
    rec[:, groups["ramp_acc"]] = ramp_acc
    rec[:, groups["region_done"]] = done @ I["leg_region"]
    rec[:, groups["region_M"]] = done @ I["leg_region"] + b_flow @ I["b_from"]  # M: (14)-(15)
    rec[:, groups["region_F"]] = onleg @ I["leg_region"]
    rec[:, groups["exp_out"]] = exp_out
    rec[:, groups["boundary_flow"]] = b_flow
    rec[:, groups["onramp_flow"]] = Q_on
    rec[:, groups["queue"]] = st.queue @ I["origin_node"]
    alt = [y for routes in spec.od_route_index if len(routes) > 1 for y in routes]
    rec[:, groups["share"]] = shares[:, alt]
    rec[:, groups["density"]] = Ktot * 1000.0
    rec[:, groups["tts"]] = (ts * (tot["inside"] + tot["queued"]))[:, None]
    rec[:, groups["cons_err"]] = new.conservation_error(spec)[:, None]
    held = st.n * (1.0 - phi_leg)  # vehicles held back at each exit: n (1 - phi) on the legs to it
    rec[:, groups["held"]] = np.concatenate([held @ I["leg_on"], held @ I["leg_b"]], axis=1)
    return new, rec


def rollout(
    spec: NetworkSpec,
    st: State,
    controls: np.ndarray,
    demand: np.ndarray,
    mu: float,
    eps: float,
    *,
    steps_per_control: int | None = None,
):
    """Run ``len(demand)`` steps; ``controls`` is [P, n_control_steps, n_ctrl].

    Returns ``(final_state, records [P, n_steps, n_cols])``.
    """
    spc = steps_per_control or spec.steps_per_control
    recs = []
    for k in range(demand.shape[0]):
        kc = min(k // spc, controls.shape[1] - 1)
        st, rec = step(spec, st, controls[:, kc, :], demand[k], mu, eps)
        recs.append(rec)
    return st, np.stack(recs, axis=1)
