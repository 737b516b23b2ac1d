"""The scenario package (mixflow.scenario): load and validate once, every problem at once, a dict that loads back
to the same scenario, and the route search done once for loading and compiling."""

from __future__ import annotations

import json

import pytest

from mixflow.errors import ScenarioError
from mixflow.model.spec import compile_spec
from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict
from mixflow.scenario.load import keys_at

from .conftest import PAPER


def _paper() -> dict:
    return scenario_to_dict(load_scenario(PAPER))


def test_a_scenario_written_out_loads_back_to_the_same_scenario():
    sc = load_scenario(PAPER)
    d = scenario_to_dict(sc)
    again = parse_scenario(json.loads(json.dumps(d)), source="copy")
    assert again == sc and scenario_to_dict(again) == d


def test_loading_and_compiling_search_the_routes_once(monkeypatch):
    """The route search (topology.choose_routes) runs once per loaded scenario: the load checks the routes, the
    compilation lays them out, from the same search."""
    import mixflow.model.topology as topology

    d = _paper()
    calls = []
    real = topology.choose_routes
    monkeypatch.setattr(topology, "choose_routes", lambda sc: calls.append(1) or real(sc))
    spec = compile_spec(parse_scenario(d, source="p"))
    assert len(calls) == 1 and len(spec.routes) > 0


def test_every_problem_is_reported_at_once_each_naming_its_field():
    """Two schema problems in different tables, and an unknown key with the key it probably means: all in one
    error, one line each, ``source: field: problem``."""
    d = _paper()
    d["simulation"]["time_step_s"] = -1.0
    d["behaviour"]["complience"] = 0.5
    d["regions"][0]["critical_accumulation_veh"] = "many"
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(d, source="mine.toml")
    fields = [f for f, _ in ei.value.problems]
    assert {"simulation.time_step_s", "behaviour.complience", "regions[0].critical_accumulation_veh"} <= set(fields)
    lines = str(ei.value).splitlines()
    assert len(lines) == len(ei.value.problems) and all(x.startswith("mine.toml: ") for x in lines)
    assert any("complience" in x and "compliance" in x for x in lines)  # did you mean


def test_cross_field_problems_come_once_the_schema_holds():
    """A valid schema with an impossible network: a boundary between regions that are not there, and demand from
    an unknown node, both named."""
    d = _paper()
    d["boundaries"][0]["regions"] = ["SR1", "SR9"]
    d["demand"][0]["origin"] = "nowhere"
    with pytest.raises(ScenarioError) as ei:
        parse_scenario(d, source="net.toml")
    text = str(ei.value)
    assert "SR9" in text and "nowhere" in text and len(ei.value.problems) >= 2


def test_keys_at_lists_the_schemas_keys_of_a_table():
    assert "compliance" in keys_at(("behaviour",)) and "critical_accumulation_veh" in keys_at(("regions", 0))
    assert keys_at(("behaviour", "compliance")) == []
