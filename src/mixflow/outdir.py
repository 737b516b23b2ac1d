"""Output folders that hold one whole run or none, and one writer at a time.

* :func:`locked` -- an exclusive lock for an output folder (a lock file beside it, held with
  ``flock``, so it is released even when the process is killed): a second writer is refused
  with a one-line message naming the process that holds it.
* :class:`RunFolder` -- for ``mixflow run``: the run is written into a hidden staging folder
  beside ``--out`` and renamed into place only when complete, replacing an earlier run whole
  (and saying so). A folder that is neither empty nor a mixflow output is never replaced.
  Everything that can fail -- a read-only parent, an ``--out`` that is a file -- fails before
  any simulation starts.
* :func:`prepare_resumable` -- for ``reproduce`` and ``calibrate``, which fill ``--out`` over
  many runs and resume: checks the folder is writable before any work and removes what killed
  processes left behind (hidden ``.tmp`` files of interrupted atomic writes).

Every folder written this way ends with ``manifest.json`` (the files it holds and the command
that wrote them), written last.
"""

from __future__ import annotations

import json
import os
import secrets
import shlex
import shutil
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from mixflow._version import __version__
from mixflow.io import write_json

__all__ = [
    "OutputError",
    "locked",
    "RunFolder",
    "prepare_resumable",
    "write_manifest",
    "folder_files",
    "write_folder_manifest",
    "command_line",
    "MANIFEST",
]

MANIFEST = "manifest.json"
STAGING = ".staging-"
OLD = ".old-"


class OutputError(Exception):
    """A problem with an output folder: one line, exit status 2."""


def _lock_path(out: Path) -> Path:
    return out.parent / f".{out.name}.lock"


@contextmanager
def locked(out: Path):
    """Hold the exclusive lock of output folder ``out`` for the duration of the block."""
    out = Path(out)
    parent = out.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputError(f"{out}: --out: cannot create {parent} ({exc.strerror})") from None
    path = _lock_path(out)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as exc:
        raise OutputError(f"{out}: --out: cannot write in {parent} ({exc.strerror})") from None
    try:
        try:
            import fcntl
        except ImportError:  # not POSIX: the lock is advisory only there
            fcntl = None
        if fcntl is not None:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "another process"
                raise OutputError(
                    f"{out}: --out: another mixflow process (pid {holder}) is writing this folder; "
                    "wait for it or choose another --out"
                ) from None
            st = os.stat(path) if path.exists() else None
            if st is None or st.st_ino != os.fstat(fd).st_ino:  # removed by its last holder meanwhile
                raise OutputError(f"{out}: --out: another mixflow process is starting to write this folder")
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        try:
            if os.path.exists(path) and os.stat(path).st_ino == os.fstat(fd).st_ino:
                os.unlink(path)
        except OSError:
            pass
        os.close(fd)


def _is_ours(out: Path) -> bool:
    """An empty folder, or one a mixflow command wrote (its manifest, or an older run's files)."""
    try:
        entries = [p.name for p in out.iterdir()]
    except OSError:
        return False
    if not entries:
        return True
    if MANIFEST in entries:
        try:
            return "mixflow" in json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
    return {"summary.json", "scenario.resolved.toml"} <= set(entries)


def _remove_leftovers(out: Path) -> None:
    """Staging and old folders of this --out left by killed processes (we hold the lock)."""
    for p in out.parent.glob(f".{out.name}{STAGING}*"):
        shutil.rmtree(p, ignore_errors=True)
    for p in out.parent.glob(f".{out.name}{OLD}*"):
        shutil.rmtree(p, ignore_errors=True)


def _remove_stale(parent: Path, keep: Path) -> None:
    """Staging and old folders beside *any* --out in ``parent`` whose process is gone (``kill -9``, a time-out):
    ``.NAME.staging-PID-XXXXXX``. A folder of a living process, or of an --out whose lock is held, stays."""
    from mixflow.procs import pid_alive

    try:
        candidates = [p for p in parent.iterdir() if p.name.startswith(".") and (STAGING in p.name or OLD in p.name)]
    except OSError:
        return
    for p in candidates:
        mark = STAGING if STAGING in p.name else OLD
        name, _, rest = p.name[1:].rpartition(mark)
        pid = rest.split("-", 1)[0]
        if not name or not pid.isdigit() or p.parent / name == keep or pid_alive(int(pid)) or not p.is_dir():
            continue
        try:
            with locked(parent / name):  # nobody is writing that --out now
                shutil.rmtree(p, ignore_errors=True)
        except OutputError:
            pass


