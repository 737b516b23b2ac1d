"""``mixflow import-sumo``: a SUMO network and its demand as a mixflow scenario (:func:`import_sumo`).

The chain: read the network (:mod:`~mixflow.city.network`), find its direction chains and ramps
(:mod:`~mixflow.city.expressway`), partition its streets (:mod:`~mixflow.city.partition`), map the trips to
OD pairs (:mod:`~mixflow.city.demand`) and build the scenario (:mod:`~mixflow.city.build`), validated as any
scenario is. Beside the scenario ``OUT.toml`` it writes ``OUT.layout.json`` (which SUMO edges are each
region, boundary, expressway and ramp, and what was left out), ``OUT.net.xml.gz`` (the network with the traffic
lights its gates and meters need, :mod:`~mixflow.city.signals`) and ``OUT.regions.png`` (the figure).
"""

from __future__ import annotations

import copy
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mixflow.city.network import CityError

__all__ = ["ImportResult", "import_sumo", "write_import", "TIME_STEP_S"]

#: the imported scenario's T_s (the paper's)
TIME_STEP_S = 10.0


@dataclass
class ImportResult:
    data: dict  # the scenario
    layout: dict  # SUMO edges of every element
    report: dict  # what was found, estimated, left out
    net: object
    part: object
    exps: list


def import_sumo(net_path, routes, k: int | None, *, cell_m: float = 500.0, bin_s: float = 300.0,
                name: str | None = None, regions_from=None) -> ImportResult:  # fmt: skip
    """Import ``net_path`` with the demand of the ``routes`` files into ``k`` regions, or the regions of the edge ->
    region map ``regions_from`` (see the module); :class:`CityError` (one line) where the network or a file
    cannot be imported."""
    from mixflow.city.build import build_scenario
    from mixflow.city.demand import edge_places, read_demand
    from mixflow.city.expressway import expressways, find_ramps
    from mixflow.city.network import read_network
    from mixflow.city.partition import partition_from_map, partition_streets, read_region_map

    net = read_network(net_path)
    exps, short = [], []
    for e in expressways(net):  # a chain no car takes a whole step to cross has no cell (CFL): left out
        vf = float(np.average(net.speed_m_s[list(e.edges)], weights=net.length_m[list(e.edges)]))
        (exps if e.length_m >= vf * TIME_STEP_S else short).append(e)
    if not exps:
        what = "highway.motorway edges" if net.rule == "highway types" else "edges of at least 80 km/h and 2 lanes"
        if short:
            raise CityError(f"{net.path}: every motorway chain is shorter than a car drives in T_s = {TIME_STEP_S:g} s")
        raise CityError(f"{net.path}: no motorway (no {what}): nothing to import as an expressway")
    ramps, inter = find_ramps(net)
    if not ramps:
        raise CityError(f"{net.path}: the motorway has no ramps to the streets: no traffic can enter or leave it")
    if regions_from is not None:
        part = partition_from_map(net, read_region_map(regions_from), regions_from)
    else:
        part = partition_streets(net, k)
    if not routes:
        raise CityError(f"{net.path}: give the demand: --routes FILE[,FILE] (SUMO trips or routes)")
    names = list(part.names)
    chain_names = [f"E{i + 1}" for i in range(len(exps))]
    places = edge_places(net, part, [e.edges for e in exps], ramps, chain_names)
    demand = read_demand(routes, net, places, bin_s=bin_s)
    stem = name or re.sub(r"[^A-Za-z0-9_.\-]", "_", Path(net_path).name.split(".")[0])[:64] or "city"
    data, report = build_scenario(net, part, exps, chain_names, ramps, demand, name=stem, cell_m=cell_m,
                                  ts=TIME_STEP_S)  # fmt: skip
    report["chains_left_out"] = [[net.edges[i] for i in e.edges] for e in short]
    report["unroutable"] = _validated(data, net.path)
    report.update(
        motorway_rule=net.rule,
        regions_method=part.method,
        street_edges_left_out=len(part.left_out),
        interchanges=len(inter),
        trips_read=demand.trips,
        trips_unmapped=demand.unmapped,
        trips_mapped=demand.mapped,
    )
    layout = {
        "network": str(net_path),
        "regions": {
            names[r]: [net.edges[i] for i in range(len(net.edges)) if part.region[i] == r] for r in range(part.k)
        },  # fmt: skip
        "boundaries": {f"{names[a]}:{names[b]}": [net.edges[i] for i in es] for (a, b), es in part.boundaries.items()},
        "expressways": {nm: [net.edges[i] for i in e.edges] for nm, e in zip(chain_names, exps, strict=True)},
        "ramps": [
            {
                "kind": r.kind,
                "motorway_edge": net.edges[r.motorway_edge],
                "ramp_edges": [net.edges[i] for i in r.ramp_edges],
                "street_edges": [net.edges[i] for i in r.street_edges],
            }
            for r in ramps
        ],  # fmt: skip
        "left_out": [net.edges[i] for i in part.left_out],
    }
    return ImportResult(data, layout, report, net, part, exps)


