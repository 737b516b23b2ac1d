"""The case study with SUMO as the plant: ``mixflow reproduce --plant sumo``.

Each policy (NGNC, ALINEA, PI perimeter, NCGC, CGC) runs in closed loop on the scenario's SUMO network
(:class:`mixflow.plants.sumo.SumoPlant`) with each SUMO seed and each of the ``route_choices`` of the drivers
who do not follow guidance (``[plant.sumo] route_choice``: ``instantaneous``, ``experienced``, ``sumo``; by
default the scenario's own); the MPC plans on ``controller_model`` (by default the scenario itself; normally
the scenario calibrated to the SUMO network by ``mixflow calibrate --network``) and estimates its state from
SUMO's measurements. Beside each, the same policy on the model plant of the controller's model: what the
macroscopic model promised.

A seed is SUMO's: the MPC's swarm is seeded by the scenario's ``control.mpc.seed`` in every run, so that
what varies between the seeds is the plant. Every gain is paired by seed (:mod:`mixflow.experiments.gains`):
against NGNC with the same drivers, and against the strongest baseline, the uncontrolled run (NGNC under one
of the route choices) with the lowest mean TTS.

``demand_scale`` scales the demand and the initial load of both the plant's and the controller's scenario
(:func:`mixflow.scenario.edit.scale_demand_and_initial`): the generated SUMO network passes less traffic than
the paper's MFDs assume (see the README), so the paper's own demand jams it for every policy.

Every run is written to ``OUT/runs/NAME/`` (``summary.json`` last, with a fingerprint of its inputs); a
rerun skips the finished ones. Writes ``sumo-tables.md``, ``sumo-tables.csv``, ``summaries.json`` and
``sumo_accumulation.png``.
"""

from __future__ import annotations

import json
import time
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from mixflow.experiments.worker import compile_quietly
from mixflow.plants.route_times import ROUTE_CHOICES  # [plant.sumo] route_choice

__all__ = ["ROUTE_CHOICES", "SUMO_POLICIES", "SumoStudy", "run_sumo_study", "strongest_baseline", "sumo_tables"]

SUMO_POLICIES = ("ngnc", "alinea", "perimeter", "ncgc", "cgc")
_DRIVERS = {
    "instantaneous": "instantaneous route times",
    "experienced": "experienced route times",
    "sumo": "SUMO's rerouting",
}


@dataclass(frozen=True)
class SumoStudy:
    scenario: str
    out: str
    controller_model: str | None = None
    demand_scale: float = 1.0
    seeds: tuple[int, ...] = (0, 1)
    policies: tuple[str, ...] = SUMO_POLICIES
    route_choices: tuple[str, ...] | None = None  # None: the scenario's [plant.sumo] route_choice
    mode: str = "meso"
    estimator: str = "measured"
    horizon_s: float | None = None
    particles: int | None = None  # MPC swarm override (quick runs)
    iterations: int | None = None
    jobs: int = 2
    executor: str = "processes"  # mixflow.executors


def _data(path: str, scale: float, horizon_s: float | None, study: SumoStudy) -> dict:
    from mixflow.scenario import load_scenario, scenario_to_dict
    from mixflow.scenario.edit import scale_demand_and_initial

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = scale_demand_and_initial(scenario_to_dict(load_scenario(path)), scale, horizon_s)
    if study.particles is not None:
        d["control"]["mpc"]["particles"] = study.particles
    if study.iterations is not None:
        d["control"]["mpc"]["iterations"] = study.iterations
    return d


def _fp(*, plant: dict, model: dict, **inputs) -> str:
    from mixflow.experiments.runs import fingerprint

    return fingerprint(scenarios={"plant": plant, "model": model}, **inputs)


def route_choices(plant_data: dict, study: SumoStudy) -> tuple[str, ...]:
    """The route choices the study runs: ``study.route_choices``, or the plant scenario's own."""
    if study.route_choices:
        return tuple(study.route_choices)
    from mixflow.scenario import SumoConfig

    return (((plant_data.get("plant") or {}).get("sumo") or {}).get("route_choice", SumoConfig().route_choice),)


