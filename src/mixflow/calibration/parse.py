"""Reading one SUMO run's output files into a plain run dict (the SUMO-specific input edge).

The run dict holds what Section III-C measures:

* per completed vehicle: its class (ATV/ETV), the time it left the arterial network (ATV: its
  arrival; ETV: its entry into the on-ramp) and its trip length inside the arterial network
  (ATV: the whole trip; ETV: from its origin to the start of the on-ramp), in metres;
* per interval: the arterial accumulation n and production (from ``edgeData`` on the arterial
  edges, junction-internal edges included), the arterial completion flow M (ATV arrivals), the
  on-ramp flow F (the induction loops on the on-ramp lanes), G = M + F, and the number of vehicles
  waiting for insertion (the origin queue, which is not part of n);
* counts: vehicles loaded, inserted, still running or waiting at the end; teleports and where.

Trip lengths are sums over the route's edges (internal junction edges included, first edge from
the departure position, last edge up to the arrival position); for ATVs they are checked against
SUMO's own ``routeLength`` (reported as ``trip_length_check``).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections import Counter
from pathlib import Path

import numpy as np

from mixflow.calibration.network import is_arterial_edge, is_onramp_edge
from mixflow.calibration.stats import event_rate

__all__ = ["parse_run"]


def _iter(path: Path, tag: str):
    for _ev, el in ET.iterparse(path, events=("end",)):
        if el.tag == tag:
            yield el
            el.clear()


def _tripinfo(path: Path) -> dict[str, dict]:
    out = {}
    for el in _iter(path, "tripinfo"):
        a = el.attrib
        out[a["id"]] = {
            "type": a.get("vType", ""),
            "depart": float(a["depart"]),
            "arrival": float(a["arrival"]),
            "departPos": float(a.get("departPos", 0.0)),
            "arrivalPos": float(a.get("arrivalPos", 0.0)),
            "routeLength": float(a.get("routeLength", "nan")),
            "departDelay": float(a.get("departDelay", 0.0)),
        }
    return out


def _routes(path: Path) -> dict[str, tuple[list[str], list[float]]]:
    """Last route (edges, exit times) of every vehicle in a vehroute file (routeDistribution: last)."""
    out = {}
    for _ev, el in ET.iterparse(path, events=("end",)):
        if el.tag != "vehicle":
            continue
        routes = el.findall("route")
        if not routes:
            routes = el.findall("routeDistribution/route")
        if routes:
            r = routes[-1]
            edges = r.get("edges", "").split()
            ex = [float(x) for x in r.get("exitTimes", "").split()]
            out[el.get("id")] = (edges, ex)
        el.clear()
    return out


_EDGE = re.compile(r'<edge id="([^"]+)"([^>]*)>')
_ATTR = re.compile(r'(\w+)="([^"]*)"')


def _edgedata(path: Path, period_s: float, n_bins: int) -> tuple[np.ndarray, np.ndarray]:
    """Arterial accumulation (veh) and production (veh m/s) per interval from edgeData."""
    n = np.zeros(n_bins)
    p = np.zeros(n_bins)
    k = -1
    width = period_s
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            s = line.lstrip()
            if s.startswith("<interval"):
                a = dict(_ATTR.findall(s))
                b, e = float(a["begin"]), float(a["end"])
                k = int(round(b / period_s))
                width = max(e - b, 1e-9)
            elif s.startswith("<edge ") and 0 <= k < n_bins:
                m = _EDGE.match(s)
                if not m or not is_arterial_edge(m.group(1)):
                    continue
                a = dict(_ATTR.findall(m.group(2)))
                n[k] += float(a.get("sampledSeconds", 0.0)) / width
                if "distance" in a:
                    p[k] += float(a["distance"]) / width
                else:  # older SUMO: speed is distance / sampledSeconds
                    p[k] += float(a.get("speed", 0.0)) * float(a.get("sampledSeconds", 0.0)) / width
    return n, p


def _loops(path: Path, period_s: float, n_bins: int) -> np.ndarray:
    """Vehicles counted by all on-ramp loops per interval, as veh/s (micro: nVehContrib; meso: entered)."""
    f = np.zeros(n_bins)
    for el in _iter(path, "interval"):
        a = el.attrib
        k = int(round(float(a["begin"]) / period_s))
        cnt = a.get("nVehContrib", a.get("entered", "0"))
        if 0 <= k < n_bins:
            f[k] += float(cnt)
    return f / period_s


def _summary(path: Path, period_s: float, n_bins: int) -> tuple[np.ndarray, int]:
    """Vehicles waiting for insertion at the end of each interval, and its maximum."""
    q = np.zeros(n_bins)
    mx = 0
    for el in _iter(path, "step"):
        t = float(el.get("time"))
        w = int(float(el.get("waiting", 0)))
        mx = max(mx, w)
        k = int(round(t / period_s)) - 1
        if 0 <= k < n_bins:
            q[k] = w
    return q, mx


def _statistics(path: Path) -> dict:
    root = ET.parse(path).getroot()
    veh = root.find("vehicles").attrib
    tp = root.find("teleports").attrib
    return {
        "loaded": int(veh.get("loaded", 0)),
        "inserted": int(veh.get("inserted", 0)),
        "running_at_end": int(veh.get("running", 0)),
        "waiting_at_end": int(veh.get("waiting", 0)),
        "teleports": {
            "total": int(tp.get("total", 0)),
            "jam": int(tp.get("jam", 0)),
            "yield": int(tp.get("yield", 0)),
            "wrong_lane": int(tp.get("wrongLane", 0)),
        },
    }


_TELEPORT = re.compile(r"Teleporting vehicle '[^']*'; waited too long \(([^)]*)\), lane='([^']*)'")


def _teleport_spots(log: Path, top: int = 5) -> list[dict]:
    try:
        text = log.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return []
    c = Counter((lane, why) for why, lane in _TELEPORT.findall(text))
    return [{"lane": lane, "reason": why, "count": k} for (lane, why), k in c.most_common(top)]


def parse_run(rundir: Path, lengths: dict[str, float], period_s: float, end_s: float) -> dict:
    """Read the SUMO outputs in ``rundir`` (see the module docstring); return the run dict."""
    n_bins = int(np.ceil(end_s / period_s))
    trips = _tripinfo(rundir / "tripinfo.xml")
    routes = _routes(rundir / "vehroute.xml")
    kinds, exits, lens, entries = [], [], [], []
    etv_ramp_entry = []
    check = []
    ramp_use: Counter = Counter()
    skipped = 0
    for vid, t in trips.items():
        kind = "etv" if t["type"] == "etv" else "atv"
        r = routes.get(vid)
        if r is None or not r[0]:
            skipped += 1
            continue
        edges, ex = r
        if kind == "atv":
            if len(edges) == 1:
                length = t["arrivalPos"] - t["departPos"]
            else:
                length = lengths[edges[0]] - t["departPos"] + sum(lengths[e] for e in edges[1:-1]) + t["arrivalPos"]
            exit_t = t["arrival"]
            if np.isfinite(t["routeLength"]):
                check.append(length - t["routeLength"])
        else:
            k = next((i for i, e in enumerate(edges) if is_onramp_edge(e)), None)
            if k is None or k == 0 or len(ex) < k:
                skipped += 1
                continue
            length = lengths[edges[0]] - t["departPos"] + sum(lengths[e] for e in edges[1:k])
            exit_t = ex[k - 1]
            etv_ramp_entry.append(exit_t)
            ramp_use[edges[k]] += 1
        if not all(is_arterial_edge(e) for e in (edges if kind == "atv" else edges[:k])):
            skipped += 1  # left the arterial network on the way (should not happen: permissions)
            continue
        kinds.append(kind)
        exits.append(round(exit_t, 2))
        lens.append(round(float(length), 2))
        entries.append(t["depart"])
    n, prod = _edgedata(rundir / "edgedata.xml", period_s, n_bins)
    loops = _loops(rundir / "loops.xml", period_s, n_bins)
    queue, max_queue = _summary(rundir / "summary.xml", period_s, n_bins)
    stat = _statistics(rundir / "stats.xml")
    atv_arrivals = [e for e, k in zip(exits, kinds, strict=True) if k == "atv"]
    m = event_rate(atv_arrivals, period_s, n_bins)
    f_routes = event_rate(etv_ramp_entry, period_s, n_bins)
    active = np.nonzero((n > 0) | (m > 0) | (loops > 0) | (queue > 0))[0]
    last = int(active[-1]) + 2 if active.size else 1
    last = min(last, n_bins)
    speed = np.divide(prod, n, out=np.zeros_like(prod), where=n > 0)
    chk = np.abs(np.asarray(check)) if check else np.zeros(0)
    kinds_arr = np.asarray(kinds)
    return {
        "counts": {
            "loaded": stat["loaded"],
            "inserted": stat["inserted"],
            "completed": len(kinds),
            "completed_atv": int(np.sum(kinds_arr == "atv")),
            "completed_etv": int(np.sum(kinds_arr == "etv")),
            "not_measured": skipped,
            "running_at_end": stat["running_at_end"],
            "waiting_at_end": stat["waiting_at_end"],
            "end_s": end_s,
            "max_insertion_backlog_veh": int(max_queue),
            "max_accumulation_veh": float(n.max()) if n.size else 0.0,
            "mean_depart_delay_s": float(np.mean([t["departDelay"] for t in trips.values()])) if trips else 0.0,
        },
        "teleports": stat["teleports"],
        "teleport_spots": _teleport_spots(rundir / "sumo.log"),
        "onramp_use": dict(sorted(ramp_use.items())),
        "trip_length_check": {
            "what": "ATV: |edge-sum trip length - SUMO routeLength| (m)",
            "median_m": float(np.median(chk)) if chk.size else None,
            "p99_m": float(np.percentile(chk, 99)) if chk.size else None,
        },
        "timeseries": {
            "period_s": period_s,
            "time_s": [round(k * period_s, 2) for k in range(last)],
            "accumulation_veh": _r(n[:last]),
            "production_veh_m_s": _r(prod[:last]),
            "space_mean_speed_m_s": _r(speed[:last]),
            "completion_flow_M_veh_s": _r(m[:last], 4),
            "onramp_flow_F_veh_s": _r(loops[:last], 4),
            "onramp_flow_from_routes_veh_s": _r(f_routes[:last], 4),
            "total_flow_G_veh_s": _r((m + loops)[:last], 4),
            "insertion_backlog_veh": [int(x) for x in queue[:last]],
        },
        "vehicles": {"kind": kinds, "arterial_exit_s": exits, "arterial_length_m": lens},
    }


def _r(a: np.ndarray, nd: int = 3) -> list[float]:
    return [round(float(x), nd) for x in a]
