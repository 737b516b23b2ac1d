"""CMA-ES for the MPC: the covariance matrix adaptation evolution strategy (Hansen & Ostermeier 2001) of the
`cma` package (pycma, https://github.com/CMA-ES/pycma), driven with ask/tell, behind the interface of
:mod:`mixflow.control.optim.base` (the optional extra ``optimisers``)."""

from __future__ import annotations

import importlib
from collections.abc import Callable

import numpy as np

from mixflow.control.optim.base import Box, Budget, OptimResult, Patience, missing_package

__all__ = ["CMAES"]

SEED_HIGH = 2**31 - 1  # cma and scipy's legacy seeding both take seeds below 2**32; 0 means "time" to cma


def _import_cma():
    try:
        return importlib.import_module("cma")
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(missing_package("cmaes")) from e


class CMAES:
    """CMA-ES of the `cma` package (pycma; N. Hansen et al., https://github.com/CMA-ES/pycma),
    batched with ask/tell: each iteration asks for ``budget.population`` candidates, scores
    them in one call of ``f`` and tells the values, for at most ``budget.iterations``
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

    def __init__(self, budget: Budget | None = None):
        self.budget = budget or Budget()
        _import_cma()

    def minimise(self, f: Callable[[np.ndarray], np.ndarray], lower, upper, *, rng, x0=()) -> OptimResult:
        o = self.budget
        prob = Box(f, lower, upper, rng, x0, o.population)
        history = prob.start()
        if prob.n == 0:
            return prob.result(0, history)
        if prob.best_x is not None:
            mean = (prob.best_x[prob.free] - prob.lo_free) / prob.width_free
        else:
            mean = np.full(prob.n, 0.5)
        if prob.n == 1:
            mean = np.append(mean, 0.5)  # the dummy coordinate
        gauss = np.random.default_rng(int(rng.integers(1, SEED_HIGH)))
        cma = _import_cma()
        es = cma.CMAEvolutionStrategy(
            mean,
            0.3,
            {
                "popsize": o.population,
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
        rule = Patience(o)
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
