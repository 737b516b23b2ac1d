"""Trip-length and MFD calibration (Section III-C): pure statistics always, SUMO end to end when installed."""

from __future__ import annotations

import copy
import json
import os
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import mixflow.sumo_tools as sumo_mod
from mixflow.calibration.demand import LOADING_SCENARIOS, draw_trips, expected_count, trips_xml
from mixflow.calibration.network import CARRIAGEWAYS, detectors_xml, is_arterial_edge, layout, plain_xml
from mixflow.calibration.stats import (
    FlagLimits,
    average_trip_lengths,
    calibrated_scenario,
    event_rate,
    first_completed,
    fit_mfd,
    flag_run,
    mfd_points,
    mfd_speed,
)
from mixflow.cli import main
from mixflow.scenario import ScenarioError, load_scenario, scenario_to_dict

from .conftest import PAPER, ROOT, SUBPROCESS_ENV, sumo_or_skip

# --------------------------------------------------------------------------- eq. (13) and its fit


def test_mfd_speed_is_eq13():
    assert mfd_speed(0.0, 9.0, 1.286, 1.0, 4650.0) == pytest.approx(9.0)
    assert mfd_speed(4650.0, 9.0, 1.0, 1.0, 4650.0) == pytest.approx(9.0 / np.e)
    assert mfd_speed(2 * 4650.0, 9.0, 1.0, 2.0, 4650.0) == pytest.approx(9.0 * np.exp(-4.0))


def _synthetic(vf, xi, gamma, ncr, n_max, noise, seed=0, size=1500):
    rng = np.random.default_rng(seed)
    n = rng.uniform(0.0, n_max, size)
    v = mfd_speed(n, vf, xi, gamma, ncr) + rng.normal(0.0, noise, size)
    return n, v


def test_fit_recovers_parameters_for_a_given_n_cr():
    n, v = _synthetic(9.0, 1.286, 1.0, 4650.0, 9000.0, 0.15)
    fit = fit_mfd(n, v, n_cr=4650.0)
    assert fit.free_flow_speed_m_s == pytest.approx(9.0, abs=0.05)
    assert fit.xi == pytest.approx(1.286, abs=0.03)
    assert fit.gamma == pytest.approx(1.0, abs=0.04)
    assert fit.critical_accumulation_veh == 4650.0 and not fit.critical_accumulation_fitted
    peak = 4650.0 * (fit.xi * fit.gamma) ** (-1.0 / fit.gamma)
    assert fit.production_peak_accumulation_veh == pytest.approx(peak, rel=1e-9)
    assert fit.rmse_m_s == pytest.approx(0.15, rel=0.1)
    assert fit.r2 > 0.9 and not fit.extrapolated


def test_fit_recovers_n_cr_as_the_production_peak():
    n, v = _synthetic(10.0, 1 / 1.4, 1.4, 3000.0, 6000.0, 0.1, seed=1)
    fit = fit_mfd(n, v)
    assert fit.critical_accumulation_fitted
    assert fit.critical_accumulation_veh == pytest.approx(3000.0, rel=0.03)
    assert fit.gamma == pytest.approx(1.4, abs=0.05)
    assert fit.xi == pytest.approx(1 / fit.gamma)
    assert fit.production_peak_accumulation_veh == pytest.approx(fit.critical_accumulation_veh, rel=1e-9)
    # the production really peaks there
    grid = np.linspace(1, 6000, 6001)
    p = grid * mfd_speed(grid, fit.free_flow_speed_m_s, fit.xi, fit.gamma, fit.critical_accumulation_veh)
    assert grid[np.argmax(p)] == pytest.approx(fit.critical_accumulation_veh, abs=2)


