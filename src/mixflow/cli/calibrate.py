"""``mixflow calibrate``: calibrate trip lengths and the MFD of eq. (13) in SUMO (Section III-C).

Importing this module needs no SUMO: the check for it runs when the command does, so that without
SUMO ``mixflow calibrate`` exits 2 with one line saying how to install it.
"""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path

import mixflow.sumo_tools as _sumo
from mixflow.calibration.pipeline import write_calibrated_scenario
from mixflow.cli.common import (
    add_executor_argument,
    add_scenario_values,
    at_least,
    checked_executor,
    load,
    scenario_arg,
    scenario_values,
)
from mixflow.errors import install_hint

__all__ = ["add_calibrate_parser", "cmd_calibrate"]

DESCRIPTION = (
    "Build the calibration network of Section III-C in SUMO (a 5x5 signalised arterial grid and two closed, "
    "grade-separated expressways joined to it by ramps), run three loading scenarios (peaks that form and "
    "dissolve) at several shares s of expressway-bound demand, and derive the average trip lengths of ATVs "
    "(interior_interior) and ETVs (interior_onramp) and the parameters of eq. (13) "
    "v(n) = v_f exp(-xi (n/n_cr)^gamma). Writes DIR/calibration.json, fig6_flows.png, fig7_trip_lengths.png, "
    "mfd_fit.png, one folder per run under DIR/runs and, last, DIR/manifest.json (every file the folder holds "
    "and the command); rerunning with the same --out skips finished runs. "
    f"Needs SUMO, the optional extra sumo: {install_hint('sumo')}."
)


