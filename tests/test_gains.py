"""Paired gains over seeds with a 95% interval (mixflow.experiments.gains), against hand computation."""

from __future__ import annotations

import math

import pytest

from mixflow.experiments.gains import paired_gain, t_quantile_975


def test_t_quantiles_are_students():
    assert t_quantile_975(1) == pytest.approx(12.7062, abs=1e-4)
    assert t_quantile_975(7) == pytest.approx(2.3646, abs=1e-4)  # 8 seeds
    stats = pytest.importorskip("scipy.stats")
    for df in (1, 2, 5, 7, 29, 30, 31, 45, 100, 1000):
        assert t_quantile_975(df) == pytest.approx(stats.t.ppf(0.975, df), abs=2e-4)
    with pytest.raises(ValueError):
        t_quantile_975(0)


def test_a_paired_gain_by_hand():
    """Seeds 0..3: baseline 100, 120, 80, 100; policy 90, 100, 80, 90: differences -10, -20, 0, -10, mean -10,
    s_d = sqrt((0 + 100 + 100 + 0) / 3) = 8.165, half width t(3) 8.165 / 2 = 3.1824 x 4.0825 = 12.99."""
    g = paired_gain({0: 100, 1: 120, 2: 80, 3: 100, 9: 1}, {0: 90, 1: 100, 2: 80, 3: 90})
    assert g.n == 4 and g.baseline_mean == 100.0 and g.policy_mean == 90.0 and g.diff_mean == -10.0
    half = 3.1824 * math.sqrt(200 / 3) / 2
    assert (g.diff_low, g.diff_high) == pytest.approx((-10 - half, -10 + half), abs=1e-9)
    assert g.pct == -10.0 and not g.resolved  # the interval holds 0: not resolved with 4 seeds
    assert g.text() == f"-10.0% ({-10 - half:+.1f} .. {-10 + half:+.1f})"
    tight = paired_gain({s: 100.0 + s for s in range(8)}, {s: 90.0 + s + (s % 2) * 0.5 for s in range(8)})
    assert tight.resolved and tight.diff_high < 0
    one = paired_gain({0: 100.0}, {0: 80.0})
    assert one.n == 1 and math.isnan(one.diff_low) and not one.resolved and one.text() == "-20.0% (1 seed)"
    with pytest.raises(ValueError):
        paired_gain({0: 1.0}, {1: 1.0})


def test_the_sumo_tables_pair_every_gain_and_find_the_strongest_baseline():
    """By hand: NGNC with experienced times (85 veh h on average) beats NGNC with instantaneous ones (110)."""
    from mixflow.experiments.sumo_study import SumoStudy, run_name, strongest_baseline, sumo_tables

    tts = {
        ("ngnc", "instantaneous"): (100, 110, 120),
        ("ngnc", "experienced"): (80, 90, 85),
        ("cgc", "instantaneous"): (90, 100, 105),
        ("cgc", "experienced"): (78, 88, 86),
    }
    summaries = {
        run_name(pol, rc, seed): {"tts_veh_h": v, "avg_accumulation": {"SR1": 1.0, "total": 1.0}, "sumo": {}}
        for (pol, rc), values in tts.items()
        for seed, v in enumerate(values)
    }
    study = SumoStudy(scenario="s.toml", out="o", seeds=(0, 1, 2), policies=("ngnc", "cgc"))
    rcs = ("instantaneous", "experienced")
    assert strongest_baseline(summaries, study, rcs) == "experienced"
    md, csv = sumo_tables(summaries, study, rcs)
    assert "The strongest baseline: NGNC with experienced route times, 85 veh h." in md
    # d = -10, -10, -15: mean -11.67, s_d 2.887, +- 4.303 s_d / sqrt(3) = 7.17; over 110
    # against NGNC experienced: d = 10, 10, 20: mean 13.33, s_d 5.774, +- 14.34; over 85
    assert "| cgc | instantaneous | 98 | -10.6% (-17.1 .. -4.1) * | +15.7% (-1.2 .. +32.6) | – |  |" in md
    # d = -2, -2, 1: mean -1, s_d 1.732, +- 4.30; over 85
    assert "| cgc | experienced | 84 | -1.2% (-6.2 .. +3.9) | -1.2% (-6.2 .. +3.9) | – |  |" in md
    # d = 20, 20, 35: mean 25, s_d 8.660, +- 21.5
    assert "| ngnc | instantaneous | 110 |  | +29.4% (+4.1 .. +54.7) * | – |  |" in md
    assert "| ngnc | experienced | 85 |  | (this) | – |  |" in md
    assert "## Drivers with experienced route times" in md
    assert csv.splitlines()[0].startswith("policy,plant,route_choice,seed,tts_veh_h,")
    assert "cgc,sumo,experienced,2,86," in csv


def test_the_sumo_tables_show_how_long_the_gates_and_meters_held_traffic_back():
    """gates_below_1 / meters_below_1: per run the mean over its gates (meters) of the share of the time each was
    below 1; the policy's row their mean over the seeds. By hand: two gates at 0.5 and 0.1 of the time, two
    meters at 0 and 1 (seed 0) and 0.3 and 0.1 (seed 1); a run without the record shows none."""
    from mixflow.experiments.sumo_study import SumoStudy, run_name, sumo_tables

    def run(tts, gates, meters):
        share = {
            "perimeter": dict(zip(("A:B", "B:A"), gates, strict=True)),
            "metering": dict(zip(("A:E", "B:E"), meters, strict=True)),
        }
        return {"tts_veh_h": tts, "avg_accumulation": {"A": 1.0, "total": 1.0}, "sumo": {}, "share_below_1": share}

    summaries = {
        run_name("cgc", "experienced", 0): run(100, (0.5, 0.1), (0.0, 1.0)),
        run_name("cgc", "experienced", 1): run(110, (0.5, 0.1), (0.3, 0.1)),
    }
    study = SumoStudy(scenario="s.toml", out="o", seeds=(0, 1), policies=("cgc",))
    md, csv = sumo_tables(summaries, study, ("experienced",))
    header = [c.strip() for c in next(x for x in md.splitlines() if x.startswith("| policy | plant |")).split("|")]
    mean = [c.strip() for c in next(x for x in md.splitlines() if x.startswith("| cgc | SUMO (mean) |")).split("|")]
    row = dict(zip(header, mean, strict=True))
    assert (row["gates_below_1"], row["meters_below_1"]) == ("0.30", "0.35")  # (0.3 + 0.3) / 2, (0.5 + 0.2) / 2
    assert "cgc,sumo,experienced,1,110," in csv and ",0.3,0.2," in csv
    del summaries[run_name("cgc", "experienced", 1)]["share_below_1"]
    summaries.pop(run_name("cgc", "experienced", 0))
    md, _ = sumo_tables(summaries, study, ("experienced",))
    assert md.count("| – |") >= 1
