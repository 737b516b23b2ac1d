"""The controller's model calibrated to a scenario's SUMO network (mixflow.calibration.plant, calibrate --network)."""

from __future__ import annotations

import importlib.util
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from mixflow.calibration.plant import PlantCalibrationOptions, _fit, _peaks, measured_peak, nrmse
from mixflow.calibration.stats import mfd_speed
from mixflow.cli import main
from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict
from mixflow.scenario.edit import scale_demand_and_initial

from .conftest import PAPER, sumo_or_skip


def test_nrmse_by_hand():
    # errors 1, -1, 0, 0 -> RMSE sqrt(2/4); SUMO's mean 10
    assert nrmse([11, 9, 10, 10], [10, 10, 10, 10]) == pytest.approx(np.sqrt(0.5) / 10, rel=1e-12)
    assert nrmse([0, 0], [0, 0]) == 0.0


def test_scale_demand_and_initial_scales_demand_and_initial_load_only():
    d = scenario_to_dict(load_scenario(PAPER))
    s = scale_demand_and_initial(d, 0.5, horizon_s=1800.0)
    assert [x["rate_veh_s"] * 2 for x in s["demand"]] == pytest.approx([x["rate_veh_s"] for x in d["demand"]])
    assert [r["initial_accumulation_veh"] for r in s["regions"]] == [3000.0, 1500.0]
    assert s["simulation"]["horizon_s"] == 1800.0 and d["simulation"]["horizon_s"] == 10800
    assert s["regions"][0]["critical_accumulation_veh"] == d["regions"][0]["critical_accumulation_veh"]
    parse_scenario(s)  # still a valid scenario


def _synthetic_run(vf, xi, gamma, ncr, rng, speed=None):
    """A fake SUMO run's measurements: accumulations over a peak, split over the legs 70/30 (SR1) and 50/50
    (SR2), completions from eqs. (13)-(18) (or ``speed(n)`` in place of eq. (13)) with the legs' lengths, with 2%
    noise."""
    n = np.repeat(np.concatenate([np.linspace(50, 9000, 60), np.linspace(9000, 50, 60)]), 6)  # 6 steps per T_c
    nn = np.stack([n, 0.6 * n], axis=1)
    legs = ["interior_interior", "interior_boundary", "boundary_interior", "interior_interior"]
    L = np.array([2000.0, 1500.0, 2083.0, 2100.0])  # SR2's boundary_interior: too few legs, the scenario's 2083
    leg_acc = np.stack([0.7 * nn[:, 0], 0.3 * nn[:, 0], 0.5 * nn[:, 1], 0.5 * nn[:, 1]], axis=1)
    v = (mfd_speed(nn, vf, xi, gamma, ncr) if speed is None else speed(nn)) * (1 + 0.02 * rng.standard_normal(nn.shape))
    G = np.stack([v[:, 0] * (leg_acc[:, :2] / L[:2]).sum(1), v[:, 1] * (leg_acc[:, 2:] / L[2:]).sum(1)], axis=1)
    return {
        "region_acc": nn.tolist(),
        "region_G": G.tolist(),
        "leg_acc": leg_acc.tolist(),
        "production_veh_m_s": (nn * v).tolist(),
        "leg_key": legs,
        "leg_region": [0, 0, 1, 1],
        "leg_distance_m": [2000.0 * 300, 1500.0 * 100, 1800.0 * 10, 2100.0 * 80],
        "leg_completions": [300, 100, 10, 80],
    }


def test_the_measured_peak_is_the_bin_of_the_largest_mean_production():
    """Hand-made points: bins of 100 veh; a bin needs 5 points; its production is the mean of n v_G over its points
    (not the best point), its accumulation their mean."""
    n = np.array([150.0] * 5 + [250.0] * 4 + [260.0] + [990.0] * 2)
    v = np.array([10.0] * 5 + [10.0] * 4 + [5.0] + [100.0] * 2)  # the 900s bin has the best points but only 2
    prod, acc, k = measured_peak(n, v)
    assert k == 5 and acc == pytest.approx((4 * 250 + 260) / 5)
    assert prod == pytest.approx((4 * 2500 + 1300) / 5)  # 2260 > the 100s bin's 1500
    assert measured_peak(n[:4], v[:4]) is None and measured_peak(np.array([]), np.array([])) is None


