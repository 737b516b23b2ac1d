"""The paper's case study (Section VI) with one command: ``mixflow reproduce``.

Runs NGNC, NCGC and CGC at mu = 0.5, epsilon = 0.5; the NGNC mu sweep 0.05 / 0.5 / 2
(Fig. 11); the CGC epsilon sweep 0 / 0.25 / 0.5 / 0.75 / 1 (Fig. 16); then writes
Tables II and III beside the paper's values (markdown and CSV) and PNG figures in the
manner of Figs. 10-16.

The paper leaves room for several defensible readings (travel times instantaneous as eq. (21)
or queue-aware, mu per minute or per second, Table II's region columns as M + F or M); each has
a scenario of its own with its demand refitted to the NGNC rows (``scenarios/readings/``, and
``scenarios/paper.toml`` for the reading that agrees best). The case study is run under each,
NGNC, NCGC, CGC, CGC with epsilon = 0 and the NGNC mu sweep, and compared in ``readings.md``
and ``readings.json``.

Independent runs go to a process pool (``--jobs``, both cores by default), each
single-threaded. Each run's result is written atomically under ``OUT/runs/NAME/``
(``OUT/runs/readings/READING/NAME/`` for the other readings) with a fingerprint of its
inputs; rerunning with the same ``--out`` skips finished runs. ``--quick`` uses a small swarm
(what the tests run).
"""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

import mixflow.procs as procs
from mixflow.experiments.casestudy_tables import (
    PAPER_MU_TOTALS,
    PAPER_TABLE2,
    PAPER_TABLE3,
    flow_key,
    tables,
    write_readings,
)

__all__ = [
    "RUNS", "READING_RUNS", "reproduce", "default_readings", "tables", "PAPER_TABLE2", "PAPER_TABLE3",
    "paper_network_problem",
]  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    name: str
    policy: str
    mu: float
    eps: float


RUNS = (
    RunSpec("ngnc", "ngnc", 0.5, 0.5),
    RunSpec("ncgc", "ncgc", 0.5, 0.5),
    RunSpec("cgc", "cgc", 0.5, 0.5),
    RunSpec("ngnc_mu0.05", "ngnc", 0.05, 0.5),
    RunSpec("ngnc_mu2", "ngnc", 2.0, 0.5),
    RunSpec("cgc_eps0", "cgc", 0.5, 0.0),
    RunSpec("cgc_eps0.25", "cgc", 0.5, 0.25),
    RunSpec("cgc_eps0.75", "cgc", 0.5, 0.75),
    RunSpec("cgc_eps1", "cgc", 0.5, 1.0),
)

QUICK_MPC = {"particles": 6, "iterations": 6, "patience": 3, "prediction_steps": 10, "control_steps": 1}

#: the runs each reading of the paper is compared by (all of them part of RUNS)
READING_RUNS = tuple(r for r in RUNS if r.name in ("ngnc", "ncgc", "cgc", "cgc_eps0", "ngnc_mu0.05", "ngnc_mu2"))
SCENARIOS = Path(str(resources.files("mixflow.scenarios")))  # the packaged scenarios (scenarios/ in a checkout)


def _scenario_data(path: str, quick: bool, limits=None) -> dict:
    from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

    data = scenario_to_dict(load_scenario(path, limits=limits))
    if quick:
        data["control"]["mpc"].update(QUICK_MPC)
    import warnings

    from mixflow.limits import check_policy
    from mixflow.model.spec import compile_spec

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the file's warnings were given once already
        spec = compile_spec(parse_scenario(json.loads(json.dumps(data)), source=path, limits=limits))
    for policy in sorted({r.policy for r in RUNS}):
        check_policy(spec, policy, path, limits)
    return data


def default_readings(scenario: str) -> list[str]:
    """The other readings' scenarios: those in scenarios/readings/ when the main one is the paper's."""
    if Path(scenario).resolve() != (SCENARIOS / "paper.toml").resolve():
        return []
    return [str(p) for p in sorted((SCENARIOS / "readings").glob("*.toml"))]


def _fingerprint(data: dict, run: RunSpec) -> str:
    from mixflow.experiments.runs import fingerprint

    return fingerprint(scenarios={"scenario": data}, run=run.__dict__)


_PROGRESS = None  # in a worker: the queue its progress goes to


def _worker_init(queue) -> None:
    """Pool worker: ends with the parent, leaves Ctrl-C to it, sends its progress to ``queue``."""
    global _PROGRESS
    procs.worker_init()
    _PROGRESS = queue


def _run_one(data: dict, run: RunSpec, key: str):
    """Worker: simulate one run (:func:`mixflow.experiments.worker.execute`); its summary and arrays."""
    from mixflow.experiments.runs import Outcome
    from mixflow.experiments.worker import RunRequest, execute

    d = json.loads(json.dumps(data))
    mu_key = "logit_mu_per_s" if "logit_mu_per_s" in d["behaviour"] else "logit_mu_per_min"
    d["behaviour"][mu_key] = run.mu  # the paper's mu values, in the scenario's unit
    d["behaviour"]["compliance"] = run.eps

    def on_step(k, n):
        if _PROGRESS is not None:
            _PROGRESS.put((key, k, n))

    res = execute(RunRequest(d, run.policy), on_step=on_step).result
    arrays = {"records": res.records, "controls": res.controls}
    if res.guided is not None:
        arrays["guided"] = res.guided
    return Outcome({**res.summary(), "run": run.name}, arrays)