def plant_variants(plant_data: dict, study: SumoStudy) -> dict[str, dict]:
    """route choice -> the plant's scenario data with ``[plant.sumo] route_choice`` set to it."""
    out = {}
    for rc in route_choices(plant_data, study):
        d = json.loads(json.dumps(plant_data))
        d.setdefault("plant", {}).setdefault("sumo", {})["route_choice"] = rc
        out[rc] = d
    return out


def run_name(policy: str, route_choice: str | None, seed: int | None) -> str:
    """A run's folder under ``OUT/runs``: ``model-cgc`` (the model plant), ``sumo-cgc-experienced-s3``."""
    return f"model-{policy}" if seed is None else f"sumo-{policy}-{route_choice}-s{seed}"


def _one(plant_data: dict, model_data: dict, policy_name: str, seed: int | None, study: dict, name: str):
    """Worker: one closed-loop run (SUMO with ``seed``, or the model plant where ``seed`` is None), through
    :func:`mixflow.experiments.worker.execute`; its summary and arrays."""
    from mixflow.experiments.runs import Outcome
    from mixflow.experiments.worker import RunRequest, execute

    t0 = time.perf_counter()
    # the MPC's settings, its swarm's seed among them, are the plant scenario's [control.mpc]
    # (mixflow.control.factory): every run's swarm draws the same numbers, the seeds vary SUMO
    if seed is None:  # the model plant: the controller's model as the plant
        req = RunRequest(model_data, policy_name)
    else:
        req = RunRequest(plant_data, policy_name, model_data, "sumo", seed, study["mode"], estimator=study["estimator"])
    run = execute(req)
    res, spec = run.result, run.spec
    summary = res.summary()
    summary["expressway_density_veh_km"] = _densities(spec, res.records)
    summary["run"] = name
    summary["wall_s"] = time.perf_counter() - t0
    return Outcome(summary, {"records": res.records, "controls": res.controls})


def _densities(spec, records: np.ndarray) -> dict:
    """Per expressway direction: the mean cell density and its 99th percentile over cells and steps (veh/km)."""
    from mixflow.model.records import record_layout

    g = record_layout(spec)[0]
    k = records[:, g["density"]]
    out = {}
    for e, name in enumerate(spec.expressway_names):
        ke = k[:, np.asarray(spec.arrays.g_exp) == e]
        out[name] = {"mean": float(ke.mean()), "p99": float(np.percentile(ke, 99)), "max": float(ke.max())}
    return out


def run_sumo_study(study: SumoStudy, log=print) -> dict:
    """Run (or resume) every run of ``study``; write the tables and the figure; return the summaries."""
    from mixflow.experiments.runs import Job, RunStore

    out = Path(study.out)
    store = RunStore(out)
    plant_data = _data(study.scenario, study.demand_scale, study.horizon_s, study)
    model_data = _data(study.controller_model or study.scenario, study.demand_scale, study.horizon_s, study)
    compile_quietly(plant_data, study.scenario)
    compile_quietly(model_data, study.controller_model or study.scenario)
    variants = plant_variants(plant_data, study)
    sd = asdict(study)
    from mixflow.model.compiled import needed

    jobs, kernels = [], {}
    particles = model_data["control"]["mpc"]["particles"]
    for pol in study.policies:
        runs = [(None, None, plant_data)] + [(rc, s, variants[rc]) for rc in variants for s in study.seeds]
        for rc, seed, data in runs:
            name = run_name(pol, rc, seed)
            fp = _fp(plant=data, model=model_data, policy=pol, seed=seed, mode=study.mode, est=study.estimator)
            jobs.append(Job(name, fp, (data, model_data, pol, seed, sd, name)))
            kernels[name] = needed(pol, particles, "model" if seed is None else "sumo")  # (None: the model plant)
    summaries, todo = store.pending(jobs)  # (edited or replaced: done again)
    log(f"reproduce --plant sumo: {len(todo)} runs to do, {len(summaries)} finished before")
    from mixflow.outdir import locked, prepare_resumable

    with locked(out):
        prepare_resumable(out)
        _run(todo, summaries, study, store, log, plant_data, set().union(*(kernels[j.name] for j in todo)))
    return summaries


