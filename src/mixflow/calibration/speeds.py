"""The expressways' free-flow speeds calibrated to SUMO runs (``mixflow calibrate --network``).

SUMO's vehicles do not drive the mainline at its signed speed (measured on the paper's network in meso: at the
flows the model reproduces to 2%, SUMO's expressways hold 8-25% more vehicles, its ramps 10-13% more), and a
model that keeps the scenario's speeds misses SUMO's expressway accumulations by that much however well its
regions fit. In free flow a stretch carrying q veh/s at v m/s holds q L / v vehicles, so at the same flows the
ratio of the model's accumulation to SUMO's is that of SUMO's speed to the model's: each round runs the model
(NGNC) on every fitting run's demand and scales each expressway's mainline and ramp free-flow speed by
sum(n_model) / sum(n_SUMO) over the steps where SUMO ran that expressway in free flow (its densest cell and its
ramps' mean density below 0.8 of the scenario's critical densities, chosen once from SUMO's run: a queue in
SUMO, at a merge say, is not a speed) (three rounds; the speed stays within half and twice the
scenario's and within the cells' CFL bound). A merge bottleneck's critical density K_cb scales with 1 / V_f,
keeping C_b / K_cb = V_f as the paper's K_cb = C_b / V_f1 has it. The capacities and jam densities stay.
"""

from __future__ import annotations

import copy

import numpy as np

from mixflow.experiments.worker import compile_quietly
from mixflow.scenario.edit import scale_demand_and_initial

__all__ = ["fit_speeds", "accumulations", "ngnc_run"]

ROUNDS = 3
FREE = 0.8  # a step counts where SUMO's densest cell and its ramps lie below this share of the critical density


def ngnc_run(data: dict):
    """(spec, records) of the model's NGNC run of ``data``."""
    from mixflow.loop import run_policy

    spec = compile_quietly(data, "the scenario being calibrated")
    return spec, run_policy(spec, "ngnc", progress=False).records


def accumulations(spec, records: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mainline vehicles, ramp vehicles, the densest cell's veh/km) per step and expressway [steps, E] of a run
    on ``spec``'s network."""
    from mixflow.model.records import record_layout

    g, cols, _ = record_layout(spec)
    records = np.asarray(records, float)
    dens, names = records[:, g["density"]], list(cols[g["density"]])
    densest = [dens[:, [k for k, c in enumerate(names) if c.startswith(f"density_{e}.")]].max(1)
               for e in spec.expressway_names]  # fmt: skip
    return records[:, g["exp_acc"]], records[:, g["ramp_acc"]], np.stack(densest, axis=1)


def _free_flow(data: dict, acc: tuple) -> np.ndarray:
    """[steps, E]: where a run's expressway and its ramps were in free flow (see the module docstring)."""
    mainline, ramps, densest = acc
    ok = np.ones(densest.shape, bool)
    for i, e in enumerate(data["expressways"]):
        ml, rp = e["mainline"], e["ramps"]
        km = max(1, len(e.get("on_ramps", [])) + len(e.get("off_ramps", []))) * float(rp["length_m"]) / 1000.0
        ok[:, i] = (densest[:, i] < FREE * ml["capacity_veh_h"] / ml["free_flow_speed_kmh"]) & (
            ramps[:, i] / km < FREE * rp["capacity_veh_h"] / rp["free_flow_speed_kmh"]
        )
    return ok


def fit_speeds(data: dict, runs: list[dict], scales, horizon_s: float | None, rounds: int = ROUNDS):
    """``data`` with each expressway's free-flow speeds fitted to the SUMO ``runs`` (their ``records``; run i at
    demand x ``scales[i]``), and a report per expressway: the scenario's and the fitted speeds (km/h), the last
    round's ratio (1 where the fit has converged) and the share of SUMO's steps in free flow it used."""
    out = copy.deepcopy(data)
    ts = float(out["simulation"]["time_step_s"])
    spec = compile_quietly(out, "the scenario being calibrated")  # (the record layout: the same at every scale)
    sumo = [accumulations(spec, r["records"]) for r in runs]
    free = [_free_flow(out, a) for a in sumo]
    report = {
        e["name"]: {
            "mainline_kmh": {"scenario": float(e["mainline"]["free_flow_speed_kmh"])},
            "ramps_kmh": {"scenario": float(e["ramps"]["free_flow_speed_kmh"])},
            "free_flow_share": float(np.mean(np.concatenate([f[:, i] for f in free]))),
        }
        for i, e in enumerate(out["expressways"])
    }
    for _ in range(rounds):
        model = [accumulations(*ngnc_run(scale_demand_and_initial(out, s, horizon_s))) for s in scales]
        for i, e in enumerate(out["expressways"]):
            for part, k, length in (("mainline", 0, e["cell_length_m"]), ("ramps", 1, e["ramps"]["length_m"])):
                n_sumo = sum(float(np.sum(a[k][f[:, i], i])) for a, f in zip(sumo, free, strict=True))
                n_model = sum(float(np.sum(a[k][f[:, i], i])) for a, f in zip(model, free, strict=True))
                ratio = n_model / n_sumo if n_sumo > 0 and n_model > 0 else 1.0
                v0 = report[e["name"]][f"{part}_kmh"]["scenario"]
                v = float(np.clip(e[part]["free_flow_speed_kmh"] * ratio, 0.5 * v0, min(2.0 * v0, 3.6 * length / ts)))
                if part == "mainline" and e.get("merge_bottleneck"):  # K_cb = C_b / V_f
                    mb = e["merge_bottleneck"]
                    mb["critical_density_veh_km"] = round(
                        mb["critical_density_veh_km"] * e[part]["free_flow_speed_kmh"] / v, 2
                    )
                e[part]["free_flow_speed_kmh"] = round(v, 2)
                report[e["name"]][f"{part}_kmh"].update(fitted=round(v, 2), last_ratio=round(ratio, 4))
    return out, report
