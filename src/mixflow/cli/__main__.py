"""``python -m mixflow.cli``: the command line (mixflow.cli.main)."""

import sys

from mixflow.cli import main

status = main()
# CPython marks the interpreter to end by SIGINT at exit under ``python -m`` when a KeyboardInterrupt ends any
# string ``exec``/``eval`` (numba, dataclasses and others run such strings), even one that main() then caught
# and answered with status 130; a string exec resets that mark, so the status main() returned is the one seen.
exec("pass")  # noqa: S102
sys.exit(status)