def test_free_fit_of_the_papers_curve_gives_the_same_speeds():
    # the paper's parameters (xi gamma != 1): n_cr cannot be told from xi, the curve can
    n, v = _synthetic(9.0, 1.286, 1.0, 4650.0, 9000.0, 0.05, seed=2)
    fit = fit_mfd(n, v)
    assert fit.critical_accumulation_veh == pytest.approx(4650.0 / 1.286, rel=0.02)
    x = np.linspace(0, 9000, 50)
    got = mfd_speed(x, fit.free_flow_speed_m_s, fit.xi, fit.gamma, fit.critical_accumulation_veh)
    assert np.max(np.abs(got - mfd_speed(x, 9.0, 1.286, 1.0, 4650.0))) < 0.05


def test_fit_marks_an_extrapolated_peak_and_refuses_too_little_data():
    n, v = _synthetic(9.0, 1.0, 1.0, 4000.0, 1500.0, 0.05, seed=3)
    fit = fit_mfd(n, v)
    assert fit.extrapolated and "extrapolation" in fit.note
    with pytest.raises(ValueError, match="at least 4"):
        fit_mfd([1.0, 2.0, 3.0], [9.0, 9.0, 9.0])
    with pytest.raises(ValueError, match="at least 4"):  # points below min_accumulation do not count
        fit_mfd([0.1, 0.2, 0.3, 0.4, 50.0], [9.0] * 5, min_accumulation=1.0)


def test_mfd_points_are_production_over_accumulation():
    runs = [{"timeseries": {"accumulation_veh": [0.0, 10.0, 200.0], "production_veh_m_s": [0.0, 90.0, 1000.0]}}]
    n, v = mfd_points(runs, min_accumulation=5.0)
    assert list(n) == [10.0, 200.0] and list(v) == [9.0, 5.0]


# --------------------------------------------------------------------------- trip lengths, flags, flows


def _run(kinds, exits, lengths, teleports=0, **counts):
    c = dict(loaded=len(kinds), inserted=len(kinds), running_at_end=0, waiting_at_end=0, end_s=7200.0)
    c.update(counts)
    return {
        "run_id": "x",
        "counts": c,
        "teleports": {"total": teleports},
        "vehicles": {"kind": list(kinds), "arterial_exit_s": list(exits), "arterial_length_m": list(lengths)},
    }


def test_first_completed_takes_the_earliest_exits_with_stable_ties():
    idx = first_completed([50.0, 10.0, 30.0, 10.0, 20.0], 3)
    assert list(idx) == [1, 3, 4]
    assert list(first_completed([5.0, 1.0], 10)) == [1, 0]
    assert first_completed([], 3).size == 0


def test_average_trip_lengths_pools_the_first_n_of_each_run():
    # run 1: the late ATV (exit 900 s, 9999 m) is beyond the first 3 and must not count
    r1 = _run(["atv", "etv", "atv", "atv"], [100, 200, 300, 900], [1000, 500, 2000, 9999])
    r2 = _run(["etv", "atv", "etv"], [50, 60, 70], [700, 3000, 900])
    out = average_trip_lengths([r1, r2], 3)
    assert out["interior_interior"]["count"] == 3
    assert out["interior_interior"]["mean_m"] == pytest.approx((1000 + 2000 + 3000) / 3)
    assert out["interior_onramp"]["count"] == 3
    assert out["interior_onramp"]["mean_m"] == pytest.approx((500 + 700 + 900) / 3)
    empty = average_trip_lengths([_run(["atv"], [1.0], [800.0])], 5)
    assert empty["interior_onramp"]["count"] == 0 and empty["interior_onramp"]["mean_m"] is None


def test_flag_run_catches_gridlock_and_teleports_only():
    ok = _run(["atv"] * 10, range(10), [1000] * 10)
    ok["counts"]["inserted"] = 10000
    ok["teleports"]["total"] = 50  # exactly 0.5 %: allowed
    assert flag_run(ok) == []
    many = copy.deepcopy(ok)
    many["teleports"]["total"] = 51
    (reason,) = flag_run(many)
    assert reason.startswith("many teleports: 51")
    assert flag_run(many, FlagLimits(max_teleport_share=0.01)) == []
    stuck = copy.deepcopy(ok)
    stuck["counts"].update(running_at_end=120, waiting_at_end=7)
    (reason,) = flag_run(stuck)
    assert reason.startswith("gridlock: 120 vehicles still running and 7 waiting")
    both = copy.deepcopy(stuck)
    both["teleports"]["total"] = 500
    assert len(flag_run(both)) == 2


