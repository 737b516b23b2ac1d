"""Command line: ``mixflow run | routes | check`` (and the case study and calibration).

Every problem with the input -- a malformed scenario, an impossible parameter, a
missing optional dependency -- ends with one line on stderr naming the file, the field
and the problem, and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .scenario import ScenarioError

__all__ = ["main"]

POLICIES_BASE = ("ngnc", "fixed")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


class UsageError(Exception):
    """A bad command-line value: reported in one line, exit status 2."""


def _policies() -> tuple[str, ...]:
    try:
        from .control import CONTROLLERS
    except ImportError:
        return POLICIES_BASE
    return POLICIES_BASE + tuple(CONTROLLERS)


def _load(path: str, *, mu=None, compliance=None, seed=None):
    """Load, apply command-line overrides, validate again; return (scenario, spec)."""
    from .scenario import load_scenario, parse_scenario, scenario_to_dict
    from .spec import compile_spec

    sc = load_scenario(path)
    if mu is not None or compliance is not None or seed is not None:
        data = scenario_to_dict(sc)
        if mu is not None:
            data["behaviour"]["logit_mu_per_min"] = mu
        if compliance is not None:
            data["behaviour"]["compliance"] = compliance
        if seed is not None:
            data["control"]["mpc"]["seed"] = seed
        sc = parse_scenario(data, source=f"{path} (with command-line values)")
    return sc, compile_spec(sc, source=path)


def _resolved_toml(spec, policy, fixed_ov) -> str:
    import tomli_w

    from .scenario import scenario_to_dict

    data = scenario_to_dict(spec.scenario)
    if getattr(policy, "name", "") == "fixed":
        fc = data.setdefault("fixed_control", {})
        for kind in ("perimeter", "metering", "guidance"):
            vals = dict(fc.get(kind, {}))
            for label, v in fixed_ov.get(kind, {}).items():
                vals[label] = [float(x) for x in v] if kind == "guidance" else float(v)
            fc[kind] = vals
    header = f"# {spec.scenario.meta.name}: the scenario as run (command-line values applied), policy {policy.name}\n"
    return header + tomli_w.dumps(data)


def cmd_run(args) -> int:
    from .io import write_json, write_text
    from .plotting import save_figure
    from .policies import make_policy, parse_assignments, run_policy

    sc, spec = _load(args.scenario, mu=args.mu, compliance=args.compliance, seed=args.seed)
    fixed_ov = parse_assignments(args.set) if args.set else {}
    policy = make_policy(spec, args.policy, overrides=args.set, source=args.scenario)
    out = Path(args.out)
    _ensure_dir(out)
    res = run_policy(spec, policy, progress=not args.no_progress)
    summary = res.summary()
    write_text(out / "timeseries.csv", res.to_pandas().to_csv(index=False, float_format="%.6g"))
    write_json(out / "summary.json", summary)
    write_text(out / "scenario.resolved.toml", _resolved_toml(spec, policy, fixed_ov))
    if not args.no_plots:
        for kind in ("overview", "density", "mfd"):
            save_figure(res.plot(kind), out / f"{kind}.png")
    _print_summary(summary, out)
    return 0


def _ensure_dir(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{out}: --out: cannot create directory ({exc.strerror})") from None
    if not out.is_dir():
        raise UsageError(f"{out}: --out: not a directory")


def _print_summary(s: dict, out: Path) -> None:
    acc, flw = s["avg_accumulation"], s["avg_completion_flow"]
    names = [k for k in acc if k != "total"] + ["total"]
    w = max(len(n) for n in names) + 2
    print(f"{s['scenario']} / {s['policy']}   (mu = {s['mu_per_min']:g} /min, epsilon = {s['compliance']:g})")
    print(f"{'':{w}}{'avg accumulation (veh)':>24}{'avg completion flow (veh/s)':>30}")
    for n in names:
        print(f"{n:{w}}{acc[n]:>24.1f}{flw[n]:>30.3f}")
    print(
        f"TTS {s['tts_veh_h']:.1f} veh h   max origin queue {s['max_origin_queue_veh']:.1f} veh   "
        f"conservation error {s['conservation_error_veh']:.2e} veh   wall {s['wall_s']:.2f} s"
    )
    if "mpc" in s:
        m = s["mpc"]
        print(
            f"MPC: {m['decisions']} decisions, mean {m['mean_solve_s']:.3f} s, max {m['max_solve_s']:.3f} s, "
            f"{m['model_evaluations']} particle rollouts"
        )
    print(f"wrote {out}/timeseries.csv, summary.json, scenario.resolved.toml")


def cmd_routes(args) -> int:
    from .scenario import load_scenario
    from .topology import enumerate_routes

    sc = load_scenario(args.scenario)
    routes = enumerate_routes(sc)
    if args.json:
        print(json.dumps([list(r.nodes) for r in routes]))
        return 0
    with_demand = {(d.origin, d.destination) for d in sc.demand}
    print(f"{len(routes)} routes in {args.scenario}:")
    for r in routes:
        mark = "" if (r.origin, r.destination) in with_demand else "   (no demand)"
        print(f"  {r.origin:>6} -> {r.destination:<6}  {' -> '.join(r.nodes)}{mark}")
    return 0


def cmd_check(args) -> int:
    _, spec = _load(args.scenario)
    print(
        f"{args.scenario}: ok ({len(spec.region_names)} regions, {len(spec.expressway_names)} expressway "
        f"directions, {len(spec.routes)} routes with demand, {spec.n_controls} control variables, "
        f"{spec.n_steps} steps)"
    )
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="mixflow", description="Mixed expressway/arterial network model and cooperative control.")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    r = sub.add_parser(
        "run",
        help="simulate a scenario under a policy",
        description="Simulate SCENARIO under a policy and write timeseries.csv, summary.json, "
        "scenario.resolved.toml and figures to --out.",
    )
    r.add_argument("scenario", help="scenario TOML file")
    r.add_argument("--policy", default="ngnc", choices=_policies(), help="control policy (default: ngnc)")
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KIND.LABEL=VALUE",
        help="a constant control for --policy fixed: perimeter.SR1:SR2=0.5, metering.SR1:E12=0.8, "
        "guidance.SR1:SR2=0.7,0.3 (route shares in the order of `mixflow routes`); repeatable",
    )
    r.add_argument("--mu", type=float, default=None, help="override the logit mu (per minute)")
    r.add_argument("--compliance", type=float, default=None, help="override the compliance epsilon")
    r.add_argument("--seed", type=int, default=None, help="override the MPC's random seed (control.mpc.seed)")
    r.add_argument("--no-plots", action="store_true", help="do not write PNG figures")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    q = sub.add_parser(
        "routes",
        help="list the routes the topology allows",
        description="List the routes enumerated from SCENARIO's topology.",
    )
    q.add_argument("scenario")
    q.add_argument("--json", action="store_true", help="print a JSON list of node-name lists")
    q.set_defaults(func=cmd_routes)

    c = sub.add_parser("check", help="validate a scenario file", description="Validate SCENARIO and compile it.")
    c.add_argument("scenario")
    c.set_defaults(func=cmd_check)

    try:
        from .casestudy import add_reproduce_parser

        add_reproduce_parser(sub)
    except ImportError:
        pass
    try:
        from .calibration.cli import add_calibrate_parser

        add_calibrate_parser(sub)
    except ImportError:
        pass
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as exc:
        print(f"mixflow: {exc}", file=sys.stderr)
        return 2
    except UsageError as exc:
        print(f"mixflow: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mixflow: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
