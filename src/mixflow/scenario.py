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

from mixflow.errors import ScenarioError, ScenarioWarning

__all__ = [
    "ScenarioError",
    "ScenarioWarning",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_to_toml",
    "fixed_control_problems",
    "TRIP_LENGTH_KEYS",
    "RESERVED_NAMES",
    "SumoConfig",
    "sumo_config",
    "sumo_problems",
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


#: names a region or expressway cannot take: they are keys of the results (``total`` sums the columns)
RESERVED_NAMES = ("total",)
#: the most problems one error lists (a hostile file can have millions)
MAX_PROBLEMS = 25


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


#: the largest xi (n_max / n_cr)^gamma of eq. (13): the speed at n_max stays at least 1e-12 v_f
MAX_MFD_EXPONENT = 27.6
#: more cells in one expressway direction than this is not a road (50,000 km of 500 m cells)
MAX_CELLS = 100_000
#: an upper bound on counts (particles, iterations, steps) far beyond any use
MAX_COUNT = 1_000_000
#: the most vehicles one OD pair may demand over the horizon (floating point counts far beyond it)
MAX_VEHICLES = 1e12

Pos = Annotated[float, Field(gt=0)]
NonNeg = Annotated[float, Field(ge=0)]
Unit = Annotated[float, Field(ge=0, le=1)]
# Physical values, bounded far beyond any road so that the arithmetic stays finite and a wrong unit or a
# stray exponent is refused on load, naming its field (not later, as an overflow or a route search that fails)
Speed_m_s = Annotated[float, Field(ge=0.01, le=1000.0)]  # 0.036 to 3,600 km/h
Speed_kmh = Annotated[float, Field(ge=0.036, le=3600.0)]
Vehicles = Annotated[float, Field(gt=0, le=MAX_VEHICLES)]
Vehicles0 = Annotated[float, Field(ge=0, le=MAX_VEHICLES)]
Density_veh_km = Annotated[float, Field(gt=0, le=1e6)]  # one vehicle per millimetre
Density0_veh_km = Annotated[float, Field(ge=0, le=1e6)]
Flow_veh_h = Annotated[float, Field(gt=0, le=1e9)]
Flow_veh_s = Annotated[float, Field(gt=0, le=1e6)]
Length_m = Annotated[float, Field(ge=1e-3, le=1e8)]  # up to 100,000 km
Name = Annotated[
    str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.\-]+$")
]  # a label in tables and figures


class Meta(_Model):
    name: Name
    description: str = ""
    # how the case study compares its region flows with Table II: M + F (every vehicle leaving the arterial
    # network) or M alone (eqs. 14-15); a reading of the paper, used by reproduce and the demand fit
    paper_table2_flows: Annotated[str, Field(pattern=r"^(M\+F|M)$")] = "M+F"


class Simulation(_Model):
    time_step_s: Pos  # T_s
    control_step_s: Pos  # T_c
    horizon_s: Pos

    @model_validator(mode="after")
    def _multiples(self) -> Simulation:
        for key, val in (("control_step_s", self.control_step_s), ("horizon_s", self.horizon_s)):
            r = val / self.time_step_s
            if not math.isfinite(r):
                raise ValueError(
                    f"{key} / time_step_s = {val:g} / {self.time_step_s:g} is not a finite number of steps"
                )
            if abs(r - round(r)) > 1e-9 * max(1.0, r) or round(r) < 1:
                raise ValueError(f"{key} = {val} is not a positive multiple of time_step_s = {self.time_step_s}")
        if self.control_step_s > self.horizon_s:
            raise ValueError(
                f"control_step_s = {self.control_step_s:g} is longer than horizon_s = {self.horizon_s:g} "
                "(a control step lasts at most the whole run)"
            )
        return self


#: the largest logit mu (eq. 32) taken: at 1e6 per s a microsecond of travel time decides; far above, mu x t overflows
MAX_MU_PER_S = 1e6


class Behaviour(_Model):
    """Route choice (Section IV): the logit's mu in one of two units, compliance, travel-time reading."""

    logit_mu_per_min: NonNeg | None = None  # mu of eq. (32), per minute of travel time
    logit_mu_per_s: NonNeg | None = None  # ... or per second
    compliance: Unit  # epsilon of eq. (33)
    travel_time: Annotated[str, Field(pattern=r"^(instantaneous|queue_aware)$")] = "instantaneous"  # docs/model.md

    @model_validator(mode="after")
    def _one_mu(self) -> Behaviour:
        if (self.logit_mu_per_min is None) == (self.logit_mu_per_s is None):
            raise ValueError("give the logit's mu as exactly one of logit_mu_per_min and logit_mu_per_s")
        per_s = self.logit_mu_per_s if self.logit_mu_per_s is not None else self.logit_mu_per_min / 60.0
        if per_s > MAX_MU_PER_S:
            key = "logit_mu_per_s" if self.logit_mu_per_s is not None else "logit_mu_per_min"
            raise ValueError(
                f"{key}: {per_s:g} per s is more than {MAX_MU_PER_S:g} per s (= {MAX_MU_PER_S * 60:g} per min): "
                "beyond it the choice is all-or-nothing at a microsecond of travel time, and the products overflow"
            )
        return self

    @property
    def mu_per_s(self) -> float:
        return self.logit_mu_per_s if self.logit_mu_per_s is not None else self.logit_mu_per_min / 60.0

    @property
    def mu_unit(self) -> str:
        return "s" if self.logit_mu_per_s is not None else "min"

    @property
    def mu(self) -> float:
        """mu in the scenario's own unit (per ``mu_unit``)."""
        return self.logit_mu_per_s if self.logit_mu_per_s is not None else self.logit_mu_per_min

    def mu_key(self) -> str:
        return "logit_mu_per_s" if self.logit_mu_per_s is not None else "logit_mu_per_min"


