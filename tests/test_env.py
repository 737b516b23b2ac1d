"""The gymnasium environment: the checker, episodes against the closed loop, seeding."""

from __future__ import annotations

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from mixflow import compile_spec, no_control, parse_scenario  # noqa: E402
from mixflow.env import MixflowEnv  # noqa: E402
from mixflow.loop import run_policy  # noqa: E402
from mixflow.scenario import load_scenario, scenario_to_dict  # noqa: E402

from .conftest import PAPER  # noqa: E402


@pytest.fixture(scope="module")
def spec():
    d = scenario_to_dict(load_scenario(PAPER))
    d["simulation"]["horizon_s"] = 1800.0
    return compile_spec(parse_scenario(d))


def test_passes_the_gymnasium_checker(spec):
    check_env(MixflowEnv(spec), skip_render_check=True)


def test_doing_nothing_is_the_ngnc_run(spec):
    env = MixflowEnv(spec, guidance=False)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    total, done, n = 0.0, False, 0
    while not done:
        obs, reward, done, truncated, info = env.step(no_control(spec).values)
        assert not truncated and env.observation_space.contains(obs)
        total += reward
        n += 1
    assert n == spec.n_control_steps
    assert -total == pytest.approx(run_policy(spec, "ngnc", progress=False).tts_veh_h, rel=1e-12)
    assert abs(info["conservation_error_veh"]) < 1e-6


def test_random_episodes_are_seeded_and_the_action_matters(spec):
    def episode(seed):
        env = MixflowEnv(spec)
        env.reset(seed=seed)
        env.action_space.seed(seed)
        total, done = 0.0, False
        while not done:
            _, r, done, _, _ = env.step(env.action_space.sample())
            total += r
        return total

    a, b, c = episode(3), episode(3), episode(4)
    assert a == b and a != c
    assert np.isfinite(a) and a < 0


def test_the_observation_is_what_can_be_measured(spec):
    env = MixflowEnv(spec)
    obs, _ = env.reset()
    A = spec.arrays
    nR, nC = len(spec.region_names), len(A.g_exp)
    np.testing.assert_allclose(obs[:nR], [r.initial_accumulation_veh for r in spec.scenario.regions], rtol=1e-6)
    np.testing.assert_allclose(obs[nR : nR + nC], 20.0, rtol=1e-6)  # veh/km, the scenario's initial density
    assert obs[-1] == 0.0
    obs, *_ = env.step(np.ones(spec.n_controls))
    assert obs[-1] == pytest.approx(spec.steps_per_control / spec.n_steps)
