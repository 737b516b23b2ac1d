"""Shared fixtures: small hand-made scenarios as dicts (edited per test, then validated)."""

from __future__ import annotations

import copy
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mixflow import compile_spec, initial_state, load_scenario, parse_scenario

# A shell without job control starts background commands with SIGINT ignored, and the programs
# the tests start would inherit that: the Ctrl-C tests would then test the shell, not mixflow.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "scenarios" / "paper.toml"
CORRIDOR = ROOT / "scenarios" / "corridor3.toml"
# for subprocesses (``python -m mixflow.cli ...``): this tree's package first, whatever their cwd
SUBPROCESS_ENV = {
    **os.environ,
    "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")])),
}


def run_script(name: str, *args: str, timeout_s: float = 300.0) -> subprocess.CompletedProcess:
    """``python scripts/NAME ARGS`` with this tree's package, its output captured."""
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / name), *args],
        capture_output=True, text=True, env=SUBPROCESS_ENV, timeout=timeout_s,
    )  # fmt: skip


def fd(vf_kmh=72.0, cap_veh_h=3600.0, kj_veh_km=200.0):
    return {"free_flow_speed_kmh": vf_kmh, "capacity_veh_h": cap_veh_h, "jam_density_veh_km": kj_veh_km}


def region(name, n0=0.0, **tl):
    lengths = {"interior_interior": 1000.0}
    lengths.update(tl)
    return {
        "name": name,
        "free_flow_speed_m_s": 10.0,
        "critical_accumulation_veh": 1000.0,
        "xi": 1.0,
        "gamma": 1.0,
        "max_accumulation_veh": 3000.0,
        "receiving_capacity_veh_s": 2.0,
        "initial_accumulation_veh": n0,
        "trip_lengths_m": lengths,
    }


def expressway(name="E", cells=10, on=(), off=(), bottleneck=None, k0=0.0, ramp_len=200.0):
    e = {
        "name": name,
        "cells": cells,
        "cell_length_m": 200.0,
        "initial_density_veh_km": k0,
        "mainline": fd(),
        "ramps": {**fd(36.0, 1800.0, 150.0), "length_m": ramp_len},
        "on_ramps": [{"region": r, "cell": c} for r, c in on],
        "off_ramps": [{"region": r, "cell": c} for r, c in off],
    }
    if bottleneck is not None:
        e["merge_bottleneck"] = bottleneck
    return e


def base(horizon=600.0, ts=10.0):
    return {
        "meta": {"name": "tiny"},
        "simulation": {"time_step_s": ts, "control_step_s": 60.0, "horizon_s": horizon},
        "behaviour": {"logit_mu_per_min": 0.5, "compliance": 0.5},
    }


def const(o, d, rate):
    return {"origin": o, "destination": d, "times_s": [0.0, 1e7], "rates_veh_s": [rate, rate]}


def corridor_one_region(horizon=1200.0, through=0.3, bottleneck=None, cells=10):
    """One region R beside one expressway E (off-ramp at 3, on-ramp at 6)."""
    d = base(horizon)
    d["regions"] = [region("R", 0.0, interior_onramp=800.0, offramp_interior=800.0)]
    d["expressways"] = [expressway("E", cells=cells, on=[("R", 6)], off=[("R", 3)], bottleneck=bottleneck)]
    d["demand"] = [const("E", "E", through), const("R", "R", 0.0), const("R", "E", 0.0), const("E", "R", 0.0)]
    return d


def two_regions(horizon=1200.0):
    """The paper's topology at a small scale: A, B and a bidirectional expressway."""
    d = base(horizon)
    tl = dict(
        interior_boundary=1200.0,
        interior_onramp=800.0,
        boundary_interior=1200.0,
        boundary_onramp=900.0,
        offramp_interior=800.0,
        offramp_boundary=900.0,
    )
    d["regions"] = [region("A", 800.0, **tl), region("B", 400.0, **tl)]
    d["boundaries"] = [{"regions": ["A", "B"]}]
    d["expressways"] = [
        expressway(
            "EAB",
            cells=12,
            on=[("A", 5), ("B", 11)],
            off=[("A", 2), ("B", 8)],
            k0=10.0,
            bottleneck={"capacity_veh_h": 3000.0, "critical_density_veh_km": 45.0, "drop": 0.3},
        ),
        expressway(
            "EBA",
            cells=12,
            on=[("B", 5), ("A", 11)],
            off=[("B", 2), ("A", 8)],
            k0=10.0,
            bottleneck={"capacity_veh_h": 3000.0, "critical_density_veh_km": 45.0, "drop": 0.3},
        ),
    ]
    d["demand"] = [
        const("A", "A", 0.6),
        const("A", "B", 0.4),
        const("A", "EAB", 0.15),
        const("A", "EBA", 0.05),
        const("B", "B", 0.6),
        const("B", "A", 0.4),
        const("B", "EBA", 0.15),
        const("B", "EAB", 0.05),
        const("EAB", "EAB", 0.3),
        const("EAB", "A", 0.1),
        const("EAB", "B", 0.1),
        const("EBA", "EBA", 0.3),
        const("EBA", "B", 0.1),
        const("EBA", "A", 0.1),
    ]
    return d