def test_event_rate_bins_completions_into_flows():
    f = event_rate([0.0, 59.9, 60.0, 61.0, 179.0, 500.0, -1.0], 60.0, 3)
    assert list(f) == pytest.approx([2 / 60, 2 / 60, 1 / 60])


# --------------------------------------------------------------------------- into the model


CAL = {
    "trip_lengths_m": {"interior_interior": 2201.4, "interior_onramp": 1234.56},
    "mfd": {"free_flow_speed_m_s": 9.53, "xi": 0.8123, "gamma": 1.231, "critical_accumulation_veh": 3012.3},
    "mode": "micro",
    "quick": False,
    "runs_used": 15,
    "command": "mixflow calibrate",
}


def test_calibrated_scenario_replaces_only_existing_keys():
    data = scenario_to_dict(load_scenario(PAPER))
    data["regions"][1]["trip_lengths_m"].pop("interior_onramp")
    before = copy.deepcopy(data)
    new, ch = calibrated_scenario(data, CAL)
    assert data == before  # input untouched
    r0, r1 = new["regions"]
    assert r0["trip_lengths_m"]["interior_interior"] == 2201.4
    assert r0["trip_lengths_m"]["interior_onramp"] == 1234.6
    assert "interior_onramp" not in r1["trip_lengths_m"]  # not added where the scenario has no such path
    assert r0["trip_lengths_m"]["interior_boundary"] == before["regions"][0]["trip_lengths_m"]["interior_boundary"]
    for r in (r0, r1):
        assert (r["free_flow_speed_m_s"], r["xi"], r["gamma"], r["critical_accumulation_veh"]) == (
            9.53,
            0.8123,
            1.231,
            3012.3,
        )
    assert "regions[0].trip_lengths_m.offramp_boundary" in ch.kept
    assert any(c.startswith("regions[0].xi: 1.286 -> 0.8123") for c in ch.changed)


def test_write_calibrated_scenario_validates_and_loads(tmp_path):
    from mixflow.calibration.pipeline import write_calibrated_scenario

    out = tmp_path / "calibrated.toml"
    changed = write_calibrated_scenario(PAPER, out, CAL)
    assert changed
    sc = load_scenario(out)
    assert sc.regions[0].trip_lengths_m.interior_interior == 2201.4
    assert sc.regions[1].critical_accumulation_veh == 3012.3
    assert out.read_text().startswith("#")
    assert not list(tmp_path.glob(".*.tmp"))  # written atomically
    bad = copy.deepcopy(CAL)
    bad["mfd"]["critical_accumulation_veh"] = 20000.0  # above the paper's n_max = 13000
    with pytest.raises(ScenarioError, match="critical_accumulation_veh: must be below max_accumulation_veh"):
        write_calibrated_scenario(PAPER, tmp_path / "bad.toml", bad)
    assert not (tmp_path / "bad.toml").exists()


# --------------------------------------------------------------------------- network and demand (no SUMO)


