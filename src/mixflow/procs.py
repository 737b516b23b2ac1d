"""Child processes that end with their parent: pool workers and the programs they start.

A process killed outright (``kill -9``, the OOM killer) runs no cleanup, so its pool workers would
go on with their queued work, and the programs they started would go on too, unless each child
arranges to end when its parent does.  On Linux the kernel does it: ``prctl(PR_SET_PDEATHSIG, sig)``
makes it send ``sig`` to a process when its parent ends.  Elsewhere (or if ``prctl`` fails) a
watchdog thread polls ``os.getppid()``.

Pool workers (``concurrent.futures`` or ``multiprocessing``, start method ``fork`` or ``spawn``)::

    from concurrent.futures import ProcessPoolExecutor

    import mixflow.procs as procs

    with ProcessPoolExecutor(max_workers=2, initializer=procs.worker_init) as pool:
        ...

A pool that needs an initializer of its own calls ``procs.worker_init()`` from it.  A worker gets
SIGTERM when its parent ends, which by default ends it at once.  To clean up first, install a SIGTERM
handler after ``worker_init``: one that raises ``SystemExit`` while a task runs (so that ``finally``
blocks and context managers run) and calls ``os._exit`` between tasks (where an exception would land in
the pool's own machinery); ``mixflow.calibration.runner`` does this.  Workers ignore SIGINT: Ctrl-C in
a terminal signals the whole foreground process group, and the parent alone should handle it (and
end its workers).  Other helper processes (e.g. a ``multiprocessing`` manager's server) can take the
same initializer: ``SyncManager(ctx=ctx).start(initializer=procs.worker_init)``.

Programs started from a worker (or from any process)::

    subprocess.Popen(cmd, **procs.popen_kwargs())  # SIGKILL to the child when its parent ends

``popen_kwargs`` also starts the child in a session (and process group) of its own, so that Ctrl-C
does not reach it and ``os.killpg(child.pid, ...)`` ends it with whatever it started.

Caveat (Linux): the parent-death signal is sent when the *thread* that created the child ends, not
the process.  Create (and grow) pools, and start children, from the main thread or from a thread that
lives as long as they should.  ``ProcessPoolExecutor`` starts its workers in the thread that calls
``submit``: submit from the main thread, and do not use ``max_tasks_per_child`` (replacement workers
are started by the pool's management thread).  The start method ``forkserver`` is not supported: its
workers are children of the fork server, not of the pool's owner.
"""

from __future__ import annotations

import ctypes
import functools
import multiprocessing
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager

__all__ = [
    "worker_init",
    "child_preexec",
    "popen_kwargs",
    "set_parent_death_signal",
    "pool_context",
    "end_pool",
    "interrupts_deferred",
    "no_interrupts",
    "atomic_imports",
    "terms_as_exception",
    "Terminated",
    "worker_pool",
    "process_age_s",
    "pid_alive",
]

PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
WATCHDOG_POLL_S = 1.0
WATCHDOG_GRACE_S = 5.0  # after the watchdog's SIGTERM, before it ends the process itself