def _check_target(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: --out: exists and is not a directory")
    if out.is_dir():
        if not _is_ours(out):
            raise OutputError(
                f"{out}: --out: exists and is not a mixflow output folder (no {MANIFEST}); "
                "choose another --out or empty it"
            )
        if not os.access(out, os.W_OK | os.X_OK):
            raise OutputError(f"{out}: --out: is not writable")
    if not os.access(out.parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: --out: {out.parent} is not writable")


def write_manifest(folder: Path, *, command: str, files: list[str], extra: dict | None = None) -> None:
    """Write ``manifest.json`` last: what the folder holds, its sizes, and the command."""
    folder = Path(folder)
    entries = {}
    for name in files:
        p = folder / name
        entries[name] = p.stat().st_size if p.exists() else None
    write_json(
        folder / MANIFEST,
        {
            "mixflow": __version__,
            "command": command,
            "complete": True,
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "files": entries,
            **(extra or {}),
        },
    )


def folder_files(folder: Path, *, leave_out=()) -> list[str]:
    """Every plain file under ``folder``, as sorted relative paths (``runs/x/result.json``): what a manifest of
    the whole folder lists. Leaves out ``manifest.json`` itself, hidden files and folders (the temp files of
    atomic writes in progress) and the relative paths in ``leave_out``."""
    folder = Path(folder)
    skip = {MANIFEST, *leave_out}
    out = []
    for p in folder.rglob("*"):
        rel = p.relative_to(folder)
        if any(part.startswith(".") for part in rel.parts) or rel.as_posix() in skip or not p.is_file():
            continue
        out.append(rel.as_posix())
    return sorted(out)


def write_folder_manifest(folder: Path, *, command: str, extra: dict | None = None, leave_out=()) -> list[str]:
    """:func:`write_manifest` of every file ``folder`` holds now (:func:`folder_files`), written last, for the
    folders that resumable commands fill run by run; return the files it lists."""
    files = folder_files(folder, leave_out=leave_out)
    write_manifest(folder, command=command, files=files, extra=extra)
    return files


class RunFolder:
    """``with RunFolder(out) as f: write into f.path ...; f.commit()`` -- one whole run or none.

    Entering takes the lock, checks that ``out`` can be replaced and its parent written, and
    creates the staging folder (so a read-only location fails before any work). ``commit``
    renames the staging folder onto ``out``; leaving the block without committing (an error,
    Ctrl-C) removes it and leaves an earlier ``out`` as it was. ``replaced`` says whether an
    earlier run was replaced.
    """

    def __init__(self, out, *, say=None):
        self.out = Path(out)
        self.path: Path | None = None
        self.replaced = False
        self._say = say or (lambda msg: print(f"mixflow: {msg}", file=sys.stderr))
        self._lock = None

    def __enter__(self) -> RunFolder:
        self._lock = locked(self.out)
        self._lock.__enter__()
        try:
            _remove_leftovers(self.out)
            _remove_stale(self.out.parent, self.out)
            _check_target(self.out)
            self.path = self.out.parent / f".{self.out.name}{STAGING}{os.getpid()}-{secrets.token_hex(3)}"
            try:
                self.path.mkdir()
            except OSError as exc:
                raise OutputError(f"{self.out}: --out: cannot write in {self.out.parent} ({exc.strerror})") from None
        except BaseException:
            self._lock.__exit__(*sys.exc_info())
            raise
        return self

    def commit(self) -> None:
        out = self.out
        if out.exists():
            old = out.parent / f".{out.name}{OLD}{os.getpid()}-{secrets.token_hex(3)}"
            os.rename(out, old)
            os.rename(self.path, out)
            shutil.rmtree(old, ignore_errors=True)
            self.replaced = True
            self._say(f"replaced the earlier run in {out}")
        else:
            os.rename(self.path, out)
        self.path = out

    def __exit__(self, *exc) -> None:
        try:
            if self.path is not None and self.path != self.out and self.path.exists():
                shutil.rmtree(self.path, ignore_errors=True)
        finally:
            self._lock.__exit__(*exc)


def _remove_tmp_files(folder: Path) -> int:
    """Hidden temp files of atomic writes (``.NAME.XXXX.tmp``) left by killed processes."""
    n = 0
    for p in folder.rglob(".*.tmp"):
        try:
            p.unlink()
            n += 1
        except OSError:
            pass
    return n


def prepare_resumable(out: Path) -> None:
    """Create ``out`` if needed, check it is writable, and remove killed writers' temp files.

    Call it holding :func:`locked` (so no other writer is active).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: --out: exists and is not a directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".probe-{os.getpid()}-{secrets.token_hex(3)}.tmp"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise OutputError(f"{out}: --out: is not writable ({exc.strerror})") from None
    _remove_tmp_files(out)


def command_line() -> str:
    """The command this process runs, as typed (for manifests)."""
    return "mixflow " + " ".join(shlex.quote(a) for a in sys.argv[1:])
