"""Hostile and degenerate input: refused in one line per problem (exit 2), never a traceback, a hang,
a NaN result or a silent default; sizes estimated before anything is allocated."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from mixflow import compile_spec, initial_state, parse_scenario, simulate
from mixflow.cli import main
from mixflow.limits import Limits
from mixflow.model.records import record_layout
from mixflow.scenario import ScenarioError, load_scenario, scenario_to_dict

from .conftest import PAPER, SUBPROCESS_ENV, corridor_one_region, two_regions

PAPER_TEXT = PAPER.read_text()


def paper_dict() -> dict:
    return scenario_to_dict(load_scenario(PAPER))


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_refused(rc, err, path, *words):
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert lines and all(line.startswith(f"mixflow: {path}") for line in lines), err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)


# ------------------------------------------------------------------ NaN never passes as a result


@pytest.mark.parametrize(
    "old, new",
    [
        ("\nxi = 1.286\n", "\nxi = 800\n"),
        ("\ncritical_accumulation_veh = 4650\n", "\ncritical_accumulation_veh = 10\n"),
        ("\ngamma = 1.0\n", "\ngamma = 30.0\n"),
    ],
)
def test_degenerate_mfd_is_refused_on_load(capsys, tmp_path, old, new):
    p = tmp_path / "nan.toml"
    p.write_text(PAPER_TEXT.replace(old, new, 1))
    rc, _, err = run_cli(capsys, "run", str(p), "--out", str(tmp_path / "o"), "--no-plots", "--no-progress")
    assert_refused(rc, err, p, "regions[0].xi", "degenerate")
    assert not (tmp_path / "o").exists()


def test_the_mfd_bound_is_where_the_arithmetic_breaks():
    """Just inside the bound a run is finite everywhere; the bound is v(n_max) = 1e-12 v_f."""
    d = paper_dict()
    d["simulation"]["horizon_s"] = 1800.0
    for r in d["regions"]:
        r["initial_accumulation_veh"] = r["max_accumulation_veh"]  # start at n_max: the lowest speed
        r["xi"] = 27.5 / (r["max_accumulation_veh"] / r["critical_accumulation_veh"])
    spec = compile_spec(parse_scenario(d))
    ro = simulate(spec, initial_state(spec))
    assert np.all(np.isfinite(ro.records)) and np.isfinite(ro.tts_veh_s).all()
    assert math.exp(-27.6) > 1e-12 > math.exp(-27.7)


def test_a_demand_floating_point_cannot_count_is_refused(capsys, tmp_path):
    d = corridor_one_region(horizon=600.0)
    d["demand"][0]["rates_veh_s"] = [1e306, 1e306]
    p = tmp_path / "huge.toml"
    p.write_text(tomli_w.dumps(d))
    rc, _, err = run_cli(capsys, "run", str(p), "--out", str(tmp_path / "o"), "--no-plots", "--no-progress")
    assert_refused(rc, err, p, "demand[0]", "not a road network")


def test_a_nan_in_the_run_stops_it_naming_the_column(small_spec, monkeypatch):
    """Whatever turns non-finite in a run stops it, naming column and time. A state with NaN is refused by the
    API's checks before it runs (mixflow.model.checks), so the in-run check is reached past them here."""
    from mixflow.loop import run_policy
    from mixflow.model import checks
    from mixflow.model.records import NonFiniteError

    st0 = initial_state(small_spec)
    st0.n[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"state.n: holds NaN or inf"):
        run_policy(small_spec, "ngnc", state=st0, progress=False)
    monkeypatch.setattr(checks, "state_arg", lambda spec, state, name="state": state)
    with pytest.raises(NonFiniteError, match=r"at t = 0 s in acc_A"):
        run_policy(small_spec, "ngnc", state=st0, progress=False)
    with pytest.raises(NonFiniteError, match=r"state the MPC starts from at decision 0 is not finite"):
        run_policy(small_spec, "cgc", state=st0, progress=False)


