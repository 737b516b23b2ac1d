"""What SIMD lanes across particles would give the kernel's slot loops: a measured mock-up, not the model.

The compiled kernel advances one particle at a time in scalar code. This times the pattern of its three loops
over mainline slots (a cell's total, the flows with one FIFO factor per cell, the density updates through each
slot's ``next`` index), on a scenario's compact slot tables, two ways: particle by particle, as the kernel
does, and with W particles side by side in the innermost loop (every particle's arithmetic unchanged, so the
results are bitwise the same, which the script checks). The arithmetic is a stand-in for the model's (a
sending ratio and room per cell), so read the output as the ratio a lane layout could give those loops.

    python benchmarks/bench_lanes.py [--scenario scenarios/paper.toml] [--lanes 8] [--repeats 15]

It prints the time per particle-step of each form, with the lane count fixed at compile time and known only at
run time, and with one lane (what a plant's single particle would run), each as a ratio to the kernel's layout.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
from numba import njit

from mixflow import compile_spec, load_scenario
from mixflow.model.compact import compact_model

ROOT = Path(__file__).resolve().parents[1]


@njit
def by_particle(d, steps, s0, s1, nxt, leaves, vf, fac):
    """The slot loops particle by particle (the kernel's layout): d [P, slots] advanced in place."""
    nC, nS = s0.shape[0], nxt.shape[0]
    tot, flow = np.empty(nC), np.empty(nS)
    for p in range(d.shape[0]):
        x = d[p]
        for _ in range(steps):
            for g in range(nC):
                K = 0.0
                for sl in range(s0[g], s1[g]):
                    K += x[sl]
                tot[g] = K
            for g in range(nC):
                t = tot[g]
                ratio = min(vf * t, 0.5) / t if t > 0.0 else 0.0
                on = 0.0
                for sl in range(s0[g], s1[g]):
                    q = ratio * x[sl]
                    flow[sl] = q
                    on += 0.0 if leaves[sl] else q
                if g + 1 < nC:
                    room = 0.6 - tot[g + 1]
                    pp = room / on if on > room else 1.0
                    for sl in range(s0[g], s1[g]):
                        flow[sl] *= pp
            for g in range(nC):
                for sl in range(s0[g], s1[g]):
                    x[sl] -= flow[sl] * fac
                    if nxt[sl] >= 0:
                        x[nxt[sl]] += flow[sl] * fac
                    else:
                        x[sl] += flow[sl] * fac * 0.999


@njit
def in_lanes(d, steps, s0, s1, nxt, leaves, vf, fac, lanes):
    """The same loops with W = len(lanes) particles in the innermost loop (W is a compile-time constant when
    ``lanes`` is a tuple, a run-time one when it is an int)."""
    W = len(lanes) if not isinstance(lanes, int) else lanes
    nC, nS = s0.shape[0], nxt.shape[0]
    x, tot, flow = np.empty((nS, W)), np.empty((nC, W)), np.empty((nS, W))
    ratio, on, pp = np.empty(W), np.empty(W), np.empty(W)
    for p0 in range(0, d.shape[0], W):
        for sl in range(nS):
            for ln in range(W):
                x[sl, ln] = d[p0 + ln, sl]
        for _ in range(steps):
            for g in range(nC):
                for ln in range(W):
                    tot[g, ln] = 0.0
                for sl in range(s0[g], s1[g]):
                    for ln in range(W):
                        tot[g, ln] += x[sl, ln]
            for g in range(nC):
                for ln in range(W):
                    t = tot[g, ln]
                    ratio[ln] = min(vf * t, 0.5) / t if t > 0.0 else 0.0
                    on[ln] = 0.0
                for sl in range(s0[g], s1[g]):
                    lv = leaves[sl]
                    for ln in range(W):
                        q = ratio[ln] * x[sl, ln]
                        flow[sl, ln] = q
                        on[ln] += 0.0 if lv else q
                if g + 1 < nC:
                    for ln in range(W):
                        room = 0.6 - tot[g + 1, ln]
                        pp[ln] = room / on[ln] if on[ln] > room else 1.0
                    for sl in range(s0[g], s1[g]):
                        for ln in range(W):
                            flow[sl, ln] *= pp[ln]
            for g in range(nC):
                for sl in range(s0[g], s1[g]):
                    n = nxt[sl]
                    for ln in range(W):
                        x[sl, ln] -= flow[sl, ln] * fac
                    if n >= 0:
                        for ln in range(W):
                            x[n, ln] += flow[sl, ln] * fac
                    else:
                        for ln in range(W):
                            x[sl, ln] += flow[sl, ln] * fac * 0.999
        for sl in range(nS):
            for ln in range(W):
                d[p0 + ln, sl] = x[sl, ln]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--lanes", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--P", type=int, default=40)
    ap.add_argument("--steps", type=int, default=60)
    args = ap.parse_args()
    if args.lanes < 1 or args.P % args.lanes or args.repeats < 1:
        raise SystemExit("bench_lanes: --lanes must divide --P, and --lanes and --repeats must be at least 1")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        T = compact_model(compile_spec(load_scenario(args.scenario))).tables
    s0 = T.cell["slot0"].astype(np.int64)
    s1 = T.cell["slot1"].astype(np.int64)
    nxt = T.slot["next"].astype(np.int64)
    leaves = T.slot["offramp_cls"] >= 0
    d0 = np.random.default_rng(0).uniform(0.001, 0.05, (args.P, len(nxt)))
    tables = (s0, s1, nxt, leaves, 0.03, 0.5)
    forms = {
        "by particle": lambda d: by_particle(d, args.steps, *tables),
        f"{args.lanes} lanes, compile time": lambda d: in_lanes(d, args.steps, *tables, (0,) * args.lanes),
        f"{args.lanes} lanes, run time": lambda d: in_lanes(d, args.steps, *tables, args.lanes),
        "1 lane, compile time": lambda d: in_lanes(d, args.steps, *tables, (0,)),
        "1 lane, run time": lambda d: in_lanes(d, args.steps, *tables, 1),
    }
    results = {}
    for name, fn in forms.items():
        d = d0.copy()
        fn(d)  # compile, and the result to compare
        results[name] = d
    base = results["by particle"]
    same = all(np.array_equal(base, r) for r in results.values())
    times = {name: [] for name in forms}
    for _ in range(args.repeats):
        for name, fn in forms.items():
            d = d0.copy()
            t0 = time.perf_counter()
            fn(d)
            times[name].append(time.perf_counter() - t0)
    per = {name: statistics.median(t) / (args.P * args.steps) * 1e6 for name, t in times.items()}
    print(f"{args.scenario}: {len(nxt)} compact slots, P = {args.P}, {args.steps} steps, one thread, median of "
          f"{args.repeats}; results bitwise the same: {same}")  # fmt: skip
    for name, us in per.items():
        print(f"{name:>26} {us:8.3f} us per particle-step  {us / per['by particle']:6.2f}x")


if __name__ == "__main__":
    main()
