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
