"""Where a study's runs run: a local process pool, a local Dask cluster, or a Dask scheduler already running.

``mixflow sweep``, ``mixflow reproduce`` (model and SUMO plants) and ``mixflow calibrate`` (the grid's SUMO
runs and ``--network``) all submit their runs through :func:`open_executor`, so each takes the same
``--executor`` and ``--jobs``:

* ``processes`` (the default): a ``ProcessPoolExecutor`` of ``jobs`` workers that end with this process and
  leave Ctrl-C to it (:func:`mixflow.procs.worker_pool`); nothing to install.
* ``dask``: a local ``dask.distributed`` cluster of ``jobs`` single-threaded worker processes, closed on the
  way out (the optional extra ``distributed``).
* ``tcp://HOST:PORT``: the workers of an existing Dask scheduler (``dask scheduler`` / ``dask worker``); they
  need mixflow installed, and for the grid calibration, whose workers write SUMO's outputs into their run
  folders, the output folder at the same path (a shared disk; the other studies' workers send their runs
  back). SUMO runs start a child process: start such workers with ``DASK_DISTRIBUTED__WORKER__DAEMON=False``,
  as the local cluster does.

On Dask a worker that dies has its runs recomputed on another (up to Dask's ``allowed-failures``); on the
process pool a dying worker ends the study, and the same command run again finishes what is missing.
The pool's ``initializer`` runs in its workers only: Dask's workers are ended by their own nannies.
"""

from __future__ import annotations

import contextlib
import warnings

__all__ = ["EXECUTORS", "executor_problem", "open_executor"]

EXECUTORS = ("processes", "dask")  # or tcp://HOST:PORT


def _dask_missing() -> str:
    from mixflow.errors import install_hint

    return f"needs Dask: {install_hint('distributed')} (the optional extra distributed)"


def _host_port(name: str) -> tuple[str, str]:
    """("HOST", "PORT") of ``tcp://HOST:PORT`` (an IPv6 host keeps its brackets)."""
    host, _, port = name[len("tcp://") :].rpartition(":")
    return host, port


def executor_problem(name: str) -> str | None:
    """What is wrong with the executor ``name`` (None: nothing), as a phrase for a one-line message."""
    if name in EXECUTORS:
        pass
    elif name.startswith("tcp://"):
        host, port = _host_port(name)
        if not host or not port.isdigit():
            return f"{name!r} is not tcp://HOST:PORT"
        if not 1 <= int(port) <= 65535:
            return f"{name!r}: the port must be 1 to 65535, not {int(port)}"
    else:
        return f"{name!r} is not one of {', '.join(EXECUTORS)} or tcp://HOST:PORT"
    if name != "processes":
        import importlib.util

        if importlib.util.find_spec("distributed") is None:
            return f"{name} {_dask_missing()}"
    return None


@contextlib.contextmanager
def open_executor(
    name: str, jobs: int, *, tasks: int | None = None, initializer=None, initargs=(), mp_context=None, kernels=()
):
    """A context manager giving ``submit(fn, *args)`` -> a ``concurrent.futures.Future`` on the executor ``name``
    (see the module docstring); ``jobs`` workers for the local ones. The process pool starts no more workers
    than the ``tasks`` to come (a Dask cluster keeps its ``jobs``: a dead worker's runs need another).

    ``kernels`` (:class:`mixflow.model.compiled.Kernel`) are the compiled models the runs use: on this machine's
    executors they are loaded, or compiled (each once, side by side), before any worker starts, so that the
    workers load them from numba's cache instead of each compiling the same ones at once."""
    jobs = max(1, int(jobs))
    if kernels and not name.startswith("tcp://"):
        from mixflow.model.compiled import ensure

        ensure(None, kernels, jobs=jobs)
    if name == "processes":
        if tasks is not None:
            jobs = max(1, min(jobs, int(tasks)))
        from mixflow import procs

        with procs.worker_pool(jobs, mp_context=mp_context, initializer=initializer, initargs=initargs) as submit:
            yield submit
        return
    try:
        import dask
        from distributed import Client, LocalCluster
    except ImportError:
        raise RuntimeError(f"--executor {name} {_dask_missing()}") from None
    if name == "dask":
        with (
            warnings.catch_warnings(),
            dask.config.set({"distributed.worker.daemon": False}),  # a SUMO run starts a child process
            LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True, dashboard_address=None) as cluster,
            Client(cluster) as client,
        ):
            yield client.get_executor().submit
    else:
        _reachable(name)
        try:
            client = Client(name, timeout="20s")
        except (OSError, TimeoutError) as exc:
            from mixflow.errors import UsageError

            raise UsageError(f"--executor {name}: cannot connect to the Dask scheduler ({exc})") from None
        with client:
            yield client.get_executor().submit


#: how long the scheduler's address gets to answer at all before the run is given up (a Client waits 20 s more)
CONNECT_S = 5.0


def _reachable(name: str) -> None:
    """A UsageError (one line) unless something listens at ``tcp://HOST:PORT``: said within :data:`CONNECT_S`."""
    import socket

    from mixflow.errors import UsageError

    host, port = _host_port(name)
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        with socket.create_connection((host, int(port)), timeout=CONNECT_S):
            pass
    except (OSError, ValueError) as exc:
        why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc) or type(exc).__name__
        raise UsageError(f"--executor {name}: nothing answers there ({why}); is `dask scheduler` running?") from None
