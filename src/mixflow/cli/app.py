"""Command line: ``mixflow run | routes | check | scenarios | generate | sumo-net | reproduce | sweep | calibrate |
import-sumo``.

Every problem with the input -- a malformed scenario, an impossible parameter, a busy or
unwritable output folder, a missing optional dependency -- ends with one line per problem on
stderr naming the file, the field and the problem, and exit status 2; Ctrl-C exits 130 with
one line. Warnings are one line each (``mixflow: warning: ...``).
"""

from __future__ import annotations

import argparse
import errno
import os
import signal
import sys
import warnings

from mixflow._version import __version__
from mixflow.cli.common import (
    add_scenario_values,
    policy_arg,
    scenario_arg,
)
from mixflow.cli.run import cmd_run
from mixflow.cli.tools import cmd_check, cmd_generate, cmd_routes, cmd_scenarios, cmd_sumo_net
from mixflow.errors import ScenarioWarning, UsageError
from mixflow.scenario import ScenarioError

__all__ = ["main", "build_parser"]


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, status 2
        self.exit(2, f"{self.prog}: error: {message}\n")


def _policies() -> tuple[str, ...]:
    from mixflow.control.policy import POLICIES

    return POLICIES


PLANTS = ("model", "sumo")  # mixflow.plants
SCENARIO_HELP = "a scenario file (TOML), or the name of one that comes with mixflow (`mixflow scenarios`)"