@functools.cache
def _prctl():
    """libc's ``prctl`` (resolved once, before any fork), or None where there is none."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        fn = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong, ctypes.c_ulong]
    fn.restype = ctypes.c_int
    return fn


def set_parent_death_signal(sig: int) -> bool:
    """Have the kernel send ``sig`` to this process when its parent ends (Linux); False where it cannot.

    The setting survives ``exec`` and is not inherited by children.  See the module's caveat on threads.
    """
    fn = _prctl()
    return fn is not None and fn(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0


def _expected_parent(parent_pid: int | None) -> int:
    if parent_pid is not None:
        return parent_pid
    parent = multiprocessing.parent_process()  # the pid recorded when the parent created this process
    return parent.pid if parent is not None else os.getppid()


def worker_init(parent_pid: int | None = None) -> None:
    """Initializer for pool workers: end this process when its parent ends; ignore SIGINT.

    On Linux the kernel sends SIGTERM when the parent ends (``PR_SET_PDEATHSIG``); if the parent has
    already ended before that was set, the worker ends at once (``os._exit(1)``).  Elsewhere, or if
    ``prctl`` fails, a daemon thread checks ``os.getppid()`` about once a second and, once the parent
    is gone, sends the same SIGTERM to this process (so that a SIGTERM handler can clean up) and ends
    it with ``os._exit(1)`` if it is still there :data:`WATCHDOG_GRACE_S` seconds later.

    ``parent_pid`` is the pid of the parent; by default the one ``multiprocessing`` recorded when it
    created this worker (for a process not started by ``multiprocessing``: ``os.getppid()`` now).
    Call it from the worker's main thread (initializers run there).
    """
    expected = _expected_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (discards a Ctrl-C pending since the start)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)  # at once, even in compiled code (a fork inherits a handler)
    _unblock()  # the parent started this process with both held back (interrupts_deferred)
    if os.getppid() != expected and pid_alive(expected):
        raise RuntimeError(
            f"worker_init: this process's parent is {os.getppid()}, not {expected}: the forkserver start method "
            "is not supported (use fork or spawn)"
        )
    if set_parent_death_signal(signal.SIGTERM):
        if os.getppid() != expected:  # the parent ended before prctl: no signal will come
            os._exit(1)
        return
    threading.Thread(target=_watchdog, args=(expected,), name="parent-watchdog", daemon=True).start()


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` may exist: False only where the system says there is none (another user's
    process, or a number no pid can be, is not ours to judge: True)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def _watchdog(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCHDOG_POLL_S)
    os.kill(os.getpid(), signal.SIGTERM)  # what PR_SET_PDEATHSIG would send
    time.sleep(WATCHDOG_GRACE_S)
    os._exit(1)


def child_preexec(parent_pid: int | None = None) -> None:
    """``preexec_fn`` for ``subprocess``: the child gets SIGKILL when the process that started it ends.

    Runs in the child between fork and exec (Linux; elsewhere it does nothing, and the parent must end
    its children itself).  SIGINT is reset to its default (a worker ignores it, and an ignored signal
    stays ignored across exec).  With ``parent_pid`` (the pid of the process calling ``Popen``, as
    :func:`popen_kwargs` passes it) a child whose parent ended before the signal was set ends at once.
    """
    signal.signal(signal.SIGINT, signal.SIG_DFL)
    _unblock()
    if set_parent_death_signal(signal.SIGKILL) and parent_pid is not None and os.getppid() != parent_pid:
        os._exit(1)


def popen_kwargs(new_session: bool = True) -> dict:
    """Keyword arguments for ``subprocess.Popen``/``run``: :func:`child_preexec` and a session of its own.

    Call it in the process (and thread) that starts the child, just before starting it.
    """
    _prctl()  # resolve the function before the fork, not in the child
    return {"preexec_fn": functools.partial(child_preexec, os.getpid()), "start_new_session": new_session}


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where it arrived (:func:`terms_as_exception`): it unwinds as Ctrl-C does, through every
    ``except KeyboardInterrupt`` and ``finally`` on the way, and the command line exits 143 instead of 130."""


def _raise_terminated(signum, frame):  # noqa: ARG001
    raise Terminated


