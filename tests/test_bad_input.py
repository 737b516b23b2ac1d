"""Bad input: one line naming the file, the field and the problem; exit status 2."""

from __future__ import annotations

import copy
import json
import math
import tomllib

import pytest
import tomli_w

from mixflow.cli import main

from .conftest import CORRIDOR, PAPER, corridor_one_region


def _write(tmp_path, data, name="bad.toml"):
    p = tmp_path / name
    p.write_text(tomli_w.dumps(data))
    return p


def _run(capsys, path, *extra):
    rc = main(["run", str(path), "--out", str(path.parent / "out"), "--no-plots", "--no-progress", *extra])
    cap = capsys.readouterr()
    return rc, cap.err.strip()


def _check(capsys, tmp_path, data, field, words):
    p = _write(tmp_path, data)
    rc, err = _run(capsys, p)
    assert rc == 2
    assert "\n" not in err, err
    assert "Traceback" not in err
    assert str(p) in err
    assert field in err, err
    for w in words:
        assert w in err, err


def good():
    return corridor_one_region()


def _trapezoid(d, **keys):
    """Region 0 with a trapezoidal MFD (its flat top 1,000 .. 2,100 vehicles, jammed at 3,400), ``keys`` changed
    (None: left out)."""
    r = d["regions"][0]
    del r["xi"], r["gamma"]
    r.update(mfd_shape="trapezoid", plateau_end_veh=2100.0, jam_accumulation_veh=3400.0)
    for k, v in keys.items():
        r.pop(k) if v is None else r.update({k: v})


@pytest.mark.parametrize("shape", ["exponential", "trapezoid"])
def test_good_input_runs(capsys, tmp_path, shape):
    d = good()
    if shape == "trapezoid":
        _trapezoid(d)
    p = _write(tmp_path, d)
    rc, err = _run(capsys, p)
    assert rc == 0, err


@pytest.mark.parametrize(
    "mutate, field, words",
    [
        (lambda d: d["regions"][0].pop("xi"), "regions[0].xi", ["missing"]),
        (lambda d: d["regions"][0].update(colour="red"), "regions[0].colour", ["unknown key"]),
        (lambda d: d.update(extra_table={}), "extra_table", ["unknown key"]),
        (lambda d: d["regions"][0].update(xi="big"), "regions[0].xi", ["number"]),
        (lambda d: d["regions"][0].update(xi=math.nan), "regions[0].xi", ["finite"]),
        (
            lambda d: d["expressways"][0]["mainline"].update(capacity_veh_h=-5.0),
            "expressways[0].mainline.capacity_veh_h",
            ["greater than 0"],
        ),
        (
            lambda d: d["demand"][0].update(rates_veh_s=[-0.1, 0.2]),
            "demand[0].rates_veh_s[0]",
            ["greater than or equal to 0"],
        ),
        (
            lambda d: d["expressways"][0]["on_ramps"][0].update(cell=11),
            "expressways[0].on_ramps[0].cell",
            ["outside 1..10"],
        ),
        (lambda d: d["expressways"][0]["on_ramps"][0].update(cell=0), "expressways[0].on_ramps[0].cell", ["outside"]),
        (
            lambda d: d["expressways"][0]["off_ramps"][0].update(cell=8),
            "expressways[0].off_ramps[0].cell",
            ["upstream"],
        ),
        (lambda d: d["simulation"].update(time_step_s=15.0), "expressways[0].mainline.free_flow_speed_kmh", ["CFL"]),
        (
            lambda d: d["expressways"][0]["on_ramps"][0].update(region="Nowhere"),
            "expressways[0].on_ramps[0].region",
            ["unknown region"],
        ),
        (lambda d: d["demand"][0].update(origin="Nowhere"), "demand[0].origin", ["unknown"]),
        (lambda d: d["demand"][0].update(times_s=[0.0, 0.0]), "demand[0].times_s", ["increase"]),
        (lambda d: d["demand"][0].update(times_s=[0.0, 100.0]), "demand[0].times_s", ["before horizon"]),
        (
            lambda d: d["regions"][0].update(initial_accumulation_veh=1e6),
            "regions[0].initial_accumulation_veh",
            ["max_accumulation"],
        ),
        (
            lambda d: d["expressways"][0]["ramps"].update(jam_density_veh_km=10.0),
            "expressways[0].ramps",
            ["critical density"],
        ),
        (
            lambda d: d["regions"][0]["trip_lengths_m"].pop("interior_onramp"),
            "regions[0].trip_lengths_m.interior_onramp",
            ["missing", "R->E"],
        ),
        (lambda d: d["simulation"].update(control_step_s=65.0), "simulation", ["multiple"]),
        (lambda d: d["behaviour"].update(compliance=1.5), "behaviour.compliance", ["less than or equal to 1"]),
        (lambda d: d["demand"].append(copy.deepcopy(d["demand"][0])), "demand[4]", ["twice"]),
        (lambda d: d["regions"][0].update(mfd_shape="cubic"), "regions[0].mfd_shape", ["pattern"]),
        (lambda d: _trapezoid(d, xi=1.0), "regions[0].xi", ["not a parameter", "trapezoid"]),
        (lambda d: _trapezoid(d, plateau_end_veh=None), "regions[0].plateau_end_veh", ["missing", "trapezoid"]),
        (lambda d: d["regions"][0].update(plateau_end_veh=5000.0), "regions[0].plateau_end_veh", ["not a parameter"]),
        (lambda d: _trapezoid(d, plateau_end_veh=50.0), "regions[0].plateau_end_veh", ["exceed critical"]),
        (lambda d: _trapezoid(d, jam_accumulation_veh=2000.0), "regions[0].jam_accumulation_veh", ["exceed plateau"]),
        (lambda d: _trapezoid(d, jam_accumulation_veh=2500.0), "regions[0].jam_accumulation_veh", ["max_accumulation"]),
    ],
)
def test_bad_scenarios(capsys, tmp_path, mutate, field, words):
    d = good()
    mutate(d)
    _check(capsys, tmp_path, d, field, words)


