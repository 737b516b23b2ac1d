"""mixflow.model.compiled: which kernels compile where and when, by hand (the compiling itself is faked here;
the kernels' results are tests/test_lanes.py's, a cold start's clock tests/test_cli.py's)."""

from __future__ import annotations

import pytest

from mixflow.model import compiled
from mixflow.model.compiled import BLOCK_S, ROLLOUT_S, Kernel


def test_each_lane_counts_block_starts_first_the_longest_first():
    assert BLOCK_S[1] > BLOCK_S[10] > BLOCK_S[5]  # (the premise of the order below)
    missing = [Kernel(True, 10), Kernel(False, 1), Kernel(False, 10), Kernel(True, 5)]
    assert compiled._order(missing) == [
        (Kernel(False, 1), None),  # a lane count's first kernel compiles its block: the longest block first
        (Kernel(False, 10), None),
        (Kernel(True, 5), None),  # the only kernel of 5 lanes: its block with it
        (Kernel(True, 10), 10),  # waits for the block of 10 lanes, then loads it
    ]


def test_the_estimate_follows_the_schedule_by_hand():
    order = [(Kernel(False, 1), None), (Kernel(False, 10), None), (Kernel(True, 10), 10)]
    a = BLOCK_S[1] + ROLLOUT_S[False]  # this process: the serial kernel of 1 lane, its block included
    b = BLOCK_S[10] + ROLLOUT_S[False]  # a child: the 10-lane block and its serial rollout
    assert b < a  # so the child is free first, and its block is the one the parallel rollout waits for
    c = b + ROLLOUT_S[True]  # the parallel rollout: in the child, once the 10-lane block is in the cache
    assert compiled._eta(order, 2) == pytest.approx(max(a, c))
    assert compiled._eta(order, 1) == pytest.approx(a + b + ROLLOUT_S[True])


class _Fake:
    """A job that runs for ``polls`` polls, recording when it started and finished."""

    def __init__(self, log, k, here, polls=3):
        self.log, self.k, self.here, self.left = log, k, here, polls
        log.append(("start", k, here))

    def poll(self):
        self.left -= 1
        if self.left > 0:
            return None
        self.log.append(("end", self.k))
        return 0

    def check(self):
        pass

    def kill(self):
        self.log.append(("killed", self.k))


def test_a_rollout_starts_only_once_its_block_is_done_and_never_more_than_jobs_at_once(monkeypatch):
    log: list = []
    monkeypatch.setattr(compiled, "_start_here", lambda spec, k: _Fake(log, k, True))
    monkeypatch.setattr(compiled, "_start_child", lambda k: _Fake(log, k, False))
    monkeypatch.setattr(compiled.time, "sleep", lambda s: None)
    order = compiled._order([Kernel(False, 1), Kernel(True, 1), Kernel(False, 10), Kernel(True, 10)])
    compiled._compile_side_by_side(None, order, 2)
    starts = [e for e in log if e[0] == "start"]
    assert [k for _, k, _ in starts[:2]] == [k for k, _ in order[:2]]  # both blocks first, side by side
    assert sum(here for *_, here in starts[:2]) == 1  # one here, one in a child
    running, most = set(), 0
    for e in log:
        if e[0] == "start":
            k = e[1]
            if k.parallel:  # its lane count's first kernel (the block) has ended by now
                assert ("end", Kernel(False, k.lanes)) in log[: log.index(e)]
            running.add(k)
            most = max(most, len(running))
        elif e[0] == "end":
            running.discard(e[1])
    assert most == 2 and {e[1] for e in log if e[0] == "end"} == {k for k, _ in order}
    assert not [e for e in log if e[0] == "killed"]


def test_ctrl_c_while_compiling_ends_every_child(monkeypatch):
    log: list = []

    class Interrupting(_Fake):
        def poll(self):
            raise KeyboardInterrupt

    monkeypatch.setattr(compiled, "_start_here", lambda spec, k: _Fake(log, k, True, polls=10**6))
    monkeypatch.setattr(compiled, "_start_child", lambda k: Interrupting(log, k, False))
    monkeypatch.setattr(compiled.time, "sleep", lambda s: None)
    with pytest.raises(KeyboardInterrupt):
        compiled._compile_side_by_side(None, compiled._order([Kernel(False, 1), Kernel(False, 10)]), 2)
    assert {e[1] for e in log if e[0] == "killed"} == {Kernel(False, 1), Kernel(False, 10)}


def test_a_compile_event_names_its_piece():
    from numba import types

    from mixflow.model import kernel

    class Ev:
        def __init__(self, disp, args):
            self.data = {"dispatcher": disp, "args": args}

    lanes = types.UniTuple(types.int64, 5)
    assert compiled._kernel_of(Ev(kernel._block, (types.float64, lanes))) == Kernel(None, 5)
    assert compiled._kernel_of(Ev(kernel._rollout_parallel, (types.int64, types.float64, lanes))) == Kernel(True, 5)
    assert compiled._kernel_of(Ev(kernel._rollout_serial, (types.int64, types.float64, lanes))) == Kernel(False, 5)
    assert compiled._kernel_of(Ev(kernel._steps, ())) is None  # compiled inside the block's own compile
    assert compiled.describe([Kernel(None, 5), Kernel(True, 10)]) == (
        "the model's block (5 lanes) and the parallel kernel (10 lanes)"
    )


def test_the_blocks_address_is_looked_up_by_every_property_its_type_depends_on(paper_spec):
    """Two rollouts whose arguments differ in numba type never share a compiled block (its address is looked up
    without typing the arguments, so the key must tell them apart); equal types share one key."""
    import numpy as np
    from numba import typeof

    from mixflow.model import kernel
    from mixflow.model.simulate import kernel_arguments_for
    from mixflow.model.state import initial_state

    spec = paper_spec
    base = kernel_arguments_for(spec, initial_state(spec, 2), np.ones((2, 1, spec.n_controls)), spec.demand[:3], 5)
    i_ctrl, i_dem = 9, 11  # (rollout_serial's order)
    ro_dem = np.array(base[i_dem])
    ro_dem.flags.writeable = False
    variants = {
        "a copy": base[:i_dem] + (base[i_dem].copy(),) + base[i_dem + 1 :],  # same types
        "read-only demand": base[:i_dem] + (ro_dem,) + base[i_dem + 1 :],
        "Fortran-ordered controls": base[:i_ctrl] + (np.asfortranarray(base[i_ctrl]),) + base[i_ctrl + 1 :],
        "10 lanes": base[:1] + ((0,) * 10,) + base[2:],
    }
    for name, args in variants.items():
        same_type = kernel.block_types(args) == kernel.block_types(base)
        assert (kernel._key(args) == kernel._key(base)) == same_type, name
    assert typeof(ro_dem) != typeof(base[i_dem])  # (the premise: these do differ in type)
