"""What every optimiser of the MPC shares: the budget, the result, the interface, the one stopping rule, and the
box a search runs in.

Every optimiser minimises a batched objective ``f(X) -> values`` (``X`` of shape ``(population, dims)``, values
of shape ``(population,)``) over the box ``[lower, upper]``:

* ``f`` only ever sees points of the box, one call per population; ``nfev`` counts the candidates passed to it.
* The warm starts ``x0`` (at most ``population`` of them, clipped to the box) are evaluated, and the result is
  never worse than the best of them.
* The stopping rule (:class:`Patience`): stop after ``patience`` rounds without a relative gain of
  ``tolerance`` in the best value, or after ``iterations``; ``history`` holds the best value after each round.
* Randomness comes from ``rng`` alone, a :class:`numpy.random.Generator`; NumPy's global generator is never
  touched. A NaN value of ``f`` counts as the worst.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Budget", "OptimResult", "Optimiser", "Patience", "Box", "check_box", "NEEDS", "missing_package"]

#: the package each optimiser needs beyond mixflow's own (the optional extra optimisers)
NEEDS = {"cmaes": "cma", "de": "scipy"}


def missing_package(optimiser: str) -> str | None:
    """What ``optimiser`` lacks on this machine, as a phrase for a one-line message; None: nothing."""
    import importlib.util

    package = NEEDS.get(optimiser)
    if package is None or importlib.util.find_spec(package) is not None:
        return None
    from mixflow.errors import install_hint

    return f"{optimiser!r} needs the package {package}, which is not installed: {install_hint('optimisers')}"


@dataclass(frozen=True)
class Budget:
    """How much a search may spend: ``population`` candidates per round (the particles of a swarm), at most
    ``iterations`` rounds, ending early after ``patience`` rounds without a relative gain of ``tolerance``. The
    defaults are those of a scenario's ``[control.mpc]`` table (``particles``, ``iterations``, ``patience``,
    ``tolerance`` of :class:`mixflow.scenario.MPCConfig`, tested to agree)."""

    population: int = 20
    iterations: int = 40
    patience: int = 10
    tolerance: float = 1e-6

    def __post_init__(self):
        if self.population < 2 or self.iterations < 1 or self.patience < 1:
            raise ValueError("a search needs population >= 2, iterations >= 1, patience >= 1")


@dataclass(frozen=True)
class OptimResult:
    x: np.ndarray
    fun: float
    nit: int
    nfev: int  # objective evaluations, counted per candidate
    history: np.ndarray = field(repr=False)  # best value after each round


@runtime_checkable
class Optimiser(Protocol):
    """What the MPC calls: ``minimise(f, lower, upper, rng=, x0=) -> OptimResult``."""

    budget: Budget

    def minimise(self, f, lower, upper, *, rng, x0=()) -> OptimResult: ...


class Patience:
    """The stopping rule: ``patience`` rounds in a row without a relative gain of ``tolerance`` in the best
    value."""

    def __init__(self, budget: Budget):
        self.budget = budget
        self.stall = 0

    def stop(self, before: float, after: float) -> bool:
        """After a round that took the best value from ``before`` to ``after``: whether to stop."""
        gain = before - after  # inf from nothing to a finite value, NaN (no gain) from inf to inf
        self.stall = 0 if gain > self.budget.tolerance * max(abs(after), 1e-12) else self.stall + 1
        return self.stall >= self.budget.patience


def check_box(lower, upper, rng) -> tuple[np.ndarray, np.ndarray]:
    """``lower`` and ``upper`` as 1-D float arrays of one shape with lower <= upper; ``rng`` a Generator."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    lo = np.asarray(lower, float)
    hi = np.asarray(upper, float)
    if lo.shape != hi.shape or lo.ndim != 1 or np.any(hi < lo):
        raise ValueError("lower and upper must be 1-D, of one shape, with lower <= upper")
    return lo, hi


class Box:
    """The box, the warm starts, and ``f`` wrapped: points completed with the fixed coordinates (``lower ==
    upper``, left out of the search) and clipped to the box, one call per population, candidates counted, the
    best one kept."""

    def __init__(self, f, lower, upper, rng, x0, population):
        lo, hi = check_box(lower, upper, rng)
        self.f, self.lo, self.hi = f, lo, hi
        self.free = hi > lo
        self.n = int(self.free.sum())
        self.lo_free, self.hi_free = lo[self.free], hi[self.free]
        self.width_free = (hi - lo)[self.free]
        seeds = np.atleast_2d(np.asarray(x0, float)) if len(x0) else np.zeros((0, lo.size))
        if seeds.ndim != 2 or seeds.shape[1] != lo.size:
            raise ValueError(f"each warm start in x0 must have {lo.size} coordinates")
        self.seeds = np.clip(seeds[:population], lo, hi)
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
