"""What the commands share: loading a scenario with the command line's overrides and limits."""

from __future__ import annotations

import warnings

__all__ = ["add_executor_argument", "check_controller_model", "checked_executor", "limits_from", "load"]


def limits_from(args):
    from mixflow.limits import Limits

    return Limits(allow_large=bool(getattr(args, "allow_large", False)))


def load(path: str, *, limits=None, mu=None, compliance=None, seed=None):
    """Load, apply command-line overrides, validate again; return (scenario, spec)."""
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

    sc = load_scenario(path, limits=limits)
    if mu is not None or compliance is not None or seed is not None:
        data = scenario_to_dict(sc)
        if mu is not None:
            data["behaviour"][sc.behaviour.mu_key()] = mu  # in the scenario's own unit
        if compliance is not None:
            data["behaviour"]["compliance"] = compliance
        if seed is not None:
            data["control"]["mpc"]["seed"] = seed
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the file's warnings were given once already
            sc = parse_scenario(data, source=f"{path} (with command-line values)", limits=limits)
    return sc, compile_spec(sc, source=path)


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
