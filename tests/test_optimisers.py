"""The three optimisers of the MPC (particle swarm, CMA-ES, differential evolution) behind one
interface: standard functions, bounds, reproducibility, warm starts, evaluation counts, 1-D
problems and the tiny MPC problem of ``test_pso.py`` solved by brute force."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from mixflow.control.optim import KINDS, PSO, Budget, Optimiser, OptimResult, SwarmCoefficients, make_optimiser
from mixflow.control.optim.cmaes import CMAES
from mixflow.control.optim.de import DifferentialEvolution

from .conftest import tiny_metering_problem

NAMES = ("pso", "cmaes", "de")
needs_cma = pytest.mark.skipif(importlib.util.find_spec("cma") is None, reason="CMA-ES needs the cma package")
ALL = ("pso", pytest.param("cmaes", marks=needs_cma), "de")


def sphere(X):
    return ((X - 0.3) ** 2).sum(1)


def rosenbrock(X):
    return ((1 - X[:, :-1]) ** 2 + 100 * (X[:, 1:] - X[:, :-1] ** 2) ** 2).sum(1)


class Recorder:
    """An objective that checks and keeps every population it is given."""

    def __init__(self, f, dims):
        self.f, self.dims, self.seen = f, dims, []

    def __call__(self, X):
        assert isinstance(X, np.ndarray) and X.ndim == 2 and X.shape[1] == self.dims and len(X) >= 1
        self.seen.append(X.copy())
        return self.f(X)

    @property
    def candidates(self):
        return sum(len(X) for X in self.seen)

    @property
    def all(self):
        return np.concatenate(self.seen)


def run(kind, f, lo, hi, seed=0, x0=(), **options):
    budget = Budget(**{("population" if k == "particles" else k): v for k, v in options.items()})
    return make_optimiser(kind, budget).minimise(
        f, np.asarray(lo, float), np.asarray(hi, float), rng=np.random.default_rng(seed), x0=x0
    )


@pytest.mark.parametrize("kind", ALL)
def test_sphere(kind):
    res = run(kind, sphere, -np.ones(5), np.ones(5), seed=1, particles=30, iterations=300, patience=300)
    assert res.fun < 1e-6
    np.testing.assert_allclose(res.x, 0.3, atol=2e-3)


@pytest.mark.parametrize("kind", ALL)
def test_rosenbrock(kind):
    res = run(kind, rosenbrock, -2 * np.ones(2), 2 * np.ones(2), seed=7, particles=40, iterations=400, patience=400)
    assert res.fun < 1e-3
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=0.05)


# How close each gets to an optimum on a face of the box with the budget of test_pso.py. The swarm
# puts a particle that leaves the box back on its face: exact. cma's BoundTransform approaches a
# face quadratically, never jumps onto it (worst of seeds 0-9: 6e-9). SciPy's differential evolution
# redraws a trial coordinate that leaves the box uniformly inside it (worst of seeds 0-9: 8e-6).
FACE_ATOL = {"pso": 1e-9, "cmaes": 1e-7, "de": 5e-5}


@pytest.mark.parametrize("kind", ALL)
def test_bounds_are_respected_and_optimum_on_a_face(kind):
    lo, hi = np.array([0.2, -1.0, 0.0]), np.array([0.9, 0.5, 1.0])
    f = Recorder(lambda X: X.sum(1), 3)  # minimum at the lower corner
    res = run(kind, f, lo, hi, seed=3, particles=12, iterations=80)
    allx = f.all
    assert np.all(allx >= lo) and np.all(allx <= hi)
    np.testing.assert_allclose(res.x, lo, atol=FACE_ATOL[kind], rtol=0)
    assert res.fun == pytest.approx(lo.sum(), abs=3 * FACE_ATOL[kind])
    assert res.nfev == f.candidates


@pytest.mark.parametrize("kind", ALL)
def test_bounds_on_an_upper_corner_with_warm_starts_outside(kind):
    """Warm starts outside the box are clipped into it; the optimum at the upper corner is found."""
    lo, hi = np.zeros(4), np.ones(4)
    f = Recorder(lambda X: -X.sum(1), 4)
    res = run(kind, f, lo, hi, seed=2, x0=[np.full(4, 2.0), np.full(4, -1.0)], particles=10, iterations=5)
    allx = f.all
    assert np.all(allx >= lo) and np.all(allx <= hi)
    np.testing.assert_array_equal(res.x, hi)  # the clipped first warm start is the optimum


@pytest.mark.parametrize("kind", ALL)
def test_same_seed_same_result_other_seed_other_result(kind):
    go = dict(particles=20, iterations=40)
    a = run(kind, rosenbrock, -2 * np.ones(3), 2 * np.ones(3), seed=11, **go)
    np.random.seed(123)  # the global generator plays no part
    b = run(kind, rosenbrock, -2 * np.ones(3), 2 * np.ones(3), seed=11, **go)
    c = run(kind, rosenbrock, -2 * np.ones(3), 2 * np.ones(3), seed=12, **go)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.fun == b.fun and a.nit == b.nit and a.nfev == b.nfev
    np.testing.assert_array_equal(a.history, b.history)
    assert not np.array_equal(a.x, c.x) and a.fun != c.fun
    assert np.all(np.diff(a.history) <= 0)  # the best so far


@pytest.mark.parametrize("kind", ALL)
def test_the_global_generator_is_left_alone(kind):
    np.random.seed(5)
    before = np.random.get_state()[1].copy()
    run(kind, sphere, np.zeros(3), np.ones(3), particles=8, iterations=5)
    np.testing.assert_array_equal(np.random.get_state()[1], before)


@pytest.mark.parametrize("kind", ALL)
def test_warm_start_never_worse_than_its_seed(kind):
    x0 = np.array([0.31, 0.29, 0.3, 0.3, 0.3])
    res = run(kind, sphere, -np.ones(5), np.ones(5), x0=[x0], particles=10, iterations=3)
    assert res.fun <= sphere(x0[None])[0]
    at_optimum = run(kind, sphere, -np.ones(5), np.ones(5), x0=[np.full(5, 0.3)], particles=10, iterations=3)
    assert at_optimum.fun <= 0.0
    np.testing.assert_array_equal(at_optimum.x, 0.3)


@pytest.mark.parametrize("kind", ALL)
def test_a_needle_at_the_best_warm_start_is_returned(kind):
    """Nothing the optimiser samples beats the best warm start: the warm start comes back, exactly."""
    needle = np.array([0.123, 0.456, 0.789])

    def f(X):
        return np.where(np.all(X == needle, axis=1), 0.0, 1.0 + ((X - 0.5) ** 2).sum(1))

    res = run(kind, f, np.zeros(3), np.ones(3), x0=[np.full(3, 0.9), needle], particles=10, iterations=20)
    np.testing.assert_array_equal(res.x, needle)
    assert res.fun == 0.0


@pytest.mark.parametrize("kind", ALL)
@pytest.mark.parametrize("dims", [1, 2, 6])
def test_nfev_counts_the_candidates_and_f_sees_2d_arrays(kind, dims):
    f = Recorder(sphere, dims)
    seeds = [np.full(dims, 0.9), np.full(dims, 0.1)]
    res = run(kind, f, np.zeros(dims), np.ones(dims), x0=seeds, particles=7, iterations=12, patience=50)
    assert isinstance(res, OptimResult)
    assert res.nfev == f.candidates
    assert res.nit == 12 and len(res.history) == res.nit + 1
    # the budget: one population of 7 per iteration, plus the initial one (PSO, DE) or the two
    # warm starts evaluated before the first iteration (CMA-ES)
    assert res.nfev == (7 * 12 + 2 if kind == "cmaes" else 7 * 13)
    assert {len(X) for X in f.seen[1:]} == {7}
    assert res.x.shape == (dims,) and res.fun == pytest.approx(sphere(res.x[None])[0])


@pytest.mark.parametrize("kind", ALL)
def test_one_dimension(kind):
    f = Recorder(lambda X: (X[:, 0] - 0.37) ** 2, 1)
    res = run(kind, f, [0.0], [1.0], seed=4, particles=10, iterations=60, patience=20)
    assert abs(res.x[0] - 0.37) < 1e-3 and res.fun < 1e-6  # worst of seeds 0-9: PSO 7e-4, CMA-ES 3e-9, DE 1e-11
    assert {X.shape[1] for X in f.seen} == {1}
    face = run(kind, lambda X: X[:, 0], [0.2], [0.9], seed=4, particles=10, iterations=80)
    assert abs(face.x[0] - 0.2) < FACE_ATOL[kind]


@pytest.mark.parametrize("kind", ALL)
def test_fixed_coordinates(kind):
    """A coordinate with lower == upper is held there; the others are optimised."""
    lo, hi = np.array([-1.0, 0.7, -1.0]), np.array([1.0, 0.7, 1.0])
    f = Recorder(sphere, 3)
    res = run(kind, f, lo, hi, seed=1, particles=20, iterations=100, patience=100)
    assert np.all(f.all[:, 1] == 0.7)
    np.testing.assert_allclose(res.x, [0.3, 0.7, 0.3], atol=1e-3)


@pytest.mark.parametrize("kind", ALL)
def test_stopping_rule_on_a_flat_function(kind):
    """Patience 7 on a flat function: 7 rounds after the initial population (PSO, DE); CMA-ES has no
    initial population, its first generation is the first gain (from nothing), then 7 more."""
    res = run(kind, lambda X: np.zeros(len(X)), np.zeros(4), np.ones(4), particles=8, iterations=500, patience=7)
    assert res.nit == (8 if kind == "cmaes" else 7) and res.nfev == 8 * 8


# The next two are checks of optimisers.py only: pso.py neither maps NaN to +inf (np.argmin picks a
# NaN) nor checks the shape of the values or the width of the warm starts.
NEW = [k for k in ALL if k != "pso"]


@pytest.mark.parametrize("kind", NEW)
def test_nan_counts_as_worst(kind):
    def f(X):
        return np.where(X[:, 0] > 0.5, np.nan, sphere(X))

    res = run(kind, f, np.zeros(2), np.ones(2), particles=10, iterations=60, patience=60)
    assert np.isfinite(res.fun) and res.x[0] <= 0.5
    np.testing.assert_allclose(res.x, 0.3, atol=1e-3)


@pytest.mark.parametrize("kind", NEW)
def test_errors_of_the_objective_come_through(kind):
    def boom(X):
        raise ValueError("boom")

    with pytest.raises(ValueError, match="^boom$"):
        run(kind, boom, np.zeros(2), np.ones(2), particles=6, iterations=3)
    with pytest.raises(ValueError, match="shape"):
        run(kind, lambda X: np.zeros((len(X), 1)), np.zeros(2), np.ones(2), particles=6, iterations=3)
    with pytest.raises(ValueError, match="coordinates"):
        run(kind, sphere, np.zeros(2), np.ones(2), x0=[np.zeros(3)], particles=6, iterations=3)


@pytest.mark.parametrize("kind", NEW)
def test_no_free_coordinate(kind):
    f = Recorder(sphere, 2)
    res = run(kind, f, [0.5, 0.1], [0.5, 0.1], particles=6, iterations=10)
    np.testing.assert_array_equal(res.x, [0.5, 0.1])
    assert res.nit == 0 and res.nfev == f.candidates == 1 and res.fun == sphere(res.x[None])[0]


@pytest.mark.parametrize("kind", ALL)
def test_rng_must_be_a_generator(kind):
    with pytest.raises(TypeError):
        make_optimiser(kind).minimise(sphere, np.zeros(2), np.ones(2), rng=42)


@needs_cma
def test_factory():
    assert tuple(KINDS) == NAMES
    o = Budget(population=9, iterations=4)
    for kind, cls in [("pso", PSO), ("cmaes", CMAES), ("de", DifferentialEvolution)]:
        opt = make_optimiser(kind, o)
        assert type(opt) is cls and isinstance(opt, Optimiser) and opt.budget is o
    with pytest.raises(ValueError, match="pso, cmaes, de"):
        make_optimiser("nelder-mead", o)
    with pytest.raises(ValueError, match="population >= 5"):
        make_optimiser("de", Budget(population=4))


@needs_cma
def test_cmaes_is_quiet_and_writes_no_files(tmp_path, monkeypatch, capfd):
    monkeypatch.chdir(tmp_path)
    run("cmaes", rosenbrock, -2 * np.ones(3), 2 * np.ones(3), particles=10, iterations=30)
    run("cmaes", lambda X: np.zeros(len(X)), np.zeros(2), np.ones(2), particles=6, iterations=30)  # flat
    assert list(tmp_path.iterdir()) == []
    out, err = capfd.readouterr()
    assert out == "" and err == ""


@pytest.fixture(scope="module")
def tiny_mpc():
    """The tiny MPC problem of test_pso.py: one metering rate held over a 20-minute window in front
    of a bottleneck with capacity drop, with its brute-force solution on a grid of 401 rates."""
    return tiny_metering_problem()


@pytest.mark.parametrize("kind", ALL)
def test_tiny_mpc_problem_matches_brute_force(kind, tiny_mpc):
    tts, grid, vals = tiny_mpc
    best = grid[np.argmin(vals), 0]
    assert 0.0 < best < 1.0  # an interior optimum: metering pays, shutting the ramp does not
    assert vals.min() < 0.99 * vals[-1]
    res = run(kind, tts, np.zeros(1), np.ones(1), seed=5, particles=10, iterations=60, patience=20)
    # The optimum sits on the edge of a cliff (a little more ramp flow triggers the capacity
    # drop), so compare at the grid's resolution: one grid step of eta is worth this much TTS.
    i = int(np.argmin(vals))
    one_step = abs(vals[i] - vals[i - 1])
    assert res.fun <= vals.min() + one_step
    assert abs(res.x[0] - best) < 0.01
    assert res.fun < vals[-1] and res.fun < vals[0]


def test_the_optimiser_defaults_are_the_scenarios():
    """One set of defaults: Budget() and SwarmCoefficients() are what a scenario without [control.mpc] settings
    gets (a budget's population is the table's particles)."""
    import dataclasses

    from mixflow.scenario import MPCConfig

    cfg = MPCConfig()
    for f in dataclasses.fields(Budget):
        assert getattr(Budget(), f.name) == getattr(cfg, "particles" if f.name == "population" else f.name), f.name
    for f in dataclasses.fields(SwarmCoefficients):
        assert getattr(SwarmCoefficients(), f.name) == getattr(cfg, f.name), f.name
