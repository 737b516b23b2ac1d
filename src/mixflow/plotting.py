"""The figures' common ground (matplotlib, headless): styles, legends, series, saving. The figures of a run:
:mod:`mixflow.run_figures`; of the studies: their ``*_plots`` and outputs modules. Plotting reads results;
it never changes them.

Conventions shared by every figure here and in ``casestudy_plots``: lines in one panel
never share a colour and a line style (:func:`line_styles`), legends sit outside the
data area (:func:`legend_outside`, :func:`legend_below`) and name at most
:data:`MAX_LEGEND` entries (:func:`plot_series`: the largest series, the rest grey as
"others (N)"), panels without data are left out, expressway densities are drawn as
discrete space-time cells (:func:`plot_density`), and trajectories in a plane show the
direction of time (:func:`time_arrows`, :func:`mark_ends`).

Figures are laid out by matplotlib's constrained layout, which makes room for the
legends outside the axes; :func:`save_figure` then writes them as laid out, in one
rendering (``bbox_inches="tight"`` would render them twice).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "pyplot",
    "save_figure",
    "line_styles",
    "legend_outside",
    "legend_below",
    "MAX_LEGEND",
    "split_series",
    "plot_series",
    "others_lines",
    "time_arrows",
    "mark_ends",
    "legend_with_ends",
    "DENSITY_CMAP",
    "ON_RAMP_COLOUR",
    "OFF_RAMP_COLOUR",
]

LINESTYLES = ("-", "--", ":", "-.")
ON_RAMP_COLOUR = "#1b7837"  # green: traffic enters the mainline
OFF_RAMP_COLOUR = "#762a83"  # purple: traffic leaves it
OTHERS_COLOUR = "0.7"  # the series a legend does not name
# Densities: viridis is perceptually uniform (equal steps in density look like equal steps in colour, and its
# lightness rises monotonically, so it reads in greyscale too) and stays distinct under the common colour-vision
# deficiencies; turbo, jet and rainbow have neither property and invent bands where the density is smooth.
DENSITY_CMAP = "viridis"


def pyplot():
    """matplotlib.pyplot, on the headless Agg backend unless an inline one is in use."""
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path) -> None:
    """Write a figure atomically (temp file, then rename) and close it.

    A figure with constrained layout is written as laid out (it already holds its legends and titles); others
    are cropped to what they draw (``bbox_inches="tight"``, which renders the figure twice).
    """
    from matplotlib.layout_engine import ConstrainedLayoutEngine

    from mixflow.io import atomic_path

    tight = None if isinstance(fig.get_layout_engine(), ConstrainedLayoutEngine) else "tight"
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, bbox_inches=tight, format=str(path).rsplit(".", 1)[-1])
    pyplot().close(fig)


# ------------------------------------------------------------------------------ styling


def line_styles(n: int) -> list[tuple[tuple, object]]:
    """``n`` distinct (colour, line style) pairs: the ten qualitative tab10 colours with a
    solid line, then again dashed, dotted, dash-dotted, then dash patterns of growing gaps."""
    import matplotlib

    cols = matplotlib.colormaps["tab10"].colors
    out = []
    for i in range(n):
        k = i // len(cols)
        style = LINESTYLES[k] if k < len(LINESTYLES) else (0, (6, 1 + k))
        out.append((cols[i % len(cols)], style))
    return out


def legend_outside(ax, handles=None, labels=None, **kw):
    """A legend to the right of ``ax``, off its data area (None when there is nothing to name)."""
    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return None
    opts = dict(loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0, fontsize=8, frameon=False)
    opts.update(kw)
    return ax.legend(handles, labels, **opts)


def legend_below(ax, handles=None, labels=None, *, below_pt: float = 30.0, **kw):
    """A legend centred under ``ax``, ``below_pt`` points under its bottom edge (clear of the
    tick labels and the axis label)."""
    import matplotlib.transforms as mtransforms

    if handles is None:
        handles, labels = ax.get_legend_handles_labels()
    if not handles:
        return None
    tr = mtransforms.offset_copy(ax.transAxes, fig=ax.figure, y=-below_pt, units="points")
    opts = dict(
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        bbox_transform=tr,
        borderaxespad=0.0,
        fontsize=8,
        frameon=False,
        ncol=len(handles),
    )
    opts.update(kw)
    return ax.legend(handles, labels, **opts)


#: the most entries one legend names; a panel of more series names the largest, the rest drawn grey as one entry
MAX_LEGEND = 8


def split_series(series: list, n: int = MAX_LEGEND, by: str = "peak") -> tuple[list[int], list[int]]:
    """(named, others): indices into ``series`` ((label, values) pairs), each in order. All are named when there
    are at most ``n``; else the ``n - 1`` largest, leaving the ``n``-th legend entry to the others: largest by
    ``by="peak"`` (the largest absolute value: accumulations, flows, queues) or ``"span"`` (the widest range:
    control rates and route shares, which all lie in [0, 1])."""
    if len(series) <= n:
        return list(range(len(series))), []

    def score(y) -> float:
        y = np.asarray(y, float)
        y = y[np.isfinite(y)]
        return 0.0 if not y.size else float(np.ptp(y) if by == "span" else np.abs(y).max())

    keep = set(np.argsort([-score(y) for _, y in series], kind="stable")[: n - 1].tolist())
    return sorted(keep), [i for i in range(len(series)) if i not in keep]


def others_lines(ax, xy: list, *, step: bool = False, linestyles="-", label: str | None = None):
    """The (x, y) lines a legend does not name, thin and grey under the named ones, as one artist (one legend
    entry ``label``); ``step`` draws them as steps held from each x to the next (``where="post"``)."""
    from matplotlib.collections import LineCollection

    segs = []
    for x, y in xy:
        x, y = np.asarray(x, float), np.asarray(y, float)
        if step and len(x):
            x, y = np.repeat(x, 2)[1:], np.repeat(y, 2)[:-1]
        segs.append(np.column_stack([x, y]))
    lc = LineCollection(segs, colors=OTHERS_COLOUR, linewidths=0.8, linestyles=linestyles, zorder=1.5, label=label)
    ax.add_collection(lc)
    return lc


def plot_series(ax, x, series: list, *, step: bool = False, by: str = "peak", split=None, lw: float = 1.4):
    """Draw ``series`` ((label, y) pairs) against ``x``: those :func:`split_series` names (or ``split``, a
    (named, others) pair of index lists) as lines of distinct styles, the others grey, labelled "others (N)".
    Returns the split."""
    named, others = split_series(series, by=by) if split is None else split
    for i, (c, ls) in zip(named, line_styles(len(named)), strict=True):
        label, y = series[i]
        if step:
            ax.step(x, y, where="post", color=c, ls=ls, lw=lw, label=label)
        else:
            ax.plot(x, y, color=c, ls=ls, lw=lw, label=label)
    if others:
        others_lines(ax, [(x, series[i][1]) for i in others], step=step, label=f"others ({len(others)})")
    return named, others


def time_arrows(ax, x, y, colour, at=(0.2, 0.4, 0.6, 0.8)) -> None:
    """Arrowheads on the trajectory (x(t), y(t)) at the fractions ``at`` of its time, pointing the way time runs:
    each from the last earlier point at least 1% of the trajectory's extent away (none where it stands still)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    sx, sy = (float(np.ptp(v[np.isfinite(v)])) if np.isfinite(v).any() else 0.0 for v in (x, y))
    sx, sy = sx or 1.0, sy or 1.0
    for f in at:
        j = int(round(f * (len(x) - 1)))
        far = np.flatnonzero(np.hypot((x[:j] - x[j]) / sx, (y[:j] - y[j]) / sy) > 0.01)
        if far.size:
            i = int(far[-1])
            ax.annotate(
                "",
                xy=(x[j], y[j]),
                xytext=(x[i], y[i]),
                arrowprops=dict(arrowstyle="-|>", color=colour, lw=0, mutation_scale=15, shrinkA=0, shrinkB=0),
            )


def mark_ends(ax, starts, ends) -> tuple:
    """Black circles at the trajectories' starts, black squares at their ends (each an (x, y) pair of sequences);
    returns the two markers, one legend handle for both (:func:`legend_with_ends`)."""
    start = ax.scatter(*starts, s=22, marker="o", color="k", zorder=4, label="start of the run", gid="start")
    end = ax.scatter(*ends, s=22, marker="s", color="k", zorder=4, label="end of the run", gid="end")
    return start, end


def legend_with_ends(ax, handles: list, labels: list, ends: tuple, **kw):
    """:func:`legend_outside` naming ``handles`` and, last, the markers of :func:`mark_ends` side by side."""
    from matplotlib.legend_handler import HandlerTuple

    return legend_outside(
        ax, [*handles, ends], [*labels, "start, end of the run"], handler_map={tuple: HandlerTuple(ndivide=None)}, **kw
    )


# ------------------------------------------------------------------------------ data


# ------------------------------------------------------------------------------ density


#: the most time steps and cells a space-time image holds (a figure has fewer pixels than that)


# ------------------------------------------------------------------------------ overview
