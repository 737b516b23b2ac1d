"""Figures: properties read off the matplotlib objects (cells, ticks, ramps, panels,
line styles, legend placement), not image comparisons. Paper scenario, 30 min horizon."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from matplotlib.collections import QuadMesh
from matplotlib.colors import to_rgba
from matplotlib.image import AxesImage

from mixflow import compile_spec, run_policy
from mixflow.control.policy import FixedControlPolicy, NoControl
from mixflow.experiments import casestudy_plots
from mixflow.plotting import cell_ticks, guided_ods, line_styles, plot_density, plot_run
from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

from .conftest import PAPER

FIXED = dict(perimeter={"SR1:SR2": 0.5}, guidance={"SR1:SR2": [0.3, 0.7]})


@pytest.fixture(scope="module")
def spec():
    d = scenario_to_dict(load_scenario(PAPER))
    d["simulation"]["horizon_s"] = 1800
    return compile_spec(parse_scenario(d))


@pytest.fixture(scope="module")
def ngnc(spec):
    return run_policy(spec, NoControl(), progress=False)


@pytest.fixture(scope="module")
def fixed(spec):
    return run_policy(spec, FixedControlPolicy(spec, **FIXED), progress=False)


@pytest.fixture(scope="module")
def case_figures(spec, ngnc, fixed):
    """Every case-study figure, from open-loop stand-ins for the case study's runs."""
    res = {"ngnc": ngnc, "ncgc": fixed, "cgc": fixed}
    res["ngnc_mu0.05"] = run_policy(spec, NoControl(), mu_per_min=0.05, progress=False)
    for eps, name in ((0.0, "cgc_eps0"), (1.0, "cgc_eps1")):
        res[name] = run_policy(spec, FixedControlPolicy(spec, **FIXED), compliance=eps, progress=False)
    figs = dict(casestudy_plots.all_figures(res))
    for fig in figs.values():
        fig.canvas.draw()
    yield figs
    for fig in figs.values():
        _close(fig)


def _close(fig):
    import matplotlib.pyplot as plt  # after mixflow.plotting has chosen the headless backend

    plt.close(fig)


def _drawn(fig):
    fig.canvas.draw()
    return fig


def _panel(fig, key):
    found = [ax for ax in fig.axes if ax.get_gid() == f"overview:{key}"]
    assert len(found) <= 1
    return found[0] if found else None


def _density_axes(fig, spec):
    axes = {ax.get_gid(): ax for ax in fig.axes if (ax.get_gid() or "").startswith("density:")}
    assert sorted(axes) == sorted(f"density:{e}" for e in spec.expressway_names)
    return [axes[f"density:{e}"] for e in spec.expressway_names]


def _has_content(ax):
    return bool(ax.lines or ax.collections or ax.images or ax.patches)


def _legends(fig):
    out = [(ax, ax.get_legend()) for ax in fig.axes if ax.get_legend() is not None]
    return out + [(None, leg) for leg in fig.legends]


def assert_legends_outside(fig):
    """No legend's drawn box overlaps the data area of any axes (twins included)."""
    r = fig.canvas.get_renderer()
    data_areas = [ax.get_window_extent(r) for ax in fig.axes if _has_content(ax)]
    for _, leg in _legends(fig):
        lb = leg.get_window_extent(r)
        for ab in data_areas:
            overlap_w = min(lb.x1, ab.x1) - max(lb.x0, ab.x0)
            overlap_h = min(lb.y1, ab.y1) - max(lb.y0, ab.y0)
            assert overlap_w <= 0.5 or overlap_h <= 0.5, [t.get_text() for t in leg.get_texts()]


def assert_distinct_styles(fig):
    for ax in fig.axes:
        pairs = [(to_rgba(ln.get_color()), str(ln.get_linestyle())) for ln in ax.lines]
        assert len(pairs) == len(set(pairs)), (ax.get_title(), [ln.get_label() for ln in ax.lines])


# ------------------------------------------------------------------------------ density


def test_density_is_drawn_as_cells(ngnc, spec):
    A = spec.arrays
    fig = _drawn(plot_density(ngnc))
    dens = ngnc.group("density")
    n = dens.shape[0]
    for ei, ax in enumerate(_density_axes(fig, spec)):
        L = int(A.e_last[ei] - A.e_first[ei] + 1)
        images = [im for im in ax.images if isinstance(im, AxesImage)]
        meshes = [c for c in ax.collections if isinstance(c, QuadMesh)]
        assert len(images) + len(meshes) == 1
        if images:
            art = images[0]
            assert art.get_interpolation() in ("nearest", "none")
            assert art.get_array().shape == (L, n)
        else:
            art = meshes[0]
            assert art.get_array().shape == (L, n)  # one quadrilateral per (cell, step)
            coords = art.get_coordinates()
            assert coords.shape == (L + 1, n + 1, 2)
            np.testing.assert_allclose(coords[:, 0, 1], np.arange(L + 1) + 0.5)  # cell k spans k +- 1/2
        np.testing.assert_array_equal(
            np.asarray(art.get_array()), dens[:, A.e_first[ei] : A.e_last[ei] + 1].T
        )  # the recorded densities, unsmoothed
        assert art.norm.vmin == 0 and art.norm.vmax == pytest.approx(A.e_kj1[ei] * 1000)
        assert "veh/km" in art.colorbar.ax.get_ylabel()
        ticks = ax.get_yticks()
        assert len(ticks) >= 2
        assert np.all(ticks == np.round(ticks)) and ticks.min() >= 1 and ticks.max() <= L
        lo, hi = ax.get_ylim()
        assert lo < 1 < L < hi  # cell 1 at the bottom: upstream
    _close(fig)


