"""What a microsimulation plant's travellers know of each route's travel time when they choose one.

The logit of eq. (32) needs a time per route; a microsimulation has to say what its drivers know.
Two estimates, chosen by ``[plant.sumo] route_choice`` (the third choice, ``"sumo"``, leaves it to
SUMO's own rerouting device, :mod:`mixflow.plants.sumo`):

* ``"instantaneous"``: the route's edges' current travel times summed (``length / mean speed`` on
  each edge now, what a navigation service shows), which hardly sees the queues at junctions.
* ``"experienced"`` (:class:`ExperiencedTimes`): the mean door-to-door time of the route's trips that
  ended in the last ``window_s`` seconds, with the trips still on their way that left more than
  ``window_s`` ago counted at their age so far (a queue that holds its trips longer than the window
  is seen before any of them arrives); below ``min_trips`` such trips, the instantaneous estimate.

Pure Python on numbers and ids; nothing here runs SUMO.
"""

from __future__ import annotations

import bisect
from collections import deque

import numpy as np

__all__ = ["ROUTE_CHOICES", "ExperiencedTimes"]

#: the travellers' knowledge of route times in a microsimulation plant ([plant.sumo] route_choice)
ROUTE_CHOICES = ("experienced", "instantaneous", "sumo")


class ExperiencedTimes:
    """Each route's recent experienced travel time, from its trips' departures and arrivals.

    ``depart(trip, route, t)`` when a trip leaves, ``arrive(trip, t)`` when it ends (a trip not
    departed here, such as one placed on the road at the start, is ignored), ``times(t, fallback)``
    the estimate of every route at time t: for route y the mean of (a) the durations of its trips
    that arrived in [t - window_s, t] and (b) the ages t - departure of its trips still running that
    departed before t - window_s; ``fallback[y]`` where (a) and (b) count fewer than ``min_trips``.
    """

    def __init__(self, n_routes: int, *, window_s: float = 600.0, min_trips: int = 5):
        if window_s <= 0 or min_trips < 1:
            raise ValueError("window_s must be positive and min_trips at least 1")
        self.window_s, self.min_trips = float(window_s), int(min_trips)
        self._running: dict[str, tuple[int, float]] = {}  # trip -> (route, departure)
        self._old: list[list] = [[] for _ in range(n_routes)]  # (departure, trip), sorted by departure
        self._ended: list[deque] = [deque() for _ in range(n_routes)]  # (arrival, duration), in order of arrival

    def depart(self, trip: str, route: int, t: float) -> None:
        self._running[trip] = (int(route), float(t))
        self._old[int(route)].append((float(t), trip))

    def arrive(self, trip: str, t: float) -> None:
        got = self._running.pop(trip, None)
        if got is not None:
            y, t0 = got
            self._ended[y].append((float(t), float(t) - t0))

    def reroute(self, trip: str, route: int) -> None:
        """The trip now follows ``route`` (its departure kept): what it takes counts there from now on."""
        got = self._running.get(trip)
        if got is not None and got[0] != int(route):
            self._running[trip] = (int(route), got[1])
            bisect.insort(self._old[int(route)], (got[1], trip))

    def times(self, t: float, fallback: np.ndarray) -> np.ndarray:
        """[n_routes] s: the experienced estimate of every route at time ``t`` (``fallback`` where too few)."""
        out = np.array(fallback, dtype=float, copy=True)
        start = float(t) - self.window_s
        for y, (old, ended) in enumerate(zip(self._old, self._ended, strict=True)):
            while ended and ended[0][0] < start:
                ended.popleft()
            total, n = sum(d for _, d in ended), len(ended)
            i = bisect.bisect_left(old, (start, ""))  # old[:i] departed before the window
            alive = [(t0, trip) for t0, trip in old[:i] if self._running.get(trip, (-1,))[0] == y]
            old[:i] = alive  # (an arrived or rerouted trip never counts here again)
            total += sum(float(t) - t0 for t0, _ in alive)
            n += len(alive)
            if n >= self.min_trips:
                out[y] = total / n
        return out
