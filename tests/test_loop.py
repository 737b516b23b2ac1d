"""The closed loop (mixflow.loop.run_policy): what it asks of the plant and the policy, in which order, and what
the result keeps of it; an override that cannot reach the plant given is refused."""

from __future__ import annotations

import numpy as np
import pytest

from mixflow.control.policy import BasePolicy
from mixflow.loop import run_policy
from mixflow.plants.model import ModelPlant


class _LoggingPlant(ModelPlant):
    """The model plant, writing down every call the loop makes."""

    def __init__(self, spec, log, **kw):
        self.log, self.chunks = [], []
        super().__init__(spec, **kw)  # (resets once: not the loop's call)
        self.log = log

    def reset(self, *, seed=None):
        self.log.append(("reset",))
        self._quiet = True  # (the model plant's reset observes for itself: not a call of the loop)
        try:
            return super().reset(seed=seed)
        finally:
            self._quiet = False

    def observe(self):
        obs = super().observe()
        if not getattr(self, "_quiet", False):
            self.log.append(("observe", obs.step))
        return obs

    def apply(self, controls, guided):
        self.log.append(("apply", tuple(np.round(controls, 6))))
        super().apply(controls, guided)

    def advance(self, n_steps):
        self.log.append(("advance", n_steps))
        recs = super().advance(n_steps)
        self.chunks.append(recs.copy())
        return recs

    def stats(self):
        return {"calls": len(self.log)}


class _Scripted(BasePolicy):
    """Perimeter rate 1 - k / (2 n) at control step k, every other control 1; remembers what it saw."""

    name = "scripted"

    def __init__(self, log):
        self.log = log
        self.assumed = None

    def reset(self, spec, *, mu_per_s, compliance):
        self.assumed = (mu_per_s, compliance)
        self.log.append(("policy.reset",))

    def decide(self, spec, obs, k):
        self.log.append(("decide", k, obs.step))
        c = np.ones(spec.n_controls)
        c[spec.control_slices()["perimeter"]] = 1.0 - k / (2.0 * spec.n_control_steps)
        return c

    def stats(self):
        return {"decided": sum(1 for x in self.log if x[0] == "decide")}


def test_each_control_step_observes_decides_applies_and_advances_in_that_order(small_spec):
    """Hand-traced: reset, then per control step k: the policy decides from the observation at step k T_c / T_s,
    the plant applies that decision and advances T_c / T_s steps; ``on_step(k + 1, n)`` after each. The result's
    records are the plant's, its controls each step's decision, its extra the policy's and the plant's stats."""
    spec = small_spec
    log, steps = [], []
    plant = _LoggingPlant(spec, log, compliance=0.25)
    pol = _Scripted(log)
    res = run_policy(spec, pol, plant=plant, progress=False, on_step=lambda k, n: steps.append((k, n)))
    spc, n = spec.steps_per_control, spec.n_control_steps
    expected = [("reset",), ("policy.reset",)]
    for k in range(n):
        rate = round(1.0 - k / (2.0 * n), 6)
        controls = tuple(np.round(np.where(np.arange(spec.n_controls) < len(spec.boundary_labels), rate, 1.0), 6))
        expected += [("decide", k, k * spc), ("apply", controls), ("advance", spc), ("observe", (k + 1) * spc)]
    assert spec.control_slices()["perimeter"] == slice(0, len(spec.boundary_labels))
    assert log == expected
    assert steps == [(k + 1, n) for k in range(n)]
    np.testing.assert_array_equal(res.records, np.concatenate(plant.chunks))
    assert res.records.shape[0] == res.controls.shape[0] == n * spc
    perim = res.controls[:, spec.control_slices()["perimeter"]]
    np.testing.assert_allclose(perim[:, 0], 1.0 - (np.arange(n * spc) // spc) / (2.0 * n))
    assert res.extra == {"decided": n, "calls": len(expected)}
    # the policy assumes the plant's travellers, and the result reports them
    assert pol.assumed == (spec.mu_per_s, 0.25) and res.compliance == 0.25
    assert res.conservation_error_veh == plant.conservation_error_veh < 1e-6


def test_without_a_plant_the_loop_makes_the_model_plant_with_the_overrides(small_spec):
    """No plant given: the model plant with ``mu_per_min`` and ``compliance`` as given, the policy told the same,
    and a run from ``state`` the same as the plant made from it by hand."""
    from mixflow.model.state import initial_state

    spec = small_spec
    log = []
    pol = _Scripted(log)
    res = run_policy(spec, pol, mu_per_min=0.6, compliance=0.75, progress=False)
    assert pol.assumed == pytest.approx((0.01, 0.75)) and res.mu_per_min == pytest.approx(0.6)
    st = initial_state(spec)
    by_hand = run_policy(spec, _Scripted([]), plant=ModelPlant(spec, state=st, mu_per_s=0.01, compliance=0.75),
                         progress=False)  # fmt: skip
    np.testing.assert_array_equal(res.records, by_hand.records)
    with pytest.raises(ValueError, match="either a plant or an initial state"):
        run_policy(spec, "ngnc", plant=ModelPlant(spec), state=st, progress=False)


def test_run_policy_refuses_an_override_that_cannot_reach_the_plant_given(small_spec):
    """A plant is made with its travellers: an override run_policy cannot pass on raises, naming it; without one
    the policy assumes the plant's own travellers, and the result reports them."""
    spec = small_spec
    with pytest.raises(
        ValueError,
        match=r"compliance = 0.3 cannot reach the plant given \(the model plant: its "
        r"travellers have compliance = 0.5\)",
    ):
        run_policy(spec, "ngnc", plant=ModelPlant(spec, compliance=0.5), compliance=0.3, progress=False)
    with pytest.raises(ValueError, match=r"mu_per_min = 0.6 cannot reach the plant given"):
        run_policy(spec, "ngnc", plant=ModelPlant(spec), mu_per_min=0.6, progress=False)
    res = run_policy(spec, "ngnc", plant=ModelPlant(spec, compliance=0.25), progress=False)
    assert res.compliance == 0.25
    same = run_policy(spec, "ngnc", plant=ModelPlant(spec, compliance=0.25), compliance=0.25, progress=False)
    assert same.compliance == 0.25
