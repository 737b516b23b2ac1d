"""``mixflow reproduce``: the paper's case study (mixflow.experiments.casestudy) from the command line."""

from __future__ import annotations

import time

from mixflow.experiments import casestudy as _casestudy
from mixflow.experiments.casestudy import (
    READING_RUNS,
    SCENARIOS,
    _scenario_data,
    default_readings,
    flow_key,
    reproduce,
    tables,
)

__all__ = ["add_reproduce_parser"]


def add_reproduce_parser(sub) -> None:
    p = sub.add_parser(
        "reproduce",
        help="run the paper's case study (Section VI): tables and figures",
        description=_casestudy.__doc__.split("\n\n")[1],
    )
    default = str(SCENARIOS / "paper.toml")
    p.add_argument("--scenario", default=default, help="scenario (default: scenarios/paper.toml)")
    p.add_argument("--out", default="out/reproduce", help="output directory (default: out/reproduce)")
    p.add_argument("--quick", action="store_true", help="small swarm and short horizons (for tests)")
    p.add_argument("--jobs", type=int, default=None, help="parallel runs (default: 2, or 1 on one core)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from mixflow.cli.common import limits_from
    from mixflow.errors import UsageError

    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs: must be at least 1 (got {args.jobs})")
    t0 = time.perf_counter()
    readings = default_readings(args.scenario)
    s = reproduce(
        args.scenario,
        args.out,
        quick=args.quick,
        jobs=args.jobs,
        progress=not args.no_progress,
        readings=readings,
        limits=limits_from(args),
    )
    md, _, rel = tables(s, flow_key(_scenario_data(args.scenario, args.quick, limits_from(args))))
    print(md)
    print(rel)
    n = len(s) + len(readings) * len(READING_RUNS)
    also = f", readings.md and readings.json ({len(readings) + 1} readings)" if readings else ""
    print(
        f"reproduce: {n} runs, wall {time.perf_counter() - t0:.1f} s; wrote {args.out}/tables.md, "
        f"tables.csv, summaries.json, figures{also} and manifest.json"
    )
    return 0
