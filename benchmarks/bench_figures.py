"""What a run's figures cost: building and saving each of ``mixflow run``'s figures (overview.png, density.png,
mfd.png) and importing matplotlib.

Builds one run result (the paper's NGNC; with ``--grid`` also a generated 3x3 grid's), then times each figure's
build (``plot_run``) and save (``save_figure``) ``--repeats`` times and prints the medians of the wall times and
of the CPU time (steadier where other processes share the cores); the first round pays for the fonts and caches
and is left out. The import of matplotlib (and pyplot with the Agg backend) is timed in fresh subprocesses.

    python benchmarks/bench_figures.py [--repeats 7] [--grid] [--against REV_OR_FILE]

``--against`` times another module of run figures beside the current one, alternating figure by figure: a git
revision whose ``src/mixflow/run_figures.py`` (``plotting.py`` before it) is read with ``git show`` (``HEAD``,
say) or a path to a copy of the file.
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
IMPORT = (
    "import time; t = time.perf_counter(); import matplotlib; matplotlib.use('Agg'); import matplotlib.pyplot; "
    "print(time.perf_counter() - t)"
)


def import_time(repeats: int) -> float:
    """Median seconds to import matplotlib and pyplot (Agg) in a fresh interpreter."""
    return statistics.median(
        float(subprocess.run([sys.executable, "-c", IMPORT], capture_output=True, text=True, check=True).stdout)
        for _ in range(repeats)
    )


def load_plotting(source: str, tmp: Path):
    """A module of run figures from a file or from ``git show REV:src/mixflow/run_figures.py`` (``plotting.py``
    in revisions before it); ``save_figure`` taken from mixflow.plotting where the module has none."""
    path = Path(source)
    if not path.is_file():
        path = tmp / "plotting_against.py"
        for name in ("run_figures.py", "plotting.py"):
            git = ["git", "-C", str(ROOT), "show", f"{source}:src/mixflow/{name}"]
            got = subprocess.run(git, capture_output=True, text=True)
            if got.returncode == 0:
                break
        got.check_returncode()
        path.write_text(got.stdout)
    spec = importlib.util.spec_from_file_location("plotting_against", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    if not hasattr(mod, "save_figure"):
        import mixflow.plotting

        mod.save_figure = mixflow.plotting.save_figure
    return mod


def results(grid: bool) -> dict:
    """{name: RunResult}: the paper's NGNC, and a generated 3x3 grid's when ``grid``."""
    import warnings

    import mixflow
    from mixflow.generate import generate
    from mixflow.scenario import parse_scenario

    out = {"paper": mixflow.run_policy(mixflow.compile_spec(mixflow.load_scenario(ROOT / "scenarios/paper.toml")),
                                       "ngnc", progress=False)}  # fmt: skip
    if grid:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            spec = mixflow.compile_spec(parse_scenario(generate("grid", 9, seed=0)))
        out["grid9"] = mixflow.run_policy(spec, "ngnc", progress=False)
    return out


def time_figure(mod, res, kind: str, path: Path) -> tuple[float, float, float]:
    """(build s, save s, CPU s of both) of one figure drawn by plotting module ``mod``."""
    c0, t0 = time.process_time(), time.perf_counter()
    fig = mod.plot_run(res, kind)
    t1 = time.perf_counter()
    mod.save_figure(fig, path)
    return t1 - t0, time.perf_counter() - t1, time.process_time() - c0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--grid", action="store_true", help="also a generated 3x3 grid")
    ap.add_argument("--against", help="a git revision or a plotting.py file to time beside the current code")
    args = ap.parse_args()
    print(f"import matplotlib + pyplot (fresh process, median of 5): {import_time(5):.3f} s")
    from types import SimpleNamespace

    import mixflow.plotting
    import mixflow.run_figures

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        current = SimpleNamespace(plot_run=mixflow.run_figures.plot_run, save_figure=mixflow.plotting.save_figure)
        mods = {"current": current}
        if args.against:
            mods[f"against {args.against}"] = load_plotting(args.against, tmp)
        runs = results(args.grid)
        first = True
        for name, res in runs.items():
            kinds = ("overview", "density", "mfd") if res.spec.expressway_names else ("overview", "mfd")
            times = {(m, k): [] for m in mods for k in kinds}
            for _ in range(args.repeats + first):
                for k in kinds:
                    for m, mod in mods.items():
                        times[m, k].append(time_figure(mod, res, k, tmp / f"{k}.png"))
                        if first:  # fonts and caches: not a figure's cost
                            times[m, k].pop()
                first = False
            print(f"\n{name} (NGNC, {res.records.shape[0]} steps): medians of {args.repeats}, seconds (wall; CPU)")
            print(f"{'code':<24} {'figure':<9} {'build':>7} {'save':>7} {'total':>7} {'CPU':>7}")
            for m in mods:
                tot = cpu_tot = 0.0
                for k in kinds:
                    b, s, cpu = (statistics.median(x) for x in zip(*times[m, k], strict=True))
                    tot, cpu_tot = tot + b + s, cpu_tot + cpu
                    print(f"{m:<24} {k:<9} {b:7.3f} {s:7.3f} {b + s:7.3f} {cpu:7.3f}")
                print(f"{m:<24} {'all':<9} {'':>7} {'':>7} {tot:7.3f} {cpu_tot:7.3f}")


if __name__ == "__main__":
    main()
