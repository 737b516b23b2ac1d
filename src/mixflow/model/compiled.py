"""The compiled model on this machine: which kernels a run needs, loading or compiling them, and their clock.

numba compiles :mod:`mixflow.model.kernel` for this machine's CPU on first use and keeps the machine code
in its cache (beside the source, or in the user's cache folder where that is read-only; ``NUMBA_CACHE_DIR``
moves it): the first run on a new install waits for the compiler, every later run loads the code in a
second or two. A run uses one kernel per (serial or parallel, lane count) pair, a :class:`Kernel`: the
model plant advances one particle (serial, 1 lane), the MPC a swarm (:func:`kernel_for`). A kernel is two
compiled pieces: the block of its lane count (the step loop: nearly all of the compiling, shared by the
serial and the parallel kernel of that count) and the rollout around it (a second or two).

* :func:`ensure` loads the kernels a run needs and compiles those this machine does not have yet, saying
  so on stderr first ("compiling the model for this machine, once: ..."), side by side, one per core (the
  first in this process, the others in child processes; each lane count's block first, its other kernel
  once the block is in the cache): a CGC run's two kernels take the time of the slower one, not of both,
  and Ctrl-C ends the compilation at once.
* :class:`CompileClock` counts the seconds spent compiling the kernels while it is open, and says so as
  each begins: a run keeps compilation apart from simulation even where a kernel was not foreseen.

Nothing compiled is shipped: the kernels are built for the CPU they run on.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from contextlib import contextmanager

from mixflow.model.simulate import Kernel, kernel_for

__all__ = ["Kernel", "kernel_for", "needed", "ensure", "CompileClock", "describe", "BLOCK_S", "ROLLOUT_S"]

MPC_POLICIES = ("cgc", "ncgc")  # the policies that predict with the model (mixflow.control.mpc)


#: seconds to compile each lane count's block (its step loop), and each rollout around it, on the 2-core machine
#: (``python benchmarks/bench_cold_start.py --kernels``, medians of 3), for the estimate said before compiling
BLOCK_S = {1: 24.0, 5: 21.0, 10: 22.5}
ROLLOUT_S = {False: 0.5, True: 1.5}


def _block_s(lanes: int) -> float:
    """:data:`BLOCK_S` of ``lanes``, or the largest for a lane count not measured."""
    return BLOCK_S.get(lanes, max(BLOCK_S.values()))


def needed(policy: str, particles: int, plant: str = "model") -> set[Kernel]:
    """The kernels a run of ``policy`` on ``plant`` uses: the model plant's single particle, and for the MPC
    its swarm of ``particles`` (what :attr:`ModelPlant.kernels` and :attr:`MPCPolicy.kernels` say)."""
    out = {Kernel(False, 1)} if plant == "model" else set()
    if policy in MPC_POLICIES:
        out.add(kernel_for(particles))
    return out


def describe(kernels) -> str:
    """ "the serial kernel (1 lane) and the parallel kernel (10 lanes)"; a block alone (``parallel`` None, in
    :class:`CompileClock`'s announcements) is "the model's block (10 lanes)"."""

    def one(k: Kernel) -> str:
        what = "model's block" if k.parallel is None else f"{'parallel' if k.parallel else 'serial'} kernel"
        return f"the {what} ({k.lanes} lane{'s' * (k.lanes > 1)})"

    parts = [one(k) for k in kernels]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def _estimate(kernels, block: bool = True) -> float:
    """The seconds to compile ``kernels`` one after the other, each lane count's block once (unless ``block``
    is False: compiled already)."""
    kernels = list(kernels)
    lanes = {k.lanes for k in kernels} if block else set()
    return sum(_block_s(w) for w in lanes) + sum(ROLLOUT_S[bool(k.parallel)] for k in kernels if k.parallel is not None)


def _about(seconds: float) -> str:
    return f"about {seconds:.0f} s" if seconds < 90 else f"about {seconds / 60:.0f} min"


def _say(text: str) -> None:
    try:
        print(f"mixflow: {text}", file=sys.stderr, flush=True)
    except (OSError, ValueError):  # a closed stderr: say nothing
        pass


# ---------------------------------------------------------------- the numba side
def _dispatcher(k: Kernel):
    from mixflow.model import kernel

    return kernel._rollout_parallel if k.parallel else kernel._rollout_serial


def _arguments(spec, k: Kernel) -> tuple:
    """The arguments of a one-step call of kernel ``k`` on ``spec`` (what its compiled signature is typed from)."""
    import numpy as np

    from mixflow.model.simulate import kernel_arguments_for
    from mixflow.model.state import initial_state

    return kernel_arguments_for(
        spec, initial_state(spec, P=k.lanes), np.ones((k.lanes, 1, spec.n_controls)), spec.demand[:1], k.lanes
    )


_LOADED: set[Kernel] = set()  # in this process (a kernel's signature does not depend on the network)


def _signatures(spec, k: Kernel) -> list:
    """[(dispatcher, argument types)] of kernel ``k``: its lane count's block (the step loop and the copies in and
    out of it) and its rollout (whose first argument is the block's address)."""
    from numba import types

    from mixflow.model import kernel

    args = _arguments(spec, k)
    disp = _dispatcher(k)
    return [(kernel._block, kernel.block_types(args)), (disp, (types.int64, *(disp.typeof_pyval(a) for a in args)))]


def _load(spec, k: Kernel) -> bool | None:
    """Load kernel ``k`` into its dispatchers from numba's cache: True if it is there (or already loaded), False
    if it must be compiled, None where this numba's internals are not the ones this was written for."""
    if k in _LOADED:
        return True
    try:
        from numba.core.compiler_lock import global_compiler_lock

        from mixflow import procs

        # loading runs LLVM's callbacks, where a KeyboardInterrupt would be printed and lost: Ctrl-C waits for
        # the second or so it takes (procs.interrupts_deferred), then interrupts
        with procs.interrupts_deferred(), global_compiler_lock:
            for disp, sig in _signatures(spec, k):
                if sig in disp.overloads:
                    continue
                cres = disp._cache.load_overload(sig, disp.targetctx)  # as Dispatcher.compile does, compiling nothing
                if cres is None:
                    return False
                if not cres.objectmode:
                    disp.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
                disp.add_overload(cres)
        _LOADED.add(k)
        return True
    except (AttributeError, TypeError, ImportError):  # another numba: the kernels compile on first use instead
        return None


def _compile(spec, k: Kernel) -> None:
    """Compile kernel ``k`` (and save it in numba's cache) by running it for one step."""
    import numpy as np

    from mixflow.model.simulate import simulate
    from mixflow.model.state import initial_state

    simulate(
        spec,
        initial_state(spec, P=k.lanes),
        controls=np.ones(spec.n_controls),
        n_steps=1,
        record=False,
        parallel=k.parallel,
        lanes=k.lanes,
    )


def _any_spec():
    """The packaged paper scenario, compiled: a kernel's signature does not depend on the network."""
    import warnings

    import mixflow.scenarios
    from mixflow.model.spec import compile_spec

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compile_spec(mixflow.scenarios.paper())


def _compile_in_child(k: tuple) -> None:
    """In a child process: compile kernel ``k`` (a tuple of :class:`Kernel`'s fields) into numba's cache."""
    _compile(_any_spec(), Kernel(*k))


def ensure(spec, kernels, *, jobs: int | None = None, announce: bool = True) -> float:
    """Load ``kernels`` (:class:`Kernel`) for ``spec`` (None: any, the kernels' types do not depend on the
    network), compiling those numba's cache lacks; return the seconds it took. They compile ``jobs`` at a time
    (default: the cores), one in this process and the others in child processes that end with this one. Says
    what it compiles, and about how long that takes, on stderr first (unless ``announce`` is False)."""
    t0 = time.perf_counter()
    kernels = sorted(set(kernels))
    if not kernels:
        return 0.0
    if spec is None:
        spec = _any_spec()
    missing = [k for k in kernels if _load(spec, k) is False]
    if not missing:
        return time.perf_counter() - t0
    order = _order(missing)
    jobs = max(1, min(len(missing), jobs or os.cpu_count() or 1))
    if announce:
        how = f" on {jobs} processes" if jobs > 1 else ""
        _say(
            f"compiling the model for this machine, once: {describe(missing)}{how}, {_about(_eta(order, jobs))} "
            "(later runs load it in a second or two)"
        )
    _compile_side_by_side(spec, order, jobs)
    for k in missing:  # compiled by a child into the cache: load it (or compile it here if its types differ)
        if not _load(spec, k):
            with _announced():
                _compile(spec, k)
    return time.perf_counter() - t0


def _order(missing) -> list[tuple[Kernel, int | None]]:
    """(kernel, the lane count whose block it waits for, or None) in the order they start: first one kernel
    of each lane count, the longest first, which compiles that count's block (most of the work); then the
    others, each once its count's block is in the cache, where it loads it from."""
    first, then = [], []
    for w in sorted({k.lanes for k in missing}, key=lambda w: -_block_s(w)):
        ks = sorted(k for k in missing if k.lanes == w)
        first.append((ks[0], None))
        then += [(k, w) for k in ks[1:]]
    return first + then


def _eta(order, jobs: int) -> float:
    """The estimated seconds :func:`_compile_side_by_side` takes for ``order``."""
    free, done = [0.0] * jobs, {}
    for k, after in order:
        i = min(range(jobs), key=free.__getitem__)
        free[i] = max(free[i], done.get(after, 0.0)) + _estimate([k], block=after is None)
        if after is None:
            done[k.lanes] = free[i]
    return max(free)


def _compile_side_by_side(spec, order, jobs: int) -> None:
    """Compile the kernels of ``order`` (:func:`_order`) ``jobs`` at a time: one in this process, in a thread
    (:func:`_start_here`), the others in child processes (:func:`_start_child`), each as soon as there is a
    free place and the block it waits for is done. Ctrl-C stops them all at once."""
    pending, running, blocks_done = list(order), {}, set()
    try:
        while pending or running:
            for item in list(pending):
                k, after = item
                if len(running) >= jobs:
                    break
                if after is None or after in blocks_done:
                    here = not any(j.here for j in running.values())
                    running[k] = _start_here(spec, k) if here else _start_child(k)
                    pending.remove(item)
            finished = [k for k, job in running.items() if job.poll() is not None]
            for k in finished:
                running.pop(k).check()
                blocks_done.add(k.lanes)  # done, or failed (then the next of its lane count compiles it)
            if running and not finished:
                time.sleep(0.05)
    finally:
        for job in running.values():
            job.kill()


class _Job:
    """A kernel compiling in this process's thread (``here``) or in a child process: ``poll()`` is None while it
    runs; ``check()`` raises what the thread raised; ``kill()`` ends a child (a thread, a daemon, ends with the
    process)."""

    def __init__(self, here: bool, thread=None, child=None):
        self.here, self.thread, self.child, self.failed = here, thread, child, []

    def poll(self):
        if self.child is not None:
            return self.child.poll()
        return None if self.thread.is_alive() else 0

    def check(self) -> None:
        if self.failed:
            raise self.failed[0]

    def kill(self) -> None:
        if self.child is not None and self.child.poll() is None:
            self.child.kill()
            self.child.wait()


def _start_here(spec, k: Kernel) -> _Job:
    """Compile kernel ``k`` in this process, in a thread of its own.

    The thread keeps the waiting (main) thread interruptible: numba compiles through callbacks from LLVM, where a
    KeyboardInterrupt would be printed and lost; signals reach only the main thread, which on Ctrl-C leaves the
    thread (a daemon: it ends with the process) and unwinds."""
    job = _Job(True)

    def work():
        try:
            with _announced():
                _compile(spec, k)
        except BaseException as exc:  # noqa: BLE001 - raised again in the waiting thread
            job.failed.append(exc)

    job.thread = threading.Thread(target=work, name=f"mixflow-compile-{k.lanes}", daemon=True)
    job.thread.start()
    return job


def _start_child(k: Kernel) -> _Job:
    """Compile kernel ``k`` in a child process: a fresh interpreter (``python -c``, importing this very package),
    in a session of its own so that Ctrl-C reaches only this process, which then ends the child (and the kernel
    ends it if this process is killed: :func:`mixflow.procs.popen_kwargs`). A child that fails leaves its kernel
    to be compiled here."""
    import subprocess
    from pathlib import Path

    from mixflow import procs

    root = str(Path(__file__).resolve().parents[2])  # the folder holding this mixflow package
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    code = f"from mixflow.model.compiled import _compile_in_child; _compile_in_child({tuple(k)!r})"
    child = subprocess.Popen(
        [sys.executable, "-c", code],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        **procs.popen_kwargs(),
    )
    return _Job(False, child=child)


_QUIET = threading.local()


@contextmanager
def _announced():
    """What compiles in this block was announced already: the clocks open around it say nothing of it."""
    before = getattr(_QUIET, "on", False)
    _QUIET.on = True
    try:
        yield
    finally:
        _QUIET.on = before


class CompileClock:
    """While open, count the seconds numba spends compiling the kernels (``seconds``) and, with ``announce``,
    say on stderr as each begins that it is compiling, about how long it takes, and that it happens once.

    Loading a kernel from numba's cache is not compiling: it is not counted (nor said)."""

    def __init__(self, announce: bool = True):
        self.announce = announce
        self.seconds = 0.0
        self._start: dict[int, float] = {}
        self._listener = None

    def __enter__(self) -> CompileClock:
        from numba.core import event

        clock = self

        class _Listener(event.Listener):
            def on_start(self, ev):
                k = _kernel_of(ev)
                if k is None or threading.get_ident() in clock._start:
                    return
                clock._start[threading.get_ident()] = time.perf_counter()
                if clock.announce and not getattr(_QUIET, "on", False):
                    eta = _about(_estimate([k], block=k.parallel is None))  # a rollout's block is compiled first
                    _say(f"compiling the model for this machine, once: {describe([k])}, {eta}")

            def on_end(self, ev):
                if _kernel_of(ev) is None:
                    return
                t = clock._start.pop(threading.get_ident(), None)
                if t is not None:
                    clock.seconds += time.perf_counter() - t

        self._listener = _Listener()
        event.register("numba:compile", self._listener)
        return self

    def __exit__(self, *exc) -> None:
        from numba.core import event

        event.unregister("numba:compile", self._listener)


def _kernel_of(ev) -> Kernel | None:
    """The :class:`Kernel` a numba compile event is for (``parallel`` None: a lane count's block), or None for
    any other function."""
    data = ev.data if isinstance(ev.data, dict) else {}
    disp = data.get("dispatcher")
    name = getattr(getattr(disp, "py_func", None), "__name__", "")
    if name not in _PIECES:
        return None
    args = data.get("args") or ()
    at = 1 if name == "_block" else 2  # (T, lanes, ...) and (the block's address, T, lanes, ...)
    lanes = getattr(args[at], "count", 1) if len(args) > at else 1
    return Kernel(_PIECES[name], int(lanes))


_PIECES = {"_block": None, "_rollout_serial": False, "_rollout_parallel": True}