def test_network_layout_matches_section_3c():
    lay = layout()
    grid = {k: v for k, v in lay.nodes.items() if k.startswith("g")}
    assert len(grid) == 25 and all(t == "traffic_light" for *_, t in grid.values())
    xs = sorted({x for x, _, _ in grid.values()})
    assert np.allclose(np.diff(xs), 500.0)
    edges = {e["id"]: e for e in lay.edges}
    assert all(edges[a]["numLanes"] == 3 for a in lay.arterial)
    # expressways: own nodes only, joined to the grid by ramps only
    for e in lay.edges:
        if e["id"].startswith("X-"):
            assert e["from"].startswith("x") and e["to"].startswith("x")
        elif e["id"].startswith("A-"):
            assert not e["from"].startswith("x") and not e["to"].startswith("x")
    landings = [edges[r]["from"] for r in lay.onramps] + [edges[r]["to"] for r in lay.offramps]
    assert len(landings) == len(set(landings)) == 20  # one ramp per (mid-block) node
    assert all(n.startswith("m") for n in landings)
    assert sorted(lay.exits) == sorted(CARRIAGEWAYS) and len(lay.onramps) == 12
    det = detectors_xml(lay, {r: 150.0 for r in lay.onramps}, 60, "loops.xml")
    assert det.count("<inductionLoop") == 12 and all(f'lane="{r}_0"' in det for r in lay.onramps)
    nod, edg, con = plain_xml(lay)
    assert nod.count("<node ") == len(lay.nodes) and edg.count("<edge ") == len(lay.edges) and "<connection" in con
    assert is_arterial_edge("A-g0_0-g1_0") and is_arterial_edge(":g1_1_3") and not is_arterial_edge("ON-EB-0")


def test_trips_are_reproducible_and_share_their_draws_across_s():
    lay = layout()
    art = [(e, 400.0 + 10 * (i % 7)) for i, e in enumerate(lay.arterial)]
    exits = sorted(lay.exits.values())
    sc = LOADING_SCENARIOS[0].scaled(0.1, 0.2)
    a = draw_trips(sc, 0.3, [42, 0], art, exits)
    assert a == draw_trips(sc, 0.3, [42, 0], art, exits)
    assert a != draw_trips(sc, 0.3, [43, 0], art, exits)
    assert len(a) == expected_count(sc) > 50
    zero = draw_trips(sc, 0.0, [42, 0], art, exits)
    one = draw_trips(sc, 1.0, [42, 0], art, exits)
    assert all(t.kind == "atv" for t in zero) and all(t.kind == "etv" for t in one)
    assert [t.depart_s for t in zero] == [t.depart_s for t in a] and [t.from_edge for t in zero] == [
        t.from_edge for t in one
    ]
    assert 0.15 < sum(t.kind == "etv" for t in a) / len(a) < 0.45
    names = {e for e, _ in art}
    for t in a:
        assert t.from_edge in names
        if t.kind == "etv":
            assert t.to_edge in exits
        else:
            assert t.to_edge in names and t.to_edge != t.from_edge
    xml = trips_xml(a)
    assert xml.count("<trip ") == len(a) and 'vClass="custom1"' in xml


# --------------------------------------------------------------------------- command line without SUMO


def _no_sumo(monkeypatch):
    def missing():
        raise sumo_mod.SumoMissing(sumo_mod.INSTALL_HINT)

    monkeypatch.setattr(sumo_mod, "find_sumo", missing)


