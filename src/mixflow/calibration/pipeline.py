"""The calibration as a whole: network, batch of runs, statistics, ``calibration.json`` and figures.

``calibrate(options)`` is what ``mixflow calibrate`` runs (Section III-C of the paper): it builds the
network of Fig. 4 in SUMO, runs every loading scenario (Fig. 5) at every ETV share s, and turns the
runs into the average trip lengths of the path types (eqs. 14-17) and the parameters of eq. (13).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mixflow.calibration.demand import LOADING_SCENARIOS, QUICK_SCALE, LoadingScenario, expected_count
from mixflow.calibration.network import NetworkLayout, build_network, layout
from mixflow.calibration.runner import NETWORK_VERSION, RunSpec, run_batch, run_id
from mixflow.calibration.stats import (
    FlagLimits,
    average_trip_lengths,
    fit_mfd,
    flag_run,
    length_stats,
    mfd_points,
    run_first_trips,
)
from mixflow.io import write_json, write_text
from mixflow.sumo_tools import SumoTools

__all__ = [
    "Options",
    "calibrate",
    "finish_folder",
    "make_specs",
    "summarise",
    "write_calibrated_scenario",
    "PAPER_VALUES",
    "NOT_CALIBRATED",
]

DEFAULT_SHARES = (0.0, 0.125, 0.25, 0.375, 0.5)
PAPER_VALUES = {
    "trip_lengths_m": {"interior_interior": 1667.0, "interior_onramp": 1138.0},
    "mfd": {"free_flow_speed_m_s": 9.0, "xi": 1.286, "gamma": 1.0, "critical_accumulation_veh": 4650.0},
    "source": "Di et al., Section III-C (trip lengths) and VI-A (MFD parameters)",
}
NOT_CALIBRATED = {
    "interior_boundary": "the calibration network is a single subregion: there is no boundary to a neighbour",
    "boundary_interior": "the calibration network is a single subregion: there is no boundary to a neighbour",
    "boundary_boundary": "the calibration network is a single subregion: there is no boundary to a neighbour",
    "boundary_onramp": "the calibration network is a single subregion: there is no boundary to a neighbour",
    "offramp_boundary": "the calibration network is a single subregion: there is no boundary to a neighbour",
    "offramp_interior": "Section III-C has no expressway-origin demand, so no trip uses an off-ramp",
}


@dataclass
class Options:
    out: Path  # made absolute when the options are built: SUMO runs in each run's folder, not in ours
    quick: bool = False
    jobs: int = 2
    executor: str = "processes"  # mixflow.executors
    shares: tuple[float, ...] = DEFAULT_SHARES
    scenarios: tuple[str, ...] = tuple(s.name for s in LOADING_SCENARIOS)
    first_trips: int | None = None  # default: 6000 (quick: 1500)
    n_cr: float | None = None  # None: fitted (as the production peak)
    mode: str | None = None  # default: micro (quick: meso)
    seed: int = 42
    run_timeout_s: float | None = None
    keep_xml: bool = False
    limits: FlagLimits = field(default_factory=FlagLimits)
    period_s: float = 60.0
    command: str = ""
    out_shown: str = ""  # ``out`` as the user wrote it, for messages (default: the absolute path)

    def __post_init__(self) -> None:
        self.out = Path(self.out).absolute()
        self.out_shown = self.out_shown or str(self.out)

    @property
    def n_first(self) -> int:
        return self.first_trips if self.first_trips is not None else (1500 if self.quick else 6000)

    @property
    def sim_mode(self) -> str:
        return self.mode or ("meso" if self.quick else "micro")


def make_specs(opts: Options) -> list[RunSpec]:
    """One run per (loading scenario, share); quick mode shrinks the demand (rates and times)."""
    by_name = {s.name: (k, s) for k, s in enumerate(LOADING_SCENARIOS)}
    specs = []
    for name in opts.scenarios:
        k, sc = by_name[name]
        if opts.quick:
            sc = sc.scaled(*QUICK_SCALE)
        for share in opts.shares:
            specs.append(
                RunSpec(
                    scenario=sc,
                    share=float(share),
                    mode=opts.sim_mode,
                    sumo_seed=opts.seed,
                    trip_seed=(opts.seed, k),
                    period_s=opts.period_s,
                    clearance_s=1800.0 if opts.quick else 3600.0,
                    limit_s=opts.run_timeout_s or (180.0 if opts.quick else 1800.0),
                )
            )
    return specs


def _run_row(r: dict, n_first: int, reasons: list[str]) -> dict:
    """The short record of one run in calibration.json."""
    if r.get("status") != "ok":
        return {k: r.get(k) for k in ("run_id", "scenario", "share_etv", "mode", "status", "error")}
    first = run_first_trips(r, n_first)
    ts = r["timeseries"]
    return {
        "run_id": r["run_id"],
        "scenario": r["scenario"],
        "share_etv": r["share_etv"],
        "mode": r["mode"],
        "status": "ok",
        "flagged": bool(reasons),
        "flag_reasons": reasons,
        "vehicles": r["counts"]["loaded"],
        "completed_trips": r["counts"]["completed"],
        "first_trips_used": int(sum(len(v) for v in first.values())),
        "atv_mean_m": float(first["atv"].mean()) if first["atv"].size else None,
        "etv_mean_m": float(first["etv"].mean()) if first["etv"].size else None,
        "teleports": r["teleports"],
        "teleport_spots": r.get("teleport_spots", []),
        "max_insertion_backlog_veh": r["counts"]["max_insertion_backlog_veh"],
        "max_accumulation_veh": r["counts"]["max_accumulation_veh"],
        "peak_G_veh_s": max(ts["total_flow_G_veh_s"], default=0.0),
        "peak_F_veh_s": max(ts["onramp_flow_F_veh_s"], default=0.0),
        "peak_M_veh_s": max(ts["completion_flow_M_veh_s"], default=0.0),
        "running_at_end": r["counts"]["running_at_end"],
        "waiting_at_end": r["counts"]["waiting_at_end"],
        "wall_s": r["wall_s"],
        "sumo_seed": r["sumo_seed"],
        "trip_seed": r["trip_seed"],
    }


def summarise(results: list[dict], opts: Options) -> tuple[dict, list[dict]]:
    """Turn run results into the calibration dict; also return the runs that are averaged in."""
    ok = [r for r in results if r.get("status") == "ok"]
    failed = [r for r in results if r.get("status") != "ok"]
    reasons = {r["run_id"]: flag_run(r, opts.limits) for r in ok}
    used = [r for r in ok if not reasons[r["run_id"]]]
    n_first = opts.n_first
    cal: dict = {
        "what": "trip lengths and MFD of the arterial network, calibrated in SUMO as in Section III-C of Di et al.",
        "complete": not failed and bool(used),
        "command": opts.command,
        "options": {
            "quick": opts.quick,
            "mode": opts.sim_mode,
            "shares": list(opts.shares),
            "scenarios": list(opts.scenarios),
            "first_trips": n_first,
            "n_cr": opts.n_cr,
            "seed": opts.seed,
            "period_s": opts.period_s,
        },
        "mode": opts.sim_mode,
        "quick": opts.quick,
        "network": _network_info(layout()),
        "loading_scenarios": [
            (s.scaled(*QUICK_SCALE) if opts.quick else s).to_dict()
            for s in LOADING_SCENARIOS
            if s.name in opts.scenarios
        ],
        "shares_etv": list(opts.shares),
        "seeds": {"sumo": opts.seed, "trips": "numpy.random.default_rng([seed, scenario index])"},
        "first_trips_per_run": n_first,
        "first_trips_note": (
            "the paper uses the first 6000 completed trips of each run"
            + ("; quick mode uses fewer" if n_first < 6000 else "")
            + "; a trip completes when it leaves the arterial network (ATV: arrival, ETV: on-ramp entry)"
        ),
        "trip_lengths_m": None,
        "trip_length_stats": None,
        "trip_lengths_by_share": {},
        "not_calibrated": NOT_CALIBRATED,
        "mfd": None,
        "paper": PAPER_VALUES,
        "flag_limits": {
            "max_teleport_share": opts.limits.max_teleport_share,
            "max_unfinished": opts.limits.max_unfinished,
        },
        "runs_used": len(used),
        "runs": [_run_row(r, n_first, reasons.get(r["run_id"], [])) for r in results],
        "flagged_runs": [{"run_id": k, "reasons": v} for k, v in reasons.items() if v],
        "failed_runs": [
            {"run_id": r["run_id"], "error": r.get("error"), "log_tail": r.get("log_tail", "")} for r in failed
        ],
    }
    if not used:
        cal["error"] = "no run can be averaged in (all failed or flagged)"
        return cal, used
    stats = average_trip_lengths(used, n_first)
    cal["trip_length_stats"] = stats
    cal["trip_lengths_m"] = {k: v["mean_m"] for k, v in stats.items()}
    for share in sorted({float(r["share_etv"]) for r in used}):
        rs = [r for r in used if float(r["share_etv"]) == share]
        by = average_trip_lengths(rs, n_first)
        firsts = [run_first_trips(r, n_first) for r in rs]
        all_len = np.concatenate([np.concatenate([f["atv"], f["etv"]]) for f in firsts])
        cal["trip_lengths_by_share"][f"{share:g}"] = {
            "interior_interior_m": by["interior_interior"]["mean_m"],
            "interior_onramp_m": by["interior_onramp"]["mean_m"],
            "all_trips_m": length_stats(all_len)["mean_m"],
            "runs": len(rs),
        }
    n, v = mfd_points(used, min_accumulation=10.0)
    try:
        fit = fit_mfd(n, v, opts.n_cr, min_accumulation=10.0).to_dict()
        fit["data"] = "every 60-s interval of the runs averaged in with n >= 10 veh: v = production / accumulation"
        cal["mfd"] = fit
    except ValueError as exc:
        cal["mfd"] = None
        cal["error"] = f"eq. (13) could not be fitted: {exc}"
        cal["complete"] = False
    return cal, used


def _network_info(lay: NetworkLayout) -> dict:
    return {
        "version": NETWORK_VERSION,
        "arterial": "5x5 signalised grid, 500 m spacing, 3 lanes each way, 3.5 m lanes, 50 km/h",
        "expressways": "east-west and north-south, both directions, 3 lanes, 80 km/h, closed, grade-separated",
        "onramps": lay.onramps,
        "offramps": lay.offramps,
        "induction_loops": [f"loop_{r}" for r in lay.onramps],
        "files": "network/calib.nod.xml, calib.edg.xml, calib.con.xml, calib.net.xml",
    }


def calibrate(
    opts: Options, tools: SumoTools, log: Callable[[str], None] = print
) -> tuple[dict, list[dict], list[dict]]:
    """Run (or resume) the whole calibration into ``opts.out``; return (calibration, all results, used).

    The folder ends with ``manifest.json``: every file it holds then (:func:`finish_folder`). ``INCOMPLETE``
    marks it until the calibration is complete (a killed or failed one keeps it; a rerun finishes it).
    """
    t0 = time.monotonic()
    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    for name in (*OUTPUTS, MANIFEST):  # a rerun writes them anew: none of an earlier one may stay behind
        (out / name).unlink(missing_ok=True)
    write_text(
        out / INCOMPLETE,
        f"mixflow calibrate (pid {os.getpid()}) is writing this folder; if it is not running any more, run the "
        "same command again to finish it (finished runs are kept).\n",
    )
    net_path = out / "network" / "calib.net.xml"
    stamp = out / "network" / "VERSION"
    if not net_path.exists() or not stamp.exists() or stamp.read_text().strip() != NETWORK_VERSION:
        build_network(out / "network", tools)
        write_text(stamp, NETWORK_VERSION + "\n")
    specs = make_specs(opts)
    total_veh = sum(expected_count(s.scenario) for s in specs)
    log(
        f"calibrate: {len(specs)} runs ({len(opts.scenarios)} loading scenarios x {len(opts.shares)} shares s), "
        f"SUMO {tools.version} {opts.sim_mode}, {total_veh} vehicles in all, {opts.jobs} at a time, "
        f"into {opts.out_shown}"
    )

    def report(done: int, total: int, r: dict, skipped: bool) -> None:
        head = f"[{done}/{total}] {r['scenario']} s={float(r['share_etv']):.3f} {r['mode']}"
        if r.get("status") != "ok":
            tail = " | ".join(x for x in str(r.get("log_tail", "")).strip().splitlines()[-3:])
            log(f"{head}: FAILED: {r.get('error')} (log: {tail})")
            return
        c = r["counts"]
        reasons = flag_run(r, opts.limits)
        took = "skipped, finished before" if skipped else f"{r['wall_s']:.1f} s"
        log(
            f"{head}: {took}; "
            f"{c['loaded']} veh, {c['completed']} trips, teleports {r['teleports']['total']}, "
            f"max backlog {c['max_insertion_backlog_veh']}, max n {c['max_accumulation_veh']:.0f}"
            + (f"  FLAGGED: {'; '.join(reasons)}" if reasons else "")
        )

    results = run_batch(
        specs,
        out / "runs",
        tools,
        net_path,
        jobs=opts.jobs,
        keep_xml=opts.keep_xml,
        report=report,
        executor=opts.executor,
    )
    cal, used = summarise(results, opts)
    cal["runtime_s"] = round(time.monotonic() - t0, 1)
    cal["sumo_version"] = tools.version
    cal["run_dirs"] = {r["run_id"]: f"runs/{run_id(s)}" for r, s in zip(results, specs, strict=True)}
    if used:
        from mixflow.calibration.plots import write_figures

        note = f"{opts.sim_mode}{', quick' if opts.quick else ''}; {len(used)} runs"
        cal["figures"] = write_figures(out, used, opts.n_first, cal["mfd"], note)
    write_json(out / "calibration.json", cal)
    finish_folder(opts, cal)
    return cal, results, used


#: what a calibration writes at the top of its folder (besides network/ and runs/)
OUTPUTS = ("calibration.json", "fig6_flows.png", "fig7_trip_lengths.png", "mfd_fit.png")
MANIFEST = "manifest.json"
INCOMPLETE = "INCOMPLETE"


def finish_folder(opts: Options, cal: dict) -> list[str]:
    """Write ``manifest.json`` last, listing every file ``opts.out`` holds now (relative paths: the outputs,
    ``network/``, every run's files under ``runs/``), with the command; remove ``INCOMPLETE`` when the
    calibration is complete (an incomplete one keeps it, and its manifest says ``"complete": false``).
    Called again after another file is written into the folder (``--as`` inside ``--out``). Returns the list."""
    from mixflow.outdir import command_line, write_folder_manifest

    done = bool(cal.get("complete"))
    files = write_folder_manifest(
        opts.out,
        command=opts.command or command_line(),
        extra={"complete": done, "runs": [r["run_id"] for r in cal.get("runs", [])]},
        leave_out=(INCOMPLETE,) if done else (),
    )
    if done:
        (opts.out / INCOMPLETE).unlink(missing_ok=True)
    return files


def load_calibration(path: Path) -> dict:
    return json.loads(Path(path).read_text(encoding="utf-8"))


def scenario_for(name: str) -> LoadingScenario:
    return {s.name: s for s in LOADING_SCENARIOS}[name]


def write_calibrated_scenario(in_path: str | Path, out_path: str | Path, calibration: dict) -> list[str]:
    """Write a copy of scenario ``in_path`` with the calibrated values to ``out_path`` (validated first).

    Returns the list of changes.  Raises ``ScenarioError`` for an unreadable input or a result that
    does not validate (e.g. a calibrated n_cr above the region's max_accumulation_veh).
    """
    import tomli_w

    from mixflow.calibration.stats import calibrated_scenario
    from mixflow.io import write_text
    from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

    sc = load_scenario(in_path)
    data, changes = calibrated_scenario(scenario_to_dict(sc), calibration)
    desc = data["meta"].get("description", "")
    data["meta"]["description"] = (desc + " -- " if desc else "") + "trip lengths and MFD from mixflow calibrate"
    checked = parse_scenario(data, source=f"{out_path} (calibrated copy of {in_path})")
    mfd = calibration["mfd"]
    tl = calibration["trip_lengths_m"]
    header = [
        f"# {in_path} with the trip lengths and MFD parameters calibrated in SUMO by mixflow calibrate",
        f"# ({calibration.get('mode', '?')}{', quick' if calibration.get('quick') else ''}; "
        f"{calibration.get('runs_used', '?')} runs; command: {calibration.get('command') or 'mixflow calibrate'}).",
        f"# interior_interior {tl['interior_interior']:.0f} m, interior_onramp {tl['interior_onramp']:.0f} m; "
        f"v_f {mfd['free_flow_speed_m_s']:.3f} m/s, xi {mfd['xi']:.4f}, gamma {mfd['gamma']:.4f}, "
        f"n_cr {mfd['critical_accumulation_veh']:.0f} veh.",
        "# Trip-length keys without a calibrated value keep the values of the input: "
        + (", ".join(sorted({c.split(".")[-1] for c in changes.kept})) or "none"),
        "",
    ]
    write_text(out_path, "\n".join(header) + tomli_w.dumps(scenario_to_dict(checked)))
    return changes.changed
