"""Figures of the case study, in the manner of Figs. 10-16 of the paper."""

from __future__ import annotations

from mixflow.plotting import _horizon_h, _plt, legend_below, legend_outside, line_styles, plot_density

__all__ = ["all_figures"]

_LETTERS = "abcdefghijklmnopqrstuvwxyz"


def _policy_figure(res, title):
    """Figs. 10, 12, 13: expressway densities, region accumulations and completion flows.

    Row i: (density of expressway i, accumulation of region i, trip completion flow of
    region i), lettered row by row as in the paper; cells of a row with nothing to show
    are left out.
    """
    plt = _plt()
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
            ax.set_xlim(0.0, _horizon_h(res))
            ax.grid(alpha=0.3)
    fig.suptitle(title)
    return fig


def _mu_sweep(res_by_mu):
    """Fig. 11: accumulations of regions and expressways under NGNC for several logit mu."""
    plt = _plt()
    fig, axs = plt.subplots(
        1, len(res_by_mu), figsize=(5 * len(res_by_mu) + 1.5, 3.8), sharey=True, squeeze=False, layout="constrained"
    )
    for k, (ax, (mu, res)) in enumerate(zip(axs[0], res_by_mu.items(), strict=True)):
        t = res.time_s / 3600.0
        spec = res.spec
        series = [(r, res.group("region_acc")[:, i]) for i, r in enumerate(spec.region_names)]
        series += [(f"{e} mainline", res.group("exp_acc")[:, i]) for i, e in enumerate(spec.expressway_names)]
        for (label, y), (c, ls) in zip(series, line_styles(len(series)), strict=True):
            ax.plot(t, y, color=c, ls=ls, lw=1.4, label=label)
        tot = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        ax.set_title(
            f"({_LETTERS[k]}) NGNC, μ = {mu:g} /min\nmean total accumulation {tot.mean():.0f} veh", fontsize=10
        )
        ax.set_xlabel("time (h)")
        ax.set_xlim(0.0, _horizon_h(res))
        ax.grid(alpha=0.3)
    axs[0, 0].set_ylabel("accumulation (veh)")
    legend_outside(axs[0, -1])
    fig.suptitle("Fig. 11: NGNC accumulations for different logit sensitivities μ")
    return fig


def _mfd(res_by_policy):
    """Fig. 14: each region's trajectory in the (accumulation, outflow) plane per policy."""
    plt = _plt()
    spec = next(iter(res_by_policy.values())).spec
    nR = len(spec.region_names)
    fig, axs = plt.subplots(1, nR, figsize=(5.5 * nR + 1.5, 4.2), squeeze=False, layout="constrained")
    styles = line_styles(len(res_by_policy))
    for i, r in enumerate(spec.region_names):
        ax = axs[0, i]
        x0, y0 = [], []
        for (name, res), (c, ls) in zip(res_by_policy.items(), styles, strict=True):
            n = res.group("region_acc")[:, i]
            G = res.completion_flow()[:, i]
            ax.plot(n, G, color=c, ls=ls, label=name.upper(), lw=1.3)
            x0.append(n[0])
            y0.append(G[0])
        ax.plot(x0, y0, "ko", ms=4, ls="none", label="start of the run")
        ax.set_xlabel(f"{r} accumulation (veh)")
        ax.set_ylabel("outflow M + F (veh/s)")
        ax.set_title(f"({_LETTERS[i]}) {r}: outflow against accumulation")
        ax.grid(alpha=0.3)
    legend_outside(axs[0, -1])
    fig.suptitle("Fig. 14: region trajectories under the policies")
    return fig


def _totals(res_by_policy):
    """Fig. 15: total trip completion flow and total accumulation per policy."""
    from mixflow.plotting import plot_compare

    fig = plot_compare({k.upper(): v for k, v in res_by_policy.items()})
    fig.suptitle("Fig. 15: the policies compared")
    return fig


def _eps_sweep(res_by_eps):
    """Fig. 16: CGC for several compliance rates epsilon."""
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(13, 4.2), layout="constrained")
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
    axs[0].set_xlim(0.0, max(_horizon_h(r) for r in res_by_eps.values()))
    axs[0].grid(alpha=0.3)
    legend_outside(axs[0])
    ax2 = axs[1]
    (h_acc,) = ax2.plot(eps, acc, "o-", color="C0", label="mean total accumulation (veh, left axis)")
    ax2.set_xlabel("compliance ε")
    ax2.set_ylabel("mean total accumulation (veh)", color="C0")
    ax2.tick_params(axis="y", colors="C0")
    ax3 = ax2.twinx()
    (h_tts,) = ax3.plot(eps, tts, "s--", color="C3", label="TTS (veh h, right axis)")
    ax3.set_ylabel("TTS (veh h)", color="C3")
    ax3.tick_params(axis="y", colors="C3")
    ax2.set_title("(b) CGC against compliance")
    ax2.grid(alpha=0.3)
    legend_below(ax3, [h_acc, h_tts], [h_acc.get_label(), h_tts.get_label()])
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
