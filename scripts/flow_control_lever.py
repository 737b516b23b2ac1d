"""What would it take for flow control (perimeter rates u, metering rates eta) to earn something?

Under the paper's scenario flow control alone (CGC with epsilon = 0) gains nothing, so cooperation
has nothing to coordinate. This script changes one thing at a time that the paper leaves open,
or one mechanism, and runs NGNC, CGC with epsilon = 0 (flow control alone: the MPC over u and eta,
drivers on the logit), NCGC and CGC, two runs at a time, then prints a markdown table of the mean
total accumulation and TTS (and writes it as JSON with --json).

    python scripts/flow_control_lever.py [--scenario scenarios/paper.toml] [--only NAME,...] [--json OUT]

Every setting keeps the scenario's demand (no refit), so each row is read against its own NGNC.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _regions(d, **kw):
    for r in d["regions"]:
        r.update(kw)


def _exps(d, f):
    for e in d["expressways"]:
        f(e)


def _scale_demand(d, k, kinds=None):
    for x in d["demand"]:
        o, t = x["origin"], x["destination"]
        kind = ("R" if o.startswith("SR") else "E") + ("R" if t.startswith("SR") else "E")
        if kinds is None or kind in kinds:
            x["rate_veh_s"] = round(x["rate_veh_s"] * k, 4)


SETTINGS = {
    "as given": lambda d: None,
    "c_max 1.5 veh/s": lambda d: _regions(d, receiving_capacity_veh_s=1.5),
    "no capacity drop (lambda 0)": lambda d: _exps(d, lambda e: e["merge_bottleneck"].update(drop=0.0)),
    "demand x0.8": lambda d: _scale_demand(d, 0.8),
    "expressway through traffic x3": lambda d: _scale_demand(d, 3.0, kinds=("EE",)),
    "SR2 half the demand": lambda d: [
        x.update(rate_veh_s=round(x["rate_veh_s"] * 0.5, 4)) for x in d["demand"] if x["origin"] == "SR2"
    ],
    "MFD peak at n_cr (xi 1)": lambda d: _regions(d, xi=1.0),
}

POLICIES = (("ngnc", "ngnc", None), ("cgc_eps0", "cgc", 0.0), ("ncgc", "ncgc", None), ("cgc", "cgc", None))


def _run(args):
    name, data, label, policy, eps = args
    from mixflow import compile_spec
    from mixflow.control.factory import make_policy
    from mixflow.loop import run_policy
    from mixflow.scenario import parse_scenario

    d = copy.deepcopy(data)
    if eps is not None:
        d["behaviour"]["compliance"] = eps
    spec = compile_spec(parse_scenario(d, source=name))
    pol = make_policy(spec, policy)
    if hasattr(pol, "parallel"):
        pol.parallel = False
    s = run_policy(spec, pol, progress=False).summary()
    return (
        name,
        label,
        {
            "acc": s["avg_accumulation"]["total"],
            "tts": s["tts_veh_h"],
            "exp_flow": s["avg_completion_flow"]["E12"] + s["avg_completion_flow"]["E21"],
            "held": sum(s["avg_held_back_veh"].values()),
        },
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--only", default=None, help="comma-separated setting names")
    ap.add_argument("--json", default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--np", type=int, default=None, help="prediction steps N_p (default: the scenario's)")
    args = ap.parse_args()
    from mixflow.scenario import load_scenario, scenario_to_dict

    base = scenario_to_dict(load_scenario(args.scenario))
    if args.np is not None:
        base["control"]["mpc"]["prediction_steps"] = args.np
    names = list(SETTINGS) if args.only is None else [n.strip() for n in args.only.split(",")]
    work = []
    for n in names:
        d = copy.deepcopy(base)
        SETTINGS[n](d)
        work += [(n, d, label, pol, eps) for label, pol, eps in POLICIES]
    t0 = time.time()
    res: dict = {}
    with ProcessPoolExecutor(max_workers=min(args.jobs, os.cpu_count() or 1)) as pool:
        for n, label, r in pool.map(_run, work):
            res.setdefault(n, {})[label] = r
    print(f"{args.scenario}: {len(work)} runs in {time.time() - t0:.0f} s\n")
    print("| setting | NGNC acc (veh) | flow control alone: CGC eps=0 | NCGC vs NGNC | CGC vs NGNC | CGC vs NCGC |")
    print("|---|---|---|---|---|---|")
    for n in names:
        r = res[n]

        def pct(a, b, key="acc", r=r):
            return 100 * (r[a][key] / r[b][key] - 1)

        eps0 = f"{pct('cgc_eps0', 'ngnc'):+.1f}% (TTS {pct('cgc_eps0', 'ngnc', 'tts'):+.1f}%)"
        print(
            f"| {n} | {r['ngnc']['acc']:.0f} | {eps0} | {pct('ncgc', 'ngnc'):+.1f}% | {pct('cgc', 'ngnc'):+.1f}% "
            f"| {pct('cgc', 'ncgc'):+.1f}% |"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
