"""Errors every part of mixflow reports the same way: one line, exit status 2 on the command line."""

from __future__ import annotations

__all__ = ["UsageError"]


class UsageError(Exception):
    """A bad command-line or option value: reported in one line, exit status 2."""