def test_the_scenarios_peak_is_eq13s_maximum():
    """The paper's regions: n* = n_cr / xi (gamma = 1) = 4650 / 1.286 = 3615.9 veh, P(n*) = n* v_f e^(-1) =
    11,972 veh m/s (the paper's 12,000); the measured peak is compared with it."""
    data = scenario_to_dict(load_scenario(PAPER))
    fit = {"mfd": {r["name"]: {"production_peak_veh_m_s": 1.0, "production_peak_accumulation_veh": 2.0}
                   for r in data["regions"]}}  # fmt: skip
    pts = {"SR1": (np.full(5, 2000.0), np.full(5, 3.0)), "SR2": (np.array([1.0]), np.array([1.0]))}
    pk = _peaks(data, fit, pts)
    sc = pk["SR1"]["scenario"]
    assert sc["accumulation_veh"] == pytest.approx(4650 / 1.286) and sc["production_veh_m_s"] == pytest.approx(
        4650 / 1.286 * 9.0 * np.exp(-1.0)
    )
    assert pk["SR1"]["measured"] == {"production_veh_m_s": 6000.0, "accumulation_veh": 2000.0, "points": 5}
    assert pk["SR1"]["measured_over_scenario"]["production"] == pytest.approx(6000.0 / sc["production_veh_m_s"])
    assert "measured" not in pk["SR2"] and pk["SR2"]["fitted"]["production_veh_m_s"] == 1.0


def test_fit_recovers_eq13_and_averages_trip_lengths():
    rng = np.random.default_rng(3)
    d = scenario_to_dict(load_scenario(PAPER))  # xi = 1.286, gamma = 1
    runs = [_synthetic_run(10.0, 1.286, 1.0, 3000.0, rng) for _ in range(2)]
    fit = _fit(d, runs, PlantCalibrationOptions(scenario=PAPER, out=".", min_legs=50))
    free = _fit(d, runs, PlantCalibrationOptions(scenario=PAPER, out=".", min_legs=50, free_shape=True))
    for name in ("SR1", "SR2"):
        for key in ("mfd", "mfd_space_mean_speed"):  # from the completions, and from the speeds
            f = fit[key][name]  # the scenario's xi and gamma kept, v_f and n_cr fitted
            assert (f["xi"], f["gamma"]) == (1.286, 1.0)
            assert f["free_flow_speed_m_s"] == pytest.approx(10.0, rel=0.02), (key, name)
            assert f["critical_accumulation_veh"] == pytest.approx(3000.0, rel=0.03), (key, name)
        f = free["mfd"][name]  # gamma fitted too, n_cr pinned to the production peak (xi = 1 / gamma)
        assert f["gamma"] == pytest.approx(1.0, rel=0.05)
        assert f["production_peak_accumulation_veh"] == pytest.approx(3000.0 / 1.286, rel=0.05)
    tl = fit["trip_lengths_m"]
    assert tl["SR1"]["interior_interior"]["measured_m"] == pytest.approx(2000.0)  # (2000 * 600) / 600
    assert tl["SR1"]["interior_boundary"]["measured_m"] == pytest.approx(1500.0)
    assert tl["SR2"]["interior_interior"]["measured_m"] == pytest.approx(2100.0)
    row = tl["SR2"]["boundary_interior"]  # 20 legs ended: fewer than 50, the scenario's value stays
    assert "measured_m" not in row and row["legs_ended"] == 20 and "fewer than 50" in row["kept"]
    assert row["scenario_m"] == 2083


