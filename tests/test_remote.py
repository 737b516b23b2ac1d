"""An object served in a child process: calls, errors, timeouts, and the child ending with its parent."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from mixflow.plants.remote import Remote, RemoteError

ROOT = Path(__file__).resolve().parents[1]


class Counter:
    """A small object for the child: state kept between calls."""

    def __init__(self, start: int = 0, *, fail_on_start: bool = False):
        if fail_on_start:
            raise ValueError("no start today")
        self.n = start
        self.closed_flag = None

    def add(self, k: int) -> int:
        self.n += k
        return self.n

    def pid(self) -> int:
        return os.getpid()

    def boom(self):
        raise KeyError("missing thing")

    def sleep(self, s: float) -> None:
        time.sleep(s)

    def crash(self):
        os._exit(3)


def _gone(pid: int, within_s: float = 10.0) -> bool:
    end = time.monotonic() + within_s
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        try:  # a zombie of ours counts as gone
            if os.waitpid(pid, os.WNOHANG)[0] == pid:
                return True
        except ChildProcessError:
            pass
        time.sleep(0.05)
    return False


def test_calls_keep_state_in_another_process():
    with Remote(Counter, 5) as r:
        assert r.call("add", 2) == 7
        assert r.call("add", k=3) == 10
        child = r.call("pid")
        assert child == r.pid != os.getpid()
    assert _gone(child)


def test_an_exception_in_the_child_comes_back_and_the_child_goes_on():
    with Remote(Counter) as r:
        with pytest.raises(RemoteError, match="KeyError") as info:
            r.call("boom")
        assert "missing thing" in str(info.value) and "boom" in info.value.remote_traceback
        assert r.call("add", 1) == 1


def test_a_failing_start_is_reported():
    with pytest.raises(RemoteError, match="ValueError: no start today"):
        Remote(Counter, fail_on_start=True)


def test_a_call_past_its_timeout_kills_the_child():
    r = Remote(Counter)
    pid = r.pid
    with pytest.raises(TimeoutError, match="killed"):
        r.call("sleep", 30, timeout_s=0.5)
    assert _gone(pid)
    with pytest.raises(RemoteError, match="closed"):
        r.call("add", 1)


def test_a_child_that_dies_is_reported_with_its_exit_code():
    r = Remote(Counter)
    with pytest.raises(RemoteError, match="exit code 3"):
        r.call("crash")
    r.close()


def test_the_child_ends_when_its_parent_is_killed(tmp_path):
    script = textwrap.dedent(
        f"""
        import sys, time
        sys.path.insert(0, {str(ROOT)!r})
        from mixflow.plants.remote import Remote
        from tests.test_remote import Counter
        if __name__ == "__main__":
            r = Remote(Counter)
            print(r.pid, flush=True)
            time.sleep(60)
        """
    )
    (tmp_path / "parent.py").write_text(script)
    p = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")], stdout=subprocess.PIPE, text=True)
    try:
        child = int(p.stdout.readline())
        os.kill(child, 0)  # alive
        p.kill()
        p.wait(timeout=10)
        assert _gone(child), "the child outlived its parent"
    finally:
        if p.poll() is None:
            p.kill()
