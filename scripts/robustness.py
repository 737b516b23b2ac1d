"""The robustness table and figure of the README from one-key sweeps of ngnc, ncgc and cgc over seeds.

    python scripts/robustness.py out/robust3-demand out/robust3-compliance out/robust3-mfd out/robust3-noise \
        --figure docs/img/robustness.png

Each folder is a finished `mixflow sweep ... --policy ngnc,ncgc,cgc --seeds N --grid KEY=V1,V2,...`; every
value of its key is a row: NGNC's TTS (the mean over the seeds), and NCGC's and CGC's TTS gain over NGNC, the
mean over the seeds and their range (each seed's gain against the NGNC run of its seed: on the model plant
NGNC has no seed, on SUMO the seed is also SUMO's). Prints the Markdown table; writes the figure
(bars: the mean gain, whiskers: the seeds' range) where asked. With ``--intervals`` each gain is instead the
paired change, the mean difference over the seeds against NGNC's mean, with its 95% confidence interval
(Student's t; mixflow.experiments.gains), * where it excludes 0, and the figure's whiskers are that interval.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pandas as pd

from mixflow.experiments.gains import paired_gain


def rows_of(folder: Path) -> list[dict]:
    df = pd.read_csv(folder / "runs.csv", dtype={"error": str}, keep_default_na=False)
    if (df["error"] != "").any():
        bad = df[df["error"] != ""].iloc[0]
        sys.exit(f"{folder}/runs.csv: a run failed: {bad['error']}")
    keys = [c for c in df.columns if ":" in c or c.startswith(("control.", "behaviour.", "demand.", "regions."))]
    if len(keys) != 1:
        sys.exit(f"{folder}/runs.csv: expected one swept key, found {keys}")
    key = keys[0]
    out = []
    for value, g in df.groupby(key, sort=False):
        # each seed's gain against the NGNC run of the same seed: on the model plant NGNC has no seed (all
        # equal), on SUMO the seed is SUMO's too
        ngnc = g[g.policy == "ngnc"].set_index("seed")["tts_veh_h"].sort_index()
        row = {"key": key, "value": value, "ngnc": float(ngnc.mean()), "seeds": int(g["seed"].nunique())}
        for pol in ("ncgc", "cgc"):
            t = g[g.policy == pol].set_index("seed")["tts_veh_h"].sort_index()
            if list(t.index) != list(ngnc.index):
                sys.exit(f"{folder}: {pol} and ngnc ran different seeds at {key} = {value}")
            gain = 100.0 * (t.to_numpy(float) / ngnc.to_numpy(float) - 1.0)
            row[pol] = float(t.mean())
            row[f"{pol}_gain"] = float(gain.mean())
            row[f"{pol}_lo"], row[f"{pol}_hi"] = float(gain.min()), float(gain.max())
            row[f"{pol}_paired"] = paired_gain(ngnc.to_dict(), t.to_dict())
        out.append(row)
    return out


def table(rows: list[dict], intervals: bool = False) -> str:
    what = "vs NGNC, paired (95% CI)" if intervals else "gain, mean (seeds' range)"
    lines = [f"| perturbation | NGNC (veh h) | NCGC {what} | CGC {what} |", "|---|---|---|---|"]
    for r in rows:
        cells = [f"`{r['key']} = {r['value']:g}`", f"{r['ngnc']:,.0f}"]
        for pol in ("ncgc", "cgc"):
            if intervals:
                pg = r[pol + "_paired"]
                cells.append(pg.text() + (" *" if pg.resolved else ""))
                continue
            cells.append(f"{r[pol + '_gain']:+.1f}% ({r[pol + '_lo']:+.1f} … {r[pol + '_hi']:+.1f})")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def figure(rows: list[dict], path: Path, title: str | None = None, intervals: bool = False) -> None:
    import numpy as np

    from mixflow.plotting import pyplot, save_figure

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(10.5, 3.6))
    x = np.arange(len(rows))
    for i, pol in enumerate(("ncgc", "cgc")):
        if intervals:
            m = np.array([r[pol + "_paired"].pct for r in rows])
            lo = m - np.array([r[pol + "_paired"].pct_low for r in rows])
            hi = np.array([r[pol + "_paired"].pct_high for r in rows]) - m
        else:
            m = np.array([r[pol + "_gain"] for r in rows])
            lo = m - np.array([r[pol + "_lo"] for r in rows])
            hi = np.array([r[pol + "_hi"] for r in rows]) - m
        ax.bar(x + (i - 0.5) * 0.38, m, 0.38, yerr=[lo, hi], capsize=3, label=pol.upper())
    ax.axhline(0, color="k", lw=0.6)
    short = {
        "plant:regions.*.critical_accumulation_veh": "plant n_cr",
        "control.mpc.measurement.noise_cv": "meas. noise",
        "plant:demand.scale": "plant demand",
        "controller:behaviour.compliance": "assumed ε",
        "controller:regions.*.critical_accumulation_veh*": "model n_cr ×",
    }
    ax.set_xticks(x, [f"{short.get(r['key'], r['key'])}\n= {r['value']:g}" for r in rows], fontsize=7)
    ax.set_ylabel("TTS change vs NGNC (%)")
    seeds = f"bars: mean of {rows[0]['seeds']} seeds, whiskers: " + ("95% CI, paired" if intervals else "range")
    ax.set_title(f"{title} ({seeds})" if title else f"Gain over NGNC under each perturbation ({seeds})", fontsize=9)
    ax.legend(fontsize=8)
    save_figure(fig, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--figure", type=Path, default=None)
    ap.add_argument("--title", default=None, help="the figure's title (default: the seeds' count)")
    ap.add_argument("--intervals", action="store_true", help="paired changes with their 95%% confidence intervals")
    args = ap.parse_args()
    rows = [r for f in args.folders for r in rows_of(f)]
    print(table(rows, args.intervals))
    if args.figure is not None:
        figure(rows, args.figure, args.title, args.intervals)


if __name__ == "__main__":
    main()
