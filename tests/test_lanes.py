"""The kernel advances particles in blocks of W lanes (mixflow.model.kernel): every lane must do exactly its own
particle's arithmetic, so that a run's results are bit for bit the same whatever W, with particles whose branches
part ways inside one block (an empty network beside a loaded one, a NaN beside finite states), and with a last
block that the particles do not fill (its spare lanes repeat the last particle and must leave no trace)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mixflow import initial_state, simulate
from mixflow.model.simulate import LANES, lanes_for
from mixflow.model.state import State

from .test_compact import _spec, _warm_state


def _mixed_batch(spec, P, rng):
    """P particles, every other one the empty network at the start and the rest warmed by different controls."""
    warm = _warm_state(spec, P, rng, steps=150)
    empty = initial_state(spec, P)
    even = np.arange(P) % 2 == 0

    def pick(e, a):
        return np.where(even.reshape((P,) + (1,) * (a.ndim - 1)), e, a)

    return State(*(pick(e, a) for e, a in zip(empty.arrays(), warm.arrays(), strict=True)))


def _equal(a, b):
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def _run(spec, s, ctrl, lanes, parallel, record, compact=False):
    r = simulate(
        spec, s, controls=ctrl, n_steps=60, start_step=150, record=record, parallel=parallel, lanes=lanes,
        compact=compact,
    )  # fmt: skip
    state = () if r.state is None else r.state.arrays()
    return (*state, r.tts_veh_s, r.max_error) + ((r.records,) if record else ())


@pytest.mark.parametrize("name", ["paper", "grid4"])
@pytest.mark.parametrize("P", [1, 2, 5, 13])
def test_every_lane_count_gives_the_same_run(name, P, rng):
    spec = _spec(name)
    s = _mixed_batch(spec, P, rng)
    ctrl = rng.uniform(0, 1, (P, 60 // spec.steps_per_control, spec.n_controls))
    one = _run(spec, s, ctrl, 1, False, True)
    assert np.all(np.isfinite(one[-3])) and np.all(one[-3] > 0) and np.max(one[-2]) < 1e-6
    for lanes in LANES:
        for parallel in (False, True):
            _equal(one, _run(spec, s, ctrl, lanes, parallel, True))
    compact_one = _run(spec, s, ctrl, 1, False, False, compact=True)
    for lanes in LANES:
        _equal(compact_one, _run(spec, s, ctrl, lanes, True, False, compact=True))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), P=st.integers(1, 9), nan_row=st.integers(-1, 8))
def test_lanes_do_not_leak_into_each_other(seed, P, nan_row):
    """A NaN in one particle stays in that particle: the others' runs are those they have alone. (The kernel's
    own behaviour: the API refuses a NaN state and raises on a non-finite result, so both are passed by here.)"""
    import mixflow.model.simulate as sim
    from mixflow.model import checks

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(checks, "state_arg", lambda spec, state, name="state": state)
        mp.setattr(sim, "_finite", lambda *a: None)
        _lanes_do_not_leak(seed, P, nan_row)


def _lanes_do_not_leak(seed, P, nan_row):
    spec = _spec("paper")
    rng = np.random.default_rng(seed)
    s = _mixed_batch(spec, P, rng)
    if 0 <= nan_row < P:
        s.n[nan_row, int(rng.integers(s.n.shape[1]))] = np.nan
    ctrl = rng.uniform(0, 1, (P, 60 // spec.steps_per_control, spec.n_controls))
    batch = _run(spec, s, ctrl, 10, False, True)  # one block: every particle in it
    for i in range(P):
        alone = _run(spec, s.row(i), ctrl[i : i + 1], 1, False, True)
        for x, y in zip(batch, alone, strict=True):
            np.testing.assert_array_equal(x[i], y[0])
        if i == nan_row:
            assert np.isnan(batch[-1][i]).any()
        else:
            assert np.all(np.isfinite(batch[-1][i]))


def test_lane_count_rule_and_refusal(paper_spec):
    # the busiest thread's blocks times a block's cost (1, 2.6, 4.6 for 1, 5, 10 lanes), by hand:
    # P = 3 on one thread: 3 lanes' worth one by one, or one block of 5 (2.6); P = 13: 13, 3 x 2.6 or 2 x 4.6
    assert [lanes_for(P, 1) for P in (1, 2, 3, 5, 6, 13, 20, 40)] == [1, 1, 5, 5, 10, 5, 10, 10]
    # two threads: 4 particles are two each one by one (2 < 2.6); 8 are a block of 5 each (2.6 < 4.6);
    # 20 a block of 10 each; sixteen threads: 20 particles are at most two each one by one
    assert [lanes_for(P, 2) for P in (2, 4, 8, 20, 40)] == [1, 1, 5, 10, 10]
    assert [lanes_for(20, 16), lanes_for(100, 16)] == [1, 10]
    assert lanes_for(40, 1, lanes=1) == 1
    with pytest.raises(ValueError, match="lanes must be one of"):
        simulate(paper_spec, initial_state(paper_spec), n_steps=2, lanes=4)
