"""The small commands: ``mixflow routes``, ``generate``, ``check``, ``scenarios`` and ``sumo-net``."""

from __future__ import annotations

import difflib
import json
import warnings
from pathlib import Path

from mixflow.cli.common import (
    limits_from,
    load,
    scenario_values,
)
from mixflow.errors import UsageError

__all__ = ["cmd_routes", "cmd_generate", "cmd_check", "cmd_scenarios", "cmd_sumo_net"]


def cmd_routes(args) -> int:
    from mixflow.model.topology import choose_routes, od_routes

    sc, _ = load(
        args.scenario,
        limits=limits_from(args),
        overrides=scenario_values(args),
        demand_scale=args.demand_scale,
        spec=False,
    )
    chosen = choose_routes(sc)
    routes = list(chosen.routes)
    if args.json:
        print(json.dumps([list(r.nodes) for r in routes]))
        return 0
    time_of = dict(zip(routes, chosen.times, strict=True))
    cut: dict[tuple[str, str], list] = {}
    for rt, t, why in chosen.cut:
        cut.setdefault((rt.origin, rt.destination), []).append((rt, t, why))
    kmax, detour = chosen.bounds
    print(
        f"{len(routes)} routes in {args.scenario} for its {len(od_routes(routes))} OD pairs with demand, at most "
        f"{kmax} per pair within {detour:g} (relative) of the fastest at free flow ([routes] max_per_od, max_detour); "
        "[j] is the route's place in guidance shares (--set guidance.O:D=S0,S1,... and [fixed_control] guidance)"
    )
    for (o, d), rts in od_routes(routes).items():
        alt = f", {len(rts)} alternatives" if len(rts) > 1 else ""
        print(f"{o} -> {d}{alt}")
        for j, r in enumerate(rts):
            print(f"  [{j}] {' -> '.join(r.nodes)}   ({time_of[r]:.0f} s at free flow)")
        for r, t, why in cut.get((o, d), []):
            print(f"  cut: {' -> '.join(r.nodes)}   ({t:.0f} s: {why})")
    if chosen.cut:
        print(
            f"{len(chosen.cut)} OD pairs have more than {kmax} routes within max_detour: each shows the fastest it "
            "cut; routes slower still, or slower than max_detour allows, were not searched"
        )
    return 0


def cmd_generate(args) -> int:
    import tomli_w

    from mixflow.generate import generate
    from mixflow.io import write_text
    from mixflow.scenario import parse_scenario

    if args.seed < 0:
        raise UsageError(f"--seed: must be non-negative (got {args.seed})")
    try:
        data = generate(args.layout, args.k, seed=args.seed)
    except ValueError as exc:
        raise UsageError(f"generate {args.layout} {args.k}: {exc}") from None
    out = Path(args.out)
    if out.is_dir():
        raise UsageError(f"{out}: --out: is a directory, not a file")
    parse_scenario(data, source=str(out), limits=limits_from(args))  # validated like any scenario file
    header = f"# {data['meta']['description']}\n# (mixflow.generate explains every value)\n\n"
    try:
        write_text(out, header + tomli_w.dumps(data))
    except OSError as exc:
        raise UsageError(f"{out}: --out: cannot write it ({exc.strerror or exc})") from None
    print(f"wrote {out}: {args.k} regions, {len(data['boundaries'])} boundaries, {len(data['demand'])} OD pairs")
    return 0


def cmd_check(args) -> int:
    _, spec = load(
        args.scenario, limits=limits_from(args), overrides=scenario_values(args), demand_scale=args.demand_scale
    )
    print(
        f"{args.scenario}: ok ({len(spec.region_names)} regions, {len(spec.expressway_names)} expressway "
        f"directions, {len(spec.routes)} routes with demand, {spec.n_controls} control variables, "
        f"{spec.n_steps} steps)"
    )
    return 0


def cmd_scenarios(args) -> int:
    import shutil

    import mixflow.scenarios
    from mixflow.scenario import load_scenario

    names = mixflow.scenarios.names()
    if args.name is None:
        if args.out is not None:
            raise UsageError("--out: give the NAME of the scenario to copy")
        w = max(len(n) for n in names) + 2
        print("the scenarios that come with mixflow (give a NAME where a scenario file goes):")
        for n in names:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                meta = load_scenario(mixflow.scenarios.path(n)).meta
            print(f"  {n:{w}}{meta.description or meta.name}")
        print("mixflow scenarios NAME prints its file; mixflow scenarios NAME --out FILE copies it (a template)")
        return 0
    if args.name not in names:
        close = difflib.get_close_matches(args.name, names, n=2)
        hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
        raise UsageError(f"scenarios {args.name}: no scenario of that name{hint}; known: {', '.join(names)}")
    src = mixflow.scenarios.path(args.name)
    if args.out is None:
        print(src)
        return 0
    out = Path(args.out)
    if out.exists():
        raise UsageError(f"{out}: --out: exists already (remove it, or name another file)")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, out)
    except OSError as exc:
        raise UsageError(f"{out}: --out: cannot write it ({exc.strerror or exc})") from None
    print(f"wrote {out}: a copy of the scenario {args.name} ({src.name}), to edit")
    return 0


def cmd_sumo_net(args) -> int:
    from mixflow.plants.sumo.network import build_network, layout
    from mixflow.scenario import load_scenario
    from mixflow.sumo_tools import SumoMissing

    sc = load_scenario(args.scenario, limits=limits_from(args))
    lay = layout(sc, source=args.scenario)  # a network that cannot be built fails before SUMO is looked for
    try:
        net = build_network(sc, args.out, source=args.scenario)
    except SumoMissing as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"{args.out}: --out: {exc.strerror or exc}") from None
    from mixflow.outdir import command_line, write_manifest

    stem = net.name[: -len(".net.xml")]
    files = sorted(p.name for p in Path(args.out).iterdir() if p.is_file() and p.name.startswith(f"{stem}."))
    write_manifest(Path(args.out), command=command_line(), files=files, extra={"scenario": args.scenario})
    n_cells = sum(len(cw.edges) for cw in lay.carriageways.values())
    print(
        f"wrote {net}: {len(lay.regions)} signalised grids, {len(lay.gates)} gated boundary directions, "
        f"{len(lay.carriageways)} carriageways ({n_cells} cells), {len(lay.onramps)} metered on-ramps, "
        f"{len(lay.offramps)} off-ramps"
    )
    print(f"wrote {args.out}/: " + ", ".join([*files, "manifest.json"]))
    return 0
