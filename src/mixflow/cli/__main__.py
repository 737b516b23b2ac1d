"""``python -m mixflow.cli``: the command line (mixflow.cli.app), as the ``mixflow`` program runs it."""

from mixflow.cli import entry

entry()