def test_nan_sticks_in_the_kernels_conservation_check(small_spec, monkeypatch):
    """NaN in the kernel's conservation check must not pass as a small error: simulate raises, naming it."""
    from mixflow.model import checks
    from mixflow.model.records import NonFiniteError

    st0 = initial_state(small_spec)
    st0.n[0, 0] = np.nan
    monkeypatch.setattr(checks, "state_arg", lambda spec, state, name="state": state)  # past the API's own check
    with pytest.raises(NonFiniteError, match=r"row 0 turned non-finite \(TTS nan"):
        simulate(small_spec, st0, n_steps=3, record=False)
    with pytest.raises(NonFiniteError, match=r"non-finite value \(nan\) at t = 0 s in acc_A"):
        simulate(small_spec, st0, n_steps=3)  # with records: the first column and time


def test_results_are_valid_json_or_not_written(tmp_path):
    from mixflow.errors import NonFiniteError
    from mixflow.io import write_json

    with pytest.raises(NonFiniteError, match=r"x.json: tts is nan"):
        write_json(tmp_path / "x.json", {"tts": float("nan")})
    with pytest.raises(NonFiniteError, match=r"regions\[1\].n is inf"):
        write_json(tmp_path / "x.json", {"ok": 1.0, "regions": [{"n": 2.0}, {"n": float("inf")}]})
    assert not (tmp_path / "x.json").exists()


def test_jammed_expressway_gives_finite_route_choice(tmp_path):
    """Every alternative through jammed cells: the logit stays finite (the fastest weight is 1)."""
    d = paper_dict()
    d["simulation"]["horizon_s"] = 600.0
    for e in d["expressways"]:
        e["initial_density_veh_km"] = e["mainline"]["jam_density_veh_km"]
    spec = compile_spec(parse_scenario(d))
    for engine in ("numba", "numpy"):
        ro = simulate(spec, initial_state(spec), engine=engine)
        assert np.all(np.isfinite(ro.records)), engine


# ------------------------------------------------------------------ sizes, depths, hangs


def _refused_quickly(tmp_path, text: str, *words, name="big.toml", extra=()):
    p = tmp_path / name
    p.write_text(text)
    r = subprocess.run(
        [sys.executable, "-m", "mixflow.cli", "check", str(p), *extra],
        capture_output=True,
        text=True,
        timeout=60,  # the defects were hangs of minutes: a refusal is immediate
        env=SUBPROCESS_ENV,
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert "Traceback" not in r.stderr and lines and all(x.startswith(f"mixflow: {p}: ") for x in lines), r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)
    return r.stderr


@pytest.mark.parametrize(
    "text, words",
    [
        ("x = " + "[" * 5000 + "]" * 5000 + "\n", ["nested too deeply"]),
        ("x = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n", ["nested too deeply"]),
        ("x = " + "9" * 5000 + "\n", ["(toml)", "4300 digits"]),
        (".".join(f"k{i}" for i in range(20000)) + " = 1\n", ["dotted parts"]),
        ("[" + ".".join(f"t{i}" for i in range(5000)) + "]\n", ["dotted parts"]),
    ],
)
def test_parser_traps(tmp_path, text, words):
    _refused_quickly(tmp_path, PAPER_TEXT + "\n" + text, *words)


def test_floats_and_times_are_not_keys():
    from mixflow.scenario.load import prescan

    text = 'a = [1.5, -2.25, +3.0e5, 1979-05-27T07:32:00.999]\nb = "x.y.z.w"\nc = 1 # d.e.f.g\n'
    assert prescan(text, 2) is None
    assert prescan("a.b.c = 1\n", 2) == (1, 3)


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("\nhorizon_s = 10800", "\nhorizon_s = 1e308", ["simulation.horizon_s", "steps: more than any run"]),
        ("\ntime_step_s = 10 ", "\ntime_step_s = 1e-300 ", ["simulation.horizon_s", "steps: more than any run"]),
        ("\nhorizon_s = 10800", "\nhorizon_s = 1e9", ["simulation.horizon_s", "GiB", "--allow-large"]),
        ("\ncells = 17", "\ncells = 1000000", ["expressways[0].cells", "less than or equal to 100000"]),
        ("\ncells = 17", "\ncells = " + "9" * 400, ["expressways[0].cells"]),
        ("\nparticles = 20", "\nparticles = 1000000000", ["control.mpc.particles"]),
        ("\nprediction_steps = 30", "\nprediction_steps = 10000000", ["control.mpc.prediction_steps"]),
    ],
)
def test_sizes_that_cannot_run(tmp_path, old, new, words):
    assert old in PAPER_TEXT
    _refused_quickly(tmp_path, PAPER_TEXT.replace(old, new, 1), *words)


