"""A sweep's outputs: ``runs.csv`` (``runs.parquet``), a figure per swept key, the gain maps and tables of two
keys, and the table of every policy's TTS paired by seed against the first (:mod:`mixflow.experiments.sweep`)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from mixflow.experiments.sweep import SweepSpec

#: a grid key with this prefix changes only the plant's scenario, or only the controller's model
PLANT_ONLY, CONTROLLER_ONLY = "plant:", "controller:"

__all__ = [
    "PLANT_ONLY",
    "CONTROLLER_ONLY",
    "axis_label",
    "gain_tables",
    "key_figure",
    "paired_table",
    "write_outputs",
    "remove_outputs",
]

#: the files of a sweep's folder besides runs/ (sweep_*.png: one per key, and sweep_gains.png)
_TOP = ("runs.csv", "runs.parquet", "sweep_gains.md", "sweep_paired.md", "manifest.json")


def remove_outputs(out: Path) -> None:
    for name in _TOP:
        (out / name).unlink(missing_ok=True)
    for f in out.glob("sweep_*.png"):
        f.unlink()


def _write_table(out: Path, rows: list[dict]) -> list[str]:
    """``runs.csv`` (and ``runs.parquet`` where pyarrow is installed); the names written."""
    import importlib.util

    import pandas as pd

    from mixflow.io import atomic_path, write_text

    df = pd.DataFrame(rows)
    write_text(out / "runs.csv", df.to_csv(index=False))
    if importlib.util.find_spec("pyarrow") is None:
        return ["runs.csv"]
    with atomic_path(out / "runs.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    return ["runs.csv", "runs.parquet"]


def _figures(out: Path, spec: SweepSpec, rows: list[dict]) -> list[str]:
    """``sweep_KEY.png`` per key (:func:`key_figure`) and, for two keys and policies, the gain maps; the names
    written."""
    import pandas as pd

    from mixflow.plotting import save_figure

    df = pd.DataFrame(rows)
    if "tts_veh_h" not in df:  # every run failed: nothing to draw
        return []
    wrote = []
    for key, _ in spec.grid:
        fig = key_figure(spec, df, key)
        if fig is None:
            continue
        name = f"sweep_{key.replace('.', '_').replace(':', '_')}.png"
        save_figure(fig, out / name)
        wrote.append(name)
    if len(spec.grid) == 2 and len(spec.policies) >= 2:
        wrote += _gain_maps(out, spec, df[df["error"] == ""])
    if spec.seeds >= 2 and len(spec.policies) >= 2:
        from mixflow.io import write_text

        write_text(out / "sweep_paired.md", paired_table(spec, df[df["error"] == ""]))
        wrote.append("sweep_paired.md")
    return wrote


def paired_table(spec: SweepSpec, df) -> str:
    """Markdown: for every combination of the grid, each policy's TTS against the first policy's, paired by
    seed (mixflow.experiments.gains: the mean change and its 95% interval over the seeds both ran), and
    whether the interval excludes 0."""
    from mixflow.experiments.gains import paired_gain

    keys = [k for k, _ in spec.grid]
    base = spec.policies[0]
    lines = [
        f"TTS change against {base.upper()}, paired by seed over {spec.seeds} seeds: the mean and its 95% confidence "
        "interval (Student's t); resolved: the interval excludes 0\n",
        "| " + " | ".join([*keys, "policy", "seeds", "TTS (veh h), mean", f"vs {base.upper()}", "resolved"]) + " |",
        "|---" * (len(keys) + 5) + "|",
    ]
    groups = df.groupby(keys, sort=False) if keys else [((), df)]
    for values, g in groups:
        values = values if isinstance(values, tuple) else (values,)
        ref = {int(r.seed): float(r.tts_veh_h) for r in g[g["policy"] == base].itertuples()}
        for pol in spec.policies[1:]:
            got = {int(r.seed): float(r.tts_veh_h) for r in g[g["policy"] == pol].itertuples()}
            if not (set(ref) & set(got)):
                continue
            pg = paired_gain(ref, got)
            cells = [_fmt(v) for v in values] + [pol, str(pg.n), f"{pg.policy_mean:,.0f}", pg.text()]
            lines.append("| " + " | ".join([*cells, "yes" if pg.resolved else "no"]) + " |")
    return "\n".join(lines) + "\n"


#: the unit of a scenario key, by how its name ends (the scenario's keys carry their units)
_UNITS = (
    ("_veh_km", "veh/km"),
    ("_veh_h", "veh/h"),
    ("_veh_s", "veh/s"),
    ("_m_s", "m/s"),
    ("_kmh", "km/h"),
    ("_per_min", "1/min"),
    ("_per_s", "1/s"),
    ("_per_veh", "1/veh"),
    ("_veh", "veh"),
    ("_s", "s"),
    ("_m", "m"),
)
_DIMENSIONLESS = {
    "compliance": "share of drivers, 0–1",
    "xi": "–",
    "gamma": "–",
    "noise_cv": "coefficient of variation, –",
    "tolerance": "–",
    "u_min": "–",
}
_COUNTS = {"particles", "iterations", "patience", "cells", "grid", "arterial_lanes", "max_per_od", "seed"}


def axis_label(key: str) -> str:
    """The x-axis label of grid key ``key``, with its unit: ``regions.SR1.critical_accumulation_veh (veh)``,
    ``demand.scale (× the scenario's demand)``; ``plant:`` / ``controller:`` keys say whose."""
    whose = ""
    for prefix, what in ((PLANT_ONLY, "plant only"), (CONTROLLER_ONLY, "controller's model only")):
        if key.startswith(prefix):
            key, whose = key[len(prefix) :], f"; {what}"
    if key.endswith("*"):
        return f"{key} (× the scenario's value{whose})"
    if key == "demand.scale":
        return f"demand.scale (× the scenario's demand{whose})"
    last = key.rsplit(".", 1)[-1]
    unit = _DIMENSIONLESS.get(last) or ("count" if last in _COUNTS else None)
    if unit is None:
        unit = next((u for suffix, u in _UNITS if last.endswith(suffix)), None)
    if unit is None:
        return f"{key} ({whose[2:]})" if whose else key
    return f"{key} ({unit}{whose})"


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")
_READOUT_MAX = 8  # values of a key up to which the figure has a table of them


def key_figure(spec: SweepSpec, df, key: str):
    """TTS against the values of grid key ``key`` (a matplotlib figure; None where no run succeeded): one series
    per policy, a marker at each value swept (the mean over the seeds and the other keys' values, with their
    range as a bar where there is more than one run), joined by a thin dotted line only where there are three or
    more numeric values (two points joined would show an interpolation nobody measured); values that are not
    numbers are categories, side by side. Up to :data:`_READOUT_MAX` values a table under the plot reads out
    each mean (``failed`` where every run failed)."""
    import textwrap

    from matplotlib.ticker import StrMethodFormatter

    from mixflow.plotting import pyplot

    ok = df[df["error"] == ""] if "error" in df else df
    if key not in ok or ok["tts_veh_h"].notna().sum() == 0:
        return None
    values = list(dict(spec.grid)[key])
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    pos = {v: (float(v) if numeric else float(i)) for i, v in enumerate(values)}
    pols = list(dict.fromkeys([*spec.policies, *ok["policy"]]))
    readout = len(values) <= _READOUT_MAX
    plt = pyplot()
    fig = plt.figure(figsize=(6.4, 3.6 + (0.24 * (len(pols) + 1) if readout else 0.0)), layout="constrained")
    if readout:
        gs = fig.add_gridspec(2, 1, height_ratios=[3.4, 0.3 * (len(pols) + 1)])
        ax, tab = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
    else:
        ax, tab = fig.add_subplot(), None
    # the policies side by side at each value, so that neither their markers nor their bars hide each other
    xs = sorted(set(pos.values()))
    spacing = min(np.diff(xs)) if len(xs) > 1 else (abs(xs[0]) or 1.0)
    dodge = spacing * (min(0.25, 0.6 / len(pols)) if not numeric else min(0.06, 0.24 / len(pols)))
    table, ranged = [], False
    for i, pol in enumerate(pols):
        colour = f"C{i % 10}"
        g = ok[ok["policy"] == pol]
        stats = g.groupby(key, sort=False)["tts_veh_h"].agg(["mean", "min", "max", "count"])
        have = [v for v in values if v in stats.index]
        cells = [f"{stats.loc[v, 'mean']:,.0f}" if v in stats.index else "failed" for v in values]
        table.append(cells)
        label = pol.upper() if have else f"{pol.upper()} (every run failed)"
        if not have:
            ax.plot([], [], ls="none", marker=_MARKERS[i % len(_MARKERS)], color=colour, label=label)
            continue
        x = np.array([pos[v] for v in have]) + (i - (len(pols) - 1) / 2) * dodge
        mean = stats.loc[have, "mean"].to_numpy(float)
        lo, hi = stats.loc[have, "min"].to_numpy(float), stats.loc[have, "max"].to_numpy(float)
        joined = numeric and len(have) >= 3
        ax.plot(x, mean, ls=":" if joined else "none", lw=0.8, color=colour, marker=_MARKERS[i % len(_MARKERS)],
                ms=8, mec="white", mew=0.8, label=label, zorder=3)  # fmt: skip
        if (hi > lo).any():  # seeds or other keys' values that differ
            ranged = True
            ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="none", ecolor=colour, elinewidth=1.0, capsize=3)
    ax.set_xlabel(axis_label(key))
    ax.set_ylabel("TTS (veh h)")
    ax.ticklabel_format(axis="y", style="plain", useOffset=False)
    measured = [v for v in values if v in set(ok[key])]  # a value whose runs all failed is in the table only
    if not numeric or len(measured) <= 12:
        ax.set_xticks([pos[v] for v in measured], [_fmt(v) for v in measured])
    ax.margins(x=0.18 if len(values) <= 3 else 0.06, y=0.15)
    if not numeric:
        ax.set_xlim(-0.5, len(values) - 0.5)
    elif len(values) == 1:
        half = 0.5 * abs(pos[values[0]]) or 0.5
        ax.set_xlim(pos[values[0]] - half, pos[values[0]] + half)
    ax.grid(axis="y", lw=0.4, alpha=0.5)
    span = float(ok["tts_veh_h"].max() - ok["tts_veh_h"].min())
    if span >= 10.0:  # thousands separated; a smaller span keeps the plain labels' decimals
        ax.yaxis.set_major_formatter(StrMethodFormatter("{x:,.0f}"))
    others = [k for k, _ in spec.grid if k != key]
    what = ([f"{spec.seeds} seeds"] if spec.seeds > 1 else []) + [f"every {k}" for k in others]
    title = f"TTS against {key}: " + (f"mean over {' and '.join(what)}" if what else "one run per value")
    title += "; bars: their range" if ranged else ""
    title += "; failed runs left out" if len(ok) < len(df) else ""
    ax.set_title(textwrap.fill(title, 100), fontsize=8.5, loc="left")
    ax.legend(fontsize=8, title="policy", title_fontsize=8)
    if tab is not None:
        tab.axis("off")
        t = tab.table(
            cellText=table,
            rowLabels=[p.upper() for p in pols],
            colLabels=[_fmt(v) for v in values],
            loc="center",
            cellLoc="center",
        )
        t.auto_set_font_size(False)
        t.set_fontsize(8)
        for i in range(len(pols)):
            t[i + 1, -1].get_text().set_color(f"C{i % 10}")
        tab.set_title(f"TTS (veh h) at each value of {key}", fontsize=8, loc="left")
    return fig


