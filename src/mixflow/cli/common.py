"""What the commands share: loading a scenario with the command line's overrides and limits."""

from __future__ import annotations

import warnings

__all__ = ["limits_from", "load"]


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
