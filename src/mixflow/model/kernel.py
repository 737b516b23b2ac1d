"""The compiled model: the step of :mod:`mixflow.reference`, as loops, in numba.

``rollout_serial`` and ``rollout_parallel`` advance P independent copies of the model
(one per row of the state and control arrays) over the demand window; the parallel one
spreads the particles over threads with ``prange``. Both write the final state in
place, the total time spent per particle and, if asked, a per-step record with the
layout of :func:`mixflow.records.record_layout`.

The equations are the functions of :mod:`mixflow.equations`, compiled here.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from mixflow.model import equations as _eq

__all__ = ["rollout_serial", "rollout_parallel"]

_MIN_SPEED = _eq.MIN_SPEED
_PHI_MIN = _eq.MIN_ADMITTED
_send = njit(inline="always")(_eq.ctm_sending)
_recv = njit(inline="always")(_eq.ctm_receiving)
_mcap = njit(inline="always")(_eq.merge_capacity)


@njit(inline="always")
def _ctt(length, K, vf, w, kj):
    """Eqs. (11), (22)-(24) on scalars: L / V with V = min(V_f, w (K_j - K) / K), one division.

    As :func:`mixflow.equations.cell_travel_time`, the speed of a jammed cell is floored at
    ``MIN_SPEED`` so that its time stays finite.
    """
    return length * min(max(1.0 / vf, K / max(w * (kj - K), 1e-300)), 1.0 / _MIN_SPEED)


@njit(inline="always")
def _v(n, vf, ncr, xi, gamma):
    """Eq. (13) on scalars (as equations.mfd_speed), skipping the power when gamma = 1."""
    x = max(n, 0.0) / ncr
    if gamma != 1.0:
        x = x**gamma
    return vf * np.exp(-xi * x)


_rrecv = njit(inline="always")(_eq.region_receiving)


@njit(inline="always")
def _fifo(demand, supply):
    return supply / demand if demand > supply else 1.0


@njit(cache=True, error_model="numpy")
def _one(A, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, roff):  # noqa: C901
    """Advance one particle over ``dem.shape[0]`` steps in place; return (TTS veh*s, max |conservation error|)."""
    ts = A.ts
    nR = A.r_vf.shape[0]
    nLeg = A.leg_region.shape[0]
    nB = A.b_from.shape[0]
    nE = A.e_first.shape[0]
    nC = A.g_exp.shape[0]
    nOn = A.o_exp.shape[0]
    nOff = A.f_exp.shape[0]
    nY = A.y_first_leg.shape[0]
    nD = A.d_nroutes.shape[0]
    Con = Kon.shape[1]
    Coff = Koff.shape[1]
    nsteps = dem.shape[0]
    nctrl_steps = ctrl.shape[0]

    nr = np.empty(nR)
    v = np.empty(nR)
    vinv = np.empty(nR)
    R = np.empty(nR)
    Din = np.empty(nR)
    psi = np.empty(nR)
    inflow = np.empty(nR)
    want_r = np.empty(nR)
    alpha = np.empty(nR)
    Ktot = np.empty(nC)
    sigma = np.empty(nC)
    delta = np.empty(nC)
    room = np.empty(nC)
    tt = np.empty(nC)
    ttc = np.empty(nC + 1)
    tt_on = np.empty(nOn)
    tt_off = np.empty(nOff)
    Kon_tot = np.empty(nOn)
    sig_on = np.empty(nOn)
    del_on = np.empty(nOn)
    Q_on = np.empty(nOn)
    Fo = np.empty(nOn)
    acc_on = np.empty(nOn)
    Koff_tot = np.empty(nOff)
    sig_off = np.empty(nOff)
    del_off = np.empty(nOff)
    T = np.empty(nY)
    q = np.empty(nY)
    shares = np.empty(nY)
    entry = np.empty(nY)
    admit = np.empty(nY)
    Mleg = np.empty(nLeg)
    ent_fac = np.zeros(nE)
    Db = np.empty(nB)
    bfac = np.empty(nB)
    dn = np.empty(nLeg)
    lphi = np.empty(nLeg)
    queue_aware = A.tt_queue_aware == 1
    nS = A.s_cell.shape[0]
    Ks = np.empty(nS)
    flow = np.empty(nS)
    for sl in range(nS):  # gather the dense state into slots
        Ks[sl] = K[A.s_cell[sl], A.s_cls[sl]]
    off_out = np.empty((nOff, Coff))
    on_out = np.empty((nOn, Con))
    expw = np.empty(A.d_routes.shape[1])
    tts = 0.0
    maxerr = 0.0

    for k in range(nsteps):
        kc = k // spc
        if kc >= nctrl_steps:
            kc = nctrl_steps - 1
        u0 = A.u_off
        e0 = A.eta_off
        g0 = A.g_off_

        # ---- 1. totals, speeds (13), sending/receiving (1)-(4), (12)
        for r in range(nR):
            nr[r] = 0.0
        for lg in range(nLeg):
            nr[A.leg_region[lg]] += n[lg]
        for r in range(nR):
            v[r] = _v(nr[r], A.r_vf[r], A.r_ncr[r], A.r_xi[r], A.r_gamma[r])
            vinv[r] = 1.0 / v[r]
        for g in range(nC):
            s = 0.0
            for sl in range(A.g_s0[g], A.g_s1[g]):
                s += Ks[sl]
            Ktot[g] = s
            e = A.g_exp[g]
            cap = A.e_c1[e]
            if A.g_on[g] >= 0 and A.e_bn[e] == 1:
                cap = _mcap(s, A.e_cb[e], A.e_kcb[e], A.e_kj1[e], A.e_lam[e])
            sigma[g] = _send(s, A.e_vf1[e], cap)
            delta[g] = _recv(s, A.e_w1[e], A.e_kj1[e], A.e_c1[e])
            room[g] = delta[g]
            tt[g] = _ctt(A.e_ls[e], s, A.e_vf1[e], A.e_w1[e], A.e_kj1[e])
        for o in range(nOn):
            s = 0.0
            for j in range(Con):
                s += Kon[o, j]
            Kon_tot[o] = s
            e = A.o_exp[o]
            sig_on[o] = _send(s, A.e_vf2[e], A.e_c2[e])
            del_on[o] = _recv(s, A.e_w2[e], A.e_kj2[e], A.e_c2[e])
            tt_on[o] = _ctt(A.e_lr[e], s, A.e_vf2[e], A.e_w2[e], A.e_kj2[e])
        for f in range(nOff):
            s = 0.0
            for j in range(Coff):
                s += Koff[f, j]
            Koff_tot[f] = s
            e = A.f_exp[f]
            sig_off[f] = _send(s, A.e_vf2[e], A.e_c2[e])
            del_off[f] = _recv(s, A.e_w2[e], A.e_kj2[e], A.e_c2[e])
            tt_off[f] = _ctt(A.e_lr[e], s, A.e_vf2[e], A.e_w2[e], A.e_kj2[e])
        ttc[0] = 0.0
        for g in range(nC):
            ttc[g + 1] = ttc[g] + tt[g]  # cumulative cell times: a route's mainline time is a difference

        # ---- 1b. region exits (14)-(20), off-ramp discharge: what each exit admits of its demand
        for b in range(nB):
            Db[b] = 0.0
        for o in range(nOn):
            Fo[o] = 0.0
        for lg in range(nLeg):
            Mleg[lg] = n[lg] * v[A.leg_region[lg]] * A.leg_inv_atl[lg]
            if A.leg_end[lg] == 1:
                Db[A.leg_end_ref[lg]] += Mleg[lg]
            elif A.leg_end[lg] == 2:
                Fo[A.leg_end_ref[lg]] += Mleg[lg]
        for o in range(nOn):
            acc_on[o] = _fifo(Fo[o], del_on[o])
        for r in range(nR):
            R[r] = _rrecv(nr[r], A.r_cmax[r], A.r_nmax[r])
            Din[r] = 0.0
            inflow[r] = 0.0
            want_r[r] = 0.0
        for b in range(nB):
            Db[b] *= ctrl[kc, u0 + b]
            Din[A.b_to[b]] += Db[b]
        for f in range(nOff):
            Din[A.f_region[f]] += sig_off[f]
        for r in range(nR):
            psi[r] = _fifo(Din[r], R[r])
        for b in range(nB):
            bfac[b] = ctrl[kc, u0 + b] * psi[A.b_to[b]]
            inflow[A.b_to[b]] += Db[b] * psi[A.b_to[b]]
        for f in range(nOff):
            r = A.f_region[f]
            if Koff_tot[f] > 0.0:
                ratio = sig_off[f] * psi[r] / Koff_tot[f]
                for j in range(Coff):
                    off_out[f, j] = ratio * Koff[f, j]
                inflow[r] += sig_off[f] * psi[r]
            else:
                for j in range(Coff):
                    off_out[f, j] = 0.0
        for lg in range(nLeg):  # the share phi of its exit demand a leg's exit admits (1: trips that end)
            end = A.leg_end[lg]
            if end == 1:
                lphi[lg] = bfac[A.leg_end_ref[lg]]
            elif end == 2:
                lphi[lg] = acc_on[A.leg_end_ref[lg]]
            else:
                lphi[lg] = 1.0

        # ---- 2. travel times (21)-(31), logit (32), compliance (33), split (34)
        for d in range(nD):
            m = A.d_nroutes[d]
            if m == 1:
                y = A.d_routes[d, 0]
                shares[y] = 1.0
                q[y] = dem[k, d]
                continue
            tmin = np.inf
            for jj in range(m):
                y = A.d_routes[d, jj]
                t = 0.0
                for j in range(A.y_nlegs[y]):
                    lg = A.y_legs[y, j]
                    if queue_aware:  # the leg's vehicles leave at phi of the MFD rate: ATL / (v phi)
                        t += A.leg_atl[lg] * vinv[A.leg_region[lg]] / max(lphi[lg], _PHI_MIN)
                    else:  # (21)
                        t += A.leg_atl[lg] * vinv[A.leg_region[lg]]
                if A.y_exp[y] >= 0:
                    t += ttc[A.y_exp_b[y] + 1] - ttc[A.y_exp_a[y]]
                    if A.y_on[y] >= 0:
                        t += tt_on[A.y_on[y]]
                    if A.y_off[y] >= 0:
                        t += tt_off[A.y_off[y]]
                T[y] = t
                if t < tmin:
                    tmin = t
            zs = 0.0
            for jj in range(m):
                y = A.d_routes[d, jj]
                dt = T[y] - tmin
                z = np.exp(-mu * dt) if dt > 0.0 else 1.0  # the fastest route's weight is 1
                expw[jj] = z
                zs += z
            rest = 1.0
            goff = g0 + A.d_goff[d]
            for jj in range(m):
                y = A.d_routes[d, jj]
                if jj < m - 1:
                    hat = rest * ctrl[kc, goff + jj]
                    rest -= hat
                else:
                    hat = rest
                th = expw[jj] / zs
                shares[y] = th + eps[d] * (hat - th)
                q[y] = shares[y] * dem[k, d]

        # ---- 3. arrivals join the origin queues (TTS and record use the state at k first)
        inside = 0.0
        for lg in range(nLeg):
            inside += n[lg]
        for g in range(nC):
            inside += Ktot[g] * A.e_ls[A.g_exp[g]]
        for o in range(nOn):
            inside += Kon_tot[o] * A.e_lr[A.o_exp[o]]
        for f in range(nOff):
            inside += Koff_tot[f] * A.e_lr[A.f_exp[f]]
        queued = 0.0
        for y in range(nY):
            queued += queue[y]
        tts += ts * (inside + queued)
        rk = rec[k] if record else rec[0]
        if record:
            for i in range(rk.shape[0]):
                rk[i] = 0.0
            for r in range(nR):
                rk[roff[0] + r] = nr[r]
            for g in range(nC):
                e = A.g_exp[g]
                rk[roff[1] + e] += Ktot[g] * A.e_ls[e]
                rk[roff[11] + g] = Ktot[g] * 1000.0
            for o in range(nOn):
                rk[roff[2] + A.o_exp[o]] += Kon_tot[o] * A.e_lr[A.o_exp[o]]
            for f in range(nOff):
                rk[roff[2] + A.f_exp[f]] += Koff_tot[f] * A.e_lr[A.f_exp[f]]
            for y in range(nY):
                rk[roff[9] + A.y_origin_node[y]] += queue[y]
            i = 0
            for d in range(nD):
                m = A.d_nroutes[d]
                if m > 1:
                    for jj in range(m):
                        rk[roff[10] + i] = shares[A.d_routes[d, jj]]
                        i += 1
            rk[roff[12]] = ts * (inside + queued)
            for lg in range(nLeg):  # vehicles held back at each exit: n (1 - phi) on the legs to it
                end = A.leg_end[lg]
                if end == 2:
                    rk[roff[14] + A.leg_end_ref[lg]] += n[lg] * (1.0 - lphi[lg])
                elif end == 1:
                    rk[roff[14] + nOn + A.leg_end_ref[lg]] += n[lg] * (1.0 - lphi[lg])
        gen = 0.0
        for y in range(nY):
            queue[y] += q[y] * ts
            gen += q[y] * ts

        # ---- 4. expressway flows: merge (5), (6), (8); FIFO diverge; entry (9)
        for o in range(nOn):
            g = A.o_cell[o]
            Q_on[o] = min(sig_on[o], delta[g]) * ctrl[kc, e0 + o]
            room[g] -= Q_on[o]
            ratio = Q_on[o] / Kon_tot[o] if Kon_tot[o] > 0.0 else 0.0
            for j in range(Con):
                on_out[o, j] = ratio * Kon[o, j]
        for g in range(nC):
            e = A.g_exp[g]
            s0 = A.g_s0[g]
            s1 = A.g_s1[g]
            if Ktot[g] <= 0.0:
                for sl in range(s0, s1):
                    flow[sl] = 0.0
                continue
            ratio = sigma[g] / Ktot[g]
            dx = 0.0
            dc = 0.0
            for sl in range(s0, s1):
                dd = ratio * Ks[sl]
                flow[sl] = dd
                if A.s_off_cls[sl] >= 0:
                    dx += dd
                else:
                    dc += dd
            p = 1.0
            if g != A.e_last[e]:
                p = min(p, _fifo(dc, room[g + 1]))
            f = A.g_off[g]
            if f >= 0:
                p = min(p, _fifo(dx, del_off[f]))
            if p < 1.0:
                for sl in range(s0, s1):
                    flow[sl] *= p
        for y in range(nY):
            entry[y] = 0.0
        for e in range(nE):
            w = 0.0
            for y in range(nY):
                if A.y_origin_exp[y] == e:
                    w += queue[y] / ts
            a = _fifo(w, room[A.e_first[e]])
            ent_fac[e] = a
            for y in range(nY):
                if A.y_origin_exp[y] == e:
                    entry[y] = queue[y] / ts * a

        # ---- 5. origin admission (n <= n_max, (36)): room left after this step's transfers
        for y in range(nY):
            lg = A.y_first_leg[y]
            if lg >= 0:
                want_r[A.leg_region[lg]] += queue[y] / ts
        for r in range(nR):
            space = max(A.r_nmax[r] - nr[r] - ts * inflow[r], 0.0) / ts
            alpha[r] = _fifo(want_r[r], space)
        for y in range(nY):
            lg = A.y_first_leg[y]
            admit[y] = queue[y] / ts * alpha[A.leg_region[lg]] if lg >= 0 else entry[y]

        # ---- 6. updates (6), (7), (10), (18)
        done = 0.0
        for lg in range(nLeg):
            dn[lg] = 0.0
        for lg in range(nLeg):
            out = Mleg[lg]
            end = A.leg_end[lg]
            r = A.leg_region[lg]
            if end == 0:
                done += out
                if record:
                    rk[roff[5] + r] += out
                    rk[roff[3] + r] += out
            elif end == 1:
                b = A.leg_end_ref[lg]
                out *= bfac[b]
                dn[A.leg_next[lg]] += out
                if record:
                    rk[roff[3] + r] += out
                    rk[roff[7] + b] += out
            else:
                o = A.leg_end_ref[lg]
                out *= acc_on[o]
                Kon[o, A.leg_next[lg]] += out * ts / A.e_lr[A.o_exp[o]]  # (6) inflow
                if record:
                    rk[roff[4] + r] += out
            dn[lg] -= out
        for y in range(nY):
            lg = A.y_first_leg[y]
            if lg >= 0:
                dn[lg] += admit[y]
                queue[y] *= 1.0 - alpha[A.leg_region[lg]]  # exactly empty when all is admitted
            elif A.y_origin_exp[y] >= 0:
                queue[y] *= 1.0 - ent_fac[A.y_origin_exp[y]]
        for f in range(nOff):
            lr = A.e_lr[A.f_exp[f]]
            for j in range(A.f_ncls[f]):
                dn[A.f_cls_leg[f, j]] += off_out[f, j]
                Koff[f, j] -= off_out[f, j] * ts / lr  # (7) outflow
        for lg in range(nLeg):
            n[lg] += ts * dn[lg]  # (18)
        for o in range(nOn):
            e = A.o_exp[o]
            g = A.o_cell[o]
            for j in range(A.o_ncls[o]):
                fl = on_out[o, j]
                Kon[o, j] -= fl * ts / A.e_lr[e]  # (6) metered outflow
                Ks[A.o_cls_slot[o, j]] += fl * ts / A.e_ls[e]  # (10) merge inflow
            if record:
                rk[roff[8] + o] = Q_on[o]
        exited = done
        for e in range(nE):
            gl = A.e_last[e]
            s = 0.0
            for sl in range(A.g_s0[gl], A.g_s1[gl]):
                s += flow[sl]
            exited += s
            if record:
                rk[roff[6] + e] = s
        for g in range(nC):
            e = A.g_exp[g]
            fac = ts / A.e_ls[e]
            f = A.g_off[g]
            for sl in range(A.g_s0[g], A.g_s1[g]):
                fl = flow[sl]
                Ks[sl] -= fl * fac
                j = A.s_off_cls[sl]
                if j >= 0:
                    Koff[f, j] += fl * ts / A.e_lr[e]  # (7) inflow
                elif A.s_next[sl] >= 0:
                    Ks[A.s_next[sl]] += fl * fac  # (10)
        for y in range(nY):
            e = A.y_origin_exp[y]
            if e >= 0:
                Ks[A.y_first_slot[y]] += entry[y] * ts / A.e_ls[e]  # (9), (10)
        cum[0] += gen
        cum[1] += ts * exited
        if record:  # conservation check after the update (recorded runs)
            inside = 0.0
            for lg in range(nLeg):
                inside += n[lg]
            for sl in range(nS):
                inside += Ks[sl] * A.e_ls[A.g_exp[A.s_cell[sl]]]
            for o in range(nOn):
                lr = A.e_lr[A.o_exp[o]]
                for j in range(Con):
                    inside += Kon[o, j] * lr
            for f in range(nOff):
                lr = A.e_lr[A.f_exp[f]]
                for j in range(Coff):
                    inside += Koff[f, j] * lr
            queued = 0.0
            for y in range(nY):
                queued += queue[y]
            err = cum[0] - cum[1] - inside - queued
            if not abs(err) <= maxerr and maxerr == maxerr:  # NaN sticks: it must not pass as 0
                maxerr = abs(err)
            rk[roff[13]] = err
    for sl in range(nS):  # scatter the slots back into the dense state
        K[A.s_cell[sl], A.s_cls[sl]] = Ks[sl]
    return tts, maxerr


@njit(cache=True, error_model="numpy")
def rollout_serial(A, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, roff, tts, err):
    """Advance every particle (row) in turn. State arrays are updated in place."""
    for p in range(n.shape[0]):
        tts[p], err[p] = _one(
            A, n[p], K[p], Kon[p], Koff[p], queue[p], cum[p], ctrl[p], spc, dem, mu, eps, record, rec[p], roff
        )


@njit(cache=True, parallel=True, error_model="numpy")
def rollout_parallel(A, n, K, Kon, Koff, queue, cum, ctrl, spc, dem, mu, eps, record, rec, roff, tts, err):
    """As :func:`rollout_serial`, the particles spread over threads."""
    for p in prange(n.shape[0]):
        tts[p], err[p] = _one(
            A, n[p], K[p], Kon[p], Koff[p], queue[p], cum[p], ctrl[p], spc, dem, mu, eps, record, rec[p], roff
        )