def test_calibrate_without_sumo_exits_2_with_one_line(monkeypatch, tmp_path, capsys):
    _no_sumo(monkeypatch)
    rc = main(["calibrate", "--quick", "--out", str(tmp_path / "c")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith("mixflow: ")
    assert f"pip install -e '{ROOT}[sumo]'" in err  # (a checkout: the hint installs into it)
    assert not (tmp_path / "c").exists()  # checked before doing anything


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--jobs", "0"], "--jobs: must be at least 1"),
        (["--shares", "0,1.5"], "--shares: 1.5 is outside 0..1"),
        (["--shares", "0,x"], "--shares: 'x' is not a number"),
        (["--scenarios", "L9"], "--scenarios: unknown loading scenario 'L9'"),
        (["--first-trips", "0"], "--first-trips: must be at least 1"),
        (["--n-cr", "-5"], "--n-cr: must be a positive"),
        (["--write-scenario", "x.toml"], "--write-scenario and --as go together"),
        (["--write-scenario", "missing.toml", "--as", "y.toml"], "missing.toml: (file): no such file"),
        (["--write-scenario", str(PAPER), "--as", str(PAPER)], "--as: is the input scenario itself"),
        (["--max-teleport-share", "2"], "--max-teleport-share: must lie in 0..1"),
    ],
)
def test_calibrate_bad_options_exit_2_with_one_line(monkeypatch, tmp_path, capsys, args, needle):
    fake = sumo_mod.SumoTools("/bin/false", "/bin/false", "/nonexistent", "0")
    monkeypatch.setattr(sumo_mod, "find_sumo", lambda: fake)
    monkeypatch.chdir(tmp_path)
    rc = main(["calibrate", "--quick", "--out", str(tmp_path / "c"), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "c").exists()  # nothing done before the input is checked


def _listing(folder):
    """Every file under ``folder``, relative, read from disk."""
    return {p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()}


def _manifest(folder) -> dict:
    man = json.loads((folder / "manifest.json").read_text())
    assert set(man["files"]) | {"manifest.json"} == _listing(folder)  # exactly what the folder holds
    assert all(man["files"][f] == (folder / f).stat().st_size for f in man["files"])
    return man


def _fake_batch(monkeypatch, *, ok: bool):
    """``mixflow calibrate`` without SUMO: a stand-in network, runs that fail (or succeed, summarised as CAL)."""
    import mixflow.calibration.pipeline as pl
    from mixflow.calibration.runner import run_id

    fake = sumo_mod.SumoTools("/bin/false", "/bin/false", "/nonexistent", "0")
    monkeypatch.setattr(sumo_mod, "find_sumo", lambda: fake)

    def build(folder, tools):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "calib.net.xml").write_text("<net/>\n")
        return folder / "calib.net.xml"

    def batch(specs, runs_dir, *a, **k):
        out = []
        for sp in specs:
            (runs_dir / run_id(sp)).mkdir(parents=True, exist_ok=True)
            (runs_dir / run_id(sp) / ("result.json" if ok else "error.txt")).write_text("{}\n")
            row = {"run_id": run_id(sp), "status": "ok" if ok else "failed", "scenario": sp.scenario.name}
            out.append({**row, "share_etv": sp.share, "mode": sp.mode, "error": None if ok else "boom", "log_tail": ""})
        return out

    def summarise(results, opts):
        mfd = {**CAL["mfd"], "critical_accumulation_fitted": False, "production_peak_accumulation_veh": 2900.0}
        return {**CAL, "mfd": {**mfd, "rmse_m_s": 0.3}, "complete": True, "runs": [], "paper": pl.PAPER_VALUES,
                "first_trips_per_run": 1500, "runs_used": 1, "flagged_runs": [], "failed_runs": []}, []  # fmt: skip

    monkeypatch.setattr(pl, "build_network", build)
    monkeypatch.setattr(pl, "run_batch", batch)
    if ok:
        monkeypatch.setattr(pl, "summarise", summarise)


def test_an_unfinished_calibration_keeps_incomplete_and_its_manifest_says_so(monkeypatch, tmp_path, capsys):
    """Every run failed: exit 1, INCOMPLETE stays, and manifest.json (last) lists exactly what the folder holds,
    "complete": false; an earlier calibration's outputs are gone, not listed as if they were this one's."""
    _fake_batch(monkeypatch, ok=False)
    out = tmp_path / "c"
    out.mkdir()
    for stale in ("fig6_flows.png", "mfd_fit.png", "calibration.json"):
        (out / stale).write_text("an earlier calibration's")
    argv = ["calibrate", "--quick", "--scenarios", "L1", "--shares", "0,0.5", "--out", str(out)]
    monkeypatch.setattr("sys.argv", ["mixflow", *argv])
    assert main(argv) == 1
    printed = capsys.readouterr().out
    man = _manifest(out)
    assert man["complete"] is False and man["command"] == "mixflow " + " ".join(argv)
    assert "INCOMPLETE" in man["files"] and "run the same command again" in (out / "INCOMPLETE").read_text()
    assert not (out / "fig6_flows.png").exists() and not (out / "mfd_fit.png").exists()
    assert json.loads((out / "calibration.json").read_text())["complete"] is False
    assert sum(f.endswith("/error.txt") for f in man["files"]) == 2 and "network/calib.net.xml" in man["files"]
    assert f"wrote {out}/: calibration.json, network/, runs/ (2 runs), manifest.json" in printed


