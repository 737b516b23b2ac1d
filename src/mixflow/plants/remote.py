"""An object that lives in a child process of its own, called through a pipe.

libsumo runs SUMO inside the Python process that imports it and allows one simulation per
process, so a microsimulation plant keeps its simulation in a child process: the parent holds a
:class:`Remote`, the child builds the object from a picklable factory and answers calls::

    with Remote(SumoSession, config, timeout_s=600) as sim:
        sim.call("advance", 6)

* The child is started with ``spawn`` (a fresh interpreter: nothing of the parent's threads or
  compiled state is inherited) and ends with its parent (:func:`mixflow.procs.worker_init`:
  ``PR_SET_PDEATHSIG`` or a watchdog), ignoring Ctrl-C, which the parent handles.
* A call that does not answer within its timeout kills the child by PID (SIGKILL) and raises
  :class:`TimeoutError`; leaving the ``with`` block (normally, on an exception or Ctrl-C) closes
  it, killing it if it does not end within a few seconds.
* An exception raised in the child comes back as :class:`RemoteError` with the child's type,
  message and traceback; the child goes on serving. A child that dies (a crash inside SUMO)
  raises :class:`RemoteError` naming its exit code.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import traceback
from typing import Any

import mixflow.procs as procs

__all__ = ["Remote", "RemoteError"]

_CLOSE = "__close__"
_READY = "__ready__"


class RemoteError(RuntimeError):
    """The child raised, or ended without answering."""

    def __init__(self, message: str, *, kind: str = "", remote_traceback: str = ""):
        super().__init__(message)
        self.kind = kind
        self.remote_traceback = remote_traceback


def _serve(conn, parent_pid: int, factory, args, kwargs) -> None:  # runs in the child
    procs.worker_init(parent_pid)
    try:
        obj = factory(*args, **kwargs)
    except BaseException as exc:  # noqa: BLE001 - every failure goes back to the parent
        conn.send((False, (type(exc).__name__, str(exc), traceback.format_exc())))
        return
    conn.send((True, _READY))
    while True:
        try:
            method, a, kw = conn.recv()
        except (EOFError, OSError):  # the parent closed its end
            break
        if method == _CLOSE:
            close = getattr(obj, "close", None)
            try:
                if close is not None:
                    close()
            finally:
                conn.send((True, None))
            break
        try:
            value = getattr(obj, method)(*a, **kw)
        except Exception as exc:  # noqa: BLE001
            conn.send((False, (type(exc).__name__, str(exc), traceback.format_exc())))
        else:
            conn.send((True, value))


class Remote:
    """``factory(*args, **kwargs)`` built and served in a child process (see the module docstring).

    ``timeout_s`` bounds every call (``None``: no bound), ``start_timeout_s`` the start.
    """

    def __init__(self, factory, *args, timeout_s: float | None = 600.0, start_timeout_s: float = 120.0, **kwargs):
        self.timeout_s = timeout_s
        self._closed = False
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve, args=(child, os.getpid(), factory, args, kwargs), name="mixflow-remote", daemon=True
        )
        with procs.interrupts_deferred():
            self._proc.start()
        child.close()
        try:
            self._receive(start_timeout_s, "start")
        except BaseException:
            self.kill()
            raise

    @property
    def pid(self) -> int:
        return int(self._proc.pid)

    def alive(self) -> bool:
        return self._proc.is_alive()

    def _receive(self, timeout_s: float | None, what: str) -> Any:
        try:
            ready = self._conn.poll(timeout_s)
        except (EOFError, OSError):
            ready = True
        if not ready:
            self.kill()
            raise TimeoutError(f"the child process did not answer {what} within {timeout_s:g} s; it was killed")
        try:
            ok, value = self._conn.recv()
        except (EOFError, OSError):
            self._proc.join(timeout=5)
            code = self._proc.exitcode
            self._closed = True
            raise RemoteError(f"the child process ended during {what} (exit code {code})") from None
        if not ok:
            kind, message, tb = value
            raise RemoteError(f"{kind}: {message}", kind=kind, remote_traceback=tb)
        return value

    def call(self, method: str, *args, timeout_s: float | None = ..., **kwargs) -> Any:
        """Call ``method`` of the child's object and return its value."""
        if self._closed:
            raise RemoteError("the child process is closed")
        try:
            self._conn.send((method, args, kwargs))
        except (BrokenPipeError, OSError):
            self._closed = True
            raise RemoteError(f"the child process has ended (exit code {self._proc.exitcode})") from None
        return self._receive(self.timeout_s if timeout_s is ... else timeout_s, method)

    def kill(self) -> None:
        """End the child at once (SIGKILL) and wait for it."""
        self._closed = True
        if self._proc.pid is not None and self._proc.is_alive():
            try:
                os.kill(self._proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        self._proc.join(timeout=10)
        self._conn.close()

    def close(self, timeout_s: float = 10.0) -> None:
        """Ask the child to close its object and end; kill it if it does not within ``timeout_s``."""
        if self._closed:
            self.kill()
            return
        self._closed = True
        try:
            with procs.no_interrupts():
                self._conn.send((_CLOSE, (), {}))
                if self._conn.poll(timeout_s):
                    self._conn.recv()
                self._proc.join(timeout=timeout_s)
        except (EOFError, OSError):
            pass
        finally:
            self.kill()

    def __enter__(self) -> Remote:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
