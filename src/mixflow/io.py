"""Atomic writes: every result file is written to a temporary name, then renamed."""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "write_text", "write_json", "sealed", "seal_holds", "file_sha256"]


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
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename in (None, tmp):
            raise OSError(exc.errno, exc.strerror, str(path)) from None  # the file meant, not its temp name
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


# --------------------------------------------------------------------------- checksums of finished runs

SEAL = "checksum"  # the key of a record's own checksum (sha256 of the record without it, and of its files)


def file_sha256(path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _digest(record: dict) -> str:
    import hashlib

    body = {k: v for k, v in record.items() if k != SEAL}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False).encode()).hexdigest()


def sealed(record: dict, files=()) -> dict:
    """``record`` with its checksum: the sha256 of the ``files`` it comes with (``record["files_sha256"]``) and of
    the record itself. A resumed job trusts a finished run only while :func:`seal_holds`: an edited number, or
    files replaced (all zeros of the right shape), make it a run to do again."""
    out = dict(record)
    if files:
        out["files_sha256"] = {Path(f).name: file_sha256(f) for f in files}
    out[SEAL] = _digest(out)
    return out


def seal_holds(record: dict, folder=None) -> bool:
    """Whether ``record`` is as :func:`sealed` wrote it, and its files (in ``folder``) are too."""
    try:
        if record.get(SEAL) != _digest(record):
            return False
        for name, digest in (record.get("files_sha256") or {}).items():
            if folder is None or file_sha256(Path(folder) / name) != digest:
                return False
    except (OSError, ValueError, TypeError):
        return False
    return True
