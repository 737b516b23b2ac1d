"""Properties that hold for any controls and states (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixflow import initial_state, simulate
from mixflow.model.records import record_layout
from mixflow.model.state import State

from .conftest import build, two_regions

SETTINGS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def random_state(spec, rng, P, load):
    """A random (but physical) state: region legs, classes present, ramps, queues."""
    A = spec.arrays
    st0 = initial_state(spec, 1)
    n = rng.uniform(0, 1, (P, len(A.leg_region)))
    nr_target = rng.uniform(0, load, (P, len(A.r_vf))) * A.r_nmax
    for r in range(len(A.r_vf)):
        legs = A.leg_region == r
        n[:, legs] *= (nr_target[:, r] / n[:, legs].sum(1))[:, None]
    K = np.zeros((P,) + st0.K.shape[1:])
    for s in range(len(A.s_cell)):
        g, c = A.s_cell[s], A.s_cls[s]
        K[:, g, c] = rng.uniform(0, 1, P)
    kt = K.sum(2, keepdims=True)
    kmax = A.e_kj1[A.g_exp][None, :, None]
    K = np.where(kt > 0, K / np.maximum(kt, 1e-300) * rng.uniform(0, load, (P, K.shape[1], 1)) * kmax, 0.0)
    Kon = rng.uniform(0, 1, (P,) + st0.Kon.shape[1:]) * (A.o_cls_main >= 0)[None]
    Kon *= (load * A.e_kj2[A.o_exp])[None, :, None] / np.maximum(Kon.sum(2, keepdims=True), 1e-300)
    Koff = rng.uniform(0, 1, (P,) + st0.Koff.shape[1:]) * (A.f_cls_leg >= 0)[None]
    Koff *= (load * A.e_kj2[A.f_exp])[None, :, None] / np.maximum(Koff.sum(2, keepdims=True), 1e-300)
    queue = rng.uniform(0, 50, (P, len(A.y_first_leg)))
    s = State(n=n, K=K, Kon=Kon, Koff=Koff, queue=queue, cum=np.zeros((P, 2)))
    t = s.totals(spec)
    s.cum[:, 0] = t["inside"] + t["queued"]
    return s


@SETTINGS
@given(
    seed=st.integers(0, 2**32 - 1),
    load=st.floats(0.0, 0.95),
    dscale=st.floats(0.0, 4.0),
    mu=st.floats(0.0, 3.0),
    eps=st.floats(0.0, 1.0),
)
def test_conservation_bounds_and_shares(small_spec, seed, load, dscale, mu, eps):
    spec = small_spec
    A = spec.arrays
    rng = np.random.default_rng(seed)
    P = 4
    s0 = random_state(spec, rng, P, load)
    ctrl = rng.uniform(0, 1, (P, 5, spec.n_controls))
    ro = simulate(spec, s0, controls=ctrl, demand=spec.demand[:30] * dscale, mu_per_s=mu / 60, compliance=eps)
    total = s0.cum[:, 0] + spec.demand[:30].sum() * dscale * float(A.ts)
    assert np.all(ro.max_error <= 1e-9 * np.maximum(total, 1.0) + 1e-9)
    s = ro.state
    for arr in (s.n, s.K, s.Kon, s.Koff, s.queue):
        assert arr.min() >= -1e-9
    assert np.all(s.K.sum(2) <= A.e_kj1[A.g_exp][None] + 1e-12)
    assert np.all(s.Kon.sum(2) <= A.e_kj2[A.o_exp][None] + 1e-12)
    assert np.all(s.Koff.sum(2) <= A.e_kj2[A.f_exp][None] + 1e-12)
    groups, _, _ = record_layout(spec)
    assert np.all(ro.records[:, :, groups["region_acc"]] <= A.r_nmax + 1e-9)
    sh = ro.records[:, :, groups["share"]]
    i = 0
    for routes in spec.od_route_index:
        if len(routes) > 1:
            block = sh[:, :, i : i + len(routes)]
            assert np.all(block >= -1e-12) and np.all(block <= 1 + 1e-12)
            np.testing.assert_allclose(block.sum(2), 1.0, atol=1e-12)
            i += len(routes)


@pytest.fixture(scope="module")
def small_queue_aware_spec():
    d = two_regions()
    d["behaviour"]["travel_time"] = "queue_aware"
    return build(d)


@pytest.fixture(scope="module")
def small_trapezoid_spec():
    """Region A with a trapezoidal MFD (its falling branch within reach of the states below), B with eq. (13)."""
    d = two_regions()
    a = d["regions"][0]
    del a["xi"], a["gamma"]
    a.update(
        mfd_shape="trapezoid", critical_accumulation_veh=600.0, plateau_end_veh=1500.0, jam_accumulation_veh=3600.0
    )
    return build(d)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1), load=st.floats(0.0, 0.9), kind=st.sampled_from(["eq13", "queue", "trapezoid"]))
def test_compiled_equals_reference(small_spec, small_queue_aware_spec, small_trapezoid_spec, seed, load, kind):
    spec = {"eq13": small_spec, "queue": small_queue_aware_spec, "trapezoid": small_trapezoid_spec}[kind]
    rng = np.random.default_rng(seed)
    P = 3
    s0 = random_state(spec, rng, P, load)
    ctrl = rng.uniform(0, 1, (P, 4, spec.n_controls))
    dem = spec.demand[:20] * rng.uniform(0, 3)
    a = simulate(spec, s0, controls=ctrl, demand=dem, engine="numba")
    b = simulate(spec, s0, controls=ctrl, demand=dem, engine="numpy")
    np.testing.assert_allclose(a.records, b.records, rtol=1e-9, atol=1e-9)
    for x, y in zip(a.state.arrays(), b.state.arrays(), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(a.tts_veh_s, b.tts_veh_s, rtol=1e-10)


@SETTINGS
@given(seed=st.integers(0, 2**32 - 1))
def test_batch_row_equals_single_run(paper_spec, seed):
    spec = paper_spec
    rng = np.random.default_rng(seed)
    P = 9
    s0 = initial_state(spec, P)
    ctrl = rng.uniform(0, 1, (P, 3, spec.n_controls))
    batch = simulate(spec, s0, controls=ctrl, n_steps=18, parallel=True)
    i = int(rng.integers(P))
    single = simulate(spec, s0.row(i), controls=ctrl[i : i + 1], n_steps=18, parallel=False)
    np.testing.assert_array_equal(batch.records[i], single.records[0])
    np.testing.assert_array_equal(batch.tts_veh_s[i], single.tts_veh_s[0])
    for x, y in zip(batch.state.arrays(), single.state.arrays(), strict=True):
        np.testing.assert_array_equal(x[i], y[0])


def test_corridor_compiled_equals_reference(corridor_spec, rng):
    spec = corridor_spec
    s0 = initial_state(spec, 2)
    ctrl = rng.uniform(0, 1, (2, 10, spec.n_controls))
    a = simulate(spec, s0, controls=ctrl, n_steps=60)
    b = simulate(spec, s0, controls=ctrl, n_steps=60, engine="numpy")
    np.testing.assert_allclose(a.records, b.records, rtol=1e-9, atol=1e-9)
    assert a.max_error.max() < 1e-6


def test_input_state_not_modified(paper_spec):
    s0 = initial_state(paper_spec, 2)
    before = [a.copy() for a in s0.arrays()]
    simulate(paper_spec, s0, n_steps=12)
    for a, b in zip(before, s0.arrays(), strict=True):
        np.testing.assert_array_equal(a, b)
