"""The plant interface: the loop drives any plant, controllers see only observations."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mixflow import compile_spec, initial_state, parse_scenario, simulate
from mixflow.control import MPCPolicy
from mixflow.control.policy import FixedControlPolicy
from mixflow.loop import run_policy
from mixflow.model.records import record_layout
from mixflow.plants.base import Observation, Plant
from mixflow.plants.model import ModelPlant

from .conftest import two_regions

FAST = {"prediction_steps": 3, "control_steps": 1, "particles": 6, "iterations": 4, "patience": 2}


def spec_of(horizon=900.0, **mpc):
    d = two_regions(horizon=horizon)
    d["control"] = {"mpc": {**FAST, **mpc}}
    return compile_spec(parse_scenario(copy.deepcopy(d)))


class RecordingPlant:
    """A plant that records what the loop gives it, and passes everything to the model plant."""

    name = "recording"

    def __init__(self, spec, *, hide_state=False):
        self.inner = ModelPlant(spec)
        self.spec = spec
        self.hide_state = hide_state
        self.applied, self.advanced, self.resets = [], [], 0

    @property
    def step(self):
        return self.inner.step

    @property
    def conservation_error_veh(self):
        return self.inner.conservation_error_veh

    def reset(self, *, seed=None):
        self.resets += 1
        return self._hide(self.inner.reset(seed=seed))

    def observe(self):
        return self._hide(self.inner.observe())

    def apply(self, controls, guided):
        self.applied.append((np.array(controls, float), np.array(guided, bool)))
        self.inner.apply(controls, guided)

    def advance(self, n_steps):
        self.advanced.append(n_steps)
        return self.inner.advance(n_steps)

    def _hide(self, obs):
        if not self.hide_state:
            return obs
        return Observation(**{**obs.__dict__, "state": None, "leg_accumulation": None})


def test_the_loop_gives_the_plant_what_the_policy_decides():
    spec = spec_of()
    plant = RecordingPlant(spec)
    assert isinstance(plant, Plant)
    pol = FixedControlPolicy(spec, perimeter={"A:B": 0.4}, guidance={"A:B": [0.2, 0.8]})
    res = run_policy(spec, pol, plant=plant, progress=False)
    assert plant.resets == 1
    assert plant.advanced == [spec.steps_per_control] * spec.n_control_steps
    assert len(plant.applied) == spec.n_control_steps
    for c, g in plant.applied:
        np.testing.assert_array_equal(c, pol.ctrl)
        np.testing.assert_array_equal(g, pol.guided(spec))
    np.testing.assert_array_equal(res.controls, np.repeat(pol.ctrl[None], spec.n_steps, axis=0))
    assert res.summary()["plant"] == "recording"
    # the records are the plant's: the same as the model plant run directly
    direct = run_policy(spec, pol, progress=False)
    np.testing.assert_array_equal(res.records, direct.records)
    assert direct.summary()["plant"] == "model"


def test_advancing_in_slices_is_the_whole_run():
    spec = spec_of()
    c = np.ones(spec.n_controls)
    whole = simulate(spec, initial_state(spec), controls=c, compliance=0.0)
    plant = ModelPlant(spec)
    plant.apply(c, np.zeros(len(spec.od_pairs), bool))
    recs = np.concatenate([plant.advance(n) for n in (1, 5, 7, 30, 10**6)])
    np.testing.assert_array_equal(recs, whole.records[0])
    assert plant.step == spec.n_steps and plant.advance(6).shape[0] == 0
    for a, b in zip(plant.state.arrays(), whole.state.arrays(), strict=True):
        np.testing.assert_array_equal(a, b)


def test_observation_is_consistent_with_the_state():
    spec = spec_of()
    plant = ModelPlant(spec)
    plant.apply(np.full(spec.n_controls, 0.3), np.ones(len(spec.od_pairs), bool))
    plant.advance(40)
    obs = plant.observe()
    st = obs.state
    assert obs.step == 40 and obs.time_s == 40 * spec.arrays.ts
    np.testing.assert_allclose(obs.region_accumulation, st.region_accumulation(spec)[0])
    np.testing.assert_allclose(obs.cell_density, st.K[0].sum(1))
    np.testing.assert_allclose(obs.origin_queue.sum(), st.queue.sum())
    groups, _, _ = record_layout(spec)
    assert set(obs.flows) == {"region_M", "region_F", "boundary_flow", "onramp_flow", "exp_out"}
    # the observation is a copy: changing it changes nothing in the plant
    obs.state.n[:] = 0.0
    assert plant.observe().region_accumulation.sum() > 0


def test_bad_controls_are_refused():
    spec = spec_of()
    plant = ModelPlant(spec)
    with pytest.raises(ValueError, match="shape"):
        plant.apply(np.ones(spec.n_controls + 1), np.zeros(len(spec.od_pairs), bool))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        plant.apply(np.full(spec.n_controls, 1.5), np.zeros(len(spec.od_pairs), bool))
    with pytest.raises(ValueError, match="either a plant or an initial state"):
        run_policy(spec, "ngnc", plant=plant, state=initial_state(spec), progress=False)


def test_the_mpc_needs_an_estimate_where_the_plant_hides_its_state():
    spec = spec_of(horizon=300.0)
    with pytest.raises(ValueError, match="state estimator"):
        run_policy(spec, "cgc", plant=RecordingPlant(spec, hide_state=True), progress=False)

    class FromTheModel:  # an estimator with its own source of the state
        def __init__(self):
            self.seen = []

        def estimate(self, model, obs):
            self.seen.append(obs.step)
            return model_plant.state

    model_plant = ModelPlant(spec)
    est = FromTheModel()
    pol = MPCPolicy(spec, "cgc", spec.scenario.control.mpc, estimator=est)
    plant = RecordingPlant(spec, hide_state=True)
    plant.inner = model_plant
    res = run_policy(spec, pol, plant=plant, progress=False)
    assert est.seen == [k * spec.steps_per_control for k in range(spec.n_control_steps)]
    same = run_policy(spec, "cgc", progress=False)
    np.testing.assert_array_equal(res.controls, same.controls)


def test_the_controllers_model_can_differ_from_the_plant():
    plant_spec = spec_of(horizon=600.0)
    d = two_regions(horizon=600.0)
    d["control"] = {"mpc": FAST}
    for x in d["demand"]:
        x["rates_veh_s"] = [r * 1.5 for r in x["rates_veh_s"]]  # the controller expects 50% more demand
    model_spec = compile_spec(parse_scenario(d))
    wrong = MPCPolicy(plant_spec, "cgc", plant_spec.scenario.control.mpc, model=model_spec)
    a = run_policy(plant_spec, wrong, progress=False)
    b = run_policy(plant_spec, "cgc", progress=False)
    assert not np.array_equal(a.controls, b.controls)
    assert abs(a.conservation_error_veh) < 1e-6


def test_every_policy_is_a_policy():
    from mixflow.control.factory import make_policy
    from mixflow.control.policy import POLICIES, Policy

    spec = spec_of(horizon=300.0)
    for name in POLICIES:
        pol = make_policy(spec, name)
        assert isinstance(pol, Policy), name
        pol.reset(spec, mu_per_s=spec.mu_per_s, compliance=spec.compliance)
        assert pol.guided(spec).shape == (len(spec.od_pairs),)
        assert isinstance(pol.stats(), dict)


def test_the_library_does_not_import_the_command_line():
    import subprocess
    import sys

    from .conftest import SUBPROCESS_ENV

    code = (
        "import sys, mixflow, mixflow.experiments.casestudy, mixflow.calibration.pipeline, mixflow.env;"
        "print([m for m in sys.modules if m.startswith('mixflow.cli')])"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=SUBPROCESS_ENV, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
