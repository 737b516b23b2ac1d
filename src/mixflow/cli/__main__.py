"""``python -m mixflow.cli``: the command line (mixflow.cli.main), as the ``mixflow`` program runs it."""

from mixflow.cli import entry

entry()