def _validated(data: dict, shown: str) -> dict:
    """Check ``data`` as any scenario is, in place: OD pairs the model has no route for (from one expressway to
    another: the model's routes use an expressway once) are taken out, and trip lengths no route uses; what was
    taken out: {"origin->destination": vehicles}."""
    import re
    import warnings

    from mixflow.errors import ScenarioError
    from mixflow.model.spec_parts import antiderivative
    from mixflow.scenario import parse_scenario

    dropped: dict[str, float] = {}
    for _ in range(len(data["demand"]) + 1):
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            try:
                parse_scenario(copy.deepcopy(data), source="the imported scenario")
            except ScenarioError as exc:
                gone = {int(m.group(1)) for f, p in exc.problems if p.startswith("no route from")
                        and (m := re.fullmatch(r"demand\[(\d+)\]", f or ""))}  # fmt: skip
                if not gone:
                    raise CityError(f"{shown}: the imported scenario is not valid: {exc.lines()[0]}") from None
                for i in sorted(gone):
                    d = data["demand"][i]
                    t, v = d["times_s"], d["rates_veh_s"]
                    dropped[f"{d['origin']}->{d['destination']}"] = float(antiderivative(t, v, [t[-1]])[0])
                data["demand"] = [d for i, d in enumerate(data["demand"]) if i not in gone]
                continue
        unused = [m.groups() for w in said if (m := re.search(
            r"regions\[(\d+)\]\.trip_lengths_m\.(\w+): given but no route", str(w.message)))]  # fmt: skip
        for ri, key in unused:
            data["regions"][int(ri)]["trip_lengths_m"].pop(key, None)
        if not unused:
            return dropped
    raise CityError(f"{shown}: the imported scenario could not be made valid")


def write_import(res: ImportResult, out: str | Path, *, plots: bool = True, signals: bool = True) -> list[Path]:
    """Write the scenario to ``out`` (TOML), its layout and figure beside it (atomically), and with ``signals`` the
    network with its gates' and meters' traffic lights (``OUT.net.xml.gz``, :mod:`mixflow.city.signals`); the
    paths."""
    import json

    import tomli_w

    from mixflow.io import write_text

    out = Path(out)
    paths = []
    if signals:
        from mixflow.city.signals import add_signals

        res.layout["signals"] = add_signals(res, out.with_suffix(".net.xml.gz"))
        paths.append(out.with_suffix(".net.xml.gz"))
    header = (
        f"# {res.data['meta']['name']}: imported from {res.layout['network']} by `mixflow import-sumo`.\n"
        "# The regions' MFD (eq. (13)), n_max, c_max and trip lengths, and the expressways' capacities, are first\n"
        "# estimates from the network's geometry (mixflow.city.build), for `mixflow calibrate --network` to replace.\n"
    )
    write_text(out, header + tomli_w.dumps(res.data))
    lay = out.with_suffix(".layout.json")
    write_text(lay, json.dumps({**res.layout, "report": res.report}, indent=1))
    paths = [out, lay, *paths]
    if plots:
        from mixflow.city.figure import regions_figure

        paths.append(regions_figure(res, out.with_suffix(".regions.png")))
    return paths