def _load_result(spec, rdir: Path, summary: dict):
    from mixflow.results import RunResult

    with np.load(rdir / "records.npz") as z:
        records, controls = z["records"], z["controls"]
        guided = z["guided"] if "guided" in z.files else None
    return RunResult(
        spec=spec,
        policy=summary["policy"],
        records=records,
        controls=controls,
        guided=guided,
        conservation_error_veh=summary["conservation_error_veh"],
        wall_s=summary["wall_s"],
        mu_per_min=summary["mu_per_min"],
        compliance=summary["compliance"],
    )


def reproduce(
    scenario: str,
    out: str,
    *,
    quick: bool = False,
    jobs: int | None = None,
    progress: bool = True,
    runs: tuple[RunSpec, ...] = RUNS,
    readings: list[str] | None = None,
    limits=None,
    executor: str = "processes",
) -> dict:
    """Run (or resume) the case study and write its tables and figures; return the summaries.

    ``readings`` are the scenarios of the other readings of the paper (default:
    :func:`default_readings`), each run with :data:`READING_RUNS` and compared with the main
    one in ``readings.md`` / ``readings.json``. The folder is locked while this runs;
    ``INCOMPLETE`` marks it until the tables, figures and ``manifest.json`` (written last) are
    all there. ``executor`` is where the runs run (:mod:`mixflow.executors`); the workers send their runs back,
    and this process writes them under ``out``.
    """
    from mixflow.experiments.runs import mark_incomplete
    from mixflow.outdir import locked, prepare_resumable

    out_p = Path(out)
    data = _scenario_data(scenario, quick, limits)
    readings = default_readings(scenario) if readings is None else list(readings)
    others = {Path(r).stem: (r, _scenario_data(r, quick, limits)) for r in readings}
    items = [(run.name, data, run) for run in runs]
    for name, (_, d) in others.items():
        items += [(f"readings/{name}/{run.name}", d, run) for run in READING_RUNS]
    with locked(out_p):
        prepare_resumable(out_p)
        for name in (*_OUTPUTS, "readings.md", "readings.json", "manifest.json"):
            (out_p / name).unlink(missing_ok=True)
        for f in out_p.glob("fig*.png"):
            f.unlink()
        mark_incomplete(out_p, "mixflow reproduce")
        done = _run_all(items, out_p, jobs, progress, executor)
        summaries = {run.name: done[run.name] for run in runs}
        by_reading = {Path(scenario).stem: (scenario, data, summaries)}
        for name, (path, d) in others.items():
            by_reading[name] = (path, d, {run.name: done[f"readings/{name}/{run.name}"] for run in READING_RUNS})
        by_reading = {k: v for k, v in by_reading.items() if all(r.name in v[2] for r in READING_RUNS)}
        if by_reading:  # (a subset of the runs compares no reading)
            write_readings(out_p, by_reading)
        write_outputs(scenario, data, out_p, summaries, runs)
        (out_p / "INCOMPLETE").unlink()
    return summaries


_OUTPUTS = ("tables.md", "tables.csv", "summaries.json")


def _run_all(items, out_p: Path, jobs, progress, executor: str = "processes") -> dict:
    """Run every (key, scenario data, RunSpec) not finished yet; return the summaries by key."""
    import multiprocessing as mp

    from mixflow.experiments.runs import Job, RunStore, run_jobs
    from mixflow.model.compiled import needed

    store = RunStore(out_p)
    summaries, todo = store.pending(Job(key, _fingerprint(data, run), (data, run, key)) for key, data, run in items)
    if progress and summaries:
        print(f"reproduce: {len(summaries)} run(s) already finished in {out_p / 'runs'}, skipped", flush=True)
    if not todo:
        return summaries
    t0 = time.perf_counter()
    queue = mp.get_context("spawn").Queue()  # the workers' progress (on Dask none within a run: each run's end)
    state: dict[str, tuple[int, int]] = {}
    last_line = 0.0
    tty = sys.stdout.isatty()

    def on_result(job, outcome) -> None:
        s = summaries[job.name] = store.save(job.name, outcome.summary, job.fingerprint, outcome.arrays)
        state.pop(job.name, None)
        if progress:
            _line(f"{job.name}: done in {s['wall_s']:.1f} s, TTS {s['tts_veh_h']:.0f} veh h, "
                  f"conservation error {s['conservation_error_veh']:.1e} veh", end="\n")  # fmt: skip

    def poll() -> None:
        nonlocal last_line
        while True:
            try:
                name, k, n = queue.get_nowait()
            except Exception:  # noqa: BLE001 - queue.Empty: nothing more for now
                break
            if name not in summaries:
                state[name] = (k, n)
        now = time.perf_counter()
        if progress and state and (tty or now - last_line >= 10.0):
            last_line = now
            parts = " | ".join(f"{nm} {k}/{n}" for nm, (k, n) in state.items())
            _line(f"[{len(summaries)}/{len(items)} done, {now - t0:.0f} s] {parts}", end="" if tty else "\n")

    kernels = set().union(*(needed(j.args[1].policy, j.args[0]["control"]["mpc"]["particles"]) for j in todo))
    try:
        run_jobs(todo, _run_one, on_result, executor=executor, n_jobs=jobs or min(2, os.cpu_count() or 1),
                 kernels=kernels, initializer=_worker_init, initargs=(queue,), poll=poll)  # fmt: skip
    finally:
        queue.close()
    return summaries


