"""One run service for every study: what identifies a run, and where finished runs are kept.

**Fingerprint** (:func:`fingerprint`): the sha256 of what decides a run -- each scenario given as its keys
that differ from the schema's defaults (so that a new key with a default leaves finished runs valid), the other
inputs as given -- and the package version; 16 hex digits. Two runs with the same fingerprint are the same run.

**Store** (:class:`RunStore`): ``FOLDER/runs/NAME/`` holds ``records.npz`` (the time series and the controls
applied, compressed, with any other arrays of the run) and ``summary.json`` (its figures, the fingerprint and
a checksum of itself and of the records, :func:`mixflow.io.sealed`), written atomically, the summary last: its
presence marks the run finished. A run is reused only while its fingerprint matches, its checksum holds and
its records load whole and finite; anything else (missing, truncated, edited, foreign) is run again. A run
that failed keeps its summary alone (no arrays), saying why.

**Executing** (:func:`run_jobs`): the runs still to do (:meth:`RunStore.pending`), each a :class:`Job`, go to
the study's worker function on one executor path (:func:`mixflow.executors.open_executor`: a process pool of
fresh interpreters that end with this process, or Dask); the worker returns an :class:`Outcome` (its summary
and arrays) and writes nothing, so workers need no disk shared with the driver, which stores each run as it
arrives.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Job", "Outcome", "RunStore", "fingerprint", "mark_incomplete", "run_jobs", "scenario_key"]


def scenario_key(data: dict | None):
    """What of a scenario (a dict, as read from TOML) decides a run: the keys that differ from the schema's
    defaults; ``data`` itself where it does not validate (a sweep's case that fails alike is still one case)."""
    if data is None:
        return None
    from pydantic import ValidationError

    from mixflow.scenario import Scenario

    try:
        return _pruned(Scenario.model_validate(data).model_dump(mode="json", exclude_defaults=True))
    except (ValidationError, ValueError, TypeError, RecursionError):
        return data


def _pruned(x):
    """``x`` without the tables left empty (a table of defaults only is the table left out)."""
    if isinstance(x, dict):
        out = {k: _pruned(v) for k, v in x.items()}
        return {k: v for k, v in out.items() if v != {}}
    if isinstance(x, list):
        return [_pruned(v) for v in x]
    return x


def fingerprint(*, scenarios: dict | None = None, **inputs) -> str:
    """The fingerprint of a run: ``scenarios`` (name -> scenario dict or None) by their non-default keys, the
    other ``inputs`` (JSON-able) as given, and the package version."""
    from mixflow._version import __version__

    blob = {
        "scenarios": {k: scenario_key(v) for k, v in (scenarios or {}).items()},
        "inputs": inputs,
        "version": __version__,
    }
    text = json.dumps(blob, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def mark_incomplete(out: Path, command: str) -> None:
    """Say in ``OUT/INCOMPLETE`` that ``command`` is writing the folder (removed when it is done)."""
    import os

    from mixflow.io import write_text

    write_text(
        Path(out) / "INCOMPLETE",
        f"{command} (pid {os.getpid()}) is writing this folder; if it is not running any more, run the same "
        "command again to finish it (finished runs are kept).\n",
    )


@dataclass(frozen=True)
class Job:
    """One run of a study: its name in the store, its fingerprint, and its worker's arguments."""

    name: str
    fingerprint: str
    args: tuple = ()


@dataclass(frozen=True)
class Outcome:
    """What a worker returns: the run's summary (JSON-able) and its arrays (``records``, ``controls``, any
    others; None where the run failed and its summary says why)."""

    summary: dict
    arrays: dict | None = None


class RunStore:
    """The finished runs of a study under ``folder/runs/``."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def path(self, name: str) -> Path:
        return self.folder / "runs" / name

    def finished(self, name: str, fp: str) -> dict | None:
        """The summary of run ``name`` if it finished with fingerprint ``fp`` and its files are as written, else
        None."""
        from mixflow.io import seal_holds

        rdir = self.path(name)
        try:
            s = json.loads((rdir / "summary.json").read_text())
            if not isinstance(s, dict) or s.get("fingerprint") != fp or not seal_holds(s, rdir):
                return None
            if "records.npz" not in (s.get("files_sha256") or {}):
                return s  # saved without arrays (a failed run), and sealed so
            with np.load(rdir / "records.npz") as z:
                rec, ctl = z["records"], z["controls"]
            if rec.ndim != 2 or ctl.ndim != 2 or rec.shape[0] != ctl.shape[0] or not np.all(np.isfinite(rec)):
                return None
            return s
        except Exception:  # noqa: BLE001 - missing, truncated or foreign files: the run is done again
            return None

    def pending(self, jobs: Iterable[Job]) -> tuple[dict[str, dict], list[Job]]:
        """The summaries of the ``jobs`` finished already (by name), and the jobs still to run."""
        done, todo = {}, []
        for job in jobs:
            s = self.finished(job.name, job.fingerprint)
            if s is None:
                todo.append(job)
            else:
                done[job.name] = s
        return done, todo

    def save(self, name: str, summary: dict, fp: str, arrays: dict | None) -> dict:
        """Write run ``name``: its ``arrays`` (``records``, ``controls`` and any others) compressed, then its summary
        with the fingerprint and the checksum; return the summary as written. ``arrays`` None: a failed run,
        its summary alone (which says why)."""
        from mixflow.io import atomic_path, sealed, write_json

        rdir = self.path(name)
        rdir.mkdir(parents=True, exist_ok=True)
        files = []
        if arrays is None:
            (rdir / "records.npz").unlink(missing_ok=True)
        else:
            with atomic_path(rdir / "records.npz") as tmp:
                with open(tmp, "wb") as fh:
                    np.savez_compressed(fh, **arrays)
            files = [rdir / "records.npz"]
        out = sealed({**summary, "fingerprint": fp}, files)
        write_json(rdir / "summary.json", out)  # written last: its presence marks the run finished
        return out

    def arrays(self, name: str) -> dict[str, np.ndarray]:
        """The arrays of finished run ``name`` (``records``, ``controls``, ...)."""
        with np.load(self.path(name) / "records.npz") as z:
            return {k: z[k] for k in z.files}


def run_jobs(
    jobs: list[Job],
    work: Callable[..., Outcome],
    on_result: Callable[[Job, Outcome], None],
    *,
    executor: str = "processes",
    n_jobs: int = 1,
    kernels=(),
    initializer=None,
    initargs: tuple = (),
    poll: Callable[[], None] | None = None,
    on_error: Callable[[Job, BaseException], None] | None = None,
) -> None:
    """Run every job as ``work(*job.args)`` on ``executor`` (:mod:`mixflow.executors`, ``n_jobs`` workers: fresh
    interpreters, which end with this process and leave Ctrl-C to it), calling ``on_result(job, outcome)`` here
    as each finishes and ``poll()`` every 0.2 s while they run (progress). ``kernels``
    (:class:`mixflow.model.compiled.Kernel`) are loaded or compiled once before any worker starts. A worker's
    exception (a worker killed from outside, say) is raised here, or given to ``on_error(job, exc)``."""
    if not jobs:
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, wait

    from mixflow import procs
    from mixflow.executors import open_executor

    with open_executor(
        executor,
        n_jobs,
        tasks=len(jobs),
        mp_context=multiprocessing.get_context("spawn"),  # a fresh interpreter: no numba threads inherited
        initializer=initializer or procs.worker_init,
        initargs=initargs,
        kernels=kernels,
    ) as submit:
        futs = {submit(work, *job.args): job for job in jobs}
        pending = set(futs)
        while pending:
            done, pending = wait(pending, timeout=0.2 if poll else None, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    outcome = f.result()
                except Exception as exc:
                    if on_error is None:
                        raise
                    on_error(futs[f], exc)
                else:
                    on_result(futs[f], outcome)
            if poll is not None:
                poll()
