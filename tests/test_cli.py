"""The command line end to end: outputs, columns, summary keys, help."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib

import pandas as pd
import pytest

from mixflow.cli import main
from mixflow.scenario import load_scenario

from .conftest import CORRIDOR, PAPER


@pytest.fixture(scope="module")
def paper_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ngnc")
    assert main(["run", str(PAPER), "--policy", "ngnc", "--out", str(out), "--no-progress"]) == 0
    return out


def test_run_writes_everything(paper_run):
    out = paper_run
    for f in ("timeseries.csv", "summary.json", "scenario.resolved.toml", "overview.png", "density.png", "mfd.png"):
        assert (out / f).stat().st_size > 0, f
    df = pd.read_csv(out / "timeseries.csv")
    assert len(df) == 1080
    assert df["time_s"].iloc[1] - df["time_s"].iloc[0] == 10
    for c in (
        "acc_SR1",
        "acc_SR2",
        "acc_E12",
        "acc_E21",
        "completion_SR1",
        "completion_SR2",
        "outflow_E12",
        "outflow_E21",
        "queue_SR1",
        "queue_E12",
        "u[SR1:SR2]",
        "eta[SR1:E12]",
        "g[SR1:SR2[0]]",
    ):
        assert c in df.columns, c
    s = json.loads((out / "summary.json").read_text())
    assert s["policy"] == "ngnc"
    for key in ("SR1", "SR2", "E12", "E21", "total"):
        assert key in s["avg_accumulation"] and key in s["avg_completion_flow"]
    assert s["avg_accumulation"]["total"] == pytest.approx(
        sum(v for k, v in s["avg_accumulation"].items() if k != "total")
    )
    assert s["avg_accumulation"]["SR1"] == pytest.approx(df["acc_SR1"].mean(), rel=1e-6)
    assert abs(s["conservation_error_veh"]) < 1e-6
    assert s["tts_veh_h"] > 0 and s["wall_s"] > 0


def test_resolved_scenario_reloads(paper_run, tmp_path):
    text = (paper_run / "scenario.resolved.toml").read_text()
    tomllib.loads(text)
    p = tmp_path / "again.toml"
    p.write_text(text)
    assert load_scenario(p) == load_scenario(PAPER)


def test_fixed_policy_applies_and_records(tmp_path, capsys):
    out = tmp_path / "fixed"
    rc = main(
        [
            "run",
            str(PAPER),
            "--policy",
            "fixed",
            "--set",
            "perimeter.SR1:SR2=0.25",
            "--set",
            "metering.SR2:E12=0.5",
            "--set",
            "guidance.SR1:SR2=0.2,0.8",
            "--out",
            str(out),
            "--no-plots",
            "--no-progress",
        ]
    )
    assert rc == 0, capsys.readouterr().err
    df = pd.read_csv(out / "timeseries.csv")
    assert (df["u[SR1:SR2]"] == 0.25).all() and (df["eta[SR2:E12]"] == 0.5).all()
    assert (df["u[SR2:SR1]"] == 1.0).all()
    # eq. (33): share = theta + 0.5 (0.2 - theta) lies between the logit and the guidance
    share = df["share_SR1->SR2"]
    assert (share < 0.6).all()
    res = tomllib.loads((out / "scenario.resolved.toml").read_text())
    assert res["fixed_control"]["perimeter"]["SR1:SR2"] == 0.25
    assert res["fixed_control"]["guidance"]["SR1:SR2"] == [0.2, 0.8]


def test_second_scenario_runs(tmp_path):
    assert main(["run", str(CORRIDOR), "--out", str(tmp_path / "c"), "--no-plots", "--no-progress"]) == 0
    s = json.loads((tmp_path / "c" / "summary.json").read_text())
    assert set(s["avg_accumulation"]) == {"West", "Centre", "East", "EWE", "EEW", "total"}
    assert abs(s["conservation_error_veh"]) < 1e-6


@pytest.mark.parametrize("cmd", [[], ["run"], ["routes"], ["check"]])
def test_help(cmd):
    r = subprocess.run([sys.executable, "-m", "mixflow.cli", *cmd, "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "usage" in r.stdout


def test_check(capsys):
    assert main(["check", str(PAPER)]) == 0
    assert "20 routes" in capsys.readouterr().out


def test_results_are_ordinary_files(paper_run):
    import os
    import stat

    umask = os.umask(0)
    os.umask(umask)
    mode = stat.S_IMODE((paper_run / "summary.json").stat().st_mode)
    assert mode == 0o666 & ~umask


def test_bare_mixflow_lists_the_commands_and_version(capsys):
    assert main([]) == 0
    out = capsys.readouterr().out
    for cmd in ("run", "routes", "check", "reproduce", "calibrate"):
        assert f"    {cmd}" in out
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    from mixflow import __version__

    assert capsys.readouterr().out.strip() == f"mixflow {__version__}"


def test_routes_are_numbered_as_guidance_shares(capsys, paper_spec, tmp_path):
    assert main(["routes", str(PAPER)]) == 0
    out = capsys.readouterr().out.splitlines()
    i = out.index("SR1 -> SR2, 2 alternatives")
    # free flow by hand: 2 x 2083 m / 9 m/s = 463 s; 1138 / 9 + 500 m / (40 / 3.6) + 5 cells x 500 / (80 / 3.6)
    # + 500 / (40 / 3.6) + 1138 / 9 = 455 s
    assert out[i + 1 : i + 3] == [
        "  [0] SR1 -> SR2   (463 s at free flow)",
        "  [1] SR1 -> E12 -> SR2   (455 s at free flow)",
    ]
    # share [0] is the first route's: guidance 1,0 with epsilon 1 sends every SR1 -> SR2 trip on SR1 -> SR2
    o = tmp_path / "g"
    rc = main(
        ["run", str(PAPER), "--policy", "fixed", "--set", "guidance.SR1:SR2=1,0", "--compliance", "1"]
        + ["--out", str(o), "--no-plots", "--no-progress"]
    )
    assert rc == 0
    df = pd.read_csv(o / "timeseries.csv")
    assert (df["share_SR1->SR2"] == 1.0).all() and (df["share_SR1->E12->SR2"] == 0.0).all()


def test_run_lists_what_it_wrote_and_times_the_writing(paper_run, capsys, tmp_path):
    out = tmp_path / "r"
    assert main(["run", str(PAPER), "--out", str(out), "--no-progress"]) == 0
    text = capsys.readouterr().out
    listed = text.split(f"wrote {out}/: ")[1].strip().split(", ")
    assert sorted(listed) == sorted(p.name for p in out.iterdir())
    s = json.loads((out / "summary.json").read_text())
    assert s["wall_s"] > s["simulation_wall_s"] > 0  # writing the figures is in the printed wall time
    assert f"wall {s['wall_s']:.2f} s" in text


def test_policy_with_nothing_to_act_on_warns(capsys, tmp_path):
    import tomli_w

    from .conftest import corridor_one_region

    p = tmp_path / "noboundary.toml"
    p.write_text(tomli_w.dumps(corridor_one_region(horizon=600.0)))
    rc = main(["run", str(p), "--policy", "perimeter", "--out", str(tmp_path / "o"), "--no-plots", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0
    assert err == f"mixflow: warning: {p}: policy perimeter: the scenario has no boundaries: nothing to control\n"


def test_progress_without_a_terminal_is_plain_lines():
    import io

    from mixflow.progress import Progress

    buf = io.StringIO()
    with Progress(5, "cgc", unit="control step", stream=buf, interval=0.0) as p:
        for _ in range(5):
            p.update(1)
    lines = buf.getvalue().splitlines()
    assert len(lines) == 5 and "\r" not in buf.getvalue()
    assert lines[0].startswith("cgc: 1/5 control steps, ") and lines[-1].startswith("cgc: 5/5 control steps")


def test_first_decision_time_leaves_out_the_compilation(monkeypatch, small_spec):
    """The numba compile before the first MPC decision is warmup_s, not part of max_solve_s."""
    import time

    from mixflow.control.mpc import MPCPolicy
    from mixflow.loop import run_policy

    real = MPCPolicy._warm_up

    def slow_warm_up(self):
        time.sleep(1.0)  # as a cold numba cache would
        return real(self) + 1.0

    monkeypatch.setattr(MPCPolicy, "_warm_up", slow_warm_up)
    s = run_policy(small_spec, "ncgc", progress=False).summary()["mpc"]
    assert s["warmup_s"] >= 1.0 and s["max_solve_s"] < 1.0


def test_tasks_installs_only_what_a_job_needs():
    import importlib.util

    from .conftest import ROOT

    spec = importlib.util.spec_from_file_location("tasks", ROOT / "tasks.py")
    tasks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tasks)
    assert "sumo" not in tasks.EXTRAS["case-study"] and "sumo" in tasks.EXTRAS["calibrate"]
    assert tasks.plan(None, "k", tasks.EXTRAS["case-study"]) == ()  # a fresh machine: mixflow alone
    have = {"pyproject": "k", "extras": ["dev", "sumo"]}
    assert tasks.plan(have, "k", tasks.EXTRAS["case-study"]) is None  # nothing to install
    assert tasks.plan({"pyproject": "k", "extras": []}, "k", ("dev", "sumo")) == ("dev", "sumo")
    assert tasks.plan({"pyproject": "old", "extras": ["dev"]}, "k", ()) == ("dev",)  # keep what was there
