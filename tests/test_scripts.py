"""The analysis scripts of scripts/ that the README quotes and that no other test file runs."""

from __future__ import annotations

import json

import tomli_w

from .conftest import run_script, two_regions


def test_constant_actuators_finds_the_best_single_gate_or_meter(tmp_path):
    """scripts/constant_actuators.py on the two-region network: one line per demand scale; the share of the run
    above each region's production peak in [0, 1]; the best constant actuator never worse than NGNC; where region
    A starts far above its peak (3,000 vehicles against eq. (13)'s peak at n_cr (xi gamma)^(-1/gamma) = 1,000)
    and stays there, some actuator pays, and at half the load (1,500 at first, a short while above) none."""
    d = two_regions(horizon=1800.0)
    d["regions"][0]["initial_accumulation_veh"] = 3000.0
    path = tmp_path / "s.toml"
    path.write_text(tomli_w.dumps(d))
    r = run_script("constant_actuators.py", str(path), "--scales", "0.5,1")
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(x) for x in r.stdout.splitlines()]
    assert [x["scale"] for x in rows] == [0.5, 1.0]
    for x in rows:
        assert all(0 <= v <= 1 for v in x["share_above_peak"].values())
        assert x["best_tts_veh_h"] <= x["ngnc_tts_veh_h"] and x["best_vs_ngnc_pct"] <= 0
    assert rows[1]["max_accumulation_veh"]["A"] == 3000 and rows[1]["share_above_peak"]["A"] > 0.5
    assert rows[1]["best_vs_ngnc_pct"] < 0 and rows[1]["best_constant"] != "none"
    assert rows[0]["max_accumulation_veh"]["A"] == 1500 and 0 < rows[0]["share_above_peak"]["A"] < 0.5
