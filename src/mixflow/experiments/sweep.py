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
scales demand and initial load of both before the grid (``--demand-scale``, as ``reproduce``'s). Every run's
scenario is validated as a scenario file is: a bad key or value makes that run fail, recorded with its error,
and the sweep goes on.

Each run has a fingerprint of its inputs (:func:`mixflow.experiments.runs.fingerprint`: the scenarios after
the grid's values by their keys that differ from the defaults, the policy, the seed, the plant, mixflow's
version). The driver writes each finished run to ``OUT/runs/FINGERPRINT.json`` atomically, with its time series
and controls in ``OUT/runs/FINGERPRINT.npz`` (workers return results; they write nothing, so that workers on
other machines need no shared disk), and a rerun skips the runs already there. Runs of a policy without a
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

import numpy as np

__all__ = [
    "SweepSpec",
    "Case",
    "cases",
    "apply_setting",
    "run_case",
    "run_sweep",
    "key_figure",
    "axis_label",
    "EXECUTORS",
]

from mixflow.executors import EXECUTORS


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


@dataclass(frozen=True)
class Case:
    policy: str
    seed: int
    params: tuple[tuple[str, object], ...]
    data: dict  # the plant's scenario
    model_data: dict | None  # the controller's, where a plant: or controller: key made them differ
    fingerprint: str


PLANT_ONLY, CONTROLLER_ONLY = "plant:", "controller:"
#: the policies that act without a model of the network (make_policy gives them none): what a controller:
#: key changes cannot change their runs
MODEL_FREE = ("ngnc", "fixed")


def apply_setting(data: dict, key: str, value) -> None:
    """Set the dotted ``key`` of the scenario dict ``data`` to ``value`` (in place); KeyError with the reason.
    A key ending in ``*`` multiplies the value there by ``value`` instead (``regions.*.xi*``: every region's
    xi, each times ``value``)."""
    if key.endswith("*"):
        _scale_setting(data, key[:-1], value)
        return
    if key == "demand.scale":
        for d in data["demand"]:
            for k in ("rate_veh_s", "rates_veh_s"):
                if d.get(k) is not None:
                    d[k] = [x * float(value) for x in d[k]] if isinstance(d[k], list) else d[k] * float(value)
        return
    if _for_each_entry(data, key, apply_setting, value):
        return
    parts = key.split(".")
    _table(data, parts, create=True)[parts[-1]] = value


def _table(data: dict, parts: list[str], *, create: bool) -> dict:
    """The table of ``data`` that holds the last of the dotted ``parts``, entries of a list of named tables
    (regions, expressways) found by their name; tables the scenario leaves out are made where ``create``."""
    node = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):  # a list of named tables: regions, expressways
            named = [x for x in node if isinstance(x, dict) and x.get("name") == part]
            if not named:
                raise KeyError(f"{'.'.join(parts[:i])} has no entry named {part!r}")
            node = named[0]
        elif isinstance(node, dict):
            if not create and part not in node:
                raise KeyError(f"{'.'.join(parts[: i + 1])} is not in the scenario")
            node = node.setdefault(part, {})
        else:
            raise KeyError(f"{'.'.join(parts[: i + 1])} is a value, not a table")
    if not isinstance(node, dict):
        raise KeyError(f"{'.'.join(parts[:-1])} is not a table")
    return node


def _for_each_entry(data: dict, key: str, fn, value) -> bool:
    """A key through every entry of a list of named tables (``regions.*.xi``): ``fn(data, key, value)`` with
    each entry's name for the ``*``; False (nothing done) where ``key`` has no ``*``."""
    parts = key.split(".")
    if "*" not in parts[:-1]:
        return False
    i = parts.index("*")
    entries = data
    for part in parts[:i]:
        entries = entries.get(part) if isinstance(entries, dict) else None
    if not isinstance(entries, list):
        raise KeyError(f"{'.'.join(parts[:i])} is not a list of named tables")
    for x in entries:
        fn(data, ".".join([*parts[:i], x["name"], *parts[i + 1 :]]), value)
    return True


