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


def shares_to_guidance(shares) -> np.ndarray:
    """Route shares (summing to 1) -> the m-1 stick-breaking guidance variables."""
    shares = np.asarray(shares, float)
    g = np.zeros(len(shares) - 1)
    rest = 1.0
    for j in range(len(shares) - 1):
        g[j] = min(max(shares[j] / rest, 0.0), 1.0) if rest > 1e-12 else 0.0
        rest -= shares[j]
    return g


class FixedControlPolicy:
    """Constant perimeter rates, metering rates and guidance shares."""

    open_loop = True

    def __init__(self, spec: NetworkSpec, *, perimeter=None, metering=None, guidance=None, source="(fixed)"):
        self.name = "fixed"
        ctrl = np.ones(spec.n_controls)
        sl = spec.control_slices()
        guided = np.zeros(len(spec.od_pairs), bool)
        for label, val in (perimeter or {}).items():
            if label not in spec.boundary_labels:
                raise ScenarioError(
                    source,
                    f"perimeter.{label}",
                    f"unknown boundary direction (known: {', '.join(spec.boundary_labels)})",
                )
            ctrl[sl["perimeter"].start + spec.boundary_labels.index(label)] = _unit(val, source, f"perimeter.{label}")
        for label, val in (metering or {}).items():
            if label not in spec.onramp_labels:
                raise ScenarioError(
                    source, f"metering.{label}", f"unknown on-ramp (known: {', '.join(spec.onramp_labels)})"
                )
            ctrl[sl["metering"].start + spec.onramp_labels.index(label)] = _unit(val, source, f"metering.{label}")
        od_labels = [f"{o}:{d}" for o, d in spec.od_pairs]
        for label, shares in (guidance or {}).items():
            if label not in od_labels:
                raise ScenarioError(
                    source, f"guidance.{label}", "unknown OD pair (give ORIGIN:DESTINATION with demand)"
                )
            d = od_labels.index(label)
            m = len(spec.od_route_index[d])
            if m < 2:
                raise ScenarioError(source, f"guidance.{label}", "this OD pair has a single route")
            shares = [_unit(s, source, f"guidance.{label}") for s in np.atleast_1d(shares)]
            if len(shares) != m:
                routes = ", ".join(spec.routes[y].label for y in spec.od_route_index[d])
                raise ScenarioError(source, f"guidance.{label}", f"give {m} route shares, in the order {routes}")
            if abs(sum(shares) - 1.0) > 1e-6:
                raise ScenarioError(source, f"guidance.{label}", f"route shares sum to {sum(shares):g}, not 1")
            off = sl["guidance"].start + int(spec.arrays.d_goff[d])
            ctrl[off : off + m - 1] = shares_to_guidance(shares)
            guided[d] = True
        self.ctrl = ctrl
        self._guided = guided

    def guided(self, spec):
        return self._guided

    def decide(self, spec, state, k_ctrl):
        return self.ctrl


def _unit(val, source, field) -> float:
    try:
        x = float(val)
    except (TypeError, ValueError):
        raise ScenarioError(source, field, f"{val!r} is not a number") from None
    if not (0.0 <= x <= 1.0):
        raise ScenarioError(source, field, f"{x:g} is outside [0, 1]")
    return x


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
        if overrides:
            ov = parse_assignments(overrides)
            per.update(ov["perimeter"])
            met.update(ov["metering"])
            gui.update(ov["guidance"])
        return FixedControlPolicy(spec, perimeter=per, metering=met, guidance=gui, source=source or "fixed_control")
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
    """
    if isinstance(policy, str):
        policy = make_policy(spec, policy)
    t0 = time.perf_counter()
    st = initial_state(spec) if state is None else state
    mu_min = spec.scenario.behaviour.logit_mu_per_min if mu_per_min is None else float(mu_per_min)
    eps = spec.compliance if compliance is None else float(compliance)
    mu = mu_min / 60.0
    eps_od = np.where(policy.guided(spec), eps, 0.0)
    spc = spec.steps_per_control
    nck = spec.n_control_steps
    if getattr(policy, "open_loop", False):
        ctrl = np.array([policy.decide(spec, st, kc) for kc in range(nck)])
        ro = simulate(spec, st, controls=ctrl[None], mu_per_s=mu, compliance=eps_od, record=True)
        recs = ro.records[0]
        err = float(ro.max_error[0])
        steps_ctrl = np.repeat(ctrl, spc, axis=0)[: spec.n_steps]
    else:
        bar = _progress(nck, f"{label or policy.name}", progress)
        if hasattr(policy, "reset"):
            policy.reset(spec, mu_per_s=mu, compliance=eps)
        chunks, applied, err = [], [], 0.0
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
            st = ro.state
            chunks.append(ro.records[0])
            applied.append(np.repeat(c[None], n, axis=0))
            err = max(err, float(ro.max_error[0]))
            if bar is not None:
                bar.update(1)
            if on_step is not None:
                on_step(kc + 1, nck)
        if bar is not None:
            bar.close()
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


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="step", leave=False, mininterval=0.5)
