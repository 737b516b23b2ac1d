"""Trips for a microsimulation plant: Poisson departures and one traveller's route choice.

Against theory: the counts' mean and variance are Poisson's, the route shares over many
travellers are eq. (33)'s theta + eps (theta-hat - theta) with theta the logit (32) of the
measured times, computed here by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixflow.plants.departures import choose_route, guidance_offsets, poisson_departures, route_probabilities


def test_departures_are_reproducible_sorted_and_in_the_window(paper_spec):
    a = poisson_departures(paper_spec, np.random.default_rng(7))
    b = poisson_departures(paper_spec, np.random.default_rng(7))
    c = poisson_departures(paper_spec, np.random.default_rng(8))
    assert np.array_equal(a.time_s, b.time_s) and np.array_equal(a.od, b.od)
    assert len(a) != len(c) or not np.array_equal(a.time_s, c.time_s)
    assert np.all(np.diff(a.time_s) >= 0)
    ts = float(paper_spec.arrays.ts)
    assert a.time_s.min() >= 0 and a.time_s.max() < paper_spec.n_steps * ts
    assert set(np.unique(a.od)) <= set(range(len(paper_spec.od_pairs)))


def test_departure_counts_are_poisson_with_the_scenarios_mean(paper_spec):
    """Per OD pair, the total count is within 4 standard deviations of sum_k demand[k, d] T_s, and
    over 200 draws of a short window the variance matches the mean (Poisson's dispersion 1)."""
    ts = float(paper_spec.arrays.ts)
    dep = poisson_departures(paper_spec, np.random.default_rng(2024))
    mean = paper_spec.demand.sum(axis=0) * ts
    count = np.bincount(dep.od, minlength=len(mean))
    assert mean.sum() > 1000
    for d in range(len(mean)):
        assert abs(count[d] - mean[d]) <= 4 * math.sqrt(max(mean[d], 1.0)), paper_spec.od_pairs[d]
    rng = np.random.default_rng(1)
    n = np.array([len(poisson_departures(paper_spec, rng, n_steps=6)) for _ in range(200)])
    lam = paper_spec.demand[:6].sum() * ts
    assert abs(n.mean() - lam) < 4 * math.sqrt(lam / 200)
    assert 0.7 < n.var(ddof=1) / lam < 1.3


def test_between_selects_the_trips_of_an_interval(paper_spec):
    dep = poisson_departures(paper_spec, np.random.default_rng(3), n_steps=30)
    sl = dep.between(60.0, 120.0)
    inside = dep.time_s[sl]
    assert np.all((inside >= 60.0) & (inside < 120.0))
    assert sl.stop - sl.start == int(((dep.time_s >= 60.0) & (dep.time_s < 120.0)).sum())


def test_guidance_offsets_point_at_each_od_pairs_own_variables(corridor_spec):
    spec = corridor_spec
    start = spec.control_slices()["guidance"].start
    offs = guidance_offsets(spec)
    for d, routes in enumerate(spec.od_route_index):
        if len(routes) == 1:
            assert offs[d] == -1
            continue
        o, dd = spec.od_pairs[d]
        labels = spec.guidance_labels[offs[d] - start : offs[d] - start + len(routes) - 1]
        assert labels == tuple(f"{o}:{dd}[{j}]" for j in range(len(routes) - 1))


def _multi_route_od(spec, n_routes):
    return next(d for d, r in enumerate(spec.od_route_index) if len(r) == n_routes)


def test_route_probabilities_by_hand(corridor_spec):
    spec = corridor_spec
    d = _multi_route_od(spec, 2)
    routes = spec.od_route_index[d]
    times = np.zeros(len(spec.routes))
    times[routes[0]], times[routes[1]] = 600.0, 660.0
    mu = spec.mu_per_s
    p0 = 1.0 / (1.0 + math.exp(-mu * 60.0))  # eq. (32) for two routes
    np.testing.assert_allclose(
        route_probabilities(spec, d, times, np.zeros(spec.n_controls), compliant=False), [p0, 1 - p0]
    )
    ctrl = np.zeros(spec.n_controls)
    ctrl[guidance_offsets(spec)[d]] = 0.3
    np.testing.assert_allclose(route_probabilities(spec, d, times, ctrl, compliant=True), [0.3, 0.7])
    d4 = _multi_route_od(spec, 4)
    ctrl[guidance_offsets(spec)[d4] : guidance_offsets(spec)[d4] + 3] = [0.5, 0.5, 1.0]  # stick breaking
    np.testing.assert_allclose(route_probabilities(spec, d4, times, ctrl, compliant=True), [0.5, 0.25, 0.25, 0.0])


def test_one_route_ods_need_no_times(corridor_spec):
    d = next(d for d, r in enumerate(corridor_spec.od_route_index) if len(r) == 1)
    times = np.full(len(corridor_spec.routes), np.nan)
    assert route_probabilities(
        corridor_spec, d, times, np.zeros(corridor_spec.n_controls), compliant=False
    ).tolist() == [1.0]


def test_non_finite_times_are_refused(corridor_spec):
    d = _multi_route_od(corridor_spec, 2)
    times = np.full(len(corridor_spec.routes), np.inf)
    with pytest.raises(ValueError, match="finite"):
        route_probabilities(corridor_spec, d, times, np.zeros(corridor_spec.n_controls), compliant=False)


@pytest.mark.parametrize("eps", [0.0, 0.5, 1.0])
def test_many_travellers_split_as_eq_33(corridor_spec, eps):
    spec = corridor_spec
    d = _multi_route_od(spec, 2)
    routes = spec.od_route_index[d]
    times = np.full(len(spec.routes), 900.0)
    times[routes[0]] = 1000.0  # route 0 slower: the logit prefers route 1
    ctrl = np.zeros(spec.n_controls)
    ctrl[guidance_offsets(spec)[d]] = 0.9  # guidance sends 90% to route 0
    theta0 = 1.0 / (1.0 + math.exp(spec.mu_per_s * 100.0))
    expected = theta0 + eps * (0.9 - theta0)  # eq. (33)
    rng = np.random.default_rng(11)
    n = 4000
    picks = [choose_route(spec, d, times, ctrl, guided=True, compliance=eps, rng=rng) for _ in range(n)]
    share0 = np.mean([y == routes[0] for y, _ in picks])
    assert abs(share0 - expected) < 4 * math.sqrt(expected * (1 - expected) / n) + 1e-12
    complied = np.mean([c for _, c in picks])
    assert abs(complied - eps) < 4 * math.sqrt(max(eps * (1 - eps), 1e-12) / n) + 1e-12


def test_unguided_od_pairs_never_comply(corridor_spec):
    spec = corridor_spec
    d = _multi_route_od(spec, 2)
    ctrl = np.zeros(spec.n_controls)
    ctrl[guidance_offsets(spec)[d]] = 1.0
    rng = np.random.default_rng(5)
    times = np.full(len(spec.routes), 600.0)
    assert not any(choose_route(spec, d, times, ctrl, guided=False, compliance=1.0, rng=rng)[1] for _ in range(200))


def test_full_guidance_sends_every_compliant_traveller_on_route_0(corridor_spec):
    spec = corridor_spec
    d = _multi_route_od(spec, 4)
    ctrl = np.zeros(spec.n_controls)
    g0 = guidance_offsets(spec)[d]
    ctrl[g0] = 1.0
    rng = np.random.default_rng(6)
    times = np.full(len(spec.routes), 600.0)
    picks = [choose_route(spec, d, times, ctrl, guided=True, compliance=1.0, rng=rng) for _ in range(300)]
    assert {y for y, _ in picks} == {spec.od_route_index[d][0]}
