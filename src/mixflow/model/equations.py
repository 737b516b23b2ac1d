"""One small function per equation of the paper (scalars or numpy arrays alike).

Each is written with numpy ufuncs only, so the same source serves the numpy reference
(on arrays) and, compiled with ``numba.njit``, the fast kernel (on scalars). Units are
SI: veh/m, m/s, veh/s, veh.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ctm_sending",
    "ctm_receiving",
    "merge_capacity",
    "cell_speed",
    "mfd_speed",
    "mfd_production",
    "trapezoid_speed",
    "region_speeds",
    "peak_accumulation",
    "leg_outflow_demand",
    "region_receiving",
    "cell_travel_time",
    "logit_shares",
    "stick_breaking",
    "compliance",
    "fifo_factor",
]

_TINY = 1e-300
#: m/s: the speed of a jammed cell in travel-time estimates (a finite, very long time)
MIN_SPEED = 1e-9
#: the smallest admitted share in queue-aware travel times (an exit closed by u = 0: a finite, very long time)
MIN_ADMITTED = 1e-9


def ctm_sending(K, vf, cap):
    """Eqs. (1)-(2): traffic demand (sending flow) of a cell, min(V_f K, C).

    Applied to the aggregate density (FIFO reading, ``docs/model.md``); class demands
    are this times the class's share of the density.
    """
    return np.minimum(vf * K, cap)


def ctm_receiving(K, w, kj, cap):
    """Eqs. (3)-(4): receiving capacity of a cell, min(w (K_j - K), C)."""
    return np.minimum(w * (kj - K), cap)


def merge_capacity(K, cb, kcb, kj, lam):
    """Eq. (12): capacity of a merge bottleneck falling linearly with density above K_cb."""
    return np.minimum(cb, cb * (1.0 - lam * (K - kcb) / (kj - kcb)))


def cell_speed(K, vf, w, kj):
    """Eq. (11), with the sign slip corrected: V = min(V_f, w (K_j - K) / K); V_f when empty."""
    return np.minimum(vf, w * (kj - K) / np.maximum(K, _TINY))


def cell_travel_time(length, K, vf, w, kj):
    """Eqs. (22)-(24): time to cross one cell, L / V (eq. (24) read as a sum over cells).

    V is eq. (11) (written out, so that the compiled kernel can inline it).
    """
    speed = np.minimum(vf, w * (kj - K) / np.maximum(K, _TINY))
    return length / np.maximum(speed, MIN_SPEED)


def mfd_speed(n, vf, ncr, xi, gamma):
    """Eq. (13): v(n) = v_f exp(-xi (n / n_cr)^gamma)."""
    return vf * np.exp(-xi * (np.maximum(n, 0.0) / ncr) ** gamma)


def mfd_production(n, vf, ncr, xi, gamma):
    """Production P(n) = v(n) n (Section III-B)."""
    return n * vf * np.exp(-xi * (np.maximum(n, 0.0) / ncr) ** gamma)


def trapezoid_speed(n, vf, ncr, n2, njam):
    """A trapezoidal MFD in place of eq. (13): production P(n) = min(v_f n, v_f n_cr, v_f n_cr (n_jam - n) /
    (n_jam - n_2)) -- free flow up to n_cr, a flat top from n_cr to n_2, a falling branch to gridlock at
    n_jam -- and v(n) = P(n) / n (v_f when empty), floored at ``MIN_SPEED`` (a finite, very long time).
    """
    n = np.maximum(n, 0.0)
    top = vf * ncr * np.minimum(1.0, (njam - n) / (njam - n2))
    return np.maximum(np.minimum(vf, top / np.maximum(n, _TINY)), MIN_SPEED)


def region_speeds(n, A):
    """Each region's speed v(n) [..., n_regions] from its accumulation ``n`` [..., n_regions]: eq. (13), or the
    trapezoid (:func:`trapezoid_speed`) where the region's MFD is one (``A`` has the spec's ``r_*`` arrays)."""
    v = mfd_speed(n, A.r_vf, A.r_ncr, A.r_xi, A.r_gamma)
    trap = np.asarray(A.r_trap) != 0
    if trap.any():
        v = np.where(trap, trapezoid_speed(n, A.r_vf, A.r_ncr, np.where(trap, A.r_n2, 1.0),
                                           np.where(trap, A.r_njam, 2.0)), v)  # fmt: skip
    return v


def peak_accumulation(A):
    """[n_regions]: the largest accumulation at which each region's production P(n) = n v(n) is at its peak:
    n_cr (xi gamma)^(-1/gamma) for eq. (13), the flat top's end n_2 for the trapezoid."""
    trap = np.asarray(A.r_trap) != 0
    xg = np.where(trap, 1.0, np.asarray(A.r_xi) * A.r_gamma)  # (the trapezoid's unused xi = 0 left out)
    return np.where(trap, A.r_n2, A.r_ncr * xg ** (-1.0 / np.asarray(A.r_gamma)))


def leg_outflow_demand(n_leg, v, atl):
    """Eqs. (14)-(17): (n^y / n) P(n) / ATL = n^y v(n) / ATL for one route's leg."""
    return n_leg * v / atl


def region_receiving(n, cmax, nmax):
    """Eq. (19), second term: c_max (1 - n / n_max), never below zero."""
    return np.maximum(cmax * (1.0 - n / nmax), 0.0)


def queue_aware_time(atl, v, phi):
    """A region leg's time when its exit admits only the share ``phi`` of its demand (docs/model.md).

    The leg's vehicles leave at phi n v / ATL (eqs. 14-17 limited by (19)-(20)), so by Little's law
    they spend ATL / (v phi) in it: eq. (21) plus the wait ATL/v (1/phi - 1) the admission implies;
    with phi = 1 (nothing held back) it is eq. (21).
    """
    return atl / (v * np.maximum(phi, MIN_ADMITTED))


def fifo_factor(demand, supply):
    """Share of a demand that a supply admits: min(1, supply / demand) (1 when demand is 0)."""
    return np.where(demand > supply, supply / np.maximum(demand, _TINY), 1.0)


def logit_shares(times, mu):
    """Eq. (32): multinomial logit over the last axis, exp(-mu T) / sum exp(-mu T)."""
    times = np.asarray(times, dtype=float)
    z = np.exp(-mu * (times - times.min(axis=-1, keepdims=True)))
    return z / z.sum(axis=-1, keepdims=True)


def stick_breaking(g):
    """Guidance variables g in [0, 1]^(m-1) (last axis) -> route shares theta-hat summing to 1."""
    g = np.asarray(g, dtype=float)
    shape = g.shape[:-1] + (g.shape[-1] + 1,)
    out = np.empty(shape)
    rest = np.ones(g.shape[:-1])
    for j in range(g.shape[-1]):
        out[..., j] = rest * g[..., j]
        rest = rest - out[..., j]
    out[..., -1] = rest
    return out


def compliance(theta, theta_hat, eps):
    """Eq. (33): actual choice = theta + eps (theta_hat - theta)."""
    return theta + eps * (theta_hat - theta)
