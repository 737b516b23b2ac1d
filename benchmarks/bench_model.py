"""Cost of the prediction model: microseconds per particle-step.

Runs the paper's scenario over one MPC prediction window (60 steps of 10 s) for
P = 1, 40 and 1000 particles, with the compiled kernel (one thread and all threads),
the same kernel on the compact model the MPC predicts with (vehicles by remaining path,
``mixflow.model.compact``; the state's conversion included) and the numpy reference, and
prints the medians of several repeats, taken in turn, and the ratios measured in the same run.

    python benchmarks/bench_model.py [--repeats 7] [--steps 60] [--sizes 1,40,1000] [--json]

``--json`` prints the rows as one JSON list instead of the table (keys ``P``,
``numba_1_thread_us``, ``numba_threads_us``, ``compact_1_thread_us``, ``compact_threads_us``,
``numpy_us``; add ``--no-numpy`` to skip the slow reference, whose key is then absent).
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
    return bench_each([fn], repeats)[0]


def bench_each(fns, repeats: int) -> list[float]:
    """The median time of each of ``fns``, called in turn ``repeats`` times (so load hits them alike)."""
    for fn in fns:
        fn()  # warm (compile / caches)
    times = [[] for _ in fns]
    for _ in range(repeats):
        for fn, t in zip(fns, times, strict=True):
            t0 = time.perf_counter()
            fn()
            t.append(time.perf_counter() - t0)
    return [statistics.median(t) for t in times]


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
            f"{'P':>6} {'numba 1 thread':>15} {'numba threads':>14} {'compact 1 thread':>17} "
            f"{'compact threads':>16} {'numpy':>10} {'numpy/numba1':>13} {'compact/numba1':>15}"
        )
    for P in (int(s) for s in args.sizes.split(",")):
        st = initial_state(spec, P)
        ctrl = rng.uniform(0, 1, (P, -(-args.steps // spec.steps_per_control), spec.n_controls))
        ps = P * args.steps

        def run(st=st, ctrl=ctrl, **kw):
            return simulate(spec, st, controls=ctrl, n_steps=args.steps, record=False, **kw)

        t1, tp, c1, cp = (
            t / ps * 1e6
            for t in bench_each(
                [
                    lambda: run(parallel=False),
                    lambda: run(parallel=True),
                    lambda: run(parallel=False, compact=True),
                    lambda: run(parallel=True, compact=True),
                ],
                args.repeats,
            )
        )
        row = {
            "P": P,
            "numba_1_thread_us": round(t1, 4),
            "numba_threads_us": round(tp, 4),
            "compact_1_thread_us": round(c1, 4),
            "compact_threads_us": round(cp, 4),
        }
        if not args.no_numpy:
            reps = max(2, min(args.repeats, 3)) if P >= 1000 else args.repeats
            row["numpy_us"] = round(bench(lambda: run(engine="numpy"), reps) / ps * 1e6, 3)
        rows.append(row)
        if args.json:
            continue
        tn = (
            f"{row['numpy_us']:>7.2f} us {row['numpy_us'] / t1:>12.1f}x"
            if not args.no_numpy
            else f"{'-':>10} {'-':>13}"
        )
        print(f"{P:>6} {t1:>12.3f} us {tp:>11.3f} us {c1:>14.3f} us {cp:>13.3f} us {tn} {c1 / t1:>15.2f}")
    if args.json:
        print(json.dumps(rows))


if __name__ == "__main__":
    main()
