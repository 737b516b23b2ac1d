"""Output folders hold one whole run or none: staging and rename, one writer, no leftovers, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mixflow.cli import main
from mixflow.experiments.casestudy import RUNS, reproduce
from mixflow.outdir import RunFolder, locked

from .conftest import CORRIDOR, PAPER, SUBPROCESS_ENV


def run(capsys, out, *extra, scenario=PAPER):
    rc = main(["run", str(scenario), "--out", str(out), "--no-progress", *extra])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def listing(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}


def leftovers(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if p.name.startswith("."))


def manifest_files(folder: Path) -> set[str]:
    return set(json.loads((folder / "manifest.json").read_text())["files"]) | {"manifest.json"}


def test_a_run_replaces_an_earlier_one_whole_and_says_so(capsys, tmp_path):
    out = tmp_path / "o"
    rc, _, err = run(capsys, out, "--no-plots")
    assert rc == 0 and err == ""
    rc, _, _ = run(capsys, out, scenario=CORRIDOR)
    assert rc == 0
    pngs = {"overview.png", "density.png", "mfd.png"}
    assert pngs <= listing(out)
    rc, stdout, err = run(capsys, out, "--no-plots")
    assert rc == 0
    assert err == f"mixflow: replaced the earlier run in {out}\n"
    assert listing(out) == manifest_files(out)  # the corridor run's figures are gone
    assert not (pngs & listing(out))
    assert json.loads((out / "summary.json").read_text())["scenario"] == "paper"
    assert leftovers(tmp_path) == []  # no staging folder, no lock file
    for f in manifest_files(out):
        assert f in stdout  # every file written is listed


def test_a_folder_that_is_not_a_run_is_never_replaced(capsys, tmp_path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    rc, _, err = run(capsys, out, "--no-plots")
    assert rc == 2 and "not a mixflow output folder" in err and err.count("\n") == 1
    assert (out / "thesis.tex").read_text() == "precious"
    assert leftovers(tmp_path) == []


def test_a_second_writer_is_refused(capsys, tmp_path):
    out = tmp_path / "o"
    with locked(out):
        rc, _, err = run(capsys, out, "--no-plots")
    assert rc == 2
    assert err == (
        f"mixflow: {out}: --out: another mixflow process (pid {os.getpid()}) is writing this folder; "
        "wait for it or choose another --out\n"
    )
    assert not out.exists()
    rc, _, _ = run(capsys, out, "--no-plots")  # the lock is gone with its holder
    assert rc == 0


def test_simultaneous_runs_never_mix_their_files(tmp_path):
    out = tmp_path / "shared"
    cmds = [
        [sys.executable, "-m", "mixflow.cli", "run", str(PAPER), "--out", str(out), "--no-progress"],
        [sys.executable, "-m", "mixflow.cli", "run", str(CORRIDOR), "--out", str(out), "--no-progress", "--no-plots"],
    ]
    for _ in range(3):
        procs = [subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=SUBPROCESS_ENV) for c in cmds]
        res = [(p.wait(timeout=300), p.stderr.read().decode()) for p in procs]
        assert all(rc in (0, 2) for rc, _ in res) and any(rc == 0 for rc, _ in res), res
        for rc, err in res:
            assert "Traceback" not in err
            if rc == 2:
                assert "another mixflow process" in err
        assert listing(out) == manifest_files(out)  # one whole run, whichever
        assert leftovers(tmp_path) == []


def test_an_unwritable_out_fails_before_any_work(capsys, tmp_path, monkeypatch):
    import mixflow.loop

    def no_simulation(*a, **k):
        raise AssertionError("simulated before checking the output folder")

    monkeypatch.setattr(mixflow.loop, "run_policy", no_simulation)
    f = tmp_path / "file"
    f.write_text("x")
    for out in (f, f / "sub", Path("/proc/mixflow-no-such/out")):
        rc, _, err = run(capsys, out)
        assert rc == 2 and "--out" in err and err.count("\n") == 1 and "Traceback" not in err, err
    if os.geteuid() != 0:  # root writes into read-only folders
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        try:
            rc, _, err = run(capsys, ro / "o")
            assert rc == 2 and "--out" in err
        finally:
            ro.chmod(0o755)


def test_interrupted_while_writing_leaves_the_earlier_run(capsys, tmp_path, monkeypatch):
    import mixflow.plotting

    out = tmp_path / "o"
    assert run(capsys, out, "--no-plots")[0] == 0
    before = {f: (out / f).read_bytes() for f in listing(out)}
    calls = []
    real = mixflow.plotting.save_figure

    def interrupt_second(fig, path):
        calls.append(path)
        if len(calls) == 2:
            raise KeyboardInterrupt
        real(fig, path)

    monkeypatch.setattr(mixflow.plotting, "save_figure", interrupt_second)
    rc, _, err = run(capsys, out)
    assert rc == 130 and err == "mixflow: interrupted\n"
    assert {f: (out / f).read_bytes() for f in listing(out)} == before
    assert leftovers(tmp_path) == []
    assert not list(tmp_path.rglob("*.tmp"))


def test_run_folder_removes_its_staging_on_error(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(RuntimeError), RunFolder(out) as f:
        (f.path / "half.csv").write_text("x")
        raise RuntimeError("boom")
    assert not out.exists() and leftovers(tmp_path) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="signals to a process group")
@pytest.mark.parametrize(
    ("sig", "rc_expected", "line"),
    [(signal.SIGINT, 130, "mixflow: interrupted\n"), (signal.SIGTERM, 143, "mixflow: terminated\n")],
)
def test_ctrl_c_or_sigterm_during_mpc_exits_quietly_and_writes_nothing(tmp_path, sig, rc_expected, line):
    """Ctrl-C (SIGINT to the process group) exits 130, SIGTERM to the process (``kill PID``) 143: each with one
    line, the staging folder removed, nothing written."""
    out = tmp_path / "cgc"
    p = subprocess.Popen(
        [sys.executable, "-m", "mixflow.cli", "run", str(PAPER), "--policy", "cgc", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=SUBPROCESS_ENV,
        start_new_session=True,
    )
    try:
        t_end = time.monotonic() + 120
        while not list(tmp_path.glob(".cgc.staging-*")) and time.monotonic() < t_end and p.poll() is None:
            time.sleep(0.1)
        time.sleep(2.0)  # into the MPC loop
        if sig == signal.SIGINT:
            os.killpg(p.pid, sig)
        else:
            os.kill(p.pid, sig)
        rc = p.wait(timeout=300)
        err = p.stderr.read().decode()
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == rc_expected and err.endswith(line) and "Traceback" not in err, err
    assert not out.exists()
    assert leftovers(tmp_path) == []


# ------------------------------------------------------------------------------ manifests of whole folders


def test_a_folder_manifest_lists_every_file_it_holds(tmp_path):
    """write_folder_manifest (calibrate, calibrate --network, sweep): every plain file, nested ones by their
    relative path, with its size; not the manifest itself, hidden temp files of writes in progress, or what is
    left out; rewritten, it matches the folder as it is then."""
    from mixflow.outdir import folder_files, write_folder_manifest

    out = tmp_path / "f"
    (out / "runs" / "a").mkdir(parents=True)
    (out / "runs" / "a" / "result.json").write_text("{}")
    (out / "runs" / "b.json").write_text("[1]")
    (out / "table.csv").write_text("x\n1\n")
    (out / "INCOMPLETE").write_text("busy")
    (out / ".table.csv.abc.tmp").write_text("half")  # an atomic write in progress
    (out / ".hidden").mkdir()
    (out / ".hidden" / "x").write_text("")
    files = write_folder_manifest(out, command="mixflow test", extra={"runs": 2}, leave_out=("INCOMPLETE",))
    assert files == ["runs/a/result.json", "runs/b.json", "table.csv"]
    man = json.loads((out / "manifest.json").read_text())
    assert man["files"] == {"runs/a/result.json": 2, "runs/b.json": 3, "table.csv": 4}
    assert man["command"] == "mixflow test" and man["runs"] == 2 and man["complete"] is True and "mixflow" in man
    (out / "runs" / "b.json").unlink()
    (out / "fig.png").write_bytes(b"\x89PNG")
    assert folder_files(out) == ["INCOMPLETE", "fig.png", "runs/a/result.json", "table.csv"]
    write_folder_manifest(out, command="mixflow test")
    assert set(json.loads((out / "manifest.json").read_text())["files"]) == set(folder_files(out))


# ------------------------------------------------------------------------------ reproduce: resumable folders

ONE = (RUNS[0],)  # NGNC alone: a resumable case study in a second


def test_reproduce_recomputes_a_damaged_run_and_cleans_up(tmp_path, capsys):
    out = tmp_path / "rep"
    reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=False)
    assert not (out / "INCOMPLETE").exists()
    assert manifest_files(out) <= listing(out)
    rec = out / "runs" / "ngnc" / "records.npz"
    good = np.load(rec)["records"]
    rec.write_bytes(rec.read_bytes()[:100])  # truncated, as by a killed writer or a full disk
    stale = out / "runs" / "ngnc" / ".summary.json.abc123.tmp"
    stale.write_text("half")
    capsys.readouterr()
    reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=True)
    assert "already finished" not in capsys.readouterr().out  # recomputed, not skipped
    np.testing.assert_array_equal(np.load(rec)["records"], good)
    assert not stale.exists()
    reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=True)
    assert "1 run(s) already finished" in capsys.readouterr().out


def test_reproduce_does_not_trust_edited_results(tmp_path, capsys):
    """A finished run's summary and records carry a checksum: a TTS doubled by hand, or records replaced by
    zeros of the right shape, make the run one to do again, and the tables come from the recomputed run."""
    import json

    out = tmp_path / "rep"
    first = reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=False)
    summary = out / "runs" / "ngnc" / "summary.json"
    s = json.loads(summary.read_text())
    s["tts_veh_h"] *= 2
    summary.write_text(json.dumps(s))
    capsys.readouterr()
    again = reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=True)
    assert "already finished" not in capsys.readouterr().out
    assert again["ngnc"]["tts_veh_h"] == first["ngnc"]["tts_veh_h"]
    rec = out / "runs" / "ngnc" / "records.npz"
    with np.load(rec) as z:
        zeros = {k: np.zeros_like(z[k]) for k in z.files}
    np.savez_compressed(rec, **zeros)
    reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=True)
    assert "already finished" not in capsys.readouterr().out
    assert np.load(rec)["records"].any()


def test_reproduce_marks_an_unfinished_folder(tmp_path, monkeypatch):
    import mixflow.experiments.casestudy as cs

    out = tmp_path / "rep"

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(cs, "write_outputs", interrupted)
    with pytest.raises(KeyboardInterrupt):
        reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=False)
    assert (out / "INCOMPLETE").exists() and not (out / "manifest.json").exists()
    assert "run the same command again" in (out / "INCOMPLETE").read_text()
    monkeypatch.undo()
    reproduce(str(PAPER), str(out), quick=True, runs=ONE, readings=[], progress=False)
    assert not (out / "INCOMPLETE").exists() and (out / "manifest.json").exists()


def test_reproduce_refuses_a_second_writer(tmp_path, capsys):
    out = tmp_path / "rep"
    with locked(out):
        rc = main(["reproduce", "--quick", "--out", str(out), "--scenario", str(PAPER), "--no-progress"])
    assert rc == 2 and "another mixflow process" in capsys.readouterr().err


def test_calibrate_refuses_a_second_writer(tmp_path, capsys):
    pytest.importorskip("sumolib")
    out = tmp_path / "cal"
    with locked(out):
        rc = main(["calibrate", "--quick", "--out", str(out)])
    assert rc == 2 and "another mixflow process" in capsys.readouterr().err
    assert not (out / "runs").exists()  # refused before any SUMO run
