"""Cost of the MPC: seconds per decision and the wall time of the whole CGC run, and where the time goes.

Runs a scenario (default: the paper's case study) under CGC (and NCGC with --ncgc) with the scenario's MPC
settings, the swarm on all threads, on one, or both in turn (--threads all|one|both), repeated --repeats
times, and prints mean and max seconds per decision and the wall time (medians over repeats). To tell one
machine's figures from another's it also prints what the run had: the cores it may use (affinity, the control
group's CPU quota), numba's threads and threading layer, the kernel and lane count each swarm runs on, the
load before, the share of CPU time the hypervisor took (steal) while it ran, and per decision the seconds spent
in the compiled model against those around it (the swarm's bookkeeping, the route choice of the no-control
seed, Python).

    python benchmarks/bench_mpc.py [--scenario FILE] [--horizon-s S] [--repeats 3] [--threads both] [--ncgc]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

from mixflow import compile_spec, load_scenario
from mixflow.control.factory import make_policy
from mixflow.loop import run_policy

ROOT = Path(__file__).resolve().parents[1]


def _cpu_quota() -> str:
    """The control group's CPU limit, in cores ('none' where there is none)."""
    for path in ("/sys/fs/cgroup/cpu.max", "/sys/fs/cgroup/cpu/cpu.cfs_quota_us"):
        try:
            text = Path(path).read_text().split()
        except OSError:
            continue
        if text[0] in ("max", "-1"):
            return "none"
        period = float(text[1]) if len(text) > 1 else float(Path("/sys/fs/cgroup/cpu/cpu.cfs_period_us").read_text())
        return f"{float(text[0]) / period:.2f} cores"
    return "unknown"


def _cpu_times() -> tuple[float, float, float, float] | None:
    """(all, steal, busy) seconds of the machine's CPUs so far (Linux /proc/stat) and this process's CPU seconds."""
    import resource

    try:
        fields = [float(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    except (OSError, ValueError, IndexError):
        return None
    hz = os.sysconf("SC_CLK_TCK")
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0.0)  # idle + iowait
    steal = fields[7] if len(fields) > 7 else 0.0
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return sum(fields[:8]) / hz, steal / hz, (sum(fields[:8]) - idle - steal) / hz, ru.ru_utime + ru.ru_stime


class _KernelClock:
    """Seconds inside the compiled model's calls (both kernel variants), by wrapping them where rollout finds them."""

    def __init__(self) -> None:
        from mixflow.model import kernel

        self.kernel, self.seconds, self.calls, self.seen = kernel, 0.0, 0, set()
        self.originals = {n: getattr(kernel, n) for n in ("rollout_parallel", "rollout_serial")}

    def __enter__(self):
        for name, fn in self.originals.items():
            setattr(self.kernel, name, self._timed(name, fn))
        return self

    def _timed(self, name, fn):
        def call(*args):
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                self.seconds += time.perf_counter() - t0
                self.calls += 1
                self.seen.add((name.removeprefix("rollout_"), len(args[1]), args[3].shape[0]))  # lanes, P

        return call

    def __exit__(self, *exc) -> None:
        for name, fn in self.originals.items():
            setattr(self.kernel, name, fn)


def _reference_us(spec, repeats: int = 7) -> float:
    """The machine's speed now: µs per particle-step of the compact model, P = 20, 60 steps, one thread (median)."""
    import numpy as np

    from mixflow import initial_state, simulate

    st = initial_state(spec, P=20)
    ctrl = np.ones(spec.n_controls)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(spec, st, controls=ctrl, n_steps=60, record=False, compact=True, parallel=False)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) / (20 * 60) * 1e6


