#!/usr/bin/env python3
"""Set-up and the project's jobs, with nothing but python3 (3.11+) needed.

    python3 tasks.py case-study [ARGS...]   # the paper's case study (mixflow reproduce)
    python3 tasks.py test [PYTEST ARGS...]  # the test suite
    python3 tasks.py calibrate [ARGS...]    # the SUMO calibration (mixflow calibrate)
    python3 tasks.py bench                  # the model benchmark
    python3 tasks.py venv                   # only create / update .venv

Each creates ./.venv on first use (and again when pyproject.toml changes) and installs
mixflow into it with what that job needs: the case study and the benchmark need mixflow
alone; the tests need the test tools, gymnasium, Eclipse SUMO, Dask, cma, SciPy and pymetis (the extras
``dev``, ``rl``, ``sumo``, ``distributed``, ``optimisers`` and ``city``: the suite runs the SUMO calibration,
checks the environment, sweeps on a Dask cluster, tries every optimiser and imports a real network);
``calibrate`` needs SUMO. Extras installed once are kept.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
STAMP = VENV / ".mixflow-installed"
#: the test suite's workers (pytest-xdist): one per core, at most four (more would only crowd the timing tests)
TEST_WORKERS = max(1, min(4, os.cpu_count() or 1))


#: the optional extras (pyproject.toml) each job needs
EXTRAS = {
    "case-study": (),
    "bench": (),
    "calibrate": ("sumo",),
    "test": ("dev", "rl", "sumo", "distributed", "optimisers", "city"),
    "venv": ("dev", "rl", "sumo", "distributed", "optimisers", "city"),
}


def plan(stamp: dict | None, pyproject_key: str, needed) -> tuple[str, ...] | None:
    """The extras to install now, or None when the environment already has what is needed.

    ``stamp`` is what the last install recorded (``{"pyproject": key, "extras": [...]}``): an install
    for the same pyproject.toml that covered ``needed`` is enough; otherwise install ``needed``
    together with what was there (so that running the case study does not drop the test tools).
    """
    needed = set(needed)
    if stamp and stamp.get("pyproject") == pyproject_key:
        have = set(stamp.get("extras", ()))
        if needed <= have:
            return None
        return tuple(sorted(needed | have))
    have = set(stamp.get("extras", ())) if stamp else set()
    return tuple(sorted(needed | have))


def _read_stamp() -> dict | None:
    try:
        return json.loads(STAMP.read_text())
    except (OSError, ValueError):
        return None


def ensure_venv(job: str) -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - tasks.py runs on whatever python3 is there
        sys.exit(f"tasks.py: Python 3.11 or newer is needed (this is {sys.version.split()[0]})")
    key = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    extras = plan(_read_stamp() if PY.exists() else None, key, EXTRAS[job])
    if extras is None:
        return
    if os.environ.get("MIXFLOW_NO_INSTALL"):  # set by the test that runs the README's commands
        sys.exit(f"tasks.py: {VENV} needs mixflow{list(extras)} installed, and MIXFLOW_NO_INSTALL is set")
    if not PY.exists():
        print(f"tasks.py: creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
    target = f".[{','.join(extras)}]" if extras else "."
    print(f"tasks.py: installing mixflow{target[1:]} into {VENV}", flush=True)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "-e", target], cwd=ROOT, check=True)
    STAMP.write_text(json.dumps({"pyproject": key, "extras": list(extras)}))


def run(cmd: list[str]) -> int:
    return subprocess.call(cmd, cwd=ROOT)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    job, rest = argv[0], argv[1:]
    commands = {
        "venv": None,
        # the suite on pytest-xdist's workers, a test file to each (its module fixtures run once), at most four,
        # the longest files first (tests/conftest.py: LONGEST_FIRST)
        "test": [str(PY), "-m", "pytest", "-n", str(TEST_WORKERS), "--dist", "loadfile", "--no-loadscope-reorder"]
        + rest,
        "case-study": [str(BIN / "mixflow"), "reproduce", *rest],
        "calibrate": [str(BIN / "mixflow"), "calibrate", *rest],
        "bench": [str(PY), "benchmarks/bench_model.py", *rest],
    }
    if job in commands:
        ensure_venv(job)
        return 0 if commands[job] is None else run(commands[job])
    print(f"tasks.py: unknown job {job!r} (case-study, test, calibrate, bench, venv)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
