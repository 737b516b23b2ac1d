"""Particle swarm optimisation, vectorised over the swarm.

The objective takes the whole swarm at once, ``f(X) -> values`` with ``X`` of shape
``(particles, dims)``, so the MPC scores every particle in one batched model call.

    res = minimise(f, lower, upper, rng=np.random.default_rng(0), x0=[guess])

Inertia-weight PSO (Shi & Eberhart 1998) with a global best, inertia decreasing linearly
from ``inertia_start`` to ``inertia_end``, absorbing bounds (a particle that leaves the
box is put back on its face and that velocity component is zeroed), velocities capped
at the box width, warm starts (each ``x0`` row replaces a random particle) and a
stopping rule: stop after ``patience`` iterations without a relative gain of
``tolerance`` in the best value, or after ``iterations``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

__all__ = ["PSOOptions", "OptimResult", "minimise", "Optimiser"]


@dataclass(frozen=True)
class PSOOptions:
    """The search budget and the swarm's coefficients; the defaults are those of a scenario's
    ``[control.mpc]`` table (:class:`mixflow.scenario.MPCConfig`, tested to agree)."""

    particles: int = 20
    iterations: int = 40
    patience: int = 10
    tolerance: float = 1e-6
    inertia_start: float = 0.9
    inertia_end: float = 0.4
    cognitive: float = 1.5
    social: float = 1.5

    def __post_init__(self):
        if self.particles < 2 or self.iterations < 1 or self.patience < 1:
            raise ValueError("PSO needs particles >= 2, iterations >= 1, patience >= 1")


@dataclass(frozen=True)
class OptimResult:
    x: np.ndarray
    fun: float
    nit: int
    nfev: int  # objective evaluations, counted per particle
    history: np.ndarray = field(repr=False)  # best value after each iteration


class Optimiser:
    """Interface of the optimisers the MPC can use: ``minimise(f, lower, upper, rng=, x0=)``."""

    def minimise(self, f, lower, upper, *, rng, x0=()) -> OptimResult:  # pragma: no cover - interface
        raise NotImplementedError


def minimise(
    f: Callable[[np.ndarray], np.ndarray],
    lower,
    upper,
    *,
    rng: np.random.Generator,
    x0: Sequence[np.ndarray] | np.ndarray = (),
    options: PSOOptions | None = None,
) -> OptimResult:
    """Minimise ``f`` over the box [lower, upper] with a particle swarm."""
    if not isinstance(rng, np.random.Generator):
        raise TypeError("rng must be a numpy.random.Generator")
    o = options or PSOOptions()
    lo = np.asarray(lower, float)
    hi = np.asarray(upper, float)
    if lo.shape != hi.shape or lo.ndim != 1 or np.any(hi < lo):
        raise ValueError("lower and upper must be 1-D, of one shape, with lower <= upper")
    P, D = o.particles, lo.size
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
    stall = 0
    nit = 0
    for it in range(o.iterations):
        nit = it + 1
        w = o.inertia_start + (o.inertia_end - o.inertia_start) * it / max(o.iterations - 1, 1)
        r1, r2 = rng.random((P, D)), rng.random((P, D))
        V = w * V + o.cognitive * r1 * (pbest - X) + o.social * r2 * (gbest - X)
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
        gain = gval - float(pval[g])
        if pval[g] < gval:
            gbest, gval = pbest[g].copy(), float(pval[g])
        history.append(gval)
        stall = 0 if gain > o.tolerance * max(abs(gval), 1e-12) else stall + 1
        if stall >= o.patience:
            break
    return OptimResult(x=gbest, fun=gval, nit=nit, nfev=nfev, history=np.array(history))


class PSO(Optimiser):
    def __init__(self, options: PSOOptions | None = None):
        self.options = options or PSOOptions()

    def minimise(self, f, lower, upper, *, rng, x0=()):
        return minimise(f, lower, upper, rng=rng, x0=x0, options=self.options)
