"""The paper's case study under NGNC against Tables II and III (Section VI), in every reading.

Each scenario reads Table II's region columns as it declares (``meta.paper_table2_flows``: M + F
or M); scenarios/paper.toml, the reading chosen, stays within 10% on every column, the other
readings' scenarios within 15%.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mixflow import compile_spec, load_scenario
from mixflow.experiments.casestudy import READING_RUNS
from mixflow.experiments.casestudy_tables import PAPER_TABLE2, PAPER_TABLE3, flow_key, reading_of
from mixflow.loop import run_policy
from mixflow.scenario import scenario_to_dict

from .conftest import PAPER, ROOT

READINGS = sorted((ROOT / "scenarios" / "readings").glob("*.toml"))
COLUMNS = ("SR1", "SR2", "E12", "E21")


@pytest.fixture(scope="module", params=[PAPER, *READINGS], ids=lambda p: Path(p).stem)
def reading(request):
    sc = load_scenario(request.param)
    s = run_policy(compile_spec(sc), "ngnc", progress=False).summary()
    return request.param, scenario_to_dict(sc), s


def test_ngnc_within_tolerance_of_tables_ii_and_iii(reading):
    path, data, s = reading
    tol = 0.10 if path == PAPER else 0.15
    flows = s[flow_key(data)]
    for c in COLUMNS:
        assert s["avg_accumulation"][c] == pytest.approx(PAPER_TABLE3["ngnc"][c], rel=tol), c
        assert flows[c] == pytest.approx(PAPER_TABLE2["ngnc"][c], rel=tol), c


def test_ngnc_loses_no_vehicle(reading):
    assert abs(reading[2]["conservation_error_veh"]) < 1e-6


def test_the_readings_cover_both_travel_times_and_both_units():
    seen = {(reading_of(scenario_to_dict(load_scenario(p)))["travel_time"], reading_of(
        scenario_to_dict(load_scenario(p)))["mu_unit"]) for p in [PAPER, *READINGS]}  # fmt: skip
    assert seen == {(t, u) for t in ("instantaneous", "queue_aware") for u in ("min", "s")}
    assert {r.name for r in READING_RUNS} == {"ngnc", "ncgc", "cgc", "cgc_eps0", "ngnc_mu0.05", "ngnc_mu2"}


def test_both_table_ii_readings_are_in_every_summary(reading):
    _, _, s = reading
    for key in ("avg_completion_flow", "avg_internal_completion_flow"):
        assert set(s[key]) == {"SR1", "SR2", "E12", "E21", "total"}
    for r in ("SR1", "SR2"):  # M + F >= M: the vehicles onto on-ramps on top
        assert s["avg_completion_flow"][r] >= s["avg_internal_completion_flow"][r]
    for e in ("E12", "E21"):
        assert s["avg_completion_flow"][e] == s["avg_internal_completion_flow"][e]
    assert s["avg_internal_completion_flow"]["total"] == pytest.approx(
        sum(v for k, v in s["avg_internal_completion_flow"].items() if k != "total")
    )
