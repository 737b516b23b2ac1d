"""Controllers: MPC (CGC, NCGC) over an optimal-control problem, optimisers, feedback baselines."""

from __future__ import annotations

from mixflow.control.estimation import (
    DetectorStateEstimator,
    MeasuredStateEstimator,
    ModelStateEstimator,
    StateEstimator,
    make_estimator,
)
from mixflow.control.factory import make_policy
from mixflow.control.feedback import FeedbackPolicy
from mixflow.control.mpc import MPCPolicy
from mixflow.control.optim import PSO, Budget, Optimiser, OptimResult, SwarmCoefficients, make_optimiser, minimise
from mixflow.control.policy import POLICIES, BasePolicy, FixedControlPolicy, NoControl, Policy
from mixflow.control.problem import MPCProblem

__all__ = [
    "POLICIES",
    "Policy",
    "BasePolicy",
    "NoControl",
    "FixedControlPolicy",
    "make_policy",
    "MPCPolicy",
    "MPCProblem",
    "StateEstimator",
    "ModelStateEstimator",
    "MeasuredStateEstimator",
    "DetectorStateEstimator",
    "make_estimator",
    "FeedbackPolicy",
    "PSO",
    "Budget",
    "SwarmCoefficients",
    "Optimiser",
    "OptimResult",
    "minimise",
    "make_optimiser",
]