def _line(text: str, end: str = "") -> None:
    if sys.stdout.isatty():
        print("\r\033[K" + text, end=end or "", flush=True)
    elif end:
        print(text, flush=True)


# ------------------------------------------------------------------------------ outputs


def paper_network_problem(sc) -> str | None:
    """Why scenario ``sc`` cannot be the case study's (None: it can): Tables II and III compare the paper's regions
    SR1, SR2 and its expressways E12, E21 by name, so the scenario must have those (their values may differ)."""
    have = {r.name for r in sc.regions} | {e.name for e in sc.expressways}
    need = [n for n in PAPER_TABLE2["ngnc"] if n != "total"]
    missing = [n for n in need if n not in have]
    if not missing:
        return None
    return (
        f"the case study compares with the paper's Tables II and III, which need its network (regions SR1, SR2 and "
        f"expressways E12, E21); this scenario has no {', '.join(missing)} (for any other network: mixflow sweep)"
    )


def write_outputs(scenario: str, data: dict, out: Path, summaries: dict, runs) -> None:
    from mixflow.io import write_json, write_text
    from mixflow.model.spec import compile_spec
    from mixflow.plotting import save_figure
    from mixflow.scenario import parse_scenario

    md, csv, rel = tables(summaries, flow_key(data))
    sweep = [
        "### NGNC: mean total accumulation against mu (Fig. 11)\n",
        "| mu (1/min) | ours (veh) | paper (veh) |",
        "|---|---|---|",
    ]
    for mu, name in ((0.05, "ngnc_mu0.05"), (0.5, "ngnc"), (2.0, "ngnc_mu2")):
        if name in summaries:
            sweep.append(f"| {mu:g} | {summaries[name]['avg_accumulation']['total']:.0f} | {PAPER_MU_TOTALS[mu]} |")
    eps_rows = [
        "\n### CGC against compliance epsilon (Fig. 16)\n",
        "| epsilon | total accumulation (veh) | TTS (veh h) |",
        "|---|---|---|",
    ]
    for eps, name in ((0.0, "cgc_eps0"), (0.25, "cgc_eps0.25"), (0.5, "cgc"), (0.75, "cgc_eps0.75"), (1.0, "cgc_eps1")):
        if name in summaries:
            s = summaries[name]
            eps_rows.append(f"| {eps:g} | {s['avg_accumulation']['total']:.0f} | {s['tts_veh_h']:.0f} |")
    mpc_rows = [
        "\n### MPC cost per decision\n",
        "| run | decisions | mean s | max s | wall s |",
        "|---|---|---|---|---|",
    ]
    for name, s in summaries.items():
        if "mpc" in s:
            m = s["mpc"]
            mpc_rows.append(
                f"| {name} | {m['decisions']} | {m['mean_solve_s']:.3f} | {m['max_solve_s']:.3f} | {s['wall_s']:.1f} |"
            )
    cons = max(abs(s["conservation_error_veh"]) for s in summaries.values())
    text = (
        f"# Case study: {data['meta']['name']} ({scenario})\n\n{md}\n{rel}\n"
        + "\n".join(sweep)
        + "\n"
        + "\n".join(eps_rows)
        + "\n"
        + "\n".join(mpc_rows)
        + f"\n\nLargest conservation error over all runs: {cons:.2e} veh.\n"
    )
    write_text(out / "tables.md", text)
    write_text(out / "tables.csv", csv)
    write_json(out / "summaries.json", summaries)

    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the scenario's warnings were given when it was loaded
        spec = compile_spec(parse_scenario(json.loads(json.dumps(data))))
    res = {name: _load_result(spec, out / "runs" / name, s) for name, s in summaries.items()}
    from mixflow.experiments import casestudy_plots as cp
    from mixflow.outdir import command_line, write_folder_manifest

    for fname, fig in cp.all_figures(res):
        save_figure(fig, out / fname)
    # every file the folder holds (readings.md and the readings' runs too), written last; INCOMPLETE goes after
    extra = {"scenario": scenario, "runs": list(summaries)}
    write_folder_manifest(out, command=command_line(), extra=extra, leave_out=("INCOMPLETE",))
