"""An imported network as a mixflow scenario: regions, boundaries, expressways with their cells and ramps, and the
demand, each from the network (``mixflow import-sumo``).

What the network gives is taken from it; what it cannot give is a first estimate, named as such in the file's
header, for ``mixflow calibrate --network`` to replace:

* a **region**: its streets' storage S = sum of lanes x length / 7.5 m (a car and its gap) is n_max; eq. (13)
  with the paper's shape (xi 1.286, gamma 1) and n_cr = 0.3 S (the production peak at 0.23 S); v_f = 0.6 x the
  streets' length-weighted speed limit (junction delays); c_max = 1,800 veh/h per lane of the streets where
  traffic enters it (over a boundary or off an off-ramp), at least one lane's; trip lengths per path type as
  1.3 x the mean straight-line distance between the places the type joins (the region's streets, its
  boundaries' approach edges, its ramps' street ends), at least v_f T_s;
* an **expressway** (one direction chain): cells of about ``cell_m`` (the chain's length over a whole number
  of them, within 20% of ``cell_m``, the number that puts the ramps nearest the cells' edges; T_s v_f at most
  a cell), each ramp in the cell nearest where it joins or leaves (an on-ramp's cell
  starts there, an off-ramp's ends there; one ramp per cell, moved one cell on where two meet), the mainline's
  speed and lanes length-weighted from its edges, 1,900 veh/h per lane and 133 veh/km per lane (7.5 m a car);
  the ramps' speed from their edges, one lane, their mean length;
* the **demand**: each OD pair's departures per ``bin_s`` bin as a piecewise-constant rate (steps of 1 s
  centred on the bins' edges, so that the totals are the trips' counts exactly), then nothing for
  ``drain_s`` before the horizon.

The scenario format has one on-ramp and one off-ramp per region and expressway, and a region's off-ramp
upstream of its on-ramp; a ramp that breaks this is left out and listed (``report["ramps_left_out"]``).
"""

from __future__ import annotations

import math

import numpy as np

from mixflow.city.network import StreetNetwork
from mixflow.scenario.schema import TRIP_LENGTH_KEYS

__all__ = ["build_scenario", "VEH_SPACE_M", "LANE_CAP_VEH_H"]

VEH_SPACE_M = 7.5  # a car and its gap in a queue
LANE_CAP_VEH_H = 1900.0  # a motorway lane
STREET_LANE_CAP_VEH_H = 1800.0
DETOUR = 1.3  # network distance over straight-line distance
STEP_S = 1.0  # the demand's steps between bins


def _wmean(x, w) -> float:
    w = np.asarray(w, float)
    return float(np.sum(np.asarray(x, float) * w) / np.sum(w)) if np.sum(w) > 0 else float(np.mean(x))


def _mid(net: StreetNetwork, edges) -> np.ndarray:
    e = np.asarray(list(edges), int)
    return 0.5 * (net.node_xy[net.from_node[e]] + net.node_xy[net.to_node[e]])


def _mean_dist(a: np.ndarray, b: np.ndarray, rng, n: int = 400) -> float:
    if len(a) == 0 or len(b) == 0:
        return float("nan")
    i, j = rng.integers(len(a), size=n), rng.integers(len(b), size=n)
    return float(np.mean(np.linalg.norm(a[i] - b[j], axis=1)))


def _profile(counts: np.ndarray, bin_s: float, horizon: float) -> tuple[list[float], list[float]]:
    """(times_s, rates_veh_s) of the piecewise-constant rate counts / bin_s, its steps 1 s wide and centred on the
    bins' edges (so that its integral is counts' total), falling to 0 after the last bin, to the horizon."""
    rates = list(np.asarray(counts, float) / bin_s) + [0.0]
    t, v = [0.0], [rates[0]]
    for b in range(1, len(rates)):
        if rates[b] == rates[b - 1] and b < len(rates) - 1:
            continue
        t += [b * bin_s - STEP_S / 2, b * bin_s + STEP_S / 2]
        v += [rates[b - 1], rates[b]]
    t.append(horizon)
    v.append(0.0)
    return [round(x, 3) for x in t], [float(x) for x in v]


