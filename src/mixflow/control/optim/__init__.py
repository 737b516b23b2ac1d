"""The MPC's optimisers, behind one interface (:mod:`mixflow.control.optim.base`): the particle swarm
(:mod:`~mixflow.control.optim.pso`, the default and the paper's), CMA-ES (:mod:`~mixflow.control.optim.cmaes`,
needs ``cma``) and differential evolution (:mod:`~mixflow.control.optim.de`, needs SciPy). One factory,
:func:`make_optimiser`, and :func:`optimiser_for` for a scenario's ``[control.mpc]``:

    opt = make_optimiser("cmaes", Budget(population=20, iterations=50))
    res = opt.minimise(f, lower, upper, rng=np.random.default_rng(0), x0=[guess])
"""

from __future__ import annotations

from mixflow.control.optim.base import NEEDS, Box, Budget, Optimiser, OptimResult, Patience, missing_package
from mixflow.control.optim.pso import PSO, SwarmCoefficients, minimise

__all__ = [
    "Budget",
    "Box",
    "KINDS",
    "NEEDS",
    "OptimResult",
    "Optimiser",
    "PSO",
    "Patience",
    "SwarmCoefficients",
    "make_optimiser",
    "minimise",
    "missing_package",
    "optimiser_for",
]

#: the optimisers by the name a scenario's ``[control.mpc] optimiser`` gives
KINDS = ("pso", "cmaes", "de")


def make_optimiser(kind: str, budget: Budget | None = None, coefficients: SwarmCoefficients | None = None):
    """The optimiser ``kind`` (``"pso"``, ``"cmaes"`` or ``"de"``) with ``budget`` (the swarm's ``coefficients``
    are the particle swarm's alone)."""
    if kind == "pso":
        return PSO(budget, coefficients)
    if kind == "cmaes":
        from mixflow.control.optim.cmaes import CMAES

        return CMAES(budget)
    if kind == "de":
        from mixflow.control.optim.de import DifferentialEvolution

        return DifferentialEvolution(budget)
    raise ValueError(f"unknown optimiser {kind!r}; known kinds: {', '.join(KINDS)}")


def optimiser_for(config):
    """The optimiser a scenario's ``[control.mpc]`` (:class:`mixflow.scenario.MPCConfig`) names, with its
    budget and the swarm's coefficients."""
    budget = Budget(
        population=config.particles, iterations=config.iterations, patience=config.patience, tolerance=config.tolerance
    )
    coefficients = SwarmCoefficients(
        inertia_start=config.inertia_start,
        inertia_end=config.inertia_end,
        cognitive=config.cognitive,
        social=config.social,
    )
    return make_optimiser(config.optimiser, budget, coefficients)
