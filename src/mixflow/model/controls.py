"""Control vectors by name: what a user (or the ``fixed`` policy) sets, and "do nothing".

The model's control vector is ``[u ..., eta ..., g ...]`` (``spec.control_labels``): a
perimeter rate per boundary direction, a metering rate per on-ramp and, per OD with m
alternatives, m - 1 stick-breaking guidance variables. A vector of ones is *not* "no
control": g = 1 recommends an OD's first route to every compliant driver. Guidance acts
only on the OD pairs that receive it (compliance epsilon there, 0 elsewhere), so a control
is the vector *and* the set of guided OD pairs:

    >>> c = controls(spec, perimeter={"SR1:SR2": 0.5}, guidance={"SR1:SR2": [0.3, 0.7]})
    >>> simulate(spec, initial_state(spec), controls=c)      # SR1 -> SR2 guided, the rest not

:func:`no_control` opens every boundary and ramp and guides nobody (the NGNC policy).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixflow.scenario import ScenarioError, fixed_control_problems

__all__ = ["Controls", "controls", "no_control", "shares_to_guidance"]


@dataclass(frozen=True, eq=False)
class Controls:
    """A constant control: ``values`` [n_controls] in [0, 1] and ``guided`` [n_od] bool."""

    values: np.ndarray
    guided: np.ndarray


def shares_to_guidance(shares) -> np.ndarray:
    """Route shares (summing to 1) -> the m - 1 stick-breaking guidance variables."""
    shares = np.asarray(shares, float)
    g = np.zeros(len(shares) - 1)
    rest = 1.0
    for j in range(len(shares) - 1):
        g[j] = min(max(shares[j] / rest, 0.0), 1.0) if rest > 1e-12 else 0.0
        rest -= shares[j]
    return g


def od_route_map(spec) -> dict[tuple[str, str], list]:
    """(origin, destination) -> the OD's routes in guidance order."""
    return {od: [spec.routes[y] for y in idx] for od, idx in zip(spec.od_pairs, spec.od_route_index, strict=True)}


def no_control(spec) -> Controls:
    """Every boundary and ramp open (u = eta = 1) and no OD guided: the NGNC control."""
    return Controls(values=np.ones(spec.n_controls), guided=np.zeros(len(spec.od_pairs), bool))


def controls(spec, *, perimeter=None, metering=None, guidance=None, source: str = "controls") -> Controls:
    """A constant control by name; what is not given stays open (1) / unguided.

    ``perimeter={"A:B": u}`` (boundary direction A -> B), ``metering={"R:E": eta}`` (on-ramp
    from region R onto E), ``guidance={"O:D": [share, ...]}`` (route shares in the order of
    ``mixflow routes``, summing to 1). Raises :class:`ScenarioError` naming every bad entry.
    """
    fc = {"perimeter": dict(perimeter or {}), "metering": dict(metering or {}), "guidance": dict(guidance or {})}
    for kind in ("perimeter", "metering"):
        fc[kind] = {k: _number(v, source, f"{kind}.{k}") for k, v in fc[kind].items()}
    fc["guidance"] = {
        k: [_number(x, source, f"guidance.{k}") for x in np.atleast_1d(np.asarray(v, dtype=object))]
        for k, v in fc["guidance"].items()
    }
    problems = fixed_control_problems(spec.scenario, fc, od_route_map(spec))
    if problems:
        raise ScenarioError(source, problems=problems)
    values = np.ones(spec.n_controls)
    sl = spec.control_slices()
    for label, val in fc["perimeter"].items():
        values[sl["perimeter"].start + spec.boundary_labels.index(label)] = val
    for label, val in fc["metering"].items():
        values[sl["metering"].start + spec.onramp_labels.index(label)] = val
    guided = np.zeros(len(spec.od_pairs), bool)
    od_labels = [f"{o}:{d}" for o, d in spec.od_pairs]
    for label, shares in fc["guidance"].items():
        d = od_labels.index(label)
        off = sl["guidance"].start + int(spec.arrays.d_goff[d])
        values[off : off + len(shares) - 1] = shares_to_guidance(shares)
        guided[d] = True
    values.setflags(write=False)
    guided.setflags(write=False)
    return Controls(values=values, guided=guided)


def _number(val, source: str, field: str) -> float:
    try:
        x = float(val)
    except (TypeError, ValueError):
        raise ScenarioError(source, field, f"{val!r} is not a number") from None
    if not np.isfinite(x):
        raise ScenarioError(source, field, f"{val!r} is not a finite number")
    return x
