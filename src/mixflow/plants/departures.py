"""Individual trips from a scenario's demand, and each traveller's route, for a microsimulation plant.

The macroscopic model splits each OD pair's demand rate continuously; a microsimulation needs
vehicles. This module turns the scenario's demand into seeded Poisson departures, and chooses
each departing vehicle's route as the model's route choice does, one vehicle at a time:

* :func:`poisson_departures` -- in each step k of T_s, the number of departures of OD pair d is
  Poisson with mean ``demand[k, d] T_s`` (the model's mean rate, eq. (34) summed over routes),
  each at a uniform time within the step. Same generator state, same trips.
* :func:`route_probabilities` -- a non-compliant traveller chooses by the logit (eq. (32)) of the
  route travel times *measured* at departure; a compliant one follows the guidance split
  theta-hat (the stick-breaking of the OD's guidance variables). Over many travellers the shares
  are eq. (33)'s theta + eps (theta-hat - theta), with eps drawn per vehicle.
* :func:`choose_route` draws one route from those.

Pure functions of numpy arrays and a :class:`numpy.random.Generator`; nothing here runs SUMO.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.spec import NetworkSpec

__all__ = ["Departures", "poisson_departures", "guidance_offsets", "route_probabilities", "choose_route"]


@dataclass(frozen=True, eq=False)
class Departures:
    """Trips in order of departure: ``time_s`` [n] (s since the start, sorted) and ``od`` [n]
    (index into ``spec.od_pairs``)."""

    time_s: np.ndarray
    od: np.ndarray

    def __len__(self) -> int:
        return int(self.time_s.shape[0])

    def between(self, t0: float, t1: float) -> slice:
        """The slice of trips departing in [t0, t1)."""
        return slice(int(np.searchsorted(self.time_s, t0, "left")), int(np.searchsorted(self.time_s, t1, "left")))


def poisson_departures(spec: NetworkSpec, rng: np.random.Generator, *, n_steps: int | None = None) -> Departures:
    """Seeded Poisson departures of every OD pair over the first ``n_steps`` steps (default all)."""
    ts = float(spec.arrays.ts)
    dem = np.asarray(spec.demand[: spec.n_steps if n_steps is None else n_steps], dtype=float)
    if not np.all(np.isfinite(dem)) or (dem < 0).any():
        raise ValueError("demand rates must be finite and >= 0")
    counts = rng.poisson(dem * ts)  # [k, d]
    k, d = np.nonzero(counts)
    reps = counts[k, d]
    step = np.repeat(k, reps)
    od = np.repeat(d, reps)
    time_s = (step + rng.random(step.shape[0])) * ts
    order = np.argsort(time_s, kind="stable")
    return Departures(time_s=time_s[order], od=od[order].astype(np.int64))


def guidance_offsets(spec: NetworkSpec) -> list[int]:
    """For each OD pair, the index of its first guidance variable in the control vector, or -1 for
    an OD pair with one route (it has none). An OD pair with m routes has m - 1 variables."""
    start = spec.control_slices()["guidance"].start
    out, used = [], 0
    for routes in spec.od_route_index:
        if len(routes) > 1:
            out.append(start + used)
            used += len(routes) - 1
        else:
            out.append(-1)
    return out


def route_probabilities(
    spec: NetworkSpec, od: int, route_times_s: np.ndarray, controls: np.ndarray, *, compliant: bool
) -> np.ndarray:
    """The probabilities over OD pair ``od``'s routes (``spec.od_route_index[od]``) for one traveller.

    ``route_times_s`` [n_routes] are the measured times of every route (s); ``controls`` is the
    control vector in force. Compliant: the guidance split; otherwise eq. (32)'s logit.
    """
    routes = spec.od_route_index[od]
    if len(routes) == 1:
        return np.ones(1)
    if compliant:
        g0 = guidance_offsets(spec)[od]
        return eq.stick_breaking(np.clip(np.asarray(controls, float)[g0 : g0 + len(routes) - 1], 0.0, 1.0))
    times = np.asarray(route_times_s, dtype=float)[list(routes)]
    if not np.all(np.isfinite(times)):
        raise ValueError(f"route travel times of OD {spec.od_pairs[od]} must be finite, got {times}")
    return eq.logit_shares(times, spec.mu_per_s)


def choose_route(
    spec: NetworkSpec,
    od: int,
    route_times_s: np.ndarray,
    controls: np.ndarray,
    *,
    guided: bool,
    compliance: float,
    rng: np.random.Generator,
) -> tuple[int, bool]:
    """Draw one traveller's route; return ``(route index into spec.routes, complied)``.

    The traveller complies with probability ``compliance`` (eps) when its OD pair is ``guided``.
    """
    routes = spec.od_route_index[od]
    complied = bool(guided and len(routes) > 1 and rng.random() < compliance)
    p = route_probabilities(spec, od, route_times_s, controls, compliant=complied)
    j = int(rng.choice(len(routes), p=p)) if len(routes) > 1 else 0
    return routes[j], complied
