"""The compiled network (mixflow.model.spec, mixflow.model.tables): one layout, its index spaces and controls as
counted by hand from the paper's network (Fig. 9)."""

from __future__ import annotations

import numpy as np
import pytest

from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_COMPLETE, LEG_END_ONRAMP, compile_spec
from mixflow.model.tables import VIEWS, kernel_tables

from .conftest import PAPER, build, two_regions


@pytest.fixture(scope="module", params=["paper", "two regions"])
def spec(request):
    return compile_spec(PAPER) if request.param == "paper" else build(two_regions())


def test_every_parameter_is_one_copy_the_kernels_tables_hold(spec):
    """The reference's parameters of regions, legs and expressways are views of the kernel's record tables:
    the same memory, read-only, so the two can never disagree."""
    A, T = spec.arrays, kernel_tables(spec)
    for (table, prefix), fields in VIEWS.items():
        for f in fields:
            a = getattr(A, prefix + f)
            assert np.shares_memory(a, getattr(T, table)), prefix + f
            assert not a.flags.writeable and a.dtype == np.float64
            assert np.array_equal(a, getattr(T, table)[f])
    with pytest.raises(ValueError):
        A.r_ncr[0] = 1.0


def test_the_tables_indices_are_the_references_where_the_kernel_reads_them(spec):
    """Unsigned indices in the tables, the reference's signed ones with their -1 sentinels: equal wherever the
    kernel reads them (a leg's exit unless its trip ends there, its next leg after a boundary, ...)."""
    A, T = spec.arrays, kernel_tables(spec)
    end = np.asarray(A.leg_end)
    assert np.array_equal(T.leg["end"], end) and np.array_equal(T.leg["region"], A.leg_region)
    assert np.array_equal(T.leg["exit"][end != LEG_END_COMPLETE], A.leg_exit[end != LEG_END_COMPLETE])
    assert np.array_equal(T.leg["next"][end == LEG_END_BOUNDARY], A.leg_next[end == LEG_END_BOUNDARY])
    on = end == LEG_END_ONRAMP
    assert np.array_equal(T.leg["onramp_cls"][on], A.leg_onramp_cls[on])
    assert np.array_equal(T.cell["onramp"], A.g_onramp) and np.array_equal(T.slot["next"], A.s_next)
    assert np.array_equal(T.exp["end"], np.asarray(A.e_last) + 1)
    assert np.array_equal(T.cell["ls"], A.e_ls[A.g_exp])  # each cell carries its direction's length
    for ramps, e in ((T.onramp, A.o_exp), (T.offramp, A.f_exp)):
        assert np.array_equal(ramps["vf"], A.e_vf2[e]) and np.array_equal(ramps["lr"], A.e_lr[e])


def test_the_papers_network_counted_by_hand():
    """Fig. 9: two regions, one boundary (two directions), two expressway directions with two on- and two
    off-ramps each; 14 OD pairs of which 6 have a choice of two routes (one guidance variable each); the
    control vector [u_b, eta_o, g] = 2 + 4 + 6."""
    spec = compile_spec(PAPER)
    assert spec.region_names == ("SR1", "SR2") and spec.expressway_names == ("E12", "E21")
    assert spec.boundary_labels == ("SR1:SR2", "SR2:SR1")
    assert sorted(spec.onramp_labels) == ["SR1:E12", "SR1:E21", "SR2:E12", "SR2:E21"]
    assert len(spec.offramp_labels) == 4 and len(spec.od_pairs) == 14
    assert sum(len(r) == 2 for r in spec.od_route_index) == 6 and all(len(r) <= 2 for r in spec.od_route_index)
    assert len(spec.routes) == 14 + 6
    assert spec.n_controls == 12 and len(spec.control_labels) == 12
    sl = spec.control_slices()
    assert (sl["perimeter"], sl["metering"], sl["guidance"]) == (slice(0, 2), slice(2, 6), slice(6, 12))
    A = spec.arrays
    assert int(A.e_last[-1]) + 1 == len(A.g_exp) == sum(e.cells for e in spec.scenario.expressways)
    # every route's legs are consecutive, in driving order, and belong to it
    for y in range(len(spec.routes)):
        legs = A.y_legs[y, : A.y_nlegs[y]]
        assert np.array_equal(legs, np.arange(A.y_leg0[y], A.y_leg0[y] + A.y_nlegs[y]))
        assert (A.leg_route[legs] == y).all()
