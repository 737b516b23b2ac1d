"""The suite's long runs, each made once per test session and shared by the tests that read it.

The README's long commands (the quick case study, the quick calibrations, the quick SUMO study) are what
their own test files check in depth and what ``test_readme.py`` types: :func:`once` makes each of them once,
in a folder of the session's temporary root, whichever test asks first (on pytest-xdist's workers the others
wait for it under a file lock), and hands the others what it left. The folders are for reading: a test that
changes what is in one works on a copy (:func:`copy_of`). Each run types the README's command, from a folder
that holds the repository's ``scenarios/`` as a clone does, so the README's own run of it finds every run
finished (the store's fingerprints) and the test of the README checks the command, not the runs again.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from . import readme
from .conftest import PAPER, ROOT, SUBPROCESS_ENV, sumo_or_skip


def _root(tmp_path_factory) -> Path:
    """The session's own temporary folder: shared by pytest-xdist's workers (each has a folder in it)."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared"
    root.mkdir(exist_ok=True)
    return root


def once(tmp_path_factory, name: str, make) -> dict:
    """``make(folder)`` (a JSON value) called once per session, ``folder`` empty at first; every caller gets
    its value, or the skip or failure it ended with."""
    root = _root(tmp_path_factory)
    folder, done = root / name, root / f"{name}.json"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes (or its process ends)
        if not done.exists():
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir()
            try:
                value = {"value": make(folder)}
            except pytest.skip.Exception as exc:
                value = {"skip": str(exc)}
            except BaseException as exc:
                done.write_text(json.dumps({"error": f"{type(exc).__name__}: {exc}"}))
                raise
            done.write_text(json.dumps(value))
    value = json.loads(done.read_text())
    if "skip" in value:
        pytest.skip(value["skip"])
    if "error" in value:
        pytest.fail(f"the shared run {name!r} failed (in the test that made it): {value['error']}")
    return value["value"]


def copy_of(folder: str | Path, dst: Path) -> Path:
    """A copy of a shared run's folder, for a test that changes it."""
    shutil.copytree(folder, dst, symlinks=True)
    return dst


def _cli(argv, cwd: Path, timeout_s: float = 900.0) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "mixflow.cli", *argv],
        cwd=cwd, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=timeout_s,
    )  # fmt: skip
    return {"returncode": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr}


def _typed(argv, folder: Path) -> dict:
    """``mixflow ARGV`` typed in ``folder``: its output folder, and its exit status and output."""
    return {
        "folder": str(folder),
        "out": str(folder / argv[argv.index("--out") + 1]),
        "argv": argv,
        **_cli(argv, folder),
    }


def _clone_like(folder: Path) -> None:
    """What the README's relative paths need of a clone: the scenarios."""
    shutil.copytree(ROOT / "scenarios", folder / "scenarios")


def _interrupted(argv, folder: Path, wait_for, out: Path, settle_s: float) -> dict:
    """``mixflow ARGV --jobs 2`` started in a session of its own, Ctrl-C'd (the whole process group, as a
    terminal does) ``settle_s`` after ``wait_for`` saw its workers busy: its exit status, stderr, the runs
    started by then, the processes it left."""
    from .test_processes import _end, _wait_gone, _wait_or_stacks

    with open(folder / "stdout.txt", "w") as so, open(folder / "stderr.txt", "w") as se:
        proc = subprocess.Popen(
            [sys.executable, "-m", "mixflow.cli", *argv, "--jobs", "2"],
            cwd=folder, env=SUBPROCESS_ENV, stdout=so, stderr=se, start_new_session=True,
        )  # fmt: skip
    seen: dict[int, int] = {}
    try:
        seen = wait_for(proc, folder)
        started = sorted(p.name for p in (out / "runs").iterdir()) if (out / "runs").is_dir() else []
        time.sleep(settle_s)
        os.killpg(proc.pid, signal.SIGINT)
        rc = _wait_or_stacks(proc, 300, folder)
        left = _wait_gone(seen, 10.0)
    finally:
        _end(proc, seen)
    return {
        "rc": rc,
        "stderr": (folder / "stderr.txt").read_text(),
        "left": {str(k): v for k, v in left.items()},
        "started": started,
        "incomplete": (out / "INCOMPLETE").exists(),
        "manifest": (out / "manifest.json").exists(),
        "tmp": [str(p) for p in out.rglob(".*.tmp")],
    }


def case_study(folder: Path) -> dict:
    """The README's ``mixflow reproduce --out out/reproduce --quick``: broken off by Ctrl-C while its two
    workers run, then typed again to the end."""
    from .test_processes import _wait_for_workers

    argv = readme.command(r"mixflow reproduce --out")
    out = folder / argv[argv.index("--out") + 1]
    _clone_like(folder)
    interrupted = _interrupted(argv, folder, lambda p, cwd: _wait_for_workers(p, cwd, out=out), out, 1.0)
    return {"folder": str(folder), "out": str(out), "argv": argv, "interrupted": interrupted, **_cli(argv, folder)}


def calibration(folder: Path) -> dict:
    """``calibrate --quick`` as typed in a shell (relative --out and --as: SUMO runs in each run's folder, not
    in this cwd) into the README's out/cal, broken off by Ctrl-C while SUMO runs, then run again to the end."""
    from .test_processes import _wait_for_sumo

    sumo_or_skip()
    argv = ["calibrate", "--quick", "--out", "out/cal", "--write-scenario", str(PAPER), "--as", "calibrated.toml"]
    out = folder / "out" / "cal"
    interrupted = _interrupted(argv, folder, _wait_for_sumo, out, 0.0)
    interrupted["finished"] = sorted(p.parent.name for p in out.glob("runs/*/result.json"))
    return {"folder": str(folder), "out": str(out), "argv": argv, "interrupted": interrupted, **_cli(argv, folder)}


def network_calibration(folder: Path) -> dict:
    """The README's ``mixflow calibrate --network ... --quick`` (one fitting scale)."""
    sumo_or_skip()
    pytest.importorskip("libsumo")
    argv = readme.command(r"calibrate --network")
    _clone_like(folder)
    return _typed(argv, folder)


def sumo_study(folder: Path) -> dict:
    """The README's ``mixflow reproduce --plant sumo ... --quick`` (two policies, two route choices)."""
    sumo_or_skip()
    argv = readme.command(r"reproduce --plant sumo --controller-model")
    _clone_like(folder)
    return _typed(argv, folder)
