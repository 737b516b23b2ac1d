"""Errors every part of mixflow reports the same way: one line, exit status 2 on the command line."""

from __future__ import annotations

__all__ = ["UsageError", "ScenarioError", "ScenarioWarning"]


class UsageError(Exception):
    """A bad command-line or option value: reported in one line, exit status 2."""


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
