"""How big a scenario is, estimated before anything is allocated, and the limits it must fit.

A scenario's size follows from a few numbers: the steps of the horizon, the columns of its
time series (regions, expressway cells, routes with alternatives, controls), the demand
matrix, and for the MPC the particle-steps of the model it runs per decision. They are
estimated from the validated scenario and its routes (:func:`estimate`), and a run that
would need more memory or time than :class:`Limits` allow is refused up front with a
message saying how big it is and which limit it exceeds, instead of failing after minutes
with a ``MemoryError`` (or not at all). ``Limits(allow_large=True)`` -- the command line's
``--allow-large`` -- lifts the soft limits for those who mean it; the hard ones (what the
parser or a 64-bit index cannot hold) stay.
"""

from __future__ import annotations

import math
import os
import warnings
from dataclasses import dataclass

from mixflow.errors import ScenarioError

__all__ = [
    "Limits",
    "Size",
    "estimate",
    "scenario_problems",
    "policy_problems",
    "check_policy",
    "PolicyWarning",
    "physical_memory_bytes",
]

GIB = 2.0**30

#: rough cost of the compiled model per state element and step, on one core (from
#: benchmarks/bench_model.py on the paper's scenario: ~1.7 us per particle-step over ~150 elements)
SECONDS_PER_ELEMENT_STEP = 1.2e-8
#: bytes held per time-series value while a run is written (records, DataFrame, CSV text)
BYTES_PER_RECORD_VALUE = 40.0
#: the most steps a run can have in any case (an index the kernel can hold, and far beyond any use)
HARD_MAX_STEPS = 2.0**40


#: where Linux control groups (v2, v1) say how much memory this process's group may use
CGROUP_MEMORY_FILES = ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes")


