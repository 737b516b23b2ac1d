"""The MPC policies: bounds, reproducibility, the hierarchy of NCGC, the ordering of policies."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from mixflow import compile_spec, initial_state, load_scenario, parse_scenario, simulate
from mixflow.control import MPCPolicy, MPCProblem
from mixflow.experiments.casestudy import QUICK_MPC
from mixflow.loop import run_policy
from mixflow.plants.model import ModelPlant
from mixflow.scenario import scenario_to_dict

from .conftest import PAPER, build, two_regions

FAST = {"particles": 8, "iterations": 6, "patience": 3, "prediction_steps": 3, "control_steps": 2}


def small(horizon=1800.0, **mpc):
    d = two_regions(horizon=horizon)
    d["control"] = {"mpc": {**FAST, **mpc}}
    return build(d)


def test_mpc_respects_every_bound_and_n_max():
    spec = small()
    for name in ("cgc", "ncgc"):
        res = run_policy(spec, name, progress=False)
        assert np.all(res.controls >= 0.0) and np.all(res.controls <= 1.0)
        acc = res.group("region_acc")
        assert np.all(acc <= spec.arrays.r_nmax + 1e-9)
        assert res.conservation_error_veh < 1e-8
        m = res.summary()["mpc"]
        assert m["decisions"] == spec.n_control_steps
        assert m["model_evaluations"] > 0 and m["max_solve_s"] >= m["mean_solve_s"] > 0


def test_same_seed_same_summary():
    spec = small()
    a = run_policy(spec, "cgc", progress=False)
    b = run_policy(spec, "cgc", progress=False)
    np.testing.assert_array_equal(a.records, b.records)
    np.testing.assert_array_equal(a.controls, b.controls)
    sa, sb = a.summary(), b.summary()
    for s in (sa, sb):
        s.pop("wall_s"), s.pop("compile_s")  # (the machine's times)
        for k in ("mean_solve_s", "max_solve_s", "warmup_s"):
            s["mpc"].pop(k)
    assert sa == sb
    d = two_regions(horizon=1800.0)
    d["control"] = {"mpc": {**FAST, "seed": 7}}
    c = run_policy(build(d), "cgc", progress=False)
    assert not np.array_equal(a.controls, c.controls)  # the seed matters


def test_ncgc_is_hierarchical():
    """NCGC's guidance is the guidance-only optimum with u = eta = 1 (40); its flow control is the
    optimum under the logit-only assignment (41); neither sees the other's decision."""
    spec = small()
    st = simulate(spec, initial_state(spec), n_steps=60, compliance=0.0).state
    config = spec.scenario.control.mpc
    pol = MPCPolicy(spec, "ncgc", config)
    ctrl = pol.decide(spec, ModelPlant(spec, state=st).observe(), 10)

    # the same two problems posed and solved by hand, with the same random streams
    ref = MPCPolicy(spec, "ncgc", config)
    dem = ref._forecast(10)
    ref._do_nothing = ref._no_control(st)
    n_od = len(spec.od_pairs)
    ones = np.ones(spec.n_controls)

    def problem(variables, compliance):
        return MPCProblem(
            model=spec, state=st, demand=dem, mu_per_s=spec.mu_per_s, compliance=compliance,
            variables=variables, base=ones, moves=config.control_steps,
        )  # fmt: skip

    xg = ref._search("guidance", problem(ref.idx_guidance, np.full(n_od, spec.compliance)), ref.rng_guidance)[0]
    xc = ref._search("control", problem(ref.idx_control, np.zeros(n_od)), ref.rng_control)[0]
    np.testing.assert_array_equal(ctrl[ref.idx_guidance], xg)
    np.testing.assert_array_equal(ctrl[ref.idx_control], xc)

    # the control layer's objective does not depend on the guidance at all (logit-only, (41)) ...
    obj_ctrl = []
    for gval in (0.0, 1.0):
        base = ones.copy()
        base[ref.idx_guidance] = gval
        c = np.broadcast_to(base, (1, 2, spec.n_controls)).copy()
        c[:, :, ref.idx_control] = 0.5
        obj_ctrl.append(
            simulate(spec, st, controls=c, demand=dem, compliance=np.zeros(n_od), record=False).tts_veh_s[0]
        )
    assert obj_ctrl[0] == obj_ctrl[1]
    # ... while with the compliance known (CGC's prediction) the guidance changes the outcome
    c0 = np.broadcast_to(ones, (1, 2, spec.n_controls)).copy()
    c1 = c0.copy()
    c1[:, :, ref.idx_guidance] = 0.0
    t0 = simulate(spec, st, controls=c0, demand=dem, compliance=spec.compliance, record=False).tts_veh_s[0]
    t1 = simulate(spec, st, controls=c1, demand=dem, compliance=spec.compliance, record=False).tts_veh_s[0]
    assert t0 != t1