def test_a_long_mpc_run_is_refused_before_it_starts(capsys, tmp_path):
    p = tmp_path / "swarm.toml"
    p.write_text(PAPER_TEXT.replace("\nparticles = 20\n", "\nparticles = 100000\n", 1))
    rc, _, err = run_cli(capsys, "run", str(p), "--policy", "cgc", "--out", str(tmp_path / "o"), "--no-progress")
    assert_refused(rc, err, p, "control.mpc", "would take about", "--allow-large")
    assert not (tmp_path / "o").exists()
    # ngnc on the same file is fine: the swarm only matters to the MPC
    rc, _, err = run_cli(capsys, "run", str(p), "--out", str(tmp_path / "o"), "--no-plots", "--no-progress")
    assert rc == 0, err


def test_a_huge_profile_is_refused_before_it_is_parsed(tmp_path):
    pts = 3_000_000
    text = PAPER_TEXT.replace(
        "[profiles.trapezoid]",
        "[profiles.huge]\ntimes_s = ["
        + ",".join(str(i) for i in range(pts))
        + "]\nvalues = ["
        + ",".join("1" for _ in range(pts))
        + "]\n\n[profiles.trapezoid]",
    )
    _refused_quickly(tmp_path, text, "(file)", "MiB", "--allow-large")


def test_profile_points_limit_and_its_override():
    d = paper_dict()
    n = 2000
    d["profiles"]["fine"] = {"times_s": [10800.0 * i / (n - 1) for i in range(n)], "values": [1.0] * n}
    d["demand"][0] = {"origin": "SR1", "destination": "SR1", "profile": "fine", "rate_veh_s": 2.0}
    with pytest.raises(ScenarioError, match="demand points"):
        parse_scenario(d, limits=Limits(profile_points=1000))
    sc = parse_scenario(d, limits=Limits(profile_points=1000, allow_large=True))
    spec = compile_spec(sc)
    assert spec.demand[:, 0] == pytest.approx(2.0)  # a constant profile of many points is still 2 veh/s


def test_memory_limit_and_its_override():
    d = paper_dict()
    with pytest.raises(ScenarioError, match="time series") as exc:
        parse_scenario(d, limits=Limits(memory_bytes=1e6))
    assert exc.value.field == "simulation.horizon_s"
    parse_scenario(d, limits=Limits(memory_bytes=1e6, allow_large=True))


def test_estimated_columns_match_the_real_csv(paper_spec, corridor_spec):
    """The size estimate counts the columns the run will write."""
    from mixflow.limits import estimate
    from mixflow.loop import run_policy

    for spec in (paper_spec, corridor_spec):
        res = run_policy(spec, "ngnc", progress=False)
        assert estimate(spec.scenario, spec.routes).columns == len(res.to_pandas().columns)


def test_demand_integration_is_linear_in_profile_points():
    """3 million points and 1080 steps: the exact step means, without a scan per step."""
    from mixflow.model.spec_parts import antiderivative

    t = np.linspace(0.0, 10800.0, 3_000_001)
    v = 1.0 + np.sin(t / 1000.0)
    edges = np.arange(1081) * 10.0
    means = np.diff(antiderivative(t, v, edges)) / 10.0
    exact = 1.0 + (np.cos(edges[:-1] / 1000.0) - np.cos(edges[1:] / 1000.0)) * 1000.0 / 10.0
    assert np.abs(means - exact).max() < 1e-6


# ------------------------------------------------------------------ accepted but wrong, now refused