def physical_memory_bytes() -> float | None:
    """The memory this process may use: the machine's, or its control group's limit where that is lower (a
    container's memory is its cgroup's, not the host's)."""
    try:
        phys = float(os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"))
    except (AttributeError, ValueError, OSError):
        phys = None
    limits = [x for x in (_cgroup_limit(f) for f in CGROUP_MEMORY_FILES) if x is not None]
    if limits and (phys is None or min(limits) < phys):
        return min(limits)
    return phys


def _cgroup_limit(path: str) -> float | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    try:
        value = float(text)  # "max" (v2) or a huge number (v1): no limit
    except ValueError:
        return None
    return value if 0 < value < 2.0**60 else None


def _default_memory() -> float:
    phys = physical_memory_bytes()
    return 0.5 * phys if phys else 4 * GIB


@dataclass(frozen=True)
class Limits:
    """What a scenario may need. The first two hold always; the rest unless ``allow_large``."""

    key_parts: int = 64  # dotted parts in one TOML key (the parser is quadratic in them)
    nesting: int = 64  # nested arrays / inline tables (the parser recurses)
    file_bytes: float = 16 * 2**20
    profile_points: int = 1_000_000  # points of all demand profiles together
    memory_bytes: float | None = None  # default: half the machine's memory
    run_hours: float = 12.0  # estimated single-core time of one run
    allow_large: bool = False

    @property
    def memory(self) -> float:
        return self.memory_bytes if self.memory_bytes is not None else _default_memory()

    def describe_memory(self) -> str:
        if self.memory_bytes is None and physical_memory_bytes():
            return f"{_gib(self.memory)} (half this machine's memory)"
        return _gib(self.memory)


@dataclass(frozen=True)
class Size:
    """The estimated size of one scenario (floats: they may be astronomically large)."""

    steps: float
    columns: float  # of timeseries.csv
    od_pairs: int
    routes: int
    elements: float  # state elements the model updates per step (one particle)
    cells: float

    @property
    def record_bytes(self) -> float:
        return self.steps * self.columns * BYTES_PER_RECORD_VALUE

    @property
    def demand_bytes(self) -> float:
        return self.steps * max(self.od_pairs, 1) * 8.0

    @property
    def state_bytes(self) -> float:
        """The model's state (by route), its next step and the compact copies the controllers use."""
        return self.elements * 8.0 * 4

    @property
    def run_bytes(self) -> float:
        return self.record_bytes + self.demand_bytes + self.state_bytes

    @property
    def seconds_per_particle_step(self) -> float:
        return self.elements * SECONDS_PER_ELEMENT_STEP


def _gib(b: float) -> str:
    if b >= 2**40:
        return f"{b / 2**40:.3g} TiB"
    if b >= GIB:
        return f"{b / GIB:.3g} GiB"
    return f"{b / 2**20:.3g} MiB"


def _hours(s: float) -> str:
    if s >= 3600:
        return f"{s / 3600:.3g} h"
    if s >= 60:
        return f"{s / 60:.3g} min"
    return f"{s:.2g} s"


def estimate(sc, routes) -> Size:
    """The size of scenario ``sc`` given its routes with demand (``topology`` Route objects)."""
    from mixflow.model.topology import ExpresswayLeg, RegionLeg

    ts = sc.simulation.time_step_s
    steps = sc.simulation.horizon_s / ts
    nR, nE = len(sc.regions), len(sc.expressways)
    cells = float(sum(e.cells for e in sc.expressways))
    n_on = sum(len(e.on_ramps) for e in sc.expressways)
    n_off = sum(len(e.off_ramps) for e in sc.expressways)
    n_b = 2 * len(sc.boundaries)
    by_od: dict[tuple[str, str], int] = {}
    legs = slots = 0.0
    for rt in routes:
        by_od[(rt.origin, rt.destination)] = by_od.get((rt.origin, rt.destination), 0) + 1
        for leg in rt.legs:
            if isinstance(leg, RegionLeg):
                legs += 1
            elif isinstance(leg, ExpresswayLeg):
                slots += leg.exit_cell - leg.entry_cell + 1
    alt = sum(m for m in by_od.values() if m > 1)
    guidance = sum(m - 1 for m in by_od.values() if m > 1)
    origins = len({rt.origin for rt in routes})
    # time, 5 per region, 3 per direction, flows, queues, shares, densities, TTS and error, held back, controls
    columns = 1 + 5 * nR + 3 * nE + n_b + n_on + origins + alt + cells + 2 + (n_on + n_b) + (n_b + n_on + guidance)
    elements = slots + legs + 2 * len(routes) + cells + 2 * (n_on + n_off) + 4 * nR + n_b
    return Size(
        steps=steps,
        columns=columns,
        od_pairs=len(by_od),
        routes=len(routes),
        elements=elements,
        cells=cells,
    )


def scenario_problems(sc, routes, limits: Limits | None = None) -> list[tuple[str, str]]:
    """(field, problem) for what a plain run of ``sc`` could not hold (NGNC-sized work)."""
    limits = limits or Limits()
    size = estimate(sc, routes)
    sim = sc.simulation
    out = []
    if not size.steps <= HARD_MAX_STEPS:
        out.append(
            (
                "simulation.horizon_s",
                f"horizon_s / time_step_s = {sim.horizon_s:g} / {sim.time_step_s:g} = {size.steps:.3g} steps: "
                f"more than any run can hold ({HARD_MAX_STEPS:.3g})",
            )
        )
        return out
    if limits.allow_large:
        return out
    if size.run_bytes > limits.memory:
        where = "simulation.horizon_s" if size.steps >= size.columns else "expressways"
        out.append(
            (
                where,
                f"a run needs about {_gib(size.run_bytes)} for its time series ({size.steps:.3g} steps of "
                f"{sim.time_step_s:g} s x {size.columns:.3g} columns); the limit is {limits.describe_memory()} "
                "(--allow-large to run anyway)",
            )
        )
    t = size.steps * size.seconds_per_particle_step
    if t > limits.run_hours * 3600:
        out.append(
            (
                "simulation.horizon_s",
                f"a run of {size.steps:.3g} steps would take about {_hours(t)}; the limit is "
                f"{limits.run_hours:g} h (--allow-large to run anyway)",
            )
        )
    return out


def mpc_work(sc, size: Size, policy: str) -> tuple[float, float, str]:
    """(particle-steps, peak bytes, how) of an MPC run of ``policy`` ('cgc' | 'ncgc')."""
    c = sc.control.mpc
    spc = round(sc.simulation.control_step_s / sc.simulation.time_step_s)
    decisions = math.ceil(size.steps / spc)
    searches = 2 if policy == "ncgc" else {"blocks": 3, "alternate": 2, "joint": 1}[c.search]
    per_decision = searches * (c.iterations + 1) * c.particles * c.prediction_steps * spc
    steps = decisions * per_decision
    peak = c.particles * (size.elements * 8.0 * 3 + c.control_steps * 64 * 8.0) + (
        c.prediction_steps * spc * max(size.od_pairs, 1) * 8.0 * 2
    )
    how = (
        f"{decisions:.3g} decisions x {searches} searches x {c.iterations + 1} iterations x {c.particles} particles "
        f"x {c.prediction_steps * spc} steps"
    )
    return float(steps), float(peak), how


def policy_problems(sc, routes, policy: str, limits: Limits | None = None) -> list[tuple[str, str]]:
    """(field, problem) for an MPC run of ``policy`` that would not fit the limits."""
    limits = limits or Limits()
    if policy not in ("cgc", "ncgc") or limits.allow_large:
        return []
    size = estimate(sc, routes)
    steps, peak, how = mpc_work(sc, size, policy)
    out = []
    t = steps * size.seconds_per_particle_step
    if t > limits.run_hours * 3600:
        out.append(
            (
                "control.mpc",
                f"a {policy.upper()} run would take about {_hours(t)} on one core ({steps:.3g} particle-steps = "
                f"{how}); the limit is {limits.run_hours:g} h (--allow-large to run anyway)",
            )
        )
    if peak + size.run_bytes > limits.memory:
        out.append(
            (
                "control.mpc.particles",
                f"a {policy.upper()} run needs about {_gib(peak + size.run_bytes)} ({sc.control.mpc.particles} "
                f"particles, {sc.control.mpc.prediction_steps} prediction steps); the limit is "
                f"{limits.describe_memory()} (--allow-large to run anyway)",
            )
        )
    return out


class PolicyWarning(UserWarning):
    """A policy with nothing to act on in this scenario."""


def check_policy(spec, policy_name: str, source: str, limits) -> None:
    """Refuse an MPC run that would not fit the limits; warn when a policy has nothing to act on."""
    problems = policy_problems(spec.scenario, list(spec.routes), policy_name, limits)
    if policy_name in ("ncgc", "cgc"):
        from mixflow.control.optim import missing_package

        why = missing_package(spec.scenario.control.mpc.optimiser)
        if why is not None:
            problems.append(("control.mpc.optimiser", why))
    if problems:
        raise ScenarioError(source, problems=problems)
    sl = spec.control_slices()
    n_u = sl["perimeter"].stop - sl["perimeter"].start
    n_eta = sl["metering"].stop - sl["metering"].start
    n_g = sl["guidance"].stop - sl["guidance"].start
    eps = spec.compliance
    nothing = {
        "perimeter": (n_u == 0, "has no boundaries"),
        "alinea": (n_eta == 0, "has no on-ramps"),
        "alinea+perimeter": (n_u + n_eta == 0, "has neither boundaries nor on-ramps"),
        "ncgc": (n_u + n_eta + (n_g if eps > 0 else 0) == 0, "has no boundary, on-ramp or guided route choice"),
        "cgc": (n_u + n_eta + (n_g if eps > 0 else 0) == 0, "has no boundary, on-ramp or guided route choice"),
    }
    if policy_name in nothing and nothing[policy_name][0]:
        warnings.warn(
            PolicyWarning(
                f"{source}: policy {policy_name}: the scenario {nothing[policy_name][1]}: nothing to control"
            ),
            stacklevel=2,
        )
    if policy_name in ("ncgc", "cgc") and n_g and eps == 0:
        warnings.warn(
            PolicyWarning(f"{source}: behaviour.compliance: is 0, so {policy_name}'s route guidance has no effect"),
            stacklevel=2,
        )
