"""The command line end to end: outputs, columns, summary keys, help."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pandas as pd
import pytest

from mixflow.cli import main
from mixflow.scenario import load_scenario

from .conftest import CORRIDOR, PAPER, SUBPROCESS_ENV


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


class _Clock:
    """A clock that moves only when told: what a run reports as compiling, simulating and deciding can then be
    checked exactly, whatever the machine's load."""

    def __init__(self):
        self.t = 0.0

    def perf_counter(self):
        return self.t

    def sleep(self, s):
        self.t += s


def test_compiling_is_counted_apart_from_the_run_and_its_decisions(monkeypatch, capsys, small_spec):
    """A kernel missing from numba's cache is compiled before the first step, said on stderr, and its time is
    compile_s: not in the simulation's wall_s, not in the MPC's first decision (warmup_s is what is left)."""
    from mixflow.control import mpc
    from mixflow.loop import run_policy
    from mixflow.model import compiled

    clock = _Clock()
    for mod in (mpc, compiled):
        monkeypatch.setattr(mod, "time", clock)
    monkeypatch.setattr("mixflow.loop.time", clock)
    real_load, real_compile, seen = compiled._load, compiled._compile, []

    def load(spec, k):  # every kernel missing once
        if k not in seen:
            seen.append(k)
            return False
        return real_load(spec, k)

    def compile_(spec, k):
        real_compile(spec, k)  # (from the cache: the suite compiled it)
        clock.sleep(100.0)  # as a cold cache would

    class Done:  # a job finished as it started: its thread's or child's compiling, here and now
        def __init__(self, here, k, spec=None):
            compile_(spec or compiled._any_spec(), k)  # (a thread would not see the clock move)
            self.here = here

        def poll(self):
            return 0

        def check(self):
            pass

        def kill(self):
            pass

    monkeypatch.setattr(compiled, "_load", load)
    monkeypatch.setattr(compiled, "_compile", compile_)
    monkeypatch.setattr(compiled, "_start_here", lambda spec, k: Done(True, k, spec))
    monkeypatch.setattr(compiled, "_start_child", lambda k: Done(False, k))
    s = run_policy(small_spec, "ncgc", progress=False).summary()
    kernels = sorted({compiled.Kernel(False, 1), compiled.kernel_for(small_spec.scenario.control.mpc.particles)})
    assert seen == kernels  # the plant's and the swarm's, each looked for once
    assert s["compile_s"] == 100.0 * len(kernels)
    assert s["wall_s"] == 0.0 and s["mpc"]["max_solve_s"] == 0.0 and s["mpc"]["warmup_s"] == 0.0
    err = capsys.readouterr().err
    assert err.count("compiling the model for this machine, once") == 1 and compiled.describe(kernels) in err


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


def test_the_suite_hands_out_its_longest_files_first(request):
    """tests/conftest.py's LONGEST_FIRST names test files that exist, and this session's collection starts with
    them, in that order; ``python3 tasks.py test`` tells pytest-xdist to keep that order."""
    from . import conftest

    here = Path(__file__).parent
    assert all((here / name).is_file() for name in conftest.LONGEST_FIRST), conftest.LONGEST_FIRST
    files = list(dict.fromkeys(item.path.name for item in request.session.items))
    named = [f for f in files if f in conftest.LONGEST_FIRST]
    assert named == [f for f in conftest.LONGEST_FIRST if f in files] and files[: len(named)] == named
    assert '"--dist", "loadfile", "--no-loadscope-reorder"' in (here.parent / "tasks.py").read_text()


