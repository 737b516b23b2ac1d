"""Scenario files: a TOML schema, validated on load.

A scenario describes the regions, their boundaries, the expressway directions and
their ramps, the time-varying demand of every OD pair, the behaviour parameters and
the simulation clock. Everything is checked when the file is read: a missing or
unknown key, a wrong type, NaN, a negative capacity, a ramp outside the expressway,
an off-ramp downstream of its region's on-ramp, a time step that breaks the CFL
condition, ... each raises :class:`ScenarioError`, whose text is one line naming the
file, the field and the problem.

Units are part of every key name (``_m_s``, ``_kmh``, ``_veh_h``, ``_veh_km`` ...);
internally everything is converted to SI (m, s, veh) by :mod:`mixflow.spec`.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

__all__ = [
    "ScenarioError",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_to_toml",
    "TRIP_LENGTH_KEYS",
]

#: the path types (alpha, beta) of Section III-B, as keys of ``trip_lengths_m``
TRIP_LENGTH_KEYS = (
    "interior_interior",  # (i, i)             ATV trips, eq. (14)
    "interior_boundary",  # (i, d_ij)          eq. (15)
    "interior_onramp",  # (i, f_iE)          ETV to on-ramp, eqs. (16)-(17)
    "boundary_interior",  # (d_ji, i)          arrivals over a boundary
    "boundary_boundary",  # (d_ki, d_ij)       passing through a region
    "boundary_onramp",  # (d_ij, f_iE)
    "offramp_interior",  # (f_Ei, i)          arrivals from an off-ramp
    "offramp_boundary",  # (f_Ei, d_ij)
)


class ScenarioError(ValueError):
    """A scenario problem: ``str(err)`` is one line ``file: field: problem``."""

    def __init__(self, source: str, field: str, problem: str):
        self.source = source
        self.field = field
        self.problem = problem
        super().__init__(f"{source}: {field}: {problem}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Unit = Annotated[float, Field(ge=0, le=1)]
Name = Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.\-]+$")]


class Meta(_Model):
    name: Name
    description: str = ""


class Simulation(_Model):
    time_step_s: Pos  # T_s
    control_step_s: Pos  # T_c
    horizon_s: Pos

    @model_validator(mode="after")
    def _multiples(self) -> Simulation:
        for key, val in (("control_step_s", self.control_step_s), ("horizon_s", self.horizon_s)):
            r = val / self.time_step_s
            if abs(r - round(r)) > 1e-9 or round(r) < 1:
                raise ValueError(f"{key} = {val} is not a positive multiple of time_step_s = {self.time_step_s}")
        return self


class Behaviour(_Model):
    logit_mu_per_min: NonNeg  # mu of eq. (32), per minute of travel time
    compliance: Unit  # epsilon of eq. (33)


class TripLengths(_Model):
    interior_interior: Pos | None = None
    interior_boundary: Pos | None = None
    interior_onramp: Pos | None = None
    boundary_interior: Pos | None = None
    boundary_boundary: Pos | None = None
    boundary_onramp: Pos | None = None
    offramp_interior: Pos | None = None
    offramp_boundary: Pos | None = None


class Region(_Model):
    name: Name
    free_flow_speed_m_s: Pos  # v_f, eq. (13)
    critical_accumulation_veh: Pos  # n_cr, eq. (13)
    xi: Pos  # eq. (13)
    gamma: Pos  # eq. (13)
    max_accumulation_veh: Pos  # n_max, eq. (19), (36)
    receiving_capacity_veh_s: Pos  # c_max, eq. (19)
    initial_accumulation_veh: NonNeg  # n_i(0)
    trip_lengths_m: TripLengths


class Boundary(_Model):
    regions: Annotated[list[Name], Field(min_length=2, max_length=2)]


class FundamentalDiagram(_Model):
    free_flow_speed_kmh: Pos
    capacity_veh_h: Pos
    jam_density_veh_km: Pos

    @model_validator(mode="after")
    def _triangle(self) -> FundamentalDiagram:
        kc = self.capacity_veh_h / self.free_flow_speed_kmh
        if self.jam_density_veh_km <= kc:
            raise ValueError(
                f"jam_density_veh_km = {self.jam_density_veh_km} must exceed the critical density "
                f"capacity/free-flow speed = {kc:.4g} veh/km"
            )
        return self


class RampDiagram(FundamentalDiagram):
    length_m: Pos


class Bottleneck(_Model):
    capacity_veh_h: Pos  # C_b, eq. (12)
    critical_density_veh_km: Pos  # K_cb, eq. (12)
    drop: Unit  # lambda, eq. (12)


class Ramp(_Model):
    region: Name
    cell: Annotated[int, Field(strict=True)]


class Expressway(_Model):
    name: Name
    cells: Annotated[int, Field(ge=1)]  # L
    cell_length_m: Pos  # L_s
    initial_density_veh_km: NonNeg
    mainline: FundamentalDiagram
    ramps: RampDiagram
    merge_bottleneck: Bottleneck | None = None
    on_ramps: list[Ramp] = []
    off_ramps: list[Ramp] = []


class Profile(_Model):
    times_s: Annotated[list[NonNeg], Field(min_length=1)]
    values: Annotated[list[NonNeg], Field(min_length=1)]


class Demand(_Model):
    origin: Name
    destination: Name
    rate_veh_s: NonNeg | None = None
    profile: Name | None = None
    times_s: list[NonNeg] | None = None
    rates_veh_s: list[NonNeg] | None = None


class FixedControl(_Model):
    perimeter: dict[str, Unit] = {}
    metering: dict[str, Unit] = {}
    guidance: dict[str, list[Unit]] = {}


class Forecast(_Model):
    """The demand the MPC's prediction model sees (Section V-B: a perfect forecast by default)."""

    kind: Annotated[str, Field(pattern=r"^(perfect|noisy)$")] = "perfect"
    bias: Annotated[float, Field(gt=-1.0)] = 0.0  # relative: 0.1 = predicts 10% more demand
    noise_cv: NonNeg = 0.0  # coefficient of variation of a multiplicative noise, per OD and step


