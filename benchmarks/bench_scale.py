"""How mixflow's cost grows with the network: generated rows and grids of k regions (`mixflow generate`).

For each layout: the routes and controls of the compiled scenario, the model's microseconds per
particle-step (P = 40 candidate sequences, one thread, 60 steps, median of --repeats), by route (what
plants run) and compact (vehicles by remaining path, what the MPC predicts with: mixflow.model.compact;
the two timed in turn), the wall time and peak memory of a whole `mixflow run --policy ngnc` command
(3 h, plots and files included; a fresh process each), and CGC's seconds per decision over the first
--decisions decisions (the scenario's MPC settings, one thread), with per-OD guidance and with regional
guidance (`[control.mpc] guidance = "regional"`, control/guidance.py).

    python benchmarks/bench_scale.py [--sizes row:2,row:4,grid:4,row:6,grid:9,row:9,grid:16,row:16,grid:25,grid:36]
                                     [--repeats 5] [--decisions 2] [--cgc-max-controls 400] [--json]

CGC is skipped (printed as -) for a scenario with more than --cgc-max-controls control variables.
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
import warnings
from pathlib import Path

import numpy as np

# the child's own peak: Linux's VmHWM, of this process image; ru_maxrss would keep the high-water mark of the
# image before exec, a fork of this (larger) benchmark process
CHILD = r"""
import resource, sys, time
t0 = time.perf_counter()
from mixflow.cli import main
rc = main(sys.argv[1:])
wall = time.perf_counter() - t0
try:
    with open("/proc/self/status") as f:
        peak = next(int(x.split()[1]) for x in f if x.startswith("VmHWM:"))
except (OSError, StopIteration):
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print("BENCH", rc, wall, peak)
"""


def _ngnc_command(path: Path, out: Path) -> tuple[float, float]:
    """(wall s, peak resident MiB) of `mixflow run PATH --policy ngnc` in a fresh interpreter."""
    r = subprocess.run(
        [sys.executable, "-c", CHILD, "run", str(path), "--policy", "ngnc", "--no-progress", "--out", str(out)],
        capture_output=True,
        text=True,
        check=False,
    )
    line = [x for x in r.stdout.splitlines() if x.startswith("BENCH")]
    if r.returncode != 0 or not line or line[0].split()[1] != "0":
        raise SystemExit(f"bench_scale: mixflow run {path} failed: {r.stderr.strip().splitlines()[-1:]}")
    _, _, wall, rss_kib = line[0].split()
    return float(wall), float(rss_kib) / 1024.0


def _per_particle_step(spec, repeats: int, P: int = 40, steps: int = 60) -> tuple[float, float]:
    """(by route, compact) microseconds per particle-step, medians of ``repeats`` calls taken in turn."""
    from mixflow import initial_state, simulate

    rng = np.random.default_rng(0)
    st = initial_state(spec, P)
    ctrl = rng.uniform(0, 1, (P, -(-steps // spec.steps_per_control), spec.n_controls))

    def run(compact):
        simulate(spec, st, controls=ctrl, n_steps=steps, record=False, parallel=False, compact=compact)

    run(False), run(True)
    times = ([], [])
    for _ in range(repeats):
        for compact in (False, True):
            t0 = time.perf_counter()
            run(compact)
            times[compact].append(time.perf_counter() - t0)
    return tuple(statistics.median(t) / (P * steps) * 1e6 for t in times)


def _cgc_per_decision(data: dict, decisions: int, guidance: str = "od") -> float:
    from mixflow.control.factory import make_policy
    from mixflow.loop import run_policy
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import parse_scenario

    d = json.loads(json.dumps(data))
    d["simulation"]["horizon_s"] = decisions * d["simulation"]["control_step_s"]
    d.setdefault("control", {}).setdefault("mpc", {})["guidance"] = guidance
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec = compile_spec(parse_scenario(d))
    pol = make_policy(spec, "cgc")
    pol.parallel = False
    res = run_policy(spec, pol, progress=False)
    return float(res.summary()["mpc"]["mean_solve_s"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="row:2,row:4,grid:4,row:6,grid:9,row:9,grid:16,row:16,grid:25,grid:36")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--decisions", type=int, default=2)
    ap.add_argument("--cgc-max-controls", type=int, default=400)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("NUMBA_NUM_THREADS", "1")
    import tomli_w

    from mixflow.generate import generate
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import parse_scenario

    rows = []
    if not args.json:
        print(f"{'layout':>8} {'routes':>7} {'controls':>9} {'us/particle-step':>17} {'compact':>8} "
              f"{'NGNC wall s':>12} {'peak MiB':>9} {'CGC s/decision':>15} {'regional':>9}")  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        for item in args.sizes.split(","):
            layout, k = item.split(":")
            data = generate(layout, int(k), seed=0)
            path = Path(tmp) / f"{layout}{k}.toml"
            path.write_bytes(tomli_w.dumps(data).encode())
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                spec = compile_spec(parse_scenario(json.loads(json.dumps(data))))
            us, us_compact = _per_particle_step(spec, args.repeats)
            wall, mib = _ngnc_command(path, Path(tmp) / f"out-{layout}{k}")
            small = spec.n_controls <= args.cgc_max_controls
            cgc = _cgc_per_decision(data, args.decisions) if small else None
            cgc_r = _cgc_per_decision(data, args.decisions, "regional") if small else None
            row = {
                "layout": f"{layout} {k}",
                "routes": len(spec.routes),
                "controls": spec.n_controls,
                "us_per_particle_step": round(us, 3),
                "compact_us_per_particle_step": round(us_compact, 3),
                "ngnc_wall_s": round(wall, 2),
                "ngnc_peak_mib": round(mib, 0),
                "cgc_s_per_decision": None if cgc is None else round(cgc, 3),
                "cgc_regional_s_per_decision": None if cgc_r is None else round(cgc_r, 3),
            }
            rows.append(row)
            if not args.json:
                c = "-" if cgc is None else f"{cgc:.2f}"
                cr = "-" if cgc_r is None else f"{cgc_r:.2f}"
                print(f"{row['layout']:>8} {row['routes']:>7} {row['controls']:>9} {us:>17.2f} {us_compact:>8.2f} "
                      f"{wall:>12.2f} {mib:>9.0f} {c:>15} {cr:>9}", flush=True)  # fmt: skip
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
