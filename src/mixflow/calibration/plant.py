"""The controller's model calibrated to a scenario's own SUMO network (``mixflow calibrate --network``).

:mod:`mixflow.calibration.pipeline` calibrates on the paper's Section III-C network. A controller tested in
SUMO (:class:`mixflow.plants.sumo.SumoPlant`) plans on the macroscopic model of the network it controls,
so that model is calibrated here on the network the scenario generates
(:func:`mixflow.plants.sumo.network.build_network`), from uncontrolled (NGNC) closed-loop runs of the
SUMO plant at several demand scales:

* **eq. (13) per region, as the model uses it**: the model lets a region's vehicles leave at
  G = sum over legs of n^y v(n) / L^y (eqs. (14)-(18)), so v is fitted to what makes the measured
  completions come out: every control step T_c gives one point, the region's mean accumulation n and
  v_G = G / sum_y (n^y / L^y), G its measured completion flow (trips ended, boundary crossings and on-ramp
  entries, M + F of Section III-C), n^y its vehicles on each route leg and L^y the leg's calibrated
  trip length; fitted with :func:`mixflow.calibration.stats.fit_mfd` over the points of all runs: v_f
  and n_cr, with the scenario's xi and gamma kept (eq. (13)'s shape; xi and n_cr are not separately
  identifiable), or with ``free_shape`` v_f, gamma and n_cr (xi = 1 / gamma, n_cr the production peak),
  or with ``n_cr`` given v_f, xi and gamma. The space-mean speed P / n (P the sum of the
  vehicles' speeds) is fitted too and reported (``mfd_space_mean_speed``), not used: in SUMO's
  mesoscopic mode it hardly falls as a region jams (vehicles move at the segments' speeds between
  queues at the junctions), while the completions collapse.
* **average trip lengths per path type** (eqs. (14)-(17)): for each region and path type
  (``interior_interior``, ``boundary_onramp``, ...), the mean length of the legs of that type that ended
  in the run (a trip's end, a boundary crossing, an on-ramp entry), measured along each vehicle's SUMO
  route (its streets and boundary halves in the region; the first and last street counted half where
  the trip starts or ends at a random point of it; junction-internal lanes not counted). Only vehicles
  that departed in the run count (not those placed mid-leg at t = 0). A path type with fewer than
  ``min_legs`` ended legs keeps the scenario's value (and says so).
* n_max, c_max, the expressways and the behaviour stay as the scenario has them.

The calibrated scenario is then checked on **held-out** NGNC runs (other scales and seeds: each of
``holdout_scales`` with ``holdout_seeds`` SUMO seeds from seed + 1000): the model (calibrated, and the scenario
as it was) against SUMO, as the NRMSE of each region's accumulation and each expressway's vehicles (RMSE over
the run / SUMO's mean), in ``model_vs_sumo.json``: every held-out run under ``held_out``, the worst per region
and expressway under ``nrmse_worst``, and the first held-out run's at the top (the one the figure draws).

Every run is kept in the study's run store (:class:`mixflow.experiments.runs.RunStore`: ``runs/NAME/``, its
summary and its series and measurements); a rerun with the same ``out`` skips the finished ones. The folder
ends with ``manifest.json``, written last: every file it holds (``runs/`` included) and the command.
"""

from __future__ import annotations

import copy
import re
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import uniform_filter1d

from mixflow.calibration.speeds import fit_speeds, ngnc_run
from mixflow.scenario.edit import scale_demand_and_initial

__all__ = ["PlantCalibrationOptions", "calibrate_to_plant", "holdout_run_name", "nrmse"]

DEFAULT_SCALES = (0.25, 0.35, 0.45)
DEFAULT_HOLDOUT = 0.4
MIN_LEGS = 50


