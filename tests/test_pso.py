"""The particle swarm on standard functions and a tiny MPC problem solved by brute force."""

from __future__ import annotations

import numpy as np
import pytest

from mixflow.control.optim import Budget, minimise

from .conftest import tiny_metering_problem


def sphere(X):
    return ((X - 0.3) ** 2).sum(1)


def rosenbrock(X):
    return ((1 - X[:, :-1]) ** 2 + 100 * (X[:, 1:] - X[:, :-1] ** 2) ** 2).sum(1)


def test_sphere():
    res = minimise(
        sphere,
        -np.ones(5),
        np.ones(5),
        rng=np.random.default_rng(1),
        budget=Budget(population=30, iterations=300, patience=300),
    )
    assert res.fun < 1e-6
    np.testing.assert_allclose(res.x, 0.3, atol=2e-3)


def test_rosenbrock():
    res = minimise(
        rosenbrock,
        -2 * np.ones(2),
        2 * np.ones(2),
        rng=np.random.default_rng(7),
        budget=Budget(population=40, iterations=400, patience=400),
    )
    assert res.fun < 1e-3
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=0.05)


def test_bounds_are_respected_and_optimum_on_a_face():
    seen = []

    def f(X):
        seen.append(X.copy())
        return X.sum(1)  # minimum at the lower corner

    lo, hi = np.array([0.2, -1.0, 0.0]), np.array([0.9, 0.5, 1.0])
    res = minimise(f, lo, hi, rng=np.random.default_rng(3), budget=Budget(population=12, iterations=80))
    allx = np.concatenate(seen)
    assert np.all(allx >= lo) and np.all(allx <= hi)
    np.testing.assert_allclose(res.x, lo, atol=1e-9)
    assert res.nfev == sum(len(x) for x in seen)


def test_same_seed_same_result_and_history_monotone():
    a = minimise(rosenbrock, -2 * np.ones(3), 2 * np.ones(3), rng=np.random.default_rng(11))
    b = minimise(rosenbrock, -2 * np.ones(3), 2 * np.ones(3), rng=np.random.default_rng(11))
    np.testing.assert_array_equal(a.x, b.x)
    assert a.fun == b.fun and a.nit == b.nit
    assert np.all(np.diff(a.history) <= 0)


def test_warm_start_never_worse_than_its_seed():
    x0 = np.array([0.31, 0.29, 0.3, 0.3, 0.3])
    res = minimise(
        sphere,
        -np.ones(5),
        np.ones(5),
        rng=np.random.default_rng(0),
        x0=[x0],
        budget=Budget(population=10, iterations=3),
    )
    assert res.fun <= sphere(x0[None])[0]


def test_stopping_rule_on_a_flat_function():
    res = minimise(
        lambda X: np.zeros(len(X)),
        np.zeros(4),
        np.ones(4),
        rng=np.random.default_rng(0),
        budget=Budget(population=8, iterations=500, patience=7),
    )
    assert res.nit == 7 and res.nfev == 8 * 8


def test_rng_must_be_a_generator():
    with pytest.raises(TypeError):
        minimise(sphere, np.zeros(2), np.ones(2), rng=42)


def test_tiny_mpc_problem_matches_brute_force():
    """One metering rate held over a 20-minute window in front of a bottleneck with capacity
    drop: the PSO finds the brute-force optimum of the model's TTS."""
    tts, grid, vals = tiny_metering_problem()
    best = grid[np.argmin(vals), 0]
    assert 0.0 < best < 1.0  # an interior optimum: metering pays, shutting the ramp does not
    assert vals.min() < 0.99 * vals[-1]
    res = minimise(
        tts,
        np.zeros(1),
        np.ones(1),
        rng=np.random.default_rng(5),
        budget=Budget(population=10, iterations=60, patience=20),
    )
    # The optimum sits on the edge of a cliff (a little more ramp flow triggers the capacity
    # drop), so compare at the grid's resolution: one grid step of eta is worth this much TTS.
    i = int(np.argmin(vals))
    one_step = abs(vals[i] - vals[i - 1])
    assert res.fun <= vals.min() + one_step
    assert abs(res.x[0] - best) < 0.01
    assert res.fun < vals[-1] and res.fun < vals[0]
