"""``mixflow sweep``: closed-loop runs over a grid of scenario settings, on a process pool or a Dask cluster.

A sweep is every combination of the ``--grid`` values, for every policy and seed: one run each. A grid key
is a dotted path into the scenario (``behaviour.compliance``, ``control.mpc.particles``,
``regions.SR1.critical_accumulation_veh`` or ``regions.*.critical_accumulation_veh`` (every region),
``expressways.E12.cells``, ``plant.sumo.signal_cycle_s``: the
scenario's own keys, a region or expressway named by its ``name``), or ``demand.scale`` (every OD rate times
the value). ``plant:KEY`` changes the plant alone and ``controller:KEY`` the controller's model alone (the
MPC predicts with it, assuming its behaviour; ALINEA and PI take their set-points from it): the controller's
model made to differ from the plant, e.g. ``plant:demand.scale`` (demand the controller does not expect),
``controller:behaviour.compliance`` (a compliance other than the travellers'),
``plant:regions.SR1.critical_accumulation_veh`` (an MFD off). A key ending in ``*`` multiplies the value there
instead of setting it (``controller:regions.*.critical_accumulation_veh*``: each region's own n_cr times the
value). The controller's model starts from ``controller_model`` where given (``--controller-model``: another
scenario of the same network, the calibrated one of ``mixflow calibrate --network``), and ``demand_scale``
scales demand and initial load of both before the grid (``--demand-scale``, as ``reproduce``'s), then
``overrides`` set keys in both (``--override KEY=VALUE``, as ``run``'s: ``plant.sumo.route_choice="sumo"``,
the drivers of every run). Every run's
scenario is validated as a scenario file is: a bad key or value makes that run fail, recorded with its error,
and the sweep goes on.

Each run has a fingerprint of its inputs (:func:`mixflow.experiments.runs.fingerprint`: the scenarios after
the grid's values by their keys that differ from the defaults, the policy, the seed, the plant, mixflow's
version). The driver keeps each finished run in the study's run store
(:class:`mixflow.experiments.runs.RunStore`): ``OUT/runs/FINGERPRINT/summary.json``, its row, with its time series
and controls in ``records.npz`` beside it (workers return results; they write nothing, so that workers on other
machines need no shared disk), and a rerun skips the runs already there. Runs of a policy without a
model of the network (NGNC, fixed) that differ only in ``controller:`` keys are computed once, and their row
written under each one's fingerprint.
At the end ``runs.csv`` (and ``runs.parquet`` where pyarrow is
installed) holds a row per run in grid order, and ``sweep_KEY.png`` a figure per swept key (TTS at each value,
a marker per policy and value, with a read-out of the values where there are few); ``manifest.json``, written
last, lists every file the folder holds (``runs/`` files included) and the command. ``INCOMPLETE`` marks the
folder while a sweep fills it.

Executors: ``processes`` (the default: a local process pool, nothing to install), ``dask`` (a local
``dask.distributed`` cluster; the optional extra ``distributed``) or ``tcp://HOST:PORT`` (an existing Dask
scheduler). On Dask a worker that dies has its runs recomputed elsewhere; on the process pool a dying worker
ends the sweep, and a rerun finishes what is missing.
"""

from __future__ import annotations

import itertools
import json
import socket
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "SweepSpec",
    "Case",
    "cases",
    "apply_setting",
    "run_case",
    "run_sweep",
    "EXECUTORS",
]

from mixflow.executors import EXECUTORS
from mixflow.experiments.sweep_outputs import CONTROLLER_ONLY, PLANT_ONLY
from mixflow.scenario.edit import apply_setting, scale_demand_and_initial


@dataclass(frozen=True)
class SweepSpec:
    scenario: str
    out: str
    policies: tuple[str, ...]
    grid: tuple[tuple[str, tuple], ...]  # (key, values), in the order given
    seeds: int = 1
    plant: str = "model"
    sumo_mode: str = "meso"
    executor: str = "processes"
    jobs: int = 2
    controller_model: str | None = None  # a scenario file the controller's model starts from (else the scenario)
    demand_scale: float = 1.0  # every OD rate and initial load of both, before the grid (as ``reproduce``)
    overrides: tuple[tuple[str, object], ...] = ()  # dotted keys set in both, after the scale, before the grid


@dataclass(frozen=True)
class Case:
    policy: str
    seed: int
    params: tuple[tuple[str, object], ...]
    data: dict  # the plant's scenario
    model_data: dict | None  # the controller's, where a plant: or controller: key made them differ
    fingerprint: str