def build(data):
    spec = compile_spec(parse_scenario(copy.deepcopy(data)))
    return spec


def pytest_sessionstart(session):
    """Every compiled kernel, loaded, or compiled two at a time before the first test, on a fresh install (an
    empty numba cache): the tests would otherwise each wait for the one they need first, one after the other.
    With pytest-xdist this runs once, in the controller, before its workers start; they load the kernels.
    (The tests of compiling itself use caches of their own.)"""
    if hasattr(session.config, "workerinput"):  # an xdist worker: the controller compiled them
        return
    from mixflow.model.compiled import ensure
    from mixflow.model.simulate import LANES, Kernel

    ensure(None, [Kernel(parallel, lanes) for parallel in (False, True) for lanes in LANES], jobs=2, announce=False)


#: the test files that take longest (``--durations``, summed per file), longest first: pytest-xdist hands a worker
#: one file at a time in the order of the collection (``python3 tasks.py test`` keeps that order with
#: ``--no-loadscope-reorder``), so these start first and the short files fill in at the end, instead of a long one
#: starting last while the other worker has nothing left to do. The order only; a file not named runs after these.
LONGEST_FIRST = (
    "test_readme.py",  # its sh blocks, after the four shared runs it reads (tests/shared.py)
    "test_sumo_plant.py",
    "test_sweep.py",
    "test_calibration.py",
    "test_processes.py",
    "test_output_folders.py",
    "test_hostile_input.py",
    "test_calibration_plant.py",
    "test_plots.py",
    "test_sumo_network.py",
    "test_hard_edges.py",
    "test_reproduce.py",
    "test_cli.py",
)


def pytest_collection_modifyitems(session, config, items):  # noqa: ARG001
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file's own order is kept


# ---------------------------------------------------------------- the long runs, once per session (tests/shared.py)
def _shared_run(fixture: str, name: str, make: str):
    """A session fixture ``fixture``: what ``tests.shared.MAKE`` made, once per session (:func:`tests.shared.once`)."""

    @pytest.fixture(scope="session", name=fixture)
    def made(tmp_path_factory):
        from . import shared

        return shared.once(tmp_path_factory, name, getattr(shared, make))

    return made


case_study_quick = _shared_run("case_study_quick", "case-study", "case_study")
calibration_quick = _shared_run("calibration_quick", "calibration", "calibration")
network_calibration_quick = _shared_run("network_calibration_quick", "network-calibration", "network_calibration")
sumo_study_quick = _shared_run("sumo_study_quick", "sumo-study", "sumo_study")


@pytest.fixture(scope="session")
def paper_spec():
    return compile_spec(load_scenario(PAPER))


@pytest.fixture(scope="session")
def corridor_spec():
    return compile_spec(load_scenario(CORRIDOR))


@pytest.fixture(scope="session")
def small_spec():
    return build(two_regions())


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def sumo_or_skip():
    """The SUMO binary's path (``mixflow.sumo_tools.find_sumo``), or skip the test without SUMO."""
    pytest.importorskip("sumolib")
    import mixflow.sumo_tools as sumo_mod

    try:
        return sumo_mod.find_sumo()
    except sumo_mod.SumoMissing as exc:
        pytest.skip(str(exc))


def tiny_metering_problem():
    """One metering rate held over a 20-minute window in front of a bottleneck with capacity drop:
    ``(tts, grid, vals)``, the batched TTS ``(P, 1) -> (P,)`` and its values on 401 rates in [0, 1]."""
    from mixflow import simulate

    bn = {"capacity_veh_h": 2700.0, "critical_density_veh_km": 37.5, "drop": 0.4}
    d = corridor_one_region(horizon=1200.0, through=0.6, bottleneck=bn, cells=10)
    d["regions"][0]["initial_accumulation_veh"] = 300.0
    d["demand"][2] = {"origin": "R", "destination": "E", "times_s": [0.0, 1e7], "rates_veh_s": [0.45, 0.45]}
    spec = build(d)
    st0 = initial_state(spec)
    eta_col = spec.control_slices()["metering"].start

    def tts(X):
        P = len(X)
        c = np.ones((P, 1, spec.n_controls))
        c[:, 0, eta_col] = X[:, 0]
        return simulate(spec, st0.repeat(P), controls=c, record=False).tts_veh_s

    grid = np.linspace(0, 1, 401)[:, None]
    return tts, grid, tts(grid)


__all__ = ["build", "base", "region", "expressway", "const", "corridor_one_region", "two_regions", "initial_state"]
