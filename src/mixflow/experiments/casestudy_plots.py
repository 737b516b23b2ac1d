"""Figures of the case study, in the manner of Figs. 10-16 of the paper."""

from __future__ import annotations

import numpy as np

from mixflow.plotting import (
    legend_outside,
    legend_with_ends,
    line_styles,
    mark_ends,
    plot_series,
    pyplot,
    split_series,
    time_arrows,
)
from mixflow.run_figures import horizon_h, plot_density

__all__ = ["all_figures"]

_LETTERS = "abcdefghijklmnopqrstuvwxyz"


def _policy_figure(res, title):
    """Figs. 10, 12, 13: expressway densities, region accumulations and completion flows.

    Row i: (density of expressway i, accumulation of region i, trip completion flow of
    region i), lettered row by row as in the paper; cells of a row with nothing to show
    are left out.
    """
    plt = pyplot()
    spec = res.spec
    t = res.time_s / 3600.0
    nE, nR = len(spec.expressway_names), len(spec.region_names)
    rows = max(nE, nR)
    fig, axs = plt.subplots(rows, 3, figsize=(16, 3.6 * rows), squeeze=False, layout="constrained")
    for i in range(nE, rows):
        fig.delaxes(axs[i, 0])
    for i in range(nR, rows):
        fig.delaxes(axs[i, 1])
        fig.delaxes(axs[i, 2])
    letters = iter(_LETTERS)
    letter = {}
    for i in range(rows):
        for j in range(3):
            if (j == 0 and i < nE) or (j > 0 and i < nR):
                letter[i, j] = next(letters)
    plot_density(res, axes=list(axs[:nE, 0]))
    for i in range(nE):
        ax = axs[i, 0]
        ax.set_title(f"({letter[i, 0]}) {ax.get_title()}")
    G, which = res.table2_flow()
    for i, r in enumerate(spec.region_names):
        a = res.group("region_acc")[:, i]
        for j, y, what, unit, fmt in (
            (1, a, "accumulation", "veh", "{:.0f}"),
            (2, G[:, i], f"trip completion flow {which}", "veh/s", "{:.3f}"),
        ):
            ax = axs[i, j]
            ax.plot(t, y, color="C0", lw=1.4)
            ax.axhline(y.mean(), ls="--", c="k", lw=0.8)
            ax.set_title(f"({letter[i, j]}) {r}: {what}\nmean {fmt.format(y.mean())} {unit} (dashed)", fontsize=10)
            ax.set_ylabel(f"{what.split(' M')[0]} ({unit})")
            ax.set_xlabel("time (h)")
            ax.set_xlim(0.0, horizon_h(res))
            ax.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def _mu_sweep(res_by_mu):
    """Fig. 11: accumulations of regions and expressways under NGNC for several logit mu (past the legend's
    entries, the largest over all panels named, in the same colours in every panel)."""
    plt = pyplot()
    fig, axs = plt.subplots(
        1, len(res_by_mu), figsize=(5 * len(res_by_mu) + 1.5, 3.8), sharey=True, squeeze=False, layout="constrained"
    )

    def series(res):
        spec = res.spec
        out = [(r, res.group("region_acc")[:, i]) for i, r in enumerate(spec.region_names)]
        return out + [(f"{e} mainline", res.group("exp_acc")[:, i]) for i, e in enumerate(spec.expressway_names)]

    runs = [series(res) for res in res_by_mu.values()]
    split = split_series([(lab, np.concatenate([r[k][1] for r in runs])) for k, (lab, _) in enumerate(runs[0])])
    for k, (ax, (mu, res), ser) in enumerate(zip(axs[0], res_by_mu.items(), runs, strict=True)):
        plot_series(ax, res.time_s / 3600.0, ser, split=split)
        tot = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        ax.set_title(
            f"({_LETTERS[k]}) NGNC, μ = {mu:g} /min\nmean total accumulation {tot.mean():.0f} veh", fontsize=10
        )
        ax.set_xlabel("time (h)")
        ax.set_xlim(0.0, horizon_h(res))
        ax.grid(alpha=0.3)
    axs[0, 0].set_ylabel("accumulation (veh)")
    legend_outside(axs[0, -1])
    fig.suptitle("Fig. 11: NGNC accumulations for different logit sensitivities μ")
    return fig


