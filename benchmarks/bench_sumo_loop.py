"""What a 3 h closed loop on SUMO costs: ``mixflow run SCENARIO --plant sumo --policy P`` as a whole command.

Each repeat runs the command in a fresh process (the model's kernels already compiled: run any command once
first) and prints the medians of the whole wall time and of the parts ``summary.json`` reports (the
simulation is SUMO's steps and the controller's decisions together), and SUMO's own share (``sumo_wall_s``).
The aims: a 3 h CGC loop within 10 min in meso and 30 min in micro, on two cores.

    python benchmarks/bench_sumo_loop.py [--policy cgc] [--mode meso|micro] [--demand-scale 0.4] [--repeats 1]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")]))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--policy", default="cgc")
    ap.add_argument("--mode", choices=("meso", "micro"), default="meso")
    ap.add_argument("--demand-scale", type=float, default=0.4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--controller-model", default=str(ROOT / "scenarios" / "paper-sumo-meso.toml"), metavar="SCENARIO")
    args = ap.parse_args()
    rows = []
    for _ in range(args.repeats):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "run"
            cmd = [sys.executable, "-m", "mixflow.cli", "run", args.scenario, "--plant", "sumo", "--policy",
                   args.policy, "--sumo-mode", args.mode, "--demand-scale", f"{args.demand_scale:g}", "--seed",
                   str(args.seed), "--out", str(out), "--no-plots", "--no-progress"]  # fmt: skip
            if args.policy not in ("ngnc", "fixed"):
                cmd += ["--controller-model", args.controller_model]
            t0 = time.perf_counter()
            r = subprocess.run(cmd, env=ENV, capture_output=True, text=True)
            wall = time.perf_counter() - t0
            if r.returncode:
                sys.exit(f"bench_sumo_loop: the run failed:\n{r.stderr[-2000:]}")
            s = json.loads((out / "summary.json").read_text())
            rows.append({"wall_s": wall, **s["timing"], "sumo_wall_s": s["sumo"]["sumo_wall_s"],
                         "tts_veh_h": s["tts_veh_h"]})  # fmt: skip
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print(
        f"mixflow run {Path(args.scenario).name} --plant sumo --policy {args.policy} --sumo-mode {args.mode} "
        f"--demand-scale {args.demand_scale:g} --seed {args.seed}, median of {args.repeats}:"
    )
    print(
        f"  whole {med['wall_s']:.1f} s = start {med['start_s']:.1f} + scenario and SUMO's start "
        f"{med['scenario_s']:.1f} + compiled model {med['compile_s']:.1f} + loop {med['simulation_s']:.1f} "
        f"(SUMO's session, from its start: {med['sumo_wall_s']:.1f}) + writing {med['writing_s']:.1f} s; "
        f"TTS {med['tts_veh_h']:,.0f} veh h"
    )


if __name__ == "__main__":
    main()
