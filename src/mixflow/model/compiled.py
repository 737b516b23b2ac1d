"""The compiled model on this machine: which kernels a run needs, loading or compiling them, and their clock.

numba compiles :mod:`mixflow.model.kernel` for this machine's CPU on first use and keeps the machine code
in its cache (beside the source, or in the user's cache folder where that is read-only; ``NUMBA_CACHE_DIR``
moves it): the first run on a new install waits for the compiler, every later run loads the code in a
second or two. A run uses one kernel per (serial or parallel, lane count) pair, a :class:`Kernel`: the
model plant advances one particle (serial, 1 lane), the MPC a swarm (:func:`kernel_for`).

* :func:`ensure` loads the kernels a run needs and compiles those this machine does not have yet, saying
  so on stderr first ("compiling the model for this machine, once: ..."), side by side, one per core (the
  first in this process, the others in child processes): a CGC run's two kernels take the time of the
  slower one, not of both, and Ctrl-C ends the compilation at once.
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

__all__ = ["Kernel", "kernel_for", "needed", "ensure", "CompileClock", "describe", "COMPILE_S"]

MPC_POLICIES = ("cgc", "ncgc")  # the policies that predict with the model (mixflow.control.mpc)


#: seconds to compile each kernel on an idle 2-core machine (``python benchmarks/bench_cold_start.py``,
#: medians), for the estimate said before compiling; other kernels are estimated from the nearest
COMPILE_S = {Kernel(False, 1): 21.0, Kernel(False, 5): 24.0, Kernel(True, 10): 46.0}


def needed(policy: str, particles: int, plant: str = "model") -> set[Kernel]:
    """The kernels a run of ``policy`` on ``plant`` uses: the model plant's single particle, and for the MPC
    its swarm of ``particles`` (what :attr:`ModelPlant.kernels` and :attr:`MPCPolicy.kernels` say)."""
    out = {Kernel(False, 1)} if plant == "model" else set()
    if policy in MPC_POLICIES:
        out.add(kernel_for(particles))
    return out


def describe(kernels) -> str:
    """ "the serial kernel (1 lane) and the parallel kernel (10 lanes)"."""
    parts = [
        f"the {'parallel' if k.parallel else 'serial'} kernel ({k.lanes} lane{'s' * (k.lanes > 1)})" for k in kernels
    ]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def _estimate(kernels) -> float:
    def one(k: Kernel) -> float:
        if k in COMPILE_S:
            return COMPILE_S[k]
        same = [v for kk, v in COMPILE_S.items() if kk.parallel == k.parallel] or list(COMPILE_S.values())
        return max(same)

    return max((one(k) for k in kernels), default=0.0)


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


def _load(spec, k: Kernel) -> bool | None:
    """Load kernel ``k`` into its dispatcher from numba's cache: True if it is there (or already loaded), False
    if it must be compiled, None where this numba's internals are not the ones this was written for."""
    if k in _LOADED:
        return True
    try:
        from numba.core.compiler_lock import global_compiler_lock

        from mixflow import procs

        disp = _dispatcher(k)
        sig = tuple(disp.typeof_pyval(a) for a in _arguments(spec, k))
        # loading runs LLVM's callbacks, where a KeyboardInterrupt would be printed and lost: Ctrl-C waits for
        # the second or so it takes (procs.interrupts_deferred), then interrupts
        with procs.interrupts_deferred(), global_compiler_lock:
            if sig not in disp.overloads:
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
    """In a child process: compile kernel ``k`` into numba's cache."""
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
    jobs = max(1, min(len(missing), jobs or os.cpu_count() or 1))
    if announce:
        how = f" on {jobs} processes" if jobs > 1 else ""
        eta = max(sum(_estimate([k]) for k in missing[i::jobs]) for i in range(jobs))
        _say(
            f"compiling the model for this machine, once: {describe(missing)}{how}, {_about(eta)} "
            "(later runs load it in a second or two)"
        )
    for i in range(0, len(missing), jobs):
        here, *there = missing[i : i + jobs]
        with _children(there):
            _compile_in_thread(spec, here)
    for k in missing:  # compiled by a child into the cache: load it (or compile it here if its types differ)
        if not _load(spec, k):
            with _announced():
                _compile(spec, k)
    return time.perf_counter() - t0


def _compile_in_thread(spec, k: Kernel) -> None:
    """Compile kernel ``k`` in this process, in a thread of its own, and wait for it.

    The thread keeps the waiting (main) thread interruptible: numba compiles through callbacks from LLVM, where a
    KeyboardInterrupt would be printed and lost; signals reach only the main thread, which on Ctrl-C leaves the
    thread (a daemon: it ends with the process) and unwinds."""
    failed: list[BaseException] = []

    def work():
        try:
            with _announced():
                _compile(spec, k)
        except BaseException as exc:  # noqa: BLE001 - raised again in the waiting thread
            failed.append(exc)

    t = threading.Thread(target=work, name=f"mixflow-compile-{k.lanes}", daemon=True)
    t.start()
    while t.is_alive():
        t.join(0.2)
    if failed:
        raise failed[0]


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


@contextmanager
def _children(kernels):
    """Compile ``kernels`` side by side, each in a child process, while the block runs; wait for them at its end.

    A child is a fresh interpreter (``python -c``, importing this very package), in a session of its own so that
    Ctrl-C reaches only this process, which then ends the children (and the kernel ends them if this process is
    killed: :func:`mixflow.procs.popen_kwargs`). A child that fails leaves its kernel to be compiled here."""
    import subprocess
    from pathlib import Path

    from mixflow import procs

    root = str(Path(__file__).resolve().parents[2])  # the folder holding this mixflow package
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [root, os.environ.get("PYTHONPATH")]))}
    children = []
    try:
        for k in kernels:
            code = f"from mixflow.model.compiled import _compile_in_child; _compile_in_child({tuple(k)!r})"
            children.append(
                subprocess.Popen(
                    [sys.executable, "-c", code],
                    env=env,
                    stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    **procs.popen_kwargs(),
                )
            )
        yield
        for c in children:
            c.wait()
    finally:
        for c in children:
            if c.poll() is None:
                c.kill()
                c.wait()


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
                    _say(f"compiling the model for this machine, once: {describe([k])}, {_about(_estimate([k]))}")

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
    """The :class:`Kernel` a numba compile event is for, or None for any other function."""
    data = ev.data if isinstance(ev.data, dict) else {}
    disp = data.get("dispatcher")
    name = getattr(getattr(disp, "py_func", None), "__name__", "")
    if name not in ("_rollout_serial", "_rollout_parallel"):
        return None
    args = data.get("args") or ()
    lanes = getattr(args[1], "count", 1) if len(args) > 1 else 1
    return Kernel(name == "_rollout_parallel", int(lanes))