def add_calibrate_parser(sub) -> None:
    """Add the ``calibrate`` subcommand to the ``mixflow`` subparsers ``sub``."""
    p = sub.add_parser(
        "calibrate",
        help="calibrate trip lengths and the MFD in SUMO (Section III-C)",
        description=DESCRIPTION,
    )
    p.add_argument(
        "--network",
        default=None,
        type=scenario_arg,
        metavar="SCENARIO",
        help="calibrate instead the controller's model of SCENARIO to its own SUMO network (the plant of "
        "`mixflow run --plant sumo`): uncontrolled SUMO runs at --scales of its demand, eq. (13) per region and the "
        "trip lengths per path type fitted, checked on a held-out demand (model_vs_sumo.json); writes "
        "DIR/calibrated.toml (or --as)",
    )
    p.add_argument(
        "--scales",
        default=None,
        metavar="X,X,...",
        help="with --network: demand scales of the fitting runs (default: 0.25,0.35,0.45)",
    )
    p.add_argument(
        "--holdout-scale",
        default=None,
        metavar="X,X,...",
        help="with --network: demand scales of the held-out runs (default: 0.4)",
    )
    p.add_argument(
        "--holdout-seeds",
        type=int,
        default=None,
        metavar="N",
        help="with --network: held-out runs per scale, SUMO seeds SEED+1000 .. SEED+1000+N-1 (default 1)",
    )
    p.add_argument(
        "--horizon",
        type=float,
        default=None,
        metavar="S",
        help="with --network: simulate S seconds of each run instead of the scenario's horizon",
    )
    p.add_argument(
        "--free-shape",
        action="store_true",
        help="with --network: fit gamma of eq. (13) too (xi = 1/gamma); default: keep the scenario's xi and gamma "
        "and fit v_f and n_cr",
    )
    p.add_argument(
        "--mfd-shape",
        choices=("exponential", "trapezoid"),
        default=None,
        help="with --network: the regions' MFD to fit: eq. (13) (exponential) or a trapezoid (a flat top from n_cr "
        "to n_2, the production falling to 0 at n_jam above n_max); default: each region's own (eq. (13) unless "
        "the scenario's region says mfd_shape = trapezoid)",
    )
    p.add_argument(
        "--speeds",
        choices=("fit", "keep"),
        default=None,
        help="with --network: keep the scenario's expressway speeds (keep, the default) or fit each expressway's "
        "mainline and ramp free-flow speeds to SUMO's accumulations in free flow (fit)",
    )
    p.add_argument(
        "--sumo-mode",
        choices=("meso", "micro"),
        default=None,
        help="with --network: the SUMO plant's mode (default: meso, as `mixflow run --plant sumo`)",
    )
    p.add_argument("--out", default="out/calibrate", help="output directory (default: out/calibrate)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="SUMO mesoscopic, demand x0.95 over half the time, first 1500 trips per run (about half a minute; "
        "for tests); with --network: every run 15 minutes long",
    )
    p.add_argument("--jobs", type=int, default=2, help="SUMO runs at a time (default: 2)")
    add_executor_argument(p)
    add_scenario_values(p, demand_scale=False)  # --override: with --network, a design of the scenario's network
    p.add_argument(
        "--shares",
        default=None,
        metavar="S,S,...",
        help="ETV shares s to run (default: 0,0.125,0.25,0.375,0.5)",
    )
    p.add_argument("--scenarios", default=None, metavar="L1,L2,L3", help="loading scenarios to run (default: all)")
    p.add_argument(
        "--first-trips",
        type=int,
        default=None,
        metavar="N",
        help="completed trips per run that enter the trip-length averages (default: 6000, quick: 1500)",
    )
    p.add_argument(
        "--n-cr",
        type=float,
        default=None,
        metavar="VEH",
        help="fix the critical accumulation n_cr of eq. (13) and fit v_f, xi, gamma (default: fit n_cr too, "
        "as the accumulation of peak production)",
    )
    p.add_argument("--meso", action="store_true", help="full calibration in SUMO's mesoscopic mode (default: micro)")
    p.add_argument("--seed", type=int, default=42, help="SUMO --seed and trip-generation seed (default: 42)")
    p.add_argument(
        "--run-timeout",
        type=float,
        default=None,
        metavar="S",
        help="wall-clock limit per SUMO run in seconds (default: 1800, quick: 180)",
    )
    p.add_argument(
        "--max-teleport-share",
        type=float,
        default=0.005,
        metavar="X",
        help="flag a run (leave it out of the averages) whose teleports exceed this share of its vehicles "
        "(default: 0.005)",
    )
    p.add_argument("--keep-xml", action="store_true", help="keep SUMO's raw XML output of every run")
    p.add_argument(
        "--write-scenario",
        default=None,
        type=scenario_arg,
        metavar="IN.toml",
        help="also write a copy of this scenario with the calibrated trip lengths and MFD parameters (needs --as)",
    )
    p.add_argument("--as", dest="write_as", default=None, metavar="OUT.toml", help="where --write-scenario writes")
    p.set_defaults(func=cmd_calibrate)


def _floats(text: str, option: str) -> tuple[float, ...]:
    from mixflow.errors import UsageError

    vals = []
    for part in text.split(","):
        part = part.strip()
        try:
            x = float(part)
        except ValueError:
            raise UsageError(f"{option}: {part!r} is not a number") from None
        if not (math.isfinite(x) and 0.0 <= x <= 1.0):
            raise UsageError(f"{option}: {part} is outside 0..1")
        if x not in vals:
            vals.append(x)
    return tuple(vals)


def _options(args):
    from mixflow.calibration.demand import LOADING_SCENARIOS
    from mixflow.calibration.pipeline import DEFAULT_SHARES, Options
    from mixflow.calibration.stats import FlagLimits
    from mixflow.errors import UsageError

    at_least(args.jobs, "--jobs")
    at_least(args.first_trips, "--first-trips")
    if args.n_cr is not None and not (math.isfinite(args.n_cr) and args.n_cr > 0):
        raise UsageError(f"--n-cr: must be a positive number of vehicles (got {args.n_cr:g})")
    if args.run_timeout is not None and not (math.isfinite(args.run_timeout) and args.run_timeout > 0):
        raise UsageError(f"--run-timeout: must be positive (got {args.run_timeout:g})")
    if not (math.isfinite(args.max_teleport_share) and 0 <= args.max_teleport_share <= 1):
        raise UsageError(f"--max-teleport-share: must lie in 0..1 (got {args.max_teleport_share:g})")
    if args.seed < 0:
        raise UsageError(f"--seed: must be non-negative (got {args.seed})")
    shares = _floats(args.shares, "--shares") if args.shares is not None else DEFAULT_SHARES
    names = [s.name for s in LOADING_SCENARIOS]
    if args.scenarios is not None:
        scen = tuple(dict.fromkeys(x.strip() for x in args.scenarios.split(",")))
        bad = [x for x in scen if x not in names]
        if bad or not scen:
            raise UsageError(
                f"--scenarios: unknown loading scenario {bad[0] if bad else ''!r} (have {', '.join(names)})"
            )
    else:
        scen = tuple(names)
    if (args.write_scenario is None) != (args.write_as is None):
        raise UsageError("--write-scenario and --as go together")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: --out: not a directory")
    return Options(
        out=out,  # made absolute by Options, so that no SUMO run gets a path relative to this cwd
        out_shown=args.out,
        quick=args.quick,
        jobs=args.jobs,
        executor=checked_executor(args),
        shares=shares,
        scenarios=scen,
        first_trips=args.first_trips,
        n_cr=args.n_cr,
        mode="meso" if args.meso else None,
        seed=args.seed,
        run_timeout_s=args.run_timeout,
        keep_xml=args.keep_xml,
        limits=FlagLimits(max_teleport_share=args.max_teleport_share),
        command="mixflow " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if sys.argv[1:2] == ["calibrate"] else "",
    )


def _table(cal: dict) -> str:
    rows = [
        f"{'run':<8}{'s':>7}{'veh':>8}{'trips':>7}{'ATV m':>8}{'ETV m':>8}{'max n':>7}{'peak G':>8}{'telep.':>7}"
        f"{'backlog':>9}  flag"
    ]
    for r in cal["runs"]:
        if r.get("status") != "ok":
            rows.append(f"{r['scenario']:<8}{r['share_etv']:>7.3f}  FAILED: {r.get('error')}")
            continue
        atv = f"{r['atv_mean_m']:.0f}" if r["atv_mean_m"] is not None else "-"
        etv = f"{r['etv_mean_m']:.0f}" if r["etv_mean_m"] is not None else "-"
        rows.append(
            f"{r['scenario']:<8}{r['share_etv']:>7.3f}{r['vehicles']:>8}{r['first_trips_used']:>7}{atv:>8}{etv:>8}"
            f"{r['max_accumulation_veh']:>7.0f}{r['peak_G_veh_s']:>8.2f}{r['teleports']['total']:>7}"
            f"{r['max_insertion_backlog_veh']:>9}  {'FLAGGED' if r['flagged'] else 'ok'}"
        )
    return "\n".join(rows)


def cmd_calibrate(args) -> int:
    """Run ``mixflow calibrate`` (see :data:`DESCRIPTION`); 0 done, 1 incomplete, 2 bad input / no SUMO."""
    from mixflow.errors import UsageError

    try:
        tools = _sumo.find_sumo()
    except _sumo.SumoMissing as exc:
        raise UsageError(str(exc)) from None
    if args.network is not None:
        return _calibrate_network(args)
    for flag, val in (
        ("--scales", args.scales),
        ("--holdout-scale", args.holdout_scale),
        ("--holdout-seeds", args.holdout_seeds),
        ("--horizon", args.horizon),
        ("--sumo-mode", args.sumo_mode),
        ("--free-shape", args.free_shape or None),
        ("--mfd-shape", args.mfd_shape),
        ("--speeds", args.speeds),
        ("--override", args.override or None),
    ):
        if val is not None:
            raise UsageError(f"{flag}: only with --network")
    opts = _options(args)
    if args.write_scenario is not None:
        from mixflow.scenario import load_scenario

        load_scenario(args.write_scenario)  # a bad input file fails now, not after the runs
        if Path(args.write_as).is_dir():
            raise UsageError(f"{args.write_as}: --as: is a directory, not a file name")
        if Path(args.write_as).resolve() == Path(args.write_scenario).resolve():
            raise UsageError(f"{args.write_as}: --as: is the input scenario itself; write the copy elsewhere")
    from mixflow.calibration.pipeline import calibrate
    from mixflow.outdir import OutputError, locked, prepare_resumable

    try:
        with locked(opts.out):
            prepare_resumable(opts.out)  # writable, and no temp files of killed writers left
            cal, _results, _used = calibrate(opts, tools, log=lambda s: print(s, flush=True))
            return _report(args, opts, cal)  # in the lock: --as may lie inside --out, and its manifest then lists it
    except OutputError as exc:
        raise UsageError(str(exc).replace(str(opts.out), opts.out_shown, 1)) from None


def _report(args, opts, cal: dict) -> int:
    """Print what ``calibrate`` found and wrote, and write ``--as``; the exit status."""
    from mixflow.calibration.pipeline import MANIFEST, finish_folder

    print(_table(cal))
    paper = cal["paper"]
    if cal.get("trip_lengths_m"):
        tl, ptl = cal["trip_lengths_m"], paper["trip_lengths_m"]
        print(
            f"trip lengths (first {cal['first_trips_per_run']} trips per run, {cal['runs_used']} runs): "
            f"ATV interior_interior {tl['interior_interior']:.0f} m (paper {ptl['interior_interior']:.0f}), "
            f"ETV interior_onramp {tl['interior_onramp']:.0f} m (paper {ptl['interior_onramp']:.0f})"
        )
    if cal.get("mfd"):
        m = cal["mfd"]
        pm = paper["mfd"]
        print(
            f"eq. (13): v_f {m['free_flow_speed_m_s']:.2f} m/s, xi {m['xi']:.3f}, gamma {m['gamma']:.3f}, "
            f"n_cr {m['critical_accumulation_veh']:.0f} veh{' (fitted)' if m['critical_accumulation_fitted'] else ''}"
            f"; production peak at {m['production_peak_accumulation_veh']:.0f} veh; rmse {m['rmse_m_s']:.2f} m/s "
            f"(paper: {pm['free_flow_speed_m_s']:g}, {pm['xi']:g}, {pm['gamma']:g}, "
            f"{pm['critical_accumulation_veh']:g})"
        )
        if m.get("note"):
            print(f"note: {m['note']}")
    for f in cal["flagged_runs"]:
        print(f"flagged, left out: {f['run_id']}: {'; '.join(f['reasons'])}")
    for f in cal["failed_runs"]:
        print(f"failed: {f['run_id']}: {f['error']}; rerun with the same --out to retry it")
    wrote = ["calibration.json", *cal.get("figures", []), "network/", f"runs/ ({len(cal['runs'])} runs)", MANIFEST]
    print(f"calibrate: {cal['runtime_s']:.1f} s; wrote {opts.out_shown.rstrip('/')}/: " + ", ".join(wrote))
    if cal.get("error"):
        print(f"calibrate: {cal['error']}", file=sys.stderr)
    if not cal["complete"]:
        if args.write_scenario is not None:
            print(f"calibrate: calibration incomplete, {args.write_as} not written", file=sys.stderr)
        return 1
    if args.write_scenario is not None:
        changes = write_calibrated_scenario(args.write_scenario, args.write_as, cal)
        if Path(args.write_as).resolve().is_relative_to(opts.out.resolve()):
            finish_folder(opts, cal)  # the folder holds one more file: the manifest lists it
        print(f"wrote {args.write_as} ({len(changes)} values changed from {args.write_scenario})")
    return 0


def _calibrate_network(args) -> int:
    """``mixflow calibrate --network SCENARIO``: the controller's model fitted to the scenario's SUMO network."""
    from mixflow.calibration.plant import DEFAULT_HOLDOUT, DEFAULT_SCALES, PlantCalibrationOptions, calibrate_to_plant
    from mixflow.errors import UsageError
    from mixflow.outdir import OutputError, locked, prepare_resumable
    from mixflow.plants.sumo import libsumo_missing

    for flag, val in (
        ("--shares", args.shares),
        ("--scenarios", args.scenarios),
        ("--first-trips", args.first_trips),
        ("--write-scenario", args.write_scenario),
        ("--keep-xml", args.keep_xml or None),
        ("--meso", args.meso or None),
    ):
        if val is not None:
            raise UsageError(f"{flag}: not with --network (it belongs to the Section III-C calibration)")
    why = libsumo_missing()
    if why is not None:
        raise UsageError(why)
    overrides = tuple(scenario_values(args))
    # a bad scenario, or a bad --override of it, fails now, with its one-line message
    load(args.network, overrides=overrides, spec=False)
    # --quick: the same runs, 15 minutes long (the initial load makes the regions congest at once)
    scales = _scales(args.scales, "--scales") if args.scales is not None else DEFAULT_SCALES
    hold = (DEFAULT_HOLDOUT,) if args.holdout_scale is None else _scales(args.holdout_scale, "--holdout-scale")
    horizon = 900.0 if (args.quick and args.horizon is None) else args.horizon
    at_least(args.holdout_seeds, "--holdout-seeds")
    if horizon is not None and not (math.isfinite(horizon) and horizon >= 60):
        raise UsageError(f"--horizon: must be at least 60 s (got {horizon:g})")
    at_least(args.jobs, "--jobs")
    if args.n_cr is not None and not (math.isfinite(args.n_cr) and args.n_cr > 0):
        raise UsageError(f"--n-cr: must be a positive number of vehicles (got {args.n_cr:g})")
    if args.mfd_shape == "trapezoid" and (args.n_cr is not None or args.free_shape):
        raise UsageError(f"--mfd-shape trapezoid: not with {'--n-cr' if args.n_cr is not None else '--free-shape'} "
                         "(options of eq. (13))")  # fmt: skip
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UsageError(f"{out}: --out: not a directory")
    if args.write_as is not None and Path(args.write_as).resolve() == Path(args.network).resolve():
        raise UsageError(f"{args.write_as}: --as: is the input scenario itself; write the copy elsewhere")
    opts = PlantCalibrationOptions(
        scenario=Path(args.network),
        overrides=overrides,
        out=out.resolve(),
        scales=scales,
        holdout_scales=hold,
        holdout_seeds=args.holdout_seeds or 1,
        seed=args.seed,
        mode=args.sumo_mode or "meso",
        jobs=args.jobs,
        executor=checked_executor(args),
        horizon_s=horizon,
        n_cr=args.n_cr,
        free_shape=args.free_shape,
        mfd_shape=args.mfd_shape,
        fit_speeds=args.speeds == "fit",
        write_as=None if args.write_as is None else Path(args.write_as),
    )
    try:
        with locked(opts.out):
            prepare_resumable(opts.out)
            cal = calibrate_to_plant(opts, log=lambda s: print(s, flush=True))
    except OutputError as exc:
        raise UsageError(str(exc)) from None
    except ValueError as exc:
        raise UsageError(f"{args.network}: calibrate --network: {exc}") from None
    import json

    cmp = json.loads((opts.out / "model_vs_sumo.json").read_text())
    print("the MFD per region (fitted to SUMO):")
    for name, f in cal["mfd"].items():
        if f.get("shape") == "trapezoid":
            print(f"  {name}: v_f {f['free_flow_speed_m_s']:.2f} m/s, flat top {f['critical_accumulation_veh']:.0f} .. "
                  f"{f['plateau_end_veh']:.0f} veh at {f['production_peak_veh_m_s']:.0f} veh m/s, n_jam "
                  f"{f['jam_accumulation_veh']:.0f} veh, R2 {f['r2']:.2f}")  # fmt: skip
            continue
        print(
            f"  {name}: v_f {f['free_flow_speed_m_s']:.2f} m/s, xi {f['xi']:.3f}, gamma {f['gamma']:.3f}, "
            f"n_cr {f['critical_accumulation_veh']:.0f} veh (production peak at "
            f"{f['production_peak_accumulation_veh']:.0f} veh), R2 {f['r2']:.2f}"
        )
    speeds = cal.get("expressway_speeds", {})
    if speeds:
        print("free-flow speeds per expressway (fitted to SUMO's accumulations; the scenario's):")
    for name, sp in speeds.items():
        m, r = sp["mainline_kmh"], sp["ramps_kmh"]
        print(f"  {name}: mainline {m['fitted']:.1f} km/h ({m['scenario']:g}), "
              f"ramps {r['fitted']:.1f} km/h ({r['scenario']:g})")  # fmt: skip
    print("production peak per region: measured in SUMO (the scenario's eq. (13))")
    for name, pk in cal["mfd_peak"].items():
        sc, m = pk["scenario"], pk.get("measured")
        got = "too few points" if m is None else (
            f"{m['production_veh_m_s']:.0f} veh m/s at {m['accumulation_veh']:.0f} veh "
            f"({100 * pk['measured_over_scenario']['production']:.0f}% of the scenario's)")  # fmt: skip
        print(f"  {name}: {got} ({sc['production_veh_m_s']:.0f} veh m/s at {sc['accumulation_veh']:.0f} veh)")
    for h in cmp["held_out"]:
        print(f"held-out NGNC run (demand x {h['scale']:g}, SUMO seed {h['seed']}): NRMSE of the model against SUMO, "
              "calibrated (as the scenario was; noise: SUMO's run against its 5-minute mean)")  # fmt: skip
        for k, v in h["nrmse"].items():
            floor = f"; noise {100 * h['nrmse_noise_floor'][k]:.1f}%" if "nrmse_noise_floor" in h else ""
            print(f"  {k}: {100 * v:.1f}% ({100 * h['nrmse_uncalibrated'][k]:.1f}%{floor})")
    if len(cmp["held_out"]) > 1:
        worst = ", ".join(f"{k} {100 * v:.1f}%" for k, v in cmp["nrmse_worst"].items())
        print(f"worst over the {len(cmp['held_out'])} held-out runs: {worst}")
    shown = args.write_as if args.write_as is not None else f"{args.out.rstrip('/')}/calibrated.toml"
    print(f"wrote {shown} and {args.out.rstrip('/')}/: calibration.json, model_vs_sumo.json, mfd_fit.png, "
          f"model_vs_sumo.png, runs/ ({len(cal['runs'])} runs), manifest.json")  # fmt: skip
    return 0


def _scales(text: str, option: str) -> tuple[float, ...]:
    from mixflow.errors import UsageError

    vals = []
    for part in text.split(","):
        try:
            x = float(part.strip())
        except ValueError:
            raise UsageError(f"{option}: {part.strip()!r} is not a number") from None
        if not (math.isfinite(x) and 0.0 < x <= 3.0):
            raise UsageError(f"{option}: {part.strip()} is outside (0, 3]")
        if x not in vals:
            vals.append(x)
    if len(vals) < 1:
        raise UsageError(f"{option}: give at least one scale")
    return tuple(vals)
