"""The statistics of the calibration (Section III-C), as pure functions on plain data.

Nothing here knows about SUMO: a run is a dict with per-vehicle arrays and time series (see
:mod:`mixflow.calibration.parse`), so these functions are tested on synthetic data.

* :func:`mfd_speed` and :func:`fit_mfd` -- eq. (13), v(n) = v_f exp(-xi (n / n_cr)^gamma), fitted
  to (accumulation, space-mean speed) points with ``scipy.optimize.curve_fit``.
* :func:`first_completed` and :func:`average_trip_lengths` -- the average trip length of each path
  type from the first N completed trips of each run (III-C: "the first 6000 vehicles at the end of
  their trips"); these are the ATL_{alpha,beta} of eqs. (14)-(17).
* :func:`flag_run` -- which runs are unfit to be averaged in (gridlock, many teleports).
* :func:`event_rate` -- completions per interval as a flow (veh/s), for M, F and G = M + F.
* :func:`calibrated_scenario` -- a scenario dict with the calibrated values put in.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

__all__ = [
    "PATH_KINDS",
    "mfd_speed",
    "MFDFit",
    "fit_mfd",
    "first_completed",
    "length_stats",
    "average_trip_lengths",
    "FlagLimits",
    "flag_run",
    "event_rate",
    "mfd_points",
    "calibrated_scenario",
    "MFD_KEYS",
]

# vehicle class -> the scenario's trip-length key (Section III-B path types)
PATH_KINDS = {"atv": "interior_interior", "etv": "interior_onramp"}
MFD_KEYS = ("free_flow_speed_m_s", "xi", "gamma", "critical_accumulation_veh")


# --------------------------------------------------------------------------- eq. (13)


def mfd_speed(n, v_f: float, xi: float, gamma: float, n_cr: float):
    """Space-mean speed of eq. (13): ``v_f * exp(-xi * (n / n_cr) ** gamma)`` (m/s)."""
    n = np.maximum(np.asarray(n, dtype=float), 0.0)
    return v_f * np.exp(-xi * (n / n_cr) ** gamma)


@dataclass
class MFDFit:
    """The fitted parameters of eq. (13) and how well they fit."""

    free_flow_speed_m_s: float
    xi: float
    gamma: float
    critical_accumulation_veh: float
    critical_accumulation_fitted: bool  # False: n_cr was given
    production_peak_accumulation_veh: float  # argmax of P(n) = n v(n): n_cr (xi gamma)^(-1/gamma)
    production_peak_veh_m_s: float
    stderr: dict[str, float | None]
    rmse_m_s: float
    r2: float
    points: int
    accumulation_range_veh: tuple[float, float]
    extrapolated: bool  # the production peak lies beyond the largest observed accumulation
    note: str = ""

    def to_dict(self) -> dict:
        d = asdict(self)
        d["accumulation_range_veh"] = list(self.accumulation_range_veh)
        return d


def production_peak(v_f: float, xi: float, gamma: float, n_cr: float) -> tuple[float, float]:
    """(n*, P(n*)): where eq. (13)'s production n v(n) peaks, n* = n_cr (xi gamma)^(-1/gamma), and its value."""
    n_star = n_cr * (xi * gamma) ** (-1.0 / gamma)
    return n_star, float(n_star * mfd_speed(n_star, v_f, xi, gamma, n_cr))


def _best_fit(model, n, v, starts, bounds):
    """Least squares of ``model`` from several starting points; the best (params, covariance)."""
    from scipy.optimize import curve_fit

    best = None
    for p0 in starts:
        try:
            p, cov = curve_fit(model, n, v, p0=p0, bounds=bounds, maxfev=20000)
        except (RuntimeError, ValueError):
            continue
        res = float(np.sum((model(n, *p) - v) ** 2))
        if best is None or res < best[0]:
            best = (res, p, cov)
    if best is None:
        raise ValueError("eq. (13) could not be fitted to the data")
    return best[1], best[2]


