"""The figures of one run and of several (:meth:`mixflow.results.RunResult.plot`): the overview of its
accumulations, flows, queues and route shares, the expressways' densities as space-time cells, the MFD
trajectories, and runs compared."""

from __future__ import annotations

import numpy as np

from mixflow.plotting import (
    DENSITY_CMAP,
    MAX_LEGEND,
    OFF_RAMP_COLOUR,
    ON_RAMP_COLOUR,
    legend_outside,
    legend_with_ends,
    line_styles,
    mark_ends,
    others_lines,
    plot_series,
    pyplot,
    split_series,
    time_arrows,
)

__all__ = [
    "horizon_h",
    "plot_run",
    "plot_density",
    "plot_compare",
    "guided_ods",
    "route_shares",
    "cell_ticks",
    "block_max",
]


def horizon_h(res) -> float:
    """The end of the run (h): the last recorded step's end."""
    return res.records.shape[0] * float(res.spec.arrays.ts) / 3600.0


def _arrows(label: str) -> str:
    return label.replace("->", " → ").replace(":", " → ")


def guided_ods(res) -> list[int]:
    """The OD pairs (indices) that have alternatives and received guidance during the run.

    ``res.guided`` says which were guided; when a result does not carry it, an OD counts
    as guided if its guidance variables are not all 1 (the do-nothing value).
    """
    spec = res.spec
    start = spec.control_slices()["guidance"].start
    out = []
    for d, routes in enumerate(spec.od_route_index):
        m = len(routes)
        if m < 2:
            continue
        if res.guided is not None:
            if bool(res.guided[d]):
                out.append(d)
        else:
            off = start + int(spec.arrays.d_goff[d])
            if not np.all(res.controls[:, off : off + m - 1] == 1.0):
                out.append(d)
    return out


def route_shares(res, d: int) -> np.ndarray:
    """[n_steps, m] route shares theta-hat recommended to OD ``d`` (stick breaking of its g)."""
    from mixflow.model.equations import stick_breaking

    spec = res.spec
    m = len(spec.od_route_index[d])
    off = spec.control_slices()["guidance"].start + int(spec.arrays.d_goff[d])
    return stick_breaking(res.controls[:, off : off + m - 1])


def cell_ticks(L: int, max_ticks: int = 12) -> list[int]:
    """Integer cell ticks within 1..L: every cell up to 20 cells, else a 1-2-5 step."""
    L = int(L)
    if L <= 20:
        return list(range(1, L + 1))
    step = next(s for k in range(12) for s in (m * 10**k for m in (1, 2, 5)) if L / s <= max_ticks)
    if step == 2:
        ticks = list(range(1, L + 1, 2))
    else:
        ticks = [1, *range(step, L + 1, step)]
    if L - ticks[-1] >= step / 2:
        ticks.append(L)
    return ticks


def _ramps(spec, ei: int) -> list[tuple[int, str, str]]:
    """(cell 1..L, "on" | "off", region) for every ramp of expressway direction ``ei``."""
    A = spec.arrays
    first = int(A.e_first[ei])
    out = [
        (int(A.o_cell[o]) - first + 1, "on", spec.region_names[int(A.o_region[o])])
        for o in range(len(spec.onramp_labels))
        if int(A.o_exp[o]) == ei
    ]
    out += [
        (int(A.f_cell[f]) - first + 1, "off", spec.region_names[int(A.f_region[f])])
        for f in range(len(spec.offramp_labels))
        if int(A.f_exp[f]) == ei
    ]
    return sorted(out)


MAX_IMAGE_STEPS = 2000


MAX_IMAGE_CELLS = 1000


