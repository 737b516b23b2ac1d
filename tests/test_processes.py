"""Processes end with their parent (``mixflow.procs``): pool workers, SUMO children, Ctrl-C (Linux only)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from .conftest import SUBPROCESS_ENV, sumo_or_skip

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc; PR_SET_PDEATHSIG")

# --------------------------------------------------------------------------- processes from /proc


def _stat(pid: int) -> tuple[int, str, int] | None:
    """(ppid, state, start time) of ``pid`` from /proc/PID/stat, or None when there is no such process."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # after "pid (comm) "; comm may hold spaces
    return int(fields[1]), fields[0], int(fields[19])  # fields 4, 3 and 22 of proc(5)


def _comm(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return ""


def _children() -> dict[int, list[int]]:
    kids: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit() and (st := _stat(int(d))) is not None:
            kids.setdefault(st[0], []).append(int(d))
    return kids


def _descendants(roots) -> dict[int, int]:
    """pid -> start time of every living descendant of ``roots``."""
    kids = _children()
    found: dict[int, int] = {}
    todo = list(roots)
    while todo:
        for c in kids.get(todo.pop(), []):
            st = _stat(c)
            if c not in found and st is not None and st[1] not in "ZX":
                found[c] = st[2]
                todo.append(c)
    return found


def _alive(pid: int, start: int) -> bool:
    """The process recorded as (pid, start) still runs (a zombie or a reused pid counts as gone)."""
    st = _stat(pid)
    return st is not None and st[2] == start and st[1] not in "ZX"


def _wait_gone(seen: dict[int, int], timeout_s: float) -> dict[int, str]:
    """Wait until every process in ``seen`` is gone; return those left (pid -> name).

    Children that recorded processes start meanwhile are added to ``seen`` (and waited for too).
    """
    t_end = time.monotonic() + timeout_s
    while True:
        seen.update(_descendants([p for p, s in seen.items() if _alive(p, s)]))
        left = {p: _comm(p) for p, s in seen.items() if _alive(p, s)}
        if not left or time.monotonic() > t_end:
            return left
        time.sleep(0.05)


def _kill_all(seen: dict[int, int]) -> None:
    for pid, start in seen.items():
        if _alive(pid, start):
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass


# --------------------------------------------------------------------------- procs.worker_init on its own

HELPER = """
import os, signal, subprocess, sys, time
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor

from mixflow import procs


def held_then_asleep():  # the parent is killed while the worker holds its signals back (loading a kernel)
    with procs.interrupts_deferred():
        time.sleep(2.0)
    time.sleep(60)


def watchdog_init():  # as where prctl is missing
    procs.set_parent_death_signal = lambda sig: False
    procs.WATCHDOG_POLL_S = 0.1
    procs.worker_init()


if __name__ == "__main__":
    method, variant = sys.argv[1:3]
    init = watchdog_init if variant == "watchdog" else procs.worker_init
    pool = ProcessPoolExecutor(1, mp_context=mp.get_context(method), initializer=init)
    worker = pool.submit(os.getpid).result()
    os.kill(worker, signal.SIGINT)  # ignored by the worker
    assert pool.submit(os.getpid).result() == worker
    pool.submit(held_then_asleep if variant == "deferred" else time.sleep, *([] if variant == "deferred" else [60]))
    child = subprocess.Popen(["sleep", "60"], **procs.popen_kwargs())
    print(worker, child.pid, flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize(
    "method, variant",
    [("spawn", "prctl"), ("fork", "prctl"), ("spawn", "watchdog"), ("fork", "deferred"), ("spawn", "deferred")],
)
def test_worker_and_child_end_with_their_parent(tmp_path, method, variant):
    script = tmp_path / "helper.py"
    script.write_text(HELPER)
    helper = subprocess.Popen(
        [sys.executable, str(script), method, variant],
        stdout=subprocess.PIPE,
        text=True,
        env=SUBPROCESS_ENV,
        cwd=tmp_path,
    )
    seen: dict[int, int] = {}
    try:
        line = helper.stdout.readline()
        assert line, f"helper exited with {helper.wait()}"
        worker, child = map(int, line.split())
        seen = _descendants([helper.pid])
        assert worker in seen and child in seen and _comm(child) == "sleep"
        assert _stat(worker)[0] == helper.pid  # the worker is the helper's child (not the fork server's)
        helper.kill()  # SIGKILL: the helper runs no cleanup at all
        helper.wait()
        assert _wait_gone(seen, 30.0) == {}
    finally:
        helper.kill()
        helper.stdout.close()
        _kill_all(seen)


def test_worker_init_ends_a_worker_whose_parent_is_already_gone():
    def worker_init(arg: str) -> subprocess.CompletedProcess:
        code = f"from mixflow import procs; procs.worker_init({arg}); print('survived', flush=True)"
        return subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=SUBPROCESS_ENV, timeout=60
        )

    gone = subprocess.Popen(["true"])
    gone.wait()
    # the race prctl alone leaves open: the parent died before the worker asked for the signal
    died = worker_init(f"parent_pid={gone.pid}")
    assert died.returncode == 1 and died.stdout == "" and died.stderr == ""
    ok = worker_init("")  # not a multiprocessing child: the parent is os.getppid()
    assert ok.returncode == 0 and ok.stdout == "survived\n"
    other = worker_init("parent_pid=1")  # a living process that is not the parent: refused, not ignored
    assert other.returncode == 1 and "forkserver start method is not supported" in other.stderr


# --------------------------------------------------------------------------- mixflow calibrate


def _calibrate(out: Path, cwd: Path, **kw) -> subprocess.Popen:
    """``mixflow calibrate --quick --jobs 2`` in a session of its own, stdout and stderr to files in ``cwd``."""
    return subprocess.Popen(
        [sys.executable, "-m", "mixflow.cli", "calibrate", "--quick", "--jobs", "2", "--out", str(out)],
        cwd=cwd,
        env=SUBPROCESS_ENV,
        stdout=open(cwd / "stdout.txt", "w"),  # noqa: SIM115 - the child holds it
        stderr=open(cwd / "stderr.txt", "w"),  # noqa: SIM115
        start_new_session=True,
        **kw,
    )


def _wait_for_sumo(proc: subprocess.Popen, cwd: Path, timeout_s: float = 300.0) -> dict[int, int]:
    """Wait until ``proc`` has two workers and a SUMO child runs; return all its descendants."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, (cwd / "stderr.txt").read_text()[-2000:]
        found = _descendants([proc.pid])
        workers = [p for p in found if _stat(p) and _stat(p)[0] == proc.pid and _comm(p) != "netconvert"]
        if len(workers) >= 2 and any(_comm(p) == "sumo" for p in found):
            return found
        time.sleep(0.05)
    pytest.fail(f"no SUMO run started within {timeout_s:g} s")


def _wait_or_stacks(proc: subprocess.Popen, timeout_s: float, cwd: Path) -> int:
    """``proc``'s exit status; if it has not ended within ``timeout_s``, fail with every thread's stack of it and
    of its children (``kill -USR1``: mixflow.cli.entry's faulthandler, inherited by forked workers)."""
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        tree = [proc.pid, *_descendants([proc.pid])]
        for pid in tree:
            try:
                if _comm(pid) not in ("sumo", "netconvert"):
                    os.kill(pid, signal.SIGUSR1)
            except ProcessLookupError:
                pass
        time.sleep(3.0)
        names = {pid: _comm(pid) for pid in tree}
        pytest.fail(f"still running after {timeout_s:g} s: {names}\n" + (cwd / "stderr.txt").read_text()[-12000:])


def _end(proc: subprocess.Popen, seen: dict[int, int]) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()
    _kill_all(seen)


def test_kill_9_of_calibrate_ends_its_workers_and_sumo(tmp_path):
    sumo_or_skip()
    out = tmp_path / "cal"
    proc = _calibrate(out, tmp_path)
    seen: dict[int, int] = {}
    try:
        seen = _wait_for_sumo(proc, tmp_path)
        os.kill(proc.pid, signal.SIGKILL)  # the parent only
        proc.wait()
        assert _wait_gone(seen, 10.0) == {}
        assert len(seen) >= 3
        assert not list(out.rglob(".*.tmp"))  # the workers unwound (SIGTERM), removing their temp files
    finally:
        _end(proc, seen)


# Ctrl-C of calibrate while SUMO runs, and the rerun that completes: tests/test_calibration.py (its quick run)


# --------------------------------------------------------------------------- mixflow reproduce

PAPER = Path(__file__).resolve().parents[1] / "scenarios" / "paper.toml"


def _reproduce(out: Path, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "mixflow.cli", "reproduce", "--quick", "--jobs", "2", "--out", str(out)]
        + ["--scenario", str(PAPER)],
        cwd=cwd,
        env=SUBPROCESS_ENV,
        stdout=open(cwd / "stdout.txt", "w"),  # noqa: SIM115 - the child holds it
        stderr=open(cwd / "stderr.txt", "w"),  # noqa: SIM115
        start_new_session=True,
    )


