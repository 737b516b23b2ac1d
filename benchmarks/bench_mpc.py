"""Cost of the MPC: seconds per decision and the wall time of the whole CGC run.

Runs the paper's case study under CGC (and NCGC with --ncgc) with the scenario's MPC
settings, using all threads for each swarm evaluation, repeated --repeats times, and
prints mean and max seconds per decision and the wall time (medians over repeats).

    python benchmarks/bench_mpc.py [--repeats 3] [--ncgc]
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from mixflow import compile_spec, load_scenario
from mixflow.control.factory import make_policy
from mixflow.loop import run_policy

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ncgc", action="store_true", help="also time NCGC")
    ap.add_argument("--threads", choices=("all", "one"), default="all")
    a = ap.parse_args()
    spec = compile_spec(load_scenario(a.scenario))
    m = spec.scenario.control.mpc
    print(
        f"N_p {m.prediction_steps}, N_c {m.control_steps}, {m.particles} particles, <= {m.iterations} iterations,"
        f" search {m.search}, terminal cost {m.terminal_cost}; threads: {a.threads}"
    )
    run_policy(spec, "ngnc", progress=False)  # compile / load the kernels first
    for name in ["cgc"] + (["ncgc"] if a.ncgc else []):
        means, maxs, walls = [], [], []
        for _ in range(a.repeats):
            pol = make_policy(spec, name)
            pol.parallel = a.threads == "all"
            s = run_policy(spec, pol, progress=False).summary()
            means.append(s["mpc"]["mean_solve_s"])
            maxs.append(s["mpc"]["max_solve_s"])
            walls.append(s["wall_s"])
        print(
            f"{name}: {s['mpc']['decisions']} decisions; s per decision mean {statistics.median(means):.3f}, "
            f"max {statistics.median(maxs):.3f}; wall {statistics.median(walls):.1f} s "
            f"(medians of {a.repeats}; all walls {', '.join(f'{w:.1f}' for w in walls)})"
        )


if __name__ == "__main__":
    main()