def test_run_check_and_routes_take_scenario_keys_and_a_demand_scale(tmp_path, capsys):
    """--override KEY=VALUE (the dotted keys of sweep --grid) and --demand-scale X change the scenario as run;
    scenario.resolved.toml holds the result and names them; a bad key is one line."""
    base = load_scenario(PAPER)
    out = tmp_path / "o"
    args = ["--override", "simulation.horizon_s=1800", "--override", "regions.SR1.xi=1.5", "--demand-scale", "0.5"]
    assert main(["run", str(PAPER), *args, "--out", str(out), "--no-plots", "--no-progress"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["horizon_s"] == 1800.0 and len(pd.read_csv(out / "timeseries.csv")) == 180
    text = (out / "scenario.resolved.toml").read_text()
    assert "# command-line values: --override simulation.horizon_s=1800 --override regions.SR1.xi=1.5 " in text
    run = tomllib.loads(text)
    assert run["regions"][0]["xi"] == 1.5 and run["regions"][1]["xi"] == base.regions[1].xi
    for d0, d1 in zip(base.demand, run["demand"], strict=True):  # demand and initial load halved, by hand
        assert d1["rate_veh_s"] == pytest.approx(0.5 * d0.rate_veh_s)
    assert run["regions"][0]["initial_accumulation_veh"] == pytest.approx(
        0.5 * base.regions[0].initial_accumulation_veh
    )
    capsys.readouterr()
    assert main(["check", str(PAPER), "--override", "simulation.horizon_s=1800"]) == 0
    assert "180 steps" in capsys.readouterr().out
    assert main(["routes", str(PAPER), "--override", "routes.max_per_od=1"]) == 0
    assert "alternatives" not in capsys.readouterr().out  # one route per OD pair
    for bad, words in (
        ("simulation.horizn_s=3", "simulation.horizn_s: unknown key (did you mean 'horizon_s'?)"),
        ("regions.SR3.xi=1", "--override regions.SR3.xi: regions has no entry named 'SR3'"),
        ("behaviour.compliance=2", "behaviour.compliance: "),
        ("plant:demand.scale=2", "plant: and controller: keys are for `mixflow sweep`"),
        ("simulation.horizon_s", "expected KEY=VALUE"),
    ):
        assert main(["check", str(PAPER), "--override", bad]) == 2, bad
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and words in err, (bad, err)
    assert main(["run", str(PAPER), "--demand-scale", "-1", "--out", str(tmp_path / "x")]) == 2
    assert "--demand-scale: must be a positive number" in capsys.readouterr().err


def test_a_packaged_scenario_is_named_where_a_file_goes(tmp_path, capsys, monkeypatch):
    """`mixflow scenarios` lists them; a name (paper, readings/...) goes where a scenario file does; a file of
    that name wins; an unknown one is one line naming the packaged ones."""
    import mixflow.scenarios

    monkeypatch.chdir(tmp_path)
    assert main(["scenarios"]) == 0
    listing = capsys.readouterr().out
    assert all(f"  {n} " in listing for n in mixflow.scenarios.names())
    assert main(["scenarios", "corridor3"]) == 0
    assert capsys.readouterr().out.strip() == str(mixflow.scenarios.path("corridor3"))
    assert main(["scenarios", "corridor3", "--out", "mine/city.toml"]) == 0
    assert (tmp_path / "mine/city.toml").read_text() == mixflow.scenarios.path("corridor3").read_text()
    assert main(["scenarios", "corridor3", "--out", "mine/city.toml"]) == 2  # never overwritten
    assert main(["scenarios", "papr"]) == 2
    assert "did you mean 'paper'?" in capsys.readouterr().err
    assert main(["check", "readings/queue-aware-mu-per-s"]) == 0
    assert main(["run", "paper", "--override", "simulation.horizon_s=600", "--out", "o", "--no-plots"]) == 0
    assert json.loads((tmp_path / "o/summary.json").read_text())["scenario"] == "paper"
    (tmp_path / "paper").write_text("not = [toml")  # a file of that name is the file
    capsys.readouterr()
    assert main(["check", "paper"]) == 2 and "paper: (toml): invalid TOML" in capsys.readouterr().err
    assert main(["check", "no-such"]) == 2
    err = capsys.readouterr().err
    assert "no such file (nor a scenario that comes with mixflow: corridor3, paper" in err and err.count("\n") == 1


def test_the_summary_says_what_the_wall_time_covers(tmp_path):
    """wall_s counts from the start of the process (Python and the imports), and its parts add up to it."""
    out = tmp_path / "o"
    r = subprocess.run(
        [sys.executable, "-m", "mixflow.cli", "run", str(PAPER), "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        env=SUBPROCESS_ENV,
    )
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    t = s["timing"]
    assert t["start_s"] > 0 and t["writing_s"] > 0 and t["compile_s"] > 0  # (loading the compiled model)
    assert sum(t.values()) == pytest.approx(s["wall_s"], abs=0.05)  # (run_policy's own set-up, a few ms)
    assert "from the start of the process" in s["wall_s_covers"]
    assert f"wall {s['wall_s']:.2f} s = start {t['start_s']:.2f} + scenario" in r.stdout


def test_demand_scale_and_overrides_reach_the_controllers_model_too():
    """`run --controller-model M --demand-scale X --override K=V`: the MPC predicts with M at X times its demand
    and with K = V, as the plant runs (sweep's plain keys change both)."""
    import numpy as np

    from mixflow.cli.app import build_parser
    from mixflow.cli.common import load
    from mixflow.cli.run import controller_model

    argv = ["run", str(PAPER), "--policy", "cgc", "--controller-model", str(CORRIDOR.parent / "paper-sumo-meso.toml"),
            "--demand-scale", "0.5", "--override", "simulation.horizon_s=1800", "--out", "x"]  # fmt: skip
    args = build_parser().parse_args(argv)
    _, spec = load(args.scenario, demand_scale=0.5, overrides=[("simulation.horizon_s", 1800)])
    model, _ = controller_model(args, spec, None)
    _, full = load(args.controller_model)
    assert model.n_steps == 180 and np.allclose(model.demand, 0.5 * full.demand[:180])


def test_set_values_are_for_the_fixed_policy_only(tmp_path, capsys):
    """--set with another policy: one line naming --set and the first value, exit 2, no folder."""
    out = tmp_path / "o"
    rc = main(["run", str(PAPER), "--policy", "ngnc", "--set", "perimeter.SR1:SR2=0.5", "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "--set" in err and "perimeter.SR1:SR2" in err, err
    assert "fixed policy only" in err and not out.exists()
