"""benchmarks/bench_stages.py reads the kernel's step from its source: it must find every stage, and its
copies must repeat exactly the stage asked for (no compiling here: the copies are only read)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from mixflow.model import kernel

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_stages", ROOT / "benchmarks" / "bench_stages.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_every_stage_of_the_step_is_found_and_repeated_alone():
    b = _bench()
    src = Path(kernel.__file__).read_text()
    names = b.stages(src)
    # the stages every step runs, in the order _steps' loop calls them (the record's run only when recording)
    assert names[0] == "_region_speeds" and names[-1] == "_update_expressway" and len(names) == 15
    assert all(hasattr(kernel, n) for n in names) and "_record_state" not in names
    for n in names:
        v = b.variant(src, n, 3)
        assert v.count(f"{n}(S") == src.count(f"{n}(S") + 3
        for other in names:
            if other != n:
                assert v.count(f"{other}(S") == src.count(f"{other}(S")
        compile(v, "copy", "exec")  # still Python