class TripLengths(_Model):
    interior_interior: Length_m | None = None
    interior_boundary: Length_m | None = None
    interior_onramp: Length_m | None = None
    boundary_interior: Length_m | None = None
    boundary_boundary: Length_m | None = None
    boundary_onramp: Length_m | None = None
    offramp_interior: Length_m | None = None
    offramp_boundary: Length_m | None = None


class Region(_Model):
    name: Name
    free_flow_speed_m_s: Speed_m_s  # v_f, eq. (13)
    critical_accumulation_veh: Vehicles  # n_cr, eq. (13)
    xi: Pos  # eq. (13)
    gamma: Pos  # eq. (13)
    max_accumulation_veh: Vehicles  # n_max, eq. (19), (36)
    receiving_capacity_veh_s: Flow_veh_s  # c_max, eq. (19)
    initial_accumulation_veh: Vehicles0  # n_i(0)
    trip_lengths_m: TripLengths


class Boundary(_Model):
    regions: Annotated[list[Name], Field(min_length=2, max_length=2)]


class FundamentalDiagram(_Model):
    free_flow_speed_kmh: Speed_kmh
    capacity_veh_h: Flow_veh_h
    jam_density_veh_km: Density_veh_km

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
    length_m: Length_m


class Bottleneck(_Model):
    capacity_veh_h: Flow_veh_h  # C_b, eq. (12)
    critical_density_veh_km: Density_veh_km  # K_cb, eq. (12)
    drop: Unit  # lambda, eq. (12)


class Ramp(_Model):
    region: Name
    cell: Annotated[int, Field(strict=True)]


class Expressway(_Model):
    name: Name
    cells: Annotated[int, Field(ge=1, le=MAX_CELLS)]  # L
    cell_length_m: Length_m  # L_s
    initial_density_veh_km: Density0_veh_km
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
    times_s: Annotated[list[NonNeg], Field(min_length=1)] | None = None
    rates_veh_s: Annotated[list[NonNeg], Field(min_length=1)] | None = None


class FixedControl(_Model):
    perimeter: dict[str, Unit] = {}
    metering: dict[str, Unit] = {}
    guidance: dict[str, list[Unit]] = {}


class Forecast(_Model):
    """The demand the MPC's prediction model sees (Section V-B: a perfect forecast by default)."""

    kind: Annotated[str, Field(pattern=r"^(perfect|noisy)$")] = "perfect"
    bias: Annotated[float, Field(gt=-1.0)] = 0.0  # relative: 0.1 = predicts 10% more demand
    noise_cv: NonNeg = 0.0  # coefficient of variation of a multiplicative noise, per OD and step


class Measurement(_Model):
    """How well the MPC measures the state it starts each decision from (perfect by default)."""

    # coefficient of variation of a multiplicative noise on every measured total (region accumulations,
    # cell and ramp densities, origin queues), drawn per decision: control/estimation.noisy_observation
    noise_cv: NonNeg = 0.0


class MPCConfig(_Model):
    """Model predictive control solved by particle swarm optimisation (Section V-B)."""

    prediction_steps: Annotated[int, Field(ge=1, le=MAX_COUNT)] = 20  # N_p, in control steps T_c
    control_steps: Annotated[int, Field(ge=1, le=MAX_COUNT)] = 1  # N_c, in control steps; the last move holds
    particles: Annotated[int, Field(ge=2, le=MAX_COUNT)] = 20
    iterations: Annotated[int, Field(ge=1, le=MAX_COUNT)] = 40
    patience: Annotated[int, Field(ge=1, le=MAX_COUNT)] = 10  # stop after this many iterations without gain
    tolerance: NonNeg = 1e-6  # relative gain that counts as improvement
    inertia_start: Annotated[float, Field(ge=0, le=1.5)] = 0.9
    inertia_end: Annotated[float, Field(ge=0, le=1.5)] = 0.4
    cognitive: NonNeg = 1.5
    social: NonNeg = 1.5
    seed: Annotated[int, Field(ge=0, lt=2**63)] = 2024
    search: Annotated[str, Field(pattern=r"^(joint|blocks|alternate)$")] = "blocks"  # CGC: see control/mpc.py
    optimiser: Annotated[str, Field(pattern=r"^(pso|cmaes|de)$")] = "pso"  # control/optimisers.py
    guidance: Annotated[str, Field(pattern=r"^(od|regional)$")] = "od"  # what the MPC decides: control/guidance.py
    terminal_cost: bool = False  # add the vehicles' expected remaining time at the horizon's end
    forecast: Forecast = Forecast()
    measurement: Measurement = Measurement()

    @model_validator(mode="after")
    def _horizons(self) -> MPCConfig:
        if self.control_steps > self.prediction_steps:
            raise ValueError("control_steps (N_c) must not exceed prediction_steps (N_p)")
        if self.optimiser == "de" and self.particles < 5:
            raise ValueError("optimiser = 'de' needs particles >= 5 (scipy's differential evolution)")
        return self


