"""Layout of the per-step record (one row of ``timeseries.csv`` before the controls).

The record's groups and their columns are defined once, in ``_GROUPS``; the numpy reference
writes by group name (:func:`record_layout`), the compiled kernel at the named offsets of
:class:`RecordOffsets` (:func:`record_offsets`), both derived from that definition.
"""

from __future__ import annotations

from collections import namedtuple
from functools import lru_cache

import numpy as np

from mixflow.errors import NonFiniteError  # noqa: F401 - raised here, caught by its old name too
from mixflow.model.spec import NetworkSpec

__all__ = ["record_layout", "record_offsets", "RecordOffsets", "GROUPS", "NonFiniteError", "check_finite"]


def _cells(spec: NetworkSpec) -> list[str]:
    A = spec.arrays
    return [f"{spec.expressway_names[A.g_exp[g]]}.{g - A.e_first[A.g_exp[g]] + 1}" for g in range(len(A.g_exp))]


def _alt_routes(spec: NetworkSpec) -> list[int]:
    """The routes of the OD pairs with a choice, in OD order (the ``share`` group)."""
    return [y for routes in spec.od_route_index if len(routes) > 1 for y in routes]


# The record: (group, its columns for a spec), in column order. The state at the start of the step
# (accumulations, densities, queues, shares chosen, TTS, held back) and the flows during it.
_GROUPS = (
    ("region_acc", lambda s: [f"acc_{r}" for r in s.region_names]),
    ("exp_acc", lambda s: [f"acc_{e}" for e in s.expressway_names]),
    ("ramp_acc", lambda s: [f"ramps_{e}" for e in s.expressway_names]),  # on- and off-ramp cells of each direction
    ("region_M", lambda s: [f"M_{r}" for r in s.region_names]),  # trips ended + boundary transfers, eqs. (14)-(15)
    ("region_F", lambda s: [f"F_{r}" for r in s.region_names]),  # transfers to on-ramps, eqs. (16)-(17)
    ("region_done", lambda s: [f"arrived_{r}" for r in s.region_names]),
    ("exp_out", lambda s: [f"outflow_{e}" for e in s.expressway_names]),
    ("boundary_flow", lambda s: [f"boundary_{b}" for b in s.boundary_labels]),
    ("onramp_flow", lambda s: [f"onramp_{o}" for o in s.onramp_labels]),
    ("queue", lambda s: [f"queue_{o}" for o in s.origin_nodes]),
    ("share", lambda s: [f"share_{s.routes[y].label}" for y in _alt_routes(s)]),
    ("density", lambda s: [f"density_{c}" for c in _cells(s)]),
    ("tts", lambda s: ["tts_veh_s"]),
    ("cons_err", lambda s: ["conservation_error_veh"]),
    # vehicles held back at each region exit: n (1 - phi) on the legs to it (docs/model.md)
    ("held", lambda s: [f"held_{o}" for o in s.onramp_labels] + [f"held_{b}" for b in s.boundary_labels]),
)
GROUPS = tuple(name for name, _ in _GROUPS)

RecordOffsets = namedtuple("RecordOffsets", GROUPS + ("width",))
RecordOffsets.__doc__ = "The column where each group of the record starts, and the record's width."


@lru_cache(maxsize=64)
def record_layout(spec: NetworkSpec) -> tuple[dict[str, slice], list[str], np.ndarray]:
    """Return ``(groups, columns, offsets)``.

    ``groups`` maps a group name to its slice of the record row; ``columns`` names every
    column; ``offsets`` is the int64 array of group starts (in ``GROUPS`` order) and the width.
    """
    groups, columns, offsets = {}, [], []
    for name, cols_of in _GROUPS:
        cols = cols_of(spec)
        groups[name] = slice(len(columns), len(columns) + len(cols))
        offsets.append(len(columns))
        columns.extend(cols)
    offsets.append(len(columns))
    if len(set(columns)) != len(columns):  # names are validated on load so that this cannot happen
        dup = sorted({c for c in columns if columns.count(c) > 1})
        raise ValueError(f"record columns collide: {', '.join(dup)}")
    return groups, columns, np.array(offsets, dtype=np.int64)


def record_offsets(spec: NetworkSpec) -> RecordOffsets:
    """The named group offsets the compiled kernel writes at (from :func:`record_layout`)."""
    return RecordOffsets(*(int(x) for x in record_layout(spec)[2]))


def check_finite(spec: NetworkSpec, records: np.ndarray, *, start_step: int = 0, what: str = "the model") -> None:
    """Raise :class:`NonFiniteError` if ``records`` [n_steps, n_cols] holds NaN or inf, naming the first."""
    bad = ~np.isfinite(records)
    if not bad.any():
        return
    _, cols, _ = record_layout(spec)
    k = int(np.flatnonzero(bad.any(axis=1))[0])
    where = [cols[j] for j in np.flatnonzero(bad[k])]
    val = records[k, np.flatnonzero(bad[k])[0]]
    more = (
        f" (and {len(where) - 1} more: {', '.join(where[1:4])}{', ...' if len(where) > 4 else ''})"
        if len(where) > 1
        else ""
    )
    raise NonFiniteError(
        f"{what} produced a non-finite value ({val}) at t = {(start_step + k) * float(spec.arrays.ts):g} s in "
        f"{where[0]}{more}; a parameter of the scenario is probably out of range"
    )
