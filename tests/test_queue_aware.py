"""Route choice that sees the queues: the queue-aware travel-time reading against hand computation.

A region leg whose exit admits only the share phi of its demand empties at phi n v / ATL, so its
vehicles spend ATL / (v phi) in it (Little's law): eq. (21)'s ATL / v plus the wait the admission
implies. With one leg feeding an on-ramp that takes C_2 of a larger demand, that is n / C_2: the
queue's length over the ramp's capacity. Nothing held back (phi = 1): eq. (21) exactly.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mixflow import compile_spec, initial_state, parse_scenario, simulate
from mixflow.model.flows import route_times
from mixflow.model.state import empty_state

from .conftest import base, const, expressway, region

C2 = 1800.0 / 3600.0  # veh/s: the ramps' capacity in conftest.expressway


def ramp_corridor(travel_time: str) -> dict:
    """Regions A and B side by side; one expressway A -> B with an on-ramp in A and an off-ramp in B.

    The OD A -> B has two routes: across the boundary (A -> B) and over the expressway (A -> EAB -> B).
    """
    d = base(horizon=600.0)
    d["behaviour"]["travel_time"] = travel_time
    tl = {"interior_boundary": 1200.0, "interior_onramp": 800.0, "boundary_interior": 1200.0}
    d["regions"] = [
        region("A", 0.0, **tl),
        region("B", 0.0, interior_boundary=1200.0, boundary_interior=1200.0, offramp_interior=800.0),
    ]
    for r in d["regions"]:
        del r["trip_lengths_m"]["interior_interior"]  # no trip stays inside a region here
    d["boundaries"] = [{"regions": ["A", "B"]}]
    d["expressways"] = [expressway("EAB", cells=8, on=[("A", 2)], off=[("B", 6)])]
    d["demand"] = [const("A", "B", 0.5), const("B", "A", 0.0)]
    return d


def spec_and_legs(travel_time: str):
    spec = compile_spec(parse_scenario(copy.deepcopy(ramp_corridor(travel_time))))
    A = spec.arrays
    (d,) = [i for i, od in enumerate(spec.od_pairs) if od == ("A", "B")]
    y_art, y_exp = spec.od_route_index[d]
    assert spec.routes[y_exp].nodes == ("A", "EAB", "B")
    to_ramp = int(np.flatnonzero((A.leg_route == y_exp) & (A.leg_end == 2))[0])
    return spec, y_art, y_exp, to_ramp


def state_with(spec, leg: int, n: float):
    st = empty_state(spec)
    st.n[0, leg] = n
    return st


@pytest.mark.parametrize("n", [500.0, 1000.0, 2000.0, 4000.0])
def test_ramp_route_time_grows_as_the_queue_wait(n):
    qa, y_art, y_exp, leg = spec_and_legs("queue_aware")
    inst, *_ = spec_and_legs("instantaneous")
    A = qa.arrays
    st = state_with(qa, leg, n)
    t_qa = route_times(qa, st)[0]
    t_in = route_times(inst, st)[0]
    v = 10.0 * np.exp(-1.0 * n / 1000.0)  # eq. (13) of conftest.region: v_f 10, xi 1, n_cr 1000
    atl = A.leg_atl[leg]
    demand = n * v / atl  # eq. (16): the leg's flow to its on-ramp
    assert demand > C2  # the ramp is the only bottleneck, and it binds
    # instantaneous: eq. (21) for the leg, blind to the queue
    assert t_in[y_exp] - (t_qa[y_exp] - n / C2) == pytest.approx(atl / v, rel=1e-12)
    # queue-aware: the leg takes n / C_2 -- the hand-computed wait of a queue of n served at C_2
    rest = t_in[y_exp] - atl / v
    assert t_qa[y_exp] == pytest.approx(n / C2 + rest, rel=1e-12)
    # the other route is the same in both readings: its exit (the boundary) admits everything
    assert t_qa[y_art] == pytest.approx(t_in[y_art], rel=1e-12)


def test_nothing_held_back_is_eq_21():
    qa, *_ = spec_and_legs("queue_aware")
    inst, *_ = spec_and_legs("instantaneous")
    st = initial_state(qa)  # light load: every exit admits all its demand
    np.testing.assert_allclose(route_times(qa, st), route_times(inst, st), rtol=0, atol=0)


def test_the_plant_chooses_with_the_same_times():
    """The compiled model's logit split (recorded shares) follows the queue-aware times exactly."""
    qa, y_art, y_exp, leg = spec_and_legs("queue_aware")
    st = state_with(qa, leg, 3000.0)
    T = route_times(qa, st)[0]
    ro = simulate(qa, st, n_steps=1, compliance=0.0)
    from mixflow.model.records import record_layout

    _, cols, _ = record_layout(qa)
    share_exp = ro.records[0, 0, cols.index("share_A->EAB->B")]
    mu = qa.mu_per_s
    expected = 1.0 / (1.0 + np.exp(-mu * (T[y_art] - T[y_exp])))  # eq. (32) for two routes
    assert share_exp == pytest.approx(expected, rel=1e-12)
    assert share_exp < 1e-3  # a 100-minute queue at the ramp: nobody takes the expressway


def test_held_back_is_what_the_exit_refuses():
    qa, _, _, leg = spec_and_legs("queue_aware")
    n = 2000.0
    ro = simulate(qa, state_with(qa, leg, n), n_steps=1)
    from mixflow.model.records import record_layout

    _, cols, _ = record_layout(qa)
    v = 10.0 * np.exp(-n / 1000.0)
    phi = C2 / (n * v / qa.arrays.leg_atl[leg])
    assert ro.records[0, 0, cols.index("held_A:EAB")] == pytest.approx(n * (1 - phi), rel=1e-12)
    assert ro.records[0, 0, cols.index("held_A:B")] == 0.0
