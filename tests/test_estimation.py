"""State estimators (mixflow.control.estimation): the model state rebuilt from what a plant measures."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from mixflow.control.estimation import DetectorStateEstimator, MeasuredStateEstimator, make_estimator
from mixflow.model.state import route_weights
from mixflow.plants.model import ModelPlant

from .conftest import build, const, two_regions


@pytest.fixture(scope="module")
def loaded():
    """The small two-region network after 20 steps of no control: every leg, cell and ramp holds vehicles."""
    spec = build(two_regions())
    plant = ModelPlant(spec)
    plant.reset()
    plant.apply(np.ones(spec.n_controls), np.zeros(len(spec.od_pairs), bool))
    plant.advance(20)
    obs = plant.observe()
    return spec, obs


def test_measured_estimate_keeps_every_measured_total(loaded):
    spec, obs = loaded
    A = spec.arrays
    true = obs.state
    st = MeasuredStateEstimator().estimate(spec, dataclasses.replace(obs, state=None))
    assert np.array_equal(st.n[0], true.n[0])  # the legs are measured: taken as they are
    np.testing.assert_allclose(st.K[0].sum(1), obs.cell_density, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.Kon[0].sum(1), obs.onramp_density, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.Koff[0].sum(1), obs.offramp_density, rtol=1e-12, atol=1e-15)
    by_origin = np.zeros(len(spec.origin_nodes))
    np.add.at(by_origin, A.y_origin_node, st.queue[0])
    np.testing.assert_allclose(by_origin, obs.origin_queue, rtol=1e-12, atol=1e-12)
    t, tt = st.totals(spec), true.totals(spec)
    assert t["inside"][0] == pytest.approx(tt["inside"][0], rel=1e-12)
    assert abs(st.conservation_error(spec)[0]) < 1e-9  # everything in it counts as entered
    for a in st.arrays():
        assert np.all(np.isfinite(a)) and np.all(a >= 0)


def test_measured_estimate_splits_over_present_routes_by_their_weights(loaded):
    spec, obs = loaded
    A = spec.arrays
    bare = dataclasses.replace(obs, state=None, leg_accumulation=None)
    st = MeasuredStateEstimator().estimate(spec, bare)
    np.testing.assert_allclose(st.region_accumulation(spec)[0], obs.region_accumulation, rtol=1e-12)
    w = route_weights(
        spec, obs.region_accumulation, obs.cell_density, obs.onramp_density, obs.offramp_density, obs.step
    )
    for d, routes in enumerate(spec.od_route_index):  # the weights of an OD pair share out its demand rate
        assert w[list(routes)].sum() == pytest.approx(spec.demand[obs.step, d], rel=1e-12)
    for reg in range(len(A.r_vf)):
        legs = np.flatnonzero(A.leg_region == reg)
        ww = w[A.leg_route[legs]]
        np.testing.assert_allclose(st.n[0, legs], obs.region_accumulation[reg] * ww / ww.sum(), rtol=1e-12)
    for g in range(len(A.g_exp)):
        e = A.g_exp[g]
        for c in range(A.e_ncls[e]):
            y = A.c_route[e, c]
            if not (A.y_exp_a[y] <= g <= A.y_exp_b[y]):
                assert st.K[0, g, c] == 0.0  # no vehicles of a route where the route does not run


def test_measured_estimate_refuses_an_observation_of_another_network(loaded):
    spec, obs = loaded
    bad = dataclasses.replace(obs, state=None, cell_density=obs.cell_density[:-1])
    with pytest.raises(ValueError, match="cell_density"):
        MeasuredStateEstimator().estimate(spec, bad)


def _still_network():
    """Two regions, no demand, nothing inside at the start: every change is a counted crossing."""
    d = two_regions()
    for r in d["regions"]:
        r["initial_accumulation_veh"] = 0.0
    for e in d["expressways"]:
        e["initial_density_veh_km"] = 0.0
    d["demand"] = [const(x["origin"], x["destination"], 0.0) for x in d["demand"]]
    return build(copy.deepcopy(d))


def test_detector_estimate_is_the_count_balance_by_hand():
    spec = _still_network()
    plant = ModelPlant(spec)
    obs0 = dataclasses.replace(plant.reset(), state=None)
    z = {
        "boundary": np.zeros(len(spec.boundary_labels)),
        "onramp_in": np.zeros(len(spec.onramp_labels)),
        "onramp_out": np.zeros(len(spec.onramp_labels)),
        "offramp_out": np.zeros(len(spec.offramp_labels)),
    }
    est = DetectorStateEstimator()
    st0 = est.estimate(spec, dataclasses.replace(obs0, flows={"counts": z}))
    assert st0.region_accumulation(spec)[0].tolist() == [0.0, 0.0]
    c = copy.deepcopy(z)
    c["boundary"][spec.boundary_labels.index("B:A")] = 100  # 100 crossed from B into A
    c["onramp_in"][spec.onramp_labels.index("A:EAB")] = 20  # 20 left A onto an on-ramp
    c["offramp_out"][spec.offramp_labels.index("EAB:A")] = 10  # 10 came off the expressway into A
    obs1 = dataclasses.replace(obs0, time_s=600.0, step=60, flows={"counts": c})
    st1 = est.estimate(spec, obs1)
    # A: 0 + 100 - 20 + 10 = 90; B: 0 - 100 -> never below 0. No trips start (no demand) and none end
    # (nothing was inside over the interval)
    np.testing.assert_allclose(st1.region_accumulation(spec)[0], [90.0, 0.0], rtol=1e-12)
    assert est.stats()["region_accumulation_mean_rel_error"] >= 0.0


def test_detector_estimate_needs_counts(loaded):
    spec, obs = loaded
    with pytest.raises(ValueError, match="counts"):
        DetectorStateEstimator().estimate(spec, dataclasses.replace(obs, state=None, flows={}))


def test_estimators_by_name():
    assert make_estimator("measured").name == "measured" and make_estimator("detector").name == "detector"
    with pytest.raises(ValueError, match="estimator must be one of"):
        make_estimator("kalman")


def test_noisy_observation_scales_each_total_and_what_it_covers_alike(loaded):
    """Measurement noise: each total gets its own factor; the legs, classes and routes under it get the
    same one, so the noisy exact state still adds up to the noisy totals. No noise: the observation itself."""
    from mixflow.control.estimation import noisy_observation

    spec, obs = loaded
    A = spec.arrays
    assert noisy_observation(spec, obs, 0.0, np.random.default_rng(0)) is obs
    noisy = noisy_observation(spec, obs, 0.2, np.random.default_rng(0))
    again = noisy_observation(spec, obs, 0.2, np.random.default_rng(0))
    np.testing.assert_array_equal(noisy.cell_density, again.cell_density)  # seeded
    st = noisy.state
    np.testing.assert_allclose(st.region_accumulation(spec)[0], noisy.region_accumulation, rtol=1e-12)
    np.testing.assert_allclose(st.n[0], noisy.leg_accumulation, rtol=1e-12)
    np.testing.assert_allclose(st.K[0].sum(1), noisy.cell_density, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(st.Kon[0].sum(1), noisy.onramp_density, rtol=1e-12, atol=1e-15)
    by_origin = np.zeros(len(spec.origin_nodes))
    np.add.at(by_origin, A.y_origin_node, st.queue[0])
    np.testing.assert_allclose(by_origin, noisy.origin_queue, rtol=1e-12, atol=1e-12)
    # a cell's composition is kept: each class scaled by the cell's one factor
    i = int(np.argmax(obs.cell_density))
    ratio = st.K[0, i] / np.where(obs.state.K[0, i] > 0, obs.state.K[0, i], np.nan)
    r = ratio[np.isfinite(ratio)]
    assert r.size and np.allclose(r, r[0], rtol=1e-12) and r[0] != 1.0
    for a in (noisy.region_accumulation, noisy.cell_density, noisy.origin_queue):
        assert np.all(a >= 0)
    # the factors have mean 1 and sd cv (many draws of one cell's)
    rng = np.random.default_rng(1)
    f = [noisy_observation(spec, obs, 0.1, rng).cell_density[i] / obs.cell_density[i] for _ in range(2000)]
    assert abs(np.mean(f) - 1.0) < 0.01 and abs(np.std(f) - 0.1) < 0.01


def test_a_measured_state_beyond_jam_is_cut_to_what_the_model_holds(loaded):
    """A microsimulation's queue can measure more than the CTM's jam density (its cars are shorter than
    1 / k_j): the estimate keeps the model within k_j and n_max, so its prediction stays finite, and says
    how many vehicles it left out (by hand: k_j x length for each cell at twice its jam density)."""
    from mixflow.model.simulate import simulate
    from mixflow.model.state import held_beyond_jam

    spec, obs = loaded
    A = spec.arrays
    kj = np.asarray(A.e_kj1)[A.g_exp]
    ramps_kj = np.asarray(A.e_kj2)[A.o_exp]
    over = dataclasses.replace(
        obs, state=None, cell_density=2.0 * kj, onramp_density=1.5 * ramps_kj, leg_accumulation=None
    )
    st = MeasuredStateEstimator().estimate(spec, over)
    assert np.all(st.K[0].sum(1) <= kj * (1 + 1e-12)) and np.all(st.Kon[0].sum(1) <= ramps_kj * (1 + 1e-12))
    by_hand = float((kj * np.asarray(A.e_ls)[A.g_exp]).sum() + (0.5 * ramps_kj * np.asarray(A.e_lr)[A.o_exp]).sum())
    got = held_beyond_jam(spec, over.region_accumulation, over.cell_density, over.onramp_density, over.offramp_density)
    assert got == pytest.approx(by_hand, rel=1e-12)
    ro = simulate(spec, st, controls=np.ones((1, 5, spec.n_controls)), n_steps=50, record=False)
    assert np.all(np.isfinite(ro.tts_veh_s)) and float(ro.state.K.min()) >= 0.0