def test_fixed_control_is_validated_on_load(capsys, tmp_path):
    d = paper_dict()
    d["fixed_control"] = {
        "perimeter": {"SR1:SR9": 0.5},
        "metering": {"SR1:E12": 0.5},
        "guidance": {"SR1:SR2": [0.3, 0.3], "SR1:E12": [0.2, 0.3, 0.5], "SR1:SR1": [1.0]},
    }
    p = tmp_path / "fc.toml"
    p.write_text(tomli_w.dumps(d))
    for cmd in (["check", str(p)], ["run", str(p), "--out", str(tmp_path / "o"), "--no-progress"]):
        rc, _, err = run_cli(capsys, *cmd)
        assert_refused(rc, err, p)
        lines = err.strip().splitlines()
        assert len(lines) == 4, err  # every problem at once, one per line
        assert "fixed_control.perimeter.SR1:SR9: unknown boundary direction" in lines[0]
        assert "fixed_control.guidance.SR1:SR2: route shares sum to 0.6" in err
        assert "fixed_control.guidance.SR1:E12: give 2 route shares" in err
        assert "fixed_control.guidance.SR1:SR1: this OD pair has a single route" in err


@pytest.mark.parametrize("name", ["total"])
def test_reserved_names(name):
    d = paper_dict()
    d["regions"][0]["name"] = name
    with pytest.raises(ScenarioError, match="is reserved"):
        parse_scenario(d)


def test_names_cannot_collide_with_result_columns(tmp_path):
    """A region called ramps_E12 (once the ramp column's name) or acc_x gets its own columns."""
    from mixflow.loop import run_policy

    d = two_regions(horizon=300.0)
    ren = {"A": "ramps_EAB", "B": "acc_EAB"}
    for r in d["regions"]:
        r["name"] = ren[r["name"]]
    for b in d["boundaries"]:
        b["regions"] = [ren[x] for x in b["regions"]]
    for e in d["expressways"]:
        for rp in e["on_ramps"] + e["off_ramps"]:
            rp["region"] = ren[rp["region"]]
    for x in d["demand"]:
        x["origin"] = ren.get(x["origin"], x["origin"])
        x["destination"] = ren.get(x["destination"], x["destination"])
    spec = compile_spec(parse_scenario(d))
    res = run_policy(spec, "ngnc", progress=False)
    cols = list(res.to_pandas().columns)
    assert len(cols) == len(set(cols))
    s = res.summary()
    assert set(s["avg_accumulation"]) == {"ramps_EAB", "acc_EAB", "EAB", "EBA", "total"}


# ------------------------------------------------------------------ small things that were refused


def test_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "bom.toml"
    p.write_bytes(b"\xef\xbb\xbf" + PAPER.read_bytes())
    assert load_scenario(p) == load_scenario(PAPER)


def test_one_point_profile_is_a_constant():
    a = corridor_one_region(horizon=600.0)
    b = corridor_one_region(horizon=600.0)
    b["demand"][0] = {"origin": "E", "destination": "E", "times_s": [0.0], "rates_veh_s": [0.3]}
    b["profiles"] = {"flat": {"times_s": [0.0], "values": [2.0]}}
    b["demand"][1] = {"origin": "R", "destination": "R", "profile": "flat", "rate_veh_s": 0.05}
    a["demand"][1]["rates_veh_s"] = [0.1, 0.1]
    sa, sb = (compile_spec(parse_scenario(x)) for x in (a, b))
    np.testing.assert_allclose(sa.demand, sb.demand)


def test_every_problem_at_once_with_did_you_mean(capsys, tmp_path):
    d = paper_dict()
    d["control"]["mpc"]["inertia"] = 0.5
    d["regions"][0]["critical_accumulation"] = 4000.0
    d["simulation"].pop("horizon_s")
    p = tmp_path / "many.toml"
    p.write_text(tomli_w.dumps(d))
    rc, _, err = run_cli(capsys, "check", str(p))
    assert_refused(rc, err, p)
    lines = err.strip().splitlines()
    assert len(lines) == 3, err
    assert any("control.mpc.inertia: unknown key (did you mean 'inertia_start' or 'inertia_end'?)" in x for x in lines)
    assert any(
        "regions[0].critical_accumulation: unknown key (did you mean 'critical_accumulation_veh'?)" in x for x in lines
    )
    assert any("simulation.horizon_s: missing required key" in x for x in lines)


def test_unknown_key_without_a_close_match_lists_the_allowed(capsys, tmp_path):
    d = paper_dict()
    d["behaviour"]["zzz"] = 1
    p = tmp_path / "zzz.toml"
    p.write_text(tomli_w.dumps(d))
    rc, _, err = run_cli(capsys, "check", str(p))
    allowed = "logit_mu_per_min, logit_mu_per_s, compliance, travel_time"
    assert_refused(rc, err, p, f"behaviour.zzz: unknown key (allowed: {allowed})")