class AlineaConfig(_Model):
    """ALINEA ramp metering (Papageorgiou et al. 1991), in density terms."""

    # K_R: veh/s of metered flow per veh/m of density error (above 1e4 a millionth of a vehicle per metre swings it)
    gain_m_s: Annotated[float, Field(gt=0, le=1e4)] = 5.0
    target_density_veh_km: Pos | None = None  # default: the merge bottleneck's K_cb (or the critical density)


class PerimeterConfig(_Model):
    """PI perimeter control of each boundary direction on the receiving region's accumulation."""

    setpoint: Annotated[str, Field(pattern=r"^(critical|production_peak)$")] = "production_peak"
    # K_P, K_I: above 1 per vehicle a single vehicle of error swings a gate from closed to open
    gain_p_per_veh: Annotated[float, Field(ge=0, le=1.0)] = 4e-4
    gain_i_per_veh: Annotated[float, Field(ge=0, le=1.0)] = 4e-5
    u_min: Unit = 0.1


class ControlConfig(_Model):
    mpc: MPCConfig = MPCConfig()
    alinea: AlineaConfig = AlineaConfig()
    perimeter: PerimeterConfig = PerimeterConfig()


#: the largest grid (intersections per side) a region of the SUMO network may have
MAX_SUMO_GRID = 40


class SumoRegionConfig(_Model):
    """One region's grid in the SUMO network, where it differs from ``[plant.sumo]``."""

    name: Name
    grid: Annotated[int, Field(ge=2, le=MAX_SUMO_GRID)] | None = None  # intersections per side
    spacing_m: Annotated[float, Field(ge=100, le=10_000)] | None = None  # between adjacent intersections


class SumoConfig(_Model):
    """The SUMO network built from the scenario (mixflow.plants.sumo_network); defaults: Section III-C."""

    grid: Annotated[int, Field(ge=2, le=MAX_SUMO_GRID)] = 5  # intersections per side of each region's grid
    spacing_m: Annotated[float, Field(ge=100, le=10_000)] = 500.0  # between adjacent intersections
    arterial_lanes: Annotated[int, Field(ge=1, le=6)] = 3  # each way (paper, III-C)
    arterial_speed_kmh: Annotated[float, Field(gt=0, le=130)] = 50.0
    signal_cycle_s: Annotated[float, Field(ge=10, le=600)] = 90.0  # the arterial intersections' fixed-time cycle
    boundary_length_m: Annotated[float, Field(ge=50, le=10_000)] | None = None  # default: spacing_m
    gate_cycle_s: Annotated[float, Field(ge=10, le=600)] = 60.0  # the perimeter gates' cycle
    meter_cycle_s: Annotated[float, Field(ge=2, le=600)] = 60.0  # the ramp meters' cycle
    metered_length_m: Annotated[float, Field(ge=10, le=10_000)] = 100.0  # on-ramp stretch after the meter
    lane_capacity_veh_h: Annotated[float, Field(ge=500, le=4000)] = 2000.0  # lanes = round(capacity / this)
    regions: list[SumoRegionConfig] = []
    # the travellers' route times (mixflow.plants.route_times): "instantaneous" (edges' times now), "experienced"
    # (recent trips' door-to-door times) or "sumo" (SUMO's rerouting device); the window and sample of the second,
    # the period, averaging and share of equipped drivers of the third
    route_choice: Annotated[str, Field(pattern=r"^(instantaneous|experienced|sumo)$")] = "experienced"
    experienced_window_s: Annotated[float, Field(gt=0, le=86_400)] = 600.0
    experienced_min_trips: Annotated[int, Field(ge=1, le=MAX_COUNT)] = 5
    reroute_period_s: Annotated[float, Field(ge=1, le=86_400)] = 60.0
    reroute_adaptation_s: Annotated[float, Field(ge=1, le=86_400)] = 180.0
    reroute_share: Annotated[float, Field(ge=0, le=1)] = 1.0
    # a ramp meter: "block" (one green block of eta * meter_cycle_s per cycle) or "one_per_green" (one vehicle per
    # lane per 2 s green, the cycle 3600 / (eta x the ramp's capacity per lane) bounded to [meter_min_cycle_s,
    # meter_max_cycle_s]: all green below the bound, that minimum rate above it, all red at eta = 0)
    meter: Annotated[str, Field(pattern=r"^(block|one_per_green)$")] = "one_per_green"
    meter_min_cycle_s: Annotated[float, Field(ge=2.5, le=60)] = 4.0
    meter_max_cycle_s: Annotated[float, Field(ge=2.5, le=600)] = 15.0
    # SUMO's teleports: a vehicle stuck this long jumps ahead to the next free edge of its route (-1: never);
    # actuators_hold: never a vehicle whose route still crosses a gate or meter that is not all green (it waits
    # for the green, as a driver does), so that a red gate or meter passes nobody; more than max_teleports in a
    # run fail it (None: no limit)
    time_to_teleport_s: Annotated[float, Field(ge=-1, le=86_400)] = 300.0
    actuators_hold: bool = True
    max_teleports: Annotated[int, Field(ge=0, le=MAX_COUNT)] | None = None

    @model_validator(mode="after")
    def _bounds(self) -> SumoConfig:
        if self.meter_min_cycle_s > self.meter_max_cycle_s:
            raise ValueError("meter_min_cycle_s must not exceed meter_max_cycle_s")
        if -1 < self.time_to_teleport_s < 1:
            raise ValueError("time_to_teleport_s: give -1 (no teleports) or at least 1 s")
        return self


