"""Progress of long jobs: a bar on a terminal, a plain line every ~10 s elsewhere.

A progress bar redrawn with carriage returns is noise in a log file or a CI transcript, so
when the stream is not a terminal :class:`Progress` prints one ordinary line at most every
``interval`` seconds (and one at the end) instead.
"""

from __future__ import annotations

import sys
import time

__all__ = ["Progress", "Heartbeat"]

_last_shown = [time.monotonic()]  # when a progress bar or line last showed something (any Progress)


class Progress:
    """``with Progress(total, "cgc", unit="step") as p: ... p.update(1)``."""

    def __init__(self, total: int, desc: str, *, unit: str = "step", enabled: bool = True, stream=None, interval=10.0):
        self.total = int(total)
        self.desc = desc
        self.unit = unit
        self.done = 0
        self.stream = stream if stream is not None else sys.stderr
        self.interval = float(interval)
        self.t0 = time.monotonic()
        self._last = self.t0
        self._bar = None
        self.enabled = enabled
        if enabled and _isatty(self.stream):
            from tqdm import tqdm

            self._bar = tqdm(total=self.total, desc=desc, unit=unit, leave=False, mininterval=0.5, file=self.stream)

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        _last_shown[0] = time.monotonic()
        if self._bar is not None:
            self._bar.update(n)
            return
        now = time.monotonic()
        if now - self._last >= self.interval:
            self._last = now
            self._line(now)

    def _line(self, now: float) -> None:
        el = now - self.t0
        left = el / self.done * (self.total - self.done) if self.done else float("nan")
        eta = f", about {left:.0f} s left" if self.done and self.done < self.total else ""
        try:
            print(f"{self.desc}: {self.done}/{self.total} {self.unit}s, {el:.0f} s{eta}", file=self.stream, flush=True)
        except (BrokenPipeError, ValueError):
            self.enabled = False

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


class Heartbeat:
    """A plain line every ~``interval`` s while a long phase shows nothing else: ``run: writing timeseries.csv, 20 s``.

    For the parts of a command without steps to count (an open-loop simulation, writing the series, drawing the
    figures): ``with Heartbeat("run") as hb: ...; hb.phase = "writing"``. A line is printed only when no
    :class:`Progress` has shown anything for ``interval`` seconds, so it never interrupts a bar.
    """

    def __init__(self, desc: str, *, phase: str = "working", enabled: bool = True, stream=None, interval=10.0):
        import threading

        self.desc, self.phase = desc, phase
        self.stream = stream if stream is not None else sys.stderr
        self.interval = float(interval)
        self.t0 = time.monotonic()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._beat, name="mixflow-heartbeat", daemon=True) if enabled else None

    def _beat(self) -> None:
        while not self._stop.wait(min(1.0, self.interval)):
            now = time.monotonic()
            if now - _last_shown[0] >= self.interval:
                _last_shown[0] = now
                try:
                    print(f"{self.desc}: {self.phase}, {now - self.t0:.0f} s", file=self.stream, flush=True)
                except (BrokenPipeError, ValueError, OSError):
                    return

    def __enter__(self) -> Heartbeat:
        _last_shown[0] = time.monotonic()
        if self._thread is not None:
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