def test_fit_recovers_a_trapezoid_and_writes_a_valid_scenario_with_it():
    """Completions from a flat-topped MFD (free flow to 1,500 veh, level to 4,000, falling to 0 at 16,000): the
    trapezoid's fit recovers it; the calibrated scenario has it in place of eq. (13), and is valid."""
    from mixflow.calibration.plant import _calibrated
    from mixflow.model.equations import trapezoid_speed

    rng = np.random.default_rng(4)
    d = scenario_to_dict(load_scenario(PAPER))  # n_max 13,000: n_jam must lie above it
    truth = (10.0, 1500.0, 4000.0, 16000.0)
    runs = [_synthetic_run(0, 0, 0, 0, rng, speed=lambda n: trapezoid_speed(n, *truth)) for _ in range(2)]
    fit = _fit(d, runs, PlantCalibrationOptions(scenario=PAPER, out=".", min_legs=50, mfd_shape="trapezoid"))
    for name in ("SR1", "SR2"):  # SR2's accumulations reach 5,400 vehicles, SR1's 9,000
        f = fit["mfd"][name]
        assert f["shape"] == "trapezoid" and f["xi"] is None
        got = (f["free_flow_speed_m_s"], f["critical_accumulation_veh"], f["plateau_end_veh"])
        np.testing.assert_allclose(got, truth[:3], rtol=0.03, err_msg=name)
        assert f["jam_accumulation_veh"] == pytest.approx(truth[3], rel=0.1 if name == "SR1" else 0.3), name
        assert f["production_peak_veh_m_s"] == pytest.approx(f["free_flow_speed_m_s"] * f["critical_accumulation_veh"])
        assert f["r2"] > 0.95
    cal = _calibrated(d, fit)
    for r in cal["regions"]:
        assert r["mfd_shape"] == "trapezoid" and "xi" not in r and "gamma" not in r
        assert r["jam_accumulation_veh"] > r["max_accumulation_veh"]
    sc = parse_scenario(cal)
    assert [r.mfd_shape for r in sc.regions] == ["trapezoid", "trapezoid"]


def test_a_trapezoid_scenario_is_calibrated_as_one_unless_told_otherwise():
    """Without --mfd-shape each region keeps its own MFD (a trapezoid stays one, with n_cr below n_max); eq. (13)'s
    options or --mfd-shape exponential fit eq. (13), and the Section III-C writer turns a trapezoid region into a
    valid eq. (13) one."""
    from mixflow.calibration.plant import _calibrated
    from mixflow.calibration.stats import calibrated_scenario
    from mixflow.model.equations import trapezoid_speed

    rng = np.random.default_rng(5)
    d = scenario_to_dict(load_scenario(PAPER.parent / "paper-sumo-design-trapezoid.toml"))
    runs = [_synthetic_run(0, 0, 0, 0, rng, speed=lambda n: trapezoid_speed(n, 10.0, 1500.0, 4000.0, 16000.0))]
    own = _fit(d, runs, PlantCalibrationOptions(scenario=PAPER, out=".", min_legs=50))
    assert {f["shape"] for f in own["mfd"].values()} == {"trapezoid"}
    cal = _calibrated(d, own)
    assert all(r["critical_accumulation_veh"] < r["max_accumulation_veh"] for r in cal["regions"])
    parse_scenario(cal)
    told = _fit(d, runs, PlantCalibrationOptions(scenario=PAPER, out=".", min_legs=50, mfd_shape="exponential"))
    assert all("shape" not in f and f["xi"] == 1.0 for f in told["mfd"].values())  # (the region's xi: none, 1.0)
    fit = {"trip_lengths_m": {}, "mfd": {"free_flow_speed_m_s": 9.0, "xi": 1.286, "gamma": 1.0,
                                          "critical_accumulation_veh": 4650.0}}  # fmt: skip
    out, _ = calibrated_scenario(d, fit)
    assert all("mfd_shape" not in r and "plateau_end_veh" not in r for r in out["regions"])
    parse_scenario(out)


