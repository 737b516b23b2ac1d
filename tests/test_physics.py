"""Verification against traffic-flow theory and hand-written reference dynamics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mixflow import initial_state, simulate
from mixflow.loop import run_policy
from mixflow.model.records import record_layout
from mixflow.model.state import empty_state

from .conftest import base, build, const, corridor_one_region, expressway, region


def _col(spec, rec, name):
    _, cols, _ = record_layout(spec)
    return rec[..., cols.index(name)]


def _grp(spec, rec, name):
    g, _, _ = record_layout(spec)
    return rec[..., g[name]]


def _class(spec, label, exp=0):
    A = spec.arrays
    y = [r.label for r in spec.routes].index(label)
    return int(np.flatnonzero(A.c_route[exp] == y)[0])


def test_free_flow_travel_time_is_length_over_speed():
    """Mean delay of a pulse through an empty expressway = L * L_s / V_f (CTM, free flow)."""
    d = corridor_one_region(horizon=1200.0)
    d["expressways"][0]["cell_length_m"] = 250.0  # V_f T_s / L_s = 0.8: the CTM diffuses the pulse
    d["demand"][0] = {
        "origin": "E",
        "destination": "E",
        "times_s": [0.0, 10.0, 10.000001, 1e7],
        "rates_veh_s": [0.5, 0.5, 0.0, 0.0],
    }
    spec = build(d)
    ro = simulate(spec, empty_state(spec, 1))
    out = _col(spec, ro.records[0], "outflow_E")
    k = np.arange(len(out))
    ts = spec.arrays.ts
    dem = spec.demand[:, spec.od_pairs.index(("E", "E"))]
    t_in = ((k + 1) * ts * dem).sum() / dem.sum()  # enters cell 1 at the end of its step
    t_out = ((k + 1) * ts * out).sum() / out.sum()
    assert out.sum() == pytest.approx(dem.sum(), rel=1e-12)  # every vehicle came out
    assert t_out - t_in == pytest.approx(10 * 250.0 / 20.0, abs=1e-6)  # 125 s


def test_queue_spills_back_at_the_shock_speed():
    """Demand 0.9 veh/s into a 0.6 veh/s bottleneck: the queue tail moves upstream at the
    Rankine-Hugoniot speed (q_b - q_u) / (k_b - k_u)."""
    bn = {"capacity_veh_h": 2160.0, "critical_density_veh_km": 30.0, "drop": 0.0}
    d = corridor_one_region(horizon=1800.0, through=0.9, bottleneck=bn, cells=14)
    d["expressways"][0]["cell_length_m"] = 250.0
    d["expressways"][0]["on_ramps"][0]["cell"] = 13
    d["expressways"][0]["off_ramps"][0]["cell"] = 14 - 13 + 1  # upstream of the on-ramp, out of the way
    spec = build(d)
    ro = simulate(spec, empty_state(spec, 1))
    dens = _grp(spec, ro.records[0], "density") / 1000.0  # veh/m [step, cell]
    vf, kj, c1, cb, q = 20.0, 0.2, 1.0, 0.6, 0.9
    w = c1 / (kj - c1 / vf)
    k_u, k_b = q / vf, kj - cb / w
    speed = (cb - q) / (k_b - k_u)  # m/s, negative: upstream
    mid = 0.5 * (k_u + k_b)
    cells = np.arange(4, 11)  # well inside the queue's path (0-based cells 4..10)
    t_hit = np.array([np.argmax(dens[:, g] > mid) for g in cells]) * spec.arrays.ts
    assert np.all(t_hit > 0)
    slope = np.polyfit(t_hit, cells * 250.0, 1)[0]
    assert slope == pytest.approx(speed, rel=0.08)


def test_drain_down_matches_hand_recurrence():
    """No demand, one leg type: n_{k+1} = n_k - T_s n_k v(n_k) / ATL (eqs. 13, 14, 18)."""
    d = base(horizon=3000.0)
    d["regions"] = [region("R", 2500.0)]
    d["demand"] = [const("R", "R", 0.0)]
    spec = build(d)
    ro = simulate(spec, initial_state(spec))
    n_model = _col(spec, ro.records[0], "acc_R")
    n = 2500.0
    hand = []
    for _ in range(len(n_model)):
        hand.append(n)
        v = 10.0 * math.exp(-1.0 * n / 1000.0)
        n = n - 10.0 * n * v / 1000.0
    np.testing.assert_allclose(n_model, hand, rtol=1e-12)
    arrived = _col(spec, ro.records[0], "arrived_R")
    assert arrived.sum() * 10.0 == pytest.approx(2500.0 - n, rel=1e-10)
    assert np.all(np.diff(n_model) < 0)


def test_whole_network_drains_without_demand(small_spec):
    spec = small_spec
    st = initial_state(spec)
    ro = simulate(spec, st, demand=np.zeros((720, len(spec.od_pairs))))
    t = ro.state.totals(spec)
    inside0 = st.totals(spec)["inside"][0]
    assert t["inside"][0] < 1e-3 * inside0
    assert t["exited"][0] == pytest.approx(inside0, rel=1e-3)
    assert ro.max_error[0] < 1e-8
    tts = _grp(spec, ro.records[0], "tts")[:, 0]
    assert np.all(np.diff(tts) <= 1e-9)  # vehicles in the network only decrease


def test_eta_zero_shuts_on_ramps(small_spec):
    spec = small_spec
    sl = spec.control_slices()
    ctrl = np.ones(spec.n_controls)
    ctrl[sl["metering"]] = 0.0
    ro = simulate(spec, initial_state(spec), controls=ctrl)
    on = _grp(spec, ro.records[0], "onramp_flow")
    assert np.all(on == 0.0)
    A = spec.arrays
    assert np.all(ro.state.Kon.sum(2) <= A.e_kj2[A.o_exp] + 1e-12)
    F = _grp(spec, ro.records[0], "region_F")
    assert F[-1].max() < 0.05 * F[0].max() + 1e-9  # once the ramps are full, nothing more gets on
    assert ro.max_error[0] < 1e-8


def test_u_zero_shuts_a_boundary(small_spec):
    spec = small_spec
    ctrl = np.ones(spec.n_controls)
    ab = spec.boundary_labels.index("A:B")
    ctrl[spec.control_slices()["perimeter"].start + ab] = 0.0
    ro = simulate(spec, initial_state(spec), controls=ctrl)
    assert np.all(_col(spec, ro.records[0], "boundary_A:B") == 0.0)
    assert _col(spec, ro.records[0], "boundary_B:A").sum() > 0.0


def test_capacity_drop_costs_time():
    """Eq. (12): with lambda > 0 a bottleneck loaded above C_b loses throughput."""
    tts = {}
    for lam in (0.0, 0.3):
        bn = {"capacity_veh_h": 2880.0, "critical_density_veh_km": 40.0, "drop": lam}
        d = corridor_one_region(horizon=3600.0, bottleneck=bn, cells=12)
        d["demand"][0] = {
            "origin": "E",
            "destination": "E",
            "times_s": [0, 600, 1500, 2400, 1e7],
            "rates_veh_s": [0.3, 0.96, 0.96, 0.0, 0.0],
        }
        d["expressways"][0]["on_ramps"][0]["cell"] = 10
        spec = build(d)
        ro = simulate(spec, empty_state(spec, 1))
        tts[lam] = ro.tts_veh_s[0]
    assert tts[0.3] > 1.05 * tts[0.0]


def test_full_region_queues_demand_at_origin():
    d = base(horizon=2400.0)
    d["regions"] = [region("R", 2800.0)]
    d["demand"] = [const("R", "R", 8.0)]
    spec = build(d)
    ro = simulate(spec, initial_state(spec))
    n = _col(spec, ro.records[0], "acc_R")
    q = _col(spec, ro.records[0], "queue_R")
    assert n.max() <= 3000.0 + 1e-9
    assert q[-1] > 1000.0  # what could not enter waits, and is counted
    assert ro.max_error[0] < 1e-8
    assert ro.tts_veh_s[0] == pytest.approx(10.0 * (n + q).sum(), rel=1e-12)


def test_one_step_merge_and_diverge_by_hand():
    """Eqs. (5), (6), (7), (8), (10) and the FIFO diverge on one step, computed by hand."""
    d = corridor_one_region(horizon=60.0)
    d["expressways"][0]["cell_length_m"] = 250.0
    spec = build(d)
    A = spec.arrays
    st = empty_state(spec, 1)
    c_through = _class(spec, "E")
    c_exit = _class(spec, "E->R")
    c_on = _class(spec, "R->E")
    st.K[0, :, c_through] = 0.02
    st.K[0, 0:3, c_exit] = 0.01  # cells 1..3 (the off-ramp is at cell 3)
    o = 0
    j = int(np.flatnonzero(A.o_cls_main[o] == c_on)[0])
    st.Kon[0, o, j] = 0.05
    t = st.totals(spec)
    st.cum[0, 0] = t["inside"][0]
    eta = 0.6
    ctrl = np.ones(spec.n_controls)
    ctrl[spec.control_slices()["metering"]] = eta
    dem = np.zeros((1, len(spec.od_pairs)))
    for engine in ("numba", "numpy"):
        ro = simulate(spec, st, controls=ctrl, demand=dem, engine=engine)
        K, Kon, Koff = ro.state.K[0], ro.state.Kon[0], ro.state.Koff[0]
        ts, ls, lr = 10.0, 250.0, 200.0
        # cells 1..3: sending min(20 * 0.03, 1) = 0.6, through share 2/3, exit share 1/3
        q_on = eta * min(min(10 * 0.05, 0.5), 1.0)  # (5) x eta: 0.3 veh/s
        assert Kon[o, j] == pytest.approx(0.05 - q_on * ts / lr)  # (6)
        # merge cell 6 (index 5): gets 0.4 from cell 5 (through only) and 0.3 from the ramp (8), (10)
        assert K[5, c_through] + K[5, c_on] == pytest.approx(0.02 + (0.4 + q_on - 0.4) * ts / ls)
        assert K[5, c_on] == pytest.approx(q_on * ts / ls)
        # diverge cell 3 (index 2): the exit class leaves to the off-ramp, (7)
        assert K[2, c_exit] == pytest.approx(0.01 + (0.2 - 0.2) * ts / ls)  # 0.2 in from cell 2, 0.2 out
        assert K[3, c_exit] == 0.0
        assert Koff.sum() == pytest.approx(0.2 * ts / lr)
        # cell 1 loses 0.6, receives nothing (no demand)
        assert K[0].sum() == pytest.approx(0.03 - 0.6 * ts / ls)


def test_ngnc_is_unguided(paper_spec):
    """NGNC ignores the guidance variables: shares are the logit's whatever g is."""
    r1 = run_policy(paper_spec, "ngnc", progress=False)
    ro = simulate(paper_spec, initial_state(paper_spec), controls=np.ones(paper_spec.n_controls), compliance=0.0)
    np.testing.assert_allclose(r1.records, ro.records[0], rtol=1e-12, atol=1e-9)


def test_expressway_only_scenario_has_no_region_traffic():
    d = base(horizon=600.0)
    d["regions"] = [region("R", 0.0)]
    d["expressways"] = [expressway("E", cells=5)]
    d["demand"] = [const("E", "E", 0.4), const("R", "R", 0.0)]
    spec = build(d)
    ro = simulate(spec, empty_state(spec, 1))
    out = _col(spec, ro.records[0], "outflow_E")
    assert out[-1] == pytest.approx(0.4, rel=1e-9)  # steady state: what goes in comes out
