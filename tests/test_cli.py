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
