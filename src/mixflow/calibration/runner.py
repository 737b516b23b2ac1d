"""Running the calibration experiments of Section III-C as a resumable batch of SUMO runs.

Each run (one loading scenario at one ETV share ``s``) lives in its own folder
``DIR/runs/<scenario>-s<share>-<mode>-<key>/``, where ``key`` hashes everything that defines the run
(demand, share, mode, seeds, network version).  A run is finished when its ``result.json`` exists;
that file is written atomically and last, so an interrupted batch resumes by skipping finished runs.
Runs go to a ``ProcessPoolExecutor``; each SUMO run is a child process with a time limit (killed by
its PID when it runs over), and a failed run is reported with the end of its log without losing the
others.  Workers and their SUMO children end with the process that started them (``mixflow.procs``),
also when it is killed outright; on Ctrl-C or SIGTERM the parent ends them itself and waits for them.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import mixflow.procs as procs
from mixflow.calibration.demand import LoadingScenario, draw_trips, expected_count, trips_xml
from mixflow.calibration.network import detectors_xml, layout
from mixflow.calibration.parse import parse_run
from mixflow.io import write_json, write_text
from mixflow.sumo_tools import SumoTools, log_tail, run_with_limit

__all__ = ["RunSpec", "run_id", "run_one", "run_batch", "NETWORK_VERSION", "load_result", "network_lengths"]

NETWORK_VERSION = "grid5x5-2xexpressway-v1"
RESULT = "result.json"
BIG_OUTPUTS = ("tripinfo.xml", "vehroute.xml", "edgedata.xml", "loops.xml", "summary.xml", "trips.rou.xml")


@dataclass(frozen=True)
class RunSpec:
    """Everything that defines one run (the time limit does not: it cannot change a result)."""

    scenario: LoadingScenario
    share: float  # s: the share of expressway-bound demand (ETVs)
    mode: str  # "micro" | "meso"
    sumo_seed: int
    trip_seed: tuple[int, ...]
    period_s: float  # aggregation interval of n, M, F, G
    clearance_s: float  # simulated time after the demand ends, for the network to empty
    limit_s: float  # wall-clock limit of the SUMO process

    @property
    def end_s(self) -> float:
        return self.scenario.end_s + self.clearance_s

    def key_dict(self) -> dict:
        d = asdict(self)
        d.pop("limit_s")
        d["scenario"] = self.scenario.to_dict()
        d["trip_seed"] = list(self.trip_seed)
        d["network"] = NETWORK_VERSION
        return d


def run_id(spec: RunSpec) -> str:
    from mixflow.experiments.runs import fingerprint

    key = fingerprint(run=spec.key_dict())[:8]  # (the package version included)
    return f"{spec.scenario.name}-s{spec.share:.3f}-{spec.mode}-{key}"


def network_lengths(net_path: Path) -> tuple[dict[str, float], list[tuple[str, float]], dict[str, float]]:
    """Edge lengths (internal edges included), the arterial edges with lengths, and on-ramp lengths."""
    import sumolib

    net = sumolib.net.readNet(str(net_path), withInternal=True)
    lengths = {e.getID(): float(e.getLength()) for e in net.getEdges(withInternal=True)}
    lay = layout()
    arterial = [(e, lengths[e]) for e in lay.arterial]
    ramps = {r: lengths[r] for r in lay.onramps}
    return lengths, arterial, ramps


def _sumo_cmd(tools: SumoTools, spec: RunSpec, net_path: Path) -> list[str]:
    cmd = [
        tools.sumo,
        "-n", str(net_path), "-r", "trips.rou.xml", "-a", "detectors.add.xml",
        "--begin", "0", "--end", f"{spec.end_s:g}",
        "--seed", str(spec.sumo_seed),
        "--tripinfo-output", "tripinfo.xml",
        "--vehroute-output", "vehroute.xml", "--vehroute-output.exit-times", "true",
        "--vehroute-output.internal", "true", "--vehroute-output.last-route", "true",
        "--summary-output", "summary.xml", "--summary-output.period", f"{spec.period_s:g}",
        "--statistic-output", "stats.xml",
        "--no-step-log", "true", "--duration-log.statistics", "true",
    ]  # fmt: skip
    if spec.mode == "meso":
        cmd += ["--mesosim", "true", "--meso-junction-control", "true"]
    return cmd


def run_one(
    spec: RunSpec,
    rundir: Path,
    tools: SumoTools,
    net_path: Path,
    lengths: dict[str, float],
    arterial: list[tuple[str, float]],
    ramp_lengths: dict[str, float],
    keep_xml: bool = False,
) -> dict:
    """Generate the demand, run SUMO, parse its output and write ``result.json`` (atomically, last)."""
    rundir.mkdir(parents=True, exist_ok=True)
    lay = layout()
    exits = [lay.exits[c] for c in sorted(lay.exits)]
    trips = draw_trips(spec.scenario, spec.share, list(spec.trip_seed), arterial, exits)
    write_text(rundir / "trips.rou.xml", trips_xml(trips))
    det = detectors_xml(lay, ramp_lengths, spec.period_s, "loops.xml")
    det = det.replace(
        "</additional>",
        f'    <edgeData id="arterial" period="{spec.period_s:g}" file="edgedata.xml" withInternal="true" '
        'excludeEmpty="true"/>\n</additional>',
    )
    write_text(rundir / "detectors.add.xml", det)
    cmd = _sumo_cmd(tools, spec, net_path)
    write_text(rundir / "command.txt", " ".join(cmd) + "\n")
    wall = run_with_limit(cmd, rundir, rundir / "sumo.log", spec.limit_s, env=tools.env())
    t0 = time.monotonic()
    res = parse_run(rundir, lengths, spec.period_s, spec.end_s)
    res = {
        "run_id": run_id(spec),
        "status": "ok",
        "scenario": spec.scenario.name,
        "share_etv": spec.share,
        "mode": spec.mode,
        "sumo_seed": spec.sumo_seed,
        "trip_seed": list(spec.trip_seed),
        "sumo_version": tools.version,
        "vehicles_drawn": len(trips),
        "wall_s": round(wall, 2),
        "parse_s": round(time.monotonic() - t0, 2),
        "spec": spec.key_dict(),
        **res,
    }
    if not keep_xml:
        for name in BIG_OUTPUTS:
            try:
                (rundir / name).unlink()
            except FileNotFoundError:
                pass
    write_json(rundir / RESULT, res)
    return res


def load_result(rundir: Path, spec: RunSpec) -> dict | None:
    """The finished result of ``spec`` in ``rundir``, or None (missing, unreadable or of another spec)."""
    path = rundir / RESULT
    try:
        res = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if res.get("status") != "ok" or res.get("spec") != json.loads(json.dumps(spec.key_dict())):
        return None
    return res


_running = False  # a run is in progress in this worker process
_terminating = False


#: the most a terminated worker takes to unwind (kill SUMO, remove temp files) before it ends regardless
UNWIND_S = 15.0


def _on_term(signum, frame):  # noqa: ARG001
    """SIGTERM in a worker: unwind a run in progress (once), end an idle worker at once.

    The unwinding is bounded: should the SystemExit be lost (raised where Python only prints an exception, as in
    an at-fork hook), a timer ends the process :data:`UNWIND_S` seconds later, SUMO with it (its parent-death
    signal)."""
    global _terminating
    if not _running:
        os._exit(143)  # between runs: nothing to clean up, and nothing of the pool's machinery to disturb
    if _terminating:
        return  # already unwinding: let the cleanup finish
    _terminating = True
    timer = threading.Timer(UNWIND_S, os._exit, (143,))
    timer.daemon = True
    timer.start()
    raise SystemExit(143)


def _worker_init() -> None:
    # ends with the parent (SIGTERM from the kernel), leaves Ctrl-C to the parent
    procs.worker_init()
    # a terminated worker unwinds: run_with_limit kills its SUMO child, atomic writes remove their temp files
    signal.signal(signal.SIGTERM, _on_term)


def _work(args) -> dict:
    global _running
    try:
        _running = True
        result = _run_or_report(*args)
        if _terminating:  # terminated, but the SystemExit was lost on the way: end now, the result unsent
            os._exit(143)
        return result
    except SystemExit:
        # terminated (SIGTERM): SUMO is killed and temp files are gone by now; the pool would hand this
        # worker its next run, so end the process instead
        os._exit(143)
    finally:
        _running = False


def _run_or_report(spec, rundir, tools, net_path, lengths, arterial, ramps, keep_xml) -> dict:
    try:
        return run_one(spec, rundir, tools, net_path, lengths, arterial, ramps, keep_xml)
    except Exception as exc:  # noqa: BLE001 - a failed run is reported, the batch goes on
        msg = f"{type(exc).__name__}: {exc}"
        try:
            write_text(rundir / "error.txt", msg + "\n\n" + traceback.format_exc())
        except OSError:
            pass
        return {
            "run_id": run_id(spec),
            "status": "failed",
            "scenario": spec.scenario.name,
            "share_etv": spec.share,
            "mode": spec.mode,
            "error": msg,
            "log_tail": log_tail(rundir / "sumo.log"),
            "run_dir": str(rundir),
        }


def run_batch(
    specs: list[RunSpec],
    runs_dir: Path,
    tools: SumoTools,
    net_path: Path,
    jobs: int = 2,
    keep_xml: bool = False,
    report: Callable[[int, int, dict, bool], None] | None = None,
    executor: str = "processes",
) -> list[dict]:
    """Run every spec not finished yet (``jobs`` at a time, on ``executor``: mixflow.executors); return all
    results in ``specs`` order.

    ``report(done, total, result, skipped)`` is called once per run as it finishes (or is skipped).
    Failed runs come back as ``{"status": "failed", "error": ..., "log_tail": ...}``.
    """
    results: dict[int, dict] = {}
    todo = []
    done = 0
    for i, spec in enumerate(specs):
        rd = runs_dir / run_id(spec)
        res = load_result(rd, spec)
        if res is not None:
            results[i] = res
            done += 1
            if report:
                report(done, len(specs), res, True)
        else:
            todo.append(i)
    if todo:
        from mixflow.experiments.runs import Job, run_jobs

        lengths, arterial, ramps = network_lengths(net_path)
        common = (tools, net_path, lengths, arterial, ramps, keep_xml)

        index = {run_id(specs[i]): i for i in todo}  # a job's name: its run's id

        def on_result(job, res) -> None:
            nonlocal done
            results[index[job.name]] = res
            done += 1
            if report:
                report(done, len(specs), res, False)

        def on_error(job, exc) -> None:  # e.g. a worker killed from outside
            s = specs[index[job.name]]
            on_result(job, {
                "run_id": job.name, "status": "failed", "scenario": s.scenario.name, "share_etv": s.share,
                "mode": s.mode, "error": f"{type(exc).__name__}: {exc}",
                "log_tail": log_tail(runs_dir / job.name / "sumo.log"),
            })  # fmt: skip

        work = [Job(name, name, ((specs[i], runs_dir / name, *common),)) for name, i in index.items()]
        run_jobs(work, _work, on_result, executor=executor, n_jobs=jobs, initializer=_worker_init, on_error=on_error)
    return [results[i] for i in range(len(specs))]


def expected_vehicles(spec: RunSpec) -> int:
    return expected_count(spec.scenario)
