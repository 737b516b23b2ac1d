"""``mixflow sweep``: closed-loop runs over a grid of settings (mixflow.experiments.sweep)."""

from __future__ import annotations

import argparse
import warnings

from mixflow.cli.common import (
    add_executor_argument,
    add_scenario_values,
    at_least,
    check_controller_model,
    checked_executor,
    demand_factor,
    policy_arg,
    scenario_arg,
    scenario_values,
    toml_value,
)

__all__ = ["add_sweep_parser"]


def add_sweep_parser(sub) -> None:
    from mixflow.experiments import sweep as _sweep

    p = sub.add_parser(
        "sweep",
        help="closed-loop runs over a grid of settings, on a process pool or a Dask cluster",
        description=_sweep.__doc__.split("\n\n")[1],
    )
    p.add_argument("scenario", type=scenario_arg, help="a scenario file, or the name of one that comes with mixflow")
    p.add_argument("--policy", required=True, metavar="P[,P...]", help="policies, comma-separated")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2,...",
        help="a scenario key (dotted: behaviour.compliance, regions.SR1.critical_accumulation_veh, control.mpc."
        "particles, plant.sumo.gate_cycle_s) or demand.scale, and its values; repeatable",
    )
    p.add_argument("--seeds", type=int, default=1, metavar="N", help="seeds 0 .. N-1 per combination (default 1)")
    p.add_argument("--plant", choices=("model", "sumo"), default="model", help="what the runs control (default model)")
    p.add_argument("--sumo-mode", choices=("meso", "micro"), default=None, help="with --plant sumo (default meso)")
    p.add_argument(
        "--controller-model",
        default=None,
        type=scenario_arg,
        metavar="SCENARIO",
        help="the scenario the controller's model starts from (default: the scenario itself), e.g. the output of "
        "`mixflow calibrate --network`; controller:KEY changes it",
    )
    p.add_argument(
        "--demand-scale",
        type=float,
        default=1.0,
        metavar="X",
        help="scale the demand and initial load of plant and controller's model before the grid (default 1)",
    )
    add_scenario_values(p, demand_scale=False)
    add_executor_argument(p)
    p.add_argument("--jobs", type=int, default=2, metavar="N", help="workers (default 2)")
    p.add_argument("--out", required=True, help="output directory (resumable)")
    p.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from mixflow.control.policy import POLICIES
    from mixflow.errors import UsageError
    from mixflow.experiments.sweep import SweepSpec, run_sweep
    from mixflow.scenario import load_scenario

    try:
        policies = tuple(dict.fromkeys(policy_arg(x) for x in args.policy.split(",") if x.strip()))
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f"--policy: {exc}") from None
    if not policies:
        raise UsageError(f"--policy: give at least one policy (known: {', '.join(POLICIES)})")
    grid = []
    for item in args.grid:
        key, sep, vals = item.partition("=")
        key = key.strip()
        if not sep or not key or not vals.strip():
            raise UsageError(f"--grid {item!r}: expected KEY=V1,V2,..., e.g. behaviour.compliance=0,0.5,1")
        if key in [k for k, _ in grid]:
            raise UsageError(f"--grid {key}: given twice")
        grid.append((key, tuple(toml_value(v.strip(), f"--grid {key}") for v in vals.split(","))))
    at_least(args.seeds, "--seeds")
    at_least(args.jobs, "--jobs")
    ex = checked_executor(args)
    if args.sumo_mode is not None and args.plant != "sumo":
        raise UsageError("--sumo-mode: only with --plant sumo")
    if args.plant == "sumo":
        from mixflow.plants.sumo import libsumo_missing

        why = libsumo_missing()
        if why is not None:
            raise UsageError(why)
    load_scenario(args.scenario)  # a bad base scenario fails now, with its one-line message
    demand_factor(args.demand_scale, "--demand-scale")
    if args.controller_model is not None:
        check_controller_model(args.scenario, args.controller_model)
    overrides = tuple(scenario_values(args))
    _check_overrides(args, overrides)
    spec = SweepSpec(
        scenario=args.scenario,
        out=args.out,
        policies=policies,
        grid=tuple(grid),
        seeds=args.seeds,
        plant=args.plant,
        sumo_mode=args.sumo_mode or "meso",
        executor=ex,
        jobs=args.jobs,
        controller_model=args.controller_model,
        demand_scale=args.demand_scale,
        overrides=overrides,
    )
    rows = run_sweep(spec, log=lambda s: print(s, flush=True))
    failed = [r for r in rows if r.get("error")]
    if failed:
        print(f"sweep: {len(failed)} of {len(rows)} runs failed (their error is in runs.csv)")
    return 0


def _check_overrides(args, overrides) -> None:
    """Each ``--override`` applied to the scenario (and the controller's model) and validated now: a bad key or
    value is a usage error before any run, not a sweep of failed runs."""
    from mixflow.errors import UsageError
    from mixflow.experiments.sweep import base_scenario
    from mixflow.scenario import parse_scenario

    if not overrides:
        return
    for path in (args.scenario, args.controller_model):
        if path is None:
            continue
        try:
            data = base_scenario(path, 1.0, overrides)
        except KeyError as exc:
            raise UsageError(f"--override: {exc.args[0]}") from None
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the runs warn where they load it
            parse_scenario(data, source=f"{path} with --override")  # a ScenarioError: its one-line message
