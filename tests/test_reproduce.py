"""`mixflow reproduce` end to end: quick in the default suite, full under -m slow."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mixflow.cli import main
from mixflow.experiments.casestudy import RUNS

from .conftest import PAPER

FIGURES = (
    "fig10_ngnc.png",
    "fig11_mu_sweep.png",
    "fig12_ncgc.png",
    "fig13_cgc.png",
    "fig14_mfd_trajectories.png",
    "fig15_totals.png",
    "fig16_eps_sweep.png",
)


def _check_outputs(out):
    for f in ("tables.md", "tables.csv", "summaries.json", "readings.md", "readings.json", *FIGURES):
        assert (out / f).stat().st_size > 0, f
    r = json.loads((out / "readings.json").read_text())
    assert set(r["readings"]) == {"paper", "instantaneous-mu-per-min", "instantaneous-mu-per-s", "queue-aware-mu-per-s"}
    for x in r["readings"].values():
        for key in ("ngnc", "ncgc", "cgc", "cgc_eps0"):
            assert x[key] > 0
        assert set(x["mu_sweep"]) == {"0.05", "0.5", "2"}
        assert x["ncgc_vs_ngnc_pct"] == pytest.approx(100 * (x["ncgc"] / x["ngnc"] - 1))
    assert r["paper"]["ncgc_vs_ngnc_pct"] == pytest.approx(-10.2, abs=0.05)
    md = (out / "readings.md").read_text()
    assert md.count("| travel times ") == 2 * 4  # one row per reading in each of its two tables
    s = json.loads((out / "summaries.json").read_text())
    assert set(s) == {r.name for r in RUNS}
    assert max(abs(v["conservation_error_veh"]) for v in s.values()) < 1e-6
    md = (out / "tables.md").read_text()
    assert "Table II" in md and "Table III" in md and "| NGNC |" in md and "5354" in md
    csv = (out / "tables.csv").read_text().splitlines()
    assert csv[0] == "table,policy,column,ours,paper,difference_pct" and len(csv) == 1 + 2 * 3 * 5
    manifest = json.loads((out / "manifest.json").read_text())  # every file the folder holds, read from disk
    on_disk = sorted(
        p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and not p.name.startswith(".")
    )
    assert sorted(manifest["files"]) == [f for f in on_disk if f != "manifest.json"]
    assert "readings.md" in manifest["files"] and any(f.startswith("runs/readings/") for f in manifest["files"])
    return s


def test_reproduce_quick_interrupted_completed_and_resumed(case_study_quick, tmp_path):
    """The README's ``mixflow reproduce --out out/reproduce --quick`` (tests/shared.py): Ctrl-C while the
    workers run gives status 130, one line, every worker gone, the folder marked INCOMPLETE; the same command
    completes it (every output, no temporary file left); a third run reruns nothing."""
    import subprocess
    import sys

    from .conftest import SUBPROCESS_ENV
    from .shared import copy_of

    i = case_study_quick["interrupted"]
    assert (i["rc"], i["stderr"], i["left"]) == (130, "mixflow: interrupted\n", {})
    assert i["incomplete"] and not i["manifest"]
    assert case_study_quick["returncode"] == 0, case_study_quick["stderr"][-3000:]
    out = Path(case_study_quick["out"])
    assert not (out / "INCOMPLETE").exists() and not list(out.rglob(".*.tmp"))
    s = _check_outputs(out)
    assert s["cgc"]["mpc"]["decisions"] == 180
    assert s["cgc"]["avg_accumulation"]["total"] < s["ngnc"]["avg_accumulation"]["total"]
    folder = copy_of(case_study_quick["folder"], tmp_path / "copy")
    stamps = {p: p.stat().st_mtime_ns for p in folder.glob("out/reproduce/runs/**/summary.json")}
    again = subprocess.run(
        [sys.executable, "-m", "mixflow.cli", *case_study_quick["argv"]],
        cwd=folder, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert again.returncode == 0, again.stderr[-3000:]
    assert "27 run(s) already finished" in again.stdout  # 9 + 3 other readings x 6
    assert len(stamps) == 27 and {p: p.stat().st_mtime_ns for p in stamps} == stamps  # none run again
    # a run whose inputs changed is not reused: its fingerprint differs
    meta = json.loads((out / "runs" / "ngnc" / "summary.json").read_text())
    assert len(meta["fingerprint"]) == 16
    # (its runs go through experiments.runs.run_jobs, as every study's: a Dask worker SIGKILLed mid-study is
    # tested with the sweep, test_sweep.py, and SUMO runs on Dask with calibrate --network)


@pytest.mark.slow
def test_reproduce_full(tmp_path):
    out = tmp_path / "full"
    assert main(["reproduce", "--out", str(out), "--no-progress", "--scenario", str(PAPER)]) == 0
    s = _check_outputs(out)
    acc = {p: s[p]["avg_accumulation"]["total"] for p in ("ngnc", "ncgc", "cgc")}
    assert acc["cgc"] < 0.8 * acc["ngnc"] and acc["ncgc"] < acc["ngnc"]
