"""The run service (mixflow.experiments.runs): what a fingerprint covers, and what the store trusts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixflow.experiments.runs import Job, Outcome, RunStore, fingerprint, run_jobs, scenario_key
from mixflow.scenario import load_scenario, scenario_to_dict

from .conftest import PAPER


def _paper() -> dict:
    return scenario_to_dict(load_scenario(PAPER))


def test_a_fingerprint_covers_what_differs_from_the_defaults_and_the_inputs():
    """A scenario with a default written out or left out is the same run (a new key with a default leaves
    finished runs valid); a changed value, another input or another scenario role is another run."""
    d = _paper()
    base = fingerprint(scenarios={"plant": d}, policy="cgc", seed=0)
    written = json.loads(json.dumps(d))
    written.setdefault("plant", {}).setdefault("sumo", {})["actuators_hold"] = True  # the default, said
    assert fingerprint(scenarios={"plant": written}, policy="cgc", seed=0) == base
    changed = json.loads(json.dumps(d))
    changed["behaviour"]["compliance"] = 0.25
    others = [
        fingerprint(scenarios={"plant": changed}, policy="cgc", seed=0),
        fingerprint(scenarios={"plant": d}, policy="ncgc", seed=0),
        fingerprint(scenarios={"plant": d}, policy="cgc", seed=1),
        fingerprint(scenarios={"model": d}, policy="cgc", seed=0),
    ]
    assert len({base, *others}) == 5 and all(len(f) == 16 for f in others)


def test_a_scenario_that_does_not_validate_is_keyed_as_given():
    bad = {"meta": {"name": "x"}, "simulation": "not a table"}
    assert scenario_key(bad) == bad and scenario_key(None) is None
    assert fingerprint(scenarios={"plant": bad}) != fingerprint(scenarios={"plant": {**bad, "extra": 1}})


def test_the_store_keeps_a_run_and_trusts_only_what_it_wrote(tmp_path):
    store = RunStore(tmp_path)
    rec, ctl = np.arange(12.0).reshape(4, 3), np.ones((4, 2))
    s = store.save(
        "ngnc", {"tts_veh_h": 1.5, "run": "ngnc"}, "f" * 16, {"records": rec, "controls": ctl, "guided": np.zeros(2)}
    )
    assert s["fingerprint"] == "f" * 16 and (tmp_path / "runs" / "ngnc" / "summary.json").exists()
    assert store.finished("ngnc", "f" * 16) == s
    got = store.arrays("ngnc")
    np.testing.assert_array_equal(got["records"], rec) and np.testing.assert_array_equal(got["controls"], ctl)
    assert store.finished("ngnc", "g" * 16) is None  # other inputs
    assert store.finished("cgc", "f" * 16) is None  # never run
    # an edited number, and records replaced by others of the right shape: done again
    path = tmp_path / "runs" / "ngnc" / "summary.json"
    edited = json.loads(path.read_text())
    edited["tts_veh_h"] = 1.0
    path.write_text(json.dumps(edited))
    assert store.finished("ngnc", "f" * 16) is None
    store.save("ngnc", {"tts_veh_h": 1.5}, "f" * 16, {"records": rec, "controls": ctl})
    np.savez_compressed(tmp_path / "runs" / "ngnc" / "records.npz", records=np.zeros_like(rec), controls=ctl)
    assert store.finished("ngnc", "f" * 16) is None


@pytest.mark.parametrize("bad", [np.full((4, 3), np.nan), np.zeros(3)])
def test_the_store_refuses_records_that_cannot_be_results(tmp_path, bad):
    """NaN records or records of the wrong shape, even sealed as written, are not a finished run."""
    store = RunStore(tmp_path)
    store.save("r", {}, "f" * 16, {"records": bad, "controls": np.ones((4, 2))})
    assert store.finished("r", "f" * 16) is None


def test_a_failed_run_keeps_its_summary_alone_and_pending_splits_the_jobs(tmp_path):
    """A run saved without arrays (it failed, its summary says why) is finished as sealed; saved again with
    arrays it keeps them; ``pending`` gives the finished summaries and the jobs still to do, in order."""
    store = RunStore(tmp_path)
    store.save("a", {"error": "ValueError: no"}, "1" * 16, None)
    assert not (tmp_path / "runs" / "a" / "records.npz").exists()
    assert store.finished("a", "1" * 16)["error"] == "ValueError: no"
    store.save("b", {"error": ""}, "2" * 16, {"records": np.ones((2, 2)), "controls": np.ones((2, 1))})
    npz = tmp_path / "runs" / "b" / "records.npz"
    npz.unlink()  # its records lost: a run to do again, not a failed one
    assert store.finished("b", "2" * 16) is None
    jobs = [Job("a", "1" * 16), Job("b", "2" * 16), Job("c", "3" * 16), Job("a2", "1" * 16)]
    done, todo = store.pending(jobs)
    assert list(done) == ["a"] and [j.name for j in todo] == ["b", "c", "a2"]


def _square(x: int) -> Outcome:
    if x < 0:
        raise ValueError(f"negative {x}")
    return Outcome({"x": x, "y": x * x}, {"records": np.full((1, 1), float(x * x)), "controls": np.ones((1, 1))})


def test_run_jobs_hands_each_outcome_back_and_a_failure_to_on_error(tmp_path):
    """Two workers: every job's outcome arrives once, by its job; a worker's exception goes to on_error (or is
    raised without one); the driver stores what arrives."""
    store = RunStore(tmp_path)
    got, failed = {}, {}

    def on_result(job, out):
        got[job.name] = store.save(job.name, out.summary, job.fingerprint, out.arrays)

    jobs = [Job(f"j{x}", f"{x:016d}", (x,)) for x in (2, 3, -1, 5)]
    run_jobs(jobs, _square, on_result, n_jobs=2, on_error=lambda job, exc: failed.setdefault(job.name, str(exc)))
    assert {k: v["y"] for k, v in got.items()} == {"j2": 4, "j3": 9, "j5": 25} and failed == {"j-1": "negative -1"}
    assert store.arrays("j5")["records"][0, 0] == 25.0
    with pytest.raises(ValueError, match="negative -1"):
        run_jobs(jobs[2:3], _square, on_result, n_jobs=1)