def block_max(a: np.ndarray, max_rows: int, max_cols: int) -> np.ndarray:
    """``a`` (rows x columns) with blocks of adjacent rows and columns replaced by their maximum, so that it has at
    most ``max_rows`` x ``max_cols`` entries; ``a`` itself where it is that small already."""
    for axis, most in ((0, max_rows), (1, max_cols)):
        n = a.shape[axis]
        if n > most:
            starts = np.arange(0, n, -(-n // most))
            a = np.maximum.reduceat(a, starts, axis=axis)
    return a


def plot_density(res, axes=None):
    """Space-time density of every expressway direction as discrete cells (as Figs. 10(a), (d)).

    One uniform block per (time step, cell), unsmoothed (an image: steps and cells are
    uniform; beyond :data:`MAX_IMAGE_STEPS` steps or :data:`MAX_IMAGE_CELLS` cells, more than a figure's
    pixels can show, each block is the highest density of the steps and cells it stands for, so that a
    queue stays visible and the image stays small); cell 1 (the upstream end) at the bottom, so traffic
    travels up the cell axis;
    the ramps are marked at the right edge; the colour scale (:data:`DENSITY_CMAP`) runs
    from 0 to the jam density (veh/km), one colour bar for all panels where they share it.
    """
    from matplotlib.colors import Normalize

    plt = pyplot()
    spec = res.spec
    A = spec.arrays
    E = spec.expressway_names
    if axes is None:
        fig, axs = plt.subplots(1, len(E), figsize=(6.4 * len(E), 4.2), squeeze=False, layout="constrained")
        axes = list(axs[0])
        fig.suptitle(f"{spec.scenario.meta.name}: {res.policy}, expressway mainline densities")
    fig = axes[0].figure
    dens = res.group("density")
    t_end = dens.shape[0] * float(A.ts) / 3600.0
    kj = [float(A.e_kj1[ei]) * 1000.0 for ei in range(len(E))]
    shared = Normalize(0.0, kj[0]) if len(set(kj)) == 1 else None
    for ei, name in enumerate(E):
        ax = axes[ei]
        first, last = int(A.e_first[ei]), int(A.e_last[ei])
        L = last - first + 1
        cells = ax.imshow(  # a pcolormesh of uniform cells, drawn in a fraction of its time
            block_max(dens[:, first : last + 1], MAX_IMAGE_STEPS, MAX_IMAGE_CELLS).T,
            origin="lower",
            extent=(0.0, t_end, 0.5, L + 0.5),
            aspect="auto",
            interpolation="nearest",
            cmap=DENSITY_CMAP,
            norm=shared or Normalize(0.0, kj[ei]),
        )
        ax.set_gid(f"density:{name}")
        ax.set_ylim(0.5, L + 0.5)
        ax.set_yticks(cell_ticks(L))
        ax.set_title(f"{name}: mainline density")
        ax.set_xlabel("time (h)")
        ax.set_ylabel("cell  (direction of travel →)")
        _mark_ramps(ax, _ramps(spec, ei))
        if shared is None or ei == len(E) - 1:
            cb = fig.colorbar(cells, ax=ax if shared is None else axes, pad=0.02, aspect=20 if shared is None else 30)
            cb.set_label("density (veh/km)")
    return fig


def _mark_ramps(ax, ramps) -> None:
    """Ramps at the right edge of a density panel: a triangle pointing into the panel for an
    on-ramp (traffic enters), out of it for an off-ramp, and labels "on R" / "off R" beside it."""
    if not ramps:
        return
    import matplotlib.transforms as mtransforms

    edge = mtransforms.blended_transform_factory(ax.transAxes, ax.transData)
    by_cell: dict[int, list[tuple[str, str]]] = {}
    for cell, kind, region in ramps:
        by_cell.setdefault(cell, []).append((kind, region))
    for kind, marker, colour in (("on", "<", ON_RAMP_COLOUR), ("off", ">", OFF_RAMP_COLOUR)):
        cells = [c for c, k, _ in ramps if k == kind]
        if cells:
            ax.plot(
                np.ones(len(cells)),
                cells,
                transform=edge,
                marker=marker,
                ms=6,
                ls="none",
                color=colour,
                mec="white",
                mew=0.6,
                clip_on=False,
                zorder=5,
                label=f"{kind}-ramp",
                gid=f"{kind}-ramps",
            )
    beside = mtransforms.offset_copy(edge, fig=ax.figure, x=7, units="points")
    for c, here in sorted(by_cell.items()):
        kinds = {k for k, _ in here}
        colour = "black" if len(kinds) > 1 else ON_RAMP_COLOUR if "on" in kinds else OFF_RAMP_COLOUR
        text = " / ".join(f"{k} {r}" for k, r in here)
        ax.text(1.0, c, text, transform=beside, ha="left", va="center", fontsize=8, color=colour, gid="ramp-label")


def _overview_panels(res) -> list[dict]:
    """The overview's panels that have something to show, in order."""
    spec = res.spec
    sl = spec.control_slices()
    panels = [
        dict(
            key="accumulation",
            title="Accumulation",
            ylabel="accumulation (veh)",
            series=[(r, res.group("region_acc")[:, i]) for i, r in enumerate(spec.region_names)]
            + [(f"{e} mainline", res.group("exp_acc")[:, i]) for i, e in enumerate(spec.expressway_names)],
        ),
        dict(
            key="flow",
            title="Trip completion flow",
            ylabel="flow (veh/s)",
            series=[(f"{r}: M + F", res.completion_flow()[:, i]) for i, r in enumerate(spec.region_names)]
            + [(f"{e}: last-cell outflow", res.group("exp_out")[:, i]) for i, e in enumerate(spec.expressway_names)],
        ),
    ]
    q = res.group("queue")
    queues = [(o, q[:, j]) for j, o in enumerate(spec.origin_nodes) if q[:, j].max() > 1e-6]
    if queues:
        panels.append(dict(key="queue", title="Origin queues", ylabel="queue (veh)", series=queues))
    h = res.group("held")
    exits = list(spec.onramp_labels) + list(spec.boundary_labels)
    held = [(_arrows(lab), h[:, j]) for j, lab in enumerate(exits) if h[:, j].max() > 0.5]
    if held:
        panels.append(
            dict(
                key="held",
                title="Held back inside the regions at their exits (on-ramps, boundaries)",
                ylabel="vehicles (veh)",
                series=held,
            )
        )
    for kind, title, labels, sym in (
        ("perimeter", "Perimeter control rates", spec.boundary_labels, "u"),
        ("metering", "Ramp metering rates", spec.onramp_labels, "η"),
    ):
        cols = res.controls[:, sl[kind]]
        active = [(_arrows(lab), cols[:, j]) for j, lab in enumerate(labels) if not np.all(cols[:, j] == 1.0)]
        if active:
            note = "" if len(active) == len(labels) else f" (the others open: {sym} = 1 throughout)"
            panels.append(
                dict(key=kind, title=f"{title} {sym}{note}", ylabel=f"{sym} (–)", series=active, control=True)
            )
    shares = []
    for d in guided_ods(res):
        th = route_shares(res, d)
        shares += [(_arrows(spec.routes[y].label), th[:, j]) for j, y in enumerate(spec.od_route_index[d])]
    if shares:
        panels.append(
            dict(
                key="guidance",
                title="Route shares recommended by the guidance θ̂",
                ylabel="θ̂ (–)",
                series=shares,
                control=True,
            )
        )
    return panels


def _overview(res):
    plt = pyplot()
    spec = res.spec
    t = res.time_s / 3600.0
    panels = _overview_panels(res)
    fig, axs = plt.subplots(
        len(panels), 1, figsize=(10, 0.9 + 2.2 * len(panels)), sharex=True, squeeze=False, layout="constrained"
    )
    for ax, p in zip(axs[:, 0], panels, strict=True):
        ax.set_gid(f"overview:{p['key']}")
        control, title = bool(p.get("control")), p["title"]
        named, others = plot_series(ax, t, p["series"], step=control, by="span" if control else "peak")
        if others:  # a city's many regions, exits or route shares: name the largest, or those that move most
            title += f"; named: the {len(named)} {'that vary most' if control else 'largest'} of {len(p['series'])}"
        if control:
            ax.set_ylim(-0.05, 1.05)
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_ylabel(p["ylabel"])
        ax.grid(alpha=0.3)
        legend_outside(ax)
    axs[-1, 0].set_xlabel("time (h)")
    axs[-1, 0].set_xlim(0.0, horizon_h(res))
    guided = f"guidance compliance ε = {res.compliance:g}" if guided_ods(res) else "no guidance"
    fig.suptitle(
        f"{spec.scenario.meta.name}: {res.policy} (TTS {res.tts_veh_h:,.0f} veh h; "
        f"logit μ = {_mu_text(res)}; {guided}; {spec.scenario.behaviour.travel_time.replace('_', '-')} travel times)"
    )
    return fig


def _mfd(res, ax=None):
    """Each region's trajectory in the (accumulation, outflow) plane: M (trips ended + boundary) solid, G = M + F
    (all outflow) dashed, one colour per region; arrowheads point the way time runs, from a circle at the start
    to a square at the end. Past :data:`MAX_LEGEND` entries the regions of the largest peak accumulation are
    named, the others drawn grey."""
    from matplotlib.lines import Line2D

    plt = pyplot()
    spec = res.spec
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 4.2), layout="constrained")
    else:
        fig = ax.figure
    n = res.group("region_acc")
    M, G = res.group("region_M"), res.completion_flow()
    # a legend entry per named region, one for the others, three for the key: M, G, start and end
    named, others = split_series([(r, n[:, i]) for i, r in enumerate(spec.region_names)], MAX_LEGEND - 3)
    handles = []
    for i, (c, _) in zip(named, line_styles(len(named)), strict=True):
        handles += ax.plot(n[:, i], M[:, i], color=c, ls="-", label=spec.region_names[i])
        ax.plot(n[:, i], G[:, i], color=c, ls="--", label=f"_{spec.region_names[i]}: G")
        time_arrows(ax, n[:, i], M[:, i], c)
        time_arrows(ax, n[:, i], G[:, i], c)
    if others:
        xy = [(n[:, i], M[:, i]) for i in others] + [(n[:, i], G[:, i]) for i in others]
        k = len(others)
        handles.append(others_lines(ax, xy, linestyles=["-"] * k + ["--"] * k, label=f"others ({k})"))
    handles += [
        Line2D([], [], color="k", ls="-", label="M (trips ended + boundary)"),
        Line2D([], [], color="k", ls="--", label="G = M + F (all outflow)"),
    ]
    first_last = [(np.tile(n[j, named], 2), np.r_[M[j, named], G[j, named]]) for j in (0, -1)] if len(n) else []
    ends = mark_ends(ax, *(first_last or [([], [])] * 2))  # the named trajectories' first and last points
    ax.set_xlabel("accumulation (veh)")
    ax.set_ylabel("outflow (veh/s)")
    ax.set_title(f"{res.policy}: region outflow against accumulation (arrows: time)")
    ax.grid(alpha=0.3)
    legend_with_ends(ax, handles, [h.get_label() for h in handles], ends)
    return fig