_OUTPUTS = ("sumo-tables.md", "sumo-tables.csv", "summaries.json", "sumo_accumulation.png")


def _run(todo, summaries, study, store, log, plant_data: dict, kernels: set) -> None:
    from mixflow.experiments.runs import mark_incomplete, run_jobs
    from mixflow.io import write_json, write_text
    from mixflow.outdir import command_line, write_folder_manifest

    out = store.folder
    for name in (*_OUTPUTS, "manifest.json"):
        (out / name).unlink(missing_ok=True)
    mark_incomplete(out, "mixflow reproduce --plant sumo")

    def on_result(job, outcome) -> None:
        s = summaries[job.name] = store.save(job.name, outcome.summary, job.fingerprint, outcome.arrays)
        log(f"  {job.name}: TTS {s['tts_veh_h']:.0f} veh h, {s['wall_s']:.0f} s")

    # workers (and their SUMO children) end with this process, Ctrl-C included
    run_jobs(todo, _one, on_result, executor=study.executor, n_jobs=study.jobs, kernels=kernels)
    write_json(out / "summaries.json", summaries)
    rcs = route_choices(plant_data, study)
    md, csv = sumo_tables(summaries, study, rcs)
    write_text(out / "sumo-tables.md", md)
    write_text(out / "sumo-tables.csv", csv)
    _figure(out, study, plant_data, strongest_baseline(summaries, study, rcs) or rcs[0])
    # every file the folder holds (the runs' records too), written last; INCOMPLETE goes right after it
    write_folder_manifest(out, command=command_line(), extra={"runs": sorted(summaries)}, leave_out=("INCOMPLETE",))
    (out / "INCOMPLETE").unlink()


def _row(s: dict) -> dict:
    acc = s["avg_accumulation"]
    su = s.get("sumo", {})
    return {
        "tts_veh_h": s["tts_veh_h"],
        **{f"acc_{k}": v for k, v in acc.items() if k != "total"},
        **{f"k99_{k}": v["p99"] for k, v in s.get("expressway_density_veh_km", {}).items()},
        "trips_completed": su.get("trips_completed"),
        "teleports": su.get("teleports"),
        "never_inserted": su.get("never_inserted"),
        "in_network_at_end": su.get("in_network_at_end"),
        # flow control at work: the share of the time a gate / a meter was below 1, the mean over them
        **{f"{name}_below_1": _mean_share(s, kind) for name, kind in (("gates", "perimeter"), ("meters", "metering"))},
        "wall_s": s.get("wall_s"),
    }


def _mean_share(s: dict, kind: str) -> float | None:
    shares = s.get("share_below_1", {}).get(kind)
    return float(np.mean(list(shares.values()))) if shares else None


def strongest_baseline(summaries: dict, study: SumoStudy, rcs) -> str | None:
    """The route choice under which NGNC's mean TTS over the seeds is lowest (None: no NGNC run)."""
    means = {}
    for rc in rcs:
        tts = _tts_by_seed(summaries, study, "ngnc", rc)
        if tts and len(tts) == len(study.seeds):
            means[rc] = float(np.mean(list(tts.values())))
    return min(means, key=means.get) if means else None


def _tts_by_seed(summaries: dict, study: SumoStudy, pol: str, rc: str) -> dict[int, float]:
    return {s: summaries[n]["tts_veh_h"] for s in study.seeds if (n := run_name(pol, rc, s)) in summaries}


