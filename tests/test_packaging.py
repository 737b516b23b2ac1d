"""The wheel: every module and scenario file in it, and the paper's scenario loadable from it.

The wheel is built from a copy of the files git tracks (what a fresh clone has), without build
isolation (setuptools comes with the ``dev`` extra), and installed into a folder of its own; the
checkout's source is then not on the path.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tracked_copy(dst: Path) -> Path:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    for rel in filter(None, out.decode().split("\0")):
        src = ROOT / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)
    return dst


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    pytest.importorskip("setuptools", minversion="77")
    base = tmp_path_factory.mktemp("wheel")
    tree = _tracked_copy(base / "tree")
    out = base / "dist"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), str(tree)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = out.glob("mixflow-*.whl")
    return whl


def test_the_wheel_holds_every_module_and_scenario(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    expected = {
        f"mixflow/{p.relative_to(ROOT / 'src' / 'mixflow').as_posix()}"
        for p in (ROOT / "src" / "mixflow").rglob("*.py")
    }
    expected |= {
        f"mixflow/scenarios/{p.relative_to(ROOT / 'scenarios').as_posix()}"
        for p in (ROOT / "scenarios").rglob("*.toml")
    }
    expected |= {
        f"mixflow/scenarios/{p.relative_to(ROOT / 'scenarios').as_posix()}" for p in (ROOT / "scenarios").rglob("*.py")
    }
    missing = sorted(expected - names)
    assert not missing, f"not in the wheel: {missing}"
    assert not any(n.startswith(("data/", "mixflow/data/")) for n in names)
    assert not any(n.startswith(("tests/", "scripts/", "benchmarks/")) for n in names)


def _install(wheel: Path, site: Path) -> Path:
    """The wheel installed into the folder ``site`` (put it on PYTHONPATH to use it)."""
    r = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return site


def test_the_installed_wheel_loads_the_paper_scenario(wheel, tmp_path):
    site = _install(wheel, tmp_path / "site")
    code = (
        "import mixflow, mixflow.scenarios as s; print(mixflow.__file__); "
        "sc = s.paper(); print(sc.meta.name, len(sc.regions), len(s.names()))"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    where, line = r.stdout.strip().splitlines()
    assert Path(where).resolve().is_relative_to(site.resolve()), where
    name, n_regions, n_scenarios = line.split()
    assert int(n_regions) == 2
    assert int(n_scenarios) == len(list((ROOT / "scenarios").rglob("*.toml")))


def test_the_installed_wheel_takes_scenario_names_and_gives_its_own_install_hints(wheel, tmp_path):
    """From a package (not a checkout): `mixflow check paper` finds the packaged scenario by name, `mixflow
    scenarios` lists it, and a missing extra's hint is `pip install 'mixflow[EXTRA]'` (not a checkout's -e)."""
    site = _install(wheel, tmp_path / "site")
    env = {**os.environ, "PYTHONPATH": str(site)}

    def cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "mixflow.cli", *args], cwd=tmp_path, env=env, capture_output=True, text=True
        )

    r = cli("check", "paper")
    assert r.returncode == 0 and r.stdout.startswith(str(site)), r.stderr[-2000:]
    assert "  readings/queue-aware-mu-per-s " in cli("scenarios").stdout
    code = "from mixflow.errors import install_hint; print(install_hint('sumo'))"
    r = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert r.stdout.strip() == "pip install 'mixflow[sumo]'", r.stderr
