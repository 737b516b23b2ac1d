"""SUMO as the plant (mixflow.plants.sumo): the plant contract, exact bookkeeping, the actuators, the loop, the CLI.

Everything runs a short, light variant of the paper's case study (10-20 min, a fifth of its demand
and initial load) in SUMO's mesoscopic mode: a few seconds of SUMO per test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from mixflow.cli import main
from mixflow.model.records import record_layout
from mixflow.model.spec import compile_spec
from mixflow.plants.base import Observation, Plant
from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

from .conftest import PAPER, SUBPROCESS_ENV

SCALE = 0.2


def short_paper(horizon_s: float = 600.0, scale: float = SCALE) -> dict:
    d = scenario_to_dict(load_scenario(PAPER))
    d["simulation"]["horizon_s"] = horizon_s
    for dm in d["demand"]:
        dm["rate_veh_s"] *= scale
    for r in d["regions"]:
        r["initial_accumulation_veh"] *= scale
    return d


def _sumo_or_skip():
    pytest.importorskip("libsumo")
    from mixflow.plants.sumo import libsumo_missing

    why = libsumo_missing()
    if why is not None:
        pytest.skip(why)


@pytest.fixture(scope="module")
def spec():
    return compile_spec(parse_scenario(short_paper()))


@pytest.fixture(scope="module")
def plant(spec):
    """One SUMO child for the module (each test resets it); every traveller complies when guided."""
    _sumo_or_skip()
    from mixflow.plants.sumo import SumoPlant

    with SumoPlant(spec, seed=1, compliance=1.0) as p:
        yield p


def run(plant, controls, n_steps, *, guided=None, seed=1):
    spec = plant.spec
    plant.reset(seed=seed)
    g = np.zeros(len(spec.od_pairs), bool) if guided is None else guided
    plant.apply(np.asarray(controls, float), g)
    return plant.advance(n_steps)


def col(spec, name):
    return record_layout(spec)[1].index(name)


def test_plant_contract(plant, spec):
    assert isinstance(plant, Plant) and plant.name == "sumo"
    obs = plant.reset(seed=1)
    assert isinstance(obs, Observation) and obs.state is None and obs.step == 0
    nr = len(spec.region_names)
    assert obs.region_accumulation.shape == (nr,)
    assert obs.cell_density.shape == (len(spec.arrays.g_exp),)
    assert obs.onramp_density.shape == (len(spec.onramp_labels),)
    assert obs.offramp_density.shape == (len(spec.offramp_labels),)
    assert obs.origin_queue.shape == (len(spec.origin_nodes),)
    assert obs.route_travel_time_s.shape == (len(spec.routes),) and (obs.route_travel_time_s > 0).all()
    # t = 0 matches the model's initial state to the rounding (vehicles SUMO could not place yet wait)
    init = spec.initial["region_veh"]
    placed = obs.region_accumulation.sum() + obs.origin_queue.sum()
    assert abs(placed - init.sum()) <= nr
    assert np.all(obs.region_accumulation >= 0.95 * init)
    k0 = spec.initial["density_veh_m"][spec.arrays.g_exp]
    assert abs(obs.cell_density.sum() - k0.sum()) * 500 <= len(k0)
    assert obs.leg_accumulation.sum() == pytest.approx(obs.region_accumulation.sum())

    plant.apply(np.ones(spec.n_controls), np.zeros(len(spec.od_pairs), bool))
    recs = plant.advance(6)
    assert recs.shape == (6, len(record_layout(spec)[1])) and np.isfinite(recs).all()
    assert plant.step == 6 and plant.conservation_error_veh == 0
    more = plant.advance(spec.n_steps)  # clipped to the horizon
    assert len(more) == spec.n_steps - 6 and plant.advance(1).shape == (0, recs.shape[1])
    obs = plant.observe()
    assert obs.step == spec.n_steps and obs.time_s == spec.n_steps * 10
    assert set(obs.flows) == {"region_M", "region_F", "boundary_flow", "onramp_flow", "exp_out", "counts"}
    cum = obs.flows["counts"]  # the loop detectors' counts since the reset: the records' flows summed
    all_recs = np.concatenate([recs, more])
    g = record_layout(spec)[0]
    np.testing.assert_array_equal(cum["boundary"], np.round(all_recs[:, g["boundary_flow"]].sum(0) * 10))
    np.testing.assert_array_equal(cum["onramp_out"], np.round(all_recs[:, g["onramp_flow"]].sum(0) * 10))
    assert cum["offramp_out"].sum() > 0 and cum["onramp_in"].sum() > 0
    # densities in veh/km, as the model records them: summed over a direction's cells times their length
    # they are the direction's vehicles
    A = spec.arrays
    for e, name in enumerate(spec.expressway_names):
        cells = [c for c in range(len(A.g_exp)) if A.g_exp[c] == e]
        on_cells = all_recs[:, g["density"]][:, cells].sum(1) * float(A.e_ls[e]) / 1000.0
        np.testing.assert_allclose(on_cells, all_recs[:, col(spec, f"acc_{name}")], rtol=1e-12)
    assert obs.leg_accumulation.sum() == pytest.approx(obs.region_accumulation.sum())
    assert np.all(all_recs[:, col(spec, "conservation_error_veh")] == 0)
    assert all_recs[:, col(spec, "tts_veh_s")].min() > 0
    s = plant.stats()["sumo"]
    assert s["trips_completed"] > 0 and s["conservation_error_veh"] == 0 and s["mode"] == "meso"
    assert s["vehicles_generated"] == s["trips_completed"] + s["in_network_at_end"] + s["never_inserted"]


def test_same_seed_same_records(plant, spec):
    ones = np.ones(spec.n_controls)
    a = run(plant, ones, 30, seed=7)
    b = run(plant, ones, 30, seed=7)
    c = run(plant, ones, 30, seed=8)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_closed_meter_lets_no_vehicle_onto_the_mainline(plant, spec):
    c = np.ones(spec.n_controls)
    j = spec.control_labels.index("eta[SR1:E12]")
    c[j] = 0.0
    recs = run(plant, c, spec.n_steps)
    g, cols, _ = record_layout(spec)
    assert np.all(recs[:, cols.index("onramp_SR1:E12")] == 0)
    assert recs[:, cols.index("onramp_SR2:E21")].sum() > 0  # an open meter lets them through
    assert recs[:, cols.index("F_SR1")].sum() > 0  # vehicles did enter SR1's ramps
    obs = plant.observe()
    o = spec.onramp_labels.index("SR1:E12")
    assert obs.onramp_density[o] * spec.arrays.e_lr[0] >= 5  # and queue behind the red meter


def test_closed_gate_stops_crossings_that_way(plant, spec):
    c = np.ones(spec.n_controls)
    c[spec.control_labels.index("u[SR1:SR2]")] = 0.0
    recs = run(plant, c, spec.n_steps)
    _, cols, _ = record_layout(spec)
    assert np.all(recs[:, cols.index("boundary_SR1:SR2")] == 0)
    assert recs[:, cols.index("boundary_SR2:SR1")].sum() > 0


def test_full_guidance_sends_compliant_travellers_on_the_first_route(plant, spec):
    c = np.ones(spec.n_controls)  # guidance variables 1: every share on each OD pair's first route
    run(plant, c, 30, guided=np.ones(len(spec.od_pairs), bool))
    by_route = plant.stats()["sumo"]["departures_by_route"]
    alt = [routes for routes in spec.od_route_index if len(routes) > 1]
    assert alt
    for routes in alt:
        assert all(by_route[spec.routes[y].label] == 0 for y in routes[1:])
    assert sum(by_route[spec.routes[routes[0]].label] for routes in alt) > 0


def test_ngnc_closed_loop():
    _sumo_or_skip()
    from mixflow.loop import run_policy
    from mixflow.plants.sumo import SumoPlant

    spec = compile_spec(parse_scenario(short_paper(horizon_s=1200.0)))
    with SumoPlant(spec, seed=2) as p:
        pid = p._remote.pid
        res = run_policy(spec, "ngnc", plant=p, progress=False)
    with pytest.raises(ProcessLookupError):  # closing the plant ended SUMO's process
        os.kill(pid, 0)
    assert res.plant == "sumo" and res.records.shape[0] == spec.n_steps
    assert res.conservation_error_veh == 0
    s = res.summary()
    assert s["plant"] == "sumo" and s["sumo"]["trips_completed"] > 0 and s["sumo"]["conservation_error_veh"] == 0


def test_micro_places_the_initial_state_and_conserves():
    _sumo_or_skip()
    from mixflow.plants.sumo import SumoPlant

    spec = compile_spec(parse_scenario(short_paper(horizon_s=120.0)))
    with SumoPlant(spec, mode="micro", seed=4) as p:
        obs = p.reset()
        assert np.array_equal(obs.region_accumulation, np.round(spec.initial["region_veh"]))
        assert obs.origin_queue.sum() == 0
        p.apply(np.ones(spec.n_controls), np.zeros(len(spec.od_pairs), bool))
        recs = p.advance(spec.n_steps)
        assert np.isfinite(recs).all() and p.conservation_error_veh == 0
        assert p.stats()["sumo"]["mode"] == "micro"


def _short_file(tmp_path, horizon_s=600.0):
    path = tmp_path / "short.toml"
    path.write_bytes(tomli_w.dumps(short_paper(horizon_s=horizon_s)).encode())
    return path


def test_cli_run_on_sumo(tmp_path, capsys):
    _sumo_or_skip()
    out = tmp_path / "out"
    rc = main(
        ["run", str(_short_file(tmp_path)), "--policy", "ngnc", "--plant", "sumo", "--seed", "3"]
        + ["--out", str(out), "--no-plots", "--no-progress"]
    )
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "sumo" and s["conservation_error_veh"] == 0
    for k in ("teleports", "never_inserted", "trips_completed", "conservation_error_veh", "vehicles_generated"):
        assert k in s["sumo"], k
    assert s["sumo"]["seed"] == 3 and s["sumo"]["mode"] == "meso" and s["sumo"]["trips_completed"] > 0
    assert "SUMO (meso, seed 3)" in capsys.readouterr().out


@pytest.mark.parametrize("estimator", ["detector"])  # "measured", the default, runs in the reproduce test below
def test_cli_mpc_closed_loop_on_sumo(tmp_path, capsys, estimator):
    """CGC planned on the model, applied to SUMO, its state estimated from SUMO's measurements."""
    _sumo_or_skip()
    out = tmp_path / "out"
    rc = main(
        ["run", str(_short_file(tmp_path)), "--policy", "cgc", "--plant", "sumo", "--seed", "1"]
        + ["--estimator", estimator, "--out", str(out), "--no-plots", "--no-progress"]
    )
    assert rc == 0, capsys.readouterr().err
    s = json.loads((out / "summary.json").read_text())
    assert s["plant"] == "sumo" and s["conservation_error_veh"] == 0 and s["sumo"]["trips_completed"] > 0
    assert s["mpc"]["estimator"] == estimator and s["mpc"]["decisions"] == 10  # 600 s, one decision a minute
    if estimator == "detector":  # the count balance, checked against SUMO's own counts it does not use
        assert 0.0 <= s["mpc"]["estimation"]["region_accumulation_mean_rel_error"] < 0.5