def test_noisy_forecast_is_seeded_and_changes_decisions():
    d = two_regions(horizon=1200.0)
    d["control"] = {"mpc": {**FAST, "forecast": {"kind": "noisy", "noise_cv": 0.3, "bias": 0.1}}}
    spec = build(d)
    a = run_policy(spec, "cgc", progress=False)
    b = run_policy(spec, "cgc", progress=False)
    np.testing.assert_array_equal(a.controls, b.controls)
    perfect = run_policy(small(horizon=1200.0), "cgc", progress=False)
    assert not np.array_equal(a.controls, perfect.controls)


def test_feedback_baselines_stay_in_bounds(paper_spec):
    for name in ("alinea", "perimeter", "alinea+perimeter"):
        res = run_policy(paper_spec, name, progress=False)
        assert np.all((res.controls >= 0) & (res.controls <= 1))
        assert res.conservation_error_veh < 1e-6
        sl = paper_spec.control_slices()
        if "alinea" in name:
            assert res.controls[:, sl["metering"]].min() < 1.0  # ALINEA did meter
        if "perimeter" in name:
            assert res.controls[:, sl["perimeter"]].min() < 1.0


def test_the_deadband_does_nothing_unless_the_gain_is_predicted_larger():
    """min_gain g: a decision is applied only where it is predicted to save more than g of doing nothing's TTS.
    With g = 0.99 no decision can, and the run is NGNC's, control for control and vehicle for vehicle; with a
    small g it is CGC's where the gains are large."""
    d = two_regions(horizon=1200.0)
    d["control"] = {"mpc": {**FAST}}
    base = run_policy(build(d), "cgc", progress=False)
    d["control"]["mpc"]["min_gain"] = 0.99
    held = run_policy(build(d), "cgc", progress=False)
    ngnc = run_policy(build(d), "ngnc", progress=False)
    st = held.summary()["mpc"]
    assert st["decisions_held_by_min_gain"] == st["decisions"] > 0
    np.testing.assert_allclose(held.tts_veh_h, ngnc.tts_veh_h, rtol=1e-9)
    assert base.summary()["mpc"]["decisions_held_by_min_gain"] == 0 and base.tts_veh_h != held.tts_veh_h


def test_alineas_queue_override_lets_a_full_ramp_go(paper_spec):
    """ALINEA with queue_override q: an on-ramp denser than q K_j gets eta = 1 (and its rate r the ramp's
    capacity), the others ALINEA's own eta; without the override the same observation meters them all."""
    import dataclasses

    from mixflow.control.feedback import FeedbackPolicy
    from mixflow.plants.model import ModelPlant
    from mixflow.scenario import AlineaConfig

    spec = paper_spec
    A = spec.arrays
    obs = ModelPlant(spec).reset()
    kj2 = A.e_kj2[A.o_exp]
    dense = dataclasses.replace(
        obs,
        cell_density=np.full_like(obs.cell_density, 0.2),  # every merge far above K*: ALINEA meters hard
        onramp_density=np.where(np.arange(len(kj2)) == 0, 0.6 * kj2, 0.1 * kj2),  # ramp 0 60% full
    )
    sl = spec.control_slices()["metering"]
    plain = FeedbackPolicy(spec, alinea=AlineaConfig())
    held = FeedbackPolicy(spec, alinea=AlineaConfig(queue_override=0.5))
    a, b = plain.decide(spec, dense, 0)[sl], held.decide(spec, dense, 0)[sl]
    assert np.all(a < 1.0)
    assert b[0] == 1.0 and held.r[0] == A.e_c2[A.o_exp][0]
    np.testing.assert_array_equal(b[1:], a[1:])
    res = run_policy(build({**scenario_to_dict(spec.scenario), "control": {"alinea": {"queue_override": 0.3}}}),
                     "alinea", progress=False)  # fmt: skip
    assert res.conservation_error_veh < 1e-6 and np.all((res.controls >= 0) & (res.controls <= 1))


