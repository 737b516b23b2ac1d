"""Policies by name: what ``--policy`` and ``run_policy(spec, "cgc")`` build, with the scenario's settings."""

from __future__ import annotations

from mixflow.control.feedback import FeedbackPolicy
from mixflow.control.mpc import MPCPolicy
from mixflow.control.policy import POLICIES, FixedControlPolicy, NoControl, Policy
from mixflow.errors import ScenarioError
from mixflow.model.spec import NetworkSpec

__all__ = ["make_policy", "model_mismatch", "parse_assignments"]


def parse_assignments(items: list[str], source: str = "--set") -> dict[str, dict]:
    """``["perimeter.SR1:SR2=0.5", "guidance.SR1:SR2=0.7,0.3"]`` -> {kind: {label: value}}."""
    out: dict[str, dict] = {"perimeter": {}, "metering": {}, "guidance": {}}
    for item in items:
        key, sep, val = item.partition("=")
        kind, dot, label = key.partition(".")
        if not sep or not dot or not label:
            raise ScenarioError(source, item, "expected KIND.LABEL=VALUE, e.g. perimeter.SR1:SR2=0.5")
        if kind not in out:
            raise ScenarioError(source, item, f"unknown control kind {kind!r} (perimeter, metering, guidance)")
        if kind == "guidance":
            out[kind][label] = [v for v in val.split(",")]
        else:
            out[kind][label] = val
    return out


def model_mismatch(spec: NetworkSpec, model: NetworkSpec) -> str | None:
    """Why ``model`` cannot be the controller's model of the plant ``spec`` (None: it can). Controls and
    observations are read by position, so both need the same regions, expressways and their cells, routes,
    controls and clock."""
    cells = lambda s: list(s.arrays.e_last - s.arrays.e_first)  # noqa: E731
    for what, a, b in (
        ("regions", model.region_names, spec.region_names),
        ("expressways", model.expressway_names, spec.expressway_names),
        ("expressway cells", cells(model), cells(spec)),
        ("routes", [r.label for r in model.routes], [r.label for r in spec.routes]),
        ("controls", model.control_labels, spec.control_labels),
        ("time step", [float(model.arrays.ts)], [float(spec.arrays.ts)]),
        ("steps", [model.n_steps, model.steps_per_control], [spec.n_steps, spec.steps_per_control]),
    ):
        if list(a) != list(b):
            return f"its {what} differ from the scenario's ({list(a)[:4]} ...)"
    return None


def make_policy(
    spec: NetworkSpec,
    name: str,
    *,
    overrides: list[str] | dict | None = None,
    source: str = "",
    model: NetworkSpec | None = None,
    estimator=None,
) -> Policy:
    """The policy ``name`` with the scenario's settings. ``model`` is the network as the controller knows it
    (default ``spec``): the MPC (cgc, ncgc) predicts with it, the feedback baselines take their set-points from
    it; ``estimator`` turns observations into the MPC's model states (default: the model plant's exact state).
    ``overrides``: the fixed policy's control values, as ``--set`` items or as :func:`parse_assignments` made
    them (parsed once)."""
    if isinstance(overrides, list):
        overrides = parse_assignments(overrides) if overrides else None
    if overrides is not None and not any(overrides.values()):
        overrides = None
    if name == "ngnc":
        if overrides:
            first = next(f"{k}.{label}" for k, v in overrides.items() for label in v)
            raise ScenarioError("--set", first, "control values apply to the fixed policy only")
        return NoControl()
    if name == "fixed":
        fc = spec.scenario.fixed_control
        per, met, gui = dict(fc.perimeter), dict(fc.metering), dict(fc.guidance)
        if overrides:  # the scenario's own values were checked on load: problems are the overrides'
            per.update(overrides["perimeter"])
            met.update(overrides["metering"])
            gui.update(overrides["guidance"])
        src = "--set" if overrides else (source or "fixed_control")
        return FixedControlPolicy(spec, perimeter=per, metering=met, guidance=gui, source=src)
    control = spec.scenario.control
    if name in ("cgc", "ncgc"):
        return MPCPolicy(spec, name, control.mpc, model=model, estimator=estimator)
    if name in ("alinea", "perimeter", "alinea+perimeter"):
        return FeedbackPolicy(
            spec,
            alinea=control.alinea if "alinea" in name else None,
            perimeter=control.perimeter if "perimeter" in name else None,
            model=model,
        )
    raise ValueError(f"unknown policy {name!r} (known: {', '.join(POLICIES)})")