def _add_allow_large(p) -> None:
    p.add_argument(
        "--allow-large",
        action="store_true",
        help="run a scenario that exceeds the size limits (memory, estimated time, file size, profile points)",
    )


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="mixflow",
        description="Mixed expressway/arterial network model and cooperative control (Di et al.).",
        epilog="mixflow COMMAND --help describes a command.",
    )
    ap.add_argument("--version", action="version", version=f"mixflow {__version__}")
    sub = ap.add_subparsers(dest="command", parser_class=_Parser, metavar="COMMAND")

    r = sub.add_parser(
        "run",
        help="simulate a scenario under a policy",
        description="Simulate SCENARIO under a policy and write timeseries.csv, summary.json, "
        "scenario.resolved.toml, figures and manifest.json to --out (written beside it and renamed into "
        "place when complete; an earlier run there is replaced).",
    )
    r.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    r.add_argument(
        "--policy",
        default="ngnc",
        type=policy_arg,
        metavar="POLICY",
        help=f"control policy: {', '.join(_policies())} (any case; default: ngnc)",
    )
    r.add_argument(
        "--plant",
        default="model",
        choices=PLANTS,
        help="what the policy controls (default: model, mixflow's own; sumo: the scenario's network in SUMO, "
        "needs the optional extra sumo)",
    )
    r.add_argument("--out", required=True, help="output directory")
    r.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KIND.LABEL=VALUE",
        help="a constant control for --policy fixed: perimeter.SR1:SR2=0.5, metering.SR1:E12=0.8, "
        "guidance.SR1:SR2=0.7,0.3 (route shares in the order of `mixflow routes`); repeatable",
    )
    r.add_argument(
        "--mu",
        type=float,
        default=None,
        help="override the logit mu (in the scenario's unit: per minute or per second)",
    )
    r.add_argument("--compliance", type=float, default=None, help="override the compliance epsilon")
    add_scenario_values(r)
    r.add_argument(
        "--seed",
        type=int,
        default=None,
        help="the MPC's random seed (default: the scenario's control.mpc.seed); with --plant sumo also the seed of "
        "SUMO and of the trips (default there: 0)",
    )
    r.add_argument(
        "--sumo-mode",
        choices=("meso", "micro"),
        default=None,
        help="with --plant sumo: SUMO's mesoscopic model (default, fast) or its microsimulation",
    )
    r.add_argument(
        "--controller-model",
        default=None,
        type=scenario_arg,
        metavar="SCENARIO",
        help="the network as the controller knows it (default: the plant's scenario): the MPC predicts with it, "
        "ALINEA and the PI perimeter controller take their set-points from it; e.g. one calibrated to the SUMO "
        "network (`mixflow calibrate --network`); same regions, routes and controls; --override and --demand-scale "
        "apply to it too",
    )
    r.add_argument(
        "--estimator",
        choices=("measured", "detector"),
        default=None,
        help="with --plant sumo and cgc/ncgc: the MPC's state from all SUMO measures (measured, default) or "
        "from loop detectors only (detector)",
    )
    r.add_argument("--no-plots", action="store_true", help="do not write PNG figures")
    r.add_argument("--no-progress", action="store_true", help="no progress display")
    _add_allow_large(r)
    r.set_defaults(func=cmd_run)

    q = sub.add_parser(
        "routes",
        help="list the routes each OD pair keeps, and those cut",
        description="List the routes of SCENARIO's OD pairs with demand, numbered in the order guidance shares "
        "use, with their free-flow times, and the routes the [routes] bounds cut, with the reason.",
    )
    q.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    q.add_argument("--json", action="store_true", help="print a JSON list of node-name lists")
    add_scenario_values(q)
    _add_allow_large(q)
    q.set_defaults(func=cmd_routes)

    g = sub.add_parser(
        "generate",
        help="write a synthetic scenario: K regions in a row or on a grid",
        description="Write a scenario of K regions in a row, or on a sqrt(K) x sqrt(K) grid, with an expressway pair "
        "through all of them and an off- and an on-ramp in each, and demand between all pairs (mixflow.generate).",
    )
    g.add_argument("layout", choices=("row", "grid"))
    g.add_argument("k", type=int, metavar="K", help="number of regions (a square for grid)")
    g.add_argument("--seed", type=int, default=0, help="seed of the drawn parameters and demand (default 0)")
    g.add_argument("--out", required=True, metavar="FILE", help="the scenario file to write (TOML)")
    _add_allow_large(g)
    g.set_defaults(func=cmd_generate)

    c = sub.add_parser("check", help="validate a scenario file", description="Validate SCENARIO and compile it.")
    c.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    add_scenario_values(c)
    _add_allow_large(c)
    c.set_defaults(func=cmd_check)

    sc_ = sub.add_parser(
        "scenarios",
        help="list the scenarios that come with mixflow; print or copy one",
        description="List the scenarios that come with mixflow (every command takes their NAME where a scenario "
        "file goes), print the file of one, or copy it to --out as a template for your own network.",
    )
    sc_.add_argument("name", nargs="?", default=None, metavar="NAME", help="a scenario's name (paper, corridor3, ...)")
    sc_.add_argument("--out", default=None, metavar="FILE", help="copy the scenario NAME to FILE")
    sc_.set_defaults(func=cmd_scenarios)

    n = sub.add_parser(
        "sumo-net",
        help="build the scenario's network for SUMO",
        description="Write SCENARIO's network as SUMO plain XML to --out and build NAME.net.xml with netconvert "
        "(one signalised grid per region, gated boundaries, expressway carriageways with metered on-ramps; "
        "[plant.sumo] in the scenario sets the grids). Needs the optional extra sumo.",
    )
    n.add_argument("scenario", type=scenario_arg, help=SCENARIO_HELP)
    n.add_argument("--out", required=True, help="output directory")
    _add_allow_large(n)
    n.set_defaults(func=cmd_sumo_net)

    from mixflow.cli.reproduce import add_reproduce_parser

    add_reproduce_parser(sub)
    _add_allow_large(sub.choices["reproduce"])
    from mixflow.cli.sweep import add_sweep_parser

    add_sweep_parser(sub)

    from mixflow.cli.calibrate import add_calibrate_parser

    add_calibrate_parser(sub)
    from mixflow.cli.import_sumo import add_import_parser

    add_import_parser(sub)
    return ap