def test_calibrate_as_inside_out_is_in_the_manifest(monkeypatch, tmp_path, capsys):
    """A complete calibration: INCOMPLETE gone, and a --as written into --out after the manifest is listed in it."""
    _fake_batch(monkeypatch, ok=True)
    out = tmp_path / "c"
    argv = ["calibrate", "--quick", "--scenarios", "L1", "--shares", "0", "--out", str(out)]
    argv += ["--write-scenario", str(PAPER), "--as", str(out / "calibrated.toml")]
    monkeypatch.setattr("sys.argv", ["mixflow", *argv])
    assert main(argv) == 0, capsys.readouterr().err
    man = _manifest(out)
    assert man["complete"] is True and not (out / "INCOMPLETE").exists()
    assert {"calibration.json", "calibrated.toml", "network/calib.net.xml"} <= set(man["files"])
    load_scenario(out / "calibrated.toml")


def test_argparse_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["calibrate", "--jobs", "two"])
    assert ex.value.code == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_run_with_limit_kills_the_child(tmp_path):
    cmd = [sys.executable, "-c", "import os, time; print(os.getpid(), flush=True); time.sleep(600)"]
    with pytest.raises(sumo_mod.RunTimeout, match="time limit of 1 s"):  # (the suite's timeout: not 600 s)
        sumo_mod.run_with_limit(cmd, tmp_path, tmp_path / "log.txt", 1.0)
    pid = int((tmp_path / "log.txt").read_text().split()[0])
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    with pytest.raises(RuntimeError, match="exited with status 3"):
        sumo_mod.run_with_limit([sys.executable, "-c", "raise SystemExit(3)"], tmp_path, tmp_path / "l2.txt", 30)


# --------------------------------------------------------------------------- with SUMO


@pytest.fixture(scope="module")
def quick(calibration_quick):
    """``calibrate --quick`` into the README's out/cal, interrupted first by Ctrl-C while SUMO runs, then run
    again to the end (the session's shared run, tests/shared.py): what the interrupted one left
    (``interrupted``) and the process of the one that finished (``proc``)."""
    q = calibration_quick
    i = dict(q["interrupted"], started=set(q["interrupted"]["started"]), finished=set(q["interrupted"]["finished"]))
    proc = subprocess.CompletedProcess(q["argv"], q["returncode"], q["stdout"], q["stderr"])
    cwd = Path(q["folder"])
    return {"cwd": cwd, "out": Path(q["out"]), "proc": proc, "target": cwd / "calibrated.toml", "interrupted": i}


def test_ctrl_c_while_sumo_runs_exits_130_quietly_and_the_rerun_completes(quick):
    """Ctrl-C: status 130, one line, every worker and SUMO gone, nothing half-written, no run taken up after it
    finished; the rerun does the runs that were broken off, skips the finished ones, and completes."""
    i = quick["interrupted"]
    assert (i["rc"], i["stderr"]) == (130, "mixflow: interrupted\n")  # one line, no traceback
    assert i["left"] == {} and not i["tmp"]
    assert i["finished"] <= i["started"] and i["started"] - i["finished"]  # the runs SUMO was busy with: no result
    proc = quick["proc"]
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [x for x in proc.stdout.splitlines() if x.startswith("[")]
    assert len(lines) == 15 and sum("skipped, finished before" in x for x in lines) == len(i["finished"])
    cal = json.loads((quick["out"] / "calibration.json").read_text())
    assert cal["complete"] and not cal["failed_runs"] and {r["status"] for r in cal["runs"]} == {"ok"}
    assert i["started"] <= {p.parent.name for p in quick["out"].glob("runs/*/result.json")}


