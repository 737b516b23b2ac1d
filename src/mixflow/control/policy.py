"""Policies: who sets the controls, and the closed loop that applies them.

A policy decides, at every control step k_c (every T_c), one control vector
``[u ..., eta ..., g ...]`` (spec.control_labels) from the current state; it also says
which OD pairs receive guidance (their drivers comply with rate epsilon, eq. (33)):
the rest choose by the logit alone.

* ``ngnc``  -- no guidance, no control: u = eta = 1, every OD left to the logit;
* ``fixed`` -- constant controls from the scenario's ``[fixed_control]`` table and the
  command line (``perimeter.SR1:SR2=0.5``, ``metering.SR1:E12=0.8``,
  ``guidance.SR1:SR2=0.7,0.3``); what is not given is open (1) / unguided.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from mixflow.model.controls import controls, shares_to_guidance
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State
from mixflow.scenario import ScenarioError

__all__ = [
    "Policy",
    "NoControl",
    "FixedControlPolicy",
    "make_policy",
    "parse_assignments",
    "shares_to_guidance",
]


class Policy(Protocol):
    name: str

    def guided(self, spec: NetworkSpec) -> np.ndarray:
        """[n_od] bool: which OD pairs receive guidance."""

    def decide(self, spec: NetworkSpec, state: State, k_ctrl: int) -> np.ndarray:
        """The control vector applied during control step ``k_ctrl``."""


class NoControl:
    """NGNC: no guidance and no control."""

    name = "ngnc"
    open_loop = True

    def guided(self, spec):
        return np.zeros(len(spec.od_pairs), bool)

    def decide(self, spec, state, k_ctrl):
        return np.ones(spec.n_controls)


class FixedControlPolicy:
    """Constant perimeter rates, metering rates and guidance shares (:func:`mixflow.controls.controls`)."""

    open_loop = True

    def __init__(self, spec: NetworkSpec, *, perimeter=None, metering=None, guidance=None, source="(fixed)"):
        self.name = "fixed"
        c = controls(spec, perimeter=perimeter, metering=metering, guidance=guidance, source=source)
        self.ctrl = c.values
        self._guided = c.guided

    def guided(self, spec):
        return self._guided

    def decide(self, spec, state, k_ctrl):
        return self.ctrl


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


def make_policy(spec: NetworkSpec, name: str, *, overrides: list[str] | None = None, source: str = "") -> Policy:
    if name == "ngnc":
        if overrides:
            raise ScenarioError("--set", overrides[0], "control values apply to the fixed policy only")
        return NoControl()
    if name == "fixed":
        fc = spec.scenario.fixed_control
        per, met, gui = dict(fc.perimeter), dict(fc.metering), dict(fc.guidance)
        if overrides:  # the scenario's own values were checked on load: problems are the overrides'
            ov = parse_assignments(overrides)
            per.update(ov["perimeter"])
            met.update(ov["metering"])
            gui.update(ov["guidance"])
        src = "--set" if overrides else (source or "fixed_control")
        return FixedControlPolicy(spec, perimeter=per, metering=met, guidance=gui, source=src)
    from mixflow.control import make_controller  # the MPC and feedback policies

    return make_controller(spec, name)