def _wait_for_workers(
    proc: subprocess.Popen, cwd: Path, n: int = 2, timeout_s: float = 300.0, out: Path | None = None
) -> dict[int, int]:
    """The workers, once started and the output folder (default ``cwd/rep``) made (a hang guard: a cold numba
    cache compiles the kernels before they start)."""
    out = cwd / "rep" if out is None else out
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        assert proc.poll() is None, (cwd / "stderr.txt").read_text()[-2000:]
        found = _descendants([proc.pid])
        if sum(1 for p in found if _stat(p) and _stat(p)[0] == proc.pid) >= n and out.exists():
            return found
        time.sleep(0.05)
    pytest.fail(f"no workers within {timeout_s:g} s")


@pytest.mark.parametrize("after_s", [0.1, 0.25, 0.5, 0.8, 1.2, 1.8, 2.5, 4.0])
def test_ctrl_c_at_any_moment_of_reproduce_is_one_line(tmp_path, after_s):
    """Ctrl-C from the first 100 ms on (the imports, loading the scenarios, the compiled model, starting the
    workers, their first runs): status 130, "mixflow: interrupted" and nothing else, no process left."""
    proc = _reproduce(tmp_path / "rep", tmp_path)
    seen: dict[int, int] = {}
    try:
        t_end = time.monotonic() + after_s
        while time.monotonic() < t_end:
            seen.update(_descendants([proc.pid]))
            time.sleep(0.01)
        os.killpg(proc.pid, signal.SIGINT)
        rc = _wait_or_stacks(proc, 120, tmp_path)
        assert ((tmp_path / "stderr.txt").read_text(), rc) == ("mixflow: interrupted\n", 130), after_s
        assert _wait_gone(seen, 30.0) == {}
    finally:
        _end(proc, seen)


