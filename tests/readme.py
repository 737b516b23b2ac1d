"""The README's code blocks, and its long commands as the tests run them (``--quick``, a small set of runs).

Used by ``test_readme.py``, which runs every block, and by the session's shared runs (``tests/shared.py``),
which run the README's long commands once for the whole suite, exactly as :func:`quick` makes them.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)

#: what a long command gets besides --quick here: the smallest set of its runs that the test of the command
#: checks (the last value of an option is the one that counts); reproduce and calibrate run their whole quick set.
SMALLEST = (
    (r"\breproduce --plant sumo\b", " --route-choices instantaneous,experienced --policies perimeter,cgc"),
    (r"\bcalibrate --network\b", " --scales 0.45"),
)
LONG = re.compile(r"\b(mixflow reproduce|mixflow calibrate|tasks\.py case-study|tasks\.py calibrate)\b")


def blocks(lang: str) -> list[str]:
    return [body for kind, body in BLOCK.findall(README) if kind == lang]


def quick(script: str) -> str:
    """A block as the tests run it: the long commands with ``--quick`` (and :data:`SMALLEST`), comments off
    them, and without ``tasks.py test`` (the suite running this)."""
    out = []
    for line in script.replace("\\\n", " ").splitlines():
        if LONG.search(line):
            cmd, _, comment = line.partition("#")
            line = cmd.rstrip() + " --quick"
            line += "".join(extra for pattern, extra in SMALLEST if re.search(pattern, cmd))
        if re.search(r"tasks\.py test\b", line):
            continue  # that is this suite
        out.append(line)
    return "\n".join(out)


def command(pattern: str) -> list[str]:
    """The arguments after ``mixflow`` of the one README line (as :func:`quick` makes it) that matches
    ``pattern``: what a shared run types."""
    lines = [x for body in blocks("sh") for x in quick(body).splitlines() if re.search(pattern, x)]
    assert len(lines) == 1, f"README lines matching {pattern!r}: {lines}"
    words = shlex.split(lines[0])
    return words[words.index("mixflow") + 1 :]