def _scale_setting(data: dict, key: str, factor) -> None:
    """``key`` times ``factor`` (in place); names and ``*`` resolve as in :func:`apply_setting`."""
    if isinstance(factor, bool) or not isinstance(factor, int | float):
        raise KeyError(f"a factor must be a number (got {factor!r})")
    if _for_each_entry(data, key, _scale_setting, factor):
        return
    parts = key.split(".")
    table = _table(data, parts, create=False)
    if table.get(parts[-1]) is None:
        raise KeyError(f"{key} has no value to scale")
    value = table[parts[-1]]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise KeyError(f"{key} is not a number, cannot scale it")
    table[parts[-1]] = value * float(factor)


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
    network as ``model_data`` says (None: as the plant is); (its figures or its error, its records and controls
    or None). Never raises for a bad scenario or run."""
    t0 = time.perf_counter()
    row = {"host": socket.gethostname(), "error": ""}
    arrays = None
    try:
        if "__error__" in data:
            raise ValueError(data["__error__"])
        from mixflow.loop import run_policy
        from mixflow.model.spec import compile_spec
        from mixflow.scenario import parse_scenario

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            spec = compile_spec(parse_scenario(data, source="the plant's scenario"))
            model = None
            if model_data is not None:
                model = compile_spec(parse_scenario(model_data, source="the controller's scenario"))
        from mixflow.control.factory import make_policy

        est = None
        if plant == "sumo" and policy in ("cgc", "ncgc"):
            from mixflow.control.estimation import make_estimator

            est = make_estimator("measured")
        pol = make_policy(spec, policy, model=model, estimator=est)
        if hasattr(pol, "parallel"):
            pol.parallel = False  # one thread per run: runs in parallel use the cores
        if plant == "sumo":
            from mixflow.plants.sumo import SumoPlant

            with SumoPlant(spec, mode=mode, seed=seed) as p:
                res = run_policy(spec, pol, plant=p, progress=False)
        else:
            res = run_policy(spec, pol, progress=False)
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
    return row, arrays


def _kernels(groups, plant: str) -> set:
    """The compiled models the runs use (each run's controller model decides the MPC's swarm)."""
    from mixflow.model.compiled import needed

    out = set()
    for g in groups:
        c = g[0]
        out |= needed(c.policy, (c.model_data or c.data)["control"]["mpc"]["particles"], plant)
    return out


def _base(path: str, scale: float) -> dict:
    """The scenario file as a dict, its demand and initial load times ``scale`` (as ``reproduce --demand-scale``)."""
    from mixflow.scenario import load_scenario, scenario_to_dict

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = scenario_to_dict(load_scenario(path))
    if scale != 1.0:  # untouched otherwise, so that the runs' fingerprints stay what they were
        from mixflow.calibration.plant import scaled_scenario

        d = scaled_scenario(d, scale)
    return d


def run_sweep(spec: SweepSpec, log=print) -> list[dict]:
    """Run (or resume) the sweep; write the runs, ``runs.csv`` (``runs.parquet``) and the figures; return the rows."""
    from concurrent.futures import as_completed

    from mixflow.experiments.runs import mark_incomplete
    from mixflow.io import atomic_path, seal_holds, sealed, write_json
    from mixflow.outdir import locked, prepare_resumable

    base = _base(spec.scenario, spec.demand_scale)
    model_base = None if spec.controller_model is None else _base(spec.controller_model, spec.demand_scale)
    out = Path(spec.out)
    all_cases = cases(spec, base, model_base)
    rows: dict[str, dict] = {}
    with locked(out):
        prepare_resumable(out)
        _remove_outputs(out)  # written anew at the end: none of an earlier sweep's (other keys, say) may stay
        mark_incomplete(out, "mixflow sweep")
        runs = out / "runs"
        runs.mkdir(exist_ok=True)
        todo = []
        for c in all_cases:
            f = runs / f"{c.fingerprint}.json"
            if f.exists():
                try:
                    row = json.loads(f.read_text())
                except ValueError:
                    row = {}
                if seal_holds(row, runs):  # as written (its records too): an edited row is a run to do again
                    rows[c.fingerprint] = row
                    continue
            todo.append(c)
        groups: dict[str, list[Case]] = {}  # the runs to do, and the cases each one answers
        for c in todo:
            groups.setdefault(_work(c, spec), []).append(c)
        same = f", {len(todo) - len(groups)} of them the same run as another" if len(groups) < len(todo) else ""
        log(f"sweep: {len(all_cases)} runs, {len(all_cases) - len(todo)} finished before, {len(todo)} to do{same} "
            f"({spec.executor}, {spec.jobs} workers)")  # fmt: skip
        t0 = time.perf_counter()
        if todo:
            import multiprocessing

            from mixflow import procs
            from mixflow.executors import open_executor

            with open_executor(
                spec.executor,
                spec.jobs,
                tasks=len(groups),
                initializer=procs.worker_init,
                mp_context=multiprocessing.get_context("spawn"),
                kernels=_kernels(groups.values(), spec.plant),
            ) as submit:
                futs = {
                    submit(run_case, g[0].data, g[0].model_data, g[0].policy, g[0].seed, spec.plant, spec.sumo_mode): g
                    for g in groups.values()
                }
                n = 0
                for fut in as_completed(futs):
                    result, arrays = fut.result()
                    for c in futs[fut]:
                        n += 1
                        row = {
                            "policy": c.policy,
                            "seed": c.seed,
                            "plant": spec.plant,
                            **{k: v for k, v in c.params},
                            **result,
                            "fingerprint": c.fingerprint,
                        }
                        files = []
                        if arrays is not None:  # each run's time series and controls, to plot or explain its row
                            with atomic_path(runs / f"{c.fingerprint}.npz") as tmp:
                                with open(tmp, "wb") as fh:
                                    np.savez_compressed(fh, **arrays)
                            files = [runs / f"{c.fingerprint}.npz"]
                        row = sealed(row, files)
                        write_json(runs / f"{c.fingerprint}.json", row)
                        rows[c.fingerprint] = row
                        what = f"error {row['error']}" if row["error"] else f"TTS {row['tts_veh_h']:.0f} veh h"
                        log(f"  [{n}/{len(todo)}] {c.policy} seed {c.seed} {dict(c.params)}: {what}, "
                            f"{row['wall_s']:.1f} s")  # fmt: skip
        wall = time.perf_counter() - t0
        ordered = [rows[c.fingerprint] for c in all_cases]
        wrote = _write_table(out, ordered)
        wrote += _figures(out, spec, ordered)
        from mixflow.outdir import MANIFEST, command_line, write_folder_manifest

        files = write_folder_manifest(
            out,
            command=command_line(),
            extra={"scenario": spec.scenario, "runs": [c.fingerprint for c in all_cases]},
            leave_out=(INCOMPLETE,),
        )  # last: every file the folder holds, each run's record under runs/ included
        (out / INCOMPLETE).unlink()
    n_records = sum(1 for f in files if f.startswith("runs/") and f.endswith(".json"))
    n_series = sum(1 for f in files if f.startswith("runs/") and f.endswith(".npz"))
    runs_line = f"runs/ ({n_records} run record{'s' * (n_records != 1)}; {n_series} with time series)"
    shown = ", ".join([*wrote, runs_line, MANIFEST])
    log(f"sweep: {len(todo)} runs ({len(groups)} computed) in {wall:.1f} s; wrote {spec.out.rstrip('/')}/: {shown}")
    return ordered


INCOMPLETE = "INCOMPLETE"
#: the files of a sweep's folder besides runs/ (sweep_*.png: one per key, and sweep_gains.png)
_TOP = ("runs.csv", "runs.parquet", "sweep_gains.md", "sweep_paired.md", "manifest.json")


def _remove_outputs(out: Path) -> None:
    for name in _TOP:
        (out / name).unlink(missing_ok=True)
    for f in out.glob("sweep_*.png"):
        f.unlink()


def _write_table(out: Path, rows: list[dict]) -> list[str]:
    """``runs.csv`` (and ``runs.parquet`` where pyarrow is installed); the names written."""
    import importlib.util

    import pandas as pd

    from mixflow.io import atomic_path, write_text

    df = pd.DataFrame(rows)
    write_text(out / "runs.csv", df.to_csv(index=False))
    if importlib.util.find_spec("pyarrow") is None:
        return ["runs.csv"]
    with atomic_path(out / "runs.parquet") as tmp:
        df.to_parquet(tmp, index=False)
    return ["runs.csv", "runs.parquet"]


def _figures(out: Path, spec: SweepSpec, rows: list[dict]) -> list[str]:
    """``sweep_KEY.png`` per key (:func:`key_figure`) and, for two keys and policies, the gain maps; the names
    written."""
    import pandas as pd

    from mixflow.plotting import save_figure

    df = pd.DataFrame(rows)
    if "tts_veh_h" not in df:  # every run failed: nothing to draw
        return []
    wrote = []
    for key, _ in spec.grid:
        fig = key_figure(spec, df, key)
        if fig is None:
            continue
        name = f"sweep_{key.replace('.', '_').replace(':', '_')}.png"
        save_figure(fig, out / name)
        wrote.append(name)
    if len(spec.grid) == 2 and len(spec.policies) >= 2:
        wrote += _gain_maps(out, spec, df[df["error"] == ""])
    if spec.seeds >= 2 and len(spec.policies) >= 2:
        from mixflow.io import write_text

        write_text(out / "sweep_paired.md", paired_table(spec, df[df["error"] == ""]))
        wrote.append("sweep_paired.md")
    return wrote


def paired_table(spec: SweepSpec, df) -> str:
    """Markdown: for every combination of the grid, each policy's TTS against the first policy's, paired by
    seed (mixflow.experiments.gains: the mean change and its 95% interval over the seeds both ran), and
    whether the interval excludes 0."""
    from mixflow.experiments.gains import paired_gain

    keys = [k for k, _ in spec.grid]
    base = spec.policies[0]
    lines = [
        f"TTS change against {base.upper()}, paired by seed over {spec.seeds} seeds: the mean and its 95% confidence "
        "interval (Student's t); resolved: the interval excludes 0\n",
        "| " + " | ".join([*keys, "policy", "seeds", "TTS (veh h), mean", f"vs {base.upper()}", "resolved"]) + " |",
        "|---" * (len(keys) + 5) + "|",
    ]
    groups = df.groupby(keys, sort=False) if keys else [((), df)]
    for values, g in groups:
        values = values if isinstance(values, tuple) else (values,)
        ref = {int(r.seed): float(r.tts_veh_h) for r in g[g["policy"] == base].itertuples()}
        for pol in spec.policies[1:]:
            got = {int(r.seed): float(r.tts_veh_h) for r in g[g["policy"] == pol].itertuples()}
            if not (set(ref) & set(got)):
                continue
            pg = paired_gain(ref, got)
            cells = [_fmt(v) for v in values] + [pol, str(pg.n), f"{pg.policy_mean:,.0f}", pg.text()]
            lines.append("| " + " | ".join([*cells, "yes" if pg.resolved else "no"]) + " |")
    return "\n".join(lines) + "\n"


#: the unit of a scenario key, by how its name ends (the scenario's keys carry their units)
_UNITS = (
    ("_veh_km", "veh/km"),
    ("_veh_h", "veh/h"),
    ("_veh_s", "veh/s"),
    ("_m_s", "m/s"),
    ("_kmh", "km/h"),
    ("_per_min", "1/min"),
    ("_per_s", "1/s"),
    ("_per_veh", "1/veh"),
    ("_veh", "veh"),
    ("_s", "s"),
    ("_m", "m"),
)
_DIMENSIONLESS = {
    "compliance": "share of drivers, 0–1",
    "xi": "–",
    "gamma": "–",
    "noise_cv": "coefficient of variation, –",
    "tolerance": "–",
    "u_min": "–",
}
_COUNTS = {"particles", "iterations", "patience", "cells", "grid", "arterial_lanes", "max_per_od", "seed"}


def axis_label(key: str) -> str:
    """The x-axis label of grid key ``key``, with its unit: ``regions.SR1.critical_accumulation_veh (veh)``,
    ``demand.scale (× the scenario's demand)``; ``plant:`` / ``controller:`` keys say whose."""
    whose = ""
    for prefix, what in ((PLANT_ONLY, "plant only"), (CONTROLLER_ONLY, "controller's model only")):
        if key.startswith(prefix):
            key, whose = key[len(prefix) :], f"; {what}"
    if key.endswith("*"):
        return f"{key} (× the scenario's value{whose})"
    if key == "demand.scale":
        return f"demand.scale (× the scenario's demand{whose})"
    last = key.rsplit(".", 1)[-1]
    unit = _DIMENSIONLESS.get(last) or ("count" if last in _COUNTS else None)
    if unit is None:
        unit = next((u for suffix, u in _UNITS if last.endswith(suffix)), None)
    if unit is None:
        return f"{key} ({whose[2:]})" if whose else key
    return f"{key} ({unit}{whose})"


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "<", ">", "h")
_READOUT_MAX = 8  # values of a key up to which the figure has a table of them