def test_broken_pipe_is_quiet(tmp_path):
    """`mixflow routes x.toml | head -1`: no traceback when the reader goes away."""
    from .conftest import CORRIDOR

    proc = subprocess.Popen(
        [sys.executable, "-m", "mixflow.cli", "routes", str(CORRIDOR)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=SUBPROCESS_ENV,
    )
    proc.stdout.readline()
    proc.stdout.close()  # as head does after its line
    err = proc.stderr.read().decode()
    rc = proc.wait(timeout=60)
    assert "Traceback" not in err and "BrokenPipe" not in err, err
    assert rc in (0, 141)


# ------------------------------------------------------------------ property: accepted means clean


def _leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, (*path, k))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            yield from _leaves(v, (*path, i))
    elif isinstance(v := d, int | float) and not isinstance(v, bool):
        yield path, v


_BASE = None


def _base():
    global _BASE
    if _BASE is None:
        d = paper_dict()
        d["simulation"]["horizon_s"] = 1800.0
        _BASE = (d, list(_leaves(d)))
    return _BASE


@settings(
    max_examples=25,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
    phases=[Phase.explicit, Phase.reuse, Phase.generate],  # a failing example is printed as found
)
@given(
    data=st.data(),
    policy=st.sampled_from(["ngnc", "fixed", "alinea", "perimeter"]),
)
def test_mutated_scenarios_are_refused_cleanly_or_run_cleanly(tmp_path_factory, data, policy):
    """Change one to three numbers of the paper's scenario (zero, negative, x1e6, or a random factor):
    either one line per problem and exit 2, or a run with finite results, valid JSON, and nothing
    on stderr (no numpy or matplotlib warning) but mixflow's own one-line warnings."""
    import contextlib
    import copy
    import io

    base, leaves = _base()
    d = copy.deepcopy(base)
    for _ in range(data.draw(st.integers(1, 3))):
        path, v = data.draw(st.sampled_from(leaves))
        kind = data.draw(st.sampled_from(["zero", "neg", "big", "factor"]))
        new = {"zero": 0 * v, "neg": -abs(v) - 1, "big": v * 10**6}.get(kind)
        if new is None:
            new = type(v)(v * data.draw(st.floats(0.02, 50.0))) if isinstance(v, float) else max(1, v * 2)
        x = d
        for part in path[:-1]:
            x = x[part]
        x[path[-1]] = new
    tmp = tmp_path_factory.mktemp("mut")
    p = tmp / "m.toml"
    p.write_text(tomli_w.dumps(d))
    out = tmp / "o"
    err = io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        warnings.simplefilter("always")
        plots = [] if data.draw(st.booleans()) else ["--no-plots"]
        rc = main(["run", str(p), "--policy", policy, "--out", str(out), "--no-progress", *plots])
    e = err.getvalue()
    assert "Traceback" not in e
    lines = e.strip().splitlines()
    if rc == 2:
        assert lines and all(x.startswith(f"mixflow: {p}") for x in lines), e
        assert not out.exists()
    else:
        assert rc == 0, e
        assert all(x.startswith("mixflow: warning: ") and "Warning)" not in x for x in lines), e
        s = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
        assert math.isfinite(s["tts_veh_h"])
        # round-off grows with the vehicles counted: a relative bound (a thousand steps of double rounding)
        assert abs(s["conservation_error_veh"]) <= 1e-6 + 1e-13 * s["vehicles_total"]


def test_record_columns_are_unique(paper_spec, corridor_spec):
    for spec in (paper_spec, corridor_spec):
        _, cols, _ = record_layout(spec)
        assert len(cols) == len(set(cols))


# --------------------------------------------------------------------------- empty index spaces
def _no_initial_load(d: dict) -> dict:
    for r in d["regions"]:
        r["initial_accumulation_veh"] = 0.0
    for e in d.get("expressways", []):
        e["initial_density_veh_km"] = 0.0
    return d


def _demand(d: dict, keep) -> dict:
    d["demand"] = [x for x in d["demand"] if keep(x["origin"], x["destination"])]
    return d


