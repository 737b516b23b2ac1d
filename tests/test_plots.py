"""Figures: properties read off the matplotlib objects (cells, ticks, ramps, panels,
line styles, legend placement and size, colour maps, time arrows), not image comparisons.
Paper scenario and a generated 3x3 grid, 30 min horizon."""

from __future__ import annotations

import dataclasses
import warnings

import matplotlib.cm
import numpy as np
import pytest
from matplotlib.collections import LineCollection, QuadMesh
from matplotlib.colors import to_rgba
from matplotlib.image import AxesImage
from matplotlib.text import Annotation

from mixflow import compile_spec, plotting, run_figures, run_policy
from mixflow.calibration import plots as cal_plots
from mixflow.calibration.stats import fit_mfd, mfd_speed
from mixflow.control.policy import FixedControlPolicy, NoControl
from mixflow.experiments import casestudy_plots
from mixflow.generate import generate
from mixflow.plotting import MAX_LEGEND, line_styles
from mixflow.run_figures import cell_ticks, guided_ods, plot_density, plot_run
from mixflow.scenario import load_scenario, parse_scenario, scenario_to_dict

from .conftest import PAPER

FIXED = dict(perimeter={"SR1:SR2": 0.5}, guidance={"SR1:SR2": [0.3, 0.7]})


@pytest.fixture(scope="module")
def spec():
    d = scenario_to_dict(load_scenario(PAPER))
    d["simulation"]["horizon_s"] = 1800
    return compile_spec(parse_scenario(d))


@pytest.fixture(scope="module")
def grid9():
    """NGNC on ``mixflow generate grid 9 --seed 0`` (9 regions, 29 exits), 30 min."""
    d = generate("grid", 9, seed=0)
    d["simulation"]["horizon_s"] = 1800
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        spec = compile_spec(parse_scenario(d))
    return run_policy(spec, NoControl(), progress=False)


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


def assert_inside_figure(fig):
    """Everything drawn lies on the canvas: figures are saved as laid out, not cropped to what they draw."""
    r = fig.canvas.get_renderer()
    box = fig.bbox
    parts = [ax.get_tightbbox(r) for ax in fig.axes] + [leg.get_window_extent(r) for _, leg in _legends(fig)]
    parts += [fig._suptitle.get_window_extent(r)] if fig._suptitle is not None else []
    for b in parts:
        assert box.x0 - 1 <= b.x0 and b.x1 <= box.x1 + 1 and box.y0 - 1 <= b.y0 and b.y1 <= box.y1 + 1, (b, box)


def assert_legends_capped(fig):
    assert MAX_LEGEND <= 8
    for ax, leg in _legends(fig):
        texts = [t.get_text() for t in leg.get_texts()]
        assert len(texts) <= MAX_LEGEND, (ax.get_title(loc="left") if ax else None, texts)


def _time_arrows(ax):
    return [a for a in ax.texts if isinstance(a, Annotation) and a.arrow_patch is not None]


def _index(line, xy):
    """The steps at which ``line`` passes through the point ``xy``."""
    return np.flatnonzero((line.get_xdata() == xy[0]) & (line.get_ydata() == xy[1]))


def assert_time_runs_along(ax, lines):
    """Every trajectory in ``lines`` that moves carries arrows, each from an earlier to a later step of it, in its
    colour; the circle markers sit on the trajectories' first points, the squares on their last."""
    arrows = _time_arrows(ax)
    assert all(any(_index(ln, a.xy).size and _index(ln, a.xyann).size for ln in lines) for a in arrows)
    for ln in lines:
        x, y = ln.get_xdata(), ln.get_ydata()
        mine = [
            a
            for a in arrows
            if to_rgba(a.arrow_patch.get_facecolor()) == to_rgba(ln.get_color())
            and _index(ln, a.xy).size
            and _index(ln, a.xyann).size
        ]
        if np.ptp(x) + np.ptp(y) > 0:
            assert mine, ln.get_label()
        for a in mine:
            assert _index(ln, a.xyann).min() < _index(ln, a.xy).max()  # tail earlier, head later
    marks = {
        c.get_gid(): {tuple(p) for p in c.get_offsets()} for c in ax.collections if c.get_gid() in ("start", "end")
    }
    for ln in lines:
        assert (ln.get_xdata()[0], ln.get_ydata()[0]) in marks["start"], ln.get_label()
        assert (ln.get_xdata()[-1], ln.get_ydata()[-1]) in marks["end"], ln.get_label()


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
    bars = [a.colorbar for a in _mappables(fig) if a.colorbar is not None]
    for ei, ax in enumerate(_density_axes(fig, spec)):
        L = int(A.e_last[ei] - A.e_first[ei] + 1)
        images = [im for im in ax.images if isinstance(im, AxesImage)]
        meshes = [c for c in ax.collections if isinstance(c, QuadMesh)]
        assert len(images) + len(meshes) == 1
        if images:
            art = images[0]
            assert art.get_interpolation() in ("nearest", "none") and art.origin == "lower"
            assert art.get_array().shape == (L, n)
            np.testing.assert_allclose(art.get_extent(), (0, n * A.ts / 3600, 0.5, L + 0.5))  # cell k: k +- 1/2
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
        (bar,) = [b for b in bars if b.norm is art.norm]  # its colour scale, shared or its own
        assert "veh/km" in bar.ax.get_ylabel()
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
        texts = [t for t in ax.texts if t.get_gid() == "ramp-label"]
        labels = {int(t.get_position()[1]): t.get_text() for t in texts}
        r = fig.canvas.get_renderer()
        assert all(t.get_window_extent(r).x0 > ax.get_window_extent(r).x1 for t in texts)  # beside the panel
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


