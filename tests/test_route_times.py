"""What the microsimulation plant's travellers know of route times (mixflow.plants.route_times), by hand."""

from __future__ import annotations

import numpy as np
import pytest

from mixflow.plants.route_times import ExperiencedTimes


def _two_routes(window_s=600.0, min_trips=2):
    """Route 0, direct, behind a junction queue: its trips take 900 s while its edges now say 400 s. Route 1,
    a detour that flows: 500 s either way. The state at t = 1100 s (the window [500, 1100]):

    * route 0: a (0 -> 900) and b (100 -> 1000) ended in the window, 900 s each; c left at 400 and is still
      on its way: 700 s so far, older than the window: (900 + 900 + 700) / 3 = 833.3 s;
    * route 1: d (0 -> 500) and e (300 -> 800) ended in the window: 500 s; f left at 900, running for 200 s,
      younger than the window: not counted (it says nothing yet).
    """
    x = ExperiencedTimes(2, window_s=window_s, min_trips=min_trips)
    for trip, route, t in (("a", 0, 0), ("d", 1, 0), ("b", 0, 100), ("e", 1, 300), ("c", 0, 400), ("f", 1, 900)):
        x.depart(trip, route, t)
    for trip, t in (("d", 500), ("e", 800), ("a", 900), ("b", 1000)):
        x.arrive(trip, t)
    return x


def test_experienced_times_see_the_queue_the_edges_miss():
    x = _two_routes()
    instantaneous = np.array([400.0, 500.0])
    got = x.times(1100.0, instantaneous)
    assert got == pytest.approx([2500.0 / 3.0, 500.0])
    # the logit of eq. (32) at mu = 0.5 / min: the edges send most to the queue, experience most around it
    from mixflow.model import equations as eq

    mu = 0.5 / 60.0
    assert eq.logit_shares(instantaneous, mu)[0] > 0.6 and eq.logit_shares(got, mu)[1] > 0.9


def test_too_few_trips_fall_back_to_the_edges_and_old_ones_leave_the_window():
    x = _two_routes(min_trips=3)
    instantaneous = np.array([400.0, 500.0])
    assert x.times(1100.0, instantaneous) == pytest.approx([2500.0 / 3.0, 500.0])  # route 1: 2 < 3 trips
    # at t = 1500 (window [900, 1500]): route 0 keeps b (1000) and c (running, 1100 s); a (900 < 900? no: at
    # 900, in) -> a, b, c = (900 + 900 + 1100) / 3; route 1 has f running for 600 s, not older than the window
    assert x.times(1500.0, instantaneous) == pytest.approx([(900 + 900 + 1100) / 3, 500.0])
    assert x.times(2000.0, instantaneous) == pytest.approx([400.0, 500.0])  # c alone: below 3 trips


def test_a_trip_not_departed_here_and_a_rerouted_trip():
    x = _two_routes()
    x.arrive("placed-at-the-start", 1050.0)  # (on the road at t = 0: no departure, no time)
    x.reroute("c", 1)  # c now follows route 1: its age counts there, no more on route 0
    got = x.times(1100.0, np.array([400.0, 500.0]))
    assert got == pytest.approx([900.0, (500.0 + 500.0 + 700.0) / 3.0])
    with pytest.raises(ValueError):
        ExperiencedTimes(2, window_s=0.0)
