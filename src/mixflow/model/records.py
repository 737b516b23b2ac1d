"""Layout of the per-step record (one row of ``timeseries.csv`` before the controls)."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from mixflow.model.spec import NetworkSpec

__all__ = ["record_layout", "NonFiniteError", "check_finite"]


class NonFiniteError(ArithmeticError):
    """The model produced NaN or inf; the message says in which column and when first."""


@lru_cache(maxsize=64)
def record_layout(spec: NetworkSpec) -> tuple[dict[str, slice], list[str], np.ndarray]:
    """Return ``(groups, columns, offsets)``.

    ``groups`` maps a group name to its slice of the record row; ``columns`` names every
    column; ``offsets`` is the int64 array of group starts the kernel uses (same order as
    ``GROUPS``).
    """
    A = spec.arrays
    R, E = spec.region_names, spec.expressway_names
    alt_routes = [y for routes in spec.od_route_index if len(routes) > 1 for y in routes]
    cells = [f"{spec.expressway_names[A.g_exp[g]]}.{g - A.e_first[A.g_exp[g]] + 1}" for g in range(len(A.g_exp))]
    spec_groups = [
        ("region_acc", [f"acc_{r}" for r in R]),
        ("exp_acc", [f"acc_{e}" for e in E]),
        ("ramp_acc", [f"ramps_{e}" for e in E]),  # on- and off-ramp cells of each direction
        ("region_M", [f"M_{r}" for r in R]),  # trips ended + boundary transfers, eqs. (14)-(15)
        ("region_F", [f"F_{r}" for r in R]),  # transfers to on-ramps, eqs. (16)-(17)
        ("region_done", [f"arrived_{r}" for r in R]),
        ("exp_out", [f"outflow_{e}" for e in E]),
        ("boundary_flow", [f"boundary_{b}" for b in spec.boundary_labels]),
        ("onramp_flow", [f"onramp_{o}" for o in spec.onramp_labels]),
        ("queue", [f"queue_{o}" for o in spec.origin_nodes]),
        ("share", [f"share_{spec.routes[y].label}" for y in alt_routes]),
        ("density", [f"density_{c}" for c in cells]),
        ("tts", ["tts_veh_s"]),
        ("cons_err", ["conservation_error_veh"]),
        # vehicles held back at each region exit: n (1 - phi) on the legs to it (docs/model.md)
        ("held", [f"held_{o}" for o in spec.onramp_labels] + [f"held_{b}" for b in spec.boundary_labels]),
    ]
    groups, columns, offsets = {}, [], []
    for name, cols in spec_groups:
        groups[name] = slice(len(columns), len(columns) + len(cols))
        offsets.append(len(columns))
        columns.extend(cols)
    offsets.append(len(columns))
    if len(set(columns)) != len(columns):  # names are validated on load so that this cannot happen
        dup = sorted({c for c in columns if columns.count(c) > 1})
        raise ValueError(f"record columns collide: {', '.join(dup)}")
    return groups, columns, np.array(offsets, dtype=np.int64)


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


GROUPS = (
    "region_acc",
    "exp_acc",
    "ramp_acc",
    "region_M",
    "region_F",
    "region_done",
    "exp_out",
    "boundary_flow",
    "onramp_flow",
    "queue",
    "share",
    "density",
    "tts",
    "cons_err",
    "held",
)
