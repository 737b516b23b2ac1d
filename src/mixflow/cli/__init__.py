"""The command line: ``mixflow run | routes | check | scenarios | reproduce | sweep | calibrate ...``
(:mod:`mixflow.cli.main`).

:func:`main` is quiet on Ctrl-C from its first instruction: until the command's own handling is in place
(``mixflow.cli.main.main``, which cleans up and exits 130), an interrupt while the program is still
importing what it needs ends it at once with the same one line and status, instead of a traceback.
"""

from __future__ import annotations

import os
import signal

__all__ = ["main", "build_parser"]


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
    from mixflow.cli.main import main as _main

    return _main(argv, starting=_interrupted_while_starting if quiet else None)


def __getattr__(name: str):
    if name == "build_parser":
        from mixflow.cli.main import build_parser

        return build_parser
    raise AttributeError(f"module 'mixflow.cli' has no attribute {name!r}")
