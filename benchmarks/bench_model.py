"""Cost of the prediction model: microseconds per particle-step.

Runs the paper's scenario over one MPC prediction window (60 steps of 10 s) for
P = 1, 40 and 1000 particles, with the compiled kernel (one thread and all threads)
and with the numpy reference, and prints the medians of several repeats and the
ratios measured in the same run.

    python benchmarks/bench_model.py [--repeats 7] [--steps 60] [--sizes 1,40,1000] [--json]

``--json`` prints the rows as one JSON list instead of the table (keys ``P``,
``numba_1_thread_us``, ``numba_threads_us``, ``numpy_us``; add ``--no-numpy`` to skip the
slow reference, whose key is then absent).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from mixflow import compile_spec, initial_state, load_scenario, simulate

ROOT = Path(__file__).resolve().parents[1]


def bench(fn, repeats: int) -> float:
    fn()  # warm (compile / caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--sizes", default="1,40,1000")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--no-numpy", action="store_true", help="skip the numpy reference")
    args = ap.parse_args()
    spec = compile_spec(load_scenario(args.scenario))
    rng = np.random.default_rng(0)
    rows = []
    if not args.json:
        print(
            f"scenario {args.scenario}: {len(spec.routes)} routes, {spec.n_controls} controls, "
            f"{args.steps} steps per rollout, median of {args.repeats}"
        )
        print(
            f"{'P':>6} {'numba 1 thread':>15} {'numba threads':>14} {'numpy':>10} "
            f"{'numpy/numba1':>13} {'numpy/threads':>14}"
        )
    for P in (int(s) for s in args.sizes.split(",")):
        st = initial_state(spec, P)
        ctrl = rng.uniform(0, 1, (P, -(-args.steps // spec.steps_per_control), spec.n_controls))
        ps = P * args.steps

        def run(st=st, ctrl=ctrl, **kw):
            return simulate(spec, st, controls=ctrl, n_steps=args.steps, record=False, **kw)

        t1 = bench(lambda: run(parallel=False), args.repeats) / ps * 1e6
        tp = bench(lambda: run(parallel=True), args.repeats) / ps * 1e6
        row = {"P": P, "numba_1_thread_us": round(t1, 4), "numba_threads_us": round(tp, 4)}
        if not args.no_numpy:
            reps = max(2, min(args.repeats, 3)) if P >= 1000 else args.repeats
            row["numpy_us"] = round(bench(lambda: run(engine="numpy"), reps) / ps * 1e6, 3)
        rows.append(row)
        if args.json:
            continue
        if args.no_numpy:
            print(f"{P:>6} {t1:>12.3f} us {tp:>11.3f} us")
        else:
            tn = row["numpy_us"]
            print(f"{P:>6} {t1:>12.3f} us {tp:>11.3f} us {tn:>7.2f} us {tn / t1:>12.1f}x {tn / tp:>13.1f}x")
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
