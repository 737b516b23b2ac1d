"""The logit's mu and the travel-time reading fitted to SUMO's realised route splits, from a calibration's runs.

    python scripts/route_split_fit.py out/cal-net [--mu 0.05,0.1,0.2,0.5,1,2]

Reads the folder ``mixflow calibrate --network`` wrote (its calibrated scenario and ``runs/NAME/records.npz``:
nothing runs in SUMO again) and, for each travel-time reading (``behaviour.travel_time``) and mu, runs the
calibrated model (NGNC) on every run's demand. Prints one JSON line per (reading, mu): the RMSE of the model's
route shares against SUMO's realised ones (the shares of each step's departures, both in 10-minute means, over
every OD pair with alternatives) on the fitting runs, and on each held-out run that RMSE and the NRMSE of the
accumulations; then the (reading, mu) whose fitting-run RMSE is least.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import warnings
from pathlib import Path

import numpy as np

WINDOW = 60  # steps of 10 s: 10 minutes


def _windows(x: np.ndarray) -> np.ndarray:
    m = len(x) // WINDOW * WINDOW
    return x[:m].reshape(-1, WINDOW, x.shape[1]).mean(1)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", help="a folder `mixflow calibrate --network` wrote")
    ap.add_argument("--mu", default="0.05,0.1,0.2,0.5,1,2", help="the mu values to try (the scenario's unit)")
    args = ap.parse_args()
    from mixflow.calibration.plant import holdout_run_name, nrmse
    from mixflow.loop import run_policy
    from mixflow.model.records import record_layout
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict
    from mixflow.scenario.edit import scale_demand_and_initial

    folder = Path(args.folder)
    cal = json.loads((folder / "calibration.json").read_text())
    cmp = json.loads((folder / "model_vs_sumo.json").read_text())
    base = scenario_to_dict(load_scenario(cal["calibrated_scenario"]))
    runs = [(f"fit-x{s:g}", s) for s in cal["scales"]]
    first = cmp["held_out"][0]["seed"]
    runs += [(holdout_run_name(h["scale"], h["seed"], first), h["scale"]) for h in cmp["held_out"]]
    sumo = {name: (s, np.load(folder / "runs" / name / "records.npz")["records"]) for name, s in runs}
    best = None
    for reading in ("instantaneous", "queue_aware"):
        for mu in (float(x) for x in args.mu.split(",")):
            d = copy.deepcopy(base)
            d["behaviour"].update(travel_time=reading, logit_mu_per_min=mu)
            fit_err, held = [], {}
            for name, (s, rec) in sumo.items():
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    horizon_s = len(rec) * float(d["simulation"]["time_step_s"])  # (the runs' own: --quick's)
                    spec = compile_spec(parse_scenario(scale_demand_and_initial(d, s, horizon_s)))
                g = record_layout(spec)[0]
                model = run_policy(spec, "ngnc", progress=False).records
                err = float(np.sqrt(np.mean((_windows(model[:, g["share"]]) - _windows(rec[:, g["share"]])) ** 2)))
                if name.startswith("fit-"):
                    fit_err.append(err)
                    continue
                acc = {n: nrmse(model[:, g["region_acc"]][:, i], rec[:, g["region_acc"]][:, i])
                       for i, n in enumerate(spec.region_names)}  # fmt: skip
                acc |= {n: nrmse(model[:, g["exp_acc"]][:, i], rec[:, g["exp_acc"]][:, i])
                        for i, n in enumerate(spec.expressway_names)}  # fmt: skip
                held[name] = {"share_rmse": round(err, 4), "nrmse": {k: round(v, 4) for k, v in acc.items()}}
            row = {"travel_time": reading, "mu": mu, "fit_share_rmse": round(float(np.mean(fit_err)), 4), **held}
            print(json.dumps(row), flush=True)
            if best is None or row["fit_share_rmse"] < best["fit_share_rmse"]:
                best = row
    print(json.dumps({"best": {k: best[k] for k in ("travel_time", "mu", "fit_share_rmse")}}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
