"""The closed loop: every control step the policy decides from what it observes, the plant advances (Fig. 8)."""

from __future__ import annotations

import time

import numpy as np

from mixflow.control.factory import make_policy
from mixflow.control.policy import Policy
from mixflow.model.compiled import CompileClock, ensure
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State
from mixflow.plants.base import Plant
from mixflow.plants.model import ModelPlant
from mixflow.progress import Progress
from mixflow.results import RunResult

__all__ = ["run_policy"]


def run_policy(
    spec: NetworkSpec,
    policy: Policy | str,
    *,
    plant: Plant | None = None,
    state: State | None = None,
    mu_per_min: float | None = None,
    compliance: float | None = None,
    progress: bool = True,
    label: str | None = None,
    on_step=None,
) -> RunResult:
    """Run ``policy`` on ``plant`` over the scenario's horizon; return the :class:`RunResult`.

    The plant defaults to :class:`~mixflow.plants.model.ModelPlant` (the model itself, from ``state``
    or the scenario's initial state); ``mu_per_min`` and ``compliance`` set the route choice of the
    model plant and what the policy assumes of it (default: the scenario's). A plant given is made with its
    travellers (its ``mu_per_s`` and ``compliance``, where it has them: the policy assumes those); an
    override it does not already have raises ``ValueError``, since it cannot reach the plant. Every control step T_c:
    ``obs = plant.observe()``, ``plant.apply(policy.decide(spec, obs, k), guided)``,
    ``plant.advance(T_c / T_s)``. ``on_step(k, n)`` is called after each of the n control steps.
    A plant with a ``stats()`` method adds what it returns to the result's ``extra`` (and so to the summary).
    The compiled kernels the plant and the policy name (their ``kernels``) are loaded, or compiled for this
    machine, before the first step (:func:`mixflow.model.compiled.ensure`); that time, and any compiling a
    kernel nobody named needs on the way, is the result's ``compile_s``, and ``wall_s`` is the rest.
    Raises :class:`mixflow.model.records.NonFiniteError` as soon as the plant produces NaN or inf.
    """
    from mixflow.model import checks
    from mixflow.scenario import MAX_MU_PER_S

    checks.spec_arg(spec)
    if state is not None:
        checks.state_arg(spec, state)
    if isinstance(policy, str):
        policy = make_policy(spec, policy)
    t0 = time.perf_counter()
    if mu_per_min is not None:
        mu_per_min = float(checks.real_array(mu_per_min, "mu_per_min", ndim=(0,), lo=0.0, hi=MAX_MU_PER_S * 60))
    if compliance is not None:
        compliance = float(checks.real_array(compliance, "compliance", ndim=(0,), lo=0.0, hi=1.0))
    if plant is not None:
        if state is not None:
            raise ValueError("give either a plant or an initial state of the model plant, not both")
        mu, eps = _plant_drivers(spec, plant, None if mu_per_min is None else mu_per_min / 60.0, compliance)
    else:
        mu = spec.mu_per_s if mu_per_min is None else float(mu_per_min) / 60.0
        eps = spec.compliance if compliance is None else float(compliance)
        plant = ModelPlant(spec, state=state, mu_per_s=mu, compliance=eps)
    compile_s = ensure(spec, {*getattr(plant, "kernels", ()), *getattr(policy, "kernels", ())})
    obs = plant.reset()
    policy.reset(spec, mu_per_s=mu, compliance=eps)
    guided = np.asarray(policy.guided(spec), bool)
    spc, nck = spec.steps_per_control, spec.n_control_steps
    chunks, applied = [], []
    with (
        CompileClock() as clock,
        Progress(nck, label or policy.name, unit="control step", enabled=progress and not policy.open_loop) as bar,
    ):
        for kc in range(nck):
            c = np.asarray(policy.decide(spec, obs, kc), float)
            plant.apply(c, np.asarray(policy.guided(spec), bool))  # (the MPC's deadband may guide nobody)
            recs = plant.advance(spc)
            chunks.append(recs)
            applied.append(np.repeat(c[None], len(recs), axis=0))
            obs = plant.observe()
            bar.update(1)
            if on_step is not None:
                on_step(kc + 1, nck)
    extra = dict(policy.stats())
    plant_stats = getattr(plant, "stats", None)
    if callable(plant_stats):  # e.g. the SUMO plant's teleports and trips (summary.json's "sumo")
        extra.update(plant_stats())
    return RunResult(
        spec=spec,
        policy=policy.name,
        records=np.concatenate(chunks),
        controls=np.concatenate(applied),
        conservation_error_veh=plant.conservation_error_veh,
        wall_s=time.perf_counter() - t0 - compile_s - clock.seconds,
        compile_s=compile_s + clock.seconds,
        mu_per_min=mu * 60.0,
        compliance=eps,
        extra=extra,
        guided=guided,
        plant=plant.name,
    )


def _plant_drivers(spec: NetworkSpec, plant: Plant, mu_per_s: float | None, compliance: float | None):
    """(mu per s, compliance) of a plant's travellers, the scenario's where it does not say; an override the
    plant does not have cannot reach it (it was made with its travellers): ValueError."""
    have = {"mu_per_s": getattr(plant, "mu_per_s", None), "compliance": getattr(plant, "compliance", None)}
    for name, want, shown in (("mu_per_s", mu_per_s, "mu_per_min"), ("compliance", compliance, "compliance")):
        got = have[name]
        if want is not None and (got is None or abs(float(got) - want) > 1e-12 * max(1.0, abs(want))):
            scale = 60.0 if shown == "mu_per_min" else 1.0
            its = "it does not say theirs" if got is None else f"its travellers have {shown} = {float(got) * scale:g}"
            raise ValueError(
                f"{shown} = {want * scale:g} cannot reach the plant given (the {plant.name} plant: {its}); "
                "make the plant with it"
            )
    mu = spec.mu_per_s if have["mu_per_s"] is None else float(have["mu_per_s"])
    eps = spec.compliance if have["compliance"] is None else float(have["compliance"])
    return mu, eps