#: the policies that act without a model of the network (make_policy gives them none): what a controller:
#: key changes cannot change their runs
MODEL_FREE = ("ngnc", "fixed")


def _fingerprint(data: dict, policy: str, seed: int, plant: str, mode: str, params=()) -> str:
    from mixflow.experiments.runs import fingerprint

    return fingerprint(
        scenarios={"plant": data["plant"], "controller": data["controller"]},
        params=[list(p) for p in params],  # two settings that fail alike are still two runs
        policy=policy,
        seed=seed,
        plant=plant,
        mode=mode,
    )


def cases(spec: SweepSpec, base: dict, model_base: dict | None = None) -> list[Case]:
    """Every run of the sweep, in grid order (the first key slowest), then policy, then seed. A key
    ``plant:KEY`` changes only the plant's scenario, ``controller:KEY`` only the controller's model, which
    starts from ``model_base`` where given (``--controller-model``), else from ``base``."""
    keys = [k for k, _ in spec.grid]
    out = []
    for combo in itertools.product(*[vals for _, vals in spec.grid]) if spec.grid else [()]:
        for policy in spec.policies:
            for seed in range(spec.seeds):
                d = json.loads(json.dumps(base))
                m = json.loads(json.dumps(base if model_base is None else model_base))
                split = model_base is not None
                err = None
                for k, v in zip(keys, combo, strict=True):
                    targets = [d, m]
                    key = k
                    if k.startswith(PLANT_ONLY):
                        targets, key, split = [d], k[len(PLANT_ONLY) :], True
                    elif k.startswith(CONTROLLER_ONLY):
                        targets, key, split = [m], k[len(CONTROLLER_ONLY) :], True
                    try:
                        for t in targets:
                            apply_setting(t, key, v)
                    except KeyError as exc:
                        err = f"{k}: {exc.args[0]}"
                for t in (d, m):
                    t.setdefault("control", {}).setdefault("mpc", {})["seed"] = seed
                if err is not None:
                    d, m, split = {"__error__": err}, None, False
                params = tuple(zip(keys, combo, strict=True))
                model = m if split else None
                fp = _fingerprint({"plant": d, "controller": model}, policy, seed, spec.plant, spec.sumo_mode, params)
                out.append(Case(policy, seed, params, d, model, fp))
    return out


def _work(c: Case, spec: SweepSpec) -> str:
    """What decides the run of case ``c``: cases with the same one are the same run. For a policy with no model
    (NGNC, fixed) that leaves out the controller's model and the grid's names for it, so that a ``controller:``
    key does not rerun the same NGNC once per value; each case keeps its own row and fingerprint."""
    if c.policy not in MODEL_FREE:
        return c.fingerprint
    return _fingerprint({"plant": c.data, "controller": None}, c.policy, c.seed, spec.plant, spec.sumo_mode)


