"""What the Python API checks before anything reaches the compiled kernel.

The kernel indexes its arrays without bounds checks (that is what makes it fast), so every array passed to
:func:`mixflow.simulate` is checked here against the spec first: its type, its shape (a state made for another
scenario does not fit), its dtype (real numbers; anything else is refused, not truncated) and its values (finite;
vehicles, demand and ``mu`` not negative; controls and compliance in [0, 1]). Each failure is a ``TypeError`` or
``ValueError`` naming the argument, what was expected and what was given.
"""

from __future__ import annotations

import numpy as np

from mixflow.model.args import integer_arg, kind_of, real_array, spec_arg

__all__ = [
    "spec_arg",
    "state_arg",
    "real_array",
    "integer_arg",
    "kernel_shapes",
    "demand_arg",
    "compliance_arg",
    "mu_arg",
    "NEGATIVE_ROUNDING_VEH",
]  # (args.py re-exported)

#: how far below zero a count of vehicles may be and still be round-off (the kernel's own sums give -1e-13)
NEGATIVE_ROUNDING_VEH = 1e-9


def _expected_shapes(spec, compact: bool) -> dict[str, tuple[int, ...]]:
    """The shapes (without the batch axis) of a state of ``spec``'s network, per-route or compact."""
    A = spec.arrays
    if compact:
        from mixflow.model.compact import compact_model

        nl, nK, nOn, nOff = compact_model(spec).shape
        shapes = {"n": (nl,), "K": tuple(nK), "Kon": tuple(nOn), "Koff": tuple(nOff)}
    else:
        shapes = {
            "n": (len(A.leg_region),),
            "K": (len(A.g_exp), A.c_route.shape[1]),
            "Kon": (len(A.o_exp), A.o_cls_main.shape[1]),
            "Koff": (len(A.f_exp), A.f_cls_leg.shape[1]),
        }
    return {**shapes, "queue": (len(A.y_first_leg),), "cum": (2,)}


def state_arg(spec, state, name: str = "state"):
    """``state`` (a State or CompactState) if it fits ``spec``'s network: every array float64, of the spec's
    shape after the batch axis, one batch for all, finite and not negative (but round-off)."""
    from mixflow.model.compact import CompactState
    from mixflow.model.state import State

    if not isinstance(state, State | CompactState):
        raise TypeError(
            f"{name}: expected a State (from mixflow.initial_state) or a CompactState, got {kind_of(state)}"
        )
    want = _expected_shapes(spec, isinstance(state, CompactState))
    P = None
    for field, shape in want.items():
        a = getattr(state, field)
        if not isinstance(a, np.ndarray) or a.dtype != np.float64:
            raise TypeError(f"{name}.{field}: expected a float64 array, got {kind_of(a)}")
        if a.ndim != len(shape) + 1 or a.shape[1:] != shape:
            raise ValueError(
                f"{name}.{field}: shape {a.shape} does not fit this spec ({spec.scenario.meta.name}: "
                f"(P, {', '.join(str(s) for s in shape)})); was the state made for another scenario?"
            )
        if P is None:
            P = a.shape[0]
        elif a.shape[0] != P:
            raise ValueError(f"{name}.{field}: {a.shape[0]} rows, but {name}.n has {P}")
        if a.size and not np.isfinite(a).all():
            raise ValueError(f"{name}.{field}: holds NaN or inf")
        if field != "cum" and a.size and a.min() < -NEGATIVE_ROUNDING_VEH:
            raise ValueError(f"{name}.{field}: holds a negative number of vehicles ({a.min():g})")
    if P == 0:
        raise ValueError(f"{name}: has no rows (a batch of at least one is needed)")
    return state


def kernel_shapes(spec, state, ctrl: np.ndarray, demand: np.ndarray, eps: np.ndarray) -> None:
    """The shapes and dtypes of what the compiled kernel indexes, against the spec: constant time (no values
    read), so that even the unchecked core (:func:`mixflow.model.simulate.rollout`) cannot be handed arrays it
    would read or write out of bounds."""
    from mixflow.model.compact import CompactState

    want = _expected_shapes(spec, isinstance(state, CompactState))
    P = state.n.shape[0] if isinstance(getattr(state, "n", None), np.ndarray) else -1
    for field, shape in want.items():
        a = getattr(state, field, None)
        if not isinstance(a, np.ndarray) or a.dtype != np.float64 or a.shape != (P, *shape):
            raise ValueError(f"state.{field}: does not fit this spec ({spec.scenario.meta.name}: (P, {shape}))")
    n_od = len(spec.od_pairs)
    if not (isinstance(ctrl, np.ndarray) and ctrl.dtype == np.float64 and ctrl.ndim == 3):
        raise ValueError("controls: the kernel takes a float64 array [P, n_control_steps, n_controls]")
    if ctrl.shape[0] != P or ctrl.shape[1] < 1 or ctrl.shape[2] != spec.n_controls:
        raise ValueError(f"controls: shape {ctrl.shape} does not fit P = {P} and {spec.n_controls} controls")
    if not (isinstance(demand, np.ndarray) and demand.dtype == np.float64 and demand.ndim == 2):
        raise ValueError("demand: the kernel takes a float64 array [n_steps, n_od]")
    if demand.shape[1] != n_od or not (isinstance(eps, np.ndarray) and eps.shape == (n_od,)):
        raise ValueError(f"demand {demand.shape} or compliance {getattr(eps, 'shape', None)}: not {n_od} OD pairs")


def demand_arg(spec, demand, name: str = "demand") -> np.ndarray:
    """``demand`` as a writable C float64 array [steps, n_od]: finite, not negative, one column per OD pair."""
    n_od = len(spec.od_pairs)
    d = real_array(demand, name, ndim=(2,), lo=0.0)
    if d.shape[1] != n_od:
        raise ValueError(f"{name}: shape {d.shape}: expected (steps, {n_od}), one column per OD pair")
    return np.array(d, order="C")  # (a copy: numba compiles a separate kernel for read-only arrays)


def compliance_arg(spec, compliance, name: str = "compliance") -> np.ndarray:
    """``compliance`` as an array: one value or one per OD pair, each in [0, 1]."""
    n_od = len(spec.od_pairs)
    eps = real_array(compliance, name, ndim=(0, 1), lo=0.0, hi=1.0)
    if eps.ndim == 1 and eps.shape != (n_od,):
        raise ValueError(f"{name}: one value, or one per OD pair ({n_od}), not {eps.shape[0]}")
    return eps


def mu_arg(mu_per_s, name: str = "mu_per_s") -> float:
    """The logit's mu (per s): finite, not negative, at most the scenario's bound."""
    from mixflow.scenario import MAX_MU_PER_S

    return float(real_array(mu_per_s, name, ndim=(0,), lo=0.0, hi=MAX_MU_PER_S))
