"""The command line: ``mixflow run | routes | check | scenarios | reproduce | sweep | calibrate ...``
(:mod:`mixflow.cli.app`; ``run`` in :mod:`mixflow.cli.run`, the small commands in :mod:`mixflow.cli.tools`,
``reproduce``, ``sweep`` and ``calibrate`` in modules of their own).

:func:`main` is quiet on Ctrl-C from its first instruction: until the command's own handling is in place
(``mixflow.cli.app.main``, which cleans up and exits 130), an interrupt while the program is still
importing what it needs ends it at once with the same one line and status, instead of a traceback.
"""

from __future__ import annotations

import os
import signal

__all__ = ["main", "entry", "build_parser"]

#: at exit, how long threads left running (a worker pool's machinery) may take before the process ends without them
EXIT_THREADS_S = 15.0


def _interrupted_while_starting(signum, frame) -> None:  # noqa: ARG001
    try:
        os.write(2, b"mixflow: interrupted\n")
    finally:
        os._exit(130)


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); return its exit status."""
    quiet = signal.getsignal(signal.SIGINT) is signal.default_int_handler
    if quiet:  # (a caller with a handler of its own keeps it)
        signal.signal(signal.SIGINT, _interrupted_while_starting)
    from mixflow.cli.app import main as _main

    return _main(argv, starting=_interrupted_while_starting if quiet else None)


def entry() -> None:
    """The ``mixflow`` program (the console script, ``python -m mixflow.cli``): :func:`main`, then end the process.

    ``kill -USR1 PID`` prints every thread's stack to stderr (the process goes on): where a run that seems stuck is.
    A process that ends must end: should a thread outlive the command (a pool's manager thread caught in a race of
    its own), it is given :data:`EXIT_THREADS_S` seconds, then the process ends without it, saying so.
    """
    import sys
    import threading
    import time

    try:
        import faulthandler

        faulthandler.register(signal.SIGUSR1, all_threads=True)
    except (ImportError, AttributeError, ValueError, RuntimeError):  # no SIGUSR1 here, or no stderr to write to
        pass
    status = main()
    # CPython marks the interpreter to end by SIGINT at exit when a KeyboardInterrupt ends any string ``exec``/
    # ``eval`` (numba, dataclasses and others run such strings), even one that main() then caught and answered
    # with status 130; a string exec resets that mark, so the status main() returned is the one seen.
    exec("pass")  # noqa: S102
    deadline = time.monotonic() + EXIT_THREADS_S
    left = [t for t in threading.enumerate() if t is not threading.main_thread() and not t.daemon]
    for t in left:
        t.join(timeout=max(0.0, deadline - time.monotonic()))
    left = [t.name for t in left if t.is_alive()]
    if left:
        print(f"mixflow: warning: ended without waiting for thread {', '.join(left)}, which did not finish",
              file=sys.stderr)  # fmt: skip
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    sys.exit(status)


def __getattr__(name: str):
    if name == "build_parser":
        from mixflow.cli.app import build_parser

        return build_parser
    raise AttributeError(f"module 'mixflow.cli' has no attribute {name!r}")
