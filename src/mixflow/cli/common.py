"""What the commands share: naming a scenario, loading it with the command line's values and limits, policies."""

from __future__ import annotations

import argparse
import difflib
import warnings
from pathlib import Path

__all__ = [
    "add_executor_argument",
    "add_scenario_values",
    "command_values",
    "check_controller_model",
    "checked_executor",
    "limits_from",
    "load",
    "policy_arg",
    "scenario_arg",
    "scenario_values",
    "toml_value",
]


def limits_from(args):
    from mixflow.limits import Limits

    return Limits(allow_large=bool(getattr(args, "allow_large", False)))


def scenario_arg(text: str) -> str:
    """argparse ``type`` of a scenario: a file, or the name of a scenario that comes with mixflow (``paper``,
    ``corridor3``, ``readings/...``: ``mixflow scenarios``) where no such file exists; its file's path."""
    if Path(text).exists() or not text or text.endswith(".toml"):
        return text
    import mixflow.scenarios

    try:
        return str(mixflow.scenarios.path(text))
    except KeyError:
        return text  # (loading it says "no such file", naming the scenarios that come with mixflow)


def policy_arg(text: str) -> str:
    """argparse ``type`` of a policy: its name in any case (``NGNC``, as the tables spell it), did-you-mean."""
    from mixflow.control.policy import POLICIES

    name = text.strip().lower()
    if name in POLICIES:
        return name
    close = difflib.get_close_matches(name, POLICIES, n=2, cutoff=0.6)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    raise argparse.ArgumentTypeError(f"unknown policy {text!r}{hint}; known: {', '.join(POLICIES)}")


def add_scenario_values(p, *, demand_scale: bool = True) -> None:
    """``--override KEY=VALUE`` (repeatable) and ``--demand-scale X``: the scenario as the command runs it."""
    p.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a scenario key, dotted as in `mixflow sweep --grid` (simulation.horizon_s=1800, "
        "behaviour.compliance=0.25, regions.SR1.critical_accumulation_veh=4000, regions.*.xi*=1.1: every "
        'region\'s xi times 1.1, demand.scale=0.8: the demand alone); the value in TOML (0.5, true, "pso"); '
        "repeatable, applied in order",
    )
    if demand_scale:
        p.add_argument(
            "--demand-scale",
            type=float,
            default=None,
            metavar="X",
            help="every OD rate and the initial load (regions, expressways) times X, as `reproduce --demand-scale`",
        )


def toml_value(text: str, where: str | None = None):
    """A TOML value: 0.5, 3, true, "name"; a bare word is a string. With ``where`` (the option and key, for the
    message), NaN and inf are refused (a UsageError): no scenario value may be one."""
    import math
    import tomllib

    try:
        v = tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    if where is not None and isinstance(v, float) and not math.isfinite(v):
        from mixflow.errors import UsageError

        raise UsageError(f"{where}: {text} is not a finite number")
    return v


def scenario_values(args) -> list[tuple[str, object]]:
    """The (dotted key, value) pairs of ``--override``, parsed; a UsageError naming a malformed one."""
    from mixflow.errors import UsageError

    out = []
    for item in getattr(args, "override", None) or []:
        key, sep, val = item.partition("=")
        key = key.strip()
        if not sep or not key or not val.strip():
            raise UsageError(f"--override {item!r}: expected KEY=VALUE, e.g. simulation.horizon_s=1800")
        if key.startswith(("plant:", "controller:")):
            raise UsageError(f"--override {key}: plant: and controller: keys are for `mixflow sweep`")
        out.append((key, toml_value(val.strip(), f"--override {key}")))
    return out


def load(path: str, *, limits=None, mu=None, compliance=None, seed=None, overrides=(), demand_scale=None, spec=True):
    """Load, apply command-line values (``overrides``: dotted keys; ``demand_scale``), validate again; return
    (scenario, spec), the spec None unless ``spec``. A problem with a value is reported as the scenario's own,
    "with command-line values"."""
    import math

    from mixflow.errors import UsageError
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import load_scenario, scenario_to_dict

    sc = load_scenario(path, limits=limits)
    if demand_scale is not None and not (math.isfinite(demand_scale) and demand_scale > 0):
        raise UsageError(f"--demand-scale: must be a positive number (got {demand_scale:g})")
    if mu is not None or compliance is not None or seed is not None or overrides or demand_scale is not None:
        from mixflow.scenario.edit import apply_settings, reparse, scale_demand_and_initial

        data = scenario_to_dict(sc)
        if demand_scale is not None:
            data = scale_demand_and_initial(data, demand_scale)
        try:
            apply_settings(data, overrides)
        except KeyError as exc:
            raise UsageError(exc.args[0]) from None
        if mu is not None:
            data["behaviour"][sc.behaviour.mu_key()] = mu  # in the scenario's own unit
        if compliance is not None:
            data["behaviour"]["compliance"] = compliance
        if seed is not None:
            data["control"]["mpc"]["seed"] = seed
        sc = reparse(data, path, limits)
    return sc, compile_spec(sc, source=path) if spec else None


def command_values(args) -> list[str]:
    """The command-line values that changed the scenario, as typed (for the resolved scenario's header)."""
    out = [f"--override {x}" for x in getattr(args, "override", None) or []]
    for opt in ("demand_scale", "mu", "compliance", "seed"):
        v = getattr(args, opt, None)
        if v is not None:
            out.append(f"--{opt.replace('_', '-')} {v:g}")
    return out


def add_executor_argument(p) -> None:
    """``--executor processes|dask|tcp://HOST:PORT`` (mixflow.executors), as every command with many runs has it."""
    p.add_argument(
        "--executor",
        default="processes",
        metavar="processes|dask|tcp://HOST:PORT",
        help="where the runs run: a local process pool (default), a local Dask cluster of --jobs workers, or the "
        "workers of a running Dask scheduler",
    )


def checked_executor(args) -> str:
    """``args.executor``, or a UsageError naming what is wrong with it (a bad name, Dask missing)."""
    from mixflow.errors import UsageError
    from mixflow.executors import executor_problem

    why = executor_problem(args.executor)
    if why is not None:
        raise UsageError(f"--executor: {why}")
    return args.executor


def check_controller_model(scenario: str, path: str) -> None:
    """A controller's model that does not describe the scenario's network fails now, in one line."""
    from mixflow.control.factory import model_mismatch
    from mixflow.errors import UsageError
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import load_scenario

    model = load_scenario(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        why = model_mismatch(compile_spec(load_scenario(scenario)), compile_spec(model))
    if why is not None:
        raise UsageError(f"{path}: --controller-model: {why}")


def at_least(value, option: str, lo: int = 1) -> None:
    """A UsageError unless the count ``value`` of ``option`` (``--jobs``, ``--seeds``) is at least ``lo``; None
    (the option not given) passes."""
    if value is not None and value < lo:
        from mixflow.errors import UsageError

        raise UsageError(f"{option}: must be at least {lo} (got {value})")


def demand_factor(value: float, option: str) -> float:
    """``value`` if it is a factor of the demand a study may take (in (0, 3]), else a UsageError naming ``option``."""
    import math

    if not (math.isfinite(value) and 0.0 < value <= 3.0):
        from mixflow.errors import UsageError

        raise UsageError(f"{option}: must lie in (0, 3] (got {value:g})")
    return value
