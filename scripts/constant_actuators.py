"""Does the model predict any gain from flow control? The best constant gate or meter against NGNC, by demand.

    python scripts/constant_actuators.py scenarios/paper-sumo-meso.toml [--scales 0.4,0.44,0.5]

For each demand scale (demand and initial load, ``scale_demand_and_initial``) runs the scenario's model under
NGNC and under every single constant actuator (each boundary direction's gate at u = 0.2, 0.4, 0.6, 0.8, each
on-ramp's meter at eta = 0.2, 0.5, 0.8; the rest open, no guidance) and prints one JSON line: NGNC's TTS, each
region's largest accumulation and the share of the run it spends above its production peak (eq. (13):
n* = n_cr (xi gamma)^(-1/gamma)), and the best constant actuator with its TTS. Where no constant actuator
beats NGNC, the model the MPC plans on promises nothing from flow control at that demand.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--scales", default="0.4,0.44,0.5")
    args = ap.parse_args()
    from mixflow.calibration.stats import production_peak
    from mixflow.control.policy import FixedControlPolicy
    from mixflow.loop import run_policy
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict
    from mixflow.scenario.edit import scale_demand_and_initial

    base = scenario_to_dict(load_scenario(args.scenario))
    peaks = [production_peak(r["free_flow_speed_m_s"], r.get("xi", 1.0), r.get("gamma", 1.0),
                             r["critical_accumulation_veh"])[0] for r in base["regions"]]  # fmt: skip
    for scale in (float(x) for x in args.scales.split(",")):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            spec = compile_spec(parse_scenario(scale_demand_and_initial(base, scale, None)))
        ngnc = run_policy(spec, "ngnc", progress=False)
        acc = ngnc.group("region_acc")
        best = (ngnc.tts_veh_h, "none")
        tries = [
            ({"perimeter": {b: u}}, f"gate {b} at {u:g}") for b in spec.boundary_labels for u in (0.2, 0.4, 0.6, 0.8)
        ]
        tries += [({"metering": {o: e}}, f"meter {o} at {e:g}") for o in spec.onramp_labels for e in (0.2, 0.5, 0.8)]
        for kw, what in tries:
            tts = run_policy(spec, FixedControlPolicy(spec, **kw), progress=False).tts_veh_h
            if tts < best[0]:
                best = (tts, what)
        row = {
            "scale": scale,
            "ngnc_tts_veh_h": round(ngnc.tts_veh_h, 1),
            "max_accumulation_veh": {n: round(float(acc[:, i].max())) for i, n in enumerate(spec.region_names)},
            "share_above_peak": {
                n: round(float((acc[:, i] > peaks[i]).mean()), 3) for i, n in enumerate(spec.region_names)
            },
            "best_constant": best[1],
            "best_tts_veh_h": round(best[0], 1),
            "best_vs_ngnc_pct": round(100 * (best[0] / ngnc.tts_veh_h - 1), 2),
        }
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
