"""``mixflow reproduce``: the paper's case study (mixflow.experiments.casestudy) from the command line."""

from __future__ import annotations

import time
from pathlib import Path

from mixflow.cli.common import (
    add_executor_argument,
    at_least,
    check_controller_model,
    checked_executor,
    demand_factor,
    scenario_arg,
)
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
    p.add_argument(
        "--scenario",
        default=default,
        type=scenario_arg,
        help="a scenario file, or the name of one that comes with mixflow (default: paper)",
    )
    p.add_argument("--out", default="out/reproduce", help="output directory (default: out/reproduce)")
    p.add_argument("--quick", action="store_true", help="small swarm and short horizons (for tests)")
    p.add_argument("--jobs", type=int, default=None, help="parallel runs (default: 2, or 1 on one core)")
    p.add_argument("--no-progress", action="store_true")
    add_executor_argument(p)
    p.add_argument(
        "--plant",
        choices=("model", "sumo"),
        default="model",
        help="model (default): the paper's tables on mixflow's model; sumo: NGNC, ALINEA, PI perimeter, NCGC and "
        "CGC in closed loop on the scenario's SUMO network (sumo-tables.md; needs the extra sumo)",
    )
    p.add_argument(
        "--controller-model",
        default=None,
        type=scenario_arg,
        metavar="SCENARIO",
        help="with --plant sumo: the scenario the MPC predicts with (default: the scenario itself), e.g. the "
        "output of `mixflow calibrate --network`",
    )
    p.add_argument(
        "--demand-scale",
        type=float,
        default=None,
        metavar="X",
        help="with --plant sumo: scale the demand and initial load of plant and controller's model (default 1)",
    )
    p.add_argument("--seeds", default=None, metavar="S,S", help="with --plant sumo: SUMO seeds (default: 0,1)")
    p.add_argument(
        "--policies",
        default=None,
        metavar="P,P",
        help="with --plant sumo: the policies to run (default: ngnc,alinea,perimeter,ncgc,cgc)",
    )
    p.add_argument(
        "--route-choices",
        default=None,
        metavar="R,R",
        help="with --plant sumo: how the drivers who do not follow guidance choose routes, each a study of its own "
        "(instantaneous, experienced, sumo; default: the scenario's [plant.sumo] route_choice); gains are also given "
        "against the strongest baseline, the NGNC with the lowest TTS",
    )
    p.add_argument("--sumo-mode", choices=("meso", "micro"), default=None, help="with --plant sumo (default: meso)")
    p.add_argument(
        "--estimator",
        choices=("measured", "detector"),
        default=None,
        help="with --plant sumo: the MPC's state estimate (default: measured)",
    )
    p.set_defaults(func=_cmd)


def _names(flag: str, what: str, text: str, allowed) -> tuple[str, ...]:
    """``text``'s comma-separated names, lower case, each once, in order; a UsageError naming one not allowed."""
    from mixflow.errors import UsageError

    names = tuple(dict.fromkeys(x.strip().lower() for x in text.split(",")))
    bad = [x for x in names if x not in allowed]
    if bad:
        raise UsageError(f"{flag}: unknown {what} {bad[0]!r} (have {', '.join(allowed)})")
    return names


def _cmd_sumo(args) -> int:

    from mixflow.errors import UsageError
    from mixflow.experiments.sumo_study import SumoStudy, run_sumo_study
    from mixflow.plants.sumo import libsumo_missing
    from mixflow.scenario import load_scenario

    why = libsumo_missing()
    if why is not None:
        raise UsageError(why)
    scale = 1.0 if args.demand_scale is None else args.demand_scale
    demand_factor(scale, "--demand-scale")
    try:
        seeds = tuple(int(x) for x in (args.seeds or "0,1").split(","))
    except ValueError:
        raise UsageError(f"--seeds: expected integers separated by commas, not {args.seeds!r}") from None
    if any(x < 0 for x in seeds) or len(set(seeds)) != len(seeds):
        raise UsageError("--seeds: non-negative and distinct")
    from mixflow.experiments.sumo_study import ROUTE_CHOICES, SUMO_POLICIES

    policies = _names("--policies", "policy", args.policies or ",".join(SUMO_POLICIES), SUMO_POLICIES)
    rcs = None
    if args.route_choices is not None:
        rcs = _names("--route-choices", "route choice", args.route_choices, ROUTE_CHOICES)
    load_scenario(args.scenario)
    if args.controller_model is not None:
        check_controller_model(args.scenario, args.controller_model)
    # --quick: 15 minutes at a fifth of the demand, a small swarm, the first seed only
    quick = dict(horizon_s=900.0, particles=8, iterations=4) if args.quick else {}
    study = SumoStudy(
        scenario=args.scenario,
        out=args.out,
        controller_model=args.controller_model,
        demand_scale=scale * (0.2 if args.quick else 1.0),
        seeds=seeds[:1] if args.quick else seeds,
        policies=policies,
        route_choices=rcs,
        mode=args.sumo_mode or "meso",
        estimator=args.estimator or "measured",
        jobs=args.jobs or 2,
        executor=checked_executor(args),
        **quick,
    )
    t0 = time.perf_counter()
    summaries = run_sumo_study(study, log=lambda s: print(s, flush=True))
    print((Path(args.out) / "sumo-tables.md").read_text())
    print(
        f"reproduce --plant sumo: {len(summaries)} runs, wall {time.perf_counter() - t0:.1f} s; wrote {args.out}/"
        "sumo-tables.md, sumo-tables.csv, summaries.json, sumo_accumulation.png and runs/"
    )
    return 0


def _cmd(args) -> int:
    from mixflow.cli.common import limits_from
    from mixflow.errors import UsageError

    at_least(args.jobs, "--jobs")
    if args.plant == "sumo":
        return _cmd_sumo(args)
    for flag in ("controller_model", "demand_scale", "seeds", "policies", "route_choices", "sumo_mode", "estimator"):
        if getattr(args, flag) is not None:
            raise UsageError(f"--{flag.replace('_', '-')}: only with --plant sumo")
    from mixflow.experiments.casestudy import paper_network_problem
    from mixflow.scenario import load_scenario

    why = paper_network_problem(load_scenario(args.scenario, limits=limits_from(args)))
    if why is not None:
        raise UsageError(f"{args.scenario}: --scenario: {why}")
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
        executor=checked_executor(args),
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
