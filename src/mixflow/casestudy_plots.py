"""Figures of the case study, in the manner of Figs. 10-16 of the paper."""

from __future__ import annotations

from .plotting import _plt, plot_density

__all__ = ["all_figures"]


def _policy_figure(res, title):
    """Figs. 10, 12, 13: expressway densities, region accumulations and completion flows."""
    plt = _plt()
    spec = res.spec
    t = res.time_s / 3600.0
    nE, nR = len(spec.expressway_names), len(spec.region_names)
    rows = max(nE, nR)
    fig, axs = plt.subplots(rows, 3, figsize=(14, 3.3 * rows), squeeze=False)
    plot_density(res, axes=list(axs[:nE, 0]))
    G = res.completion_flow()
    for i, r in enumerate(spec.region_names):
        a = res.group("region_acc")[:, i]
        axs[i, 1].plot(t, a)
        axs[i, 1].axhline(a.mean(), ls="--", c="k", lw=0.8, label=f"mean {a.mean():.0f} veh")
        axs[i, 1].set_title(f"{r} accumulation (veh)")
        axs[i, 1].legend(fontsize=8)
        axs[i, 2].plot(t, G[:, i])
        axs[i, 2].axhline(G[:, i].mean(), ls="--", c="k", lw=0.8, label=f"mean {G[:, i].mean():.3f} veh/s")
        axs[i, 2].set_title(f"{r} trip completion flow M + F (veh/s)")
        axs[i, 2].legend(fontsize=8)
    for ax in axs[-1]:
        ax.set_xlabel("time (h)")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _mu_sweep(res_by_mu):
    plt = _plt()
    fig, axs = plt.subplots(1, len(res_by_mu), figsize=(5 * len(res_by_mu), 3.6), sharey=True, squeeze=False)
    for ax, (mu, res) in zip(axs[0], res_by_mu.items(), strict=True):
        t = res.time_s / 3600.0
        spec = res.spec
        for i, r in enumerate(spec.region_names):
            ax.plot(t, res.group("region_acc")[:, i], label=r)
        for i, e in enumerate(spec.expressway_names):
            ax.plot(t, res.group("exp_acc")[:, i], ls="--", label=e)
        tot = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        ax.set_title(f"NGNC, mu = {mu:g} /min (mean total {tot.mean():.0f} veh)")
        ax.set_xlabel("time (h)")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    axs[0, 0].set_ylabel("accumulation (veh)")
    fig.tight_layout()
    return fig


def _mfd(res_by_policy):
    plt = _plt()
    spec = next(iter(res_by_policy.values())).spec
    fig, axs = plt.subplots(1, len(spec.region_names), figsize=(5.5 * len(spec.region_names), 4), squeeze=False)
    for i, r in enumerate(spec.region_names):
        ax = axs[0, i]
        for name, res in res_by_policy.items():
            n = res.group("region_acc")[:, i]
            ax.plot(n, res.completion_flow()[:, i], label=name.upper(), lw=1.2)
            ax.plot(n[0], res.completion_flow()[0, i], "ko", ms=4)
        ax.set_xlabel(f"{r} accumulation (veh)")
        ax.set_ylabel("outflow M + F (veh/s)")
        ax.set_title(f"{r}: outflow trajectories (dot: start)")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def _totals(res_by_policy):
    from .plotting import plot_compare

    return plot_compare({k.upper(): v for k, v in res_by_policy.items()})


def _eps_sweep(res_by_eps):
    plt = _plt()
    fig, axs = plt.subplots(1, 2, figsize=(11, 3.8))
    eps, tts, acc = [], [], []
    for e, res in sorted(res_by_eps.items()):
        t = res.time_s / 3600.0
        tot = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        axs[0].plot(t, tot, label=f"epsilon = {e:g}")
        eps.append(e)
        tts.append(res.tts_veh_h)
        acc.append(tot.mean())
    axs[0].set_xlabel("time (h)")
    axs[0].set_ylabel("total accumulation (veh)")
    axs[0].legend(fontsize=8)
    axs[0].grid(alpha=0.3)
    ax2 = axs[1]
    ax2.plot(eps, acc, "o-", label="mean total accumulation (veh)")
    ax2.set_xlabel("compliance epsilon")
    ax2.set_ylabel("mean total accumulation (veh)")
    ax3 = ax2.twinx()
    ax3.plot(eps, tts, "s--", c="C3", label="TTS (veh h)")
    ax3.set_ylabel("TTS (veh h)")
    ax2.set_title("CGC against compliance")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def all_figures(res: dict):
    """Yield (file name, figure) for every figure whose runs are present."""
    titles = {"ngnc": "Fig. 10: NGNC, mu = 0.5", "ncgc": "Fig. 12: NCGC", "cgc": "Fig. 13: CGC"}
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