@dataclass(frozen=True)
class PlantCalibrationOptions:
    """What ``mixflow calibrate --network`` was asked (see the module docstring)."""

    scenario: Path
    out: Path
    overrides: tuple[tuple[str, object], ...] = ()  # (dotted key, value), applied to the scenario in order
    scales: tuple[float, ...] = DEFAULT_SCALES
    holdout_scales: tuple[float, ...] = (DEFAULT_HOLDOUT,)
    holdout_seeds: int = 1  # held-out runs per scale, SUMO seeds seed + 1000 ..
    seed: int = 0
    mode: str = "meso"
    jobs: int = 2
    executor: str = "processes"  # mixflow.executors
    horizon_s: float | None = None  # None: the scenario's
    n_cr: float | None = None
    free_shape: bool = False  # True: fit xi and gamma too (xi = 1 / gamma); False: keep the scenario's
    mfd_shape: str | None = None  # "exponential" (eq. (13)) or "trapezoid"; None: each region's own
    fit_speeds: bool = False  # True: the expressways' free-flow speeds fitted to SUMO (mixflow.calibration.speeds)
    min_legs: int = MIN_LEGS
    write_as: Path | None = None  # default: out / "calibrated.toml"


def nrmse(model: np.ndarray, sumo: np.ndarray) -> float:
    """RMSE of ``model`` against ``sumo`` over SUMO's mean (0 where both are 0)."""
    model, sumo = np.asarray(model, float), np.asarray(sumo, float)
    m = float(np.mean(np.abs(sumo)))
    rmse = float(np.sqrt(np.mean((model - sumo) ** 2)))
    return rmse / m if m > 0 else (0.0 if rmse == 0 else float("inf"))


def _series(spec, records: np.ndarray) -> dict:
    from mixflow.model.records import record_layout

    g = record_layout(spec)[0]
    return {
        "region_acc": records[:, g["region_acc"]],
        "region_G": records[:, g["region_M"]] + records[:, g["region_F"]],
        "exp_acc": records[:, g["exp_acc"]],
        "tts_veh_s": records[:, g["tts"]],
    }


#: the measurements of a run kept as arrays (SumoPlant.measurements), beside its series
_MEASURED = ("production_veh_m_s", "leg_acc", "leg_distance_m", "leg_completions")


def _sumo_run(data: dict, name: str, seed: int, mode: str):
    """Worker: one NGNC run of the SUMO plant with measurements; its summary and arrays."""
    from mixflow.experiments.runs import Outcome
    from mixflow.experiments.worker import RunRequest, execute

    t0 = time.perf_counter()
    run = execute(RunRequest(data, "ngnc", plant_kind="sumo", seed=seed, mode=mode, measure=True))
    res, m, st = run.result, run.measurements, run.sumo
    summary = {
        "name": name,
        "seed": seed,
        "mode": mode,
        "leg_key": m["leg_key"],
        "leg_region": m["leg_region"],
        "sumo": {k: v for k, v in st.items() if k != "departures_by_route"},
        "conservation_error_veh": float(res.conservation_error_veh),
        "wall_s": time.perf_counter() - t0,
    }
    arrays = {"records": res.records, "controls": res.controls, **{k: np.asarray(m[k]) for k in _MEASURED}}
    return Outcome(summary, arrays | _series(run.spec, res.records))


def _run_all(jobs, mode: str, out: Path, n_jobs: int, log, executor: str = "processes") -> list[dict]:
    """The runs ``jobs`` [(name, scenario data, seed)], the finished ones read back from the run store, the others
    in worker processes that end with this one (and their SUMO children with them); each as its summary with
    its series and measurements."""
    from mixflow.experiments.runs import Job, RunStore, fingerprint, run_jobs

    store = RunStore(out)
    summaries, todo = store.pending(
        Job(name, fingerprint(scenarios={"scenario": d}, seed=seed, mode=mode, kind="sumo"), (d, name, seed, mode))
        for name, d, seed in jobs
    )
    for name in summaries:
        log(f"  {name}: done before, kept")

    def on_result(job, outcome) -> None:
        summaries[job.name] = store.save(job.name, outcome.summary, job.fingerprint, outcome.arrays)
        st = outcome.summary["sumo"]
        log(f"  {job.name}: {st['vehicles_generated']} vehicles, {st['trips_completed']} trips completed, "
            f"{st['teleports']} teleports, {outcome.summary['wall_s']:.0f} s")  # fmt: skip

    run_jobs(todo, _sumo_run, on_result, executor=executor, n_jobs=n_jobs)
    return [{**summaries[name], **store.arrays(name)} for name, _, _ in jobs]


def _shape(rd: dict, opts: PlantCalibrationOptions) -> str:
    """The MFD a region is fitted with: ``opts.mfd_shape``, else eq. (13) where its options are given, else the
    region's own."""
    if opts.mfd_shape is not None:
        return opts.mfd_shape
    return "exponential" if (opts.free_shape or opts.n_cr is not None) else rd.get("mfd_shape", "exponential")


