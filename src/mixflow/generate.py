"""Synthetic scenarios of any size (``mixflow generate row|grid K``): a template for a city's own network.

``row K``: K regions in a line, each bordering the next. ``grid K``: sqrt(K) x sqrt(K) regions, each bordering
its four neighbours. An expressway pair runs through every region (along the row; on a grid along a serpentine,
row by row, so that consecutive regions border each other), with an off-ramp and an on-ramp in each region in
each direction: per region 8 cells of 500 m, the off-ramp at its 3rd, the on-ramp at its 7th (the paper's
layout, 8 K + 1 cells per direction: 17 for K = 2). Demand runs between every pair of nodes that has a route:
region to region, region to each direction's downstream end, each direction's upstream end to regions and
through, all on the paper's trapezoid.

Regions take the paper's Section III network (v_f 9 m/s, n_cr 4650 veh, xi 1.286, gamma 1, n_max 13000 veh,
c_max 5 veh/s, its trip lengths), each parameter times a factor drawn uniformly in [0.9, 1.1] from ``seed``;
initial accumulations are drawn in [0.2, 0.6] n_cr. The demand's plateau rates are drawn so that each region
sends about 3 veh/s in all (1.5 veh/s from each direction's upstream end), split over destinations in
proportion to random weights that fall with the number of regions between them.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = ["LAYOUTS", "generate"]

LAYOUTS = ("row", "grid")
#: the most regions generated: a 20 x 20 grid (demand between all pairs: minutes to generate and check)
MAX_K = 400
CELLS_PER_REGION = 8
TRAPEZOID = {"times_s": [0, 1810, 3610, 6010, 7810, 10800], "values": [0.35, 0.35, 1.0, 1.0, 0.35, 0.35]}
TRIP_LENGTHS = {  # the paper's (III-C) and scenarios/paper.toml's, plus boundary -> boundary (through a region)
    "interior_interior": 1667,
    "interior_boundary": 2083,
    "interior_onramp": 1138,
    "boundary_interior": 2083,
    "boundary_boundary": 2000,
    "boundary_onramp": 1422,
    "offramp_interior": 1138,
    "offramp_boundary": 1422,
}


def _layout(layout: str, k: int) -> tuple[list[str], list[tuple[str, str]], list[str], dict[str, tuple[int, int]]]:
    """Region names, boundaries, the serpentine order the expressway follows, and each region's (row, column)."""
    if layout == "row":
        names = [f"R{i + 1}" for i in range(k)]
        pos = {n: (0, i) for i, n in enumerate(names)}
        return names, [(names[i], names[i + 1]) for i in range(k - 1)], names, pos
    side = math.isqrt(k)
    names = [f"R{r + 1}_{c + 1}" for r in range(side) for c in range(side)]
    pos = {f"R{r + 1}_{c + 1}": (r, c) for r in range(side) for c in range(side)}
    bounds = []
    for r in range(side):
        for c in range(side):
            if c + 1 < side:
                bounds.append((f"R{r + 1}_{c + 1}", f"R{r + 1}_{c + 2}"))
            if r + 1 < side:
                bounds.append((f"R{r + 1}_{c + 1}", f"R{r + 2}_{c + 1}"))
    serp = []
    for r in range(side):
        cols = range(side) if r % 2 == 0 else range(side - 1, -1, -1)
        serp += [f"R{r + 1}_{c + 1}" for c in cols]
    return names, bounds, serp, pos


def _expressway(name: str, order: list[str]) -> dict:
    n = len(order)
    return {
        "name": name,
        "cells": CELLS_PER_REGION * n + 1,
        "cell_length_m": 500.0,
        "initial_density_veh_km": 20.0,
        "mainline": {"free_flow_speed_kmh": 80.0, "capacity_veh_h": 6000.0, "jam_density_veh_km": 375.0},
        "ramps": {
            "free_flow_speed_kmh": 40.0,
            "capacity_veh_h": 3000.0,
            "jam_density_veh_km": 250.0,
            "length_m": 500.0,
        },
        "merge_bottleneck": {"capacity_veh_h": 4800.0, "critical_density_veh_km": 60.0, "drop": 0.3},
        "on_ramps": [{"region": r, "cell": CELLS_PER_REGION * i + 7} for i, r in enumerate(order)],
        "off_ramps": [{"region": r, "cell": CELLS_PER_REGION * i + 3} for i, r in enumerate(order)],
    }


