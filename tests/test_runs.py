"""The run service (mixflow.experiments.runs): what a fingerprint covers, and what the store trusts."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mixflow.experiments.runs import RunStore, fingerprint, scenario_key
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
    s = store.save("ngnc", {"tts_veh_h": 1.5, "run": "ngnc"}, "f" * 16, records=rec, controls=ctl, guided=np.zeros(2))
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
    store.save("ngnc", {"tts_veh_h": 1.5}, "f" * 16, records=rec, controls=ctl)
    np.savez_compressed(tmp_path / "runs" / "ngnc" / "records.npz", records=np.zeros_like(rec), controls=ctl)
    assert store.finished("ngnc", "f" * 16) is None


@pytest.mark.parametrize("bad", [np.full((4, 3), np.nan), np.zeros(3)])
def test_the_store_refuses_records_that_cannot_be_results(tmp_path, bad):
    """NaN records or records of the wrong shape, even sealed as written, are not a finished run."""
    store = RunStore(tmp_path)
    store.save("r", {}, "f" * 16, records=bad, controls=np.ones((4, 2)))
    assert store.finished("r", "f" * 16) is None
