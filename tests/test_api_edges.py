"""The Python API with wrong arguments: a clear TypeError or ValueError naming the argument, or a finite result;
never memory corruption (the compiled kernel indexes without bounds checks), a silent NaN or a compiler's insides."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixflow import compile_spec, initial_state, run_policy, simulate
from mixflow.model.state import State

from .conftest import PAPER


def _bad(fn, exc, *words):
    with pytest.raises(exc) as info:
        fn()
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)
    assert "nopython" not in msg and "During:" not in msg
    return msg


# --------------------------------------------------------------------------- states of another network


def test_a_state_of_another_scenario_is_refused_before_the_kernel(paper_spec, corridor_spec, small_spec):
    """Each way round (a larger network's state into a smaller one's spec, and back): a SIGSEGV or a double free
    before; now a ValueError naming the array and both shapes."""
    for spec, other in ((corridor_spec, paper_spec), (paper_spec, corridor_spec), (small_spec, paper_spec)):
        st0 = initial_state(other)
        msg = _bad(lambda s=spec, x=st0: simulate(s, x, n_steps=3), ValueError, "state.", "does not fit this spec")
        assert "another scenario" in msg
        _bad(lambda s=spec, x=st0: run_policy(s, "ngnc", state=x, progress=False), ValueError, "does not fit")
        for engine in ("numba", "numpy"):
            _bad(lambda s=spec, x=st0, e=engine: simulate(s, x, n_steps=2, engine=e), ValueError, "does not fit")


def test_a_state_of_the_wrong_dtype_or_batch_is_refused(small_spec):
    st0 = initial_state(small_spec)
    ints = State(*(a.astype(np.int64) if i == 0 else a for i, a in enumerate(st0.arrays())))
    _bad(lambda: simulate(small_spec, ints, n_steps=2), TypeError, "state.n", "float64")
    ragged = State(st0.n, st0.K, st0.Kon, st0.Koff, np.repeat(st0.queue, 2, axis=0), st0.cum)
    _bad(lambda: simulate(small_spec, ragged, n_steps=2), ValueError, "state.queue", "rows")
    _bad(lambda: simulate(small_spec, {"n": st0.n}, n_steps=2), TypeError, "state", "expected a State")


@pytest.mark.parametrize("field", ["n", "K", "queue"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -5.0])
def test_a_state_with_nan_or_negative_vehicles_is_refused(small_spec, field, value):
    st0 = initial_state(small_spec)
    getattr(st0, field).flat[0] = value
    words = ["negative"] if value < 0 else ["NaN or inf"]
    _bad(lambda: simulate(small_spec, st0, n_steps=2), ValueError, f"state.{field}", *words)


# --------------------------------------------------------------------------- demand, controls, mu, compliance


def test_demand_is_checked(small_spec):
    st0 = initial_state(small_spec)
    n_od = len(small_spec.od_pairs)
    good = small_spec.demand[:5]
    _bad(lambda: simulate(small_spec, st0, demand=good[:, :1] if n_od > 1 else good[:, :0]), ValueError, "demand")
    _bad(lambda: simulate(small_spec, st0, demand=good[0]), ValueError, "demand", "dimensions")  # 1-d
    nan = good.copy()
    nan[2, 0] = np.nan
    _bad(lambda: simulate(small_spec, st0, demand=nan), ValueError, "demand", "finite")
    _bad(lambda: simulate(small_spec, st0, demand=-good - 1), ValueError, "demand", "at least 0")
    _bad(lambda: simulate(small_spec, st0, demand=good, n_steps=4), ValueError, "n_steps", "5 rows")
    ok = simulate(small_spec, st0, demand=good.tolist())  # a list of lists is an array
    assert np.isfinite(ok.tts_veh_s).all()


def test_controls_are_checked(small_spec):
    st0 = initial_state(small_spec)
    nc = small_spec.n_controls
    _bad(lambda: simulate(small_spec, st0, controls=np.ones((1, 1, 1, nc)), n_steps=2), ValueError, "controls", "4")
    _bad(lambda: simulate(small_spec, st0, controls=np.float64(0.5), n_steps=2), ValueError, "controls", "0 (shape")
    _bad(lambda: simulate(small_spec, st0, controls=np.ones((1, 0, nc)), n_steps=2), ValueError, "no control step")
    _bad(lambda: simulate(small_spec, st0, controls=np.ones(nc) * (1 + 1j), n_steps=2), TypeError, "complex")
    _bad(lambda: simulate(small_spec, st0, controls=np.full(nc, np.nan), n_steps=2), ValueError, "finite")
    _bad(lambda: simulate(small_spec, st0, controls=np.full(nc, 1.5), n_steps=2), ValueError, "at most 1")
    _bad(lambda: simulate(small_spec, st0, controls=np.ones(nc + 1), n_steps=2), ValueError, "control variables")


def test_mu_and_compliance_are_checked(small_spec):
    st0 = initial_state(small_spec)
    n_od = len(small_spec.od_pairs)
    for mu in (np.nan, -1.0, np.inf):
        _bad(lambda m=mu: simulate(small_spec, st0, n_steps=2, mu_per_s=m), ValueError, "mu_per_s")
    for eps in (2.0, -0.1, np.nan):
        _bad(lambda e=eps: simulate(small_spec, st0, n_steps=2, compliance=e), ValueError, "compliance")
        _bad(lambda e=eps: run_policy(small_spec, "ngnc", compliance=e, progress=False), ValueError, "compliance")
    _bad(lambda: simulate(small_spec, st0, n_steps=2, compliance=np.full(n_od + 1, 0.5)), ValueError, "per OD pair")
    _bad(lambda: run_policy(small_spec, "ngnc", mu_per_min=np.nan, progress=False), ValueError, "mu_per_min")


def test_steps_are_integers_within_the_horizon(small_spec):
    st0 = initial_state(small_spec)
    n = small_spec.n_steps
    _bad(lambda: simulate(small_spec, st0, n_steps=-5), ValueError, "n_steps", "at least 0")
    _bad(lambda: simulate(small_spec, st0, start_step=10**6), ValueError, "start_step", f"at most {n}")
    _bad(lambda: simulate(small_spec, st0, start_step=1e6), TypeError, "start_step", "integer")
    _bad(lambda: simulate(small_spec, st0, start_step=2, n_steps=n), ValueError, "n_steps", f"at most {n - 2}")
    _bad(lambda: simulate(small_spec, st0, n_steps=2.5), TypeError, "n_steps")
    empty = simulate(small_spec, st0, n_steps=0)  # no steps: nothing happens, and that is a finite result
    assert empty.tts_veh_s.tolist() == [0.0]
    assert simulate(small_spec, st0, n_steps=np.int64(3)).records.shape[1] == 3


def test_batch_sizes_are_integers_that_fit_in_memory(small_spec):
    _bad(lambda: initial_state(small_spec, 2.5), TypeError, "P", "integer")
    _bad(lambda: initial_state(small_spec, 0), ValueError, "P", "at least 1")
    _bad(lambda: initial_state(small_spec, True), TypeError, "P")
    _bad(lambda: initial_state(small_spec, 10**15), ValueError, "P", "memory limit")
    assert initial_state(small_spec, np.int32(3)).batch == 3


# --------------------------------------------------------------------------- the spec itself


def test_compile_spec_takes_a_scenario_a_path_or_a_dict(paper_spec):
    from mixflow.scenario import ScenarioError, load_scenario, scenario_to_dict

    for arg in (str(PAPER), PAPER, scenario_to_dict(load_scenario(PAPER))):
        spec = compile_spec(arg)
        assert spec.n_steps == paper_spec.n_steps and spec.od_pairs == paper_spec.od_pairs
    for wrong in (None, 3, ["x"]):
        _bad(lambda w=wrong: compile_spec(w), TypeError, "compile_spec", "expected a Scenario")
    _bad(lambda: compile_spec({"simulation": {}}), ScenarioError, "simulation")
    _bad(lambda: compile_spec("no/such/file.toml"), ScenarioError, "no such file")


def test_functions_taking_a_spec_name_it_when_given_something_else(small_spec):
    for wrong in (None, "scenarios/paper.toml", {}):
        _bad(lambda w=wrong: run_policy(w, "ngnc", progress=False), TypeError, "spec", "NetworkSpec")
        _bad(lambda w=wrong: simulate(w, initial_state(small_spec)), TypeError, "spec", "NetworkSpec")
        _bad(lambda w=wrong: initial_state(w), TypeError, "spec", "NetworkSpec")


# --------------------------------------------------------------------------- anything at all


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    ctrl_shape=st.lists(st.integers(0, 4), min_size=0, max_size=4),
    ctrl_value=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, 0.5, 1.0])),
    dem_shape=st.one_of(st.none(), st.lists(st.integers(0, 6), min_size=1, max_size=3)),
    dem_value=st.one_of(st.floats(-10, 10), st.just(np.nan)),
)
def test_any_controls_and_demand_give_a_clear_error_or_a_finite_result(
    small_spec, ctrl_shape, ctrl_value, dem_shape, dem_value
):
    st0 = initial_state(small_spec)
    ctrl = np.full(ctrl_shape, ctrl_value)
    demand = None if dem_shape is None else np.full(dem_shape, dem_value)
    try:
        ro = simulate(small_spec, st0, controls=ctrl, demand=demand, n_steps=None if demand is not None else 4)
    except (TypeError, ValueError) as exc:
        msg = str(exc)
        assert msg.split(":")[0] in ("controls", "demand", "n_steps", "compliance") or "controls of shape" in msg, msg
        return
    assert np.isfinite(ro.tts_veh_s).all() and (ro.tts_veh_s >= 0).all()
    assert all(math.isfinite(x) for x in ro.max_error)


def test_even_the_unchecked_core_refuses_arrays_of_the_wrong_shape(paper_spec, corridor_spec):
    """mixflow.model.simulate.rollout skips simulate's value checks (for the MPC's objective), not its shapes."""
    from mixflow.model.simulate import rollout

    st0 = initial_state(paper_spec)
    ctrl = np.ones((1, 1, corridor_spec.n_controls))
    eps = np.zeros(len(corridor_spec.od_pairs))
    with pytest.raises(ValueError, match="does not fit this spec"):
        rollout(corridor_spec, st0, ctrl, np.array(corridor_spec.demand[:3]), 0.01, eps)
    good = initial_state(corridor_spec)
    with pytest.raises(ValueError, match="controls"):
        rollout(corridor_spec, good, np.ones((1, 1, corridor_spec.n_controls + 1)), corridor_spec.demand[:3], 0.01, eps)
    with pytest.raises(ValueError, match="OD pairs"):
        rollout(corridor_spec, good, ctrl, np.zeros((3, len(eps) + 1)), 0.01, eps)
    ro = rollout(corridor_spec, good, ctrl, np.array(corridor_spec.demand[:3]), 0.01, eps)
    assert np.isfinite(ro.tts_veh_s).all()
