"""Sweep throughput: runs per minute on the process pool and on a local Dask cluster, 1 and 2 workers.

Each run is an uncontrolled (NGNC) run of the paper's scenario at another demand scale (~0.1 s of model
work), so the figures show what each executor adds per run. Every configuration runs ``--repeats`` times
into a fresh folder (nothing to resume); medians are printed, and the Dask / process-pool ratios of one
session.

    python benchmarks/bench_sweep.py [--runs 24] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(executor: str, jobs: int, runs: int, folder: Path) -> float:
    from mixflow.experiments.sweep import SweepSpec, run_sweep

    scales = tuple(round(0.5 + 0.7 * i / max(runs - 1, 1), 4) for i in range(runs))
    spec = SweepSpec(
        scenario=str(ROOT / "scenarios" / "paper.toml"),
        out=str(folder),
        policies=("ngnc",),
        grid=(("demand.scale", scales),),
        executor=executor,
        jobs=jobs,
    )
    t0 = time.perf_counter()
    rows = run_sweep(spec, log=lambda s: None)
    wall = time.perf_counter() - t0
    assert len(rows) == runs and not any(r["error"] for r in rows)
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=24)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import importlib.util

    executors = ["processes"] + (["dask"] if importlib.util.find_spec("distributed") else [])
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    try:
        one("processes", 1, 2, tmp / "warm")  # compile the model into numba's cache once
        for jobs in (1, 2):
            walls: dict[str, list[float]] = {e: [] for e in executors}
            for r in range(args.repeats):
                for e in executors:  # alternated, so that both see the same machine load
                    walls[e].append(one(e, jobs, args.runs, tmp / f"{e}-{jobs}-{r}"))
            for e in executors:
                w = statistics.median(walls[e])
                rows.append({"executor": e, "workers": jobs, "runs": args.runs, "wall_s": w,
                             "runs_per_min": 60.0 * args.runs / w})  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if args.json:
        print(json.dumps(rows))
        return
    print(f"{'executor':<10} {'workers':>7} {'runs':>5} {'wall (s)':>9} {'runs/min':>9}   (medians of {args.repeats})")
    for r in rows:
        print(f"{r['executor']:<10} {r['workers']:>7} {r['runs']:>5} {r['wall_s']:>9.2f} {r['runs_per_min']:>9.0f}")
    if "dask" in executors:
        for jobs in (1, 2):
            p = next(r for r in rows if r["executor"] == "processes" and r["workers"] == jobs)
            d = next(r for r in rows if r["executor"] == "dask" and r["workers"] == jobs)
            extra = (d["wall_s"] - p["wall_s"]) / args.runs
            print(f"{jobs} worker(s): Dask / process pool wall = {d['wall_s'] / p['wall_s']:.2f} "
                  f"({1000 * extra:+.0f} ms per run, cluster start included)")  # fmt: skip


if __name__ == "__main__":
    main()