def usable_points(n, v, min_accumulation: float, at_least: int) -> tuple[np.ndarray, np.ndarray]:
    """The (accumulation, speed) points an MFD is fitted to: finite, n >= ``min_accumulation``, v > 0; ValueError
    where fewer than ``at_least`` are left."""
    n = np.asarray(n, dtype=float)
    v = np.asarray(v, dtype=float)
    keep = np.isfinite(n) & np.isfinite(v) & (n >= min_accumulation) & (v > 0)
    n, v = n[keep], v[keep]
    if n.size < at_least:
        raise ValueError(
            f"need at least {at_least} (accumulation, speed) points with n >= {min_accumulation:g}, got {n.size}"
        )
    return n, v


def fit_mfd(
    n: Sequence[float],
    v: Sequence[float],
    n_cr: float | None = None,
    *,
    min_accumulation: float = 1.0,
    shape: tuple[float, float] | None = None,
) -> MFDFit:
    """Fit eq. (13) to accumulation ``n`` (veh) and space-mean speed ``v`` (m/s), least squares in v.

    With ``n_cr`` given (the paper: "for a given road network, these values are available"),
    v_f, xi and gamma are fitted.  Without it, n_cr is fitted too; since xi and n_cr enter eq. (13)
    only through xi^(1/gamma) / n_cr, they cannot both be estimated, and n_cr is pinned to the
    accumulation at which the production P(n) = n v(n) peaks, i.e. xi = 1 / gamma.
    With ``shape = (xi, gamma)`` those two are kept and v_f and n_cr fitted (``n_cr`` must then be None).
    Points with ``n < min_accumulation`` (an almost empty network, speed undefined) are left out.
    """
    n, v = usable_points(n, v, min_accumulation, 4)
    order = np.argsort(n)
    low = v[order[: max(3, n.size // 10)]]
    v0 = float(np.median(low))
    n_max = float(n.max())
    if shape is not None:
        if n_cr is not None:
            raise ValueError("give n_cr or shape, not both")
        xi_s, g_s = (float(x) for x in shape)

        def model(x, vf, ncr):
            return vf * np.exp(-xi_s * (x / ncr) ** g_s)

        starts = [(v0, c0) for c0 in (0.5 * n_max, n_max, 2 * n_max)]
        p, cov = _best_fit(model, n, v, starts, ([0.01, 1.0], [100.0, 1e7]))
        vf, ncr = (float(x) for x in p)
        xi, gamma, fitted = xi_s, g_s, True
        names = ("free_flow_speed_m_s", "critical_accumulation_veh")
    elif n_cr is not None:
        if not n_cr > 0:
            raise ValueError("n_cr must be positive")
        scale = n_cr

        def model(x, vf, xi, gamma):
            return vf * np.exp(-xi * (x / scale) ** gamma)

        p, cov = _best_fit(
            model, n, v, [(v0, 1.0, g0) for g0 in (1.0, 0.7, 1.5)], ([0.01, 1e-6, 0.05], [100.0, 100.0, 10.0])
        )
        vf, xi, gamma = (float(x) for x in p)
        ncr, fitted = float(n_cr), False
        names = ("free_flow_speed_m_s", "xi", "gamma")
    else:

        def model(x, vf, gamma, ncr):
            return vf * np.exp(-(1.0 / gamma) * (x / ncr) ** gamma)

        starts = [(v0, g0, c0) for g0 in (1.0, 0.7, 1.5) for c0 in (n_max, 2 * n_max, 0.5 * n_max)]
        p, cov = _best_fit(model, n, v, starts, ([0.01, 0.05, 1.0], [100.0, 10.0, 1e7]))
        vf, gamma, ncr = (float(x) for x in p)
        xi, fitted = 1.0 / gamma, True
        names = ("free_flow_speed_m_s", "gamma", "critical_accumulation_veh")
    with np.errstate(invalid="ignore"):
        se = np.sqrt(np.diag(cov)) if cov is not None else np.full(len(names), np.nan)
    stderr = {k: (float(s) if np.isfinite(s) else None) for k, s in zip(names, se, strict=True)}
    pred = mfd_speed(n, vf, xi, gamma, ncr)
    rss = float(np.sum((pred - v) ** 2))
    tss = float(np.sum((v - v.mean()) ** 2))
    n_star, p_star = production_peak(vf, xi, gamma, ncr)
    extrap = n_star > n_max
    note = (
        f"the production peak ({n_star:.0f} veh) lies beyond the largest observed accumulation ({n_max:.0f} veh): "
        "n_cr is an extrapolation"
        if extrap
        else ""
    )
    return MFDFit(
        free_flow_speed_m_s=vf,
        xi=xi,
        gamma=gamma,
        critical_accumulation_veh=ncr,
        critical_accumulation_fitted=fitted,
        production_peak_accumulation_veh=float(n_star),
        production_peak_veh_m_s=p_star,
        stderr=stderr,
        rmse_m_s=math.sqrt(rss / n.size),
        r2=1.0 - rss / tss if tss > 0 else float("nan"),
        points=int(n.size),
        accumulation_range_veh=(float(n.min()), n_max),
        extrapolated=bool(extrap),
        note=note,
    )


def mfd_points(runs: Iterable[dict], min_accumulation: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(accumulation, space-mean speed) of every interval of ``runs`` (speed = production / accumulation)."""
    ns, vs = [], []
    for r in runs:
        ts = r["timeseries"]
        n = np.asarray(ts["accumulation_veh"], float)
        p = np.asarray(ts["production_veh_m_s"], float)
        ok = n >= min_accumulation
        ns.append(n[ok])
        vs.append(p[ok] / n[ok])
    if not ns:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(ns), np.concatenate(vs)


# --------------------------------------------------------------------------- trip lengths


def first_completed(exit_times_s: Sequence[float], n_first: int) -> np.ndarray:
    """Indices of the first ``n_first`` trips to complete (by the time they leave the arterial network).

    Ties keep their input order (a stable sort), so the choice is reproducible.
    """
    t = np.asarray(exit_times_s, dtype=float)
    if n_first < 0:
        raise ValueError("n_first must be >= 0")
    return np.argsort(t, kind="stable")[:n_first]


def length_stats(lengths_m: Sequence[float]) -> dict:
    """Mean, spread and count of a set of trip lengths (m)."""
    x = np.asarray(lengths_m, dtype=float)
    if x.size == 0:
        return {"count": 0, "mean_m": None, "median_m": None, "std_m": None, "p5_m": None, "p95_m": None}
    return {
        "count": int(x.size),
        "mean_m": float(x.mean()),
        "median_m": float(np.median(x)),
        "std_m": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "p5_m": float(np.percentile(x, 5)),
        "p95_m": float(np.percentile(x, 95)),
    }


def run_first_trips(run: dict, n_first: int) -> dict[str, np.ndarray]:
    """The arterial trip lengths of the first ``n_first`` completed trips of one run, by vehicle class."""
    veh = run["vehicles"]
    idx = first_completed(veh["arterial_exit_s"], n_first)
    kinds = np.asarray(veh["kind"])[idx]
    lengths = np.asarray(veh["arterial_length_m"], dtype=float)[idx]
    return {k: lengths[kinds == k] for k in PATH_KINDS}


def average_trip_lengths(runs: Iterable[dict], n_first: int) -> dict[str, dict]:
    """Pool the first ``n_first`` completed trips of every run and average them per path type.

    Returns ``{"interior_interior": stats, "interior_onramp": stats}`` (see :func:`length_stats`):
    ATVs' whole trips, and ETVs' trips from their origin to the entry of the on-ramp (III-C).
    """
    pooled: dict[str, list[np.ndarray]] = {k: [] for k in PATH_KINDS}
    for r in runs:
        for k, x in run_first_trips(r, n_first).items():
            pooled[k].append(x)
    return {PATH_KINDS[k]: length_stats(np.concatenate(v) if v else np.zeros(0)) for k, v in pooled.items()}


# --------------------------------------------------------------------------- flagging


@dataclass(frozen=True)
class FlagLimits:
    """When a run is unfit to be averaged in."""

    max_teleport_share: float = 0.005  # teleports / inserted vehicles
    max_unfinished: int = 0  # vehicles still running or waiting for insertion when the run ends


def flag_run(run: dict, limits: FlagLimits = FlagLimits()) -> list[str]:
    """Reasons (empty: none) why ``run`` must not be averaged in silently.

    * gridlock: vehicles still in the network or still waiting for insertion when the simulation
      ended (the demand never cleared);
    * many teleports: SUMO removed and re-inserted stuck vehicles (``--time-to-teleport``) more often
      than ``max_teleport_share`` of the inserted vehicles -- a jam that teleports hide.
    """
    c = run["counts"]
    reasons = []
    unfinished = int(c["running_at_end"]) + int(c["waiting_at_end"])
    if unfinished > limits.max_unfinished:
        reasons.append(
            f"gridlock: {c['running_at_end']} vehicles still running and {c['waiting_at_end']} waiting for "
            f"insertion at the end ({c['end_s']:g} s)"
        )
    inserted = max(int(c["inserted"]), 1)
    tp = int(run["teleports"]["total"])
    if tp > limits.max_teleport_share * inserted:
        reasons.append(
            f"many teleports: {tp} ({100.0 * tp / inserted:.2f}% of {inserted} inserted; limit "
            f"{100.0 * limits.max_teleport_share:g}%)"
        )
    return reasons


# --------------------------------------------------------------------------- flows


def event_rate(times_s: Sequence[float], period_s: float, n_bins: int) -> np.ndarray:
    """Events in ``[k period, (k+1) period)`` for k < n_bins, divided by the period: a flow in veh/s."""
    t = np.asarray(times_s, dtype=float)
    k = np.floor(t / period_s).astype(int)
    k = k[(k >= 0) & (k < n_bins)]
    return np.bincount(k, minlength=n_bins).astype(float) / period_s


# --------------------------------------------------------------------------- into the model


@dataclass
class ScenarioChanges:
    changed: list[str] = field(default_factory=list)  # "regions[0].xi: 1.286 -> 1.1"
    kept: list[str] = field(default_factory=list)  # trip-length keys left as they were


def calibrated_scenario(data: dict, calibration: dict) -> tuple[dict, ScenarioChanges]:
    """Put the calibrated trip lengths and eq. (13) parameters into every region of scenario ``data``.

    ``data`` is a scenario dict (``scenario_to_dict``); it is not modified.  Only the trip-length
    keys the region already has are replaced (with the calibrated ones that exist), so the
    scenario's set of path types stays the same; the others are listed as kept.  The MFD keys
    (v_f, xi, gamma, n_cr) are replaced in every region.
    """
    import copy

    out = copy.deepcopy(data)
    ch = ScenarioChanges()
    tl_cal = {k: v for k, v in calibration["trip_lengths_m"].items() if v is not None}
    mfd = calibration["mfd"]
    for i, reg in enumerate(out.get("regions", [])):
        tl = reg.setdefault("trip_lengths_m", {})
        for key in list(tl):
            if key in tl_cal:
                new = round(float(tl_cal[key]), 1)
                ch.changed.append(f"regions[{i}].trip_lengths_m.{key}: {tl[key]:g} -> {new:g}")
                tl[key] = new
            else:
                ch.kept.append(f"regions[{i}].trip_lengths_m.{key}")
        if reg.get("mfd_shape", "exponential") != "exponential":  # eq. (13) in place of the region's other MFD
            for key in ("mfd_shape", "plateau_end_veh", "jam_accumulation_veh"):
                if key in reg:
                    ch.changed.append(f"regions[{i}].{key}: removed (eq. (13) calibrated)")
                    reg.pop(key)
        for key in MFD_KEYS:
            new = float(mfd[key])
            new = round(new, 1) if key == "critical_accumulation_veh" else round(new, 4)
            ch.changed.append(f"regions[{i}].{key}: {reg.get(key, float('nan')):g} -> {new:g}")
            reg[key] = new
    return out, ch