@contextmanager
def terms_as_exception():
    """While the block runs, SIGTERM to this process raises :class:`Terminated` (in the main thread)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


_HELD = (signal.SIGINT, signal.SIGTERM)


def _unblock() -> None:
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, _HELD)


@contextmanager
def interrupts_deferred():
    """Hold SIGINT and SIGTERM (in the main thread) until the block is done, then deliver what arrived.

    What arrived meanwhile goes, when the block ends, to the handler in force outside it (or to the one the block
    installed, which then stays), as if it had arrived then: a Python handler is called (the default one raises
    KeyboardInterrupt; :func:`terms_as_exception`'s raises :class:`Terminated`), an ignored signal is dropped and a
    default one takes its default action (a pool worker's SIGTERM ends it). A pool worker must not get an exception
    instead: the pool would send it back as the task's result and the worker would wait for more work, outliving a
    parent killed outright.

    A process started meanwhile (a pool worker, before its initializer has run) must not be interrupted
    either: a spawned worker is a new interpreter that would print a traceback for a Ctrl-C that reached it
    while it imports. So the block also runs with both signals blocked (``pthread_sigmask``), a mask that a
    child process keeps across ``exec``: the worker starts with them blocked, and :func:`worker_init` ignores
    SIGINT (discarding one pending) before it unblocks them. This process gets what arrived when the block
    ends. (A forked worker also inherits the handler: there a SIGTERM ends the process at once and a SIGINT
    is ignored.)
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    owner = os.getpid()
    got = []

    def hold(signum, frame):  # noqa: ARG001
        if os.getpid() == owner:
            got.append(signum)
        elif signum == signal.SIGTERM:
            os._exit(143)

    old = {s: signal.signal(s, hold) for s in _HELD}
    mask = signal.pthread_sigmask(signal.SIG_BLOCK, _HELD) if hasattr(signal, "pthread_sigmask") else None
    try:
        yield
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # what arrived meanwhile is delivered to hold now
        for s, h in old.items():
            if signal.getsignal(s) is hold:
                signal.signal(s, h)
            else:  # the block installed a handler of its own (a module imported in it): it stays, and gets it
                old[s] = signal.getsignal(s)
    for s in sorted(set(got), key=lambda s: s != signal.SIGTERM):  # SIGTERM first: it ends more
        _deliver(s, old[s])


def _deliver(signum: int, handler) -> None:
    """Deliver ``signum`` as ``handler`` (as :func:`signal.getsignal` gave it, and in force now) would take it."""
    if handler is signal.SIG_IGN:
        return
    if callable(handler):
        handler(signum, sys._getframe(1))
    else:  # SIG_DFL, or a handler not set from Python
        signal.raise_signal(signum)


class _HeldLoader:
    """A module's loader whose work (creating and running the module) runs with interrupts deferred."""

    def __init__(self, loader, guard: _AtomicImports):
        self._loader, self._guard = loader, guard

    def __getattr__(self, name):
        return getattr(self._loader, name)

    def create_module(self, spec):
        with self._guard.holding():
            return self._loader.create_module(spec)

    def exec_module(self, module):
        spec = getattr(module, "__spec__", None)
        if spec is not None and spec.loader is self:  # the module keeps its own loader, not this wrapper
            spec.loader = self._loader
        if getattr(module, "__loader__", None) is self:
            module.__loader__ = self._loader
        with self._guard.holding():
            self._loader.exec_module(module)


class _AtomicImports:
    """A finder first on ``sys.meta_path`` that finds as the others do and wraps the loader of each outermost
    import of the main thread in :class:`_HeldLoader` (the imports it makes run inside, unwrapped)."""

    def __init__(self):
        self._busy = False

    @contextmanager
    def holding(self):
        self._busy = True
        try:
            with interrupts_deferred():
                yield
        finally:
            self._busy = False

    def find_spec(self, name, path=None, target=None):
        if self._busy or threading.current_thread() is not threading.main_thread():
            return None
        self._busy = True
        try:
            for finder in list(sys.meta_path):
                if finder is not self and hasattr(finder, "find_spec"):
                    spec = finder.find_spec(name, path, target)
                    if spec is not None:
                        break
            else:
                return None
        finally:
            self._busy = False
        if spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _HeldLoader(spec.loader, self)
        return spec


@contextmanager
def atomic_imports():
    """Within the block, a module imported in the main thread is imported whole before a Ctrl-C or SIGTERM
    that arrived meanwhile is delivered (:func:`interrupts_deferred`, one block per outermost import).

    An interrupt inside an import is not safe: an extension module's initialisation may turn the
    KeyboardInterrupt into an ImportError (numba's ``_dispatcher`` reports "numba._devicearray failed to
    import"), a traceback instead of one line, and ``try: import x except ImportError`` then drops the
    interrupt altogether. The imports a command makes lazily, deep in its work, are made whole instead.
    """
    guard = _AtomicImports()
    sys.meta_path.insert(0, guard)
    try:
        yield
    finally:
        try:
            sys.meta_path.remove(guard)
        except ValueError:
            pass


@contextmanager
def no_interrupts():
    """Ignore SIGINT and SIGTERM (in the main thread): a second Ctrl-C must not break off ending the workers."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def pool_context():
    """fork on Linux, spawn elsewhere: the start methods mixflow.procs supports (Python 3.14 defaults to forkserver)."""
    return multiprocessing.get_context("fork" if sys.platform.startswith("linux") else "spawn")


END_GRACE_S = 20.0  # for a terminated worker to clean up (kill its SUMO child, remove temp files) before SIGKILL
END_MANAGER_S = 10.0  # for the pool's manager thread to wind down once its workers are gone


def end_pool(pool, grace_s: float = END_GRACE_S) -> None:
    """Terminate the workers (each kills its SUMO child on the way out), cancel the rest; every wait is bounded.

    SIGTERM to each worker; one still alive after ``grace_s`` seconds gets SIGKILL. Only then is the pool shut
    down, without waiting on it (its manager thread is given :data:`END_MANAGER_S` seconds): with its workers
    gone it has nothing left to wait for, and should it hang in its own machinery (CPython's pool has had such
    races, e.g. python/cpython#125451), this process must still end.
    """
    workers = list((getattr(pool, "_processes", None) or {}).values())  # our own workers only
    for p in workers:
        try:
            if p.is_alive():
                os.kill(p.pid, signal.SIGTERM)
        except (ProcessLookupError, ValueError):
            pass
    deadline = time.monotonic() + grace_s
    for p in workers:
        p.join(timeout=max(0.0, deadline - time.monotonic()))
    for p in workers:
        try:
            if p.is_alive():
                p.kill()
                p.join(timeout=5)
        except (ProcessLookupError, ValueError):
            pass
    manager = getattr(pool, "_executor_manager_thread", None)
    pool.shutdown(wait=False, cancel_futures=True)
    if manager is not None:
        manager.join(timeout=END_MANAGER_S)


@contextmanager
def worker_pool(jobs: int, *, mp_context=None, initializer=None, initargs=()):
    """A ``ProcessPoolExecutor`` whose workers end with this process and leave Ctrl-C to it.

    The block gets ``submit(fn, *args)`` -> a future; each submit runs while SIGINT and SIGTERM are held
    back (a submit may start a worker, which is not interrupt-safe), in this thread (see the module's
    caveat). SIGTERM to this process unwinds like Ctrl-C (:class:`Terminated`); on any exit with an exception
    the workers are terminated and waited for, without being interrupted again.
    """
    from concurrent.futures import ProcessPoolExecutor

    with terms_as_exception():
        pool = None
        try:
            with interrupts_deferred():
                pool = ProcessPoolExecutor(
                    max_workers=jobs,
                    mp_context=mp_context or pool_context(),
                    initializer=initializer,
                    initargs=initargs,
                )

            def submit(fn, *args):
                with interrupts_deferred():
                    return pool.submit(fn, *args)

            yield submit
            pool.shutdown(wait=True)
        except BaseException:
            if pool is not None:
                with no_interrupts():
                    end_pool(pool)
            raise


def process_age_s() -> float | None:
    """Seconds since this process started (its interpreter's start, imports included), from the kernel's own
    record (Linux ``/proc``, to 10 ms); None where there is none."""
    try:
        with open("/proc/self/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        with open("/proc/uptime") as f:
            uptime = float(f.read().split()[0])
        return max(0.0, uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK"))  # field 22: starttime, in ticks
    except (OSError, ValueError, IndexError):
        return None