def generate(layout: str, k: int, seed: int = 0) -> dict:
    """The scenario (a dict, as a TOML file holds it) of ``layout`` (row or grid) with ``k`` regions."""
    from mixflow.model.topology import RegionLeg, choose_routes
    from mixflow.scenario import parse_scenario

    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {', '.join(LAYOUTS)}, not {layout!r}")
    if k < 2:
        raise ValueError(f"K must be at least 2 (got {k})")
    if k > MAX_K:
        raise ValueError(
            f"K must be at most {MAX_K} (got {k}): the demand between all pairs of regions grows as K^2, "
            f"and K = {MAX_K} takes minutes to generate and check"
        )
    if layout == "grid" and math.isqrt(k) ** 2 != k:
        raise ValueError(f"a grid needs K = a square (4, 9, 16, ...), not {k}")
    rng = np.random.default_rng(seed)
    names, bounds, serp, pos = _layout(layout, k)

    def f() -> float:
        return float(rng.uniform(0.9, 1.1))

    regions = []
    for n in names:
        ncr = round(4650.0 * f(), 1)
        regions.append(
            {
                "name": n,
                "free_flow_speed_m_s": round(9.0 * f(), 3),
                "critical_accumulation_veh": ncr,
                "xi": round(1.286 * f(), 4),
                "gamma": 1.0,
                "max_accumulation_veh": round(13000.0 * f(), 1),
                "receiving_capacity_veh_s": round(5.0 * f(), 3),
                "initial_accumulation_veh": round(float(rng.uniform(0.2, 0.6)) * ncr, 1),
                "trip_lengths_m": {key: round(v * f(), 1) for key, v in TRIP_LENGTHS.items()},
            }
        )
    fwd, back = "E_fwd", "E_back"
    data = {
        "meta": {
            "name": f"{layout}{k}",
            "description": f"mixflow generate {layout} {k} --seed {seed}: {k} regions"
            + (" in a row" if layout == "row" else f" on a {math.isqrt(k)} x {math.isqrt(k)} grid")
            + ", an expressway pair through all of them with an off- and an on-ramp in each",
        },
        "simulation": {"time_step_s": 10.0, "control_step_s": 60.0, "horizon_s": 10800.0},
        "behaviour": {"logit_mu_per_min": 0.5, "compliance": 0.5, "travel_time": "queue_aware"},
        "regions": regions,
        "boundaries": [{"regions": [a, b]} for a, b in bounds],
        "expressways": [_expressway(fwd, serp), _expressway(back, serp[::-1])],
        "profiles": {"trapezoid": dict(TRAPEZOID)},
        "demand": [],
    }
    one = {"origin": names[0], "destination": names[0], "profile": "trapezoid", "rate_veh_s": 1.0}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (trip lengths this one OD pair leaves unused)
        empty = {  # (its initial load where this one OD pair does not go would be refused)
            "regions": [{**r, "initial_accumulation_veh": 0.0} for r in regions],
            "expressways": [{**e, "initial_density_veh_km": 0.0} for e in data["expressways"]],
        }
        sc = parse_scenario({**data, **empty, "demand": [one]})
    nodes = names + [fwd, back]
    pairs = [(o, d) for o in nodes for d in nodes]
    # the routes of every pair (a pair without one gets no demand); they are the scenario's routes, the same
    # bounded search over the same network and pairs, so the trip lengths they use are those it needs
    routes = choose_routes(sc, set(pairs)).routes
    reachable = {(r.origin, r.destination) for r in routes}

    def hops(a: str, b: str) -> int:
        (ra, ca), (rb, cb) = pos.get(a, (0, 0)), pos.get(b, (0, 0))
        return abs(ra - rb) + abs(ca - cb)

    for o in nodes:
        dests = [d for d in nodes if (o, d) in reachable]
        if not dests:
            continue
        w = np.array([rng.uniform(0.5, 1.5) / (1.0 + hops(o, d)) for d in dests])
        total = 3.0 if o in pos else 1.5
        for d, x in zip(dests, w / w.sum() * total, strict=True):
            data["demand"].append(
                {"origin": o, "destination": d, "profile": "trapezoid", "rate_veh_s": round(float(x), 4)}
            )
    # keep the trip lengths some kept route uses (a region at the end of the row is never driven through)
    used = {(leg.region, leg.trip_length_key) for rt in routes for leg in rt.legs if isinstance(leg, RegionLeg)}
    for r in regions:
        r["trip_lengths_m"] = {key: v for key, v in r["trip_lengths_m"].items() if (r["name"], key) in used}
    return data