def _model_gain(summaries: dict, pol: str) -> str:
    """The policy's TTS change against NGNC on the model plant ("" for NGNC itself or where a run is missing)."""
    m, ngnc = summaries.get(f"model-{pol}"), summaries.get("model-ngnc")
    if not m or not ngnc or pol == "ngnc":
        return ""
    return f"{100 * (m['tts_veh_h'] / ngnc['tts_veh_h'] - 1):+.1f}%"


def _gain_text(baseline: dict, policy: dict) -> str:
    from mixflow.experiments.gains import paired_gain

    if not baseline or not policy or not (set(baseline) & set(policy)):
        return ""
    pg = paired_gain(baseline, policy)
    return pg.text() + (" *" if pg.resolved else "")


def sumo_tables(summaries: dict, study: SumoStudy, rcs=None) -> tuple[str, str]:
    """(Markdown, CSV): the gains paired by seed (against NGNC with the same drivers and against the strongest
    baseline), then per route choice and policy the SUMO runs (mean over seeds, each seed) beside the model plant."""
    rcs = tuple(rcs or study.route_choices or ())
    if not rcs:  # as the runs' names have it
        rcs = tuple(dict.fromkeys(n.split("-")[2] for n in summaries if n.startswith("sumo-")))
    md = [
        f"# The case study in SUMO ({study.mode}), demand x {study.demand_scale:g}",
        "",
        f"Plant: `{_shown(study.scenario)}`'s network in SUMO; controller's model: "
        f"`{_shown(study.controller_model or study.scenario)}`; "
        f"state estimate: {study.estimator}; seeds {', '.join(map(str, study.seeds))}; the drivers who do not follow "
        f"guidance choose routes by {' / '.join(_DRIVERS.get(r, r) for r in rcs)} ([plant.sumo] route_choice = "
        f"{' / '.join(rcs)}; the column drivers). TTS in veh h, over the "
        "horizon: the vehicles still inside at its end count with their time so far (their number: in network at "
        "end), those waiting for insertion count too. Gains: the mean change over the seeds, paired by seed, with "
        "its 95% confidence interval (Student's t; mixflow.experiments.gains), * where it excludes 0.",
        "",
    ]
    best = strongest_baseline(summaries, study, rcs)
    base = _tts_by_seed(summaries, study, "ngnc", best) if best else {}
    md += [
        "## Gains",
        "",
        (
            f"The strongest baseline: NGNC with {_DRIVERS.get(best, best)}, {np.mean(list(base.values())):,.0f} veh h."
            if best
            else "No NGNC run: no baseline."
        ),
        "",
        "| policy | drivers | TTS in SUMO | vs NGNC, same drivers | vs the strongest baseline | TTS on the model "
        "| vs NGNC on the model |",
        "|---|---|---|---|---|---|---|",
    ]
    for pol in study.policies:
        m, mg = summaries.get(f"model-{pol}"), _model_gain(summaries, pol)
        for rc in rcs:
            tts = _tts_by_seed(summaries, study, pol, rc)
            if not tts:
                continue
            same = _gain_text(_tts_by_seed(summaries, study, "ngnc", rc), tts) if pol != "ngnc" else ""
            strong = _gain_text(base, tts) if not (pol == "ngnc" and rc == best) else "(this)"
            md.append(
                f"| {pol} | {rc} | {_fmt(float(np.mean(list(tts.values()))))} | {same} | {strong} | "
                f"{_fmt(m['tts_veh_h']) if m else '–'} | {mg} |"
            )
    cols = None
    lines_csv = []
    for rc in rcs:
        md += ["", f"## Drivers with {_DRIVERS.get(rc, rc)}", ""]
        ngnc = _tts_by_seed(summaries, study, "ngnc", rc)
        header = False
        for pol in study.policies:
            by_seed = [(s, summaries.get(run_name(pol, rc, s))) for s in study.seeds]
            by_seed = [(s, r) for s, r in by_seed if r]
            if not by_seed:
                continue
            rows = [_row(r) for _, r in by_seed]
            if cols is None:
                cols = list(rows[0])
                lines_csv.append("policy,plant,route_choice,seed," + ",".join(cols))
            if not header:
                md.append("| policy | plant | " + " | ".join(cols) + " | TTS vs NGNC |")
                md.append("|---|---|" + "---|" * (len(cols) + 1))
                header = True
            mean = {k: (float(np.mean([r[k] for r in rows])) if rows[0][k] is not None else None) for k in cols}
            gain = _gain_text(ngnc, {s: r["tts_veh_h"] for s, r in by_seed}) if pol != "ngnc" else ""
            md.append(f"| {pol} | SUMO (mean) | " + " | ".join(_fmt(mean[k]) for k in cols) + f" | {gain} |")
            for (seed, _), row in zip(by_seed, rows, strict=True):
                md.append(f"| | SUMO seed {seed} | " + " | ".join(_fmt(row[k]) for k in cols) + " | |")
                lines_csv.append(f"{pol},sumo,{rc},{seed}," + ",".join(_csv(row[k]) for k in cols))
    if cols is not None:
        md += ["", "## On the model plant (the controller's model as the plant)", ""]
        md.append("| policy | " + " | ".join(cols) + " | TTS vs NGNC |")
        md.append("|---|" + "---|" * (len(cols) + 1))
        for pol in study.policies:
            m = summaries.get(f"model-{pol}")
            if not m:
                continue
            row, g = _row(m), _model_gain(summaries, pol)
            md.append(f"| {pol} | " + " | ".join(_fmt(row.get(k)) for k in cols) + f" | {g} |")
            lines_csv.append(f"{pol},model,,," + ",".join(_csv(row.get(k)) for k in cols))
    return "\n".join(md) + "\n", "\n".join(lines_csv) + "\n"


