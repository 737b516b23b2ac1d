#!/usr/bin/env python3
"""Set-up and the project's jobs, with nothing but python3 (3.11+) needed.

    python3 tasks.py case-study [ARGS...]   # the paper's case study (mixflow reproduce)
    python3 tasks.py test [PYTEST ARGS...]  # the test suite
    python3 tasks.py calibrate [ARGS...]    # the SUMO calibration (mixflow calibrate)
    python3 tasks.py bench                  # the model benchmark
    python3 tasks.py venv                   # only create / update .venv

Each creates ./.venv on first use (and again when pyproject.toml changes) and installs
mixflow into it with its test tools and Eclipse SUMO (the optional extra ``sumo``).
"""

from __future__ import annotations

import hashlib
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


def ensure_venv(extras: str = "dev,sumo") -> None:
    if sys.version_info < (3, 11):  # noqa: UP036 - tasks.py runs on whatever python3 is there
        sys.exit(f"tasks.py: Python 3.11 or newer is needed (this is {sys.version.split()[0]})")
    key = hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + extras.encode()).hexdigest()
    if STAMP.exists() and STAMP.read_text().strip() == key and PY.exists():
        return
    if not PY.exists():
        print(f"tasks.py: creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
    print(f"tasks.py: installing mixflow[{extras}] into {VENV}", flush=True)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run([str(PY), "-m", "pip", "install", "--quiet", "-e", f".[{extras}]"], cwd=ROOT, check=True)
    STAMP.write_text(key)


def run(cmd: list[str]) -> int:
    return subprocess.call(cmd, cwd=ROOT)


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    job, rest = argv[0], argv[1:]
    if job == "venv":
        ensure_venv()
        return 0
    if job == "test":
        ensure_venv()
        return run([str(PY), "-m", "pytest", *rest])
    if job == "case-study":
        ensure_venv()
        return run([str(BIN / "mixflow"), "reproduce", *rest])
    if job == "calibrate":
        ensure_venv()
        return run([str(BIN / "mixflow"), "calibrate", *rest])
    if job == "bench":
        ensure_venv()
        return run([str(PY), "benchmarks/bench_model.py", *rest])
    print(f"tasks.py: unknown job {job!r} (case-study, test, calibrate, bench, venv)", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