def _variant(name: str) -> dict:
    """two_regions (conftest) with one index space emptied."""
    d = two_regions(horizon=600.0)
    d["control"] = {"mpc": {"particles": 8, "iterations": 3, "patience": 2, "prediction_steps": 3}}
    regions = {"A", "B"}
    if name == "no region legs":  # expressway through traffic only
        _demand(_no_initial_load(d), lambda o, t: o == t == "EAB")
    elif name == "no ramps":
        for e in d["expressways"]:
            e["on_ramps"], e["off_ramps"] = [], []
        _demand(d, lambda o, t: (o in regions and t in regions) or o == t == "EAB" or o == t == "EBA")
    elif name == "no boundaries":
        d["boundaries"] = []
    elif name == "no guided OD pair":  # every OD pair has one route
        _demand(d, lambda o, t: o == t)
    elif name == "no expressway":
        d["expressways"] = []
        _demand(d, lambda o, t: o in regions and t in regions)
    elif name == "no demand (rates 0)":
        for x in d["demand"]:
            x["rates_veh_s"] = [0.0, 0.0]
    elif name == "one region alone":
        d["regions"], d["boundaries"], d["expressways"] = d["regions"][:1], [], []
        _demand(d, lambda o, t: o == t == "A")
    return d


EMPTY = ["no region legs", "no ramps", "no boundaries", "no guided OD pair", "no expressway", "no demand (rates 0)",
         "one region alone"]  # fmt: skip


@pytest.mark.parametrize("name", EMPTY)
def test_every_policy_runs_where_an_index_space_is_empty(tmp_path, capsys, name):
    """What check accepts runs, under every policy: finite results, every vehicle counted. The CLI writes
    the whole run (figures included) for ngnc and cgc; the others run in the closed loop and write their series."""
    from mixflow import POLICIES, run_policy

    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(_variant(name)))
    assert main(["check", str(p)]) == 0, capsys.readouterr().err
    spec = compile_spec(load_scenario(p))
    for policy in POLICIES:
        if policy in ("ngnc", "cgc"):
            out = tmp_path / policy
            assert main(["run", str(p), "--policy", policy, "--out", str(out), "--no-progress"]) == 0, policy
            s = json.loads((out / "summary.json").read_text(), parse_constant=lambda c: pytest.fail(c))
            assert (out / "overview.png").exists() and (out / "manifest.json").exists()
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # (nothing to act on: said in one line, tested elsewhere)
                res = run_policy(spec, policy, progress=False)
            res.write_timeseries(tmp_path / policy)
            s = json.loads(json.dumps(res.summary(), allow_nan=False))
        assert math.isfinite(s["tts_veh_h"]) and s["tts_veh_h"] >= 0, policy
        assert abs(s["conservation_error_veh"]) < 1e-8, policy
    assert "Traceback" not in capsys.readouterr().err


@pytest.mark.parametrize(
    ("edit", "words"),
    [
        (lambda d: d.update(demand=[]), "demand: List should have at least 1 item"),
        (lambda d: _demand(d, lambda o, t: o == t == "EAB"), "regions[0].initial_accumulation_veh: 800 veh in A"),
        (lambda d: _demand(_no_initial_load(d), lambda o, t: o == t == "EAB").update(
            expressways=[{**e, "initial_density_veh_km": 10.0} for e in d["expressways"]]),
         "expressways[1].initial_density_veh_km: no route with demand passes cells 1-12 of EBA"),
    ],
)  # fmt: skip
def test_no_demand_or_an_initial_load_nowhere_to_go_is_refused_in_one_line(tmp_path, capsys, edit, words):
    """No OD pair at all, or vehicles at t = 0 where no route with demand goes (they could not be placed
    on a route: they would be lost): refused, one line per problem, naming the field."""
    d = _variant("no boundaries")
    edit(d)
    p = tmp_path / "s.toml"
    p.write_text(tomli_w.dumps(d))
    assert main(["run", str(p), "--out", str(tmp_path / "o")]) == 2
    err = [x for x in capsys.readouterr().err.strip().splitlines() if not x.startswith("mixflow: warning: ")]
    assert all(line.startswith(f"mixflow: {p}: ") for line in err) and any(words in line for line in err), err
    assert not (tmp_path / "o").exists()