class _Warnings:
    """Warnings as one line each, ``mixflow: warning: ...``; of many of a kind, the first few and then a count.

    A kind is a warning's category and its problem (a :class:`ScenarioWarning` reads ``file: field: problem``): a
    scenario of 10,000 regions gets three lines and one ``... and 9,997 more`` instead of 10,000 lines.
    """

    SHOWN = 3

    def __init__(self) -> None:
        self.kinds: dict[tuple, list] = {}

    def show(self, message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ARG002
        text = str(message).replace("\n", " ")
        if not issubclass(category, UserWarning) or category is UserWarning:
            text = f"{text} ({category.__name__})"
        place, problem = "", text
        if issubclass(category, ScenarioWarning) and text.count(": ") >= 2:
            src, field, problem = text.split(": ", 2)
            place = field
        seen = self.kinds.setdefault((category, problem), [0, []])
        seen[0] += 1
        if seen[0] <= self.SHOWN:
            _say(f"mixflow: warning: {text}")
        elif len(seen[1]) < self.SHOWN:
            seen[1].append(place)

    def summary(self) -> None:
        for (_, problem), (n, places) in self.kinds.items():
            if n > self.SHOWN:
                where = f" ({', '.join(p for p in places if p)}, ...)" if any(places) else ""
                _say(f"mixflow: warning: ... and {n - self.SHOWN:,} more like it: {problem}{where}")
        self.kinds.clear()


def _say(line: str) -> None:
    try:
        print(line, file=sys.stderr, flush=True)
    except (BrokenPipeError, ValueError):
        pass


def _quiet_stdout() -> None:
    """After a broken pipe: send what is left of stdout nowhere (and no error at exit)."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


#: the errors of writing that are the machine's, not mixflow's: one line and status 2 instead of a traceback
_WRITE_ERRNOS = {getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EFBIG", "EROFS") if hasattr(errno, n)}


def main(argv: list[str] | None = None, *, starting=None) -> int:
    """The command line: parse ``argv``, run the command, turn every expected failure into one line and a status.

    Ctrl-C ends a command with status 130 and SIGTERM with 143, each with one line, after the command has
    cleaned up (staging folders removed, workers ended: both unwind as :class:`KeyboardInterrupt`).
    ``starting`` is the SIGINT handler :func:`mixflow.cli.main` installed while importing, replaced here by
    Python's own once the handling below is in place. The modules a command imports on its way are imported
    whole before an interrupt is delivered (:func:`mixflow.procs.atomic_imports`).
    """
    from mixflow.procs import Terminated, atomic_imports, terms_as_exception

    try:
        if starting is not None and signal.getsignal(signal.SIGINT) is starting:
            signal.signal(signal.SIGINT, signal.default_int_handler)
        with terms_as_exception(), atomic_imports():
            return _command(argv)
    except Terminated:
        print("mixflow: terminated", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("mixflow: interrupted", file=sys.stderr)
        return 130


def _command(argv: list[str] | None) -> int:
    from mixflow.model.records import NonFiniteError
    from mixflow.outdir import OutputError
    from mixflow.plants.base import PlantFailure

    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command is None:
        ap.print_help()
        return 0
    old = warnings.showwarning
    said = _Warnings()
    warnings.showwarning = said.show
    try:
        try:
            return int(args.func(args) or 0)
        finally:
            said.summary()  # before the line that says why a command failed: that one comes last
    except ScenarioError as exc:
        for line in exc.lines():
            print(f"mixflow: {line}", file=sys.stderr)
        return 2
    except (UsageError, OutputError) as exc:
        print(f"mixflow: {exc}", file=sys.stderr)
        return 2
    except NonFiniteError as exc:
        src = getattr(args, "scenario", None)
        print(f"mixflow: {src + ': ' if src else ''}{exc}", file=sys.stderr)
        return 2
    except MemoryError:
        print("mixflow: out of memory (the run is larger than this machine can hold)", file=sys.stderr)
        return 1
    except PlantFailure as exc:
        src = getattr(args, "scenario", None)
        print(f"mixflow: {src + ': ' if src else ''}{exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # e.g. `mixflow routes x.toml | head`
        _quiet_stdout()
        return 141
    except OSError as exc:
        if exc.errno not in _WRITE_ERRNOS and not isinstance(exc, NotADirectoryError):
            raise
        # a full disk, a quota, a read-only or a too-small file system, a file where a folder should be: what was
        # being written is not there (atomic writes; an unfinished run folder is removed, an earlier one kept)
        what = f"{exc.filename}: " if exc.filename else ""
        print(f"mixflow: {what}cannot write: {exc.strerror or exc}", file=sys.stderr)
        return 2
    finally:
        warnings.showwarning = old


if __name__ == "__main__":
    sys.exit(main())
