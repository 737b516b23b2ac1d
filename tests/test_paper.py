"""The paper's case study under NGNC against Tables II and III (Section VI)."""

from __future__ import annotations

import pytest

from mixflow.policies import run_policy

TABLE3_NGNC = {"SR1": 5354, "SR2": 4688, "E12": 560, "E21": 548}
TABLE2_NGNC = {"SR1": 3.676, "SR2": 3.656, "E12": 1.213, "E21": 1.216}


@pytest.fixture(scope="module")
def ngnc(paper_spec):
    return run_policy(paper_spec, "ngnc", progress=False).summary()


@pytest.mark.parametrize("name", sorted(TABLE3_NGNC))
def test_ngnc_accumulation_within_15_percent_of_table_iii(ngnc, name):
    assert ngnc["avg_accumulation"][name] == pytest.approx(TABLE3_NGNC[name], rel=0.15)


@pytest.mark.parametrize("name", sorted(TABLE2_NGNC))
def test_ngnc_completion_flow_within_15_percent_of_table_ii(ngnc, name):
    assert ngnc["avg_completion_flow"][name] == pytest.approx(TABLE2_NGNC[name], rel=0.15)


def test_ngnc_loses_no_vehicle(ngnc):
    assert abs(ngnc["conservation_error_veh"]) < 1e-6