def _run(spec, name: str, parallel: bool) -> dict:
    pol = make_policy(spec, name)
    pol.parallel = parallel
    before = _cpu_times()
    with _KernelClock() as clock:
        s = run_policy(spec, pol, progress=False).summary()
    after = _cpu_times()
    steal = others = None
    if before and after and after[0] > before[0]:
        steal = 100.0 * (after[1] - before[1]) / (after[0] - before[0])
        # CPU time other processes took meanwhile, as a share of the machine's: 0 on an idle machine, 50% with
        # one busy process beside this run on two cores
        others = 100.0 * max(0.0, (after[2] - before[2]) - (after[3] - before[3])) / (after[0] - before[0])
    m = s["mpc"]
    return {
        "mean": m["mean_solve_s"],
        "max": m["max_solve_s"],
        "wall": s["wall_s"],
        "decisions": m["decisions"],
        "kernel_per_decision": clock.seconds / max(m["decisions"], 1),
        "calls": clock.calls,
        "kernels": sorted(clock.seen),
        "steal_pct": steal,
        "others_pct": others,
        "evaluations": m["model_evaluations"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--horizon-s", type=float, default=None, help="a shorter run (the first decisions only)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--ncgc", action="store_true", help="also time NCGC")
    ap.add_argument("--threads", choices=("all", "one", "both"), default="all")
    a = ap.parse_args()
    import numba

    sc = load_scenario(a.scenario)
    if a.horizon_s is not None:
        sc = sc.model_copy(update={"simulation": sc.simulation.model_copy(update={"horizon_s": a.horizon_s})})
    spec = compile_spec(sc)
    m = spec.scenario.control.mpc
    print(
        f"{spec.scenario.meta.name}: N_p {m.prediction_steps}, N_c {m.control_steps}, {m.particles} particles, "
        f"<= {m.iterations} iterations, search {m.search}, terminal cost {m.terminal_cost}"
    )
    run_policy(spec, "ngnc", progress=False)  # compile / load the kernels first
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    print(
        f"machine: {os.cpu_count()} cores, {affinity} in this process's affinity, CPU quota {_cpu_quota()}; "
        f"numba {numba.get_num_threads()} threads; load before {os.getloadavg()[0]:.2f}"
    )
    print(f"reference before: {_reference_us(spec):.2f} µs per particle-step (compact, P = 20, one thread)")
    modes = {"all": [True], "one": [False], "both": [True, False]}[a.threads]
    for name in ["cgc"] + (["ncgc"] if a.ncgc else []):
        medians = {}
        for parallel in modes:
            runs = [_run(spec, name, parallel) for _ in range(a.repeats)]
            med = {k: statistics.median(r[k] for r in runs) for k in ("mean", "max", "wall", "kernel_per_decision")}
            steal = [r["steal_pct"] for r in runs if r["steal_pct"] is not None]
            others = [r["others_pct"] for r in runs if r["others_pct"] is not None]
            medians[parallel] = med
            r0 = runs[0]
            try:
                layer = numba.threading_layer()
            except ValueError:  # no parallel kernel has run
                layer = "none"
            walls = ", ".join(f"{r['wall']:.1f}" for r in runs)
            walls = ", ".join(str(round(r["wall"], 1)) for r in runs)
            kernels = ", ".join(f"{k} kernel, {w} lanes, P = {p}" for k, w, p in r0["kernels"])
            print(
                f"{name} ({'all threads' if parallel else 'one thread'}): {r0['decisions']} decisions, "
                f"{r0['evaluations']} rollouts; s per decision mean {med['mean']:.3f}, max {med['max']:.3f}; "
                f"in the compiled model {med['kernel_per_decision']:.3f} s per decision, around it "
                f"{med['mean'] - med['kernel_per_decision']:.3f}; wall {med['wall']:.1f} s "
                f"(medians of {a.repeats}; walls {walls}); "
                f"steal {', '.join(f'{x:.1f}%' for x in steal) or 'unknown'}; other processes "
                f"{', '.join(f'{x:.0f}%' for x in others) or 'unknown'} of the CPUs; threading layer {layer}; "
                f"swarms on: {kernels}"
            )
        if len(medians) == 2:
            print(
                f"{name}: all threads / one thread, s per decision: "
                f"{medians[True]['mean'] / medians[False]['mean']:.2f}x"
            )

    print(
        f"reference after: {_reference_us(spec):.2f} µs per particle-step (a machine that slowed meanwhile shows here)"
    )


if __name__ == "__main__":
    main()