def test_kill_9_of_reproduce_ends_its_workers(tmp_path):
    proc = _reproduce(tmp_path / "rep", tmp_path)
    seen: dict[int, int] = {}
    try:
        seen = _wait_for_workers(proc, tmp_path)
        time.sleep(1.0)  # the workers are at work
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        assert _wait_gone(seen, 10.0) == {}
        assert len(seen) >= 2
    finally:
        _end(proc, seen)


# Ctrl-C of reproduce while its workers run, and the rerun that completes: tests/test_reproduce.py


# --------------------------------------------------------------------------- procs.interrupts_deferred in this process


def _python(code: str, timeout: float = 60) -> subprocess.CompletedProcess:
    """``python -c code`` in a fresh interpreter, its output captured as text."""
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=SUBPROCESS_ENV, timeout=timeout
    )


def test_a_held_signal_goes_to_the_handler_outside_the_block():
    from mixflow import procs

    got = []
    old = signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    try:
        with procs.interrupts_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
            assert got == []  # held back
        assert got == [signal.SIGTERM]  # delivered once, to the handler in force after the block
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        with procs.interrupts_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
        assert got == [signal.SIGTERM]  # ignored outside: dropped, nothing raised
    finally:
        signal.signal(signal.SIGTERM, old)
    with pytest.raises(KeyboardInterrupt), procs.interrupts_deferred():  # Python's own SIGINT handler
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)


_SELF_INTERRUPTING_MODULE = """
import os, signal, time
try:  # as an extension module's initialisation does: an error of its own for whatever stopped it
    os.kill(os.getpid(), signal.SIGINT)
    time.sleep(0.2)
except BaseException:
    raise ImportError("selfint failed to import")
from json import dumps  # a nested import, unwrapped
WHOLE = True
"""


@pytest.mark.parametrize("atomic", [True, False])
def test_an_interrupt_during_an_import_is_delivered_after_it_whole(tmp_path, atomic):
    (tmp_path / "selfint.py").write_text(_SELF_INTERRUPTING_MODULE)
    code = (
        "import contextlib, sys; from mixflow import procs\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        f"with (procs.atomic_imports() if {atomic} else contextlib.nullcontext()):\n"
        "    try:\n"
        "        import selfint\n"
        "    except KeyboardInterrupt:\n"
        "        print('interrupted', 'json' in sys.modules)\n"  # the module ran to its end, then the interrupt
        "    except ImportError as e:\n"
        "        print('ImportError', e)\n"
    )
    r = _python(code)
    first = "interrupted True" if atomic else "ImportError selfint failed to import"
    assert (r.stdout, r.stderr, r.returncode) == (first + "\n", "", 0)


