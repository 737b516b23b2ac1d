"""The closed loop: a policy decides every control step, the plant advances (Fig. 8)."""

from __future__ import annotations

import time

import numpy as np

from mixflow.control.policy import Policy, make_policy
from mixflow.model.records import NonFiniteError, check_finite
from mixflow.model.simulate import simulate
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State, initial_state
from mixflow.progress import Progress
from mixflow.results import RunResult

__all__ = ["run_policy"]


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
