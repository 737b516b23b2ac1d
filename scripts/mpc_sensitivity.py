"""Sensitivity of the CGC policy to the MPC settings (N_p, N_c, swarm size) on the paper's case.

Runs CGC for each combination (in parallel, one thread each) and prints the mean total
accumulation, the TTS and the seconds per decision; it is how the settings written in
scenarios/paper.toml were chosen.

    python scripts/mpc_sensitivity.py [--np 5,10,20] [--nc 1,2] [--particles 20,40] [--jobs 2]
    python scripts/mpc_sensitivity.py --np 20 --nc 1 --particles 20 --policy cgc,ncgc --seeds 2024,1,2
    python scripts/mpc_sensitivity.py --np 30 --nc 1 --particles 20 --policy cgc --compliance 0 --seeds 1,2
    python scripts/mpc_sensitivity.py --np 30 --nc 1 --particles 20 --policy cgc,ncgc --seeds 2024,1,2 \
        --optimiser pso,cmaes,de
"""

from __future__ import annotations

import argparse
import itertools
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def one(args):
    np_, nc, particles, scenario, policy, seed, search, eps, optimiser = args
    from mixflow import compile_spec, load_scenario, parse_scenario
    from mixflow.control.factory import make_policy
    from mixflow.loop import run_policy
    from mixflow.scenario import scenario_to_dict

    data = scenario_to_dict(load_scenario(scenario))
    data["control"]["mpc"].update(prediction_steps=np_, control_steps=min(nc, np_), particles=particles)
    if seed is not None:
        data["control"]["mpc"]["seed"] = seed
    if search is not None:
        data["control"]["mpc"]["search"] = search
    if eps is not None:
        data["behaviour"]["compliance"] = eps
    if optimiser is not None:
        data["control"]["mpc"]["optimiser"] = optimiser
    spec = compile_spec(parse_scenario(data))
    pol = make_policy(spec, policy)
    pol.parallel = False
    s = run_policy(spec, pol, progress=False).summary()
    return (
        (f"{policy}/{data['control']['mpc']['search']}" if policy == "cgc" else policy)
        + (f" eps={eps:g}" if eps is not None else "")
        + (f" {optimiser}" if optimiser is not None else ""),
        seed if seed is not None else s["mpc"]["seed"],
        np_,
        nc,
        particles,
        s["avg_accumulation"]["total"],
        s["tts_veh_h"],
        s["mpc"]["mean_solve_s"],
        s["wall_s"],
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--policy", default="cgc", help="comma-separated: cgc,ncgc")
    ap.add_argument("--np", default="5,10,20")
    ap.add_argument("--nc", default="1,2")
    ap.add_argument("--particles", default="20,40")
    ap.add_argument("--seeds", default=None, help="comma-separated MPC seeds (default: the scenario's)")
    ap.add_argument("--search", default=None, help="comma-separated CGC searches: joint,blocks,alternate")
    ap.add_argument("--compliance", default=None, help="comma-separated compliances epsilon (default: the scenario's)")
    ap.add_argument("--optimiser", default=None, help="comma-separated: pso,cmaes,de (default: the scenario's)")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = [int(x) for x in a.seeds.split(",")] if a.seeds else [None]
    searches = a.search.split(",") if a.search else [None]
    comps = [float(x) for x in a.compliance.split(",")] if a.compliance else [None]
    opts = a.optimiser.split(",") if a.optimiser else [None]
    grid = [
        (p, c, n, a.scenario, pol, sd, se, ep, op)
        for op, pol, p, c, n, sd, se, ep in itertools.product(
            opts,
            a.policy.split(","),
            [int(x) for x in a.np.split(",")],
            [int(x) for x in a.nc.split(",")],
            [int(x) for x in a.particles.split(",")],
            seeds,
            searches,
            comps,
        )
        if pol == "cgc" or se == searches[0]
    ]
    print(
        "policy[/search] seed N_p N_c particles | mean total accumulation (veh) | TTS (veh h) | s per decision | wall s"
    )
    with ProcessPoolExecutor(a.jobs, mp_context=get_context("spawn")) as pool:
        for r in pool.map(one, grid):
            print(
                f"{r[0]:>26} {r[1]:>5} {r[2]:>3} {r[3]:>3} {r[4]:>9} | {r[5]:>10.0f} | {r[6]:>9.0f} | {r[7]:>6.3f} | "
                f"{r[8]:>6.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
