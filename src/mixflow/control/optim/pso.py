"""Particle swarm optimisation, vectorised over the swarm (the MPC's default optimiser).

The objective takes the whole swarm at once, ``f(X) -> values`` with ``X`` of shape
``(particles, dims)``, so the MPC scores every particle in one batched model call.

    res = minimise(f, lower, upper, rng=np.random.default_rng(0), x0=[guess])

Inertia-weight PSO (Shi & Eberhart 1998) with a global best, inertia decreasing linearly
from ``inertia_start`` to ``inertia_end``, absorbing bounds (a particle that leaves the
box is put back on its face and that velocity component is zeroed), velocities capped
at the box width, warm starts (each ``x0`` row replaces a random particle) and the stopping
rule of :class:`~mixflow.control.optim.base.Patience`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from mixflow.control.optim.base import Budget, OptimResult, Patience, check_box

__all__ = ["PSO", "SwarmCoefficients", "minimise"]


@dataclass(frozen=True)
class SwarmCoefficients:
    """The swarm's own coefficients (the defaults are a scenario's ``[control.mpc]``'s, tested to agree)."""

    inertia_start: float = 0.9
    inertia_end: float = 0.4
    cognitive: float = 1.5
    social: float = 1.5


def minimise(
    f: Callable[[np.ndarray], np.ndarray],
    lower,
    upper,
    *,
    rng: np.random.Generator,
    x0: Sequence[np.ndarray] | np.ndarray = (),
    budget: Budget | None = None,
    coefficients: SwarmCoefficients | None = None,
) -> OptimResult:
    """Minimise ``f`` over the box [lower, upper] with a particle swarm of ``budget.population`` particles."""
    lo, hi = check_box(lower, upper, rng)
    b = budget or Budget()
    c = coefficients or SwarmCoefficients()
    P, D = b.population, lo.size
    width = hi - lo
    X = lo + rng.random((P, D)) * width
    seeds = np.atleast_2d(np.asarray(x0, float)) if len(x0) else np.zeros((0, D))
    for i, s in enumerate(seeds[:P]):
        X[i] = np.clip(s, lo, hi)
    V = (rng.random((P, D)) - 0.5) * width * 0.2
    val = np.asarray(f(X), float)
    nfev = P
    pbest, pval = X.copy(), val.copy()
    g = int(np.argmin(pval))
    gbest, gval = pbest[g].copy(), float(pval[g])
    history = [gval]
    rule = Patience(b)
    nit = 0
    for it in range(b.iterations):
        nit = it + 1
        w = c.inertia_start + (c.inertia_end - c.inertia_start) * it / max(b.iterations - 1, 1)
        r1, r2 = rng.random((P, D)), rng.random((P, D))
        V = w * V + c.cognitive * r1 * (pbest - X) + c.social * r2 * (gbest - X)
        V = np.clip(V, -width, width)
        X = X + V
        out = (X < lo) | (X > hi)
        X = np.clip(X, lo, hi)
        V[out] = 0.0
        val = np.asarray(f(X), float)
        nfev += P
        better = val < pval
        pbest[better] = X[better]
        pval[better] = val[better]
        g = int(np.argmin(pval))
        before = gval
        if pval[g] < gval:
            gbest, gval = pbest[g].copy(), float(pval[g])
        history.append(gval)
        if rule.stop(before, gval):
            break
    return OptimResult(x=gbest, fun=gval, nit=nit, nfev=nfev, history=np.array(history))


class PSO:
    """The particle swarm as an optimiser: :func:`minimise` with ``budget`` and ``coefficients``."""

    def __init__(self, budget: Budget | None = None, coefficients: SwarmCoefficients | None = None):
        self.budget = budget or Budget()
        self.coefficients = coefficients or SwarmCoefficients()

    def minimise(self, f, lower, upper, *, rng, x0=()) -> OptimResult:
        return minimise(f, lower, upper, rng=rng, x0=x0, budget=self.budget, coefficients=self.coefficients)