def test_cli_controller_model_must_be_the_same_network(tmp_path, capsys):
    from .conftest import CORRIDOR

    rc = main(
        ["run", str(_short_file(tmp_path)), "--policy", "cgc", "--controller-model", str(CORRIDOR)]
        + ["--out", str(tmp_path / "out"), "--no-progress"]
    )
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().count("\n") == 0 and "--controller-model" in err and "differ" in err, err


# --------------------------------------------------------------------------- without SUMO


def test_cli_without_sumo_is_one_line(tmp_path, capsys, monkeypatch):
    import mixflow.plants.sumo.plant as ps  # (where SumoPlant looks it up)

    monkeypatch.setattr(ps, "libsumo_missing", lambda: "SUMO is not installed: install the optional extra")
    out = tmp_path / "out"
    rc = main(["run", str(_short_file(tmp_path)), "--plant", "sumo", "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().count("\n") == 0 and "SUMO is not installed" in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(
    "argv, words",
    [
        (["--estimator", "detector"], ["--estimator", "--plant sumo"]),
        (["--policy", "ngnc", "--controller-model", "x.toml"], ["--controller-model", "cgc", "perimeter"]),
        (["--sumo-mode", "micro"], ["--sumo-mode", "--plant sumo"]),
    ],
)
def test_cli_refuses_what_the_sumo_plant_cannot_do(tmp_path, capsys, argv, words):
    rc = main(["run", str(_short_file(tmp_path)), *argv, "--out", str(tmp_path / "out"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().count("\n") == 0, err
    for w in words:
        assert w in err


def test_reproduce_on_sumo_quick_and_resumed(sumo_study_quick, tmp_path):
    """The README's `mixflow reproduce --plant sumo ... --quick` (tests/shared.py), with perimeter and CGC
    drivers of instantaneous and experienced route times: each policy in SUMO beside the model plant (CGC with
    the calibrated controller's model and the MPC's state measured in SUMO, and PI perimeter control); a rerun
    redoes nothing."""
    from .shared import copy_of

    q = sumo_study_quick
    assert q["returncode"] == 0, q["stderr"][-3000:]
    argv, out = q["argv"], Path(q["out"])
    assert argv[argv.index("--controller-model") + 1] == "scenarios/paper-sumo-meso.toml"
    s = json.loads((out / "summaries.json").read_text())
    on_sumo = {f"sumo-{p}-{rc}-s0" for p in ("perimeter", "cgc") for rc in ("instantaneous", "experienced")}
    assert set(s) == {"model-perimeter", "model-cgc"} | on_sumo  # --quick: one seed
    assert all(s[k]["conservation_error_veh"] == 0 for k in on_sumo)  # counted
    assert {s[k]["sumo"]["route_choice"] for k in on_sumo} == {"instantaneous", "experienced"}
    assert all(abs(s[k]["conservation_error_veh"]) < 1e-6 for k in ("model-perimeter", "model-cgc"))  # floating point
    cgc = s["sumo-cgc-experienced-s0"]
    assert cgc["plant"] == "sumo" and cgc["mpc"]["estimator"] == "measured"
    assert cgc["mpc"]["decisions"] == 15  # --quick: 15 minutes
    md = (out / "sumo-tables.md").read_text()
    assert "| cgc | SUMO (mean) |" in md and "## On the model plant" in md and (out / "sumo_accumulation.png").exists()
    assert "| cgc | experienced |" in md and "## Drivers with instantaneous route times" in md
    assert "No NGNC run: no baseline." in md
    assert (
        not (out / "INCOMPLETE").exists()
        and "sumo-tables.md" in json.loads((out / "manifest.json").read_text())["files"]
    )
    folder = copy_of(q["folder"], tmp_path / "copy")

    def again(*extra):
        return subprocess.run(
            [sys.executable, "-m", "mixflow.cli", *argv, *extra],
            cwd=folder, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=300,
        )  # fmt: skip

    rerun = again()
    assert rerun.returncode == 0 and "0 runs to do, 6 finished before" in rerun.stdout, rerun.stderr[-3000:]
    bad = again("--route-choices", "experienced,ideal")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1, bad.stderr
    assert "--route-choices: unknown route choice 'ideal'" in bad.stderr


# --------------------------------------------------------------------------- route choice, actuators that hold


def _variant(scale, horizon_s, **sumo):
    d = short_paper(horizon_s, scale)
    d.setdefault("plant", {}).setdefault("sumo", {}).update(sumo)
    return compile_spec(parse_scenario(d))


def _counts(spec, rec, prefix):
    cols = record_layout(spec)[1]
    return rec[:, [i for i, n in enumerate(cols) if n.startswith(prefix)]].sum(axis=0) * float(spec.arrays.ts)


@pytest.fixture(scope="module")
def jammed():
    """The paper's full demand with every gate and meter red: the network locks up. Meso for 20 min with the
    actuators holding (the default: SUMO teleports nobody in meso) and without (SUMO's 300 s teleports); micro
    for 1 min with them holding and teleports after 20 s elsewhere (some 250 of them, 3,340 vehicles held: each
    held three times as long as SUMO lets a stuck vehicle wait elsewhere)."""
    _sumo_or_skip()
    from mixflow.plants.sumo import SumoPlant

    out = {}
    for key, mode, horizon, sumo in (
        ("meso", "meso", 1200.0, {}),
        ("meso, leaking", "meso", 1200.0, {"actuators_hold": False}),
        ("micro", "micro", 60.0, {"time_to_teleport_s": 20.0}),
    ):
        spec = _variant(1.0, horizon, **sumo)
        c = np.ones(spec.n_controls)
        c[spec.control_slices()["metering"]] = 0.0
        c[spec.control_slices()["perimeter"]] = 0.0
        with SumoPlant(spec, mode=mode, seed=0) as p:
            out[key] = (spec, run(p, c, spec.n_steps, seed=0), p.stats()["sumo"])
    return out


def _crossings(spec, rec):
    return _counts(spec, rec, "onramp_").sum() + _counts(spec, rec, "boundary_").sum()


def test_a_red_meter_and_a_red_gate_pass_nobody_in_a_gridlock(jammed):
    """Not one vehicle onto the mainline past a red meter or across a red gate, in meso and in micro; in micro
    SUMO still teleports vehicles stuck elsewhere (the held ones are of a type it never teleports), reported by
    place, none at a ramp."""
    for key in ("meso", "micro"):
        spec, rec, st = jammed[key]
        assert _crossings(spec, rec) == 0 and st["conservation_error_veh"] == 0, key
        assert st["actuators_hold"] and (st["held_at_actuators_max"] > 0) == (key == "micro"), key
    assert jammed["meso"][2]["teleports"] == 0 and jammed["meso"][2]["time_to_teleport_s"] == -1
    st = jammed["micro"][2]
    assert st["teleports"] > 0 and sum(st["teleports_by_place"].values()) == st["teleports"], st
    assert not [p for p in st["teleports_by_place"] if p.startswith("onramp")], st["teleports_by_place"]


def test_without_holding_sumo_teleports_vehicles_past_red_actuators(jammed):
    """actuators_hold = false with SUMO's 300 s teleports: vehicles stuck at a red meter or gate jump past it
    (why the default holds), and SUMO's log says where the teleports started, in meso too."""
    spec, rec, st = jammed["meso, leaking"]
    assert st["teleports"] > 0 and _crossings(spec, rec) > 0 and st["conservation_error_veh"] == 0
    assert [p for p in st["teleports_by_place"] if p.startswith("onramp")], st["teleports_by_place"]


def test_a_meter_releases_one_vehicle_per_lane_per_green():
    """meter = "one_per_green" at eta = 0.2 of a 3000 veh/h two-lane ramp: 300 veh/h per lane, one 2 s green
    every 12 s; a saturated ramp releases at most one vehicle per lane per green, and most greens one."""
    _sumo_or_skip()
    from mixflow.plants.sumo import SumoPlant

    spec = _variant(1.0, 1200.0, meter="one_per_green")
    c = np.ones(spec.n_controls)
    c[spec.control_slices()["metering"]] = 0.2
    with SumoPlant(spec, seed=0) as p:
        rec = run(p, c, spec.n_steps, seed=0)
    cap_h = float(spec.arrays.e_c2[0]) * 3600.0
    lanes = max(1, int(cap_h / 2000.0 + 0.5))
    cycle = round(3600.0 / (0.2 * cap_h / lanes))
    assert (cap_h, lanes, cycle) == (3000.0, 2, 12)
    greens = 1200.0 / cycle
    released = _counts(spec, rec, "onramp_")
    saturated = released[:3]  # (SR1:E21's ramp sees less demand than it could release)
    assert np.all(released <= greens * lanes + lanes) and np.all(saturated >= 0.5 * greens * lanes), released


def test_route_choice_sumo_reroutes_the_drivers_and_holds_the_guided_ones_to_their_route():
    """route_choice = "sumo": SUMO's rerouting device changes unguided drivers' routes as the network loads. A
    traveller who complies with guidance keeps the guided route: with ``guided_route = "fixed"`` on its street
    path (the vehicle type without the device), so with every guided traveller complying only the drivers of OD
    pairs with one route (whom guidance cannot address) are rerouted; with ``"via"`` (the default) SUMO reroutes
    it too, through its route's boundary links and ramps (via edges), so it changes streets but never its route."""
    _sumo_or_skip()
    from mixflow.plants.sumo import SumoPlant

    stats = {}
    for name, compliance, extra in (("free", 0.0, {}), ("fixed", 1.0, {"guided_route": "fixed"}), ("via", 1.0, {})):
        spec = _variant(0.4, 1200.0, route_choice="sumo", reroute_period_s=30.0, **extra)
        every = np.ones(len(spec.od_pairs), bool)
        with SumoPlant(spec, seed=0, compliance=compliance) as p:
            run(p, np.ones(spec.n_controls), spec.n_steps, guided=every, seed=0)
            stats[name] = p.stats()["sumo"]
    free, fixed, via = stats["free"], stats["fixed"], stats["via"]
    assert free["route_choice"] == "sumo" and free["rerouted"] > 0 and free["conservation_error_veh"] == 0
    assert (fixed["guided_route"], via["guided_route"]) == ("fixed", "via")
    assert fixed["vehicles_generated"] == free["vehicles_generated"] == via["vehicles_generated"]
    assert fixed["rerouted"] < free["rerouted"] and fixed["rerouted"] < via["rerouted"]
    assert fixed["guided_left_route"] == 0 and via["guided_left_route"] == 0
    assert via["conservation_error_veh"] == 0


def test_experienced_route_choice_is_the_edges_estimate_until_it_has_trips():
    """route_choice = "experienced" with a sample no trip count reaches is the instantaneous run, bit for bit
    (same trips, same draws); with its default sample its route times part from the edges' once trips end."""
    _sumo_or_skip()
    from mixflow.plants.sumo import SumoPlant

    recs, times = {}, {}
    for name, extra in (
        ("instantaneous", {"route_choice": "instantaneous"}),
        ("never", {"route_choice": "experienced", "experienced_min_trips": 1_000_000}),
        ("experienced", {"route_choice": "experienced", "experienced_min_trips": 3, "experienced_window_s": 300.0}),
    ):
        spec = _variant(0.4, 900.0, **extra)
        with SumoPlant(spec, seed=0) as p:
            recs[name] = run(p, np.ones(spec.n_controls), spec.n_steps, seed=0)
            times[name] = p.observe().route_travel_time_s
    np.testing.assert_array_equal(recs["never"], recs["instantaneous"])
    np.testing.assert_array_equal(times["never"], times["instantaneous"])
    assert not np.allclose(times["experienced"], times["instantaneous"])


def test_more_teleports_than_the_scenario_allows_fail_the_run_in_one_line(tmp_path, capsys):
    _sumo_or_skip()
    d = short_paper(1800.0, 1.0)
    d["plant"] = {"sumo": {"max_teleports": 0, "time_to_teleport_s": 60.0, "actuators_hold": False}}
    d["fixed_control"] = {"metering": {x: 0.0 for x in ("SR1:E12", "SR2:E12", "SR2:E21", "SR1:E21")}}
    p = tmp_path / "t.toml"
    p.write_text(tomli_w.dumps(d))
    rc = main(["run", str(p), "--plant", "sumo", "--policy", "fixed", "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and "\n" not in err and "more than [plant.sumo] max_teleports = 0: the run fails" in err, err
    assert not (tmp_path / "o").exists()
