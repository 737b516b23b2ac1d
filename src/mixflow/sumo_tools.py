"""Finding SUMO and running it as a child process with a time limit (for the plant and both calibrations).

SUMO comes from the optional extra ``sumo`` (``pip install 'mixflow[sumo]'``: the ``eclipse-sumo``
and ``sumolib`` wheels).  Nothing here is imported by the statistics, so the pure parts of the
calibration work (and are tested) without SUMO.
"""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import mixflow.procs as procs
from mixflow.errors import install_hint

__all__ = [
    "INSTALL_HINT",
    "SumoMissing",
    "SumoTools",
    "find_sumo",
    "netconvert",
    "run_netconvert",
    "run_with_limit",
    "RunTimeout",
]

INSTALL_HINT = (
    f"SUMO is not installed: install the optional extra sumo with {install_hint('sumo')} (eclipse-sumo, sumolib)"
)


class SumoMissing(RuntimeError):
    """SUMO (sumolib and the sumo/netconvert binaries) cannot be found."""


class RunTimeout(RuntimeError):
    """A child process ran past its time limit and was killed."""


@dataclass(frozen=True)
class SumoTools:
    sumo: str
    netconvert: str
    home: str
    version: str

    def env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["SUMO_HOME"] = self.home
        return env


def find_sumo() -> SumoTools:
    """Locate sumolib and the binaries without running anything; raise :class:`SumoMissing`."""
    if importlib.util.find_spec("sumolib") is None:
        raise SumoMissing(INSTALL_HINT)
    home = os.environ.get("SUMO_HOME")
    if importlib.util.find_spec("sumo") is not None:
        import sumo  # noqa: F401 - sets SUMO_HOME to the wheel's folder when unset

        home = getattr(sumo, "SUMO_HOME", None) or os.environ.get("SUMO_HOME")
    try:
        import sumolib
    except Exception as exc:  # a broken installation reads as a missing one  # noqa: BLE001
        raise SumoMissing(f"{INSTALL_HINT} (import sumolib failed: {exc})") from None
    found = {}
    for name in ("sumo", "netconvert"):
        try:
            path = sumolib.checkBinary(name)
        except Exception:  # noqa: BLE001 - sumolib raises different things in different versions
            path = name
        if not (os.path.isabs(path) and os.access(path, os.X_OK)):
            raise SumoMissing(f"{INSTALL_HINT} (no {name} binary found)")
        found[name] = path
    if not home:
        home = str(Path(found["sumo"]).resolve().parent.parent)
    try:
        from importlib.metadata import version

        ver = version("eclipse-sumo")
    except Exception:  # noqa: BLE001
        ver = "unknown"
    return SumoTools(found["sumo"], found["netconvert"], home, ver)


def run_with_limit(cmd: list[str], cwd: Path, log_path: Path, limit_s: float, env: dict | None = None) -> float:
    """Run ``cmd`` with stdout+stderr to ``log_path``; kill it (by its PID) after ``limit_s`` seconds.

    The child runs in its own process group so that it can be ended without touching anything else;
    on a timeout, an interrupt or any error it is killed before this returns, and (on Linux) the
    kernel kills it if this process ends first (:func:`mixflow.procs.popen_kwargs`).  Returns the wall time.
    Raises :class:`RunTimeout` on the limit and ``RuntimeError`` on a non-zero exit status.
    """
    t0 = time.monotonic()
    with open(log_path, "wb") as log:
        proc = None
        try:
            # its own session (a process group to kill; Ctrl-C does not reach it), and SIGKILL when this process
            # ends. Started with SIGINT and SIGTERM held back: one arriving during the fork would be handled in
            # the at-fork hooks (logging's), where an exception is printed and lost -- a terminated pool worker
            # would then go on with its run; held, it is delivered once the child is known, and it is killed
            with procs.interrupts_deferred():
                proc = subprocess.Popen(
                    cmd, cwd=cwd, env=env, stdout=log, stderr=subprocess.STDOUT, **procs.popen_kwargs()
                )
            rc = proc.wait(timeout=limit_s)
        except subprocess.TimeoutExpired:
            _kill(proc)
            raise RunTimeout(f"killed after the time limit of {limit_s:g} s (pid {proc.pid})") from None
        except BaseException:
            if proc is not None:
                _kill(proc)
            raise
    if rc != 0:
        raise RuntimeError(f"{Path(cmd[0]).name} exited with status {rc}")
    return time.monotonic() - t0