def _fit_region(n, v, rd: dict, opts: PlantCalibrationOptions) -> dict:
    """A region's MFD fitted to (n, v): the trapezoid with n_jam above n_max (where eq. (19) stops admitting
    vehicles), or eq. (13) with the scenario's xi and gamma (unless ``free_shape`` or ``n_cr``)."""
    from mixflow.calibration.mfd_shapes import fit_trapezoid
    from mixflow.calibration.stats import fit_mfd

    if _shape(rd, opts) == "trapezoid":
        n_max = float(rd["max_accumulation_veh"])
        return fit_trapezoid(n, v, jam_min=n_max * (1 + 1e-3), ncr_max=n_max * (1 - 1e-3))
    shape = None if (opts.free_shape or opts.n_cr is not None) else (rd.get("xi", 1.0), rd.get("gamma", 1.0))
    return fit_mfd(n, v, n_cr=opts.n_cr, shape=shape).to_dict()


def _fit(data: dict, runs: list[dict], opts: PlantCalibrationOptions) -> dict:
    """Trip lengths per (region, path type), then eq. (13) (or the trapezoid) per region, from the fitting runs."""

    regions = [r["name"] for r in data["regions"]]
    dist: dict[tuple[int, str], float] = {}
    done: dict[tuple[int, str], float] = {}
    for r in runs:
        for lg, key in enumerate(r["leg_key"]):
            k = (int(r["leg_region"][lg]), key)
            dist[k] = dist.get(k, 0.0) + float(r["leg_distance_m"][lg])
            done[k] = done.get(k, 0.0) + float(r["leg_completions"][lg])
    lengths: dict[str, dict] = {}
    use: dict[tuple[int, str], float] = {}
    for (ri, key), dsum in sorted(dist.items()):
        c = done[(ri, key)]
        old = data["regions"][ri].get("trip_lengths_m", {}).get(key)
        row = {"legs_ended": int(c), "scenario_m": old}
        if c >= opts.min_legs:
            row["measured_m"] = dsum / c
            use[(ri, key)] = dsum / c
        else:
            row["kept"] = f"fewer than {opts.min_legs} legs ended"
            if old is not None:
                use[(ri, key)] = float(old)
        lengths.setdefault(regions[ri], {})[key] = row
    spc = max(1, round(float(data["simulation"]["control_step_s"]) / float(data["simulation"]["time_step_s"])))
    fits, speed_fits, points = {}, {}, {}
    for i, name in enumerate(regions):
        n_pts, vg_pts, n_all, v_all = [], [], [], []
        for r in runs:
            n = np.asarray(r["region_acc"], float)[:, i]
            G = np.asarray(r["region_G"], float)[:, i]
            legs = np.flatnonzero(np.asarray(r["leg_region"]) == i)
            inv_L = np.array([1.0 / use.get((i, r["leg_key"][lg]), np.inf) for lg in legs])
            S = np.asarray(r["leg_acc"], float)[:, legs] @ inv_L  # sum_y n^y / L^y (1/s per (m/s))
            m = len(n) // spc * spc
            nb = n[:m].reshape(-1, spc).mean(1)
            Gb = G[:m].reshape(-1, spc).mean(1)
            Sb = S[:m].reshape(-1, spc).mean(1)
            ok = (nb >= 1.0) & (Sb > 0)
            n_pts.append(nb[ok])
            vg_pts.append(Gb[ok] / Sb[ok])
            p = np.asarray(r["production_veh_m_s"], float)[:, i]
            keep = n >= 1.0
            n_all.append(n[keep])
            v_all.append(p[keep] / n[keep])
        rd = data["regions"][i]
        points[name] = (np.concatenate(n_pts), np.concatenate(vg_pts))
        fits[name] = _fit_region(*points[name], rd, opts)
        try:  # for the record only: in meso the speeds may hardly vary
            speed_fits[name] = _fit_region(np.concatenate(n_all), np.concatenate(v_all), rd, opts)
        except ValueError as exc:
            speed_fits[name] = {"error": str(exc)}
    return {"mfd": fits, "mfd_space_mean_speed": speed_fits, "trip_lengths_m": lengths, "points": points}


