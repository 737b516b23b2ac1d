"""Networks beyond two regions: bounded route sets, `mixflow generate`, time series of wide runs."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixflow.cli import main
from mixflow.generate import generate
from mixflow.model.topology import all_routes, choose_routes, free_flow_time, od_routes
from mixflow.scenario import load_scenario, parse_scenario

from .conftest import CORRIDOR, PAPER


def _scenario(layout, k, seed=0, **routes):
    data = generate(layout, k, seed=seed)
    if routes:
        data["routes"] = routes
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # (trip lengths that a tighter bound leaves unused)
        return parse_scenario(data)


def _exhaustive(sc, kmax, detour):
    """The bounded set by brute force: every allowed route, per OD the kmax fastest within detour of the fastest."""
    ods = {(d.origin, d.destination) for d in sc.demand}
    out = {}
    for od, rts in od_routes([r for r in all_routes(sc) if (r.origin, r.destination) in ods]).items():
        timed = sorted(((free_flow_time(sc, r), r) for r in rts), key=lambda x: x[0])
        fastest = timed[0][0]
        out[od] = [(t, r) for t, r in timed if t <= fastest * (1 + detour) * (1 + 1e-12)][:kmax]
    return out


@pytest.mark.parametrize("path", [PAPER, CORRIDOR])
def test_the_bounds_keep_every_route_of_the_shipped_scenarios(path):
    """The paper's topology still yields Table I's 20 routes (and the corridor its 45), in the same order."""
    sc = load_scenario(path)
    ods = {(d.origin, d.destination) for d in sc.demand}
    every = [r.label for r in all_routes(sc) if (r.origin, r.destination) in ods]
    chosen = choose_routes(sc)
    assert [r.label for r in chosen.routes] == every and chosen.cut == ()
    if path == PAPER:
        assert len(every) == 20


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    layout_k=st.sampled_from([("row", 2), ("row", 3), ("row", 4), ("grid", 4), ("row", 5)]),
    seed=st.integers(0, 50),
    kmax=st.integers(1, 5),
    detour=st.sampled_from([0.0, 0.1, 0.3, 1.0, 5.0]),
)
def test_the_best_first_search_keeps_what_brute_force_keeps(layout_k, seed, kmax, detour):
    """Against every allowed route, timed and cut by hand: the same routes per OD pair (times equal up to
    ties, which either may break), none slower than max_detour over the fastest, at most max_per_od."""
    sc = _scenario(*layout_k, seed=seed, max_per_od=kmax, max_detour=detour)
    want = _exhaustive(sc, kmax, detour)
    chosen = choose_routes(sc)
    got = od_routes(list(chosen.routes))
    times = dict(zip(chosen.routes, chosen.times, strict=True))
    assert set(got) == set(want)
    for od, rts in got.items():
        assert len(rts) == len(want[od]) <= kmax
        assert sorted(times[r] for r in rts) == pytest.approx([t for t, _ in want[od]], rel=1e-12)
        fastest = want[od][0][0]
        assert all(times[r] <= fastest * (1 + detour) * (1 + 1e-9) for r in rts)
        assert all(times[r] == pytest.approx(free_flow_time(sc, r), rel=1e-12) for r in rts)
    for rt, t, why in chosen.cut:  # what was cut was cut for a reason that holds
        kept = [times[r] for r in got[(rt.origin, rt.destination)]]
        assert ("max_per_od" in why and len(kept) == kmax and t >= max(kept) - 1e-9) or (
            "max_detour" in why and t > min(kept) * (1 + detour)
        )


def test_a_grid_of_16_regions_compiles_with_bounded_routes(capsys):
    """4 x 4: every OD pair keeps at most 4 routes (the exhaustive set has hundreds of thousands)."""
    sc = _scenario("grid", 16)
    chosen = choose_routes(sc)
    by_od = od_routes(list(chosen.routes))
    assert max(len(r) for r in by_od.values()) == 4 and len(by_od) == len(sc.demand)
    assert len(chosen.routes) <= 4 * len(sc.demand)


def test_a_pair_that_rule_1_makes_unreachable_costs_no_search(monkeypatch):
    """From one expressway to the other takes a second expressway leg (rule 1): no route, found without expanding a
    single partial route (the lower bounds keep rule 1), and the exhaustive enumeration agrees."""
    from mixflow.model import topology

    sc = _scenario("row", 3)
    assert not [r for r in all_routes(sc) if (r.origin, r.destination) == ("E_fwd", "E_back")]
    monkeypatch.setattr(topology, "MAX_PARTIAL_ROUTES", 0)  # a single expansion would raise
    assert choose_routes(sc, {("E_fwd", "E_back"), ("E_back", "E_fwd")}).routes == ()


def test_a_grid_of_25_regions_compiles_with_bounded_routes(monkeypatch):
    """5 x 5: every OD pair with demand keeps one to four routes, each timed as the free-flow time says, and the
    searches of the whole scenario stay far inside their budget (14,630 expansions when measured)."""
    from mixflow.model import topology

    sc = _scenario("grid", 25)
    monkeypatch.setattr(topology, "MAX_PARTIAL_ROUTES", 50_000)
    chosen = choose_routes(sc)
    by_od = od_routes(list(chosen.routes))
    assert set(by_od) == {(d.origin, d.destination) for d in sc.demand}
    assert max(len(r) for r in by_od.values()) == 4
    times = zip(chosen.routes, chosen.times, strict=True)
    assert all(t == pytest.approx(free_flow_time(sc, r), rel=1e-12) for r, t in times)


def test_generate_writes_a_valid_reproducible_scenario(tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    assert main(["generate", "grid", "9", "--seed", "3", "--out", str(a)]) == 0
    assert main(["generate", "grid", "9", "--seed", "3", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()  # seeded
    sc = load_scenario(a)
    assert len(sc.regions) == 9 and len(sc.boundaries) == 12 and len(sc.expressways) == 2
    assert all(e.cells == 8 * 9 + 1 and len(e.on_ramps) == len(e.off_ramps) == 9 for e in sc.expressways)
    ods = {(d.origin, d.destination) for d in sc.demand}
    assert ("R1_1", "R3_3") in ods and ("E_fwd", "E_fwd") in ods  # between all pairs with a route
    capsys.readouterr()
    assert main(["generate", "row", "2", "--seed", "3", "--out", str(tmp_path / "c.toml")]) == 0
    assert "warning" not in capsys.readouterr().err
    # the two-region row is the paper's layout: its 20 routes and 12 controls
    assert main(["check", str(tmp_path / "c.toml")]) == 0
    assert "20 routes with demand, 12 control variables" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, words",
    [
        (["generate", "grid", "8"], ["grid", "square"]),
        (["generate", "row", "1"], ["at least 2"]),
        (["generate", "ring", "4"], ["row", "grid"]),
        (["generate", "row", "3", "--seed", "-1"], ["--seed"]),
    ],
)
def test_generate_bad_arguments_are_one_line(tmp_path, capsys, argv, words):
    try:
        rc = main([*argv, "--out", str(tmp_path / "x.toml")])
    except SystemExit as exc:  # argparse's own refusals (a layout it does not know)
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and err.strip().count("\n") == 0, err
    for w in words:
        assert w in err
    assert not (tmp_path / "x.toml").exists()


def test_a_route_search_past_its_budget_is_one_line(tmp_path, capsys, monkeypatch):
    """A network whose bounded route search would take minutes is refused, naming [routes] and what to lower."""
    import tomli_w

    from mixflow.model import topology

    assert main(["generate", "row", "3", "--out", "/proc/x.toml"]) == 2  # an unwritable --out: one line
    assert "--out: cannot write it" in capsys.readouterr().err
    path = tmp_path / "g.toml"
    path.write_bytes(tomli_w.dumps(generate("grid", 4, seed=0)).encode())
    monkeypatch.setattr(topology, "MAX_PARTIAL_ROUTES", 50)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and f"{path}: routes: the route search passed 50 partial routes" in err
    assert "lower max_detour" in err


def test_routes_shows_what_was_cut_and_why(tmp_path, capsys):
    import tomli_w

    data = generate("row", 4, seed=1)
    data["routes"] = {"max_per_od": 2}
    path = tmp_path / "r.toml"
    path.write_bytes(tomli_w.dumps(data).encode())
    assert main(["routes", str(path)]) == 0
    out = capsys.readouterr().out
    assert "at most 2 per pair" in out and "cut: " in out and "more than max_per_od = 2" in out
    assert main(["routes", str(path), "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == len(choose_routes(load_scenario(path)).routes)


def test_a_wide_time_series_keeps_its_detail_out_of_the_csv(tmp_path):
    """Past CSV_MAX_COLUMNS the route shares, densities and controls go to timeseries_detail.npz; both read back
    as one frame with every column of the run, values as written (%.6g in the CSV, exact in the npz)."""
    import pandas as pd

    from mixflow.loop import run_policy
    from mixflow.model.spec import compile_spec
    from mixflow.results import load_timeseries

    spec = compile_spec(load_scenario(PAPER))
    res = run_policy(spec, "ngnc", progress=False)
    names, values = res.table()
    small = tmp_path / "small"
    small.mkdir()
    assert res.write_timeseries(small) == ["timeseries.csv"]  # the paper's series fits
    df = pd.read_csv(small / "timeseries.csv")
    assert list(df.columns) == names
    np.testing.assert_allclose(df.to_numpy(), values, rtol=1e-5, atol=1e-9)
    wide = tmp_path / "wide"
    wide.mkdir()
    assert res.write_timeseries(wide, max_csv_columns=10) == ["timeseries.csv", "timeseries_detail.npz"]
    narrow = pd.read_csv(wide / "timeseries.csv")
    assert (
        "acc_SR1" in narrow
        and "tts_veh_s" in narrow
        and not any(c.startswith(("share", "density", "g[")) for c in narrow)
    )
    full = load_timeseries(wide)
    assert list(full.columns) == names
    np.testing.assert_array_equal(full.to_numpy(), values)


# ------------------------------------------------------------------ regional guidance (control/guidance.py)
FAST = {"particles": 8, "iterations": 6, "patience": 3, "prediction_steps": 3, "control_steps": 2}


def test_regional_guidance_is_the_per_od_guidance_on_the_papers_case():
    """Every OD pair of the paper's case parts at its origin: each split is one OD pair's, variable for variable."""
    from mixflow.control.guidance import RegionalGuidance
    from mixflow.model.spec import compile_spec

    spec = compile_spec(load_scenario(PAPER))
    rg = RegionalGuidance(spec)
    sl = spec.control_slices()["guidance"]
    assert rg.n_variables == sl.stop - sl.start == 6
    assert rg.labels == ["g[SR1>SR2:SR2]", "g[SR1>E12:E12]", "g[SR2>SR1:SR1]", "g[SR2>E21:E21]",
                         "g[E12>SR2:SR2]", "g[E21>SR1:SR1]"]  # fmt: skip
    G = np.random.default_rng(0).uniform(0, 1, (50, 6))
    np.testing.assert_allclose(rg.od_guidance(G), G, rtol=0, atol=1e-12)


def test_regional_route_shares_by_hand():
    """A generated row of 3: shares sum to 1 per OD pair, and one OD pair's by hand from its branch splits."""
    from mixflow.control.guidance import RegionalGuidance
    from mixflow.model.spec import compile_spec

    spec = compile_spec(_scenario("row", 3, seed=2))
    rg = RegionalGuidance(spec)
    G = np.random.default_rng(1).uniform(0, 1, rg.n_variables)
    th = rg.route_shares(G)
    opt = rg.option_shares(G)
    k = 0
    for _, m in rg._od_sizes:
        t = th[k : k + m]
        assert np.all(t >= 0) and t.sum() == pytest.approx(1.0, abs=1e-12)
        k += m
    # R1 -> R3: its routes part at R1 (towards R2 or onto E_fwd); those via R2 part again there
    d = spec.od_pairs.index(("R1", "R3"))
    routes = [spec.routes[y].nodes for y in spec.od_route_index[d]]
    k = sum(m for dd, m in rg._od_sizes if dd < d)
    share = dict(zip(routes, th[k : k + len(routes)], strict=True))

    def split(node, nxt, among):
        g = rg.groups.index((node, "R3"))
        o0 = sum(len(o) for o in rg.options[:g])
        s = {b: opt[o0 + rg.options[g].index(b)] for b in among}
        return s[nxt] / sum(s.values())

    for r in routes:  # the product along the route of the split at every node where this OD pair's routes part
        want = 1.0
        for i in range(len(r) - 1):
            after = tuple(dict.fromkeys(x[i + 1] for x in routes if x[: i + 1] == r[: i + 1] and len(x) > i + 1))
            if len(after) > 1:
                want *= split(r[i], r[i + 1], after)
        assert share[r] == pytest.approx(want, rel=1e-12)
    assert len(routes) == 4


def test_an_mpc_with_regional_guidance_decides_fewer_variables_and_runs():
    from mixflow.loop import run_policy
    from mixflow.model.spec import compile_spec

    data = generate("grid", 4, seed=0)
    data["simulation"]["horizon_s"] = 600.0
    out = {}
    for mode in ("od", "regional"):
        d = json.loads(json.dumps(data))
        d["control"] = {"mpc": {**FAST, "guidance": mode}}
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            spec = compile_spec(parse_scenario(d))
        res = run_policy(spec, "cgc", progress=False)
        s = res.summary()
        assert np.all(np.isfinite(res.controls)) and abs(s["conservation_error_veh"]) < 1e-6
        assert np.all((res.controls >= 0) & (res.controls <= 1))
        out[mode] = s["mpc"]["decision_variables"]
    assert out["regional"] < out["od"] == spec.n_controls