def test_unused_trip_length_is_a_warning(capsys, tmp_path):
    d = good()
    d["regions"][0]["trip_lengths_m"]["boundary_boundary"] = 900.0
    p = _write(tmp_path, d)
    rc, err = _run(capsys, p)
    assert rc == 0
    field = "regions[0].trip_lengths_m.boundary_boundary"
    assert err == f"mixflow: warning: {p}: {field}: given but no route with demand uses it"


def test_missing_file(capsys, tmp_path):
    rc, err = _run(capsys, tmp_path / "nope.toml")
    assert rc == 2 and "nope.toml" in err and "no such file" in err and "\n" not in err


def test_directory_is_not_a_scenario(capsys, tmp_path):
    d = tmp_path / "dir.toml"
    d.mkdir()
    rc, err = _run(capsys, d)
    assert rc == 2 and "directory" in err


def test_broken_toml(capsys, tmp_path):
    p = tmp_path / "broken.toml"
    p.write_text("[meta\nname = 'x'\n")
    rc, err = _run(capsys, p)
    assert rc == 2 and "invalid TOML" in err and str(p) in err and "\n" not in err


def test_not_utf8(capsys, tmp_path):
    p = tmp_path / "latin.toml"
    p.write_bytes(b"[meta]\nname = '\xe9'\n")
    rc, err = _run(capsys, p)
    assert rc == 2 and "UTF-8" in err


def test_bad_fixed_controls(capsys, tmp_path):
    for item, words in [
        ("perimeter.R:X=0.5", ["unknown boundary"]),
        ("metering.R:E=1.5", ["outside [0, 1]"]),
        ("metering.R:E=abc", ["not a number"]),
        ("guidance.R:E=0.5", ["single route"]),
        ("bogus", ["KIND.LABEL=VALUE"]),
    ]:
        p = _write(tmp_path, good())
        rc, err = _run(capsys, p, "--policy", "fixed", "--set", item)
        assert rc == 2, item
        assert "\n" not in err
        for w in words:
            assert w in err, (item, err)


def test_guidance_shares_must_sum_to_one(capsys, tmp_path):
    rc = main(
        [
            "run",
            str(PAPER),
            "--policy",
            "fixed",
            "--set",
            "guidance.SR1:SR2=0.7,0.7",
            "--out",
            str(tmp_path / "o"),
            "--no-plots",
            "--no-progress",
        ]
    )
    err = capsys.readouterr().err
    assert rc == 2 and "sum to 1.4" in err


def test_bad_cli_value_one_line(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["run", str(PAPER), "--policy", "nonsense", "--out", str(tmp_path)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "unknown policy 'nonsense'" in err and "known: ngnc, fixed" in err


def test_a_policy_is_named_in_any_case_and_a_typo_gets_a_did_you_mean(capsys, tmp_path):
    """NGNC, as the paper's tables spell it, is ngnc; a near miss is named."""
    assert (
        main(["run", str(PAPER), "--policy", "NGNC", "--out", str(tmp_path / "o"), "--no-plots", "--no-progress"]) == 0
    )
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["policy"] == "ngnc"
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(["run", str(PAPER), "--policy", "ngcn", "--out", str(tmp_path / "p")])
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and "\n" not in err and "did you mean 'ngnc'" in err
    rc = main(["sweep", str(PAPER), "--policy", "NGNC,cgx", "--grid", "demand.scale=1", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "\n" not in err and "did you mean 'cgc'" in err


@pytest.mark.parametrize("key", ["times_s", "rates_veh_s"])
def test_empty_demand_arrays_are_refused_in_one_line(capsys, tmp_path, key):
    """times_s = [] with rates_veh_s = [] (or either empty): refused, naming the field, for every scenario."""
    for src in (PAPER, CORRIDOR):
        data = tomllib.loads(src.read_text())
        d = data["demand"][0]
        d.pop("profile", None), d.pop("rate_veh_s", None)
        d["times_s"], d["rates_veh_s"] = [0.0], [1.0]
        d[key] = []
        if key == "times_s":
            d["rates_veh_s"] = []
        f = tmp_path / f"{src.stem}.toml"
        f.write_text(tomli_w.dumps(data))
        rc = main(["check", str(f)])
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and err and all(line.startswith(f"mixflow: {f}: demand[0].") for line in err), err
        assert any("at least 1 item" in line for line in err)


def test_unwritable_out(capsys, tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    rc = main(["run", str(PAPER), "--out", str(f / "sub"), "--no-plots", "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "--out" in err and "\n" not in err
