"""Atomic writes: every result file is written to a temporary name, then renamed."""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "write_text", "write_json"]


@contextmanager
def atomic_path(path):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; results are ordinary files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text(path, text: str) -> None:
    with atomic_path(path) as tmp:
        Path(tmp).write_text(text, encoding="utf-8")


def write_json(path, obj) -> None:
    """Write ``obj`` as JSON; NaN or inf is refused (:class:`mixflow.errors.NonFiniteError`, naming the first
    such value's key, and nothing is written): results are always valid JSON."""
    try:
        text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=False)
    except ValueError:
        where = _first_non_finite(obj)
        if where is None:
            raise
        from mixflow.errors import NonFiniteError

        key, value = where
        raise NonFiniteError(f"{Path(path).name}: {key} is {value}, not a finite number (nothing written)") from None
    write_text(path, text + "\n")


def _first_non_finite(obj, key: str = "") -> tuple[str, float] | None:
    """(dotted key, value) of the first NaN or inf in a JSON-like ``obj``, or None."""
    import math

    if isinstance(obj, float):
        return None if math.isfinite(obj) else (key or "(the value)", obj)
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list | tuple) else ()
    for k, v in items:
        found = _first_non_finite(v, f"{key}.{k}" if key and isinstance(k, str) else f"{key}[{k}]" if key else str(k))
        if found is not None:
            return found
    return None
