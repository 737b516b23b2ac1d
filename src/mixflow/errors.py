"""Errors every part of mixflow reports the same way: one line, exit status 2 on the command line."""

from __future__ import annotations

from pathlib import Path

__all__ = ["UsageError", "ScenarioError", "ScenarioWarning", "NonFiniteError", "install_hint"]


def install_hint(extra: str) -> str:
    """The command that installs mixflow's optional extra ``extra``, as this mixflow was installed: from a
    checkout (an editable install, or its ``src`` on the path) ``pip install -e 'CHECKOUT[extra]'``, from a
    package ``pip install 'mixflow[extra]'``."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file() and (root / "src" / "mixflow" / "errors.py").is_file():
        return f"pip install -e '{root}[{extra}]'"
    return f"pip install 'mixflow[{extra}]'"


class UsageError(Exception):
    """A bad command-line or option value: reported in one line, exit status 2."""


class NonFiniteError(ArithmeticError, ValueError):
    """The model (or a result computed from it) came out NaN or inf; the message says where first."""


class ScenarioError(ValueError):
    """Problems with a scenario: ``str(err)`` has one line ``file: field: problem`` per problem.

    ``problems`` lists ``(field, problem)`` pairs; ``field`` and ``problem`` are the first.
    """

    def __init__(self, source: str, field: str | None = None, problem: str | None = None, *, problems=None):
        self.source = source
        self.problems = list(problems) if problems else [(field, problem)]
        self.field, self.problem = self.problems[0]
        super().__init__("\n".join(self.lines()))

    def lines(self) -> list[str]:
        return [f"{self.source}: {f}: {p}" for f, p in self.problems]


class ScenarioWarning(UserWarning):
    """Something in a scenario that is allowed but probably not meant (``str`` is ``file: field: problem``)."""