def test_a_handler_installed_by_an_import_stays_and_gets_what_arrived(tmp_path):
    (tmp_path / "installs.py").write_text(
        "import os, signal\n"
        "GOT = []\n"
        "signal.signal(signal.SIGTERM, lambda s, f: GOT.append(s))\n"
        "os.kill(os.getpid(), signal.SIGTERM)\n"
    )
    code = (
        "import signal, sys; from mixflow import procs\n"
        f"sys.path.insert(0, {str(tmp_path)!r})\n"
        "with procs.atomic_imports():\n"
        "    import installs\n"
        "print(installs.GOT == [signal.SIGTERM], signal.getsignal(signal.SIGTERM).__module__ == 'installs')\n"
    )
    r = _python(code)
    assert (r.stdout, r.returncode) == ("True True\n", 0), r.stderr


def test_atomic_imports_leave_a_module_its_own_loader_and_go_when_done():
    code = (
        "import sys; from mixflow import procs\n"
        "with procs.atomic_imports():\n"
        "    import fractions\n"
        "print(type(fractions.__loader__).__name__, fractions.__spec__.loader is fractions.__loader__)\n"
        "print(any(type(f).__name__ == '_AtomicImports' for f in sys.meta_path))\n"
    )
    r = _python(code)
    assert (r.stdout, r.returncode) == ("SourceFileLoader True\nFalse\n", 0), r.stderr


def test_a_held_sigterm_with_its_default_action_ends_the_process():
    code = (
        "import os, signal; from mixflow import procs\n"
        "signal.signal(signal.SIGTERM, signal.SIG_DFL)\n"
        "with procs.interrupts_deferred():\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    print('held', flush=True)\n"
        "print('survived', flush=True)\n"
    )
    done = _python(code)
    assert done.returncode == -signal.SIGTERM and done.stdout == "held\n" and done.stderr == ""


# --------------------------------------------------------------------------- the program's own end


def test_the_program_ends_though_a_thread_would_not():
    code = (
        "import threading, time, mixflow.cli as c\n"
        "c.EXIT_THREADS_S = 0.5\n"
        "threading.Thread(target=time.sleep, args=(120,), name='stuck-manager').start()\n"
        "c.main = lambda: 7\n"
        "c.entry()\n"
    )
    t0 = time.monotonic()
    r = _python(code)
    assert time.monotonic() - t0 < 30
    assert r.returncode == 7  # the command's status, not the thread's
    assert r.stderr == "mixflow: warning: ended without waiting for thread stuck-manager, which did not finish\n"


def test_sigusr1_prints_every_threads_stack_and_the_program_goes_on(tmp_path):
    code = (
        "import sys, time, mixflow.cli as c\n"
        "def main():\n"
        "    print('ready', flush=True)\n"
        "    time.sleep(3)\n"
        "    return 0\n"
        "c.main = main\n"
        "c.entry()\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=SUBPROCESS_ENV
    )
    try:
        assert proc.stdout.readline() == "ready\n"
        os.kill(proc.pid, signal.SIGUSR1)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0
    assert "most recent call first" in err and "in main" in err, err


def test_a_sigterm_during_the_fork_of_sumo_is_not_lost(tmp_path):
    """A SIGTERM arriving while a worker forks SUMO was handled in logging's at-fork hook, where the SystemExit it
    raises is printed ("Exception ignored in: <function _releaseLock ...>") and lost: the worker went on with its
    run and, its later SIGTERMs ignored as "already unwinding", never ended. Here the hook itself sends the signal."""
    code = f"""
import os, signal, sys, time
from pathlib import Path
from mixflow.sumo_tools import run_with_limit

def on_term(signum, frame):
    raise SystemExit(143)

signal.signal(signal.SIGTERM, on_term)
armed = [True]

def in_the_fork():
    if armed[0]:
        armed[0] = False
        os.kill(os.getpid(), signal.SIGTERM)
        sum(range(1000))  # Python code: where the handler would run

os.register_at_fork(after_in_parent=in_the_fork)
t0 = time.monotonic()
try:
    run_with_limit(["sleep", "30"], Path({str(tmp_path)!r}), Path({str(tmp_path / "log")!r}), 60.0)
except SystemExit:
    print(f"unwound after {{time.monotonic() - t0:.1f}} s", flush=True)
    sys.exit(143)
print("ran to the end", flush=True)
"""
    r = _python(code, timeout=120)
    assert r.returncode == 143, (r.stdout, r.stderr)
    assert r.stdout.startswith("unwound after ") and float(r.stdout.split()[2]) < 10, r.stdout
    assert "Exception ignored" not in r.stderr, r.stderr
