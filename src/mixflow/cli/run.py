"""``mixflow run``: one policy on one plant over a scenario's horizon, its folder of results."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

from mixflow.cli.common import (
    command_values,
    limits_from,
    load,
    scenario_values,
)
from mixflow.errors import UsageError

__all__ = ["cmd_run", "controller_model"]


def _resolved_toml(spec, policy, fixed_ov, values=()) -> str:
    import tomli_w

    from mixflow.scenario import scenario_to_dict

    data = scenario_to_dict(spec.scenario)
    if getattr(policy, "name", "") == "fixed":
        fc = data.setdefault("fixed_control", {})
        for kind in ("perimeter", "metering", "guidance"):
            vals = dict(fc.get(kind, {}))
            for label, v in fixed_ov.get(kind, {}).items():
                vals[label] = [float(x) for x in v] if kind == "guidance" else float(v)
            fc[kind] = vals
    header = f"# {spec.scenario.meta.name}: the scenario as run (command-line values applied), policy {policy.name}\n"
    if values:
        header += "# command-line values: " + " ".join(values) + "\n"
    return header + tomli_w.dumps(data)


def _load_as_given(args, path: str, limits):
    """(scenario, spec) of ``path`` with ``mixflow run``'s scenario values (--mu, --compliance, --seed,
    --override, --demand-scale) applied: the plant's scenario and the controller's model alike."""
    return load(
        path,
        limits=limits,
        mu=args.mu,
        compliance=args.compliance,
        seed=args.seed,
        overrides=scenario_values(args),
        demand_scale=args.demand_scale,
    )


def cmd_run(args) -> int:
    from mixflow.control.factory import make_policy, parse_assignments
    from mixflow.io import write_json, write_text
    from mixflow.limits import check_policy
    from mixflow.loop import run_policy
    from mixflow.outdir import RunFolder, command_line, write_manifest
    from mixflow.plotting import save_figure
    from mixflow.procs import process_age_s
    from mixflow.progress import Heartbeat

    t0 = time.perf_counter()
    started = process_age_s()  # the interpreter's start and the imports, before this command began
    limits = limits_from(args)
    sc, spec = _load_as_given(args, args.scenario, limits)
    fixed_ov = parse_assignments(args.set) if args.set else {}
    model, estimator = controller_model(args, spec, limits)
    policy = make_policy(spec, args.policy, overrides=fixed_ov, source=args.scenario, model=model, estimator=estimator)
    check_policy(spec, args.policy, args.scenario, limits)
    plant = _make_plant(args, spec, policy)
    beat = Heartbeat(f"run {policy.name}", phase="simulating", enabled=not args.no_progress)
    with plant if plant is not None else contextlib.nullcontext(), RunFolder(args.out) as folder, beat:
        t1 = time.perf_counter()
        res = run_policy(spec, policy, plant=plant, progress=not args.no_progress)
        t2 = time.perf_counter()
        d = folder.path
        beat.phase = "writing the time series"
        summary = res.summary()
        files = [*res.write_timeseries(d), "summary.json", "scenario.resolved.toml"]
        write_text(d / "scenario.resolved.toml", _resolved_toml(spec, policy, fixed_ov, command_values(args)))
        if not args.no_plots:
            for kind in ("overview", "density", "mfd") if spec.expressway_names else ("overview", "mfd"):
                beat.phase = f"drawing {kind}.png"
                save_figure(res.plot(kind), d / f"{kind}.png")
                files.append(f"{kind}.png")
        t3 = time.perf_counter()
        timing = {
            "start_s": started if started is not None else 0.0,
            "scenario_s": t1 - t0,  # loading and compiling the scenario, making the policy and the plant
            "compile_s": res.compile_s,
            "simulation_s": res.wall_s,
            "writing_s": t3 - t2,
        }
        summary["wall_s"] = timing["start_s"] + (t3 - t0)  # the whole command, from the start of the process
        summary["wall_s_covers"] = (
            "the whole command, from the start of the process (Python and the imports: timing.start_s) to the "
            "files written, but summary.json and manifest.json themselves"
            if started is not None
            else "the command from its first instruction (this system does not say when the process started) to "
            "the files written, but summary.json and manifest.json themselves"
        )
        summary["timing"] = timing
        summary["simulation_wall_s"] = res.wall_s
        write_json(d / "summary.json", summary)
        write_manifest(d, command=command_line(), files=files, extra={"policy": policy.name})
        folder.commit()
    _print_summary(summary, Path(args.out), files + ["manifest.json"])
    return 0


def controller_model(args, spec, limits):
    """(the network the MPC predicts with, its state estimator): ``--controller-model`` and ``--estimator``."""
    from mixflow.control.estimation import make_estimator

    mpc = args.policy in ("cgc", "ncgc")
    if args.controller_model is not None and args.policy in ("ngnc", "fixed"):
        raise UsageError(
            f"--controller-model: only for the controllers (cgc, ncgc, alinea, perimeter, alinea+perimeter), "
            f"not {args.policy}"
        )
    if args.estimator is not None and (args.plant != "sumo" or not mpc):
        raise UsageError("--estimator: only with --plant sumo and an MPC policy (cgc, ncgc)")
    model = None
    if args.controller_model is not None:
        # the command line's scenario values apply to the controller's model too (as in sweep)
        _, model = _load_as_given(args, args.controller_model, limits)
        from mixflow.control.factory import model_mismatch

        why = model_mismatch(spec, model)
        if why is not None:
            raise UsageError(f"{args.controller_model}: --controller-model: {why}")
    estimator = make_estimator(args.estimator or "measured") if (mpc and args.plant == "sumo") else None
    return model, estimator


def _make_plant(args, spec, policy):
    """The plant ``--plant`` names (None: the model plant, which run_policy makes)."""
    if args.plant != "sumo":
        if args.sumo_mode is not None:
            raise UsageError("--sumo-mode: only with --plant sumo")
        return None
    from mixflow.plants.sumo import SumoPlant
    from mixflow.sumo_tools import SumoMissing

    try:
        return SumoPlant(spec, mode=args.sumo_mode or "meso", seed=0 if args.seed is None else args.seed)
    except SumoMissing as exc:
        raise UsageError(str(exc)) from None


def _print_summary(s: dict, out: Path, files: list[str]) -> None:
    acc, flw, mflw = s["avg_accumulation"], s["avg_completion_flow"], s["avg_internal_completion_flow"]
    names = [k for k in acc if k != "total"] + ["total"]
    w = max(len(n) for n in names) + 2
    print(
        f"{s['scenario']} / {s['policy']}   (mu = {s['mu']:g} /{s['mu_unit']}, epsilon = {s['compliance']:g}, "
        f"travel times {s['travel_time']})"
    )
    print(f"{'':{w}}{'avg accumulation (veh)':>24}{'avg completion flow (veh/s): M + F':>38}{'M':>8}")
    for n in names:
        print(f"{n:{w}}{acc[n]:>24.1f}{flw[n]:>38.3f}{mflw[n]:>8.3f}")
    print(
        f"TTS {s['tts_veh_h']:.1f} veh h   max origin queue {s['max_origin_queue_veh']:.1f} veh   "
        f"conservation error {s['conservation_error_veh']:.2e} veh"
    )
    if "mpc" in s:
        m = s["mpc"]
        print(
            f"MPC: {m['decisions']} decisions, mean {m['mean_solve_s']:.3f} s, max {m['max_solve_s']:.3f} s, "
            f"{m['model_evaluations']} particle rollouts (compilation before the first decision: {m['warmup_s']:.1f} s)"
        )
    if "sumo" in s:
        m = s["sumo"]
        print(
            f"SUMO ({m['mode']}, seed {m['seed']}): {m['vehicles_generated']} vehicles, {m['trips_completed']} trips "
            f"completed, {m['never_inserted']} never inserted, {m['teleports']} teleports"
        )
    t = s["timing"]
    print(
        f"wall {s['wall_s']:.2f} s = start {t['start_s']:.2f} + scenario {t['scenario_s']:.2f} + compiled model "
        f"{t['compile_s']:.2f} + simulation {t['simulation_s']:.2f} + writing {t['writing_s']:.2f} s"
    )
    print(f"wrote {out}/: " + ", ".join(files))
