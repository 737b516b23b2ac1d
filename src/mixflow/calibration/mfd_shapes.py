"""The MFD shapes a calibration can fit, as the model has them (``[[regions]] mfd_shape``).

* ``"exponential"``: eq. (13), v(n) = v_f exp(-xi (n / n_cr)^gamma), fitted by
  :func:`mixflow.calibration.stats.fit_mfd`;
* ``"trapezoid"``: production P(n) = min(v_f n, v_f n_cr, v_f n_cr (n_jam - n) / (n_jam - n_2)), v = P / n
  (:func:`mixflow.model.equations.trapezoid_speed`): free flow up to n_cr, a flat top from n_cr to n_2, a
  falling branch to gridlock at n_jam. Eq. (13) has one peak, so fitted to a network whose production stays
  level over a range of accumulations (SUMO's grids do) it puts the fall too early; the trapezoid has the
  range. Fitted by :func:`fit_trapezoid`, least squares in the production n v (eq. (13) is fitted in v).

A fit is a dict (``MFDFit.to_dict()`` for eq. (13)); :func:`speed`, :func:`apply` and :func:`label` take
either, and a scenario's region (a dict) as well.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from mixflow.model import equations as eq

__all__ = ["SHAPES", "SHAPE_KEYS", "fit_trapezoid", "speed", "apply", "label", "peak"]

SHAPES = ("exponential", "trapezoid")
#: each shape's own keys of a region, beside free_flow_speed_m_s and critical_accumulation_veh
SHAPE_KEYS = {"exponential": ("xi", "gamma"), "trapezoid": ("plateau_end_veh", "jam_accumulation_veh")}


def _shape(params: dict) -> str:
    return params.get("mfd_shape", params.get("shape", "exponential"))


def speed(params: dict, n) -> np.ndarray:
    """v(n) (m/s) of a fit or a scenario's region, whichever its shape."""
    n = np.asarray(n, dtype=float)
    vf, ncr = float(params["free_flow_speed_m_s"]), float(params["critical_accumulation_veh"])
    if _shape(params) == "trapezoid":
        return eq.trapezoid_speed(n, vf, ncr, float(params["plateau_end_veh"]), float(params["jam_accumulation_veh"]))
    return eq.mfd_speed(n, vf, ncr, float(params.get("xi", 1.0)), float(params.get("gamma", 1.0)))


def peak(params: dict) -> tuple[float, float]:
    """(n*, P(n*)) of a fit or a region: the largest accumulation at peak production (eq. (13): n_cr (xi
    gamma)^(-1/gamma); the trapezoid: its flat top's end n_2) and the production there."""
    if _shape(params) != "trapezoid":
        from mixflow.calibration.stats import production_peak

        return production_peak(float(params["free_flow_speed_m_s"]), float(params.get("xi", 1.0)),
                               float(params.get("gamma", 1.0)), float(params["critical_accumulation_veh"]))  # fmt: skip
    n_star = float(params["plateau_end_veh"])
    return n_star, float(n_star * speed(params, n_star))


def apply(region: dict, fit: dict) -> None:
    """Write a fit's MFD into a scenario's region (a dict, in place): its shape and parameters, the other
    shape's keys removed."""
    shape = _shape(fit)
    region["free_flow_speed_m_s"] = round(fit["free_flow_speed_m_s"], 4)
    region["critical_accumulation_veh"] = round(fit["critical_accumulation_veh"], 1)
    for other, keys in SHAPE_KEYS.items():
        for key in keys:
            if other == shape:
                region[key] = round(fit[key], 4 if other == "exponential" else 1)
            else:
                region.pop(key, None)
    if shape == "trapezoid":  # (rounded, the flat top keeps its length: n_cr < n_2 < n_jam)
        region["plateau_end_veh"] = max(region["plateau_end_veh"], region["critical_accumulation_veh"] + 1.0)
        region["jam_accumulation_veh"] = max(region["jam_accumulation_veh"], region["plateau_end_veh"] + 1.0)
    if shape == "exponential":
        region.pop("mfd_shape", None)
    else:
        region["mfd_shape"] = shape


def label(fit: dict) -> str:
    """A fit's parameters, in the paper's symbols where it has them."""
    if _shape(fit) == "trapezoid":
        return (
            f"trapezoid: v_f = {fit['free_flow_speed_m_s']:.2f} m/s, flat top {fit['critical_accumulation_veh']:.0f}"
            f"–{fit['plateau_end_veh']:.0f} veh, n_jam = {fit['jam_accumulation_veh']:.0f} veh"
        )
    return (
        f"eq. (13): v_f = {fit['free_flow_speed_m_s']:.2f} m/s, ξ = {fit['xi']:.3f}, "
        f"γ = {fit['gamma']:.3f}, n_cr = {fit['critical_accumulation_veh']:.0f} veh"
    )