#: the accumulation bins of the measured production peak (veh), and the fewest control steps a bin needs
PEAK_BIN_VEH = 100.0
PEAK_MIN_POINTS = 5


def measured_peak(n: np.ndarray, v_g: np.ndarray, bin_veh: float = PEAK_BIN_VEH, min_points: int = PEAK_MIN_POINTS):
    """The production peak SUMO shows: the control steps' points (accumulation n, v_G) in bins of ``bin_veh``
    vehicles, each bin with at least ``min_points`` of them as its mean n v_G; the bin of the largest mean, as
    (production veh m/s, mean accumulation veh, points in it), or None where no bin has enough points."""
    n, v_g = np.asarray(n, float), np.asarray(v_g, float)
    if n.size == 0:
        return None
    bins = np.floor(n / bin_veh).astype(int)
    best = None
    for b in np.unique(bins):
        sel = bins == b
        if sel.sum() < min_points:
            continue
        prod = float(np.mean(n[sel] * v_g[sel]))
        if best is None or prod > best[0]:
            best = (prod, float(np.mean(n[sel])), int(sel.sum()))
    return best


def _peaks(data: dict, fit: dict, points: dict) -> dict:
    """Per region: the production peak measured in SUMO (:func:`measured_peak`), the fitted eq. (13)'s and the
    scenario's (its own MFD's, :func:`mixflow.calibration.mfd_shapes.peak`), and measured / scenario."""
    from mixflow.calibration.mfd_shapes import peak

    out = {}
    for r in data["regions"]:
        name = r["name"]
        n_star, p_star = peak(r)
        scen = {"production_veh_m_s": p_star, "accumulation_veh": n_star}
        f = fit["mfd"][name]
        row = {
            "scenario": scen,
            "fitted": {"production_veh_m_s": f["production_peak_veh_m_s"],
                       "accumulation_veh": f["production_peak_accumulation_veh"]},
        }  # fmt: skip
        m = measured_peak(*points[name])
        if m is not None:
            row["measured"] = {"production_veh_m_s": m[0], "accumulation_veh": m[1], "points": m[2]}
            row["measured_over_scenario"] = {
                "production": m[0] / scen["production_veh_m_s"],
                "accumulation": m[1] / scen["accumulation_veh"],
            }
        out[name] = row
    return out


def _calibrated(data: dict, fit: dict) -> dict:
    from mixflow.calibration import mfd_shapes

    d = copy.deepcopy(data)
    for r in d["regions"]:
        mfd_shapes.apply(r, fit["mfd"][r["name"]])
        tl = r.setdefault("trip_lengths_m", {})
        for key, row in fit["trip_lengths_m"].get(r["name"], {}).items():
            if "measured_m" in row:
                tl[key] = round(row["measured_m"], 1)
    return d


def _model_series(data: dict) -> tuple[dict, list[str], list[str]]:
    spec, records = ngnc_run(data)
    return _series(spec, records), list(spec.region_names), list(spec.expressway_names)


def _compare(sumo: dict, model: dict, regions: list[str], exps: list[str]) -> dict:
    s_r, m_r = np.asarray(sumo["region_acc"], float), np.asarray(model["region_acc"], float)
    s_e, m_e = np.asarray(sumo["exp_acc"], float), np.asarray(model["exp_acc"], float)
    out = {name: nrmse(m_r[:, i], s_r[:, i]) for i, name in enumerate(regions)}
    out.update({name: nrmse(m_e[:, i], s_e[:, i]) for i, name in enumerate(exps)})
    return out


def holdout_run_name(scale: float, seed: int, first_seed: int) -> str:
    """The run store's name of a held-out run: the first SUMO seed's without it (as before there were more)."""
    return f"holdout-x{scale:g}" + (f"-s{seed}" if seed != first_seed else "")


#: the moving mean (steps: 5 minutes of 10-s records) SUMO's fluctuations are measured against
NOISE_WINDOW = 30