def gain_tables(spec: SweepSpec, df) -> list[tuple[str, str, object]]:
    """For a two-key grid: (policy, baseline, table) per comparison -- each policy after the first against the
    first, and the last against the second where there are three or more (CGC against NCGC in
    ``--policy ngnc,ncgc,cgc``). A table is the mean TTS change in percent over the seeds, the first key
    down, the second across (NaN where a run failed)."""
    import pandas as pd

    (k1, v1), (k2, v2) = spec.grid
    pols = list(spec.policies)
    pairs = [(p, pols[0]) for p in pols[1:]]
    if len(pols) >= 3:
        pairs.append((pols[-1], pols[1]))
    mean = df.groupby(["policy", k1, k2])["tts_veh_h"].mean() if len(df) else pd.Series(dtype=float)
    out = []
    for pol, base in pairs:
        t = pd.DataFrame(index=pd.Index(v1, name=k1), columns=pd.Index(v2, name=k2), dtype=float)
        for a in v1:
            for b in v2:
                try:
                    t.loc[a, b] = 100.0 * (mean[(pol, a, b)] / mean[(base, a, b)] - 1.0)
                except KeyError:
                    pass
        out.append((pol, base, t))
    return out


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, int | float) and not isinstance(x, bool) else str(x)


def _gain_maps(out: Path, spec: SweepSpec, df) -> list[str]:
    """``sweep_gains.png`` (a heat map per comparison of :func:`gain_tables`) and ``sweep_gains.md``."""

    from mixflow.io import write_text
    from mixflow.plotting import pyplot, save_figure

    tables = gain_tables(spec, df)
    (k1, _), (k2, _) = spec.grid
    md = [f"TTS change (%), mean over {spec.seeds} seed(s): {k1} down, {k2} across\n"]
    plt = pyplot()
    fig, axes = plt.subplots(1, len(tables), figsize=(5.0 * len(tables), 3.6), squeeze=False, layout="constrained")
    for ax, (pol, base, t) in zip(axes[0], tables, strict=True):
        vals = t.to_numpy(float)
        lim = np.nanmax(np.abs(vals)) if np.isfinite(vals).any() else 1.0
        im = ax.imshow(vals, cmap="RdBu_r", vmin=-lim, vmax=lim, origin="lower", aspect="auto")
        ax.set_xticks(range(t.shape[1]), [_fmt(x) for x in t.columns])
        ax.set_yticks(range(t.shape[0]), [_fmt(x) for x in t.index])
        for i in range(t.shape[0]):
            for j in range(t.shape[1]):
                if np.isfinite(vals[i, j]):
                    ax.text(j, i, f"{vals[i, j]:+.1f}", ha="center", va="center", fontsize=7)
        ax.set(xlabel=k2, ylabel=k1, title=f"{pol.upper()} vs {base.upper()}: TTS change (%)")
        fig.colorbar(im, ax=ax, shrink=0.8)
        md.append(f"\n**{pol.upper()} vs {base.upper()}**\n")
        md.append("| " + k1 + " \\ " + k2 + " | " + " | ".join(_fmt(x) for x in t.columns) + " |")
        md.append("|---" * (t.shape[1] + 1) + "|")
        for a, row in zip(t.index, vals, strict=True):
            cells = " | ".join(f"{x:+.1f}" if np.isfinite(x) else "–" for x in row)
            md.append(f"| {_fmt(a)} | {cells} |")
    save_figure(fig, out / "sweep_gains.png")
    write_text(out / "sweep_gains.md", "\n".join(md) + "\n")
    return ["sweep_gains.md", "sweep_gains.png"]


def write_outputs(out: Path, spec: SweepSpec, rows: list[dict]) -> list[str]:
    """The table and the figures of the sweep's ``rows``; the names written."""
    return _write_table(out, rows) + _figures(out, spec, rows)