def _shown(path: str) -> str:
    """``path`` relative to the working directory where it lies under it, a scenario that comes with mixflow by
    its name (tables name no machine paths)."""
    from mixflow.experiments.casestudy import SCENARIOS

    p = Path(path).resolve()
    try:
        return p.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        pass
    if p.parent == SCENARIOS.resolve():
        return p.stem
    return str(path)


def _fmt(v) -> str:
    if v is None:
        return "–"
    return f"{v:,.0f}" if abs(v) >= 10 else f"{v:.2f}"


def _csv(v) -> str:
    return "" if v is None else f"{v:.6g}"


def _figure(out: Path, study: SumoStudy, plant_data: dict, rc: str) -> None:
    """Each policy's accumulations in SUMO, first seed, the drivers choosing routes by ``rc``."""
    from mixflow.model.records import record_layout
    from mixflow.plotting import pyplot, save_figure

    spec = compile_quietly(plant_data, study.scenario)
    g = record_layout(spec)[0]
    names = list(spec.region_names) + list(spec.expressway_names)
    plt = pyplot()
    fig, axes = plt.subplots(1, len(names), figsize=(3.8 * len(names), 3.2), squeeze=False, layout="constrained")
    ts = float(spec.arrays.ts)
    seed = study.seeds[0]
    for j, pol in enumerate(study.policies):
        f = out / "runs" / run_name(pol, rc, seed) / "records.npz"
        if not f.exists():
            continue
        rec = np.load(f)["records"]
        acc = np.concatenate([rec[:, g["region_acc"]], rec[:, g["exp_acc"]]], axis=1)
        t = np.arange(1, len(rec) + 1) * ts / 60.0
        dash = ("-", "--", ":", "-.", (0, (5, 1)))[j % 5]  # policies whose runs coincide stay visible
        for i, ax in enumerate(axes[0]):
            ax.plot(t, acc[:, i], color=f"C{j}", ls=dash, lw=1.1, label=pol)
    for ax, n in zip(axes[0], names, strict=True):
        ax.set(
            title=f"{n} in SUMO, seed {seed}: {'SUMO rerouting' if rc == 'sumo' else rc}",
            xlabel="time (min)",
            ylabel="vehicles",
        )
    axes[0, 0].legend(fontsize=7)
    save_figure(fig, out / "sumo_accumulation.png")