def _mfd(res_by_policy):
    """Fig. 14: each region's trajectory in the (accumulation, outflow) plane per policy; arrowheads point the
    way time runs, from a circle at the start to a square at the end."""
    plt = pyplot()
    spec = next(iter(res_by_policy.values())).spec
    nR = len(spec.region_names)
    fig, axs = plt.subplots(1, nR, figsize=(5.5 * nR + 1.5, 4.2), squeeze=False, layout="constrained")
    styles = line_styles(len(res_by_policy))
    for i, r in enumerate(spec.region_names):
        ax = axs[0, i]
        for (name, res), (c, ls) in zip(res_by_policy.items(), styles, strict=True):
            n = res.group("region_acc")[:, i]
            G = res.completion_flow()[:, i]
            ax.plot(n, G, color=c, ls=ls, label=name.upper(), lw=1.3)
            time_arrows(ax, n, G, c)
        xy = [ln.get_xydata() for ln in ax.lines]
        markers = mark_ends(ax, np.array([p[0] for p in xy]).T, np.array([p[-1] for p in xy]).T)
        ax.set_xlabel(f"{r} accumulation (veh)")
        ax.set_ylabel("outflow M + F (veh/s)")
        ax.set_title(f"({_LETTERS[i]}) {r}: outflow against accumulation (arrows: time)")
        ax.grid(alpha=0.3)
    legend_with_ends(axs[0, -1], axs[0, -1].lines, [ln.get_label() for ln in axs[0, -1].lines], markers)
    fig.suptitle("Fig. 14: region trajectories under the policies")
    return fig


def _totals(res_by_policy):
    """Fig. 15: total trip completion flow and total accumulation per policy."""
    from mixflow.run_figures import plot_compare

    fig = plot_compare({k.upper(): v for k, v in res_by_policy.items()})
    fig.suptitle("Fig. 15: the policies compared")
    return fig


def _eps_sweep(res_by_eps):
    """Fig. 16: CGC for several compliance rates epsilon: (a) the total accumulation over time, (b) the TTS and
    (c) the mean total accumulation against epsilon, each in a panel of its own (the TTS is nearly the mean total
    accumulation times the horizon, so on two y axes of one panel the two lines would hide each other)."""
    plt = pyplot()
    fig, axs = plt.subplots(1, 3, figsize=(15, 4.2), layout="constrained", width_ratios=(1.4, 1, 1))
    eps, tts, acc = [], [], []
    items = sorted(res_by_eps.items())
    for (e, res), (c, ls) in zip(items, line_styles(len(items)), strict=True):
        t = res.time_s / 3600.0
        tot = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        axs[0].plot(t, tot, color=c, ls=ls, lw=1.4, label=f"ε = {e:g}")
        eps.append(e)
        tts.append(res.tts_veh_h)
        acc.append(tot.mean())
    axs[0].set_title("(a) total accumulation over time")
    axs[0].set_xlabel("time (h)")
    axs[0].set_ylabel("total accumulation (veh)")
    axs[0].set_xlim(0.0, max(horizon_h(r) for r in res_by_eps.values()))
    legend_outside(axs[0])
    for ax, y, fmt, colour, what, ylabel in (
        (axs[1], tts, "s--", "C3", "(b) TTS", "TTS (veh h)"),
        (axs[2], acc, "o-", "C0", "(c) mean total accumulation", "mean total accumulation (veh)"),
    ):
        ax.plot(eps, y, fmt, color=colour, label=ylabel)
        ax.set_title(f"{what} against ε")
        ax.set_xlabel("compliance ε")
        ax.set_ylabel(ylabel)
    for ax in axs:
        ax.grid(alpha=0.3)
    fig.suptitle("Fig. 16: CGC for different compliance rates ε")
    return fig


def all_figures(res: dict):
    """Yield (file name, figure) for every figure whose runs are present."""
    titles = {"ngnc": "Fig. 10: NGNC, μ = 0.5 /min", "ncgc": "Fig. 12: NCGC", "cgc": "Fig. 13: CGC"}
    nums = {"ngnc": 10, "ncgc": 12, "cgc": 13}
    for name in ("ngnc", "ncgc", "cgc"):
        if name in res:
            yield f"fig{nums[name]}_{name}.png", _policy_figure(res[name], titles[name])
    mus = {mu: res[n] for mu, n in ((0.05, "ngnc_mu0.05"), (0.5, "ngnc"), (2.0, "ngnc_mu2")) if n in res}
    if len(mus) > 1:
        yield "fig11_mu_sweep.png", _mu_sweep(mus)
    pols = {p: res[p] for p in ("ngnc", "ncgc", "cgc") if p in res}
    if len(pols) > 1:
        yield "fig14_mfd_trajectories.png", _mfd(pols)
        yield "fig15_totals.png", _totals(pols)
    eps = {
        e: res[n]
        for e, n in ((0.0, "cgc_eps0"), (0.25, "cgc_eps0.25"), (0.5, "cgc"), (0.75, "cgc_eps0.75"), (1.0, "cgc_eps1"))
        if n in res
    }
    if len(eps) > 1:
        yield "fig16_eps_sweep.png", _eps_sweep(eps)