def test_calibrate_network_refuses_section_iii_options(tmp_path, capsys):
    rc = main(["calibrate", "--network", str(PAPER), "--shares", "0.1", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    if "SUMO" in err and "install" in err:
        pytest.skip("no SUMO")
    assert rc == 2 and err.strip().count("\n") == 0 and "--shares" in err and "--network" in err, err
    rc = main(["calibrate", "--scales", "0.5", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "--scales: only with --network" in err, err
    rc = main(["calibrate", "--speeds", "fit", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2 and "--speeds: only with --network" in err, err


def _manifest(folder) -> dict:
    """manifest.json, checked to list exactly the files the folder holds, read from disk."""
    man = json.loads((folder / "manifest.json").read_text())
    assert set(man["files"]) | {"manifest.json"} == {
        p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()
    }
    return man


def test_calibrate_network_end_to_end(network_calibration_quick, tmp_path, capsys):
    """The README's ``calibrate --network ... --quick`` (tests/shared.py; short SUMO runs of the paper's network,
    one fitting scale): a valid calibrated scenario, the fit per region, the NRMSE file, and a rerun that reuses
    the finished runs."""
    from .shared import copy_of

    q = network_calibration_quick
    assert q["returncode"] == 0, q["stderr"][-3000:]
    argv, folder, printed = q["argv"], Path(q["folder"]), q["stdout"]
    out = Path(q["out"])
    target = folder / argv[argv.index("--as") + 1]  # inside out/
    cal = json.loads((out / "calibration.json").read_text())
    cmp = json.loads((out / "model_vs_sumo.json").read_text())
    assert set(cmp["nrmse"]) == {"SR1", "SR2", "E12", "E21"}
    for name, pk in cal["mfd_peak"].items():  # SUMO's production peak beside the scenario's, printed too
        sc = pk["scenario"]
        tail = f"({sc['production_veh_m_s']:.0f} veh m/s at {sc['accumulation_veh']:.0f} veh)"
        if "measured" in pk:  # (a 15-minute run may leave no 100-vehicle bin with 5 control steps)
            m = pk["measured"]
            assert 0 < m["production_veh_m_s"] and m["points"] >= 5, pk
            assert f"  {name}: {m['production_veh_m_s']:.0f} veh m/s at {m['accumulation_veh']:.0f} veh" in printed
        else:
            assert f"  {name}: too few points {tail}" in printed
    assert all(np.isfinite(v) and v >= 0 for v in cmp["nrmse"].values())
    assert all(r["conservation_error_veh"] == 0 for r in cal["runs"])
    sc = load_scenario(target)  # valid, and carries the fit
    for r in sc.regions:
        assert r.critical_accumulation_veh == pytest.approx(cal["mfd"][r.name]["critical_accumulation_veh"], abs=0.1)
        tl = cal["trip_lengths_m"][r.name]["interior_interior"]
        assert r.trip_lengths_m.interior_interior == pytest.approx(tl["measured_m"], abs=0.1)
        assert 1000 < tl["measured_m"] < 4000  # a trip across a 2 km x 2 km grid
    assert not (out / "INCOMPLETE").exists() and target.name in json.loads((out / "manifest.json").read_text())["files"]
    for f in ("mfd_fit.png", "model_vs_sumo.png"):
        assert (out / f).stat().st_size > 0
    man = _manifest(out)  # every file, the runs' too, and the command
    runs = {f"runs/{n}/{f}" for n in ("fit-x0.45", "holdout-x0.4") for f in ("summary.json", "records.npz")}
    assert runs | {"calibration.json", "model_vs_sumo.json"} <= set(man["files"])
    assert man["command"] == "mixflow " + " ".join(argv) and man["runs"] == ["fit-x0.45", "holdout-x0.4"]
    (line,) = [x for x in printed.splitlines() if x.startswith("wrote ")]  # wrote DIR/NAME.toml and DIR/: ...
    rel = argv[argv.index("--out") + 1]
    named = line.split(f"{rel}/: ", 1)[1].split(", ")
    assert line.startswith(f"wrote {argv[argv.index('--as') + 1]} and ") and named[-1] == "manifest.json"
    assert {p.name for p in out.iterdir() if p.is_file()} - {target.name} <= set(named)
    assert "runs/ (2 runs)" in named
    # the reruns change the folder: on a copy, the paths made absolute
    out = copy_of(folder, tmp_path / "copy") / rel
    argv = [str(folder / a) if a == "scenarios/paper.toml" else a for a in argv]
    argv[argv.index("--out") + 1], argv[argv.index("--as") + 1] = str(out), str(out / target.name)
    (out / "runs" / "fit-x9.json").write_text("{}")  # a file the folder holds now: the rerun lists it
    # the run store keeps every series the fit and the comparison read: the held-out run's accumulations are
    # what model_vs_sumo.json's SUMO means were computed from
    from mixflow.experiments.runs import RunStore

    held = RunStore(out).arrays("holdout-x0.4")
    assert held["region_acc"].shape == (held["records"].shape[0], 2) and held["leg_acc"].shape[0] > 0
    assert cmp["mean_sumo"]["SR1"] == pytest.approx(float(held["region_acc"][:, 0].mean()))
    rc = main(argv)
    assert rc == 0 and printed.count("done before") == 0 and capsys.readouterr().out.count("done before, kept") == 2
    assert "runs/fit-x9.json" in _manifest(out)["files"]
    # two SUMO seeds per held-out scale: one run more (the first kept), each held-out run compared, the worst
    # per region and expressway, and the first one's comparison at the top as before
    assert main([*argv, "--holdout-seeds", "2"]) == 0
    assert capsys.readouterr().out.count("done before, kept") == 2
    two = json.loads((out / "model_vs_sumo.json").read_text())
    assert [(h["scale"], h["seed"]) for h in two["held_out"]] == [(0.4, 1000), (0.4, 1001)]  # (--seed 0)
    assert two["nrmse"] == two["held_out"][0]["nrmse"] == cmp["nrmse"] and two["holdout"]["seed"] == 1000
    assert two["held_out"][0]["mean_sumo"] != two["held_out"][1]["mean_sumo"]  # another SUMO seed, another run
    assert two["nrmse_worst"] == {n: max(h["nrmse"][n] for h in two["held_out"]) for n in cmp["nrmse"]}
    assert (out / "runs" / "holdout-x0.4-s1001" / "summary.json").exists()
    for h in two["held_out"]:  # SUMO's own fluctuation, against its 5-minute mean: what no model removes
        assert set(h["nrmse_noise_floor"]) == set(cmp["nrmse"]) and all(
            0 < v < 0.5 for v in h["nrmse_noise_floor"].values()
        )
    # --speeds fit: the same runs, the expressways' speeds fitted as well (recovering known ones: the test below)
    assert main([*argv, "--speeds", "fit"]) == 0
    printed_fit = capsys.readouterr().out
    sp = json.loads((out / "calibration.json").read_text())["expressway_speeds"]
    for name in ("E12", "E21"):
        m = sp[name]["mainline_kmh"]
        assert m["scenario"] == 80.0 and 40.0 <= m["fitted"] <= 160.0 and sp[name]["free_flow_share"] > 0
        assert f"  {name}: mainline {m['fitted']:.1f} km/h (80), ramps" in printed_fit
    fitted = load_scenario(out / target.name)
    assert [e.mainline.free_flow_speed_kmh for e in fitted.expressways] == [
        sp[n]["mainline_kmh"]["fitted"] for n in ("E12", "E21")
    ]
    # scripts/route_split_fit.py reads the folder's runs: one line per (reading, mu), then the best
    from .conftest import run_script

    r = run_script("route_split_fit.py", str(out), "--mu", "0.5,2")
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(rows) == 5  # 2 readings x 2 mu, and the best
    best = min(rows[:-1], key=lambda x: x["fit_share_rmse"])
    assert rows[-1]["best"] == {k: best[k] for k in ("travel_time", "mu", "fit_share_rmse")}
    for row in rows[:-1]:
        assert 0 <= row["fit_share_rmse"] <= 1 and "holdout-x0.4" in row  # (the last run: one held out)
        assert set(row["holdout-x0.4"]["nrmse"]) == {"SR1", "SR2", "E12", "E21"}
    # the same runs in Dask workers (each starts its SUMO child: the local cluster's workers are not
    # daemonic) give the process pool's runs, count for count
    if importlib.util.find_spec("distributed") is not None:
        argv_d = [*argv, "--executor", "dask"]
        argv_d[argv_d.index("--out") + 1] = str(tmp_path / "dask")
        del argv_d[argv_d.index("--as") : argv_d.index("--as") + 2]
        assert main(argv_d) == 0, capsys.readouterr().err
        dask = json.loads((tmp_path / "dask" / "calibration.json").read_text())

        def counts(c):
            return [(r["name"], r["sumo"]["trips_completed"], r["sumo"]["vehicles_generated"]) for r in c["runs"]]

        assert counts(dask) == counts(cal) and len(counts(cal)) == 2


def test_the_expressway_speed_fit_recovers_known_speeds_from_synthetic_runs():
    """calibration.speeds on synthetic "SUMO" runs (the model itself with the mainlines at 65 and 70 km/h and the
    ramps at 34 and 36 km/h): from the scenario's 80 / 40 km/h the fit recovers them within 1%, the merge
    bottleneck's K_cb follows as C_b / V_f, and the capacities stay; on runs at the scenario's own speeds it
    changes nothing."""
    import copy as _copy

    from mixflow.calibration.speeds import fit_speeds, ngnc_run

    base = scale_demand_and_initial(scenario_to_dict(load_scenario(PAPER)), 1.0, 3600.0)
    true = _copy.deepcopy(base)
    for e, (vm, vr) in zip(true["expressways"], ((65.0, 34.0), (70.0, 36.0)), strict=True):
        e["merge_bottleneck"]["critical_density_veh_km"] = e["merge_bottleneck"]["capacity_veh_h"] / vm
        e["mainline"]["free_flow_speed_kmh"], e["ramps"]["free_flow_speed_kmh"] = vm, vr
    scales = (0.25, 0.35)
    runs = [{"records": ngnc_run(scale_demand_and_initial(true, s, None))[1]} for s in scales]
    fitted, report = fit_speeds(base, runs, scales, None)
    for e, (vm, vr) in zip(fitted["expressways"], ((65.0, 34.0), (70.0, 36.0)), strict=True):
        assert e["mainline"]["free_flow_speed_kmh"] == pytest.approx(vm, rel=0.01), report
        assert e["ramps"]["free_flow_speed_kmh"] == pytest.approx(vr, rel=0.01), report
        mb = e["merge_bottleneck"]
        assert mb["critical_density_veh_km"] == pytest.approx(
            mb["capacity_veh_h"] / e["mainline"]["free_flow_speed_kmh"], rel=1e-3
        )
        assert e["mainline"]["capacity_veh_h"] == 6000 and e["ramps"]["capacity_veh_h"] == 3000
        assert report[e["name"]]["mainline_kmh"]["scenario"] == 80.0 and report[e["name"]]["free_flow_share"] > 0.5
    same = [{"records": ngnc_run(scale_demand_and_initial(base, s, None))[1]} for s in scales]
    kept, report = fit_speeds(base, same, scales, None, rounds=1)
    assert [e["mainline"]["free_flow_speed_kmh"] for e in kept["expressways"]] == [80.0, 80.0], report


def test_an_override_is_the_design_calibrated(tmp_path):
    """``calibrate --network S --override plant.sumo.grid=7``: the scenario calibrated (and so the SUMO network each
    run builds from it) is S with the key set, validated again; S's file and dict are not touched; no overrides
    leave the scenario as loaded. A key S has not, or a value it cannot take, is one ValueError line."""
    from mixflow.calibration.plant import base_scenario, typed_overrides
    from mixflow.plants.sumo import network as sn

    plain = PlantCalibrationOptions(scenario=PAPER, out=tmp_path)
    assert base_scenario(plain) == scenario_to_dict(load_scenario(PAPER))
    opts = PlantCalibrationOptions(
        scenario=PAPER, out=tmp_path, overrides=(("plant.sumo.grid", 7), ("plant.sumo.arterial_speed_kmh", 40.0))
    )
    data = base_scenario(opts)
    lay = sn.layout(parse_scenario(data))
    assert [rg.grid for rg in lay.regions.values()] == [7, 7]
    assert data["plant"]["sumo"]["arterial_speed_kmh"] == 40.0
    assert "plant" not in tomllib.loads(PAPER.read_text())  # the file as it was
    assert typed_overrides(opts) == ["plant.sumo.grid=7", "plant.sumo.arterial_speed_kmh=40.0"]
    for bad, says in (
        (("plant.sumo.gridd", 7), "plant.sumo.gridd: unknown key (did you mean 'grid'?)"),
        (("plant.sumo.grid", 70), "less than or equal to 40"),
        (("regions.SR9.xi", 1.0), "--override regions.SR9.xi"),
    ):
        with pytest.raises(ValueError) as exc:
            base_scenario(PlantCalibrationOptions(scenario=PAPER, out=tmp_path, overrides=(bad,)))
        assert says in str(exc.value) and "\n" not in str(exc.value), str(exc.value)


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (["--network", str(PAPER), "--override", "plant.sumo.gird=7"], "plant.sumo.gird: unknown key"),
        (["--network", str(PAPER), "--override", "plant.sumo.grid"], "--override 'plant.sumo.grid': expected KEY"),
        (["--quick", "--override", "plant.sumo.grid=7"], "--override: only with --network"),
        (["--network", str(PAPER), "--mfd-shape", "trapezoid", "--free-shape"], "trapezoid: not with --free-shape"),
        (["--quick", "--mfd-shape", "trapezoid"], "--mfd-shape: only with --network"),
    ],
)
def test_a_bad_override_of_calibrate_is_one_line(argv, says, tmp_path, capsys):
    sumo_or_skip()
    rc = main(["calibrate", *argv, "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and says in err and err.count("\n") == 1, err
    assert not (tmp_path / "o").exists()


def test_the_shipped_calibrations_are_named_after_their_files_and_say_their_design():
    """``scenarios/paper-sumo-*.toml`` are written by ``calibrate --network ... --as FILE``: each is named after its
    file, and the design (``paper-sumo-design``: the README's command with its ``--override``\\ s) is the paper's
    scenario with those ``[plant.sumo]`` keys set, the same demand, the overrides in its header, description and
    in the README command that writes it."""
    import re

    from tests import readme

    paper = tomllib.loads(PAPER.read_text())
    for path in sorted(PAPER.parent.glob("paper-sumo-*.toml")):
        text = path.read_text()
        data = tomllib.loads(text)
        assert data["meta"]["name"] == path.stem
        assert data["demand"] == paper["demand"], path
        overrides = re.findall(r"^# with --override (\S+?)=(.+)$", text, re.M)
        assert [f"--override {k}={v}" in data["meta"]["description"] for k, v in overrides] == [True] * len(overrides)
        sumo = data.get("plant", {}).get("sumo", {})
        assert {k.removeprefix("plant.sumo."): tomllib.loads(f"v = {v}")["v"] for k, v in overrides} == {
            k: v for k, v in sumo.items() if k in {"grid", "route_choice", "trip_radius_m"}
        }, path
    design = tomllib.loads((PAPER.parent / "paper-sumo-design.toml").read_text())["plant"]["sumo"]
    assert (design["grid"], design["route_choice"], design["trip_radius_m"]) == (7, "sumo", 1000)
    line = " ".join(readme.README.replace("\\\n", " ").split())
    cmd = re.search(r"mixflow calibrate --network scenarios/paper\.toml [^`]*?--as \S*paper-sumo-design\.toml", line)
    assert cmd is not None
    assert all(
        f"--override plant.sumo.{k}" in cmd.group(0) for k in ("grid=7", "route_choice=sumo", "trip_radius_m=1000")
    )
    # the same design with the trapezoidal MFD: the same command with --mfd-shape trapezoid, only the MFD differs
    pattern = r"mixflow calibrate --network scenarios/paper\.toml [^`]*?--as \S*paper-sumo-design-trapezoid\.toml"
    trap = re.search(pattern, line)
    assert trap is not None and "--mfd-shape trapezoid" in trap.group(0)
    assert trap.group(0).replace(" --mfd-shape trapezoid", "").split("--out")[0] == cmd.group(0).split("--out")[0]
    a, b = (tomllib.loads((PAPER.parent / f).read_text()) for f in ("paper-sumo-design.toml",
                                                                    "paper-sumo-design-trapezoid.toml"))  # fmt: skip
    plants = [scenario_to_dict(parse_scenario(x))["plant"] for x in (a, b)]  # (with their defaults)
    assert plants[0] == plants[1] and a["demand"] == b["demand"]
    assert [r["mfd_shape"] for r in b["regions"]] == ["trapezoid", "trapezoid"]
    assert [r["trip_lengths_m"] for r in a["regions"]] == [r["trip_lengths_m"] for r in b["regions"]]