def _trap(x, vf, ncr, frac, njam):
    """The trapezoid with its flat top's end n_2 = n_cr + frac (n_jam - n_cr) (so that n_cr < n_2 < n_jam)."""
    return eq.trapezoid_speed(x, vf, ncr, ncr + frac * (njam - ncr), njam)


def fit_trapezoid(
    n: Sequence[float], v: Sequence[float], *, jam_min: float, ncr_max: float | None = None,
    min_accumulation: float = 1.0,
) -> dict:  # fmt: skip
    """Fit the trapezoid to accumulation ``n`` (veh) and speed ``v`` (m/s) from several starting points, with
    n_jam at least ``jam_min`` (a scenario needs n_jam above its n_max, where eq. (19) stops admitting vehicles)
    and n_cr at most ``ncr_max`` (a scenario needs it below n_max).

    Least squares in the production n v, the quantity the model's outflows are proportional to (eqs.
    (14)-(18)): in v, the points of an almost empty region (v near v_f, widely scattered) outweigh the
    congested ones and place the flat top (measured on the matched design's SR1: a flat top to 9,670 vehicles
    at 10,301 veh m/s, and a held-out NRMSE of 54% against 34% fitted in n v). The fit's dict has eq. (13)'s
    keys where they mean the same (v_f, n_cr, the production peak: v_f n_cr at up to n_2; ``r2`` in v), and
    ``plateau_end_veh``, ``jam_accumulation_veh``, ``r2_production``."""
    from scipy.optimize import least_squares

    from mixflow.calibration.stats import usable_points

    n, v = usable_points(n, v, min_accumulation, 5)
    if not (math.isfinite(jam_min) and jam_min > 0):
        raise ValueError(f"jam_min must be a positive number of vehicles (got {jam_min!r})")
    n_obs = float(n.max())
    w = n / n.mean()  # residuals in n v (scaled)
    v0 = float(np.median(v[np.argsort(n)[: max(3, n.size // 10)]]))
    lo = np.array([0.01, 1.0, 1e-3, jam_min])
    hi = np.array([100.0, min(jam_min, ncr_max or jam_min) * (1 - 1e-6), 1 - 1e-3, 50.0 * max(jam_min, n_obs)])
    best = None
    for c in (0.15, 0.3, 0.5):
        for e in (0.6, 0.9, 1.2):
            for j in (1.05, 2.0):
                ncr = min(c * n_obs, 0.9 * min(jam_min, ncr_max or jam_min))
                njam = max(jam_min * 1.001, j * max(jam_min, n_obs))
                frac = np.clip((e * n_obs - ncr) / (njam - ncr), 0.01, 0.99)
                x0 = np.clip([v0, ncr, frac, njam], lo, hi)
                try:
                    r = least_squares(
                        lambda p: (_trap(n, *p) - v) * w, x0, bounds=(lo, hi), x_scale=np.maximum(x0, 1e-3)
                    )
                except ValueError:
                    continue
                if best is None or r.cost < best.cost:
                    best = r
    if best is None:
        raise ValueError("the trapezoidal MFD could not be fitted to the data")
    vf, ncr, frac, njam = (float(x) for x in best.x)
    n2 = ncr + frac * (njam - ncr)
    pred = _trap(n, vf, ncr, frac, njam)
    rss = float(np.sum((pred - v) ** 2))
    tss = float(np.sum((v - v.mean()) ** 2))
    rss_p, tss_p = float(np.sum((n * (pred - v)) ** 2)), float(np.sum((n * v - np.mean(n * v)) ** 2))
    notes = []
    if n2 > n_obs:
        notes.append(f"the flat top's end ({n2:.0f} veh) lies beyond the largest observed accumulation ({n_obs:.0f} "
                     "veh): n_2 and the falling branch are an extrapolation")  # fmt: skip
    if njam > n_obs:
        notes.append(f"n_jam ({njam:.0f} veh) extrapolates the falling branch past {n_obs:.0f} veh")
    return {
        "shape": "trapezoid",
        "free_flow_speed_m_s": vf,
        "critical_accumulation_veh": ncr,
        "plateau_end_veh": n2,
        "jam_accumulation_veh": njam,
        "xi": None,
        "gamma": None,
        "critical_accumulation_fitted": True,
        "production_peak_accumulation_veh": n2,
        "production_peak_veh_m_s": vf * ncr,
        "stderr": {},
        "rmse_m_s": math.sqrt(rss / n.size),
        "r2": 1.0 - rss / tss if tss > 0 else float("nan"),
        "r2_production": 1.0 - rss_p / tss_p if tss_p > 0 else float("nan"),
        "points": int(n.size),
        "accumulation_range_veh": [float(n.min()), n_obs],
        "extrapolated": bool(n2 > n_obs),
        "note": "; ".join(notes),
    }