def _held_out(held: dict, model_cal: dict, model_raw: dict, regions: list[str], exps: list[str]) -> dict:
    """One held-out run against the model, calibrated and as it was: NRMSE, SUMO's means and the TTS."""
    smooth = {k: uniform_filter1d(np.asarray(held[k], float), NOISE_WINDOW, axis=0, mode="nearest")
              for k in ("region_acc", "exp_acc")}  # fmt: skip
    return {
        "nrmse": _compare(held, model_cal, regions, exps),
        # what no deterministic model removes: SUMO's run against its own moving mean (NOISE_WINDOW steps)
        "nrmse_noise_floor": _compare(held, smooth, regions, exps),
        "nrmse_uncalibrated": _compare(held, model_raw, regions, exps),
        "mean_sumo": {
            **{n: float(np.mean(np.asarray(held["region_acc"])[:, i])) for i, n in enumerate(regions)},
            **{n: float(np.mean(np.asarray(held["exp_acc"])[:, i])) for i, n in enumerate(exps)},
        },
        "tts_veh_h": {
            "sumo": float(np.sum(held["tts_veh_s"]) / 3600.0),
            "model_calibrated": float(np.sum(model_cal["tts_veh_s"]) / 3600.0),
            "model_uncalibrated": float(np.sum(model_raw["tts_veh_s"]) / 3600.0),
        },
    }