def test_quick_calibration_end_to_end(quick):
    proc, out = quick["proc"], quick["out"]
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert sum(1 for x in lines if x.startswith("[")) == 15  # a progress line per run
    assert "into out/cal" in lines[0] and "wrote out/cal/: calibration.json" in proc.stdout  # --out as typed
    # manifest.json, last: every file the folder holds (network/ and each run's files too), and the command
    man = _manifest(out)
    typed = f"calibrate --quick --out out/cal --write-scenario {shlex.quote(str(PAPER))} --as calibrated.toml"
    assert man["command"] == "mixflow " + typed
    assert man["complete"] is True and not (out / "INCOMPLETE").exists()
    assert sum(f.startswith("runs/") and f.endswith("/result.json") for f in man["files"]) == 15
    assert {"calibration.json", "fig6_flows.png", "fig7_trip_lengths.png", "mfd_fit.png"} <= set(man["files"])
    assert "network/calib.net.xml" in man["files"]
    (line,) = [x for x in lines if x.startswith("calibrate: ") and " wrote " in x]
    named = line.split("wrote out/cal/: ", 1)[1].split(", ")
    assert {p.name for p in out.iterdir() if p.is_file()} <= set(named) and named[-1] == "manifest.json"
    assert {"network/", "runs/ (15 runs)"} <= set(named)
    assert any(x.startswith("run ") for x in lines) and any("eq. (13)" in x for x in lines)
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["complete"] and cal["quick"] and cal["mode"] == "meso" and not cal["failed_runs"]
    tl = cal["trip_lengths_m"]
    assert 1200 < tl["interior_interior"] < 3500
    assert 500 < tl["interior_onramp"] < tl["interior_interior"]
    m = cal["mfd"]
    assert 5 < m["free_flow_speed_m_s"] < 20 and m["xi"] > 0 and 0.2 < m["gamma"] < 5
    assert 100 < m["critical_accumulation_veh"] < 13000
    assert len(cal["runs"]) == 15 and len(cal["shares_etv"]) >= 5 and len(cal["loading_scenarios"]) == 3
    assert cal["first_trips_per_run"] == 1500 and "quick mode uses fewer" in cal["first_trips_note"]
    for r in cal["runs"]:
        assert r["status"] == "ok"
        assert "total" in r["teleports"] and r["max_insertion_backlog_veh"] >= 0
        assert r["first_trips_used"] <= 1500
    assert cal["runs_used"] == 15 - len(cal["flagged_runs"]) > 10
    assert set(cal["not_calibrated"]) >= {"interior_boundary", "offramp_interior"}
    for f in ("fig6_flows.png", "fig7_trip_lengths.png", "mfd_fit.png"):
        assert (out / f).read_bytes()[:4] == b"\x89PNG"
    # every run has its result and SUMO's log; the big XML is gone
    res = sorted((out / "runs").glob("*/result.json"))
    assert len(res) == 15
    r = json.loads(res[0].read_text())
    assert r["sumo_seed"] == 42 and r["trip_seed"][0] == 42
    ts = r["timeseries"]
    assert np.allclose(np.add(ts["completion_flow_M_veh_s"], ts["onramp_flow_F_veh_s"]), ts["total_flow_G_veh_s"])
    assert not (res[0].parent / "vehroute.xml").exists() and (res[0].parent / "sumo.log").exists()


