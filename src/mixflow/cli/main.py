"""Command line: ``mixflow run | routes | check | scenarios | generate | sumo-net | reproduce | sweep | calibrate``.

Every problem with the input -- a malformed scenario, an impossible parameter, a busy or
unwritable output folder, a missing optional dependency -- ends with one line per problem on
stderr naming the file, the field and the problem, and exit status 2; Ctrl-C exits 130 with
one line. Warnings are one line each (``mixflow: warning: ...``).
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import errno
import json
import os
import signal
import sys
import time
import warnings
from pathlib import Path

from mixflow._version import __version__
from mixflow.cli.common import (
    add_scenario_values,
    command_values,
    limits_from,
    load,
    policy_arg,
    scenario_arg,
    scenario_values,
)
from mixflow.errors import ScenarioWarning, UsageError
from mixflow.scenario import ScenarioError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _policies() -> tuple[str, ...]:
    from mixflow.control.policy import POLICIES

    return POLICIES


PLANTS = ("model", "sumo")  # mixflow.plants
SCENARIO_HELP = "a scenario file (TOML), or the name of one that comes with mixflow (`mixflow scenarios`)"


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
    model, estimator = _controller_model(args, spec, limits)
    policy = make_policy(spec, args.policy, overrides=args.set, source=args.scenario, model=model, estimator=estimator)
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


def _controller_model(args, spec, limits):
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


def cmd_routes(args) -> int:
    from mixflow.model.topology import choose_routes, od_routes

    sc, _ = load(
        args.scenario,
        limits=limits_from(args),
        overrides=scenario_values(args),
        demand_scale=args.demand_scale,
        spec=False,
    )
    chosen = choose_routes(sc)
    routes = list(chosen.routes)
    if args.json:
        print(json.dumps([list(r.nodes) for r in routes]))
        return 0
    time_of = dict(zip(routes, chosen.times, strict=True))
    cut: dict[tuple[str, str], list] = {}
    for rt, t, why in chosen.cut:
        cut.setdefault((rt.origin, rt.destination), []).append((rt, t, why))
    kmax, detour = chosen.bounds
    print(
        f"{len(routes)} routes in {args.scenario} for its {len(od_routes(routes))} OD pairs with demand, at most "
        f"{kmax} per pair within {detour:g} (relative) of the fastest at free flow ([routes] max_per_od, max_detour); "
        "[j] is the route's place in guidance shares (--set guidance.O:D=S0,S1,... and [fixed_control] guidance)"
    )
    for (o, d), rts in od_routes(routes).items():
        alt = f", {len(rts)} alternatives" if len(rts) > 1 else ""
        print(f"{o} -> {d}{alt}")
        for j, r in enumerate(rts):
            print(f"  [{j}] {' -> '.join(r.nodes)}   ({time_of[r]:.0f} s at free flow)")
        for r, t, why in cut.get((o, d), []):
            print(f"  cut: {' -> '.join(r.nodes)}   ({t:.0f} s: {why})")
    if chosen.cut:
        print(
            f"{len(chosen.cut)} OD pairs have more than {kmax} routes within max_detour: each shows the fastest it "
            "cut; routes slower still, or slower than max_detour allows, were not searched"
        )
    return 0


def cmd_generate(args) -> int:
    import tomli_w

    from mixflow.generate import generate
    from mixflow.io import write_text
    from mixflow.scenario import parse_scenario

    if args.seed < 0:
        raise UsageError(f"--seed: must be non-negative (got {args.seed})")
    try:
        data = generate(args.layout, args.k, seed=args.seed)
    except ValueError as exc:
        raise UsageError(f"generate {args.layout} {args.k}: {exc}") from None
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"{out}: --out: is a directory, not a file")
    parse_scenario(data, source=str(out), limits=limits_from(args))  # validated like any scenario file
    header = f"# {data['meta']['description']}\n# (mixflow.generate explains every value)\n\n"
    try:
        write_text(out, header + tomli_w.dumps(data))
    except OSError as exc:
        raise UsageError(f"{out}: --out: cannot write it ({exc.strerror or exc})") from None
    print(f"wrote {out}: {args.k} regions, {len(data['boundaries'])} boundaries, {len(data['demand'])} OD pairs")
    return 0


def cmd_check(args) -> int:
    _, spec = load(
        args.scenario, limits=limits_from(args), overrides=scenario_values(args), demand_scale=args.demand_scale
    )
    print(
        f"{args.scenario}: ok ({len(spec.region_names)} regions, {len(spec.expressway_names)} expressway "
        f"directions, {len(spec.routes)} routes with demand, {spec.n_controls} control variables, "
        f"{spec.n_steps} steps)"
    )
    return 0


def cmd_scenarios(args) -> int:
    import shutil

    import mixflow.scenarios
    from mixflow.scenario import load_scenario

    names = mixflow.scenarios.names()
    if args.name is None:
        if args.out is not None:
            raise UsageError("--out: give the NAME of the scenario to copy")
        w = max(len(n) for n in names) + 2
        print("the scenarios that come with mixflow (give a NAME where a scenario file goes):")
        for n in names:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                meta = load_scenario(mixflow.scenarios.path(n)).meta
            print(f"  {n:{w}}{meta.description or meta.name}")
        print("mixflow scenarios NAME prints its file; mixflow scenarios NAME --out FILE copies it (a template)")
        return 0
    if args.name not in names:
        close = difflib.get_close_matches(args.name, names, n=2)
        hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
        raise UsageError(f"scenarios {args.name}: no scenario of that name{hint}; known: {', '.join(names)}")
    src = mixflow.scenarios.path(args.name)
    if args.out is None:
        print(src)
        return 0
    out = Path(args.out)
    if out.exists():
        raise UsageError(f"{out}: --out: exists already (remove it, or name another file)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, out)
    except OSError as exc:
        raise UsageError(f"{out}: --out: cannot write it ({exc.strerror or exc})") from None
    print(f"wrote {out}: a copy of the scenario {args.name} ({src.name}), to edit")
    return 0


def cmd_sumo_net(args) -> int:
    from mixflow.plants.sumo.network import build_network, layout
    from mixflow.scenario import load_scenario
    from mixflow.sumo_tools import SumoMissing

    sc = load_scenario(args.scenario, limits=limits_from(args))
    lay = layout(sc, source=args.scenario)  # a network that cannot be built fails before SUMO is looked for
    try:
        net = build_network(sc, args.out, source=args.scenario)
    except SumoMissing as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{args.out}: --out: {exc.strerror or exc}") from None
    from mixflow.outdir import command_line, write_manifest

    stem = net.name[: -len(".net.xml")]
    files = sorted(p.name for p in Path(args.out).iterdir() if p.is_file() and p.name.startswith(f"{stem}."))
    write_manifest(Path(args.out), command=command_line(), files=files, extra={"scenario": args.scenario})
    n_cells = sum(len(cw.edges) for cw in lay.carriageways.values())
    print(
        f"wrote {net}: {len(lay.regions)} signalised grids, {len(lay.gates)} gated boundary directions, "
        f"{len(lay.carriageways)} carriageways ({n_cells} cells), {len(lay.onramps)} metered on-ramps, "
        f"{len(lay.offramps)} off-ramps"
    )
    print(f"wrote {args.out}/: " + ", ".join([*files, "manifest.json"]))
    return 0


def _add_allow_large(p) -> None:
    p.add_argument(
        "--allow-large",
        action="store_true",
        help="run a scenario that exceeds the size limits (memory, estimated time, file size, profile points)",
    )


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="mixflow",
        description="Mixed expressway/arterial network model and cooperative control (Di et al.).",
        epilog="mixflow COMMAND --help describes a command.",
    )
    ap.add_argument("--version", action="version", version=f"mixflow {__version__}")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    r = sub.add_parser(
        "run",
        help="simulate a scenario under a policy",
        description="Simulate SCENARIO under a policy and write timeseries.csv, summary.json, "
        "scenario.resolved.toml, figures and manifest.json to --out (written beside it and renamed into "
        "place when complete; an earlier run there is replaced).",
    )
    r.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    r.add_argument(
        "--policy",
        default="ngnc",
        type=policy_arg,
        metavar="POLICY",
        help=f"control policy: {', '.join(_policies())} (any case; default: ngnc)",
    )
    r.add_argument(
        "--plant",
        default="model",
        choices=PLANTS,
        help="what the policy controls (default: model, mixflow's own; sumo: the scenario's network in SUMO, "
        "needs the optional extra sumo)",
    )
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KIND.LABEL=VALUE",
        help="a constant control for --policy fixed: perimeter.SR1:SR2=0.5, metering.SR1:E12=0.8, "
        "guidance.SR1:SR2=0.7,0.3 (route shares in the order of `mixflow routes`); repeatable",
    )
    r.add_argument(
        "--mu",
        type=float,
        default=None,
        help="override the logit mu (in the scenario's unit: per minute or per second)",
    )
    r.add_argument("--compliance", type=float, default=None, help="override the compliance epsilon")
    add_scenario_values(r)
    r.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the MPC's random seed (default: the scenario's control.mpc.seed); with --plant sumo also the seed of "
        "SUMO and of the trips (default there: 0)",
    )
    r.add_argument(
        "--sumo-mode",
        choices=("meso", "micro"),
        default=None,
        help="with --plant sumo: SUMO's mesoscopic model (default, fast) or its microsimulation",
    )
    r.add_argument(
        "--controller-model",
        default=None,
        type=scenario_arg,
        metavar="SCENARIO",
        help="the network as the controller knows it (default: the plant's scenario): the MPC predicts with it, "
        "ALINEA and the PI perimeter controller take their set-points from it; e.g. one calibrated to the SUMO "
        "network (`mixflow calibrate --network`); same regions, routes and controls; --override and --demand-scale "
        "apply to it too",
    )
    r.add_argument(
        "--estimator",
        choices=("measured", "detector"),
        default=None,
        help="with --plant sumo and cgc/ncgc: the MPC's state from all SUMO measures (measured, default) or "
        "from loop detectors only (detector)",
    )
    r.add_argument("--no-plots", action="store_true", help="do not write PNG figures")
    r.add_argument("--no-progress", action="store_true", help="no progress display")
    _add_allow_large(r)
    r.set_defaults(func=cmd_run)

    q = sub.add_parser(
        "routes",
        help="list the routes each OD pair keeps, and those cut",
        description="List the routes of SCENARIO's OD pairs with demand, numbered in the order guidance shares "
        "use, with their free-flow times, and the routes the [routes] bounds cut, with the reason.",
    )
    q.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    q.add_argument("--json", action="store_true", help="print a JSON list of node-name lists")
    add_scenario_values(q)
    _add_allow_large(q)
    q.set_defaults(func=cmd_routes)

    g = sub.add_parser(
        "generate",
        help="write a synthetic scenario: K regions in a row or on a grid",
        description="Write a scenario of K regions in a row, or on a sqrt(K) x sqrt(K) grid, with an expressway pair "
        "through all of them and an off- and an on-ramp in each, and demand between all pairs (mixflow.generate).",
    )
    g.add_argument("layout", choices=("row", "grid"))
    g.add_argument("k", type=int, metavar="K", help="number of regions (a square for grid)")
    g.add_argument("--seed", type=int, default=0, help="seed of the drawn parameters and demand (default 0)")
    g.add_argument("--out", required=True, metavar="FILE", help="the scenario file to write (TOML)")
    _add_allow_large(g)
    g.set_defaults(func=cmd_generate)

    c = sub.add_parser("check", help="validate a scenario file", description="Validate SCENARIO and compile it.")
    c.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    add_scenario_values(c)
    _add_allow_large(c)
    c.set_defaults(func=cmd_check)

    sc_ = sub.add_parser(
        "scenarios",
        help="list the scenarios that come with mixflow; print or copy one",
        description="List the scenarios that come with mixflow (every command takes their NAME where a scenario "
        "file goes), print the file of one, or copy it to --out as a template for your own network.",
    )
    sc_.add_argument("name", nargs="?", default=None, metavar="NAME", help="a scenario's name (paper, corridor3, ...)")
    sc_.add_argument("--out", default=None, metavar="FILE", help="copy the scenario NAME to FILE")
    sc_.set_defaults(func=cmd_scenarios)

    n = sub.add_parser(
        "sumo-net",
        help="build the scenario's network for SUMO",
        description="Write SCENARIO's network as SUMO plain XML to --out and build NAME.net.xml with netconvert "
        "(one signalised grid per region, gated boundaries, expressway carriageways with metered on-ramps; "
        "[plant.sumo] in the scenario sets the grids). Needs the optional extra sumo.",
    )
    n.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    n.add_argument("--out", required=True, help="output directory")
    _add_allow_large(n)
    n.set_defaults(func=cmd_sumo_net)

    from mixflow.cli.reproduce import add_reproduce_parser

    add_reproduce_parser(sub)
    _add_allow_large(sub.choices["reproduce"])
    from mixflow.cli.sweep import add_sweep_parser

    add_sweep_parser(sub)

    from mixflow.cli.calibrate import add_calibrate_parser

    add_calibrate_parser(sub)
    return ap


class _Warnings:
    """Warnings as one line each, ``mixflow: warning: ...``; of many of a kind, the first few and then a count.

    A kind is a warning's category and its problem (a :class:`ScenarioWarning` reads ``file: field: problem``): a
    scenario of 10,000 regions gets three lines and one ``... and 9,997 more`` instead of 10,000 lines.
    """

    SHOWN = 3

    def __init__(self) -> None:
        self.kinds: dict[tuple, list] = {}

    def show(self, message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ARG002
        text = str(message).replace("\n", " ")
        if not issubclass(category, UserWarning) or category is UserWarning:
            text = f"{text} ({category.__name__})"
        place, problem = "", text
        if issubclass(category, ScenarioWarning) and text.count(": ") >= 2:
            src, field, problem = text.split(": ", 2)
            place = field
        seen = self.kinds.setdefault((category, problem), [0, []])
        seen[0] += 1
        if seen[0] <= self.SHOWN:
            _say(f"mixflow: warning: {text}")
        elif len(seen[1]) < self.SHOWN:
            seen[1].append(place)

    def summary(self) -> None:
        for (_, problem), (n, places) in self.kinds.items():
            if n > self.SHOWN:
                where = f" ({', '.join(p for p in places if p)}, ...)" if any(places) else ""
                _say(f"mixflow: warning: ... and {n - self.SHOWN:,} more like it: {problem}{where}")
        self.kinds.clear()


def _say(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except (BrokenPipeError, ValueError):
        pass


def _quiet_stdout() -> None:
    """After a broken pipe: send what is left of stdout nowhere (and no error at exit)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


