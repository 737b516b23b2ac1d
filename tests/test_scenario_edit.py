"""Editing scenario dicts (mixflow.scenario.edit): the two ways of scaling, each by hand."""

from __future__ import annotations

import copy

import pytest

from mixflow.scenario.edit import apply_setting, scale_demand, scale_demand_and_initial

from .conftest import two_regions


def test_scale_demand_scales_the_rates_alone():
    d = two_regions()
    rates = [copy.deepcopy(x.get("rate_veh_s", x.get("rates_veh_s"))) for x in d["demand"]]
    n0 = [r["initial_accumulation_veh"] for r in d["regions"]]
    scale_demand(d, 0.5)
    for x, r0 in zip(d["demand"], rates, strict=True):
        r = x.get("rate_veh_s", x.get("rates_veh_s"))
        assert r == ([v * 0.5 for v in r0] if isinstance(r0, list) else r0 * 0.5)
    assert [r["initial_accumulation_veh"] for r in d["regions"]] == n0


def test_scale_demand_and_initial_scales_rates_and_load_in_a_copy():
    d = two_regions()
    before = copy.deepcopy(d)
    s = scale_demand_and_initial(d, 2.0, horizon_s=900.0)
    assert d == before  # a copy
    assert [r["initial_accumulation_veh"] for r in s["regions"]] == [
        2.0 * r["initial_accumulation_veh"] for r in d["regions"]
    ]
    assert s["simulation"]["horizon_s"] == 900.0
    one = copy.deepcopy(d)
    scale_demand(one, 2.0)
    assert [x for x in s["demand"]] == [x for x in one["demand"]]  # the rates as scale_demand scales them


def test_the_demand_scale_key_is_scale_demand():
    a, b = two_regions(), two_regions()
    apply_setting(a, "demand.scale", 0.3)
    scale_demand(b, 0.3)
    assert a == b


def test_a_key_that_is_not_there_is_a_key_error_with_the_reason():
    with pytest.raises(KeyError, match="no entry named 'Z'"):
        apply_setting(two_regions(), "regions.Z.xi", 1.0)