def run_case(data: dict, model_data: dict | None, policy: str, seed: int, plant: str, mode: str):
    """Worker: one closed-loop run of ``policy`` on the plant of scenario ``data``, the controller knowing the
    network as ``model_data`` says (None: as the plant is): an :class:`mixflow.experiments.runs.Outcome`, its
    figures or its error, its records and controls or None. Never raises for a bad scenario or run."""
    from mixflow.experiments.runs import Outcome

    t0 = time.perf_counter()
    row = {"host": socket.gethostname(), "error": ""}
    arrays = None
    try:
        if "__error__" in data:
            raise ValueError(data["__error__"])
        from mixflow.experiments.worker import RunRequest, execute

        res = execute(RunRequest(data, policy, model_data, plant, seed, mode)).result
        s = res.summary()
        arrays = {"records": res.records, "controls": res.controls}
        row["tts_veh_h"] = float(s["tts_veh_h"])
        for k, v in s["avg_accumulation"].items():
            row[f"avg_acc_{k}"] = float(v)
        row["conservation_error_veh"] = float(s["conservation_error_veh"])
        if "sumo" in s:
            for k in ("trips_completed", "teleports", "never_inserted"):
                row[k] = s["sumo"][k]
    except Exception as exc:  # noqa: BLE001 - a failing run is recorded, not fatal
        row["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
        arrays = None
    row["wall_s"] = time.perf_counter() - t0
    return Outcome(row, arrays)


def _kernels(groups, plant: str) -> set:
    """The compiled models the runs use (each run's controller model decides the MPC's swarm)."""
    from mixflow.model.compiled import needed

    out = set()
    for g in groups:
        c = g[0]
        out |= needed(c.policy, (c.model_data or c.data)["control"]["mpc"]["particles"], plant)
    return out


def base_scenario(path: str, scale: float, overrides=()) -> dict:
    """The scenario file as a dict, its demand and initial load times ``scale`` (as ``reproduce --demand-scale``),
    then the dotted keys of ``overrides`` set (a KeyError names a bad one)."""
    from mixflow.scenario import load_scenario, scenario_to_dict

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = scenario_to_dict(load_scenario(path))
    if scale != 1.0:  # untouched otherwise, so that the runs' fingerprints stay what they were
        d = scale_demand_and_initial(d, scale)
    for key, value in overrides:
        apply_setting(d, key, value)
    return d


def run_sweep(spec: SweepSpec, log=print) -> list[dict]:
    """Run (or resume) the sweep; write the runs, ``runs.csv`` (``runs.parquet``) and the figures; return the rows."""
    from mixflow.experiments.runs import Job, RunStore, mark_incomplete, run_jobs
    from mixflow.experiments.sweep_outputs import remove_outputs, write_outputs
    from mixflow.outdir import locked, prepare_resumable

    base = base_scenario(spec.scenario, spec.demand_scale, spec.overrides)
    model_base = None
    if spec.controller_model is not None:
        model_base = base_scenario(spec.controller_model, spec.demand_scale, spec.overrides)
    out = Path(spec.out)
    all_cases = cases(spec, base, model_base)
    store = RunStore(out)
    with locked(out):
        prepare_resumable(out)
        remove_outputs(out)  # written anew at the end: none of an earlier sweep's (other keys, say) may stay
        mark_incomplete(out, "mixflow sweep")
        # as written (its records too): an edited row is a run to do again
        rows, todo = store.pending(Job(c.fingerprint, c.fingerprint, (c,)) for c in all_cases)
        groups: dict[str, list[Case]] = {}  # the runs to do, and the cases each one answers
        for job in todo:
            groups.setdefault(_work(job.args[0], spec), []).append(job.args[0])
        same = f", {len(todo) - len(groups)} of them the same run as another" if len(groups) < len(todo) else ""
        log(f"sweep: {len(all_cases)} runs, {len(all_cases) - len(todo)} finished before, {len(todo)} to do{same} "
            f"({spec.executor}, {spec.jobs} workers)")  # fmt: skip
        t0 = time.perf_counter()
        n = 0

        def on_result(job, outcome) -> None:
            nonlocal n
            for c in groups[job.name]:
                n += 1
                row = {"policy": c.policy, "seed": c.seed, "plant": spec.plant, **dict(c.params), **outcome.summary}
                row = rows[c.fingerprint] = store.save(c.fingerprint, row, c.fingerprint, outcome.arrays)
                what = f"error {row['error']}" if row["error"] else f"TTS {row['tts_veh_h']:.0f} veh h"
                log(f"  [{n}/{len(todo)}] {c.policy} seed {c.seed} {dict(c.params)}: {what}, "
                    f"{row['wall_s']:.1f} s")  # fmt: skip

        work = [
            Job(key, key, (g[0].data, g[0].model_data, g[0].policy, g[0].seed, spec.plant, spec.sumo_mode))
            for key, g in groups.items()
        ]
        run_jobs(work, run_case, on_result, executor=spec.executor, n_jobs=spec.jobs,
                 kernels=_kernels(groups.values(), spec.plant))  # fmt: skip
        wall = time.perf_counter() - t0
        ordered = [rows[c.fingerprint] for c in all_cases]
        wrote = write_outputs(out, spec, ordered)
        from mixflow.outdir import MANIFEST, command_line, write_folder_manifest

        files = write_folder_manifest(
            out,
            command=command_line(),
            extra={"scenario": spec.scenario, "runs": [c.fingerprint for c in all_cases]},
            leave_out=(INCOMPLETE,),
        )  # last: every file the folder holds, each run's record under runs/ included
        (out / INCOMPLETE).unlink()
    n_records = sum(1 for f in files if f.startswith("runs/") and f.endswith("/summary.json"))
    n_series = sum(1 for f in files if f.startswith("runs/") and f.endswith("/records.npz"))
    runs_line = f"runs/ ({n_records} run record{'s' * (n_records != 1)}; {n_series} with time series)"
    shown = ", ".join([*wrote, runs_line, MANIFEST])
    log(f"sweep: {len(todo)} runs ({len(groups)} computed) in {wall:.1f} s; wrote {spec.out.rstrip('/')}/: {shown}")
    return ordered


INCOMPLETE = "INCOMPLETE"
