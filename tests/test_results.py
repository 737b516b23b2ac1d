"""A run's result (mixflow.results): its totals against the time series they come from, its tables, and the
time series written and read back."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mixflow.control.policy import FixedControlPolicy
from mixflow.loop import run_policy
from mixflow.results import load_timeseries

from .conftest import build, two_regions


@pytest.fixture(scope="module")
def result():
    spec = build(two_regions())
    gates = {b: 0.3 for b in spec.boundary_labels}  # gates held back: some vehicles wait, "held" is not all 0
    return run_policy(spec, FixedControlPolicy(spec, perimeter=gates), progress=False)


def test_tts_is_every_vehicle_present_times_the_step(result):
    """TTS = sum over steps of (vehicles in the regions, on the mainlines, on the ramps and waiting at the
    origins) x T_s: each step's record, and their sum in veh h."""
    ts = float(result.spec.arrays.ts)
    present = sum(result.group(g).sum(1) for g in ("region_acc", "exp_acc", "ramp_acc", "queue"))
    assert result.group("tts").ravel() == pytest.approx(present * ts, rel=1e-12)
    assert result.tts_veh_h == pytest.approx(present.sum() * ts / 3600.0, rel=1e-12)
    assert result.summary()["tts_veh_h"] == pytest.approx(result.tts_veh_h, rel=1e-12)


def test_the_summary_averages_the_series_and_a_window_averages_its_part(result):
    spec, s = result.spec, result.summary()
    acc = result.group("region_acc")
    for i, name in enumerate(spec.region_names):
        assert s["avg_accumulation"][name] == pytest.approx(acc[:, i].mean(), rel=1e-12)
        g = result.group("region_M")[:, i] + result.group("region_F")[:, i]
        assert s["avg_completion_flow"][name] == pytest.approx(g.mean(), rel=1e-12)
        assert s["final_accumulation"][name] == pytest.approx(acc[-1, i], rel=1e-12)
    parts = [v for k, v in s["avg_accumulation"].items() if k != "total"]
    assert s["avg_accumulation"]["total"] == pytest.approx(sum(parts), rel=1e-12)
    half = result.records.shape[0] // 2
    t_half = half * float(spec.arrays.ts)
    w = result.summary(window_s=(0.0, t_half))
    assert w["window_s"] == [0.0, t_half]
    assert w["avg_accumulation"][spec.region_names[0]] == pytest.approx(acc[:half, 0].mean(), rel=1e-12)
    assert w["tts_veh_h"] < s["tts_veh_h"]
    assert any(v > 0 for v in s["avg_held_back_veh"].values())  # the gate at 0.3 holds vehicles back
    assert s["vehicles_total"] > 0 and abs(s["conservation_error_veh"]) < 1e-6


def test_the_table_is_the_records_with_time_completions_and_controls(result):
    spec = result.spec
    df = result.to_pandas()
    n = result.records.shape[0]
    assert len(df) == n and df["time_s"].to_numpy() == pytest.approx(np.arange(n) * float(spec.arrays.ts))
    assert list(df.columns[-spec.n_controls :]) == list(spec.control_labels)
    assert df[spec.control_labels[0]].to_numpy() == pytest.approx(result.controls[:, 0])
    name = spec.region_names[1]
    assert df[f"completion_{name}"].to_numpy() == pytest.approx(result.completion_flow()[:, 1])
    assert df["tts_veh_s"].to_numpy() == pytest.approx(result.series("tts_veh_s"))


@pytest.mark.parametrize("max_columns", [10_000, 20])
def test_the_time_series_written_reads_back_as_the_table(result, tmp_path, max_columns):
    """timeseries.csv (6 significant digits) or, for a table wider than max_csv_columns, every column exactly
    in timeseries_detail.npz beside a CSV without the per-element groups."""
    files = result.write_timeseries(tmp_path, max_csv_columns=max_columns)
    back = load_timeseries(tmp_path)
    want = result.to_pandas()
    assert list(back.columns) == list(want.columns)
    if max_columns >= len(want.columns):
        assert files == ["timeseries.csv"]
        np.testing.assert_allclose(back.to_numpy(), want.to_numpy(), rtol=1e-5, atol=1e-9)
    else:
        assert files == ["timeseries.csv", "timeseries_detail.npz"]
        pd.testing.assert_frame_equal(back, want)
        narrow = pd.read_csv(tmp_path / "timeseries.csv")
        assert "tts_veh_s" in narrow.columns and not any(c.startswith("density") for c in narrow.columns)
        assert not any(c in narrow.columns for c in result.spec.control_labels)


def test_the_share_below_1_counts_the_time_each_gate_and_meter_held_traffic_back(result):
    """share_below_1, by hand: gates held at 0.3 all run long are below 1 all the time and the meters, open, never;
    a policy that closes the first meter to 0.5 in control steps 0, 1 and 2 of 20 and opens it to exactly 1
    afterwards has it below 1 for 3/20 of the run (a window of the first 3 steps: all of it), and nothing else."""
    from mixflow.control.policy import BasePolicy

    s = result.summary()["share_below_1"]
    assert s["perimeter"] == {b: 1.0 for b in result.spec.boundary_labels}
    assert s["metering"] == {o: 0.0 for o in result.spec.onramp_labels}

    spec = result.spec
    first = spec.control_slices()["metering"].start

    class FirstThree(BasePolicy):
        name, open_loop = "first-three", True

        def decide(self, spec, obs, k_ctrl):
            c = np.ones(spec.n_controls)
            c[first] = 0.5 if k_ctrl < 3 else 1.0
            return c

    run = run_policy(spec, FirstThree(), progress=False)
    assert spec.n_control_steps == 20
    s = run.summary()["share_below_1"]
    meter = spec.onramp_labels[0]
    assert s["metering"] == {o: (3 / 20 if o == meter else 0.0) for o in spec.onramp_labels}
    assert set(s["perimeter"].values()) == {0.0}
    assert run.summary(window_s=(0.0, 180.0))["share_below_1"]["metering"][meter] == 1.0