def _regions(net, part, names, ramp_ends, ts, rng) -> list[dict]:
    out = []
    for r, name in enumerate(names):
        e = np.flatnonzero(part.region == r)
        storage = float(np.sum(net.lanes[e] * net.length_m[e]) / VEH_SPACE_M)
        vf = 0.6 * _wmean(net.speed_m_s[e], net.length_m[e])
        entering = {int(j) for (a, b), es in part.boundaries.items() if b == r for i in es for j in net.succ[i]
                    if part.region[j] == r}  # fmt: skip
        entering |= set(ramp_ends.get((r, "off"), ()))
        cmax = max(1.0, float(sum(net.lanes[list(entering)]))) * STREET_LANE_CAP_VEH_H / 3600.0
        here = _mid(net, e)
        places = {  # (none: no point, and no trip length of that type)
            "interior": here,
            "boundary": _mid(net, [i for (a, b), es in part.boundaries.items() if r in (a, b) for i in es]),
            "onramp": _mid(net, ramp_ends.get((r, "on"), ())),
            "offramp": _mid(net, ramp_ends.get((r, "off"), ())),
        }
        tl = {}
        for key in TRIP_LENGTH_KEYS:
            a, b = key.split("_")
            d = _mean_dist(places[a], places[b], rng)
            if np.isfinite(d):
                tl[key] = round(max(DETOUR * d, 1.01 * vf * ts), 1)
        out.append({
            "name": name, "free_flow_speed_m_s": round(vf, 3), "critical_accumulation_veh": round(0.3 * storage, 1),
            "xi": 1.286, "gamma": 1.0, "max_accumulation_veh": round(storage, 1),
            "receiving_capacity_veh_s": round(min(cmax, 0.5 * storage / ts), 4), "initial_accumulation_veh": 0.0,
            "trip_lengths_m": tl,
        })  # fmt: skip
    return out


