"""The numba pipeline of the compiled kernel: numba's own, plus the passes of
:mod:`mixflow.model.numba_passes` (they forward copies and mark non-aliasing arguments, for speed only).

Those passes use numba's internals, which change between releases: ``pyproject.toml`` pins numba to the range
they are tested with, and where they cannot be set up (another numba) the kernel compiles with numba's default
pipeline, slower but with the same results, and says so once.
"""

from __future__ import annotations

import warnings

__all__ = ["KernelCompiler", "NoAliasKernelCompiler", "PASSES_PROBLEM"]

try:
    from mixflow.model.numba_passes import KernelCompiler, NoAliasKernelCompiler

    PASSES_PROBLEM: str | None = None
except Exception as exc:  # noqa: BLE001 - any failure of numba's internals: its default pipeline instead
    from numba.core.compiler import Compiler as KernelCompiler

    NoAliasKernelCompiler = KernelCompiler
    PASSES_PROBLEM = f"{type(exc).__name__}: {exc}"
    warnings.warn(
        f"mixflow: the kernel's numba passes do not work with this numba ({PASSES_PROBLEM}); compiling with "
        "numba's default pipeline (slower, same results)",
        RuntimeWarning,
        stacklevel=2,
    )