def test_perimeter_controller_aims_at_the_set_point_of_the_network_it_is_given(paper_spec):
    """PI perimeter control with a controller's model whose n_cr is a quarter of the plant's: its set-point
    n* = n_cr / xi is that model's, so it gates from the start, where with the plant's own it barely does."""
    from mixflow.control.factory import make_policy

    d = scenario_to_dict(paper_spec.scenario)
    for r in d["regions"]:
        r["critical_accumulation_veh"] /= 4.0
    low = build(d)
    own = run_policy(paper_spec, "perimeter", progress=False)
    told = run_policy(paper_spec, make_policy(paper_spec, "perimeter", model=low), progress=False)
    sl = paper_spec.control_slices()["perimeter"]
    # both boundary directions protect a region above 4650 / 4 / 1.286 = 904 veh at once: u falls by K_I (n - n*)
    # per step, clipped at u_min
    u_min = paper_spec.scenario.control.perimeter.u_min
    assert told.controls[:5, sl].max() < 1.0 and told.controls[:, sl].min() == pytest.approx(u_min)
    assert own.controls[:, sl].mean() > told.controls[:, sl].mean() + 0.2


@pytest.fixture(scope="module")
def shortened_paper():
    """The case study in the instantaneous reading (where guidance is strong), shortened to its first
    two hours, with the quick MPC settings (a short horizon: in the queue-aware reading of
    scenarios/paper.toml the gains need N_p = 30, README "MPC settings")."""
    data = scenario_to_dict(load_scenario(PAPER.parent / "readings" / "instantaneous-mu-per-min.toml"))
    data["simulation"]["horizon_s"] = 7200.0
    data["control"]["mpc"].update(QUICK_MPC)
    return compile_spec(parse_scenario(copy.deepcopy(data)))


def test_policy_ordering_on_shortened_paper(shortened_paper):
    """Both MPC policies beat no control by a wide margin, and guidance is what buys it: CGC with
    full compliance beats CGC with none (flow control alone). CGC against NCGC is a near tie in
    this model (README, "CGC against NCGC") and is not asserted."""
    spec = shortened_paper
    acc = {}
    for name, eps in (("ngnc", 0.5), ("ncgc", 0.5), ("cgc", 0.5), ("cgc_eps0", 0.0), ("cgc_eps1", 1.0)):
        res = run_policy(spec, name.split("_")[0], compliance=eps, progress=False)
        acc[name] = res.summary()["avg_accumulation"]["total"]
    assert acc["ncgc"] < 0.9 * acc["ngnc"]
    assert acc["cgc"] < 0.9 * acc["ngnc"]
    assert acc["cgc_eps1"] < acc["cgc"] < acc["cgc_eps0"]
    assert acc["cgc_eps0"] <= acc["ngnc"] * 1.001  # the MPC never does worse than doing nothing here


def test_cost_to_go_by_hand():
    """One vehicle in a region leg: ATL / v(n); vehicles on an empty expressway: cells x L_s / V_f."""
    from mixflow.control.mpc import cost_to_go
    from mixflow.model.state import empty_state

    from .conftest import corridor_one_region

    spec = build(corridor_one_region())
    A = spec.arrays
    st = empty_state(spec, 1)
    lg = 0
    st.n[0, lg] = 1.0
    v = 10.0 * np.exp(-1.0 * 1.0 / 1000.0)
    assert cost_to_go(spec, st)[0] == pytest.approx(A.leg_atl[lg] / v)
    st = empty_state(spec, 1)
    y = [r.label for r in spec.routes].index("E")
    c = int(np.flatnonzero(A.c_route[0] == y)[0])
    st.K[0, 0, c] = 1e-6  # 2e-4 veh in cell 1 of 10 (200 m, 20 m/s): 10 cells x 10 s to go
    assert cost_to_go(spec, st)[0] == pytest.approx(1e-6 * 200.0 * 100.0, rel=1e-9)


def test_measurement_noise_is_seeded_and_changes_decisions():
    d = two_regions(horizon=1200.0)
    d["control"] = {"mpc": {**FAST, "measurement": {"noise_cv": 0.3}}}
    spec = build(d)
    a = run_policy(spec, "cgc", progress=False)
    b = run_policy(spec, "cgc", progress=False)
    np.testing.assert_array_equal(a.controls, b.controls)
    assert a.summary()["mpc"]["measurement"] == {"noise_cv": 0.3}
    perfect = run_policy(small(horizon=1200.0), "cgc", progress=False)
    assert not np.array_equal(a.controls, perfect.controls)
    assert a.conservation_error_veh < 1e-6  # the plant is untouched by what the controller misreads