def plot_run(res, kind: str = "overview", ax=None):
    """Draw a run: ``overview`` (time series and controls), ``density`` or ``mfd``."""
    if kind == "density":
        return plot_density(res)
    if kind == "mfd":
        return _mfd(res, ax)
    if kind != "overview":
        raise ValueError(f"unknown plot kind {kind!r} (overview, density, mfd)")
    return _overview(res)


def _mu_text(res) -> str:
    if res.spec.scenario.behaviour.mu_unit == "s":
        return f"{res.mu_per_min / 60.0:g} /s"
    return f"{res.mu_per_min:g} /min"


def plot_compare(results: dict, *, what: str = "total"):
    """Total completion flow and total accumulation of several runs (as Fig. 15)."""
    plt = pyplot()
    fig, axs = plt.subplots(1, 2, figsize=(12, 4), layout="constrained")
    styles = line_styles(len(results))
    for (name, res), (c, ls) in zip(results.items(), styles, strict=True):
        t = res.time_s / 3600.0
        flow = res.completion_flow().sum(1) + res.group("exp_out").sum(1)  # as Table II: M + F + last cells
        acc = res.group("region_acc").sum(1) + res.group("exp_acc").sum(1)
        axs[0].plot(t, flow, color=c, ls=ls, label=name)
        axs[1].plot(t, acc, color=c, ls=ls, label=name)
    for a in axs:
        a.set_xlim(0.0, max(horizon_h(r) for r in results.values()))
    axs[0].set_title("(a) total trip completion flow")
    axs[0].set_ylabel("flow (veh/s)")
    axs[1].set_title("(b) total accumulation")
    axs[1].set_ylabel("accumulation (veh)")
    for a in axs:
        a.set_xlabel("time (h)")
        a.grid(alpha=0.3)
    legend_outside(axs[1])
    return fig