def test_a_panel_of_hundreds_of_lines_names_the_ones_that_vary_most(ngnc, monkeypatch):
    """A city's route shares: past MAX_LEGEND series a panel names the MAX_LEGEND - 1 of widest range and draws
    the others grey, as one legend entry "others (N)"."""
    t = np.linspace(0.0, 1.0, len(ngnc.time_s))
    rng = np.random.default_rng(0)
    spans = rng.permutation(40).astype(float)  # line i moves over spans[i]
    series = [(f"route {i}", 0.5 + spans[i] / 100.0 * np.sin(6 * t)) for i in range(40)]
    monkeypatch.setattr(run_figures, "_overview_panels", lambda res: [dict(key="guidance", title="Shares",
                        ylabel="θ̂ (–)", series=series, control=True)])  # fmt: skip
    fig = _drawn(plot_run(ngnc, "overview"))
    (ax,) = fig.axes
    k = MAX_LEGEND - 1
    named = [i for i in range(40) if spans[i] >= 40 - k]  # the k widest, in their order
    assert [ln.get_label() for ln in ax.lines] == [f"route {i}" for i in named]
    (grey,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    others = [i for i in range(40) if i not in named]
    assert len(grey.get_segments()) == len(others) == 40 - k  # every series is drawn
    for seg, i in zip(grey.get_segments(), others, strict=True):
        np.testing.assert_array_equal(np.unique(seg[:, 1]), np.unique(series[i][1]))  # as steps of its values
    texts = [tx.get_text() for tx in ax.get_legend().get_texts()]
    assert texts == [f"route {i}" for i in named] + [f"others ({40 - k})"]
    assert f"the {k} that vary most of 40" in ax.get_title(loc="left")
    assert_inside_figure(fig)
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
        assert_inside_figure(fig)
        _close(fig)


@pytest.mark.parametrize("which", ["ngnc", "fixed"])
def test_mfd_shows_the_direction_of_time(which, request):
    """mfd.png: arrows along every region's M and G trajectory point from earlier to later steps; circles mark
    the starts, squares the ends, and the legend names both."""
    res = request.getfixturevalue(which)
    fig = _drawn(plot_run(res, "mfd"))
    (ax,) = fig.axes
    n, M, G = res.group("region_acc"), res.group("region_M"), res.completion_flow()
    assert len(ax.lines) == 2 * len(res.spec.region_names)
    for i, r in enumerate(res.spec.region_names):  # the lines are the regions' (n, M) and (n, G)
        m, g = [ln for ln in ax.lines if to_rgba(ln.get_color()) == to_rgba(line_styles(i + 1)[i][0])]
        np.testing.assert_array_equal(m.get_xydata(), np.column_stack([n[:, i], M[:, i]]))
        np.testing.assert_array_equal(g.get_xydata(), np.column_stack([n[:, i], G[:, i]]))
        assert m.get_label() == r
    assert_time_runs_along(ax, ax.lines)
    assert "start, end of the run" in [t.get_text() for t in ax.get_legend().get_texts()]
    assert "time" in ax.get_title()
    _close(fig)


def test_save_figure_writes_the_laid_out_figure(fixed, tmp_path):
    """A constrained-layout figure is written whole at its size (nothing cropped, nothing outside the canvas)."""
    from PIL import Image

    for kind in ("overview", "density", "mfd"):
        fig = plot_run(fixed, kind)
        want = tuple(int(round(v * 120)) for v in fig.get_size_inches())
        assert_inside_figure(_drawn(fig))
        plotting.save_figure(fig, tmp_path / f"{kind}.png")
        with Image.open(tmp_path / f"{kind}.png") as im:
            assert im.size == want


def _mappables(fig):
    return [
        a
        for ax in fig.axes
        for a in [*ax.collections, *ax.images]
        if isinstance(a, matplotlib.cm.ScalarMappable) and a.get_array() is not None
    ]


#: perceptually uniform colour maps that stay readable with colour-vision deficiencies (not turbo, jet, rainbow)
UNIFORM_MAPS = {"viridis", "cividis", "magma", "inferno", "plasma"}


def test_colour_maps_are_perceptually_uniform(ngnc, case_figures):
    figs = {k: plot_run(ngnc, k) for k in ("overview", "density", "mfd")}
    figs.update(case_figures)
    t = np.arange(40.0)
    keys = ("total_flow_G_veh_s", "onramp_flow_F_veh_s", "completion_flow_M_veh_s")
    ts = {"accumulation_veh": 100 * t, "production_veh_m_s": 100 * t} | dict.fromkeys(keys, t)
    runs = [dict(share_etv=s, timeseries=ts) for s in (0.0, 0.5)]
    figs["fig6"] = cal_plots.fig6(runs)
    figs["mfd_fit"] = cal_plots.fig_mfd(runs, None)
    mapped = {name: [a.get_cmap().name for a in _mappables(fig)] for name, fig in figs.items()}
    for name in ("density", "fig10_ngnc.png", "fig12_ncgc.png", "fig13_cgc.png"):
        assert mapped[name], name  # the density maps are checked
    for name, cmaps in mapped.items():
        assert set(cmaps) <= UNIFORM_MAPS, (name, cmaps)
    for name in ("overview", "density", "mfd", "fig6", "mfd_fit"):
        _close(figs[name])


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
            (cells,) = [a for a in [*ax.collections, *ax.images] if isinstance(a, QuadMesh | AxesImage)]
            assert cells.get_array().shape[0] == L
            assert any(t.get_gid() == "ramp-label" for t in ax.texts), "ramps marked"
    for fig in case_figures.values():
        assert_inside_figure(fig)


def test_fig16_series_are_distinguishable(case_figures):
    """Fig. 16's TTS and mean total accumulation against epsilon: nearly proportional, so they lie in panels of
    their own (no twin axes), in different colours, markers and line styles, and their drawn points differ."""
    fig = case_figures["fig16_eps_sweep.png"]
    for ax in fig.axes:  # no twinned y axes
        assert ax.get_shared_x_axes().get_siblings(ax) == [ax]
    (tts,) = [ln for ax in fig.axes for ln in ax.lines if ln.get_label().startswith("TTS")]
    (acc,) = [ln for ax in fig.axes for ln in ax.lines if ln.get_label().startswith("mean total accumulation")]
    assert tts.axes is not acc.axes
    assert "TTS" in tts.axes.get_ylabel() and "accumulation" in acc.axes.get_ylabel()
    assert to_rgba(tts.get_color()) != to_rgba(acc.get_color())
    assert tts.get_marker() != acc.get_marker() and tts.get_linestyle() != acc.get_linestyle()
    shown = [ln.get_transform().transform(ln.get_xydata()) for ln in (tts, acc)]
    assert np.min(np.hypot(*(shown[0] - shown[1]).T)) > 20  # pixels apart at every epsilon
    np.testing.assert_array_equal(tts.get_xdata(), acc.get_xdata())
    assert len(tts.get_xdata()) == 3  # epsilon = 0, 0.5, 1 of the fixture


def test_fig14_shows_the_direction_of_time(case_figures):
    fig = case_figures["fig14_mfd_trajectories.png"]
    axes = [ax for ax in fig.axes if ax.lines]
    assert len(axes) == 2
    for ax in axes:
        assert_time_runs_along(ax, ax.lines)
        assert "time" in ax.get_title()
    texts = [t.get_text() for _, leg in _legends(fig) for t in leg.get_texts()]
    assert texts == ["NGNC", "NCGC", "CGC", "start, end of the run"]


# ------------------------------------------------------------------------------ many regions


def test_legends_stay_short_on_a_3x3_grid(grid9):
    """A 3x3 grid: 11 accumulations and flows, 29 exits, 9 regions' M and G; no legend names more than
    MAX_LEGEND, and every series is still drawn (the ones not named in grey, as "others (N)")."""
    res = grid9
    nR = len(res.spec.region_names)
    figs = {k: _drawn(plot_run(res, k)) for k in ("overview", "density", "mfd")}
    figs.update(casestudy_plots.all_figures({"ngnc": res, "ngnc_mu0.05": res, "ncgc": res, "cgc": res}))
    for fig in figs.values():
        assert_legends_capped(fig)
        assert_distinct_styles(fig)
    for p in run_figures._overview_panels(res):
        ax = _panel(figs["overview"], p["key"])
        grey = [len(c.get_segments()) for c in ax.collections if isinstance(c, LineCollection)]
        assert len(ax.lines) + sum(grey) == len(p["series"]), p["key"]
        if len(p["series"]) > MAX_LEGEND:
            texts = [t.get_text() for t in ax.get_legend().get_texts()]
            assert texts[-1] == f"others ({len(p['series']) - MAX_LEGEND + 1})"
    ax = figs["mfd"].axes[0]
    (grey,) = [c for c in ax.collections if isinstance(c, LineCollection)]
    assert len(ax.lines) + len(grey.get_segments()) == 2 * nR > MAX_LEGEND
    assert_time_runs_along(ax, ax.lines)
    fig11 = figs["fig11_mu_sweep.png"]
    named = [[ln.get_label() for ln in ax.lines] for ax in fig11.axes]
    assert named[0] == named[1]  # the same series named, in the same styles, in every panel
    for name in ("overview", "density", "mfd"):
        assert_legends_outside(figs[name])
        assert_inside_figure(figs[name])
    for fig in figs.values():
        _close(fig)


# ------------------------------------------------------------------------------ calibration


def _mfd_fit_inputs():
    """Synthetic calibration runs on eq. (13) and their fit."""
    n = np.linspace(50.0, 3000.0, 60)
    v = mfd_speed(n, 9.0, 1.2, 1.5, 1500.0) * (1 + 0.02 * np.sin(n))
    runs = [dict(share_etv=0.0, timeseries={"accumulation_veh": n, "production_veh_m_s": n * v})]
    return n, v, runs, fit_mfd(n, v, 1500.0).to_dict()


def _legend_texts(ax):
    return [t.get_text() for t in ax.get_legend().get_texts()]


def _assert_parameters_in_greek(texts, fit):
    (label,) = [t.replace("\n", " ") for t in texts if "eq. (13)" in t]
    assert f"ξ = {fit['xi']:.3f}" in label and f"γ = {fit['gamma']:.3f}" in label
    assert not any("xi" in t or "gamma" in t for t in texts)


def _assert_accumulations_marked(ax, fit):
    """Vertical lines at n_cr and at the production peak n*, named in the legend with their values."""
    texts = _legend_texts(ax)
    for key, name in (("critical_accumulation_veh", "n_cr = "), ("production_peak_accumulation_veh", "n* = ")):
        x = fit[key]
        (line,) = [ln for ln in ax.lines if np.all(np.asarray(ln.get_xdata()) == x) and name in ln.get_label()]
        assert line.get_label().endswith(f"= {x:.0f} veh") and line.get_label() in texts


def test_calibration_mfd_fit_names_its_parameters():
    """mfd_fit.png of `mixflow calibrate`: ξ and γ in Greek, the n_cr line (and the production peak's) named with
    its value."""
    _, _, runs, fit = _mfd_fit_inputs()
    fig = _drawn(cal_plots.fig_mfd(runs, fit))
    speed, production = fig.axes
    _assert_parameters_in_greek(_legend_texts(speed), fit)
    _assert_accumulations_marked(production, fit)
    assert_inside_figure(fig)
    _close(fig)


def test_plant_calibration_mfd_fit_names_its_parameters(monkeypatch, tmp_path):
    """mfd_fit.png of the SUMO-plant calibration (calibration.plots.plant_figures), from synthetic inputs."""
    from mixflow.calibration import plant
    from mixflow.calibration.plots import plant_figures

    n, v, _, fit = _mfd_fit_inputs()
    n, v = np.repeat(n, 5), np.repeat(v, 5)  # five control steps at each point: bins with enough for a peak
    saved = {}
    monkeypatch.setattr(plotting, "save_figure", lambda fig, path: saved.setdefault(path.name, fig))
    base = {"regions": [{"name": "R", "free_flow_speed_m_s": 9.0, "critical_accumulation_veh": 1500.0}],
            "simulation": {"time_step_s": 60}}  # fmt: skip
    acc = {"region_acc": np.ones((5, 1)), "exp_acc": np.ones((5, 1))}
    fits = {"mfd": {"R": fit}}
    fits["mfd_peak"] = plant._peaks(base, fits, {"R": (n, v)})
    plant_figures(tmp_path, base, {"R": (n, v)}, fits, acc, acc, acc, ["R"], ["E"])
    assert set(saved) == {"mfd_fit.png", "model_vs_sumo.png"}
    fig = _drawn(saved["mfd_fit.png"])
    (ax,) = fig.axes
    _assert_parameters_in_greek(_legend_texts(ax), fit)
    pk = fits["mfd_peak"]["R"]  # the scenario's peak and SUMO's, each named with its production
    texts = _legend_texts(ax)
    assert f"scenario's peak, {pk['scenario']['production_veh_m_s']:.0f} veh m/s" in texts
    assert f"SUMO's peak, {pk['measured']['production_veh_m_s']:.0f} veh m/s" in texts
    _assert_accumulations_marked(ax, fit)
    assert_distinct_styles(fig)
    assert_inside_figure(fig)
    for f in saved.values():
        _close(f)
