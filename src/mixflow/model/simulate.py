"""Batched simulation: P copies of the model, each with its own control sequence."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from mixflow.model.compact import CompactState, compact_model, compact_state
from mixflow.model.records import record_layout, record_offsets
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State

__all__ = ["Rollout", "simulate", "rollout", "ENGINES", "LANES", "lanes_for", "Kernel", "kernel_for"]

ENGINES = ("numba", "numpy")


@dataclass(frozen=True, eq=False)
class Rollout:
    """What :func:`simulate` returns.

    state        the state after the last step (batch P); None for a compact rollout
    tts_veh_s    [P] total time spent over the window, eq. (35), origin queues included
    max_error    [P] largest |entered - exited - inside - queued| seen after any step (veh)
    records      [P, n_steps, n_cols] per-step record, or None (see records.record_layout)
    """

    state: State | None
    tts_veh_s: np.ndarray
    max_error: np.ndarray
    records: np.ndarray | None


def _as_controls(spec: NetworkSpec, controls, P: int, n_steps: int, spc: int) -> np.ndarray:
    from mixflow.model.checks import real_array

    nc = max(-(-n_steps // spc), 1)
    c = real_array(controls, "controls", ndim=(1, 2, 3), lo=0.0, hi=1.0)
    if c.ndim >= 2 and c.shape[-2] == 0:
        raise ValueError(f"controls: of shape {c.shape}: no control step (at least one row is needed; the last holds)")
    if c.ndim == 1:
        c = np.broadcast_to(c, (P, nc, c.shape[0]))
    elif c.ndim == 2:
        c = np.broadcast_to(c, (P,) + c.shape)
    if c.shape[0] != P or c.shape[2] != spec.n_controls:
        raise ValueError(f"controls of shape {c.shape} do not fit P={P} and {spec.n_controls} control variables")
    if not np.all((c >= 0) & (c <= 1)):
        raise ValueError("controls must lie in [0, 1]")
    return np.array(c, dtype=np.float64, order="C")  # writable: one compiled signature for every caller


#: the lane counts simulate compiles the kernel for: W particles advance side by side (mixflow.model.kernel)
LANES = (1, 5, 10)
#: a block's time relative to one lane's, per lane count (bench_lanes, one thread: 5 lanes take 0.51-0.53x
#: one lane's time per particle on the paper's network and a 3x3 grid, 10 lanes 0.45-0.47x)
_BLOCK_COST = {1: 1.0, 5: 2.6, 10: 4.6}


class Kernel(NamedTuple):
    """One compiled variant of the kernel: ``parallel`` (blocks spread over threads) and ``lanes`` (W)."""

    parallel: bool
    lanes: int


def kernel_for(P: int, parallel: bool | None = None, lanes: int | None = None, threads: int | None = None) -> Kernel:
    """The kernel :func:`mixflow.model.simulate.simulate` runs for P particles (``parallel`` None: from 8
    particles on where there are several cores; ``lanes`` None: :func:`~mixflow.model.simulate.lanes_for`)."""
    if parallel is None:
        parallel = P >= 8 and (os.cpu_count() or 1) > 1
    if threads is None:
        import numba

        threads = numba.get_num_threads()
    return Kernel(bool(parallel), lanes_for(P, threads if parallel else 1, lanes))


def lanes_for(P: int, threads: int, lanes: int | None = None) -> int:
    """The kernel's lane count for P particles on ``threads`` threads, unless ``lanes`` is given.

    The count whose busiest thread finishes first: ``rollout_parallel`` deals the ceil(P / W) blocks out to
    the threads in equal runs, so the busiest takes ceil(ceil(P / W) / threads) of them, each costing
    :data:`_BLOCK_COST` [W]. Padding counts: a block that the particles do not fill costs a full one. So one
    lane below 3 particles (or while there are threads for each), 5 lanes for a few particles, and 10 for a
    swarm: 20 particles on two threads are one block of 10 each, where blocks of 4 made five, three on one
    thread and two on the other (that thread's 12 lanes at 0.55x of one lane's time each took 1.4x as long
    as 10 at 0.47x; a 3x3 grid's CGC decisions take 0.73x the time).
    """
    if lanes is not None:
        if lanes not in LANES:
            raise ValueError(f"lanes must be one of {LANES}, not {lanes!r}")
        return lanes
    threads = max(int(threads), 1)

    def busiest(W: int) -> float:  # the time of the busiest thread, in one lane's
        blocks = -(-P // W)
        return -(-blocks // threads) * _BLOCK_COST[W]

    return min(LANES, key=lambda W: (busiest(W), -W))


def _arguments(tables, st, ctrl, spc, demand, mu, eps, record, rec, tts, err, offsets, lanes) -> tuple:
    """The compiled kernel's arguments, in its order (mixflow.model.kernel.rollout_serial)."""
    return (tables, (0,) * lanes, offsets, st.n, st.K, st.Kon, st.Koff, st.queue, st.cum, ctrl, spc, demand, mu, eps,
            bool(record), rec, tts, err)  # fmt: skip


def kernel_arguments_for(spec: NetworkSpec, state: State, ctrl: np.ndarray, demand: np.ndarray, lanes: int) -> tuple:
    """The arguments of a call of the kernel with ``lanes`` lanes, as :func:`simulate` makes them (their types
    are the compiled signature's: mixflow.model.compiled)."""
    from mixflow.model.tables import kernel_arguments

    P, n = state.batch, demand.shape[0]
    ctrl = np.array(ctrl, dtype=np.float64, order="C")
    demand = np.array(demand, dtype=np.float64, order="C")
    eps = np.zeros(len(spec.od_pairs))
    offsets = record_offsets(spec)
    rec = np.zeros((P, n, offsets.width))
    return _arguments(kernel_arguments(spec), state.copy(), ctrl, spec.steps_per_control, demand, spec.mu_per_s,
                      eps, False, rec, np.zeros(P), np.zeros(P), offsets, lanes)  # fmt: skip


def simulate(
    spec: NetworkSpec,
    state: State | CompactState,
    *,
    controls=None,
    demand: np.ndarray | None = None,
    start_step: int = 0,
    n_steps: int | None = None,
    mu_per_s: float | None = None,
    compliance: float | None = None,
    record: bool = True,
    engine: str = "numba",
    parallel: bool | None = None,
    compact: bool = False,
    lanes: int | None = None,
) -> Rollout:
    """Advance every row of ``state`` over ``n_steps`` steps of T_s.

    ``controls`` is a :class:`mixflow.controls.Controls` (a named, constant control with
    the OD pairs it guides; None is :func:`~mixflow.controls.no_control`: everything open,
    nobody guided), or a raw array ``[P, n_control_steps, n_controls]`` (or 2-D / 1-D,
    broadcast over the batch), piecewise constant over T_c, the last row holding past its
    end. ``compliance`` is a scalar or one value per OD pair (0 leaves an OD to the logit
    alone); it defaults to the scenario's epsilon on the guided OD pairs of a ``Controls``
    and on *every* OD pair of a raw array. ``demand`` defaults to the scenario's, from
    ``start_step``; ``mu_per_s`` to the scenario's. The input state is not modified.

    ``compact=True`` runs the same dynamics with the vehicles kept by remaining path instead of by
    route (:mod:`mixflow.model.compact`: fewer classes, the same TTS up to the order of sums), from
    ``state`` or from a :class:`~mixflow.model.compact.CompactState` (made once with ``compact_state``,
    which a ``CompactState`` passed as ``state`` implies); it needs ``record=False`` and the numba
    engine, and returns no state (``Rollout.state`` is None).

    ``lanes`` is how many particles the compiled kernel advances side by side (:data:`LANES`; default
    :func:`lanes_for`); every lane does its particle's own arithmetic, so results do not depend on it.
    """
    from mixflow.model import checks
    from mixflow.model.controls import Controls, no_control

    checks.spec_arg(spec)
    checks.state_arg(spec, state)  # the kernel indexes without bounds checks: a state of another network must not pass
    n_od = len(spec.od_pairs)
    if compliance is not None:
        compliance = checks.compliance_arg(spec, compliance)
    if controls is None:
        controls = no_control(spec)
    if isinstance(controls, Controls):
        eps_c = spec.compliance if compliance is None else compliance
        compliance = np.where(controls.guided, np.broadcast_to(np.asarray(eps_c, float), controls.guided.shape), 0.0)
        controls = controls.values
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, not {engine!r}")
    compact = compact or isinstance(state, CompactState)
    if compact and engine != "numba":
        raise ValueError("a compact rollout runs on the numba engine only")
    P = state.batch
    if demand is None:
        start_step = checks.integer_arg(start_step, "start_step", lo=0, hi=spec.n_steps)
        if n_steps is not None:
            n_steps = checks.integer_arg(n_steps, "n_steps", lo=0, hi=spec.n_steps - start_step)
        end = spec.n_steps if n_steps is None else start_step + n_steps
        # a writable C copy (small): numba compiles a separate kernel for read-only arrays
        demand = np.array(spec.demand[start_step:end], dtype=np.float64, order="C")
    else:
        demand = checks.demand_arg(spec, demand)  # (a writable C copy too)
        if n_steps is not None and checks.integer_arg(n_steps, "n_steps", lo=0) != demand.shape[0]:
            raise ValueError(f"n_steps: {n_steps}, but demand has {demand.shape[0]} rows (give one or the other)")
    n_steps = demand.shape[0]
    spc = spec.steps_per_control
    ctrl = _as_controls(spec, controls, P, n_steps, spc)
    mu = spec.mu_per_s if mu_per_s is None else checks.mu_arg(mu_per_s)
    eps = spec.compliance if compliance is None else np.asarray(compliance, float)
    eps = np.array(np.broadcast_to(eps, (n_od,)), dtype=np.float64, order="C")
    return rollout(spec, state, ctrl, demand, mu, eps, record=record, engine=engine, compact=compact,
                   parallel=parallel, lanes=lanes, start_step=start_step)  # fmt: skip


def rollout(
    spec: NetworkSpec,
    state: State | CompactState,
    ctrl: np.ndarray,
    demand: np.ndarray,
    mu: float,
    eps: np.ndarray,
    *,
    record: bool = False,
    engine: str = "numba",
    compact: bool = False,
    parallel: bool | None = None,
    lanes: int | None = None,
    start_step: int = 0,
) -> Rollout:
    """:func:`simulate`'s core, without its checks: the arguments as simulate makes them (``ctrl`` [P,
    n_control_steps, n_controls] C-contiguous float64 in [0, 1], ``demand`` [n_steps, n_od] writable C float64,
    ``eps`` [n_od]) and a state known to fit ``spec``. For a caller that checked its arguments once and then
    calls this many times (the MPC's objective: one swarm a call); anything else goes through simulate. Only the
    shapes and dtypes are checked here (in constant time: no array out of bounds can reach the kernel), not the
    values.
    """
    from mixflow.model.checks import kernel_shapes

    kernel_shapes(spec, state, ctrl, demand, eps)  # constant time: nothing of the wrong shape reaches the kernel
    P, n_steps, spc = state.batch, demand.shape[0], spec.steps_per_control
    compact = compact or isinstance(state, CompactState)
    if engine == "numpy":
        from mixflow.model import reference

        st, rec = reference.rollout(spec, state.copy(), ctrl, demand, mu, eps, steps_per_control=spc)
        g, _, _ = record_layout(spec)
        tts = rec[:, :, g["tts"]].sum(axis=(1, 2))
        err = np.abs(rec[:, :, g["cons_err"]]).max(axis=(1, 2)) if n_steps else np.zeros(P)
        _finite(spec, tts, err, rec if record else None, start_step)
        return Rollout(st, tts, err, rec if record else None)

    from mixflow.model import kernel
    from mixflow.model.tables import kernel_arguments

    if compact:
        if record:
            raise ValueError("a compact rollout keeps no per-route state to record: pass record=False")
        st = state.copy() if isinstance(state, CompactState) else compact_state(spec, state)
        tables = compact_model(spec).arguments
    else:
        st = state.copy()
        tables = kernel_arguments(spec)
    rec = np.zeros((P, n_steps if record else 1, record_offsets(spec).width))
    tts = np.zeros(P)
    err = np.zeros(P)
    k = kernel_for(P, parallel, lanes)
    fn = kernel.rollout_parallel if k.parallel else kernel.rollout_serial
    fn(*_arguments(tables, st, ctrl, spc, demand, mu, eps, record, rec, tts, err, record_offsets(spec), k.lanes))
    _finite(spec, tts, err, rec if record else None, start_step)
    return Rollout(None if compact else st, tts, err, rec if record else None)


def _finite(spec: NetworkSpec, tts: np.ndarray, err: np.ndarray, records, start_step: int) -> None:
    """NaN or inf is never a result: a rollout that turned non-finite raises :class:`mixflow.errors.NonFiniteError`
    (naming the first column and time where there are records; with checked inputs it should not happen)."""
    if np.isfinite(tts).all() and np.isfinite(err).all():
        return
    from mixflow.errors import NonFiniteError

    bad = int(np.flatnonzero(~(np.isfinite(tts) & np.isfinite(err)))[0])
    if records is not None:
        from mixflow.model.records import check_finite

        check_finite(spec, records[bad], start_step=start_step)
    raise NonFiniteError(f"simulate: row {bad} turned non-finite (TTS {tts[bad]}, conservation error {err[bad]})")
