"""One SUMO sweep run again, with the mean of each perimeter and metering rate it applied.

    python scripts/sweep_controls.py --seed 1 cgc:1.0:1.0 cgc:1.0:0.85 cgc:1.1:1.0

Each run is ``POLICY:DEMAND:NCR``: the run of the README's robustness study on SUMO with
``plant:demand.scale = DEMAND`` and ``controller:regions.*.critical_accumulation_veh* = NCR`` (the plant
``scenarios/paper.toml`` at demand x 0.4, the controller's model ``scenarios/paper-sumo-meso.toml``), rebuilt
with the sweep's own functions so that its TTS is the sweep's. Prints one JSON line per run: its TTS, each
rate's mean over the run and the share of the run it spent below 0.9. Runs two at a time.
"""

from __future__ import annotations

import argparse
import json
import warnings
from concurrent.futures import ProcessPoolExecutor


def one(policy: str, demand: float, ncr: float, seed: int) -> dict:
    import numpy as np

    from mixflow.control.estimation import make_estimator
    from mixflow.control.factory import make_policy
    from mixflow.experiments.sweep import _base, apply_setting
    from mixflow.loop import run_policy
    from mixflow.model.spec import compile_spec
    from mixflow.plants.sumo import SumoPlant
    from mixflow.scenario import parse_scenario

    warnings.simplefilter("ignore")
    plant, model = _base("scenarios/paper.toml", 0.4), _base("scenarios/paper-sumo-meso.toml", 0.4)
    apply_setting(plant, "demand.scale", demand)
    apply_setting(model, "regions.*.critical_accumulation_veh*", ncr)
    for d in (plant, model):
        d["control"]["mpc"]["seed"] = seed
    spec, m = compile_spec(parse_scenario(plant)), compile_spec(parse_scenario(model))
    mpc = policy in ("cgc", "ncgc")
    pol = make_policy(spec, policy, model=m, estimator=make_estimator("measured") if mpc else None)
    if hasattr(pol, "parallel"):
        pol.parallel = False
    with SumoPlant(spec, mode="meso", seed=seed) as p:
        res = run_policy(spec, pol, plant=p, progress=False)
    sl = spec.control_slices()
    labels = list(spec.boundary_labels) + list(spec.onramp_labels)
    rates = np.asarray(res.controls)[:, sl["perimeter"].start : sl["metering"].stop]
    return {
        "run": f"{policy} demand {demand:g} n_cr x {ncr:g} seed {seed}",
        "tts_veh_h": round(float(res.summary()["tts_veh_h"]), 2),
        "mean_rate": dict(zip(labels, np.round(rates.mean(0), 3).tolist(), strict=True)),
        "share_below_0.9": dict(zip(labels, np.round((rates < 0.9).mean(0), 3).tolist(), strict=True)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="POLICY:DEMAND:NCR")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    todo = []
    for r in args.runs:
        pol, demand, ncr = r.split(":")
        todo.append((pol, float(demand), float(ncr), args.seed))
    with ProcessPoolExecutor(2) as ex:
        for out in ex.map(one, *zip(*todo, strict=True)):
            print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
