"""Two more optimisers for the MPC, behind the interface of :mod:`mixflow.control.pso`.

Both minimise a batched objective ``f(X) -> values`` (``X`` of shape ``(population, dims)``,
values of shape ``(population,)``) over the box ``[lower, upper]`` and return an
:class:`~mixflow.control.pso.OptimResult`; both take their budget from the options of the
particle swarm, :class:`~mixflow.control.pso.PSOOptions` (``particles`` = the population
evaluated in one call per iteration, ``iterations``, ``patience``, ``tolerance``; the inertia and
acceleration fields are PSO's own and ignored here), so that the MPC builds any of the three
from one config with :func:`make_optimiser`:

    opt = make_optimiser("cmaes", PSOOptions(particles=20, iterations=50))
    res = opt.minimise(f, lower, upper, rng=np.random.default_rng(0), x0=[guess])

* :class:`CMAES`: the covariance matrix adaptation evolution strategy (Hansen & Ostermeier 2001)
  of the `cma` package (pycma, https://github.com/CMA-ES/pycma), driven with ask/tell.
* :class:`DifferentialEvolution`: differential evolution (Storn & Price 1997), ``best1bin``, of
  :func:`scipy.optimize.differential_evolution`, vectorised with deferred updating.

Common to both (and to the particle swarm):

* ``f`` only ever sees points of the box, as 2-D arrays ``(S, dims)``, one call per population;
  ``nfev`` counts the candidates passed to ``f``. Coordinates with ``lower == upper`` are fixed
  and left out of the search.
* The warm starts ``x0`` (at most ``particles`` of them, clipped to the box) are evaluated, and
  the result is the best candidate ever evaluated: never worse than the best warm start.
* The stopping rule of the swarm: stop after ``patience`` iterations without a relative gain of
  ``tolerance`` in the best value, or after ``iterations``; ``history`` holds the best value so
  far after each evaluation round.
* Randomness comes from ``rng`` alone (an integer seed is drawn from it), so one seed gives one
  run, whatever the state of NumPy's global generator, which is never touched.
* A NaN value of ``f`` counts as ``+inf`` (the worst).
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable

import numpy as np

from mixflow.control.pso import PSO, Optimiser, OptimResult, PSOOptions

__all__ = ["CMAES", "DifferentialEvolution", "KINDS", "make_optimiser"]

_SEED_HIGH = 2**31 - 1  # cma and scipy's legacy seeding both take seeds below 2**32; 0 means "time" to cma


class _Problem:
    """The box, the warm starts, and ``f`` wrapped: points completed with the fixed coordinates and
    clipped to the box, one call per population, candidates counted, the best one kept."""

    def __init__(self, f, lower, upper, rng, x0, particles):
        if not isinstance(rng, np.random.Generator):
            raise TypeError("rng must be a numpy.random.Generator")
        lo = np.asarray(lower, float)
        hi = np.asarray(upper, float)
        if lo.shape != hi.shape or lo.ndim != 1 or np.any(hi < lo):
            raise ValueError("lower and upper must be 1-D, of one shape, with lower <= upper")
        self.f, self.lo, self.hi = f, lo, hi
        self.free = hi > lo
        self.n = int(self.free.sum())
        self.lo_free, self.hi_free = lo[self.free], hi[self.free]
        self.width_free = (hi - lo)[self.free]
        seeds = np.atleast_2d(np.asarray(x0, float)) if len(x0) else np.zeros((0, lo.size))
        if seeds.ndim != 2 or seeds.shape[1] != lo.size:
            raise ValueError(f"each warm start in x0 must have {lo.size} coordinates")
        self.seeds = np.clip(seeds[:particles], lo, hi)
        self.nfev = 0
        self.best_x = None
        self.best_f = np.inf

    def __call__(self, Z: np.ndarray) -> np.ndarray:
        """Values of ``f`` at the points whose free coordinates are the rows of ``Z``."""
        S = Z.shape[0]
        X = np.repeat(self.lo[None, :], S, axis=0)
        X[:, self.free] = Z
        np.clip(X, self.lo, self.hi, out=X)  # rounding in the optimisers' own transformations
        v = np.asarray(self.f(X), float)
        if v.shape != (S,):
            raise ValueError(f"the objective must return an array of shape ({S},), got {v.shape}")
        self.nfev += S
        v = np.where(np.isnan(v), np.inf, v)
        i = int(np.argmin(v))
        if self.best_x is None or v[i] < self.best_f:
            self.best_x, self.best_f = X[i].copy(), float(v[i])
        return v

    def unit(self, U: np.ndarray) -> np.ndarray:
        """Values at the points of unit coordinates ``U`` (0 at ``lower``, 1 at ``upper``)."""
        return self(self.lo_free + U * self.width_free)

    def start(self) -> list[float]:
        """Evaluate the warm starts (if any) in one call; the history so far."""
        if len(self.seeds):
            self(self.seeds[:, self.free])
            return [self.best_f]
        return []

    def result(self, nit: int, history: list[float]) -> OptimResult:
        if self.best_x is None:  # nothing evaluated yet: no free coordinate and no warm start
            self(np.zeros((1, self.n)))
            history = [self.best_f]
        return OptimResult(x=self.best_x, fun=self.best_f, nit=nit, nfev=self.nfev, history=np.array(history))


class _Patience:
    """The particle swarm's stopping rule: ``patience`` rounds in a row without a relative gain
    of ``tolerance`` in the best value."""

    def __init__(self, options: PSOOptions):
        self.options = options
        self.stall = 0

    def stop(self, before: float, after: float) -> bool:
        gain = before - after  # inf from nothing to a finite value, NaN (no gain) from inf to inf
        self.stall = 0 if gain > self.options.tolerance * max(abs(after), 1e-12) else self.stall + 1
        return self.stall >= self.options.patience


class _ObjectiveError(Exception):
    """Carries an error of the objective through SciPy untouched."""

    def __init__(self, error: Exception):
        super().__init__(error)
        self.error = error


#: the package each optimiser needs beyond mixflow's own (the optional extra optimisers)
NEEDS = {"cmaes": "cma", "de": "scipy"}


def missing_package(optimiser: str) -> str | None:
    """What ``optimiser`` lacks on this machine, as a phrase for a one-line message; None: nothing."""
    package = NEEDS.get(optimiser)
    if package is None or importlib.util.find_spec(package) is not None:
        return None
    from mixflow.errors import install_hint

    return f"{optimiser!r} needs the package {package}, which is not installed: {install_hint('optimisers')}"


def _import_cma():
    try:
        return importlib.import_module("cma")
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(missing_package("cmaes")) from e


class CMAES(Optimiser):
    """CMA-ES of the `cma` package (pycma; N. Hansen et al., https://github.com/CMA-ES/pycma),
    batched with ask/tell: each iteration asks for ``options.particles`` candidates, scores
    them in one call of ``f`` and tells the values, for at most ``options.iterations``
    iterations.

    * Bounds: the search runs in unit coordinates (0 at ``lower``, 1 at ``upper``) with cma's
      ``bounds=[0, 1]`` and its ``BoundTransform``, which maps every sampled point into the box,
      so ``f`` is never called outside it; the scaling gives each coordinate the initial step
      ``0.3 * (upper - lower)`` (what ``sigma0=0.3`` with ``CMA_stds`` = the widths would do).
    * Warm starts are evaluated first (counted in ``nfev``); the mean starts at the best of them,
      otherwise at the centre of the box.
    * Seeding: an integer seed drawn from ``rng`` seeds a private ``numpy.random.Generator``
      that cma samples from (its ``randn`` option), with cma's ``seed`` option off (``nan``):
      cma's ``seed`` would reseed NumPy's global generator, which the objective or the caller
      may use too, and runs would no longer depend on ``rng`` alone.
    * Stopping: the swarm's patience rule, ``iterations``, and cma's own termination criteria,
      except that a flat objective is given ``patience`` iterations (``tolflatfitness``; cma
      widens its steps meanwhile) instead of stopping at once (``tolfun=0``).
    * Quiet: ``verbose=-9``, ``verb_disp=0``, ``verb_log=0`` (no output files), no signals file.
    * ``dims == 1`` (one free coordinate): cma does not support 1-D problems, so a second, dummy
      coordinate in [0, 1] is added that ``f`` never sees; the population and budget are those
      of a 1-D problem (``f`` receives ``(particles, 1)``).
    """

    def __init__(self, options: PSOOptions | None = None):
        self.options = options or PSOOptions()
        _import_cma()

    def minimise(self, f: Callable[[np.ndarray], np.ndarray], lower, upper, *, rng, x0=()) -> OptimResult:
        o = self.options
        prob = _Problem(f, lower, upper, rng, x0, o.particles)
        history = prob.start()
        if prob.n == 0:
            return prob.result(0, history)
        if prob.best_x is not None:
            mean = (prob.best_x[prob.free] - prob.lo_free) / prob.width_free
        else:
            mean = np.full(prob.n, 0.5)
        if prob.n == 1:
            mean = np.append(mean, 0.5)  # the dummy coordinate
        gauss = np.random.default_rng(int(rng.integers(1, _SEED_HIGH)))
        cma = _import_cma()
        es = cma.CMAEvolutionStrategy(
            mean,
            0.3,
            {
                "popsize": o.particles,
                "maxiter": o.iterations,
                "bounds": [0.0, 1.0],
                "BoundaryHandler": cma.BoundTransform,
                "seed": np.nan,
                "randn": lambda *shape: gauss.standard_normal(shape),
                "tolfun": 0.0,
                "tolflatfitness": o.patience,
                "verbose": -9,
                "verb_disp": 0,
                "verb_log": 0,
                "signals_filename": "",  # no signals file (None would make cma warn)
            },
        )
        rule = _Patience(o)
        nit = 0
        while nit < o.iterations and not es.stop():
            Z = es.ask()
            before = prob.best_f
            values = prob.unit(np.asarray(Z)[:, : prob.n])
            es.tell(Z, values.tolist())
            nit += 1
            history.append(prob.best_f)
            if rule.stop(before, prob.best_f):
                break
        return prob.result(nit, history)


class DifferentialEvolution(Optimiser):
    """Differential evolution of SciPy (:func:`scipy.optimize.differential_evolution`, strategy
    ``best1bin``, dithered mutation in [0.5, 1), crossover 0.7), vectorised
    (``vectorized=True, updating="deferred"``): one call of ``f`` per generation, SciPy's
    ``(dims, S)`` arrays transposed to our ``(S, dims)``.

    * Population: exactly ``options.particles`` members, given to SciPy as ``init``: points drawn
      uniformly in the box from ``rng``, the warm starts in the first rows. SciPy needs at least
      5 members, so ``particles >= 5``.
    * Bounds: SciPy's ``bounds`` (a trial coordinate outside the box is redrawn inside it).
    * Warm starts are members of the initial population (the first evaluation round, where they
      are scored exactly, not SciPy's rescaled copies of them); the selection is greedy, and the
      result is the best candidate evaluated, so it is never worse than the best of them.
    * Seeding: ``seed`` is an integer drawn from ``rng``.
    * Stopping: ``maxiter=options.iterations`` and the swarm's patience rule in a ``callback``;
      SciPy's own test on the spread of the population's values is switched off
      (``tol=0, atol=-inf``), as it would stop at once on a flat objective. ``polish=False``:
      no local search with scalar evaluations at the end.
    * ``nfev`` is counted here: with ``vectorized=True`` SciPy's ``nfev`` counts calls.
    """

    def __init__(self, options: PSOOptions | None = None):
        self.options = options or PSOOptions()
        if self.options.particles < 5:
            raise ValueError("differential evolution needs particles >= 5 (SciPy's smallest population)")

    def minimise(self, f: Callable[[np.ndarray], np.ndarray], lower, upper, *, rng, x0=()) -> OptimResult:
        from scipy.optimize import differential_evolution

        o = self.options
        prob = _Problem(f, lower, upper, rng, x0, o.particles)
        if prob.n == 0:
            return prob.result(0, prob.start())
        warm = prob.seeds[:, prob.free]
        init = prob.lo_free + rng.random((o.particles, prob.n)) * prob.width_free
        init[: len(warm)] = warm
        seed = int(rng.integers(1, _SEED_HIGH))
        history: list[float] = []  # best value after each call: the initial population, then each generation
        rule = _Patience(o)

        def func(x):
            Z = np.array(np.asarray(x, float).T)
            if not history and len(warm) and np.all(np.abs(Z[: len(warm)] - warm) <= 1e-9 * prob.width_free):
                # SciPy scales init to [0, 1] and back: score the warm starts themselves, not points
                # a rounding error away (the initial population comes in the order of init)
                Z[: len(warm)] = warm
            try:
                values = prob(Z)
            except (TypeError, ValueError) as e:  # SciPy would turn these into a RuntimeError about map-likes
                raise _ObjectiveError(e) from e
            history.append(prob.best_f)
            return values

        def callback(xk, convergence=None):  # after each generation; True stops
            return rule.stop(history[-2], history[-1])

        try:
            differential_evolution(
                func,
                list(zip(prob.lo_free, prob.hi_free, strict=True)),
                maxiter=o.iterations,
                init=init,
                seed=seed,
                polish=False,
                tol=0.0,
                atol=-np.inf,
                callback=callback,
                vectorized=True,
                updating="deferred",
            )
        except _ObjectiveError as e:
            raise e.error from None
        return prob.result(len(history) - 1, history)


KINDS: dict[str, type[Optimiser]] = {"pso": PSO, "cmaes": CMAES, "de": DifferentialEvolution}


def make_optimiser(kind: str, options: PSOOptions | None = None) -> Optimiser:
    """The optimiser ``kind`` (``"pso"``, ``"cmaes"`` or ``"de"``) with the budget ``options``."""
    try:
        cls = KINDS[kind]
    except (KeyError, TypeError):
        raise ValueError(f"unknown optimiser {kind!r}; known kinds: {', '.join(KINDS)}") from None
    return cls(options)