def _cells(ex, cell_m: float, min_m: float) -> int:
    """The number of cells of a chain: of the counts whose cells are within 20% of ``cell_m`` and at least
    ``min_m`` long (CFL: no car crosses a cell in one step), the one that puts its ramps nearest a cell's edge
    (the largest distance smallest), the count nearest ``cell_m`` where they tie."""
    pos = [p for _, p in (*ex.on_ramps, *ex.off_ramps)]
    near = max(1, int(round(ex.length_m / cell_m)))
    ok = [n for n in range(max(1, math.ceil(ex.length_m / (1.2 * cell_m))), int(ex.length_m / (0.8 * cell_m)) + 1)
          if ex.length_m / n >= min_m] or [max(1, int(ex.length_m // min_m))]  # fmt: skip

    def worst(n: int) -> float:
        ls = ex.length_m / n
        return max((abs(p - round(p / ls) * ls) for p in pos), default=0.0)

    return min(ok, key=lambda n: (round(worst(n), 6), abs(n - near)))


def _expressway(net, name, ex, ramp_region, cell_m, ts, report) -> dict:
    e = list(ex.edges)
    vf = _wmean(net.speed_m_s[e], net.length_m[e])
    lanes = max(1, int(round(_wmean(net.lanes[e], net.length_m[e]))))
    n = _cells(ex, cell_m, vf * ts)
    ls = ex.length_m / n
    ramps = [r for r, _ in (*ex.on_ramps, *ex.off_ramps)]
    rv = [x for r in ramps for x in r.ramp_edges]
    v2 = _wmean(net.speed_m_s[rv], net.length_m[rv]) if rv else 40 / 3.6
    rlen = max(float(np.mean([r.length_m for r in ramps])) if ramps else 200.0, 1.01 * v2 * ts)
    used: dict[int, str] = {}
    lists = {"on": [], "off": []}
    for kind, items in (("off", ex.off_ramps), ("on", ex.on_ramps)):
        for r, pos in sorted(items, key=lambda x: x[1]):
            region = ramp_region.get((r.kind, r.motorway_edge))
            cell = int(np.clip(round(pos / ls) + (1 if kind == "on" else 0), 1, n))
            while cell in used and cell < n:
                cell += 1
            why = None
            if region is None:
                why = "its streets are outside the regions"
            elif cell in used:
                why = "no free cell"
            elif any(x["region"] == region for x in lists[kind]):
                why = f"{region} already has an {kind}-ramp on {name}"
            elif kind == "on" and any(x["region"] == region and x["cell"] >= cell for x in lists["off"]):
                why = f"{region}'s off-ramp on {name} is not upstream of it"
            if why:
                report["ramps_left_out"].append({"expressway": name, "kind": kind, "ramp_edges": [
                    net.edges[i] for i in r.ramp_edges], "why": why})  # fmt: skip
                continue
            used[cell] = kind
            lists[kind].append({"region": region, "cell": cell})
            report["ramp_position_error_m"].append(abs(((cell - 1) if kind == "on" else cell) * ls - pos))
    return {
        "name": name, "cells": n, "cell_length_m": round(ls, 3), "initial_density_veh_km": 0.0,
        "mainline": {"free_flow_speed_kmh": round(3.6 * vf, 2), "capacity_veh_h": LANE_CAP_VEH_H * lanes,
                     "jam_density_veh_km": round(lanes * 1000.0 / VEH_SPACE_M, 2)},
        "ramps": {"free_flow_speed_kmh": round(3.6 * v2, 2), "capacity_veh_h": STREET_LANE_CAP_VEH_H,
                  "jam_density_veh_km": round(1000.0 / VEH_SPACE_M, 2), "length_m": round(rlen, 1)},
        "on_ramps": lists["on"], "off_ramps": lists["off"],
    }  # fmt: skip


def build_scenario(net, part, exps, chain_names, ramps, demand, *, name: str, cell_m: float = 500.0,
                   ts: float = 10.0, drain_s: float = 1800.0, seed: int = 0) -> tuple[dict, dict]:  # fmt: skip
    """The scenario dict and a report of what was taken, estimated and left out (see the module); ``exps`` the
    direction chains, named ``chain_names``."""
    rng = np.random.default_rng(seed)
    names = list(part.names)
    ramp_region, ramp_ends = {}, {}
    for r in ramps:
        ri = part.region_of(r.street_edges)
        if ri is not None:
            ramp_region[(r.kind, r.motorway_edge)] = names[ri]
            ramp_ends.setdefault((ri, r.kind), []).extend(int(s) for s in r.street_edges if part.region[s] == ri)
    report = {"ramps_left_out": [], "ramp_position_error_m": []}
    horizon = np.ceil((demand.n_bins * demand.bin_s + drain_s) / 60.0) * 60.0
    data = {
        "meta": {"name": name, "description": f"imported from {net.path} by mixflow import-sumo"},
        "simulation": {"time_step_s": ts, "control_step_s": 60.0, "horizon_s": float(horizon)},
        "behaviour": {"logit_mu_per_min": 0.5, "compliance": 0.5, "travel_time": "queue_aware"},
        "regions": _regions(net, part, names, ramp_ends, ts, rng),
        "boundaries": [
            {"regions": [names[a], names[b]]} for a, b in sorted({tuple(sorted(ab)) for ab in part.boundaries})
        ],
        "expressways": [
            _expressway(net, nm, ex, ramp_region, cell_m, ts, report) for nm, ex in zip(chain_names, exps, strict=True)
        ],  # fmt: skip
        "demand": [],
    }
    for (o, d), counts in sorted(demand.counts.items()):
        t, v = _profile(counts, demand.bin_s, float(horizon))
        data["demand"].append({"origin": o, "destination": d, "times_s": t, "rates_veh_s": v})
    report["ramp_position_error_m"] = max(report["ramp_position_error_m"], default=0.0)
    return data, report
