"""Policies: who sets the controls, and the interface the closed loop asks of them.

A policy decides, at every control step k_c (every T_c), one control vector
``[u ..., eta ..., g ...]`` (spec.control_labels) from what it observes of the plant; it also
says which OD pairs receive guidance (their drivers comply with rate epsilon, eq. (33)): the rest
choose by the logit alone. :func:`mixflow.loop.run_policy` drives any policy on any plant.

* ``ngnc``  -- no guidance, no control: u = eta = 1, every OD left to the logit;
* ``fixed`` -- constant controls from the scenario's ``[fixed_control]`` table and the
  command line (``perimeter.SR1:SR2=0.5``, ``metering.SR1:E12=0.8``,
  ``guidance.SR1:SR2=0.7,0.3``); what is not given is open (1) / unguided;
* ``ncgc``, ``cgc`` (:mod:`mixflow.control.mpc`), ``alinea``, ``perimeter``,
  ``alinea+perimeter`` (:mod:`mixflow.control.feedback`).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from mixflow.model.controls import controls, shares_to_guidance
from mixflow.model.spec import NetworkSpec
from mixflow.plants.base import Observation

__all__ = [
    "Policy",
    "BasePolicy",
    "NoControl",
    "FixedControlPolicy",
    "shares_to_guidance",
    "POLICIES",
]

POLICIES = ("ngnc", "fixed", "ncgc", "cgc", "alinea", "perimeter", "alinea+perimeter")


@runtime_checkable
class Policy(Protocol):
    """Everything :func:`mixflow.loop.run_policy` asks of a policy."""

    name: str
    open_loop: bool  # True: its decisions do not depend on what it observes

    def reset(self, spec: NetworkSpec, *, mu_per_s: float, compliance: float) -> None:
        """Start again: forget past decisions; the route choice the policy may assume (mu, epsilon)."""

    def guided(self, spec: NetworkSpec) -> np.ndarray:
        """[n_od] bool: which OD pairs receive guidance (during the control step decided last; before the first
        decision, the policy's own: what the run reports)."""

    def decide(self, spec: NetworkSpec, obs: Observation, k_ctrl: int) -> np.ndarray:
        """The control vector applied during control step ``k_ctrl``, from the observation at its start."""

    def stats(self) -> dict:
        """What the run's summary should report of the policy (e.g. decision times); may be empty."""


class BasePolicy:
    """Defaults for the optional parts of :class:`Policy`: no state to reset, no guidance, no stats."""

    name = "policy"
    open_loop = False

    def reset(self, spec: NetworkSpec, *, mu_per_s: float, compliance: float) -> None:  # noqa: B027 - optional
        pass

    def guided(self, spec: NetworkSpec) -> np.ndarray:
        return np.zeros(len(spec.od_pairs), bool)

    def stats(self) -> dict:
        return {}


class NoControl(BasePolicy):
    """NGNC: no guidance and no control."""

    name = "ngnc"
    open_loop = True

    def decide(self, spec, obs, k_ctrl):
        return np.ones(spec.n_controls)


class FixedControlPolicy(BasePolicy):
    """Constant perimeter rates, metering rates and guidance shares (:func:`mixflow.model.controls.controls`)."""

    open_loop = True

    def __init__(self, spec: NetworkSpec, *, perimeter=None, metering=None, guidance=None, source="(fixed)"):
        self.name = "fixed"
        c = controls(spec, perimeter=perimeter, metering=metering, guidance=guidance, source=source)
        self.ctrl = c.values
        self._guided = c.guided

    def guided(self, spec):
        return self._guided

    def decide(self, spec, obs, k_ctrl):
        return self.ctrl
