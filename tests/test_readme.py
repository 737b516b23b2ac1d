"""The README as a user types it: every code block runs, from a scratch copy, with relative paths.

* ``sh`` blocks run as bash scripts in a copy of the repository (only what git tracks, as a fresh
  clone has), with the repository's environment; ``reproduce`` and ``calibrate`` get ``--quick``
  (the full ones are the slow tests), ``calibrate --network`` and the SUMO study also a small set of their
  runs (``tests/readme.py``); their runs are made once for the session (``tests/shared.py``) and resumed
  here. ``python3 tasks.py test`` is the command running this.
* ``console`` blocks are transcripts: each ``$ command`` runs and its output must be what is shown.
* ``python`` blocks run in that copy too.
* the scenario table names every key of the schema.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mixflow.scenario import Scenario
from mixflow.scenario.load import keys_at

from .readme import README, ROOT, blocks, quick


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    """A copy of the files git tracks (what a fresh clone has), sharing this checkout's environment."""
    dst = tmp_path_factory.mktemp("clone") / "mixflow"
    files = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    for rel in filter(None, files.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    # numba's compiled kernels, which the suite has made by now: the copy's sources keep their times (copy2), so
    # numba loads these instead of compiling every lane count again (the suite's own runs cover compiling)
    for cached in (ROOT / "src").rglob("__pycache__/*.nb[ic]"):
        target = dst / cached.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(cached, target)
    venv = Path(sys.prefix)
    (dst / ".venv").symlink_to(venv)  # tasks.py finds its environment installed for this pyproject.toml
    # a repository of its own, to tell afterwards what the README's commands left outside .gitignore
    git = ["git", "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    subprocess.run(["git", "init", "-q"], cwd=dst, check=True)
    (dst / ".git" / "info" / "exclude").write_text(".venv\n")  # (the link above: this test's, not the README's)
    subprocess.run([*git, "add", "-A"], cwd=dst, check=True)
    subprocess.run([*git, "commit", "-q", "-m", "clone"], cwd=dst, check=True)
    return dst


def env_for(scratch: Path) -> dict:
    bin_dir = str(Path(sys.executable).parent)
    return {
        **os.environ,
        "PATH": bin_dir + os.pathsep + os.environ.get("PATH", ""),
        "PYTHONPATH": str(scratch / "src"),  # the copy's code, not this checkout's
        "MIXFLOW_NO_INSTALL": "1",  # the environment is this checkout's: tasks.py must not install into it
    }


def test_the_readme_has_what_this_file_runs():
    assert len(blocks("sh")) >= 2 and blocks("console") and blocks("python")
    first = blocks("sh")[0]
    assert "python3 tasks.py case-study" in first and "python3 tasks.py test" in first


def test_sh_blocks_run_as_written(
    scratch, case_study_quick, calibration_quick, network_calibration_quick, sumo_study_quick
):
    """Every sh block as typed. The long commands' runs were made once for the session by the same commands
    (tests/shared.py), which their own test files check in depth; their output folders are copied in here, so
    these commands resume them: each finds every run finished and writes its tables, fits and figures."""
    import importlib.util
    import json

    spec = importlib.util.spec_from_file_location("tasks", ROOT / "tasks.py")
    tasks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(tasks)
    try:
        stamp = json.loads((Path(sys.prefix) / ".mixflow-installed").read_text())
    except (OSError, ValueError):
        stamp = None
    key = tasks.hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if tasks.plan(stamp, key, tasks.EXTRAS["test"]) is not None:
        pytest.skip("this environment was not installed by python3 tasks.py for this pyproject.toml")
    for made in (case_study_quick, calibration_quick, network_calibration_quick, sumo_study_quick):
        rel = Path(made["out"]).relative_to(made["folder"])
        shutil.copytree(made["out"], scratch / rel)
    for i, body in enumerate(blocks("sh")):
        script = "set -euo pipefail\n" + quick(body)
        r = subprocess.run(
            ["bash", "-c", script], cwd=scratch, env=env_for(scratch), capture_output=True, text=True, timeout=1200
        )
        tail = f"--- stdout\n{r.stdout[-3000:]}\n--- stderr\n{r.stderr[-3000:]}"
        assert r.returncode == 0, f"block {i}:\n{script}\n{tail}"
        assert "Traceback" not in r.stderr
    # what the "Using it" block wrote is where it says, with relative paths
    for folder in ("out/ngnc", "out/cgc", "out/fixed"):
        assert (scratch / folder / "manifest.json").exists(), folder
    assert (scratch / "out/reproduce/tables.md").exists()
    cal = scratch / "out/cal/calibration.json"
    assert cal.exists() and '"complete": true' in cal.read_text()


def test_console_transcripts_print_what_they_show(scratch):
    for body in blocks("console"):
        cmd, expected = None, []
        items = []
        for line in body.splitlines():
            if line.startswith("$ "):
                if cmd is not None:
                    items.append((cmd, expected))
                cmd, expected = line[2:], []
            else:
                expected.append(line)
        items.append((cmd, expected))
        for cmd, expected in items:
            r = subprocess.run(
                ["bash", "-c", cmd],
                cwd=scratch,
                env=env_for(scratch),
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,  # interleaved, as on a terminal
                text=True,
                timeout=600,
            )
            got = r.stdout.strip().splitlines()
            assert got == [x for x in expected if x.strip()], cmd


def test_python_blocks_run(scratch):
    for body in blocks("python"):
        r = subprocess.run(
            [sys.executable, "-c", body], cwd=scratch, env=env_for(scratch), capture_output=True, text=True, timeout=600
        )
        assert r.returncode == 0, f"{body}\n--- stderr\n{r.stderr[-3000:]}"
        assert r.stderr == "", r.stderr


def _all_keys(loc=()) -> set[str]:
    keys = set()
    for k in keys_at(loc):
        keys.add(k)
        keys |= _all_keys((*loc, k, 0)) | _all_keys((*loc, k, "NAME")) | _all_keys((*loc, k))
    return keys


def test_the_scenario_table_lists_every_key():
    start = README.index("## Describing your own network")
    section = README[start : README.index("\n## ", start + 10)]
    table = "\n".join(x for x in section.splitlines() if x.startswith("|"))
    words = set(re.findall(r"`\[*([A-Za-z_][A-Za-z0-9_.]*)", table))
    words |= {part for w in words for part in w.split(".")}
    missing = sorted(k for k in _all_keys() if k not in words)
    assert not missing, f"keys the README's scenario table does not name: {missing}"
    assert set(Scenario.model_fields) <= words


def test_readme_toml_blocks_parse():
    for body in blocks("toml"):
        tomllib.loads(body)


def test_the_readme_leaves_nothing_untracked(scratch):
    """After every block above ran (this module's tests run in order): what the commands wrote is under out/
    or another ignored folder, nothing is left in the repository beside the files git tracks."""
    r = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=all"], cwd=scratch, capture_output=True, text=True
    )
    assert r.returncode == 0 and r.stdout == "", r.stdout