class MPCConfig(_Model):
    """Model predictive control solved by particle swarm optimisation (Section V-B)."""

    prediction_steps: Annotated[int, Field(ge=1)] = 20  # N_p, in control steps T_c
    control_steps: Annotated[int, Field(ge=1)] = 1  # N_c, in control steps; the last move holds
    particles: Annotated[int, Field(ge=2)] = 20
    iterations: Annotated[int, Field(ge=1)] = 40
    patience: Annotated[int, Field(ge=1)] = 10  # stop after this many iterations without gain
    tolerance: NonNeg = 1e-6  # relative gain that counts as improvement
    inertia_start: Annotated[float, Field(ge=0, le=1.5)] = 0.9
    inertia_end: Annotated[float, Field(ge=0, le=1.5)] = 0.4
    cognitive: NonNeg = 1.5
    social: NonNeg = 1.5
    seed: Annotated[int, Field(ge=0)] = 2024
    search: Annotated[str, Field(pattern=r"^(joint|blocks|alternate)$")] = "blocks"  # CGC: see control/mpc.py
    terminal_cost: bool = False  # add the vehicles' expected remaining time at the horizon's end
    forecast: Forecast = Forecast()

    @model_validator(mode="after")
    def _horizons(self) -> MPCConfig:
        if self.control_steps > self.prediction_steps:
            raise ValueError("control_steps (N_c) must not exceed prediction_steps (N_p)")
        return self


class AlineaConfig(_Model):
    """ALINEA ramp metering (Papageorgiou et al. 1991), in density terms."""

    gain_m_s: Pos = 5.0  # K_R: veh/s of metered flow per veh/m of density error
    target_density_veh_km: Pos | None = None  # default: the merge bottleneck's K_cb (or the critical density)


class PerimeterConfig(_Model):
    """PI perimeter control of each boundary direction on the receiving region's accumulation."""

    setpoint: Annotated[str, Field(pattern=r"^(critical|production_peak)$")] = "production_peak"
    gain_p_per_veh: NonNeg = 4e-4  # K_P
    gain_i_per_veh: NonNeg = 4e-5  # K_I
    u_min: Unit = 0.1


class ControlConfig(_Model):
    mpc: MPCConfig = MPCConfig()
    alinea: AlineaConfig = AlineaConfig()
    perimeter: PerimeterConfig = PerimeterConfig()


class Scenario(_Model):
    meta: Meta
    simulation: Simulation
    behaviour: Behaviour
    regions: Annotated[list[Region], Field(min_length=1)]
    boundaries: list[Boundary] = []
    expressways: list[Expressway] = []
    profiles: dict[str, Profile] = {}
    demand: Annotated[list[Demand], Field(min_length=1)]
    fixed_control: FixedControl = FixedControl()
    control: ControlConfig = ControlConfig()


