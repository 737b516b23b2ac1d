"""A cold start: the first command on a machine whose compiled model is not there yet, against a warm one.

Each repeat runs ``mixflow run SCENARIO --policy POLICY`` twice in fresh processes with an empty numba
cache of its own (``NUMBA_CACHE_DIR``, a temporary folder: what a new install has), first cold, then
warm from what the first compiled, and prints the medians of the whole command's wall time (the
process measured from outside) and of the parts its ``summary.json`` reports (``timing``: start,
scenario, compiled model, simulation, writing). ``--kernels`` times instead the compilation of each
lane count's block (its step loop) and the serial and parallel rollouts around it (one fresh process and
cache each): the estimates ``mixflow.model.compiled.BLOCK_S`` and ``ROLLOUT_S`` say before compiling.

    python benchmarks/bench_cold_start.py [--repeats 3] [--policy ngnc] [--scenario paper] [--override K=V] [--json]
    python benchmarks/bench_cold_start.py --against ../other-checkout/src   # an older mixflow, in turn
    python benchmarks/bench_cold_start.py --kernels [--repeats 3]

Read the figures on an idle machine: a compile takes one core each (two kernels two cores).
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
PARTS = ("start_s", "scenario_s", "compile_s", "simulation_s", "writing_s")


def env_for(src: Path) -> dict:
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(src), os.environ.get("PYTHONPATH")]))}


ENV = env_for(ROOT / "src")


def run(cache: Path, out: Path, scenario: str, policy: str, extra: list[str], env: dict = ENV) -> dict:
    """One ``mixflow run`` in a fresh process with numba's cache in ``cache``: its wall time and summary."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mixflow.cli", "run", scenario, "--policy", policy, "--out", str(out), "--no-progress"]
        + extra,
        env={**env, "NUMBA_CACHE_DIR": str(cache)},
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode:
        sys.exit(f"bench_cold_start: mixflow run failed:\n{proc.stderr[-2000:]}")
    s = json.loads((out / "summary.json").read_text())
    nan = float("nan")  # (a mixflow before summary.json had its timing: --src of an older checkout)
    return {"wall_s": wall, **{k: s.get("timing", {}).get(k, nan) for k in PARTS}}


def compile_kernels(cache: Path, lanes: int) -> list[float]:
    """Seconds to compile, into the empty cache ``cache`` in a fresh process (its imports not counted), the block
    of ``lanes`` lanes (its step loop), then the serial rollout around it, then the parallel one."""
    code = (
        "import time, mixflow.scenarios; from mixflow.model import compiled as C, kernel; "
        "from mixflow.model.spec import compile_spec; spec = compile_spec(mixflow.scenarios.paper()); "
        f"a = C._arguments(spec, C.Kernel(False, {lanes})); t = [time.perf_counter()]; "
        "kernel.block_address(*a); t.append(time.perf_counter()); "
        f"C._compile(spec, C.Kernel(False, {lanes})); t.append(time.perf_counter()); "
        f"C._compile(spec, C.Kernel(True, {lanes})); t.append(time.perf_counter()); "
        "print(*(b - a for a, b in zip(t, t[1:])))"
    )
    proc = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", code],
        env={**ENV, "NUMBA_CACHE_DIR": str(cache)},
        capture_output=True,
        text=True,
    )
    if proc.returncode:
        sys.exit(f"bench_cold_start: compiling failed:\n{proc.stderr[-2000:]}")
    return [float(x) for x in proc.stdout.split()[-3:]]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"), help="a scenario (default: paper)")
    ap.add_argument("--policy", default="ngnc")
    ap.add_argument("--no-plots", action="store_true", help="leave the figures out of both runs")
    ap.add_argument(
        "--override", action="append", default=[], metavar="KEY=VALUE", help="passed on to mixflow run (repeatable)"
    )
    ap.add_argument("--kernels", action="store_true", help="time each kernel's compilation alone")
    ap.add_argument("--json", action="store_true", help="print the medians as one JSON object")
    ap.add_argument(
        "--against", default=None, metavar="SRC", help="another checkout's src/ folder, timed in turn with this one"
    )
    args = ap.parse_args()
    if args.kernels:
        from mixflow.model.simulate import LANES

        rows = {}
        for w in LANES:
            times = []
            for _ in range(args.repeats):
                with tempfile.TemporaryDirectory() as tmp:
                    times.append(compile_kernels(Path(tmp), w))
            for i, part in enumerate(("block (step loop)", "serial rollout", "parallel rollout")):
                rows[f"{part}, {w} lane{'s' * (w > 1)}"] = statistics.median(t[i] for t in times)
        if args.json:
            print(json.dumps(rows))
            return
        print(f"compiling each lane count's pieces, one fresh process and cache each, median of {args.repeats}:")
        for name, t in rows.items():
            print(f"  {name:<28}{t:8.1f} s")
        return
    extra = (["--no-plots"] if args.no_plots else []) + [x for o in args.override for x in ("--override", o)]
    trees = {"cold": ENV} if args.against is None else {"cold": ENV, "cold, --against": env_for(Path(args.against))}
    rows: dict[str, list] = {name: [] for name in [*trees, "warm"]}
    for _ in range(args.repeats):
        for name, env in trees.items():  # in turn, so that the machine's load hits them alike
            with tempfile.TemporaryDirectory() as tmp:
                tmp = Path(tmp)
                rows[name].append(run(tmp / "cache", tmp / "cold", args.scenario, args.policy, extra, env))
                if name == "cold":
                    rows["warm"].append(run(tmp / "cache", tmp / "warm", args.scenario, args.policy, extra, env))
    med = {name: {k: statistics.median(r[k] for r in rs) for k in ("wall_s", *PARTS)} for name, rs in rows.items()}
    if args.json:
        print(json.dumps(med))
        return
    print(
        f"mixflow run {Path(args.scenario).name} --policy {args.policy} {' '.join(extra)}: a fresh process and numba "
        f"cache each, median of {args.repeats} (s):"
    )
    w = max(len(n) for n in med) + 2
    print(f"{'':{w}}{'whole':>8}" + "".join(f"{k[:-2]:>12}" for k in PARTS))
    for name, m in med.items():
        print(f"{name:{w}}{m['wall_s']:8.1f}" + "".join(f"{m[k]:12.2f}" for k in PARTS))
    print(f"cold / warm: {med['cold']['wall_s'] / med['warm']['wall_s']:.1f}x")
    if args.against is not None:
        ratios = [a["wall_s"] / b["wall_s"] for a, b in zip(rows["cold"], rows["cold, --against"], strict=True)]
        print(f"cold / cold --against, pair by pair: median {statistics.median(ratios):.2f}x")


if __name__ == "__main__":
    main()