def calibrate_to_plant(opts: PlantCalibrationOptions, log: Callable[[str], None] = print) -> dict:
    """Run the fitting and held-out SUMO runs, fit, write ``calibration.json``, the calibrated scenario,
    ``model_vs_sumo.json`` and the figures under ``opts.out``; return the calibration dict."""
    import tomli_w

    from mixflow.experiments.runs import mark_incomplete
    from mixflow.io import write_json, write_text

    t0 = time.perf_counter()
    base = base_scenario(opts)
    out = Path(opts.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [
        (f"fit-x{s:g}", scale_demand_and_initial(base, s, opts.horizon_s), opts.seed + i)
        for i, s in enumerate(opts.scales)
    ]
    held_jobs = [  # (name, scenario, SUMO seed, scale); the first seed's name as before: its run is reused
        (holdout_run_name(s, opts.seed + 1000 + j, opts.seed + 1000),
         scale_demand_and_initial(base, s, opts.horizon_s), opts.seed + 1000 + j, s)
        for s in opts.holdout_scales
        for j in range(opts.holdout_seeds)
    ]  # fmt: skip
    jobs += [j[:3] for j in held_jobs]
    for name in (*_OUTPUTS, "calibrated.toml", "manifest.json"):  # none of an earlier run's may stay behind
        (out / name).unlink(missing_ok=True)
    mark_incomplete(out, "mixflow calibrate --network")
    log(f"SUMO ({opts.mode}) runs of {opts.scenario}: demand x {', '.join(f'{s:g}' for s in opts.scales)} to fit, "
        f"x {', '.join(f'{s:g}' for s in opts.holdout_scales)} held out"
        f"{f' ({opts.holdout_seeds} seeds each)' if opts.holdout_seeds > 1 else ''}")  # fmt: skip
    results = _run_all(jobs, opts.mode, out, max(1, opts.jobs), log, opts.executor)
    n_fit = len(opts.scales)
    fit_runs, held_runs = results[:n_fit], results[n_fit:]
    fit = _fit(base, fit_runs, opts)
    points = fit.pop("points")
    fit["mfd_peak"] = _peaks(base, fit, points)
    cal_data = _calibrated(base, fit)
    if opts.fit_speeds:
        cal_data, fit["expressway_speeds"] = fit_speeds(cal_data, fit_runs, opts.scales, opts.horizon_s)
    shapes = {_shape(r, opts) for r in base["regions"]}
    what = "a trapezoidal MFD" if shapes == {"trapezoid"} else "eq. (13)" if shapes == {"exponential"} else "the MFDs"
    what += [" and the trip lengths", ", the trip lengths and the expressways' speeds"][opts.fit_speeds]
    meta = cal_data.setdefault("meta", {})  # named as the file it is written to (--as), else NAME-sumo-MODE
    stem = re.sub(r"[^A-Za-z0-9_.\-]", "_", Path(opts.write_as).stem)[:64] if opts.write_as is not None else ""
    meta["name"] = stem or f"{base['meta']['name']}-sumo-{opts.mode}"
    meta["description"] = (
        f"{meta.get('description', base['meta']['name'])}; {what} calibrated to its SUMO network ({opts.mode}) by "
        "mixflow calibrate --network" + "".join(f", --override {o}" for o in typed_overrides(opts))
    )
    target = Path(opts.write_as) if opts.write_as is not None else out / "calibrated.toml"
    header = (
        f"# {base['meta']['name']} with {what} calibrated to its SUMO network ({opts.mode}),\n"
        f"# by `mixflow calibrate --network` (demand x {', '.join(f'{s:g}' for s in opts.scales)}, seed {opts.seed})\n"
        + "".join(f"# with --override {o}\n" for o in typed_overrides(opts))
    )
    load_check = _check_scenario(cal_data)
    write_text(target, header + tomli_w.dumps(cal_data))
    models = {}  # per held-out scale: the model's series, calibrated and as it was (the same for every seed)
    for s in opts.holdout_scales:
        cal_s, regions, exps = _model_series(scale_demand_and_initial(cal_data, s, opts.horizon_s))
        models[s] = (cal_s, _model_series(scale_demand_and_initial(base, s, opts.horizon_s))[0])
    each = [_held_out(h, *models[j[3]], regions, exps) | {"scale": j[3], "seed": j[2]}
            for h, j in zip(held_runs, held_jobs, strict=True)]  # fmt: skip
    first = each[0]
    comparison = {
        "holdout": {"scale": first["scale"], "seed": first["seed"], "mode": opts.mode},
        **{k: v for k, v in first.items() if k not in ("scale", "seed")},
        "held_out": each,
        "nrmse_worst": {n: max(e["nrmse"][n] for e in each) for n in first["nrmse"]},
    }
    write_json(out / "model_vs_sumo.json", comparison)
    held, (model_cal, model_raw) = held_runs[0], models[held_jobs[0][3]]
    cal = {
        "scenario": str(opts.scenario),
        "overrides": typed_overrides(opts),
        "mode": opts.mode,
        "scales": list(opts.scales),
        "seed": opts.seed,
        "runs": [{k: r[k] for k in ("name", "seed", "sumo", "conservation_error_veh", "wall_s")} for r in results],
        **fit,
        "calibrated_scenario": str(target),
        "scenario_warnings": load_check,
        "wall_s": time.perf_counter() - t0,
    }
    write_json(out / "calibration.json", cal)
    from mixflow.calibration.plots import plant_figures

    plant_figures(out, base, points, fit, held, model_cal, model_raw, regions, exps)
    from mixflow.outdir import command_line, write_folder_manifest

    # last: every file the folder holds (the outputs, calibrated.toml where --as leaves it there, runs/)
    write_folder_manifest(
        out, command=command_line(), extra={"runs": [r["name"] for r in results]}, leave_out=("INCOMPLETE",)
    )
    (out / "INCOMPLETE").unlink()
    return cal


_OUTPUTS = ("calibration.json", "model_vs_sumo.json", "mfd_fit.png", "model_vs_sumo.png")


def typed_overrides(opts: PlantCalibrationOptions) -> list[str]:
    """``opts.overrides`` as ``KEY=VALUE`` (the value in TOML), for the calibration's records."""
    import tomli_w

    return [f"{k}={tomli_w.dumps({'v': v})[4:].strip()}" for k, v in opts.overrides]


def base_scenario(opts: PlantCalibrationOptions) -> dict:
    """The scenario calibrated: ``opts.scenario`` with ``opts.overrides`` (a design of its SUMO network such as
    ``plant.sumo.grid=7``, or any key) applied and validated again, as ``--override`` does elsewhere
    (:func:`mixflow.scenario.edit.with_settings`)."""
    from mixflow.scenario import load_scenario, scenario_to_dict
    from mixflow.scenario.edit import with_settings

    return with_settings(scenario_to_dict(load_scenario(opts.scenario)), opts.overrides, source=str(opts.scenario))


def _check_scenario(data: dict) -> list[str]:
    """The calibrated scenario's warnings; ValueError (one line) where the fit made it invalid."""
    from mixflow.errors import ScenarioError
    from mixflow.scenario import parse_scenario

    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        try:
            parse_scenario(copy.deepcopy(data), source="the calibrated scenario")
        except ScenarioError as exc:
            first = str(exc).splitlines()[0]
            raise ValueError(
                f"{first} (the fitting runs probably stayed far below congestion, so eq. (13) was extrapolated: "
                "add larger --scales)"
            ) from None
    return [str(x.message) for x in w]
