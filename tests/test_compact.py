"""The compact model (vehicles by remaining path, mixflow.model.compact) against the per-route model."""

from __future__ import annotations

import warnings
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixflow import compile_spec, initial_state, load_scenario, parse_scenario, simulate
from mixflow.control.problem import MPCProblem
from mixflow.generate import generate
from mixflow.model import kernel
from mixflow.model.compact import compact_model, compact_state
from mixflow.model.records import record_offsets
from mixflow.model.simulate import lanes_for
from mixflow.model.topology import RegionLeg

from .conftest import CORRIDOR, PAPER


def _generated(layout, k, seed=0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compile_spec(parse_scenario(generate(layout, k, seed=seed)))


SPECS = {
    "paper": lambda: compile_spec(load_scenario(PAPER)),
    "corridor": lambda: compile_spec(load_scenario(CORRIDOR)),
    "row4": lambda: _generated("row", 4),
    "grid4": lambda: _generated("grid", 4),
}
_cache: dict = {}


def _spec(name):
    if name not in _cache:
        _cache[name] = SPECS[name]()
    return _cache[name]


def _classes_by_hand(spec):
    """Counted from the routes themselves: one class per (element, remaining journey from it), a region leg's
    journey starting with its region, trip length and exit, an expressway class's with where it leaves."""
    sc = spec.scenario
    atl = {r.name: r.trip_lengths_m for r in sc.regions}

    def journey(legs):
        out = []
        for lg in legs:
            if isinstance(lg, RegionLeg):
                out.append((lg.region, getattr(atl[lg.region], lg.trip_length_key), lg.end, lg.end_ref))
            else:
                out.append((lg.expressway, lg.entry_cell, lg.from_onramp, lg.exit_cell, lg.to_offramp, lg.exit_region))
        return tuple(out)

    legs, cells, onramps, offramps = set(), defaultdict(set), defaultdict(set), defaultdict(set)
    for rt in spec.routes:
        for i, lg in enumerate(rt.legs):
            rest = journey(rt.legs[i + 1 :])
            if isinstance(lg, RegionLeg):
                legs.add(journey([lg]) + rest)
                continue
            exit_ = (lg.exit_cell, lg.to_offramp, lg.exit_region)
            for c in range(lg.entry_cell, lg.exit_cell + 1):
                cells[(lg.expressway, c)].add((exit_, rest))
            if lg.from_onramp:
                onramps[(lg.expressway, lg.entry_cell)].add((exit_, rest))
            if lg.to_offramp:
                offramps[(lg.expressway, lg.exit_cell)].add(rest)
    return (
        len(legs),
        sum(len(v) for v in cells.values()),
        sum(len(v) for v in onramps.values()),
        sum(len(v) for v in offramps.values()),
    )


@pytest.mark.parametrize("name", list(SPECS))
def test_the_compact_model_has_one_class_per_remaining_journey(name):
    spec = _spec(name)
    cm = compact_model(spec)
    T = cm.tables
    counted = (cm.n_legs, cm.n_slots, int(T.onramp["ncls"].sum()), int(T.offramp["ncls"].sum()))
    assert counted == _classes_by_hand(spec)
    if name == "paper":  # Table I's 20 routes: 26 legs and 112 mainline slots by route
        assert len(spec.arrays.leg_region) == 26 and len(spec.arrays.s_cell) == 112
        assert counted[:2] == (20, 68)


def _warm_state(spec, P, rng, steps=200):
    """P different states some way into the demand window (every class populated)."""
    ctrl = rng.uniform(0, 1, (P, -(-steps // spec.steps_per_control), spec.n_controls))
    return simulate(spec, initial_state(spec, P), controls=ctrl, n_steps=steps, record=False).state


@pytest.mark.parametrize("name", list(SPECS))
def test_compact_state_keeps_every_total(name, rng):
    spec = _spec(name)
    s = _warm_state(spec, 3, rng)
    cm = compact_model(spec)
    c = compact_state(spec, s)
    n, K, Kon, Koff = c.n, c.K, c.Kon, c.Koff
    assert np.array_equal(c.queue, s.queue) and np.array_equal(c.cum, s.cum)
    T = cm.tables
    regions = np.zeros((3, T.region.shape[0]))
    np.add.at(regions.T, T.leg["region"], n.T)
    assert np.allclose(regions, s.region_accumulation(spec), rtol=1e-12, atol=1e-9)
    assert np.allclose(K.sum(2), s.K.sum(2), rtol=1e-12, atol=1e-15)
    assert np.allclose(Kon.sum(2), s.Kon.sum(2), rtol=1e-12, atol=1e-15)
    assert np.allclose(Koff.sum(2), s.Koff.sum(2), rtol=1e-12, atol=1e-15)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(name=st.sampled_from(list(SPECS)), seed=st.integers(0, 10_000), start=st.sampled_from([0, 120, 400]))
def test_a_compact_rollout_is_the_per_route_rollout(name, seed, start):
    """Same TTS (to the order of sums) from the same state and controls, and no vehicle lost or created."""
    spec = _spec(name)
    rng = np.random.default_rng(seed)
    P, steps = 4, 60
    s = _warm_state(spec, P, rng, steps=max(start, 1))
    ctrl = rng.uniform(0, 1, (P, steps // spec.steps_per_control, spec.n_controls))
    kw = dict(controls=ctrl, n_steps=steps, start_step=start, record=False, parallel=False)
    a = simulate(spec, s, **kw)
    b = simulate(spec, s, compact=True, **kw)
    assert b.state is None
    b2 = simulate(spec, compact_state(spec, s), **kw)  # a compact state implies a compact rollout
    assert np.array_equal(b2.tts_veh_s, b.tts_veh_s)
    assert np.all(np.isfinite(b.tts_veh_s)) and np.all(b.tts_veh_s > 0)
    np.testing.assert_allclose(b.tts_veh_s, a.tts_veh_s, rtol=1e-9)
    # the compact kernel's own conservation check, recorded: entered - exited - inside - queued = 0
    cm = compact_model(spec)
    c = compact_state(spec, s)
    ro = record_offsets(spec)
    rec, tts, err = np.zeros((P, steps, ro.width)), np.zeros(P), np.zeros(P)
    dem = np.array(spec.demand[start : start + steps])  # writable, as simulate passes it: the same compiled kernel
    eps = np.array(np.broadcast_to(spec.compliance, (len(spec.od_pairs),)), dtype=float)
    kernel.rollout_serial(
        cm.arguments, (0,) * lanes_for(P, 1), ro, *c.arrays(), np.ascontiguousarray(ctrl), spec.steps_per_control, dem,
        spec.mu_per_s, eps, True, rec, tts, err,
    )  # fmt: skip
    np.testing.assert_allclose(tts, a.tts_veh_s, rtol=1e-9)
    assert np.all(np.isfinite(err)) and np.max(err) < 1e-6 * max(1.0, float(c.cum[:, 0].max()))
    per_route = simulate(spec, s, **{**kw, "record": True}).records
    np.testing.assert_allclose(
        rec[:, :, ro.density : ro.density + len(spec.arrays.g_exp)],
        per_route[:, :, ro.density : ro.density + len(spec.arrays.g_exp)],
        rtol=1e-9,
        atol=1e-9,
    )


def test_the_mpc_objective_runs_compact_and_scores_the_per_route_model(paper_spec, rng):
    spec = paper_spec
    s = _warm_state(spec, 1, rng)
    n = 30 * spec.steps_per_control
    dem = np.array(spec.demand[200 : 200 + n])
    eps = np.full(len(spec.od_pairs), 0.5)
    prob = MPCProblem(
        spec, s, dem, spec.mu_per_s, eps, np.arange(spec.n_controls), np.ones(spec.n_controls), parallel=False
    )
    X = rng.uniform(0, 1, (6, spec.n_controls))
    by_route = simulate(
        spec, s.repeat(6), controls=prob.controls(X), demand=dem, compliance=eps, record=False, parallel=False
    ).tts_veh_s
    np.testing.assert_allclose(prob.objective(X), by_route, rtol=1e-9)


def test_a_compact_rollout_refuses_what_it_cannot_give(paper_spec):
    s = initial_state(paper_spec)
    with pytest.raises(ValueError, match="record=False"):
        simulate(paper_spec, s, n_steps=2, compact=True)
    with pytest.raises(ValueError, match="numba"):
        simulate(paper_spec, s, n_steps=2, compact=True, record=False, engine="numpy")