def key_figure(spec: SweepSpec, df, key: str):
    """TTS against the values of grid key ``key`` (a matplotlib figure; None where no run succeeded): one series
    per policy, a marker at each value swept (the mean over the seeds and the other keys' values, with their
    range as a bar where there is more than one run), joined by a thin dotted line only where there are three or
    more numeric values (two points joined would show an interpolation nobody measured); values that are not
    numbers are categories, side by side. Up to :data:`_READOUT_MAX` values a table under the plot reads out
    each mean (``failed`` where every run failed)."""
    import textwrap

    import numpy as np
    from matplotlib.ticker import StrMethodFormatter

    from mixflow.plotting import _plt

    ok = df[df["error"] == ""] if "error" in df else df
    if key not in ok or ok["tts_veh_h"].notna().sum() == 0:
        return None
    values = list(dict(spec.grid)[key])
    numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    pos = {v: (float(v) if numeric else float(i)) for i, v in enumerate(values)}
    pols = list(dict.fromkeys([*spec.policies, *ok["policy"]]))
    readout = len(values) <= _READOUT_MAX
    plt = _plt()
    fig = plt.figure(figsize=(6.4, 3.6 + (0.24 * (len(pols) + 1) if readout else 0.0)), layout="constrained")
    if readout:
        gs = fig.add_gridspec(2, 1, height_ratios=[3.4, 0.3 * (len(pols) + 1)])
        ax, tab = fig.add_subplot(gs[0]), fig.add_subplot(gs[1])
    else:
        ax, tab = fig.add_subplot(), None
    # the policies side by side at each value, so that neither their markers nor their bars hide each other
    xs = sorted(set(pos.values()))
    spacing = min(np.diff(xs)) if len(xs) > 1 else (abs(xs[0]) or 1.0)
    dodge = spacing * (min(0.25, 0.6 / len(pols)) if not numeric else min(0.06, 0.24 / len(pols)))
    table, ranged = [], False
    for i, pol in enumerate(pols):
        colour = f"C{i % 10}"
        g = ok[ok["policy"] == pol]
        stats = g.groupby(key, sort=False)["tts_veh_h"].agg(["mean", "min", "max", "count"])
        have = [v for v in values if v in stats.index]
        cells = [f"{stats.loc[v, 'mean']:,.0f}" if v in stats.index else "failed" for v in values]
        table.append(cells)
        label = pol.upper() if have else f"{pol.upper()} (every run failed)"
        if not have:
            ax.plot([], [], ls="none", marker=_MARKERS[i % len(_MARKERS)], color=colour, label=label)
            continue
        x = np.array([pos[v] for v in have]) + (i - (len(pols) - 1) / 2) * dodge
        mean = stats.loc[have, "mean"].to_numpy(float)
        lo, hi = stats.loc[have, "min"].to_numpy(float), stats.loc[have, "max"].to_numpy(float)
        joined = numeric and len(have) >= 3
        ax.plot(x, mean, ls=":" if joined else "none", lw=0.8, color=colour, marker=_MARKERS[i % len(_MARKERS)],
                ms=8, mec="white", mew=0.8, label=label, zorder=3)  # fmt: skip
        if (hi > lo).any():  # seeds or other keys' values that differ
            ranged = True
            ax.errorbar(x, mean, yerr=[mean - lo, hi - mean], fmt="none", ecolor=colour, elinewidth=1.0, capsize=3)
    ax.set_xlabel(axis_label(key))
    ax.set_ylabel("TTS (veh h)")
    ax.ticklabel_format(axis="y", style="plain", useOffset=False)
    measured = [v for v in values if v in set(ok[key])]  # a value whose runs all failed is in the table only
    if not numeric or len(measured) <= 12:
        ax.set_xticks([pos[v] for v in measured], [_fmt(v) for v in measured])
    ax.margins(x=0.18 if len(values) <= 3 else 0.06, y=0.15)
    if not numeric:
        ax.set_xlim(-0.5, len(values) - 0.5)
    elif len(values) == 1:
        half = 0.5 * abs(pos[values[0]]) or 0.5
        ax.set_xlim(pos[values[0]] - half, pos[values[0]] + half)
    ax.grid(axis="y", lw=0.4, alpha=0.5)
    span = float(ok["tts_veh_h"].max() - ok["tts_veh_h"].min())
    if span >= 10.0:  # thousands separated; a smaller span keeps the plain labels' decimals
        ax.yaxis.set_major_formatter(StrMethodFormatter("{x:,.0f}"))
    others = [k for k, _ in spec.grid if k != key]
    what = ([f"{spec.seeds} seeds"] if spec.seeds > 1 else []) + [f"every {k}" for k in others]
    title = f"TTS against {key}: " + (f"mean over {' and '.join(what)}" if what else "one run per value")
    title += "; bars: their range" if ranged else ""
    title += "; failed runs left out" if len(ok) < len(df) else ""
    ax.set_title(textwrap.fill(title, 100), fontsize=8.5, loc="left")
    ax.legend(fontsize=8, title="policy", title_fontsize=8)
    if tab is not None:
        tab.axis("off")
        t = tab.table(
            cellText=table,
            rowLabels=[p.upper() for p in pols],
            colLabels=[_fmt(v) for v in values],
            loc="center",
            cellLoc="center",
        )
        t.auto_set_font_size(False)
        t.set_fontsize(8)
        for i in range(len(pols)):
            t[i + 1, -1].get_text().set_color(f"C{i % 10}")
        tab.set_title(f"TTS (veh h) at each value of {key}", fontsize=8, loc="left")
    return fig