def test_density_marks_every_ramp(ngnc, spec):
    A = spec.arrays
    fig = _drawn(plot_density(ngnc))
    for ei, ax in enumerate(_density_axes(fig, spec)):
        first = int(A.e_first[ei])
        labels = {}
        for child in ax.child_axes:
            for loc, lbl in zip(child.get_yticks(), child.get_yticklabels(), strict=True):
                labels[int(round(loc))] = lbl.get_text()
        markers = {gid: ln for ln in ax.lines if (gid := ln.get_gid()) in ("on-ramps", "off-ramps")}
        ramps = [
            ("on", int(A.o_cell[o]) - first + 1, spec.onramp_labels[o].split(":")[0])
            for o in range(len(spec.onramp_labels))
            if A.o_exp[o] == ei
        ] + [
            ("off", int(A.f_cell[f]) - first + 1, spec.offramp_labels[f].split(":")[1])
            for f in range(len(spec.offramp_labels))
            if A.f_exp[f] == ei
        ]
        assert {k for k, _, _ in ramps} == {"on", "off"}  # the paper's corridor has both
        for kind, cell, region in ramps:
            assert f"{kind} {region}" in labels.get(cell, ""), (spec.expressway_names[ei], kind, cell, labels)
            assert cell in markers[f"{kind}-ramps"].get_ydata()
        # on- and off-ramps look different
        assert markers["on-ramps"].get_marker() != markers["off-ramps"].get_marker()
        assert to_rgba(markers["on-ramps"].get_color()) != to_rgba(markers["off-ramps"].get_color())
    _close(fig)


def test_density_shows_direction_of_travel(ngnc, spec):
    fig = _drawn(plot_density(ngnc))
    for ax in _density_axes(fig, spec):
        texts = [ax.get_ylabel()] + [t.get_text() for t in ax.texts]
        assert any("direction of travel" in t and "→" in t for t in texts)
    _close(fig)


@pytest.mark.parametrize("L", [1, 5, 17, 20, 21, 24, 37, 100, 101, 999, 12345])
def test_cell_ticks_are_integers_in_range(L):
    ticks = cell_ticks(L)
    assert ticks[0] == 1 and all(isinstance(t, int) for t in ticks)
    assert all(1 <= t <= L for t in ticks) and ticks == sorted(set(ticks))
    assert len(ticks) == L if L <= 20 else 4 <= len(ticks) <= 14


# ------------------------------------------------------------------------------ overview


def test_ngnc_overview_has_no_control_and_no_empty_panel(ngnc):
    fig = _drawn(plot_run(ngnc, "overview"))
    keys = [ax.get_gid() for ax in fig.axes]
    queued = ngnc.group("queue").max() > 1e-6
    held = ngnc.group("held").max() > 0.5
    assert keys == ["overview:accumulation", "overview:flow"] + (["overview:queue"] if queued else []) + (
        ["overview:held"] if held else []
    )
    if held:  # the vehicles each exit holds back, one line per exit that holds any
        panel = _panel(fig, "held")
        exits = list(ngnc.spec.onramp_labels) + list(ngnc.spec.boundary_labels)
        for ln in panel.lines:
            j = [lab.replace(":", " → ") for lab in exits].index(ln.get_label())
            np.testing.assert_array_equal(ln.get_ydata(), ngnc.group("held")[:, j])
    for ax in fig.axes:
        assert _has_content(ax), ax.get_title(loc="left")
    assert ngnc.guided is not None and not ngnc.guided.any()
    assert_distinct_styles(fig)
    assert_legends_outside(fig)
    _close(fig)