#: netconvert's options for every network mixflow builds (its plain XML gives every edge its lane width)
NETCONVERT_OPTIONS = (
    "--no-turnarounds", "true",
    "--tls.default-type", "static",
    "--offset.disable-normalization", "true",
    "--no-warnings", "true",
)  # fmt: skip

#: the plain-XML files netconvert reads, by the suffix of their name, and the option that names each
_PLAIN = {"nod": "-n", "edg": "-e", "con": "-x", "tll": "-i"}


def netconvert(
    tools: SumoTools,
    folder: Path,
    stem: str,
    files: dict[str, str],
    options=(),
    timeout_s: float = 120.0,
) -> Path:
    """The one network builder: write the plain-XML ``files`` (text by suffix: ``nod``, ``edg``, ``con``, ``tll``)
    as ``folder/STEM.SUFFIX.xml`` and run netconvert on them with :data:`NETCONVERT_OPTIONS` and ``options``;
    return ``folder/STEM.net.xml``.

    netconvert runs as a child that ends with this process (:func:`mixflow.procs.popen_kwargs`); on a failure
    (a non-zero status, or an error in its output), an interrupt or the timeout it is killed and no half-written
    network is left behind. Raises ``RuntimeError`` with the tail of its output if it fails.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    args = []
    for suffix, text in files.items():
        (folder / f"{stem}.{suffix}.xml").write_text(text)
        args += [_PLAIN[suffix], f"{stem}.{suffix}.xml"]
    return run_netconvert(tools, [*args, *NETCONVERT_OPTIONS, *options], folder / f"{stem}.net.xml", cwd=folder,
                          timeout_s=timeout_s)  # fmt: skip


def run_netconvert(tools: SumoTools, args, out: Path, *, cwd: Path | None = None, timeout_s: float = 120.0,
                   check=None) -> Path:  # fmt: skip
    """Run netconvert with ``args`` (in ``cwd``), writing ``out`` (gzipped where its name ends in ``.gz``) through a
    file beside it that is renamed into place once netconvert succeeded and ``check(that file)``, where given,
    returned; return ``out``.

    netconvert runs as a child that ends with this process (:func:`mixflow.procs.popen_kwargs`); on a failure
    (a non-zero status, or an error in its output), an interrupt, the timeout (``subprocess.TimeoutExpired``) or
    an exception of ``check`` it is killed and no half-written network is left behind. Raises ``RuntimeError``
    with the tail of its output if it fails.
    """
    out = Path(out)
    tmp = out.with_name(f".{out.name}.tmp" + (".gz" if out.name.endswith(".gz") else ""))
    cmd = [tools.netconvert, *args, "-o", str(tmp.resolve())]
    with procs.interrupts_deferred():
        proc = subprocess.Popen(
            cmd, cwd=cwd, env=tools.env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, **procs.popen_kwargs()
        )
    try:
        text, _ = proc.communicate(timeout=timeout_s)
    except BaseException:  # the timeout or an interrupt: end the child, leave nothing half-written
        _kill(proc)
        tmp.unlink(missing_ok=True)
        raise
    text = text.decode("utf-8", "replace")
    if proc.returncode != 0 or not tmp.exists() or "Error" in text:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"netconvert failed (exit {proc.returncode}): {text[-2000:]}")
    try:
        if check is not None:
            check(tmp)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    tmp.replace(out)
    return out


def _kill(proc: subprocess.Popen) -> None:
    if proc.poll() is not None:
        return
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the group we created for this child only
    except (ProcessLookupError, PermissionError):
        proc.kill()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass


def log_tail(log_path: Path, n_chars: int = 1500) -> str:
    try:
        data = Path(log_path).read_bytes()[-n_chars:]
    except OSError:
        return "(no log)"
    return data.decode("utf-8", "replace")
