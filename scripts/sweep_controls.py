"""The perimeter and metering rates each run of a sweep applied, read from the sweep's own records.

    python scripts/sweep_controls.py out/sumo-robust-mfd [--scenario scenarios/paper.toml] [--policy cgc]

For every run of the sweep folder (its ``runs.csv``; with ``--policy``, that policy's only) prints one JSON
line: the run's settings and TTS, each gate's and meter's mean rate over the run and the share of the control
steps it spent below 0.9, from ``runs/FINGERPRINT/records.npz`` (the controls the run applied): nothing is run again.
``--scenario`` is the sweep's scenario (the plant's), which names the controls.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import warnings
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sweep", help="a folder `mixflow sweep` wrote")
    ap.add_argument("--scenario", default="scenarios/paper.toml", help="the sweep's scenario (default: the paper's)")
    ap.add_argument("--policy", default=None, help="only this policy's runs")
    args = ap.parse_args()
    from mixflow.model.spec import compile_spec

    folder = Path(args.sweep)
    try:
        rows = list(csv.DictReader(open(folder / "runs.csv")))
    except OSError as exc:
        print(f"sweep_controls: {folder / 'runs.csv'}: {exc.strerror}", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec = compile_spec(args.scenario)
    sl = spec.control_slices()
    labels = list(spec.boundary_labels) + list(spec.onramp_labels)
    fixed = ("policy", "seed", "plant", "host", "error", "fingerprint", "files_sha256", "checksum", "wall_s")
    for r in rows:
        if (args.policy and r["policy"] != args.policy) or r.get("error"):
            continue
        with np.load(folder / "runs" / r["fingerprint"] / "records.npz") as z:
            controls = z["controls"]
        rates = controls[:, sl["perimeter"].start : sl["metering"].stop]
        settings = {k: v for k, v in r.items() if ("." in k or ":" in k) and k not in fixed}
        out = {
            "policy": r["policy"],
            "seed": int(r["seed"]),
            **settings,
            "tts_veh_h": round(float(r["tts_veh_h"]), 2),
            "mean_rate": dict(zip(labels, np.round(rates.mean(0), 3).tolist(), strict=True)),
            "share_below_0.9": dict(zip(labels, np.round((rates < 0.9).mean(0), 3).tolist(), strict=True)),
        }
        print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except BrokenPipeError:  # e.g. `... | head`
        sys.stderr.close()
        sys.exit(0)
