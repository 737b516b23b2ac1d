"""Figures of the calibration (Section III-C): Fig. 6 (G, F, M against accumulation for each share s),
Fig. 7 (distributions of the arterial trip lengths of ATVs and ETVs) and the fit of eq. (13).

Plotting only reads run dicts; written headless (Agg) and atomically with ``mixflow.plotting.save_figure``.
"""

from __future__ import annotations

import numpy as np

from mixflow.calibration.mfd_shapes import label
from mixflow.calibration.stats import mfd_points, mfd_speed, run_first_trips
from mixflow.plotting import save_figure

__all__ = ["fig6", "fig7", "fig_mfd", "mark_accumulations", "plant_figures", "write_figures"]


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() != "agg":
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _by_share(runs: list[dict]) -> dict[float, list[dict]]:
    out: dict[float, list[dict]] = {}
    for r in runs:
        out.setdefault(float(r["share_etv"]), []).append(r)
    return dict(sorted(out.items()))


def _binned(x: np.ndarray, y: np.ndarray, edges: np.ndarray, min_count: int = 3) -> tuple[np.ndarray, np.ndarray]:
    k = np.digitize(x, edges) - 1
    xs, ys = [], []
    for b in range(len(edges) - 1):
        sel = k == b
        if sel.sum() >= min_count:
            xs.append(x[sel].mean())
            ys.append(y[sel].mean())
    return np.asarray(xs), np.asarray(ys)


def fig6(runs: list[dict], title_note: str = ""):
    """Fig. 6: (a) G, (b) F and (c) M (veh/s) against the arterial accumulation n, one colour per share s.

    Points are the aggregation intervals of every run; lines are their means in accumulation bins.
    """
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4), sharex=True, layout="constrained")
    groups = _by_share(runs)
    cmap = plt.get_cmap("viridis")
    n_all = np.concatenate([np.asarray(r["timeseries"]["accumulation_veh"], float) for r in runs]) if runs else [1]
    edges = np.linspace(0, max(float(np.max(n_all)), 1.0) * 1.0001, 26)
    keys = (
        ("total_flow_G_veh_s", "(a) G = M + F"),
        ("onramp_flow_F_veh_s", "(b) F"),
        ("completion_flow_M_veh_s", "(c) M"),
    )
    for j, (share, rs) in enumerate(groups.items()):
        col = cmap(j / max(len(groups) - 1, 1))
        n = np.concatenate([np.asarray(r["timeseries"]["accumulation_veh"], float) for r in rs])
        for ax, (key, _t) in zip(axes, keys, strict=True):
            y = np.concatenate([np.asarray(r["timeseries"][key], float) for r in rs])
            ax.scatter(n, y, s=3, alpha=0.25, color=col)
            bx, by = _binned(n, y, edges)
            ax.plot(bx, by, color=col, lw=1.8, label=f"s = {share:g}")
    for ax, (_k, t) in zip(axes, keys, strict=True):
        ax.set_title(t)
        ax.set_xlabel("arterial accumulation n (veh)")
        ax.set_ylabel("flow (veh/s)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Fig. 6: trip completion flows against accumulation" + (f" ({title_note})" if title_note else ""))
    return fig


def fig7(runs: list[dict], n_first: int, means: dict[str, float] | None = None):
    """Fig. 7: distribution of the trip lengths inside the arterial network (ETVs: origin to on-ramp)."""
    plt = _plt()
    atv, etv = [], []
    for r in runs:
        f = run_first_trips(r, n_first)
        atv.append(f["atv"])
        etv.append(f["etv"])
    atv = np.concatenate(atv) if atv else np.zeros(0)
    etv = np.concatenate(etv) if etv else np.zeros(0)
    fig, ax = plt.subplots(figsize=(7.5, 4.4), layout="constrained")
    top = max(float(np.percentile(np.concatenate([atv, etv]), 99.5)) if atv.size + etv.size else 1.0, 1000.0)
    bins = np.arange(0, top + 100, 100)
    for x, lab, col in ((atv, "ATV", "tab:blue"), (etv, "ETV (to on-ramp)", "tab:red")):
        if x.size:
            ax.hist(
                x, bins=bins, alpha=0.55, color=col, density=True, label=f"{lab}: mean {x.mean():.0f} m, n = {x.size}"
            )
            ax.axvline(x.mean(), color=col, lw=1.5, ls="--")
    ax.set_xlabel("trip length inside the arterial network (m)")
    ax.set_ylabel("density (1/m)")
    ax.set_title(f"Fig. 7: trip lengths of the first {n_first} completed trips per run ({len(runs)} runs)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return fig


def mark_accumulations(ax, fit: dict, colour="tab:red") -> None:
    """Vertical lines, in the legend with their values, at the fit's critical accumulation n_cr and at the
    accumulation of peak production n* = n_cr (ξ γ)^(-1/γ) (the two coincide where ξ γ = 1)."""
    n_cr, n_star = fit["critical_accumulation_veh"], fit["production_peak_accumulation_veh"]
    ax.axvline(n_cr, color=colour, ls="--", lw=1, label=f"n_cr = {n_cr:.0f} veh")
    ax.axvline(n_star, color=colour, ls=":", lw=1.2, label=f"peak production at n* = {n_star:.0f} veh")


def fig_mfd(runs: list[dict], fit: dict | None):
    """The (accumulation, space-mean speed) data and the fit of eq. (13); production P = n v beside it, with the
    fit's n_cr and its accumulation of peak production marked."""
    plt = _plt()
    n, v = mfd_points(runs)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), layout="constrained")
    axes[0].scatter(n, v, s=3, alpha=0.3, color="0.4", label="60-s intervals" if n.size else None)
    axes[1].scatter(n, n * v, s=3, alpha=0.3, color="0.4")
    if fit is not None and n.size:
        x = np.linspace(0, max(float(n.max()), fit["critical_accumulation_veh"]) * 1.1, 200)
        y = mfd_speed(x, fit["free_flow_speed_m_s"], fit["xi"], fit["gamma"], fit["critical_accumulation_veh"])
        axes[0].plot(x, y, color="tab:red", lw=2, label=label(fit))
        axes[1].plot(x, x * y, color="tab:red", lw=2)
        mark_accumulations(axes[1], fit)
        axes[1].legend(fontsize=7)
    axes[0].set_ylabel("space-mean speed v (m/s)")
    axes[1].set_ylabel("production P = n v (veh m/s)")
    for ax in axes:
        ax.set_xlabel("arterial accumulation n (veh)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Arterial MFD of the calibration network and the fit of eq. (13)")
    return fig


