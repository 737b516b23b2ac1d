"""Checking the Python API's arguments: each failure a ``TypeError`` or ``ValueError`` naming the argument, what
was expected and what was given (:mod:`mixflow.model.checks` for the states and arrays of a network)."""

from __future__ import annotations

import numbers
import operator

import numpy as np

__all__ = ["spec_arg", "real_array", "integer_arg", "kind_of"]


def spec_arg(spec, name: str = "spec"):
    """``spec`` if it is a :class:`~mixflow.model.spec.NetworkSpec`, else a TypeError naming ``name``."""
    from mixflow.model.spec import NetworkSpec

    if not isinstance(spec, NetworkSpec):
        raise TypeError(f"{name}: expected a NetworkSpec (from mixflow.compile_spec), got {kind_of(spec)}")
    return spec


def kind_of(x) -> str:
    if x is None:
        return "None"
    if isinstance(x, np.ndarray):
        return f"an array of shape {x.shape} and dtype {x.dtype}"
    return f"a {type(x).__name__}"


def integer_arg(x, name: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """``x`` as an int (an int or a numpy integer; not a float, not a bool), within [lo, hi]."""
    if isinstance(x, bool) or not isinstance(x, numbers.Integral):
        raise TypeError(f"{name}: expected an integer, got {x!r} ({type(x).__name__})")
    v = operator.index(x)
    if lo is not None and v < lo:
        raise ValueError(f"{name}: must be at least {lo}, got {v}")
    if hi is not None and v > hi:
        raise ValueError(f"{name}: must be at most {hi}, got {v}")
    return v


def real_array(x, name: str, *, ndim: tuple[int, ...] | None = None, lo=None, hi=None) -> np.ndarray:
    """``x`` as a float64 array: real numbers only (no complex, no objects, no strings), finite, of ``ndim``
    dimensions and within [lo, hi] where given."""
    try:
        a = np.asarray(x)
    except (ValueError, TypeError) as exc:  # ragged lists
        raise ValueError(f"{name}: not an array of numbers ({exc})") from None
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer) or np.issubdtype(a.dtype, np.floating)):
        raise TypeError(f"{name}: expected real numbers, got dtype {a.dtype}")
    if ndim is not None and a.ndim not in ndim:
        want = " or ".join(str(d) for d in ndim)
        raise ValueError(f"{name}: expected {want} dimensions, got {a.ndim} (shape {a.shape})")
    a = np.asarray(a, dtype=np.float64)
    if a.size and not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"{name}: must be finite, got {a[tuple(bad)]} at index {tuple(int(i) for i in bad)}")
    if lo is not None and a.size and a.min() < lo:
        raise ValueError(f"{name}: must be at least {lo:g}, got {a.min():g}")
    if hi is not None and a.size and a.max() > hi:
        raise ValueError(f"{name}: must be at most {hi:g}, got {a.max():g}")
    return a
