"""``mixflow import-sumo``: a SUMO network and its demand as a scenario (:mod:`mixflow.city`)."""

from __future__ import annotations

import math
from pathlib import Path

__all__ = ["add_import_parser", "cmd_import_sumo"]


def add_import_parser(sub) -> None:
    p = sub.add_parser(
        "import-sumo",
        help="a SUMO network and its demand as a scenario: expressway, ramps, regions, boundaries, OD demand",
        description="Read NET (.net.xml or .net.xml.gz), find its motorway's direction chains and ramps, partition "
        "its streets into --regions connected regions (METIS), map the --routes files' trips to OD pairs and write "
        "a validated scenario to --out, with OUT.layout.json (the SUMO edges of every region, boundary, "
        "expressway and ramp) and OUT.regions.png beside it. The regions' MFD, n_max, c_max and trip lengths are "
        "first estimates from the network (mixflow.city.build).",
    )
    p.add_argument("network", metavar="NET", help="the SUMO network")
    p.add_argument("--routes", required=True, metavar="FILE[,FILE]", help="SUMO trips or routes files (the demand)")
    p.add_argument("--regions", type=int, default=None, metavar="K", help="the number of regions (METIS)")
    p.add_argument("--regions-from", default=None, metavar="FILE",
                   help="the regions from an edge -> region map instead: CSV rows edge,region or a JSON object; "
                   "every street edge in one, each region connected")  # fmt: skip
    p.add_argument("--out", required=True, metavar="FILE.toml", help="the scenario to write")
    p.add_argument("--cell-length", type=float, default=500.0, metavar="M",
                   help="the expressway cells' length, about (default: 500 m)")  # fmt: skip
    p.add_argument("--bin", type=float, default=300.0, metavar="S",
                   help="the demand's time bins (default: 300 s)")  # fmt: skip
    p.add_argument("--no-plots", action="store_true", help="do not write OUT.regions.png")
    p.add_argument("--no-signals", action="store_true",
                   help="do not write OUT.net.xml.gz (the network with a traffic light at every gate and meter "
                   "junction that has none, added by netconvert)")  # fmt: skip
    p.set_defaults(func=cmd_import_sumo)


def cmd_import_sumo(args) -> int:
    from mixflow.city.network import CityError
    from mixflow.errors import UsageError

    for flag, v, low in (("--cell-length", args.cell_length, 10.0), ("--bin", args.bin, 10.0)):
        if not (math.isfinite(v) and v >= low):
            raise UsageError(f"{flag}: must be at least {low:g} (got {v:g})")
    if (args.regions is None) == (args.regions_from is None):
        raise UsageError("give --regions K or --regions-from FILE (one of them)")
    out = Path(args.out)
    if out.suffix != ".toml":
        raise UsageError(f"{args.out}: --out: name a .toml file (the scenario)")
    if out.exists() and out.is_dir():
        raise UsageError(f"{args.out}: --out: is a directory")
    routes = [r.strip() for r in args.routes.split(",") if r.strip()]
    try:
        from mixflow.city.importer import import_sumo, write_import

        res = import_sumo(args.network, routes, args.regions, cell_m=args.cell_length, bin_s=args.bin, name=out.stem,
                          regions_from=args.regions_from)  # fmt: skip
        out.parent.mkdir(parents=True, exist_ok=True)
        paths = write_import(res, out, plots=not args.no_plots, signals=not args.no_signals)
    except CityError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{args.out}: --out: {exc.strerror or exc}") from None
    r = res.report
    print(f"{args.network}: motorways by {r['motorway_rule']}; {len(res.exps)} expressway directions "
          f"({', '.join(f'{e.length_m / 1000:.1f}' for e in res.exps)} km), "
          f"{sum(len(e['on_ramps']) for e in res.data['expressways'])} on- and "
          f"{sum(len(e['off_ramps']) for e in res.data['expressways'])} off-ramps, {r['interchanges']} interchange "
          f"links; {res.part.k} regions by {r['regions_method']}, {len(res.data['boundaries'])} boundaries; "
          f"{r['street_edges_left_out']} street edges left out (not connected to the rest)")  # fmt: skip
    gone = sum(r["unroutable"].values())
    print(f"demand: {r['trips_read']:.0f} trips read, {r['trips_mapped']:.0f} mapped to {len(res.data['demand'])} "
          f"OD pairs, {r['trips_unmapped']:.0f} on left-out streets or chains, {gone:.0f} between expressways (no "
          f"route in the model: {', '.join(r['unroutable']) or 'none'})")  # fmt: skip
    for ch in r["chains_left_out"]:
        print(f"left out: the motorway chain {ch[0]} .. {ch[-1]}, shorter than a car drives in one time step")
    for x in r["ramps_left_out"]:
        print(f"left out: the {x['kind']}-ramp {x['ramp_edges'][0]} on {x['expressway']}: {x['why']}")
    sig = res.layout.get("signals")
    if sig:
        print(f"signals: {len(sig['gates'])} gate and {len(sig['meters'])} meter junctions, {len(sig['added'])} "
              f"traffic lights added ({len(sig['already_signalised'])} had one); netconvert's junction shapes "
              f"changed the length of {len(sig['edge_lengths_changed_m'])} edges")  # fmt: skip
    print("wrote " + ", ".join(str(p) for p in paths))
    return 0
