"""Differential evolution for the MPC (Storn & Price 1997), ``best1bin``, of
:func:`scipy.optimize.differential_evolution`, vectorised with deferred updating, behind the interface of
:mod:`mixflow.control.optim.base` (the optional extra ``optimisers``)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mixflow.control.optim.base import Box, Budget, OptimResult, Patience
from mixflow.control.optim.cmaes import SEED_HIGH

__all__ = ["DifferentialEvolution"]


class _ObjectiveError(Exception):
    """Carries an error of the objective through SciPy untouched."""

    def __init__(self, error: Exception):
        super().__init__(error)
        self.error = error


class DifferentialEvolution:
    """Differential evolution of SciPy (:func:`scipy.optimize.differential_evolution`, strategy
    ``best1bin``, dithered mutation in [0.5, 1), crossover 0.7), vectorised
    (``vectorized=True, updating="deferred"``): one call of ``f`` per generation, SciPy's
    ``(dims, S)`` arrays transposed to our ``(S, dims)``.

    * Population: exactly ``budget.population`` members, given to SciPy as ``init``: points drawn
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

    def __init__(self, budget: Budget | None = None):
        self.budget = budget or Budget()
        if self.budget.population < 5:
            raise ValueError("differential evolution needs a population >= 5 (SciPy's smallest)")

    def minimise(self, f: Callable[[np.ndarray], np.ndarray], lower, upper, *, rng, x0=()) -> OptimResult:
        from scipy.optimize import differential_evolution

        o = self.budget
        prob = Box(f, lower, upper, rng, x0, o.population)
        if prob.n == 0:
            return prob.result(0, prob.start())
        warm = prob.seeds[:, prob.free]
        init = prob.lo_free + rng.random((o.population, prob.n)) * prob.width_free
        init[: len(warm)] = warm
        seed = int(rng.integers(1, SEED_HIGH))
        history: list[float] = []  # best value after each call: the initial population, then each generation
        rule = Patience(o)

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
