"""What the kernel's lanes give: the same rollouts with W particles side by side, W = 1, 5, 10 (one source).

The compiled kernel (mixflow.model.kernel) advances particles in blocks of W lanes, W a constant it is compiled
for; ``simulate`` picks one by the particles and threads (mixflow.model.simulate.lanes_for). This times
one rollout of P particles from warmed states of a scenario, by route and compact, on one thread and on all
threads, for each W in turn (the median of ``--repeats`` rounds), checks that every W gives bit for bit the
same TTS and final state, and prints microseconds per particle-step and each W's ratio to one lane.

    python benchmarks/bench_lanes.py [--scenario scenarios/paper.toml] [--P 40] [--steps 60] [--repeats 9]
                                     [--lanes 1,5,10]

Compiling each lane count takes 30-40 s the first time (cached afterwards).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from mixflow import compile_spec, initial_state, load_scenario, simulate
from mixflow.model import kernel
from mixflow.model.compact import compact_model, compact_state
from mixflow.model.records import record_offsets
from mixflow.model.tables import kernel_arguments

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--P", type=int, default=40)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--lanes", default="1,5,10", help="comma-separated lane counts (default 1,5,10)")
    args = ap.parse_args()
    try:
        lanes = [int(x) for x in args.lanes.split(",")]
    except ValueError:
        sys.exit(f"bench_lanes: --lanes: {args.lanes!r} is not a comma-separated list of integers")
    if min(lanes) < 1 or 1 not in lanes or args.P < 1 or args.steps < 1 or args.repeats < 1:
        sys.exit("bench_lanes: --lanes must include 1 and be at least 1; --P, --steps, --repeats at least 1")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec = compile_spec(load_scenario(args.scenario))
    rng = np.random.default_rng(0)
    P, n, spc = args.P, args.steps, spec.steps_per_control
    warm = rng.uniform(0, 1, (P, -(-300 // spc), spec.n_controls))
    st0 = simulate(spec, initial_state(spec, P), controls=warm, n_steps=300, record=False).state
    ctrl = rng.uniform(0, 1, (P, -(-n // spc), spec.n_controls))
    dem = np.array(spec.demand[300 : 300 + n])  # writable, as simulate passes it: the same compiled kernel
    eps = np.full(len(spec.od_pairs), spec.compliance)
    ro = record_offsets(spec)

    def run(W: int, compact: bool, parallel: bool):
        s = compact_state(spec, st0) if compact else st0.copy()
        T = compact_model(spec).arguments if compact else kernel_arguments(spec)
        rec, tts, err = np.zeros((P, 1, ro.width)), np.zeros(P), np.zeros(P)
        fn = kernel.rollout_parallel if parallel else kernel.rollout_serial
        t0 = time.perf_counter()
        fn(T, (0,) * W, ro, *s.arrays(), ctrl, spc, dem, spec.mu_per_s, eps, False, rec, tts, err)
        return time.perf_counter() - t0, tts, s.arrays()

    print(f"{args.scenario}: {len(spec.routes)} routes, P = {P}, {n} steps, median of {args.repeats} rounds, "
          f"us per particle-step (ratio to 1 lane)")  # fmt: skip
    print(f"{'':22}" + "".join(f"{f'{W} lane' + ('s' if W > 1 else ''):>18}" for W in lanes) + "   bitwise")
    for compact in (False, True):
        for parallel in (False, True):
            ref = run(1, compact, parallel)
            same = True
            for W in lanes:  # compile, and the results to compare
                _, tts, arrays = run(W, compact, parallel)
                same &= np.array_equal(tts, ref[1]) and all(map(np.array_equal, arrays, ref[2]))
            times: dict[int, list[float]] = {W: [] for W in lanes}
            for _ in range(args.repeats):
                for W in lanes:
                    times[W].append(run(W, compact, parallel)[0])
            us = {W: statistics.median(t) / (P * n) * 1e6 for W, t in times.items()}
            name = ("compact" if compact else "by route") + (", threads" if parallel else ", 1 thread")
            cols = "".join(f"{f'{us[W]:.3f} ({us[W] / us[1]:.2f}x)':>18}" for W in lanes)
            print(f"{name:22}{cols}   {same}")


if __name__ == "__main__":
    main()
