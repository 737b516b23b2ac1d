"""Where the compiled step spends its time: an estimate per stage of ``mixflow.model.kernel._steps``' step.

Stages are inlined into one compiled function, so no profiler sees them apart. This builds, for each stage, a
copy of the kernel whose step calls that stage ``1 + --extra`` times, times every copy and the unchanged
kernel in turn (P particles over one 60-step rollout of the scenario, one thread, the minimum of 5 calls, the
median of ``--repeats`` rounds), and prints each stage's estimated cost: (copy - kernel) / extra.

    python benchmarks/bench_stages.py [--scenario scenarios/paper.toml] [--extra 4] [--repeats 9] [--P 40]
                                      [--compact]

``--compact`` times the compact model the MPC predicts with (mixflow.model.compact) instead of the per-route one.

Read the figures as estimates: a stage that only reads may be computed once by the compiler however often it
is called (it then shows ~0), a repeated update changes the state that later stages see, and the code's
layout alone moves the whole kernel by up to ~15%, which is why each stage is repeated several times.
Compiling the copies takes about a minute per stage.
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from mixflow import compile_spec, initial_state, load_scenario
from mixflow.model import kernel
from mixflow.model.compact import compact_model, compact_state
from mixflow.model.records import record_offsets
from mixflow.model.simulate import lanes_for
from mixflow.model.tables import kernel_arguments

ROOT = Path(__file__).resolve().parents[1]
CALL = re.compile(r"^(\s+)(?:[\w, ]+= )?(_[a-z_]+)\((.*)\)(\s+#.*)?$")


def stages(src: str) -> list[str]:
    """The stages ``_steps`` calls on every step (not the record's, which run only when recording)."""
    body = src[src.index("def _steps(") : src.index("\n@njit", src.index("def _steps("))]
    names = [m.group(2) for m in map(CALL.match, body.splitlines()) if m]
    return [n for n in dict.fromkeys(names) if not n.startswith(("_record", "_conservation", "_gather", "_scatter"))]


def variant(src: str, stage: str, extra: int) -> str:
    """The kernel's source with ``stage`` called ``1 + extra`` times in ``_steps``."""
    i = src.index("def _steps(")
    j = src.index("\n@njit", i) + 1
    out = []
    for line in src[i:j].splitlines():
        out.append(line)
        m = CALL.match(line)
        if m and m.group(2) == stage:
            out += [f"{m.group(1)}{stage}({m.group(3)})"] * extra
    return src[:i] + "\n".join(out) + "\n" + src[j:]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--extra", type=int, default=4, help="extra calls of the stage per step (default 4)")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--P", type=int, default=40)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--stages", default=None, help="comma-separated stages (default: every stage of the step)")
    ap.add_argument("--compact", action="store_true", help="the compact model (vehicles by remaining path)")
    args = ap.parse_args()
    if args.extra < 1 or args.repeats < 1 or args.P < 1 or args.steps < 1:
        sys.exit("bench_stages: --extra, --repeats, --P and --steps must be at least 1")
    src = Path(kernel.__file__).read_text()
    todo = stages(src) if args.stages is None else [s.strip() for s in args.stages.split(",")]
    bad = [s for s in todo if s not in stages(src)]
    if bad:
        sys.exit(f"bench_stages: --stages: {bad[0]} is not a stage of the step (have {', '.join(stages(src))})")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec = compile_spec(load_scenario(args.scenario))
    P, n = args.P, args.steps
    spc = spec.steps_per_control
    ctrl = np.random.default_rng(0).uniform(0, 1, (P, -(-n // spc), spec.n_controls))
    st0 = initial_state(spec, P)
    T, ro = (compact_model(spec).arguments if args.compact else kernel_arguments(spec)), record_offsets(spec)
    dem = np.array(spec.demand[:n])  # writable, as simulate passes it: the same compiled kernel
    eps = np.full(len(spec.od_pairs), spec.compliance)

    def run(mod) -> float:
        st = compact_state(spec, st0) if args.compact else st0.copy()
        rec, tts, err = np.zeros((P, 1, ro.width)), np.zeros(P), np.zeros(P)
        t0 = time.perf_counter()
        state = (st.n, st.K, st.Kon, st.Koff, st.queue, st.cum)
        mod.rollout_serial(
            T,
            (0,) * lanes_for(P, 1),
            ro,
            *state,
            ctrl,
            spc,
            dem,
            spec.mu_per_s,
            eps,
            False,
            rec,
            tts,
            err,
        )
        return time.perf_counter() - t0

    with tempfile.TemporaryDirectory() as tmp:
        mods = {"(the kernel)": kernel}
        for s in todo:
            path = Path(tmp) / f"kernel_x_{s.strip('_')}.py"
            path.write_text(variant(src, s, args.extra))
            ms = importlib.util.spec_from_file_location(path.stem, path)
            mod = importlib.util.module_from_spec(ms)
            ms.loader.exec_module(mod)
            t0 = time.perf_counter()
            run(mod)  # compile
            print(f"compiled the copy with {s} x {1 + args.extra} in {time.perf_counter() - t0:.0f} s", flush=True)
            mods[s] = mod
        run(kernel)
        times: dict[str, list[float]] = {k: [] for k in mods}
        for _ in range(args.repeats):
            for k, mod in mods.items():
                times[k].append(min(run(mod) for _ in range(5)) / (P * n) * 1e6)
    base = statistics.median(times["(the kernel)"])
    print(f"\n{args.scenario}: P = {P}, {n} steps, one thread; median of {args.repeats} rounds, us per particle-step")
    print(f"{'stage':22} {'copy':>8} {'est. cost':>10} {'share':>7}")
    print(f"{'(the kernel)':22} {base:8.3f}")
    for k in todo:
        med = statistics.median(times[k])
        cost = (med - base) / args.extra
        print(f"{k:22} {med:8.3f} {cost:10.3f} {cost / base:7.0%}")


if __name__ == "__main__":
    main()