def gain_tables(spec: SweepSpec, df) -> list[tuple[str, str, object]]:
    """For a two-key grid: (policy, baseline, table) per comparison -- each policy after the first against the
    first, and the last against the second where there are three or more (CGC against NCGC in
    ``--policy ngnc,ncgc,cgc``). A table is the mean TTS change in percent over the seeds, the first key
    down, the second across (NaN where a run failed)."""
    import pandas as pd

    (k1, v1), (k2, v2) = spec.grid
    pols = list(spec.policies)
    pairs = [(p, pols[0]) for p in pols[1:]]
    if len(pols) >= 3:
        pairs.append((pols[-1], pols[1]))
    mean = df.groupby(["policy", k1, k2])["tts_veh_h"].mean() if len(df) else pd.Series(dtype=float)
    out = []
    for pol, base in pairs:
        t = pd.DataFrame(index=pd.Index(v1, name=k1), columns=pd.Index(v2, name=k2), dtype=float)
        for a in v1:
            for b in v2:
                try:
                    t.loc[a, b] = 100.0 * (mean[(pol, a, b)] / mean[(base, a, b)] - 1.0)
                except KeyError:
                    pass
        out.append((pol, base, t))
    return out


def _fmt(x) -> str:
    return f"{x:g}" if isinstance(x, int | float) and not isinstance(x, bool) else str(x)