#: the errors of writing that are the machine's, not mixflow's: one line and status 2 instead of a traceback
_WRITE_ERRNOS = {getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EROFS") if hasattr(errno, n)}


def main(argv: list[str] | None = None, *, starting=None) -> int:
    """The command line: parse ``argv``, run the command, turn every expected failure into one line and a status.

    Ctrl-C ends a command with status 130 and SIGTERM with 143, each with one line, after the command has
    cleaned up (staging folders removed, workers ended: both unwind as :class:`KeyboardInterrupt`).
    ``starting`` is the SIGINT handler :func:`mixflow.cli.main` installed while importing, replaced here by
    Python's own once the handling below is in place.
    """
    from mixflow.procs import Terminated, terms_as_exception

    try:
        if starting is not None and signal.getsignal(signal.SIGINT) is starting:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        with terms_as_exception():
            return _command(argv)
    except Terminated:
        print("mixflow: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("mixflow: interrupted", file=sys.stderr)
        return 130


def _command(argv: list[str] | None) -> int:
    from mixflow.model.records import NonFiniteError
    from mixflow.outdir import OutputError
    from mixflow.plants.base import PlantFailure

    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    old = warnings.showwarning
    said = _Warnings()
    warnings.showwarning = said.show
    try:
        try:
            return int(args.func(args) or 0)
        finally:
            said.summary()  # before the line that says why a command failed: that one comes last
    except ScenarioError as exc:
        for line in exc.lines():
            print(f"mixflow: {line}", file=sys.stderr)
        return 2
    except (UsageError, OutputError) as exc:
        print(f"mixflow: {exc}", file=sys.stderr)
        return 2
    except NonFiniteError as exc:
        src = getattr(args, "scenario", None)
        print(f"mixflow: {src + ': ' if src else ''}{exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print("mixflow: out of memory (the run is larger than this machine can hold)", file=sys.stderr)
        return 1
    except PlantFailure as exc:
        src = getattr(args, "scenario", None)
        print(f"mixflow: {src + ': ' if src else ''}{exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `mixflow routes x.toml | head`
        _quiet_stdout()
        return 141
    except OSError as exc:
        if exc.errno not in _WRITE_ERRNOS and not isinstance(exc, NotADirectoryError):
            raise
        # a full disk, a quota, a read-only or a too-small file system, a file where a folder should be: what was
        # being written is not there (atomic writes; an unfinished run folder is removed, an earlier one kept)
        what = f"{exc.filename}: " if exc.filename else ""
        print(f"mixflow: {what}cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        warnings.showwarning = old


if __name__ == "__main__":
    sys.exit(main())
