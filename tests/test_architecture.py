"""The package's layout: no import cycles, the library apart from the command line.

The import graph is read from the source (ast), not by importing: every ``import`` and
``from ... import`` of a mixflow module counts, also those inside functions (a lazy import
that closes a cycle is still a cycle, only hidden); imports under ``if TYPE_CHECKING:`` do not.
"""

from __future__ import annotations

import ast
from pathlib import Path

import mixflow

PKG = Path(mixflow.__file__).resolve().parent


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        parts = list(p.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = p
    return out


def _imported(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The mixflow modules that ``name`` imports (a ``from m import x`` names m.x if it is one)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                continue
            if isinstance(child, ast.Import):
                found.update(a.name for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    up = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join(up + ([child.module] if child.module else []))
                found.add(base)
                found.update(f"{base}.{a.name}" for a in child.names)
            visit(child)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    resolved = set()
    for m in found:
        while m and m not in modules:
            m = m.rpartition(".")[0]
        if m and m != name:
            resolved.add(m)
    return resolved


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imported(name, path, modules) for name, path in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


def test_the_cycle_finder_finds_a_cycle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}, "e": set()}
    assert _cycles(graph) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_the_graph_sees_lazy_and_relative_imports():
    modules = _modules()
    graph = _graph()
    assert len(modules) > 30
    # simulate imports the kernel inside the function: a lazy import must be seen
    assert "mixflow.model.kernel" in graph["mixflow.model.simulate"]


def test_no_import_cycles():
    cycles = _cycles(_graph())
    assert not cycles, f"import cycles: {cycles}"


def test_the_library_never_imports_the_command_line():
    graph = _graph()
    offenders = {
        m: sorted(x for x in deps if x.startswith("mixflow.cli"))
        for m, deps in graph.items()
        if not m.startswith("mixflow.cli") and m not in ("mixflow.__main__",)
    }
    offenders = {m: d for m, d in offenders.items() if d}
    assert not offenders, offenders


def test_the_kernel_compiles_with_numbas_own_pipeline_where_its_passes_cannot_be_set_up():
    """Another numba whose internals the kernel's passes do not fit: the pipeline falls back to numba's default,
    says so once, and a function compiled with it runs (a subprocess: nothing of this one changes)."""
    import subprocess
    import sys

    code = (
        "import sys, warnings\n"
        "sys.modules['mixflow.model.numba_passes'] = None\n"  # an import of it now fails, as numba's changes would
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    import mixflow.model.pipeline as p\n"
        "import numba\n"
        "f = numba.njit(pipeline_class=p.KernelCompiler)(lambda x: 2 * x)\n"
        "print(p.KernelCompiler is numba.core.compiler.Compiler, f(21), len(w), 'numba passes' in str(w[0].message))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.split() == ["True", "42", "1", "True"], out.stdout + out.stderr


def test_the_numpy_reference_is_reached_only_as_an_engine():
    """The reference step is the kernel's specification: the library reaches it only where a caller asks for
    ``engine="numpy"`` (mixflow.model.simulate); what the controllers need of the numpy side lives elsewhere
    (mixflow.model.flows, mixflow.model.travel_times)."""
    users = sorted(m for m, deps in _graph().items() if "mixflow.model.reference" in deps)
    assert users == ["mixflow.model.simulate"], users