def test_quick_calibrated_scenario_runs(quick, tmp_path):
    assert quick["proc"].returncode == 0
    cal = json.loads((quick["out"] / "calibration.json").read_text())
    data = tomllib.loads(quick["target"].read_text())
    tl = cal["trip_lengths_m"]
    for reg in data["regions"]:
        assert reg["trip_lengths_m"]["interior_interior"] == pytest.approx(tl["interior_interior"], abs=0.1)
        assert reg["trip_lengths_m"]["interior_onramp"] == pytest.approx(tl["interior_onramp"], abs=0.1)
        assert reg["xi"] == pytest.approx(cal["mfd"]["xi"], abs=1e-4)
        assert reg["critical_accumulation_veh"] == pytest.approx(cal["mfd"]["critical_accumulation_veh"], abs=0.1)
        assert reg["trip_lengths_m"]["boundary_onramp"] == 1422  # not calibrated: kept
    assert main(["run", str(quick["target"]), "--out", str(tmp_path / "run"), "--no-plots", "--no-progress"]) == 0
    assert (tmp_path / "run" / "summary.json").exists()


def test_quick_rerun_skips_finished_runs(quick, tmp_path):
    from .shared import copy_of

    assert quick["proc"].returncode == 0
    cwd = copy_of(quick["cwd"], tmp_path / "copy")
    out = cwd / quick["out"].relative_to(quick["cwd"])
    before = json.loads((out / "calibration.json").read_text())
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/result.json")}
    gone = sorted((out / "runs").glob("*/sumo.log"))[0]
    gone.unlink()  # not needed to resume: the rerun's manifest must not list it
    proc = subprocess.run(
        [sys.executable, "-m", "mixflow.cli", "calibrate", "--quick", "--out", "out/cal"],
        capture_output=True, text=True, timeout=300, cwd=cwd, env=SUBPROCESS_ENV,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert sum("skipped, finished before" in x for x in proc.stdout.splitlines()) == 15
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    after = json.loads((out / "calibration.json").read_text())
    assert after["trip_lengths_m"] == before["trip_lengths_m"] and after["mfd"] == before["mfd"]
    man = _manifest(out)  # rewritten: what is there now
    assert gone.relative_to(out).as_posix() not in man["files"] and man["command"].endswith("--out out/cal")


def test_failed_run_is_reported_and_does_not_lose_the_others(tmp_path):
    import dataclasses

    from mixflow.calibration.network import build_network
    from mixflow.calibration.pipeline import Options, make_specs
    from mixflow.calibration.runner import run_batch

    tools = sumo_or_skip()
    net = build_network(tmp_path / "network", tools)
    specs = make_specs(Options(out=tmp_path, quick=True, shares=(0.0, 0.5), scenarios=("L1",)))
    specs[1] = dataclasses.replace(specs[1], limit_s=0.05)  # cannot finish in 50 ms
    seen = []
    res = run_batch(specs, tmp_path / "runs", tools, net, jobs=2, report=lambda *a: seen.append(a))
    assert [r["status"] for r in res] == ["ok", "failed"] and len(seen) == 2
    assert "time limit" in res[1]["error"] and "log_tail" in res[1]
    assert not list((tmp_path / "runs").glob("*s0.500*/result.json"))
    # the rerun skips the finished run and retries the failed one
    specs[1] = dataclasses.replace(specs[1], limit_s=120.0)
    seen.clear()
    res = run_batch(specs, tmp_path / "runs", tools, net, jobs=2, report=lambda *a: seen.append(a))
    assert [r["status"] for r in res] == ["ok", "ok"]
    assert [s[3] for s in seen] == [True, False]  # (done, total, result, skipped)


@pytest.mark.slow
def test_full_calibration(tmp_path):
    sumo_or_skip()
    out = tmp_path / "full"
    rc = main(["calibrate", "--out", str(out), "--write-scenario", str(PAPER), "--as", str(tmp_path / "cal.toml")])
    assert rc == 0
    cal = json.loads((out / "calibration.json").read_text())
    assert cal["mode"] == "micro" and cal["first_trips_per_run"] == 6000
    assert cal["runs_used"] >= 10
    tl = cal["trip_lengths_m"]
    assert 1200 < tl["interior_interior"] < 3500 and 500 < tl["interior_onramp"] < tl["interior_interior"]
    assert 5 < cal["mfd"]["free_flow_speed_m_s"] < 15
    load_scenario(tmp_path / "cal.toml")