# --------------------------------------------------------------------------- loading


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _pydantic_problem(err: dict) -> tuple[str, str]:
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    typ = err["type"]
    if typ == "missing":
        return _loc(loc), "missing required key"
    if typ == "extra_forbidden":
        return _loc(loc), "unknown key"
    if typ == "finite_number":
        return _loc(loc), "must be a finite number (NaN or inf given)"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    inp = err.get("input")
    if typ in ("float_type", "int_type", "string_type", "list_type", "dict_type", "bool_type", "model_type"):
        msg = f"{msg} (got {type(inp).__name__} {inp!r})" if not isinstance(inp, dict) else msg
    return _loc(loc), msg


def parse_scenario(data: dict, *, source: str = "<scenario>") -> Scenario:
    """Validate a scenario given as a dict (as read from TOML); raise ScenarioError."""
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        errors = exc.errors()
        field, problem = _pydantic_problem(errors[0])
        if len(errors) > 1:
            problem += f" (and {len(errors) - 1} more problem{'s' if len(errors) > 2 else ''})"
        raise ScenarioError(source, field, problem) from None
    _check_semantics(sc, source)
    return sc


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file."""
    path = Path(path)
    src = str(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ScenarioError(src, "(file)", "no such file") from None
    except IsADirectoryError:
        raise ScenarioError(src, "(file)", "is a directory, not a scenario file") from None
    except OSError as exc:
        raise ScenarioError(src, "(file)", f"cannot read: {exc.strerror}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError:
        raise ScenarioError(src, "(file)", "not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(src, "(toml)", f"invalid TOML: {exc}") from None
    return parse_scenario(data, source=src)


def scenario_to_dict(sc: Scenario) -> dict:
    return sc.model_dump(mode="python", exclude_none=True)


def scenario_to_toml(sc: Scenario) -> str:
    import tomli_w

    return tomli_w.dumps(scenario_to_dict(sc))


# --------------------------------------------------------------------------- semantics


def _check_semantics(sc: Scenario, src: str) -> None:  # noqa: C901 - a flat list of checks
    def fail(field: str, problem: str):
        raise ScenarioError(src, field, problem)

    ts = sc.simulation.time_step_s
    names: dict[str, str] = {}
    for kind, items in (("regions", sc.regions), ("expressways", sc.expressways)):
        for i, it in enumerate(items):
            if it.name in names:
                fail(f"{kind}[{i}].name", f"name {it.name!r} already used by {names[it.name]}")
            names[it.name] = f"{kind}[{i}]"
    region_names = {r.name for r in sc.regions}

    for i, r in enumerate(sc.regions):
        f = f"regions[{i}]"
        if r.critical_accumulation_veh >= r.max_accumulation_veh:
            fail(f"{f}.critical_accumulation_veh", "must be below max_accumulation_veh")
        if r.initial_accumulation_veh > r.max_accumulation_veh:
            fail(f"{f}.initial_accumulation_veh", "exceeds max_accumulation_veh")
        if r.receiving_capacity_veh_s * ts > r.max_accumulation_veh:
            fail(f"{f}.receiving_capacity_veh_s", "times time_step_s exceeds max_accumulation_veh")
        for key in TRIP_LENGTH_KEYS:
            atl = getattr(r.trip_lengths_m, key)
            if atl is not None and r.free_flow_speed_m_s * ts > atl:
                fail(
                    f"{f}.trip_lengths_m.{key}",
                    f"{atl} m is shorter than free_flow_speed_m_s * time_step_s = "
                    f"{r.free_flow_speed_m_s * ts:g} m (a vehicle would finish in less than one step)",
                )

    seen_b = set()
    for i, b in enumerate(sc.boundaries):
        a, c = b.regions
        for k, nm in enumerate(b.regions):
            if nm not in region_names:
                fail(f"boundaries[{i}].regions[{k}]", f"unknown region {nm!r}")
        if a == c:
            fail(f"boundaries[{i}].regions", "a boundary joins two different regions")
        key = frozenset((a, c))
        if key in seen_b:
            fail(f"boundaries[{i}].regions", f"boundary {a}-{c} given twice")
        seen_b.add(key)

    for i, e in enumerate(sc.expressways):
        f = f"expressways[{i}]"
        for part, fd, length in (("mainline", e.mainline, e.cell_length_m), ("ramps", e.ramps, e.ramps.length_m)):
            vf = fd.free_flow_speed_kmh / 3.6
            kc = fd.capacity_veh_h / fd.free_flow_speed_kmh
            w = fd.capacity_veh_h / (fd.jam_density_veh_km - kc) / 3.6
            what = "cell_length_m" if part == "mainline" else "ramps.length_m"
            if vf * ts > length * (1 + 1e-12):
                fail(
                    f"{f}.{part}.free_flow_speed_kmh",
                    f"CFL violated: free-flow speed * time_step_s = {vf * ts:.4g} m exceeds {what} = {length:g} m",
                )
            if w * ts > length * (1 + 1e-12):
                fail(
                    f"{f}.{part}.jam_density_veh_km",
                    f"CFL violated: wave speed * time_step_s = {w * ts:.4g} m exceeds {what} = {length:g} m",
                )
        if e.initial_density_veh_km > e.mainline.jam_density_veh_km:
            fail(f"{f}.initial_density_veh_km", "exceeds the mainline jam density")
        if e.merge_bottleneck is not None:
            mb = e.merge_bottleneck
            if mb.capacity_veh_h > e.mainline.capacity_veh_h:
                fail(f"{f}.merge_bottleneck.capacity_veh_h", "exceeds the mainline capacity")
            if mb.critical_density_veh_km >= e.mainline.jam_density_veh_km:
                fail(f"{f}.merge_bottleneck.critical_density_veh_km", "must be below the mainline jam density")
        used_cells: dict[int, str] = {}
        for kind in ("on_ramps", "off_ramps"):
            seen_r = set()
            for j, rp in enumerate(getattr(e, kind)):
                g = f"{f}.{kind}[{j}]"
                if rp.region not in region_names:
                    fail(f"{g}.region", f"unknown region {rp.region!r}")
                if not 1 <= rp.cell <= e.cells:
                    fail(f"{g}.cell", f"cell {rp.cell} outside 1..{e.cells}")
                if rp.cell in used_cells:
                    fail(f"{g}.cell", f"cell {rp.cell} already has a ramp ({used_cells[rp.cell]}); one ramp per cell")
                used_cells[rp.cell] = f"{kind}[{j}]"
                if rp.region in seen_r:
                    fail(f"{g}.region", f"region {rp.region!r} has two {kind.replace('_', '-')[:-1]}s on {e.name}")
                seen_r.add(rp.region)
        on_cell = {rp.region: rp.cell for rp in e.on_ramps}
        for j, rp in enumerate(e.off_ramps):
            if rp.region in on_cell and rp.cell >= on_cell[rp.region]:
                fail(
                    f"{f}.off_ramps[{j}].cell",
                    f"off-ramp to {rp.region} (cell {rp.cell}) must lie upstream of {rp.region}'s on-ramp "
                    f"(cell {on_cell[rp.region]})",
                )

    horizon = sc.simulation.horizon_s
    for name, p in sc.profiles.items():
        f = f"profiles.{name}"
        if len(p.times_s) != len(p.values):
            fail(f"{f}.values", f"has {len(p.values)} entries but times_s has {len(p.times_s)}")
        _check_times(p.times_s, horizon, f"{f}.times_s", fail)

    seen_od = set()
    for i, d in enumerate(sc.demand):
        f = f"demand[{i}]"
        for key in ("origin", "destination"):
            nm = getattr(d, key)
            if nm not in names:
                fail(f"{f}.{key}", f"unknown region or expressway {nm!r}")
        if (d.origin, d.destination) in seen_od:
            fail(f"{f}", f"OD pair {d.origin} -> {d.destination} given twice")
        seen_od.add((d.origin, d.destination))
        inline = d.times_s is not None or d.rates_veh_s is not None
        shaped = d.profile is not None or d.rate_veh_s is not None
        if inline and shaped:
            fail(f, "give either times_s + rates_veh_s, or profile + rate_veh_s, not both")
        if inline:
            if d.times_s is None or d.rates_veh_s is None:
                fail(f, "times_s and rates_veh_s go together")
            if len(d.times_s) != len(d.rates_veh_s):
                fail(f"{f}.rates_veh_s", f"has {len(d.rates_veh_s)} entries but times_s has {len(d.times_s)}")
            _check_times(d.times_s, horizon, f"{f}.times_s", fail)
        elif shaped:
            if d.profile is None or d.rate_veh_s is None:
                fail(f, "profile and rate_veh_s go together")
            if d.profile not in sc.profiles:
                fail(f"{f}.profile", f"unknown profile {d.profile!r}")
        else:
            fail(f, "missing demand: give times_s + rates_veh_s, or profile + rate_veh_s")


def _check_times(times: list[float], horizon: float, field: str, fail) -> None:
    if times[0] != 0:
        fail(field, f"must start at 0 (starts at {times[0]:g})")
    for a, b in zip(times, times[1:], strict=False):
        if not b > a:
            fail(field, f"times must increase strictly ({a:g} then {b:g})")
    if times[-1] < horizon and len(times) > 0 and not math.isclose(times[-1], horizon):
        fail(field, f"ends at {times[-1]:g} s, before horizon_s = {horizon:g} s")
