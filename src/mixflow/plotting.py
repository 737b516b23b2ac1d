"""Figures of runs (matplotlib, headless). Plotting reads results; it never changes them."""

from __future__ import annotations

import numpy as np

__all__ = ["plot_run", "plot_density", "plot_compare", "save_figure"]


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> None:
    """Write a figure atomically (temp file, then rename)."""
    from .io import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches="tight", format=str(path).rsplit(".", 1)[-1])
    _plt().close(fig)


def plot_density(res, axes=None):
    """Space-time density of every expressway direction (as Figs. 10(a), (d))."""
    plt = _plt()
    spec = res.spec
    A = spec.arrays
    E = spec.expressway_names
    if axes is None:
        fig, axes = plt.subplots(1, len(E), figsize=(5.5 * len(E), 3.8), squeeze=False)
        axes = axes[0]
    else:
        fig = axes[0].figure
    dens = res.group("density")
    t = res.time_s / 3600.0
    for ei, name in enumerate(E):
        ax = axes[ei]
        sl = slice(A.e_first[ei], A.e_last[ei] + 1)
        L = A.e_last[ei] - A.e_first[ei] + 1
        im = ax.imshow(
            dens[:, sl].T,
            aspect="auto",
            origin="lower",
            cmap="turbo",
            extent=[t[0], t[-1] + (t[1] - t[0] if len(t) > 1 else 0), 0.5, L + 0.5],
            vmin=0,
            vmax=A.e_kj1[ei] * 1000,
        )
        ax.set_title(f"{name}: density (veh/km)")
        ax.set_xlabel("time (h)")
        ax.set_ylabel("cell")
        fig.colorbar(im, ax=ax)
    return fig


def plot_run(res, kind: str = "overview", ax=None):
    plt = _plt()
    spec = res.spec
    t = res.time_s / 3600.0
    if kind == "density":
        return plot_density(res)
    if kind == "mfd":
        fig, ax = plt.subplots(figsize=(5, 4)) if ax is None else (ax.figure, ax)
        for i, r in enumerate(spec.region_names):
            ax.plot(res.group("region_acc")[:, i], res.group("region_M")[:, i], label=f"{r} M")
            ax.plot(res.group("region_acc")[:, i], res.completion_flow()[:, i], ls="--", label=f"{r} G = M + F")
        ax.set_xlabel("accumulation (veh)")
        ax.set_ylabel("outflow (veh/s)")
        ax.set_title(f"{res.policy}: outflow against accumulation")
        ax.legend(fontsize=8)
        return fig
    if kind != "overview":
        raise ValueError(f"unknown plot kind {kind!r} (overview, density, mfd)")
    fig, axs = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    for i, r in enumerate(spec.region_names):
        axs[0, 0].plot(t, res.group("region_acc")[:, i], label=r)
        axs[0, 1].plot(t, res.completion_flow()[:, i], label=f"{r} M + F")
    for i, e in enumerate(spec.expressway_names):
        axs[0, 0].plot(t, res.group("exp_acc")[:, i], ls="--", label=e)
        axs[0, 1].plot(t, res.group("exp_out")[:, i], ls="--", label=f"{e} outflow")
    axs[0, 0].set_ylabel("accumulation (veh)")
    axs[0, 1].set_ylabel("completion flow (veh/s)")
    q = res.group("queue")
    for j, o in enumerate(spec.origin_nodes):
        if q[:, j].max() > 1e-6:
            axs[1, 0].plot(t, q[:, j], label=o)
    axs[1, 0].set_ylabel("origin queue (veh)")
    for j, lab in enumerate(spec.control_labels):
        if np.ptp(res.controls[:, j]) > 0 or res.controls[0, j] != 1.0:
            axs[1, 1].step(t, res.controls[:, j], where="post", label=lab, lw=1)
    axs[1, 1].set_ylabel("control value")
    axs[1, 1].set_ylim(-0.05, 1.05)
    for a in axs.flat:
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7, ncol=2)
        a.grid(alpha=0.3)
    for a in axs[1]:
        a.set_xlabel("time (h)")
    fig.suptitle(f"{spec.scenario.meta.name}: {res.policy} (TTS {res.tts_veh_h:,.0f} veh h)")
    fig.tight_layout()
    return fig


def plot_compare(results: dict, *, what: str = "total"):
    """Total completion flow and total accumulation of several runs (as Fig. 15)."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8))
    for name, res in results.items():
        t = res.time_s / 3600.0
        flow = res.group("region_M").sum(1) + res.group("exp_out").sum(1)
        acc = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        axs[0].plot(t, flow, label=name)
        axs[1].plot(t, acc, label=name)
    axs[0].set_ylabel("total trip completion flow (veh/s)")
    axs[1].set_ylabel("total accumulation (veh)")
    for a in axs:
        a.set_xlabel("time (h)")
        a.legend()
        a.grid(alpha=0.3)
    fig.tight_layout()
    return fig