class PlantConfig(_Model):
    sumo: SumoConfig | None = None


class RoutesConfig(_Model):
    """Which of the routes the topology allows each OD pair keeps (model/topology.py): at most ``max_per_od``,
    the fastest at free flow, none more than ``max_detour`` (relative) slower than the fastest."""

    max_per_od: Annotated[int, Field(ge=1, le=MAX_COUNT)] = 4
    max_detour: NonNeg = 1.0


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
    routes: RoutesConfig = RoutesConfig()
    plant: PlantConfig | None = None


# --------------------------------------------------------------------------- loading


def _loc(loc: tuple) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "(top level)"


def _unwrap(tp):
    """The model / list / dict inside an annotation (Annotated, Optional and unions unwrapped)."""
    import types
    import typing

    while True:
        origin = typing.get_origin(tp)
        if origin is Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) != 1:
                return tp
            tp = args[0]
        else:
            return tp


def _keys_at(loc: tuple) -> list[str]:
    """The keys the schema allows in the table at ``loc`` (for "did you mean")."""
    import typing

    tp = Scenario
    for part in loc:
        tp = _unwrap(tp)
        origin = typing.get_origin(tp)
        if origin is list and isinstance(part, int):
            tp = typing.get_args(tp)[0]
        elif origin is dict:
            tp = typing.get_args(tp)[1]
        elif isinstance(tp, type) and issubclass(tp, BaseModel) and part in tp.model_fields:
            tp = tp.model_fields[part].annotation
        else:
            return []
    tp = _unwrap(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return list(tp.model_fields)
    return []


def _did_you_mean(loc: tuple) -> str:
    import difflib

    key = str(loc[-1])
    allowed = _keys_at(loc[:-1])
    if not allowed:
        return ""
    close = [k for k in allowed if k.startswith(key) or key.startswith(k)]  # a unit or suffix left out
    if not close:
        close = difflib.get_close_matches(key, allowed, n=3, cutoff=0.6)  # a typo
    if close:
        return " (did you mean " + " or ".join(repr(k) for k in close[:3]) + "?)"
    return " (allowed: " + ", ".join(allowed) + ")"


def _pydantic_problem(err: dict) -> tuple[str, str]:
    loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
    typ = err["type"]
    if typ == "missing":
        return _loc(loc), "missing required key"
    if typ == "extra_forbidden":
        return _loc(loc), "unknown key" + _did_you_mean(loc)
    if typ == "finite_number":
        return _loc(loc), "must be a finite number (NaN or inf given)"
    msg = err["msg"]
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    inp = err.get("input")
    if typ in ("float_type", "int_type", "string_type", "list_type", "dict_type", "bool_type", "model_type"):
        if not isinstance(inp, dict | list):
            shown = repr(inp)
            msg = f"{msg} (got {type(inp).__name__} {shown if len(shown) <= 40 else shown[:37] + '...'})"
    return _loc(loc), msg


def _capped(problems: list[tuple[str, str]]) -> list[tuple[str, str]]:
    if len(problems) <= MAX_PROBLEMS:
        return problems
    return problems[: MAX_PROBLEMS - 1] + [("...", f"and {len(problems) - MAX_PROBLEMS + 1} more problems")]


def _count_points(data: dict) -> int:
    """Points of every demand profile and inline demand (before validation: anything may be there)."""
    n = 0
    profiles = data.get("profiles") if isinstance(data, dict) else None
    if isinstance(profiles, dict):
        for p in profiles.values():
            if isinstance(p, dict) and isinstance(p.get("times_s"), list):
                n += len(p["times_s"])
    demand = data.get("demand") if isinstance(data, dict) else None
    if isinstance(demand, list):
        for d in demand:
            if isinstance(d, dict) and isinstance(d.get("times_s"), list):
                n += len(d["times_s"])
    return n


def parse_scenario(data: dict, *, source: str = "<scenario>", limits=None) -> Scenario:
    """Validate a scenario given as a dict (as read from TOML); raise :class:`ScenarioError`.

    Every problem is reported at once (schema first; the checks that need a valid schema --
    names, ramps, routes, controls, size -- when it is). Warnings (:class:`ScenarioWarning`)
    go through :mod:`warnings`. ``limits`` (:class:`mixflow.limits.Limits`) bounds the size.
    """
    from mixflow.limits import Limits

    limits = limits or Limits()
    if not isinstance(data, dict):
        raise ScenarioError(source, "(top level)", "a scenario is a table of tables")
    points = _count_points(data)
    if points > limits.profile_points and not limits.allow_large:
        raise ScenarioError(
            source,
            "profiles",
            f"{points} demand points in all; the limit is {limits.profile_points} (--allow-large to load anyway)",
        )
    try:
        sc = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(source, problems=_capped([_pydantic_problem(e) for e in exc.errors()])) from None
    except RecursionError:
        raise ScenarioError(source, "(top level)", "nested too deeply") from None
    from mixflow.limits import scenario_problems

    problems = _semantic_problems(sc)
    if problems:  # what the size is without the routes (a lower bound) is worth saying too
        problems += [p for p in scenario_problems(sc, [], limits) if p not in problems]
    else:
        from mixflow.model.topology import RouteSearchTooLarge, od_routes, routes_with_demand

        try:
            routes = routes_with_demand(sc)
        except RouteSearchTooLarge as exc:
            raise ScenarioError(source, "routes", str(exc)) from None
        problems = _route_problems(sc, od_routes(routes), source) + scenario_problems(sc, routes, limits)
    if problems:
        raise ScenarioError(source, problems=_capped(problems))
    return sc


def _prescan(text: str, max_parts: int) -> tuple[int, int] | None:
    """(line, parts) of the first TOML key with more than ``max_parts`` dotted parts, or None.

    tomllib's time grows with the square of a key's parts (20,000 parts: seconds; more: minutes),
    so keys are measured first, in one linear pass: outside strings and comments, a run of
    bare-key and number characters with two or more dots, or one dot after a letter, is a key.
    Parts are counted per key, not per line: ``=``, ``,``, brackets and braces end one (an inline
    array of tables holds many short keys on one line).
    """
    import re

    token = re.compile(r"[A-Za-z0-9_\-+:.]+")
    i, n, line, dots = 0, len(text), 1, 0
    while i < n:
        c = text[i]
        if c == "\n":
            line += 1
            dots = 0
            i += 1
        elif c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
        elif c in "\"'":
            if text.startswith(c * 3, i):
                j = i + 3
                while True:
                    j = text.find(c * 3, j)
                    if j < 0:
                        return None  # unterminated: tomllib says so
                    k = j
                    while c == '"' and k > i + 3 and text[k - 1] == "\\":
                        k -= 1
                    if (j - k) % 2 == 0:
                        break
                    j += 1
                line += text.count("\n", i, j)
                dots = 0
                i = j + 3
            else:
                j = i + 1
                while j < n and text[j] != c and text[j] != "\n":
                    j += 2 if (c == '"' and text[j] == "\\") else 1
                i = j + 1
        else:
            m = token.match(text, i)
            if m is None:
                if c in "=,{}[]":
                    dots = 0  # a key ends here: the next one (an inline table's, an array's) counts from zero
                i += 1
                continue
            tok = m.group(0)
            k = tok.count(".")
            if k == 1 and (tok[0].isdigit() or tok[0] in "+-"):
                k = 0  # a float or a time
            dots += k
            if dots + 1 > max_parts:
                return line, dots + 1
            i = m.end()
    return None


def _packaged_hint(path: Path) -> str:
    """For a missing file: the scenarios that come with mixflow, which the command line takes by name."""
    try:
        import mixflow.scenarios

        names = mixflow.scenarios.names()
    except (ImportError, OSError):
        return ""
    return f" (nor a scenario that comes with mixflow: {', '.join(names)}; `mixflow scenarios` lists them)"


def _file_kind(mode: int) -> str | None:
    """What a file that is not a regular file is, in words (None for a regular file)."""
    import stat

    kinds = [
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ]
    if stat.S_ISREG(mode):
        return None
    return next((word for test, word in kinds if test(mode)), "not a regular file")


def _read_regular_file(path: Path, src: str, limits) -> bytes:
    """The bytes of a regular file of at most ``limits.file_bytes`` (unless ``allow_large``), checked before reading.

    Anything else is refused before a byte is read: a FIFO would block, a device (``/dev/zero``) never ends,
    and a large (or sparse) file would be read whole before its size were known.
    """
    import os

    too_big = (
        "{:.3g} MiB; the limit for a scenario file is "
        f"{limits.file_bytes / 2**20:.3g} MiB (--allow-large to load anyway)"
    )
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ScenarioError(src, "(file)", f"no such file{_packaged_hint(path)}") from None
    except OSError as exc:
        raise ScenarioError(src, "(file)", f"cannot read: {exc.strerror}") from None
    kind = _file_kind(st.st_mode)
    if kind is not None:
        raise ScenarioError(src, "(file)", f"is {kind}, not a scenario file (a regular file is needed)")
    if st.st_size > limits.file_bytes and not limits.allow_large:
        raise ScenarioError(src, "(file)", too_big.format(st.st_size / 2**20))
    cap = None if limits.allow_large else limits.file_bytes + 1
    try:
        # O_NONBLOCK: should the file have been replaced by a FIFO since the stat, opening it does not block
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as f:
            if _file_kind(os.fstat(f.fileno()).st_mode) is not None:
                raise ScenarioError(src, "(file)", "is not a regular file (it changed while being opened)")
            raw = f.read() if cap is None else f.read(cap)
    except FileNotFoundError:
        raise ScenarioError(src, "(file)", f"no such file{_packaged_hint(path)}") from None
    except OSError as exc:
        raise ScenarioError(src, "(file)", f"cannot read: {exc.strerror}") from None
    if cap is not None and len(raw) >= cap:
        raise ScenarioError(src, "(file)", too_big.format(len(raw) / 2**20) + " (it grew while being read)")
    return raw


def load_scenario(path: str | Path, *, limits=None) -> Scenario:
    """Read and validate a scenario TOML file (a UTF-8 byte-order mark is allowed)."""
    from mixflow.limits import Limits

    limits = limits or Limits()
    path = Path(path)
    src = str(path)
    raw = _read_regular_file(path, src, limits)
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise ScenarioError(src, "(file)", "not UTF-8 text") from None
    long_key = _prescan(text, limits.key_parts)
    if long_key is not None:
        raise ScenarioError(
            src, "(toml)", f"line {long_key[0]}: a key of more than {limits.key_parts} dotted parts ({long_key[1]}+)"
        )
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(src, "(toml)", f"invalid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(src, "(toml)", "arrays or tables nested too deeply") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        msg = str(exc).split(";")[0]
        raise ScenarioError(src, "(toml)", f"invalid value: {msg}") from None
    return parse_scenario(data, source=src, limits=limits)


def scenario_to_dict(sc: Scenario) -> dict:
    return sc.model_dump(mode="python", exclude_none=True)


def scenario_to_toml(sc: Scenario) -> str:
    import tomli_w

    return tomli_w.dumps(scenario_to_dict(sc))


# --------------------------------------------------------------------------- semantics


def _semantic_problems(sc: Scenario) -> list[tuple[str, str]]:  # noqa: C901 - a flat list of checks
    """Checks across fields that the schema cannot express; every problem, in file order."""
    out: list[tuple[str, str]] = []

    def fail(field: str, problem: str) -> None:
        out.append((field, problem))

    ts = sc.simulation.time_step_s
    names: dict[str, str] = {}
    for kind, items in (("regions", sc.regions), ("expressways", sc.expressways)):
        for i, it in enumerate(items):
            if it.name in RESERVED_NAMES:
                fail(f"{kind}[{i}].name", f"{it.name!r} is reserved (results use it for the sum of the columns)")
            if it.name in names:
                fail(f"{kind}[{i}].name", f"name {it.name!r} already used by {names[it.name]}")
            names.setdefault(it.name, f"{kind}[{i}]")
    region_names = {r.name for r in sc.regions}

    for i, r in enumerate(sc.regions):
        f = f"regions[{i}]"
        if r.critical_accumulation_veh >= r.max_accumulation_veh:
            fail(f"{f}.critical_accumulation_veh", "must be below max_accumulation_veh")
        if r.initial_accumulation_veh > r.max_accumulation_veh:
            fail(f"{f}.initial_accumulation_veh", "exceeds max_accumulation_veh")
        ratio = r.max_accumulation_veh / r.critical_accumulation_veh
        try:
            exponent = r.xi * ratio**r.gamma
        except OverflowError:
            exponent = math.inf
        if not exponent <= MAX_MFD_EXPONENT:  # eq. (13) must stay a usable speed for 0 <= n <= n_max
            fail(
                f"{f}.xi",
                f"the MFD speed at max_accumulation_veh, v_f exp(-xi (n_max/n_cr)^gamma) = v_f exp(-{exponent:.4g}), "
                f"is degenerate (it underflows, and every travel time with it): xi (n_max/n_cr)^gamma must be at most "
                f"{MAX_MFD_EXPONENT:g}, a speed at n_max of at least 1e-12 v_f; lower xi or gamma, or raise "
                "critical_accumulation_veh",
            )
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
                used_cells.setdefault(rp.cell, f"{kind}[{j}]")
                if rp.region in seen_r:
                    fail(f"{g}.region", f"region {rp.region!r} has two {kind.replace('_', '-')[:-1]}s on {e.name}")
                seen_r.add(rp.region)
        on_cell = {rp.region: rp.cell for rp in e.on_ramps if 1 <= rp.cell <= e.cells}
        for j, rp in enumerate(e.off_ramps):
            if rp.region in on_cell and on_cell[rp.region] <= rp.cell <= e.cells:
                fail(
                    f"{f}.off_ramps[{j}].cell",
                    f"off-ramp to {rp.region} (cell {rp.cell}) must lie upstream of {rp.region}'s on-ramp "
                    f"(cell {on_cell[rp.region]})",
                )

    if sc.plant is not None and sc.plant.sumo is not None:
        out += sumo_problems(sc)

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
        elif inline:
            if d.times_s is None or d.rates_veh_s is None:
                fail(f, "times_s and rates_veh_s go together")
            else:
                if len(d.times_s) != len(d.rates_veh_s):
                    fail(f"{f}.rates_veh_s", f"has {len(d.rates_veh_s)} entries but times_s has {len(d.times_s)}")
                _check_times(d.times_s, horizon, f"{f}.times_s", fail)
        elif shaped:
            if d.profile is None or d.rate_veh_s is None:
                fail(f, "profile and rate_veh_s go together")
            elif d.profile not in sc.profiles:
                fail(f"{f}.profile", f"unknown profile {d.profile!r}")
        else:
            fail(f, "missing demand: give times_s + rates_veh_s, or profile + rate_veh_s")
            continue
        peak = max(d.rates_veh_s) if inline and d.rates_veh_s else None
        if shaped and d.profile in sc.profiles and d.rate_veh_s is not None:
            peak = d.rate_veh_s * max(sc.profiles[d.profile].values)
        if peak is not None and peak * horizon > MAX_VEHICLES:
            fail(
                f,
                f"{peak:.3g} veh/s over {horizon:g} s is {peak * horizon:.3g} vehicles: more than {MAX_VEHICLES:.0e} "
                "is not a road network",
            )
    return out


def sumo_config(sc: Scenario) -> SumoConfig:
    """The scenario's ``[plant.sumo]`` table, or its defaults (Section III-C) where it has none."""
    if sc.plant is not None and sc.plant.sumo is not None:
        return sc.plant.sumo
    return SumoConfig()


def sumo_problems(sc: Scenario) -> list[tuple[str, str]]:
    """``[plant.sumo]`` against the rest: region overrides name regions, once each; room for the ramps."""
    out: list[tuple[str, str]] = []
    cfg = sumo_config(sc)
    region_names = {r.name for r in sc.regions}
    grid = {r.name: cfg.grid for r in sc.regions}
    seen: dict[str, int] = {}
    for i, rc in enumerate(cfg.regions):
        f = f"plant.sumo.regions[{i}]"
        if rc.name not in region_names:
            known = ", ".join(r.name for r in sc.regions)
            out.append((f"{f}.name", f"unknown region {rc.name!r} (regions: {known})"))
        elif rc.name in seen:
            out.append((f"{f}.name", f"region {rc.name!r} already given in plant.sumo.regions[{seen[rc.name]}]"))
        else:
            seen[rc.name] = i
            if rc.grid is not None:
                grid[rc.name] = rc.grid
    ramps = {r.name: 0 for r in sc.regions}
    for e in sc.expressways:
        for rp in [*e.on_ramps, *e.off_ramps]:
            if rp.region in ramps:
                ramps[rp.region] += 1
    for ri, r in enumerate(sc.regions):
        n = grid[r.name]
        if ramps[r.name] > n * (n - 1):
            where = f"plant.sumo.regions[{seen[r.name]}].grid" if r.name in seen else "plant.sumo.grid"
            out.append(
                (
                    where,
                    f"region {r.name!r} (regions[{ri}]) has {ramps[r.name]} ramps but a {n}x{n} grid has only "
                    f"{n * (n - 1)} east-west blocks to land them on; use a larger grid",
                )
            )
    return out


def _check_times(times: list[float], horizon: float, field: str, fail) -> None:
    """A piecewise-linear profile starts at 0, increases strictly and reaches the horizon.

    A single point is a constant rate.
    """
    import numpy as np

    t = np.asarray(times, float)
    if not t.size:  # (the schema refuses an empty list first; a list built in Python may still be one)
        fail(field, "is empty: give at least one time (a single point is a constant rate)")
        return
    if t[0] != 0:
        fail(field, f"must start at 0 (starts at {t[0]:g})")
        return
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        a, b = t[bad[0]], t[bad[0] + 1]
        fail(field, f"times must increase strictly ({a:g} then {b:g})")
        return
    if len(t) > 1 and t[-1] < horizon and not math.isclose(t[-1], horizon):
        fail(field, f"ends at {t[-1]:g} s, before horizon_s = {horizon:g} s (a single point is a constant rate)")


def _route_problems(sc: Scenario, by_od: dict, source: str) -> list[tuple[str, str]]:
    """The checks that need the routes: every OD has one, every leg its trip length; fixed controls."""
    import warnings

    from mixflow.model.topology import RegionLeg

    out: list[tuple[str, str]] = []
    ridx = {r.name: i for i, r in enumerate(sc.regions)}
    for i, d in enumerate(sc.demand):
        if (d.origin, d.destination) not in by_od:
            out.append((f"demand[{i}]", f"no route from {d.origin} to {d.destination} under the routing rules"))
    missing: dict[str, str] = {}
    used = set()
    for routes in by_od.values():
        for rt in routes:
            for leg in rt.legs:
                if isinstance(leg, RegionLeg):
                    used.add((leg.region, leg.trip_length_key))
                    ri = ridx[leg.region]
                    if getattr(sc.regions[ri].trip_lengths_m, leg.trip_length_key) is None:
                        missing.setdefault(f"regions[{ri}].trip_lengths_m.{leg.trip_length_key}", rt.label)
    out += [(field, f"missing: route {label} needs it") for field, label in missing.items()]
    out += _initial_load_problems(sc, by_od)
    for ri, r in enumerate(sc.regions):
        for key, val in r.trip_lengths_m.model_dump().items():
            if val is not None and (r.name, key) not in used:
                warnings.warn(
                    ScenarioWarning(
                        f"{source}: regions[{ri}].trip_lengths_m.{key}: given but no route with demand uses it"
                    ),
                    stacklevel=4,
                )
    out += fixed_control_problems(sc, sc.fixed_control.model_dump(), by_od, prefix="fixed_control.")
    return out


def _initial_load_problems(sc: Scenario, by_od: dict) -> list[tuple[str, str]]:
    """An initial load where no route with demand goes could not be placed: the vehicles would be lost.

    ``mixflow.model.state.initial_state`` splits a region's n_i(0) over the route legs in it and a cell's
    initial density over the routes passing the cell; with none there, the scenario is refused."""
    from mixflow.model.topology import ExpresswayLeg, RegionLeg

    in_region: set[str] = set()
    cells: dict[str, set[int]] = {}
    for routes in by_od.values():
        for rt in routes:
            for leg in rt.legs:
                if isinstance(leg, RegionLeg):
                    in_region.add(leg.region)
                elif isinstance(leg, ExpresswayLeg):
                    cells.setdefault(leg.expressway, set()).update(range(leg.entry_cell, leg.exit_cell + 1))
    out = []
    for ri, r in enumerate(sc.regions):
        if r.initial_accumulation_veh > 0 and r.name not in in_region:
            out.append(
                (
                    f"regions[{ri}].initial_accumulation_veh",
                    f"{r.initial_accumulation_veh:g} veh in {r.name}, but no route with demand passes {r.name}: "
                    "they would have nowhere to go (set it to 0, or give demand that uses the region)",
                )
            )
    for ei, e in enumerate(sc.expressways):
        empty = sorted(set(range(1, e.cells + 1)) - cells.get(e.name, set()))
        if e.initial_density_veh_km > 0 and empty:
            which = f"cells {_spans(empty)}" if len(empty) > 1 else f"cell {empty[0]}"
            out.append(
                (
                    f"expressways[{ei}].initial_density_veh_km",
                    f"no route with demand passes {which} of {e.name}: the initial vehicles there would have nowhere "
                    "to go (set it to 0, or give demand that uses those cells)",
                )
            )
    return out


def _spans(values: list[int]) -> str:
    """[1, 2, 3, 7, 9, 10] -> "1-3, 7, 9-10"."""
    parts, start = [], values[0]
    for a, b in zip(values, [*values[1:], None], strict=True):
        if b != a + 1:
            parts.append(f"{start}-{a}" if a != start else f"{a}")
            start = b
    return ", ".join(parts)


def fixed_control_problems(sc: Scenario, fc: dict, by_od: dict, *, prefix: str = "") -> list[tuple[str, str]]:
    """Problems of a ``[fixed_control]``-shaped dict: labels that exist, shares in [0, 1] that sum to 1.

    ``by_od`` maps (origin, destination) to the OD's routes in guidance order. Used for the
    scenario's table and for ``--set`` values alike.
    """
    out: list[tuple[str, str]] = []
    boundaries = [f"{x}:{z}" for b in sc.boundaries for x, z in (b.regions, b.regions[::-1])]
    onramps = [f"{rp.region}:{e.name}" for e in sc.expressways for rp in e.on_ramps]
    for kind, known, what in (("perimeter", boundaries, "boundary direction"), ("metering", onramps, "on-ramp")):
        for label, val in fc.get(kind, {}).items():
            field = f"{prefix}{kind}.{label}"
            if label not in known:
                out.append((field, f"unknown {what} (known: {', '.join(known) or 'none'})"))
            elif not (isinstance(val, int | float) and 0.0 <= val <= 1.0):
                out.append((field, f"{val!r} is outside [0, 1]"))
    for label, shares in fc.get("guidance", {}).items():
        field = f"{prefix}guidance.{label}"
        od = tuple(label.split(":", 1)) if ":" in label else None
        routes = by_od.get(od) if od else None
        if routes is None:
            out.append((field, "unknown OD pair (give ORIGIN:DESTINATION with demand)"))
            continue
        if len(routes) < 2:
            out.append((field, "this OD pair has a single route"))
            continue
        if len(shares) != len(routes):
            order = ", ".join(rt.label for rt in routes)
            out.append((field, f"give {len(routes)} route shares, in the order {order} (got {len(shares)})"))
            continue
        if any(not (0.0 <= s <= 1.0) for s in shares):
            out.append((field, f"route shares must lie in [0, 1] (got {shares})"))
        elif abs(sum(shares) - 1.0) > 1e-6:
            out.append((field, f"route shares sum to {sum(shares):g}, not 1"))
    return out