def write_figures(out, runs: list[dict], n_first: int, fit: dict | None, note: str = "") -> list[str]:
    """Write fig6_flows.png, fig7_trip_lengths.png and mfd_fit.png into ``out``; return their names."""
    names = []
    for name, fig in (
        ("fig6_flows.png", fig6(runs, note)),
        ("fig7_trip_lengths.png", fig7(runs, n_first)),
        ("mfd_fit.png", fig_mfd(runs, fit)),
    ):
        save_figure(fig, out / name)
        names.append(name)
    return names


def plant_figures(out, base, points, fit, held, model_cal, model_raw, regions, exps) -> None:
    """``mfd_fit.png`` (each region's production n v_G in SUMO, the eq. (13) fit with its parameters and n_cr, the
    scenario's MFD, SUMO's measured production peak and the scenario's) and ``model_vs_sumo.png`` (accumulations
    in SUMO and in the model, calibrated or not)."""
    from mixflow.calibration.mfd_shapes import speed
    from mixflow.plotting import legend_below, pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, len(regions), figsize=(4.5 * len(regions), 4.6), squeeze=False, layout="constrained")
    for i, name in enumerate(regions):
        ax = axes[0, i]
        n, v = points[name]
        ax.plot(n, n * v, ".", ms=2, color="0.5", label="SUMO, per control step")
        f = fit["mfd"][name]
        x = np.linspace(0, max(1.0, 1.2 * float(n.max()) if len(n) else 1.0), 200)
        ax.plot(x, x * speed(f, x), "k-", label=label(f).replace(", γ", ",\nγ").replace(", flat", ",\nflat"))
        mark_accumulations(ax, f, colour="k")
        rb = next(r for r in base["regions"] if r["name"] == name)
        ax.plot(x, x * speed(rb, x), "C0:", label="scenario")
        pk = fit["mfd_peak"][name]
        ax.plot(pk["scenario"]["accumulation_veh"], pk["scenario"]["production_veh_m_s"], "o", color="C0", mfc="none",
                label=f"scenario's peak, {pk['scenario']['production_veh_m_s']:.0f} veh m/s")  # fmt: skip
        if "measured" in pk:
            m = pk["measured"]
            ax.plot(m["accumulation_veh"], m["production_veh_m_s"], "*", color="C3", ms=10,
                    label=f"SUMO's peak, {m['production_veh_m_s']:.0f} veh m/s")  # fmt: skip
        ax.set(title=name, xlabel="accumulation n (veh)", ylabel="n v_G (veh m/s)")
        legend_below(ax, ncol=1, fontsize=7)
    save_figure(fig, out / "mfd_fit.png")
    ts = float(base["simulation"]["time_step_s"])
    series = [(n, i, "region_acc") for i, n in enumerate(regions)] + [(n, i, "exp_acc") for i, n in enumerate(exps)]
    fig, axes = plt.subplots(1, len(series), figsize=(3.6 * len(series), 3.2), squeeze=False, layout="constrained")
    for ax, (name, i, key) in zip(axes[0], series, strict=True):
        for lab, src, style in (("SUMO", held, "k-"), ("model, calibrated", model_cal, "C0-"),
                                ("model, scenario", model_raw, "C1:")):  # fmt: skip
            y = np.asarray(src[key], float)[:, i]
            ax.plot(np.arange(1, len(y) + 1) * ts / 60.0, y, style, label=lab, lw=1.2)
        ax.set(title=name, xlabel="time (min)", ylabel="vehicles")
    axes[0, 0].legend(fontsize=7)
    save_figure(fig, out / "model_vs_sumo.png")