def test_a_panel_of_hundreds_of_lines_draws_the_ones_that_vary_most(ngnc, monkeypatch):
    """A city's route shares: past MAX_LINES lines a panel draws (and names) only those of widest range."""
    from mixflow import plotting

    t = np.linspace(0.0, 1.0, len(ngnc.time_s))
    rng = np.random.default_rng(0)
    spans = rng.permutation(40).astype(float)  # line i moves over spans[i]
    series = [(f"route {i}", 0.5 + spans[i] / 100.0 * np.sin(6 * t)) for i in range(40)]
    monkeypatch.setattr(plotting, "_overview_panels", lambda res: [dict(key="guidance", title="Shares",
                        ylabel="θ̂ (–)", series=series, control=True)])  # fmt: skip
    fig = _drawn(plot_run(ngnc, "overview"))
    (ax,) = fig.axes
    want = [f"route {i}" for i in range(40) if spans[i] >= 24]  # the 16 widest, in their order
    assert [ln.get_label() for ln in ax.lines] == want
    assert len(ax.get_legend().get_texts()) == plotting.MAX_LINES == 16
    assert "the 16 of 40 that vary most" in ax.get_title(loc="left")
    _close(fig)


def test_fixed_overview_panels(fixed, spec):
    before = (fixed.records.copy(), fixed.controls.copy())
    fig = _drawn(plot_run(fixed, "overview"))
    assert _panel(fig, "metering") is None  # no ramp is metered
    u = _panel(fig, "perimeter")
    assert u is not None and u.get_ylabel().startswith("u")
    assert [ln.get_label() for ln in u.lines] == ["SR1 → SR2"]
    np.testing.assert_allclose(u.lines[0].get_ydata(), 0.5)
    th = _panel(fig, "guidance")
    assert th is not None and "θ̂" in th.get_ylabel()
    d = [f"{o}:{t}" for o, t in spec.od_pairs].index("SR1:SR2")
    assert [ln.get_label().replace(" → ", "->") for ln in th.lines] == [
        spec.routes[y].label for y in spec.od_route_index[d]
    ]
    # the shares theta-hat = (0.3, 0.7), not the stick-breaking variable (0.3) and 1
    for ln, share in zip(th.lines, (0.3, 0.7), strict=True):
        np.testing.assert_allclose(ln.get_ydata(), share)
    for ax in fig.axes:
        assert _has_content(ax)
        for ln in ax.lines:
            assert not ln.get_label().startswith("g[")
    assert_distinct_styles(fig)
    assert_legends_outside(fig)
    _close(fig)
    # plotting never changes a result
    np.testing.assert_array_equal(fixed.records, before[0])
    np.testing.assert_array_equal(fixed.controls, before[1])


def test_guided_is_recorded_and_has_a_fallback(fixed, spec):
    d = [f"{o}:{t}" for o, t in spec.od_pairs].index("SR1:SR2")
    assert fixed.guided.dtype == bool and fixed.guided.shape == (len(spec.od_pairs),)
    assert np.flatnonzero(fixed.guided).tolist() == [d]
    assert guided_ods(fixed) == [d]
    assert guided_ods(dataclasses.replace(fixed, guided=None)) == [d]  # read off the g columns


def test_mfd_and_density_figures_are_tidy(fixed):
    for kind in ("mfd", "density"):
        fig = _drawn(plot_run(fixed, kind))
        assert_distinct_styles(fig)
        assert_legends_outside(fig)
        _close(fig)


def test_line_styles_are_distinct():
    pairs = [(to_rgba(c), str(ls)) for c, ls in line_styles(60)]
    assert len(set(pairs)) == 60


# ------------------------------------------------------------------------------ case study


def test_case_study_figures(case_figures, spec):
    assert set(case_figures) == {
        "fig10_ngnc.png",
        "fig11_mu_sweep.png",
        "fig12_ncgc.png",
        "fig13_cgc.png",
        "fig14_mfd_trajectories.png",
        "fig15_totals.png",
        "fig16_eps_sweep.png",
    }
    for name, fig in case_figures.items():
        assert_distinct_styles(fig)
        assert_legends_outside(fig)
        for ax in fig.axes:
            assert _has_content(ax), (name, ax.get_title())
            if ax.lines and not ax.get_gid():
                assert "(" in ax.get_ylabel() or ax.get_ylabel() == "", (name, ax.get_ylabel())  # units
    for name in ("fig10_ngnc.png", "fig12_ncgc.png", "fig13_cgc.png"):
        fig = case_figures[name]
        for ei, ax in enumerate(_density_axes(fig, spec)):
            L = int(spec.arrays.e_last[ei] - spec.arrays.e_first[ei] + 1)
            (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
            assert mesh.get_array().shape[0] == L
            assert ax.child_axes, "ramps marked"


def test_fig16_has_one_legend_for_both_axes(case_figures):
    fig = case_figures["fig16_eps_sweep.png"]
    twins = [ax for ax in fig.axes if ax.get_shared_x_axes().get_siblings(ax) != [ax]]
    assert len(twins) == 2
    legends = [ax.get_legend() for ax in twins if ax.get_legend() is not None]
    assert len(legends) == 1
    texts = [t.get_text() for t in legends[0].get_texts()]
    assert len(texts) == 2
    assert any("accumulation" in t for t in texts) and any("TTS" in t for t in texts)
    lines = {ln.get_label() for ax in twins for ln in ax.lines}
    assert set(texts) == lines