def _gain_maps(out: Path, spec: SweepSpec, df) -> list[str]:
    """``sweep_gains.png`` (a heat map per comparison of :func:`gain_tables`) and ``sweep_gains.md``."""
    import numpy as np

    from mixflow.io import write_text
    from mixflow.plotting import _plt, save_figure

    tables = gain_tables(spec, df)
    (k1, _), (k2, _) = spec.grid
    md = [f"TTS change (%), mean over {spec.seeds} seed(s): {k1} down, {k2} across\n"]
    plt = _plt()
    fig, axes = plt.subplots(1, len(tables), figsize=(5.0 * len(tables), 3.6), squeeze=False, layout="constrained")
    for ax, (pol, base, t) in zip(axes[0], tables, strict=True):
        vals = t.to_numpy(float)
        lim = np.nanmax(np.abs(vals)) if np.isfinite(vals).any() else 1.0
        im = ax.imshow(vals, cmap="RdBu_r", vmin=-lim, vmax=lim, origin="lower", aspect="auto")
        ax.set_xticks(range(t.shape[1]), [_fmt(x) for x in t.columns])
        ax.set_yticks(range(t.shape[0]), [_fmt(x) for x in t.index])
        for i in range(t.shape[0]):
            for j in range(t.shape[1]):
                if np.isfinite(vals[i, j]):
                    ax.text(j, i, f"{vals[i, j]:+.1f}", ha="center", va="center", fontsize=7)
        ax.set(xlabel=k2, ylabel=k1, title=f"{pol.upper()} vs {base.upper()}: TTS change (%)")
        fig.colorbar(im, ax=ax, shrink=0.8)
        md.append(f"\n**{pol.upper()} vs {base.upper()}**\n")
        md.append("| " + k1 + " \\ " + k2 + " | " + " | ".join(_fmt(x) for x in t.columns) + " |")
        md.append("|---" * (t.shape[1] + 1) + "|")
        for a, row in zip(t.index, vals, strict=True):
            cells = " | ".join(f"{x:+.1f}" if np.isfinite(x) else "–" for x in row)
            md.append(f"| {_fmt(a)} | {cells} |")
    save_figure(fig, out / "sweep_gains.png")
    write_text(out / "sweep_gains.md", "\n".join(md) + "\n")
    return ["sweep_gains.md", "sweep_gains.png"]
