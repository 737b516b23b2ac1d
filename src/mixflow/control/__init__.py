"""Controllers: MPC (CGC, NCGC) solved by PSO, and feedback baselines (ALINEA, perimeter PI)."""

from __future__ import annotations

from mixflow.control.feedback import FeedbackPolicy
from mixflow.control.mpc import MPCPolicy
from mixflow.control.pso import PSO, Optimiser, OptimResult, PSOOptions, minimise

__all__ = [
    "CONTROLLERS",
    "make_controller",
    "MPCPolicy",
    "FeedbackPolicy",
    "PSO",
    "PSOOptions",
    "Optimiser",
    "OptimResult",
    "minimise",
]

CONTROLLERS = ("ncgc", "cgc", "alinea", "perimeter", "alinea+perimeter")


def make_controller(spec, name: str, **kw):
    if name in ("cgc", "ncgc"):
        return MPCPolicy(spec, name, **kw)
    if name in ("alinea", "perimeter", "alinea+perimeter"):
        return FeedbackPolicy(spec, alinea="alinea" in name, perimeter="perimeter" in name)
    raise ValueError(f"unknown controller {name!r} (known: {', '.join(CONTROLLERS)})")
