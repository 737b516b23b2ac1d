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

import time
from typing import Protocol

import numpy as np

from .controls import controls, shares_to_guidance
from .progress import Progress
from .records import NonFiniteError, check_finite
from .results import RunResult
from .scenario import ScenarioError
from .simulate import simulate
from .spec import NetworkSpec
from .state import State, initial_state

__all__ = [
    "Policy",
    "NoControl",
    "FixedControlPolicy",
    "run_policy",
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
    from .control import make_controller  # the MPC and feedback policies

    return make_controller(spec, name)


def run_policy(
    spec: NetworkSpec,
    policy: Policy | str,
    *,
    state: State | None = None,
    mu_per_min: float | None = None,
    compliance: float | None = None,
    progress: bool = True,
    label: str | None = None,
    on_step=None,
) -> RunResult:
    """Run ``policy`` on the plant (the model itself) over the scenario's horizon.

    ``on_step(k, n)`` is called after each of the n control steps of a closed-loop policy.
    Raises :class:`mixflow.records.NonFiniteError` as soon as the model produces NaN or inf.
    """
    if isinstance(policy, str):
        policy = make_policy(spec, policy)
    t0 = time.perf_counter()
    st = initial_state(spec) if state is None else state
    mu_min = spec.mu_per_s * 60.0 if mu_per_min is None else float(mu_per_min)
    eps = spec.compliance if compliance is None else float(compliance)
    mu = mu_min / 60.0
    eps_od = np.where(policy.guided(spec), eps, 0.0)
    spc = spec.steps_per_control
    nck = spec.n_control_steps
    if getattr(policy, "open_loop", False):
        ctrl = np.array([policy.decide(spec, st, kc) for kc in range(nck)])
        ro = simulate(spec, st, controls=ctrl[None], mu_per_s=mu, compliance=eps_od, record=True)
        recs = ro.records[0]
        check_finite(spec, recs)
        _check_state(spec, ro.state, spec.n_steps)
        err = float(ro.max_error[0])
        steps_ctrl = np.repeat(ctrl, spc, axis=0)[: spec.n_steps]
    else:
        if hasattr(policy, "reset"):
            policy.reset(spec, mu_per_s=mu, compliance=eps)
        chunks, applied, err = [], [], 0.0
        with Progress(nck, label or policy.name, unit="control step", enabled=progress) as bar:
            for kc in range(nck):
                c = np.asarray(policy.decide(spec, st, kc), float)
                k0 = kc * spc
                n = min(spc, spec.n_steps - k0)
                ro = simulate(
                    spec,
                    st,
                    controls=c[None, None],
                    start_step=k0,
                    n_steps=n,
                    mu_per_s=mu,
                    compliance=eps_od,
                    record=True,
                    parallel=False,
                )
                check_finite(spec, ro.records[0], start_step=k0)
                _check_state(spec, ro.state, k0 + n)
                st = ro.state
                chunks.append(ro.records[0])
                applied.append(np.repeat(c[None], n, axis=0))
                err = max(err, float(ro.max_error[0]))
                bar.update(1)
                if on_step is not None:
                    on_step(kc + 1, nck)
        recs = np.concatenate(chunks)
        steps_ctrl = np.concatenate(applied)
    extra = policy.stats() if hasattr(policy, "stats") else {}
    return RunResult(
        spec=spec,
        policy=policy.name,
        records=recs,
        controls=steps_ctrl,
        conservation_error_veh=err,
        wall_s=time.perf_counter() - t0,
        mu_per_min=mu_min,
        compliance=eps,
        extra=extra,
        guided=np.asarray(policy.guided(spec), bool),
    )


def _check_state(spec: NetworkSpec, st: State, k: int) -> None:
    for name, a in zip(("n", "K", "Kon", "Koff", "queue", "cum"), st.arrays(), strict=True):
        if not np.all(np.isfinite(a)):
            raise NonFiniteError(
                f"the model produced a non-finite state ({name}) at t = {k * float(spec.arrays.ts):g} s; "
                "a parameter of the scenario is probably out of range"
            )
