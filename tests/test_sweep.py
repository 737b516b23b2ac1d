"""`mixflow sweep` (mixflow.experiments.sweep): grids of closed-loop runs, resumable, failures recorded."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixflow.cli import main
from mixflow.experiments.sweep import apply_setting
from mixflow.loop import run_policy
from mixflow.model.records import record_layout
from mixflow.model.spec import compile_spec
from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

from .conftest import PAPER, two_regions


def test_apply_setting_by_hand():
    d = two_regions()
    apply_setting(d, "behaviour.compliance", 0.25)
    apply_setting(d, "regions.B.critical_accumulation_veh", 999.0)  # a region named by its name
    apply_setting(d, "control.mpc.particles", 7)  # a table the scenario leaves out is made
    rates = [x["rates_veh_s"] for x in d["demand"]]
    apply_setting(d, "demand.scale", 0.5)
    assert d["behaviour"]["compliance"] == 0.25 and d["control"]["mpc"]["particles"] == 7
    assert d["regions"][1]["name"] == "B" and d["regions"][1]["critical_accumulation_veh"] == 999.0
    assert [x["rates_veh_s"] for x in d["demand"]] == [[r * 0.5 for r in rr] for rr in rates]
    with pytest.raises(KeyError, match="no entry named 'Z'"):
        apply_setting(d, "regions.Z.xi", 1.0)
    apply_setting(d, "regions.*.xi", 0.9)  # every region
    assert [r["xi"] for r in d["regions"]] == [0.9, 0.9]
    # KEY*: the value there times the factor, each region its own
    before = [r["critical_accumulation_veh"] for r in d["regions"]]
    apply_setting(d, "regions.*.critical_accumulation_veh*", 0.85)
    assert [r["critical_accumulation_veh"] for r in d["regions"]] == [x * 0.85 for x in before]
    apply_setting(d, "behaviour.compliance*", 2)
    assert d["behaviour"]["compliance"] == 0.5
    with pytest.raises(KeyError, match="no value to scale"):
        apply_setting(d, "regions.A.no_such_key*", 2.0)
    with pytest.raises(KeyError, match="not a number"):
        apply_setting(d, "regions.A.name*", 2.0)
    with pytest.raises(KeyError, match="factor must be a number"):
        apply_setting(d, "regions.A.xi*", "two")


def _toml(path, data):
    """``data`` written to ``path`` as a scenario file; returns ``path``."""
    import tomli_w

    path.write_bytes(tomli_w.dumps(data).encode())
    return path


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _listing(folder):
    """Every file under ``folder``, relative, read from disk."""
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def _check_manifest_and_line(out, stdout, argv):
    """manifest.json lists exactly the files the folder holds (each with its size) and the command; the last
    line printed names every file at the top of the folder and runs/."""
    man = json.loads((out / "manifest.json").read_text())
    assert set(man["files"]) | {"manifest.json"} == _listing(out)
    assert all(man["files"][f] == (out / f).stat().st_size for f in man["files"])
    assert man["command"] == "mixflow " + " ".join(argv) and man["complete"] is True and "mixflow" in man
    assert {f for f in man["files"] if f.startswith("runs/")} == {
        p.relative_to(out).as_posix() for p in (out / "runs").rglob("*") if p.is_file()
    }
    (line,) = [x for x in stdout.splitlines() if x.startswith("sweep: ") and " wrote " in x]
    named = line.split(f"wrote {out}/: ", 1)[1].split(", ")
    top = {p.name for p in out.iterdir() if p.is_file()}
    assert top <= set(named) and named[-1] == "manifest.json"
    records = sorted((out / "runs").glob("*/summary.json"))
    series = [p for p in records if not json.loads(p.read_text())["error"]]  # every run that ran keeps its series
    assert sorted((out / "runs").glob("*/records.npz")) == [p.with_name("records.npz") for p in series]
    assert f"runs/ ({len(records)} run records; {len(series)} with time series)" in named
    assert not (out / "INCOMPLETE").exists()


def test_sweep_runs_every_combination_resumes_and_records_failures(tmp_path, capsys, monkeypatch):
    out = tmp_path / "sw"
    argv = ["sweep", str(PAPER), "--policy", "ngnc", "--grid", "demand.scale=0.8,1.0"]
    argv += ["--grid", "behaviour.compliance=0.5,2", "--jobs", "2", "--out", str(out)]
    monkeypatch.setattr("sys.argv", ["mixflow", *argv])  # the command line the manifest records
    assert main(argv) == 0, capsys.readouterr().err
    _check_manifest_and_line(out, capsys.readouterr().out, argv)
    assert {"runs.csv", "sweep_demand_scale.png", "sweep_behaviour_compliance.png"} <= _listing(out)
    rows = _rows(out / "runs.csv")
    assert [(float(r["demand.scale"]), float(r["behaviour.compliance"])) for r in rows] == [
        (0.8, 0.5),
        (0.8, 2.0),
        (1.0, 0.5),
        (1.0, 2.0),
    ]  # grid order, the first key slowest
    bad = [r for r in rows if r["error"]]
    assert len(bad) == 2 and all("compliance" in r["error"] for r in bad)  # epsilon = 2 is refused, recorded
    # the figures are those of a direct run of the same scenario
    d = scenario_to_dict(load_scenario(PAPER))
    apply_setting(d, "demand.scale", 0.8)
    apply_setting(d, "behaviour.compliance", 0.5)
    direct = run_policy(compile_spec(parse_scenario(d)), "ngnc", progress=False).summary()
    assert float(rows[0]["tts_veh_h"]) == pytest.approx(direct["tts_veh_h"], rel=1e-12)
    assert abs(float(rows[0]["conservation_error_veh"])) < 1e-6
    assert (out / "sweep_demand_scale.png").exists() and (out / "sweep_behaviour_compliance.png").exists()
    capsys.readouterr()
    # a rerun does nothing; a lost run file is run again, alone; each rewrites the manifest
    assert main(argv) == 0
    log = capsys.readouterr().out
    assert "4 finished before, 0 to do" in log
    _check_manifest_and_line(out, log, argv)
    (out / "runs" / rows[2]["fingerprint"] / "summary.json").unlink()
    assert main(argv) == 0
    log = capsys.readouterr().out
    assert "3 finished before, 1 to do" in log
    _check_manifest_and_line(out, log, argv)
    again = _rows(out / "runs.csv")
    assert again[2]["tts_veh_h"] == rows[2]["tts_veh_h"]
    assert json.loads((out / "runs" / rows[2]["fingerprint"] / "summary.json").read_text())["error"] == ""
    # another sweep into the same folder: the earlier one's figures go (its run records stay, to resume it)
    one = ["sweep", str(PAPER), "--policy", "ngnc", "--grid", "demand.scale=0.8,0.9", "--out", str(out)]
    monkeypatch.setattr("sys.argv", ["mixflow", *one])
    assert main(one) == 0
    _check_manifest_and_line(out, capsys.readouterr().out, one)
    assert not (out / "sweep_behaviour_compliance.png").exists() and len(_rows(out / "runs.csv")) == 2
    assert len(list((out / "runs").glob("*/summary.json"))) == 6
    with np.load(out / "runs" / rows[0]["fingerprint"] / "records.npz") as z:  # a row's run, to plot without rerunning
        rec = z["records"]
    tts_col = record_layout(compile_spec(parse_scenario(d)))[1].index("tts_veh_s")
    assert rec[:, tts_col].sum() / 3600.0 == pytest.approx(direct["tts_veh_h"], rel=1e-9)


@pytest.mark.parametrize(
    "extra, words",
    [
        (["--grid", "behaviour.compliance"], ["--grid", "KEY=V1,V2"]),
        (["--grid", "demand.scale=1", "--grid", "demand.scale=2"], ["given twice"]),
        (["--executor", "ray"], ["--executor"]),
        (["--seeds", "0"], ["--seeds"]),
        (["--override", "behaviour.compliance"], ["--override", "KEY=VALUE"]),
        (["--override", "behaviour.nokey=1"], ["behaviour.nokey", "unknown key"]),
        (["--override", "plant.sumo.route_choice=psychic"], ["plant.sumo.route_choice", "instantaneous"]),
        (["--override", "plant:behaviour.compliance=0"], ["--override", "for `mixflow sweep`"]),
    ],
)
def test_sweep_bad_options_are_one_line(tmp_path, capsys, extra, words):
    rc = main(["sweep", str(PAPER), "--policy", "ngnc", *extra, "--out", str(tmp_path / "sw")])
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().count("\n") == 0, err
    for w in words:
        assert w in err


SMALL = ["--policy", "ngnc,perimeter", "--grid", "demand.scale=0.8,1.0", "--grid", "behaviour.compliance=0,0.5"]
SAME = ("policy", "seed", "plant", "demand.scale", "behaviour.compliance", "error", "tts_veh_h", "avg_acc_total")


def _figures(path):
    return [tuple(r[k] for k in SAME) for r in _rows(path)]


def test_dask_local_cluster_gives_the_process_pools_numbers(tmp_path, capsys):
    pytest.importorskip("distributed")
    a, b = tmp_path / "pool", tmp_path / "dask"
    assert main(["sweep", str(PAPER), *SMALL, "--out", str(a)]) == 0, capsys.readouterr().err
    assert main(["sweep", str(PAPER), *SMALL, "--executor", "dask", "--out", str(b)]) == 0, capsys.readouterr().err
    assert _figures(a / "runs.csv") == _figures(b / "runs.csv") and len(_figures(a / "runs.csv")) == 8
    md = (b / "sweep_gains.md").read_text()  # two keys: a heat map of PERIMETER against NGNC
    assert (b / "sweep_gains.png").stat().st_size > 0 and "**PERIMETER vs NGNC**" in md and md.count("\n| 0.8 |") == 1


def test_dask_scheduler_over_tcp(tmp_path, capsys):
    """`dask scheduler` and `dask worker` on loopback, as the README starts them; the sweep joins them."""
    pytest.importorskip("distributed")
    import os
    import shutil
    import signal
    import socket
    import subprocess
    import sys
    import time

    dask = shutil.which("dask", path=os.path.dirname(sys.executable))
    if dask is None:
        pytest.skip("no dask command")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    addr = f"tcp://127.0.0.1:{port}"
    procs = [
        subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        ),  # fmt: skip
    ]
    try:
        time.sleep(2.0)
        procs.append(
            subprocess.Popen(
                [dask, "worker", addr, "--nthreads", "1", "--no-dashboard"],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )  # fmt: skip
        )
        out = tmp_path / "tcp"
        rc = main(["sweep", str(PAPER), "--policy", "ngnc", "--grid", "demand.scale=0.8,1.0"]
                  + ["--executor", addr, "--out", str(out)])  # fmt: skip
        assert rc == 0, capsys.readouterr().err
        rows = _rows(out / "runs.csv")
        assert [r["error"] for r in rows] == ["", ""] and float(rows[1]["tts_veh_h"]) > float(rows[0]["tts_veh_h"])
    finally:
        for p in reversed(procs):
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout=30)


def test_a_killed_sweep_rerun_finishes_only_what_is_missing(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "k"
    cmd = [sys.executable, "-m", "mixflow.cli", "sweep", str(PAPER), "--policy", "ngnc"]
    cmd += ["--grid", "demand.scale=0.6,0.7,0.8,0.9,1.0,1.1", "--jobs", "1", "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    t0 = time.time()
    while time.time() - t0 < 120 and len(list((out / "runs").glob("*/summary.json"))) < 2:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=30)
    done = len(list((out / "runs").glob("*/summary.json")))
    assert 2 <= done < 6
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"{done} finished before, {6 - done} to do" in r.stdout
    rows = _rows(out / "runs.csv")
    assert len(rows) == 6 and all(x["error"] == "" for x in rows)
    assert len({x["fingerprint"] for x in rows}) == 6  # nothing lost, nothing twice


def test_plant_only_and_controller_only_keys(tmp_path, capsys):
    """plant:KEY changes what is controlled, controller:KEY what the controller believes; checked against
    direct runs with the plant and the controller's model built by hand."""
    from mixflow.control.factory import make_policy

    path = _toml(tmp_path / "two.toml", two_regions())
    out = tmp_path / "sw"
    argv = ["sweep", str(path), "--policy", "ngnc,perimeter", "--grid", "plant:demand.scale=1.5"]
    argv += ["--grid", "controller:regions.B.critical_accumulation_veh=300", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    rows = {r["policy"]: r for r in _rows(out / "runs.csv")}
    plant = two_regions()
    apply_setting(plant, "demand.scale", 1.5)
    believed = two_regions()
    apply_setting(believed, "regions.B.critical_accumulation_veh", 300.0)
    p_spec, m_spec = compile_spec(parse_scenario(plant)), compile_spec(parse_scenario(believed))
    ngnc = run_policy(p_spec, "ngnc", progress=False).summary()
    told = run_policy(p_spec, make_policy(p_spec, "perimeter", model=m_spec), progress=False).summary()
    own = run_policy(p_spec, "perimeter", progress=False).summary()
    assert float(rows["ngnc"]["tts_veh_h"]) == pytest.approx(ngnc["tts_veh_h"], rel=1e-12)
    assert float(rows["perimeter"]["tts_veh_h"]) == pytest.approx(told["tts_veh_h"], rel=1e-12)
    assert told["tts_veh_h"] != pytest.approx(own["tts_veh_h"], rel=1e-6)  # the belief made a difference


def test_ngnc_runs_that_differ_only_in_the_controllers_model_are_computed_once(tmp_path, capsys, monkeypatch):
    """NGNC has no model, so controller: values give it one run, written under each case; a plant: value, or
    a policy with a model (the PI perimeter controller), still gives a run per value."""
    path = _toml(tmp_path / "two.toml", two_regions())
    out = tmp_path / "sw"
    argv = ["sweep", str(path), "--policy", "ngnc,perimeter", "--grid", "plant:demand.scale=1.0,1.5"]
    argv += ["--grid", "controller:regions.B.critical_accumulation_veh=300,600", "--out", str(out)]
    monkeypatch.setattr("sys.argv", ["mixflow", *argv])
    assert main(argv) == 0, capsys.readouterr().err
    log = capsys.readouterr().out
    _check_manifest_and_line(out, log, argv)  # two keys, two policies: the gain maps too
    assert {"sweep_gains.md", "sweep_gains.png", "sweep_plant_demand_scale.png"} <= _listing(out)
    # 2 plant values x 2 controller values x 2 policies = 8 cases; NGNC's 4 are 2 runs
    assert "8 to do, 2 of them the same run as another" in log and "(6 computed)" in log
    rows = _rows(out / "runs.csv")
    assert len(rows) == 8 and len({r["fingerprint"] for r in rows}) == 8
    by = {(r["policy"], r["plant:demand.scale"], r["controller:regions.B.critical_accumulation_veh"]): r for r in rows}
    for scale in ("1.0", "1.5"):
        a, b = by[("ngnc", scale, "300")], by[("ngnc", scale, "600")]
        assert a["tts_veh_h"] == b["tts_veh_h"] and a["wall_s"] == b["wall_s"]  # one run, two rows
        p300, p600 = by[("perimeter", scale, "300")], by[("perimeter", scale, "600")]
        assert p300["tts_veh_h"] != p600["tts_veh_h"]  # two runs
    assert by[("ngnc", "1.0", "300")]["tts_veh_h"] != by[("ngnc", "1.5", "300")]["tts_veh_h"]
    plant = two_regions()
    apply_setting(plant, "demand.scale", 1.5)
    direct = run_policy(compile_spec(parse_scenario(plant)), "ngnc", progress=False).summary()["tts_veh_h"]
    assert float(by[("ngnc", "1.5", "600")]["tts_veh_h"]) == pytest.approx(direct, rel=1e-12)
    # a rerun finds all 8 finished
    assert main(argv) == 0
    assert "8 finished before, 0 to do" in capsys.readouterr().out


def test_controller_model_file_and_demand_scale(tmp_path, capsys):
    """--controller-model: the controller's model from another file (controller:KEY changes it, a plain key
    both); --demand-scale: demand and initial load of both before the grid. Checked against a direct run."""
    from mixflow.control.factory import make_policy
    from mixflow.scenario.edit import scale_demand_and_initial

    plant_path = _toml(tmp_path / "plant.toml", two_regions())
    believed = two_regions()
    believed["regions"][1]["critical_accumulation_veh"] = 250.0  # what calibration might have said
    model_path = _toml(tmp_path / "model.toml", believed)
    out = tmp_path / "sw"
    argv = ["sweep", str(plant_path), "--policy", "perimeter", "--controller-model", str(model_path)]
    argv += ["--demand-scale", "1.5", "--grid", "controller:regions.*.critical_accumulation_veh*=1.2"]
    argv += ["--grid", "behaviour.compliance=0.25", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    (row,) = _rows(out / "runs.csv")
    plant = scale_demand_and_initial(two_regions(), 1.5)
    model = scale_demand_and_initial(believed, 1.5)
    for r in model["regions"]:
        r["critical_accumulation_veh"] *= 1.2
    for d in (plant, model):
        d["behaviour"]["compliance"] = 0.25
    p_spec, m_spec = compile_spec(parse_scenario(plant)), compile_spec(parse_scenario(model))
    direct = run_policy(p_spec, make_policy(p_spec, "perimeter", model=m_spec), progress=False).summary()
    own = run_policy(p_spec, "perimeter", progress=False).summary()
    assert float(row["tts_veh_h"]) == pytest.approx(direct["tts_veh_h"], rel=1e-12)
    assert direct["tts_veh_h"] != pytest.approx(own["tts_veh_h"], rel=1e-6)  # the model file made a difference
    # a model of another network, or an impossible scale: one line, status 2
    other = two_regions()
    other["expressways"][0]["cells"] = 13
    _toml(model_path, other)
    for extra, words in (
        (["--controller-model", str(model_path)], ["--controller-model", "expressway cells differ"]),
        (["--demand-scale", "0"], ["--demand-scale", "(0, 3]"]),
    ):
        rc = main(["sweep", str(plant_path), "--policy", "ngnc", *extra, "--out", str(tmp_path / "x")])
        err = capsys.readouterr().err
        assert rc == 2 and err.strip().count("\n") == 0, err
        assert all(w in err for w in words), err


def test_override_sets_a_key_in_every_run_before_the_grid(tmp_path, capsys):
    """--override KEY=VALUE: set in the plant's scenario and the controller's model of every run, after
    --demand-scale and before the grid; a run is the direct run of the scenario with the key set."""
    from mixflow.scenario.edit import scale_demand

    path = _toml(tmp_path / "s.toml", two_regions())
    out = tmp_path / "sw"
    argv = ["sweep", str(path), "--policy", "perimeter", "--override", "behaviour.compliance=0.25"]
    argv += ["--override", "regions.*.critical_accumulation_veh*=0.5", "--grid", "demand.scale=1.2"]
    assert main(argv + ["--out", str(out)]) == 0, capsys.readouterr().err
    (row,) = _rows(out / "runs.csv")
    d = two_regions()
    d["behaviour"]["compliance"] = 0.25
    for r in d["regions"]:
        r["critical_accumulation_veh"] *= 0.5  # the PI controller's set-point low enough that it acts
    scale_demand(d, 1.2)
    spec = compile_spec(parse_scenario(d))
    res = run_policy(spec, "perimeter", progress=False)
    direct = res.summary()
    assert float(row["tts_veh_h"]) == pytest.approx(direct["tts_veh_h"], rel=1e-12)
    plain = run_policy(compile_spec(parse_scenario(two_regions())), "perimeter", progress=False).summary()
    assert direct["tts_veh_h"] != pytest.approx(plain["tts_veh_h"], rel=1e-6)  # the overrides made a difference
    # scripts/sweep_controls.py explains the row from the sweep's records: the rates the direct run applied
    script = Path(__file__).resolve().parents[1] / "scripts" / "sweep_controls.py"
    r = subprocess.run([sys.executable, str(script), str(out), "--scenario", str(path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    (line,) = r.stdout.splitlines()
    got = json.loads(line)
    u = res.controls[:, spec.control_slices()["perimeter"]]
    for i, b in enumerate(spec.boundary_labels):
        assert got["mean_rate"][b] == pytest.approx(round(float(u[:, i].mean()), 3), abs=1e-12)
        assert got["share_below_0.9"][b] == pytest.approx(round(float((u[:, i] < 0.9).mean()), 3), abs=1e-12)
    assert got["demand.scale"] == "1.2" and got["policy"] == "perimeter"
    assert any(v < 1.0 for v in got["mean_rate"].values())  # the PI controller acted: the check could fail


def test_sweep_on_sumo_with_the_calibrated_controller_model(tmp_path, capsys):
    """--plant sumo --controller-model: the MPC plans on the calibrated model (n_cr 15% off here) against SUMO;
    the row is a direct closed loop's, SUMO's count is exact."""
    pytest.importorskip("libsumo")
    from mixflow.plants.sumo import libsumo_missing

    if libsumo_missing() is not None:
        pytest.skip(libsumo_missing())
    from mixflow.experiments.sweep import run_case

    calibrated = PAPER.parent / "paper-sumo-meso.toml"
    out = tmp_path / "sw"
    argv = ["sweep", str(PAPER), "--plant", "sumo", "--controller-model", str(calibrated), "--demand-scale", "0.4"]
    argv += ["--policy", "ngnc,cgc", "--grid", "simulation.horizon_s=600", "--grid", "control.mpc.particles=4"]
    argv += ["--grid", "controller:regions.*.critical_accumulation_veh*=0.85", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    rows = {r["policy"]: r for r in _rows(out / "runs.csv")}
    assert [rows[p]["error"] for p in ("ngnc", "cgc")] == ["", ""]
    assert all(rows[p]["plant"] == "sumo" and float(rows[p]["conservation_error_veh"]) == 0 for p in rows)
    from mixflow.experiments.sweep import base_scenario

    plant, model = base_scenario(str(PAPER), 0.4), base_scenario(str(calibrated), 0.4)
    for d in (plant, model):
        d["simulation"]["horizon_s"] = 600
        d["control"]["mpc"].update(particles=4, seed=0)
    for r in model["regions"]:
        r["critical_accumulation_veh"] *= 0.85
    direct = run_case(plant, model, "cgc", 0, "sumo", "meso").summary
    assert direct["error"] == "" and float(rows["cgc"]["tts_veh_h"]) == pytest.approx(direct["tts_veh_h"], rel=1e-12)


def test_a_dask_worker_killed_mid_sweep_loses_and_duplicates_nothing(tmp_path):
    """SIGKILL to a busy worker of a real LocalCluster after the first run arrives: its runs are recomputed
    on the other (or its restarted self), every run is in runs.csv once, with a direct run's figures."""
    pytest.importorskip("distributed")
    import os
    import signal

    from distributed import Client, LocalCluster

    from mixflow.experiments.sweep import SweepSpec, run_sweep

    scales = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3)
    killed = []
    with (
        LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
        Client(cluster) as client,
    ):

        def log(line):
            if line.startswith("  [1/") and not killed:
                pids = client.run(os.getpid)
                busy = [w for w, keys in client.processing().items() if keys and w in pids]
                victim = pids[busy[0] if busy else sorted(pids)[0]]
                os.kill(victim, signal.SIGKILL)
                killed.append((victim, bool(busy)))

        spec = SweepSpec(
            scenario=str(PAPER),
            out=str(tmp_path / "d"),
            policies=("ngnc",),
            grid=(("demand.scale", scales),),
            executor=cluster.scheduler_address,
            jobs=2,
        )
        rows = run_sweep(spec, log=log)
    assert killed, "no worker was killed"
    assert len(rows) == len(scales) and [r["error"] for r in rows] == [""] * len(scales)
    assert len({r["fingerprint"] for r in rows}) == len(scales)
    assert len(list((tmp_path / "d" / "runs").glob("*/summary.json"))) == len(scales)
    csv_rows = _rows(tmp_path / "d" / "runs.csv")
    assert [float(r["demand.scale"]) for r in csv_rows] == list(scales)
    base = scenario_to_dict(load_scenario(PAPER))
    for s, r in zip(scales, csv_rows, strict=True):
        d = json.loads(json.dumps(base))
        apply_setting(d, "demand.scale", s)
        direct = run_policy(compile_spec(parse_scenario(d)), "ngnc", progress=False).summary()
        assert float(r["tts_veh_h"]) == pytest.approx(direct["tts_veh_h"], rel=1e-12)


def test_gain_tables_by_hand():
    """Two keys: each policy against the first, and the last against the second; seeds averaged first."""
    import math

    import pandas as pd

    from mixflow.experiments.sweep import SweepSpec
    from mixflow.experiments.sweep_outputs import gain_tables

    grid = (("demand.scale", (0.6, 1.0)), ("behaviour.compliance", (0, 1)))
    spec = SweepSpec("x.toml", "o", ("ngnc", "ncgc", "cgc"), grid, seeds=2)
    tts = {"ngnc": 100.0, "ncgc": 90.0, "cgc": 80.0}
    rows = []
    for d in (0.6, 1.0):
        for e in (0, 1):
            for pol, t in tts.items():
                for seed, off in ((0, -1.0), (1, 1.0)):  # seeds straddle the value: their mean is it
                    if (pol, d, e) == ("cgc", 1.0, 1):
                        continue  # a failed run: no figure
                    rows.append({"policy": pol, "seed": seed, "demand.scale": d, "behaviour.compliance": e,
                                 "tts_veh_h": t * d + off * (pol != "ngnc")})  # fmt: skip
    got = {(p, b): t for p, b, t in gain_tables(spec, pd.DataFrame(rows))}
    assert list(got) == [("ncgc", "ngnc"), ("cgc", "ngnc"), ("cgc", "ncgc")]
    assert got[("ncgc", "ngnc")].loc[0.6, 0] == pytest.approx(-10.0)
    assert got[("cgc", "ncgc")].loc[1.0, 0] == pytest.approx(100 * (80 / 90 - 1))
    assert math.isnan(got[("cgc", "ngnc")].loc[1.0, 1])


def test_the_paired_table_by_hand():
    """Each policy against the first, paired by seed in every cell of the grid, with Student's interval."""
    import pandas as pd

    from mixflow.experiments.sweep import SweepSpec
    from mixflow.experiments.sweep_outputs import paired_table

    spec = SweepSpec("x.toml", "o", ("ngnc", "cgc"), (("demand.scale", (0.8, 1.0)),), seeds=3)
    tts = {("ngnc", 0.8): [100, 110, 90], ("cgc", 0.8): [90, 100, 80], ("ngnc", 1.0): [200, 220, 180],
           ("cgc", 1.0): [190, 230, 170]}  # fmt: skip
    rows = [
        {"policy": p, "seed": s, "demand.scale": d, "tts_veh_h": float(v)} for (p, d), vs in tts.items()
        for s, v in enumerate(vs)
    ]  # fmt: skip
    md = paired_table(spec, pd.DataFrame(rows)).splitlines()
    # at 0.8 every seed gains exactly 10 veh h: a zero-width interval around -10% (of 100), resolved
    assert "| 0.8 | cgc | 3 | 90 | -10.0% (-10.0 .. -10.0) | yes |" in md
    # at 1.0 the differences are -10, +10, -10: mean -3.33, s_d = 11.55, t(2) = 4.3027: -1.7% (-16.0 .. +12.7)
    half = 4.3027 * (200.0 / 1.5) ** 0.5 / 3**0.5 / 200 * 100
    assert f"| 1 | cgc | 3 | 197 | -1.7% ({-10 / 6 - half:+.1f} .. {-10 / 6 + half:+.1f}) | no |" in md


def _axes(fig):
    """The plot and the read-out table of a sweep figure."""
    (plot,) = [a for a in fig.axes if a.get_lines()]
    (table,) = [t for a in fig.axes for t in a.tables]
    return plot, table


def _cells(table) -> dict[tuple[int, int], str]:
    return {rc: c.get_text().get_text() for rc, c in table.get_celld().items()}


def test_the_figure_of_a_one_key_grid_marks_each_point_and_reads_them_out():
    """Two values of one key, two policies (two seeds, one of them failing once): a marker per point and no
    line between two points, axes with their units, a legend entry per policy, the means in a table, and the
    seeds' range as a bar."""
    import numpy as np
    import pandas as pd

    from mixflow.experiments.sweep import SweepSpec
    from mixflow.experiments.sweep_outputs import key_figure

    spec = SweepSpec("x.toml", "o", ("ngnc", "perimeter"), (("demand.scale", (0.8, 1.0)),), seeds=2)
    tts = {("ngnc", 0.8): (12819.0, 12819.0), ("ngnc", 1.0): (34362.0, 34362.0)}
    tts |= {("perimeter", 0.8): (12800.0, 12840.0), ("perimeter", 1.0): (40974.0, None)}  # a failed run
    rows = [
        {"policy": p, "seed": k, "demand.scale": v, "error": "" if t is not None else "ValueError: no",
         "tts_veh_h": t if t is not None else np.nan}
        for (p, v), pair in tts.items() for k, t in enumerate(pair)
    ]  # fmt: skip
    fig = key_figure(spec, pd.DataFrame(rows), "demand.scale")
    ax, table = _axes(fig)
    lines = [ln for ln in ax.get_lines() if ln.get_label() in ("NGNC", "PERIMETER")]
    assert [ln.get_label() for ln in lines] == ["NGNC", "PERIMETER"]
    for ln in lines:
        assert ln.get_marker() not in (None, "", "None", " ") and len(ln.get_xdata()) == 2
        assert ln.get_linestyle() == "None"  # two points: no line implying values in between
    assert lines[0].get_marker() != lines[1].get_marker()  # told apart without colour
    assert np.allclose(lines[0].get_ydata(), [12819.0, 34362.0]) and np.allclose(lines[1].get_ydata(), [12820, 40974])
    assert [t.get_text() for t in ax.get_legend().get_texts()] == ["NGNC", "PERIMETER"]
    assert ax.get_ylabel() == "TTS (veh h)" and ax.get_xlabel() == "demand.scale (× the scenario's demand)"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0.8", "1"]  # ticks only where measured
    assert len(ax.collections) == 1  # one range bar set: PERIMETER's seeds differ at 0.8
    assert "mean over 2 seeds" in ax.get_title(loc="left") and "failed runs left out" in ax.get_title(loc="left")
    cells = _cells(table)
    assert [cells[(0, 0)], cells[(0, 1)]] == ["0.8", "1"]
    assert [cells[(1, -1)], cells[(1, 0)], cells[(1, 1)]] == ["NGNC", "12,819", "34,362"]
    assert [cells[(2, -1)], cells[(2, 0)], cells[(2, 1)]] == ["PERIMETER", "12,820", "40,974"]


def test_the_figure_of_more_values_and_of_categories():
    """Three numeric values: a thin dotted line through the markers; a value whose runs all failed is in the
    table as 'failed', not on the axis; a string key's values are categories; every key's unit is named."""
    import pandas as pd

    from mixflow.experiments.sweep import SweepSpec
    from mixflow.experiments.sweep_outputs import axis_label, key_figure

    grid = (("behaviour.compliance", (0, 0.5, 1, 2)),)
    spec = SweepSpec("x.toml", "o", ("ngnc",), grid)
    rows = [{"policy": "ngnc", "seed": 0, "behaviour.compliance": c, "error": "", "tts_veh_h": 100.0 - 10 * c}
            for c in (0, 0.5, 1)]  # fmt: skip
    rows.append({"policy": "ngnc", "seed": 0, "behaviour.compliance": 2, "error": "ScenarioError: >1"})
    ax, table = _axes(key_figure(spec, pd.DataFrame(rows), "behaviour.compliance"))
    (ln,) = [x for x in ax.get_lines() if x.get_label() == "NGNC"]
    assert ln.get_linestyle() == ":" and ln.get_linewidth() < 1.0 and ln.get_marker() == "o"
    assert [t.get_text() for t in ax.get_xticklabels()] == ["0", "0.5", "1"]
    assert [_cells(table)[(1, j)] for j in range(4)] == ["100", "95", "90", "failed"]
    assert "one run per value" in ax.get_title(loc="left") and not ax.collections  # nothing to range over
    cat = SweepSpec("x.toml", "o", ("ngnc", "alinea"), (("behaviour.travel_time", ("instantaneous", "queue_aware")),))
    rows = [{"policy": p, "seed": 0, "behaviour.travel_time": v, "error": "", "tts_veh_h": t}
            for p, v, t in (("ngnc", "instantaneous", 7.0e4), ("ngnc", "queue_aware", 3.4e4),
                            ("alinea", "instantaneous", 7.1e4), ("alinea", "queue_aware", 4.1e4))]  # fmt: skip
    ax, _ = _axes(key_figure(cat, pd.DataFrame(rows), "behaviour.travel_time"))
    lines = [x for x in ax.get_lines() if x.get_label() in ("NGNC", "ALINEA")]
    assert [x.get_linestyle() for x in lines] == ["None", "None"]  # categories: dots, never joined
    assert [t.get_text() for t in ax.get_xticklabels()] == ["instantaneous", "queue_aware"]
    assert lines[0].get_xdata()[0] < 0 < lines[1].get_xdata()[0]  # side by side at each category
    assert axis_label("regions.SR1.critical_accumulation_veh") == "regions.SR1.critical_accumulation_veh (veh)"
    assert axis_label("plant:demand.scale") == "demand.scale (× the scenario's demand; plant only)"
    assert axis_label("controller:regions.*.xi*") == "regions.*.xi* (× the scenario's value; controller's model only)"
    assert axis_label("plant.sumo.gate_cycle_s") == "plant.sumo.gate_cycle_s (s)"
    assert axis_label("control.mpc.particles") == "control.mpc.particles (count)"
    assert axis_label("behaviour.logit_mu_per_min") == "behaviour.logit_mu_per_min (1/min)"


def test_robustness_script_pairs_each_seed_with_its_own_ngnc(tmp_path):
    """scripts/robustness.py: a seed's gain is against the NGNC run of the same seed (SUMO's seed differs)."""
    import importlib.util
    from pathlib import Path

    import pandas as pd

    path = Path(__file__).resolve().parents[1] / "scripts" / "robustness.py"
    mod_spec = importlib.util.spec_from_file_location("robustness", path)
    rb = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(rb)
    rows = []
    for seed, (ngnc, ncgc, cgc) in enumerate([(100.0, 90.0, 80.0), (200.0, 210.0, 150.0)]):
        for pol, tts in (("ngnc", ngnc), ("ncgc", ncgc), ("cgc", cgc)):
            rows.append({"policy": pol, "seed": seed, "plant:demand.scale": 1.1, "error": "", "tts_veh_h": tts})
    (tmp_path / "runs.csv").write_text(pd.DataFrame(rows).to_csv(index=False))
    (r,) = rb.rows_of(tmp_path)
    assert r["ngnc"] == 150.0 and r["seeds"] == 2
    # seed 0: 90 / 100 and 80 / 100; seed 1: 210 / 200 and 150 / 200 (against the mean, 150: -40% and +40%)
    assert r["ncgc_gain"] == pytest.approx(-2.5) and (r["ncgc_lo"], r["ncgc_hi"]) == pytest.approx((-10, 5))
    assert r["cgc_gain"] == pytest.approx(-22.5) and (r["cgc_lo"], r["cgc_hi"]) == pytest.approx((-25, -20))
    assert "| `plant:demand.scale = 1.1` | 150 | -2.5% (-10.0 … +5.0) | -22.5% (-25.0 … -20.0) |" in rb.table([r])
    # paired: NCGC's differences -10, +10 (mean 0), CGC's -20, -50 (mean -35, s_d 21.21, +- 12.706 x 15 = 190.6),
    # over NGNC's mean 150
    assert "| 150 | +0.0% (-84.7 .. +84.7) | -23.3% (-150.4 .. +103.7) |" in rb.table([r], intervals=True)


def test_an_edited_row_is_a_run_to_do_again(tmp_path, capsys):
    """Each run's row carries a checksum: a number changed by hand is not trusted on resume."""
    out = tmp_path / "e"
    argv = ["sweep", str(PAPER), "--policy", "ngnc", "--grid", "demand.scale=0.8,1.0", "--jobs", "1", "--out", str(out)]
    assert main(argv) == 0
    rows = {x["fingerprint"]: x for x in _rows(out / "runs.csv")}
    f = sorted((out / "runs").glob("*/summary.json"))[0]
    row = json.loads(f.read_text())
    row["tts_veh_h"] *= 2
    f.write_text(json.dumps(row))
    capsys.readouterr()
    assert main(argv) == 0
    assert "1 finished before, 1 to do" in capsys.readouterr().out
    again = {x["fingerprint"]: x for x in _rows(out / "runs.csv")}
    assert {k: v["tts_veh_h"] for k, v in again.items()} == {k: v["tts_veh_h"] for k, v in rows.items()}
