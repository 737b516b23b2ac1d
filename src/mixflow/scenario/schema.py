"""The scenario schema: pydantic models of every table and key, with their bounds and units."""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, model_validator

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
    # "exponential": eq. (13), v_f exp(-xi (n/n_cr)^gamma); "trapezoid": production min(v_f n, v_f n_cr,
    # v_f n_cr (n_jam - n)/(n_jam - n_2)), a flat top from n_cr to plateau_end_veh, zero at jam_accumulation_veh
    mfd_shape: Annotated[str, Field(pattern=r"^(exponential|trapezoid)$")] = "exponential"
    critical_accumulation_veh: Vehicles  # n_cr, eq. (13); the trapezoid's flat top starts there
    xi: Pos | None = None  # eq. (13); only there
    gamma: Pos | None = None  # eq. (13); only there
    plateau_end_veh: Vehicles | None = None  # n_2: the trapezoid's flat top ends there; only there
    jam_accumulation_veh: Vehicles | None = None  # n_jam: the trapezoid's production falls to 0 there; only there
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
    optimiser: Annotated[str, Field(pattern=r"^(pso|cmaes|de)$")] = "pso"  # mixflow.control.optim
    guidance: Annotated[str, Field(pattern=r"^(od|regional)$")] = "od"  # what the MPC decides: control/guidance.py
    terminal_cost: bool = False  # add the vehicles' expected remaining time at the horizon's end
    # a deadband: the least relative gain in predicted TTS, of the decision over doing nothing, for which the MPC
    # acts; below it, it does nothing (a model that cannot tell small differences apart should not act on them)
    min_gain: Annotated[float, Field(ge=0, lt=1)] = 0.0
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
    # queue override: a meter whose ramp holds more than this share of its jam density is opened (eta = 1) and
    # ALINEA resumes from the ramp's capacity once it has emptied below it; None (the default): ALINEA alone
    queue_override: Annotated[float, Field(gt=0, le=1)] | None = None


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
    """The SUMO network built from the scenario (mixflow.plants.sumo.network); defaults: Section III-C."""

    grid: Annotated[int, Field(ge=2, le=MAX_SUMO_GRID)] = 5  # intersections per side of each region's grid
    spacing_m: Annotated[float, Field(ge=100, le=10_000)] = 500.0  # between adjacent intersections
    arterial_lanes: Annotated[int, Field(ge=1, le=6)] = 3  # each way (paper, III-C)
    arterial_speed_kmh: Annotated[float, Field(gt=0, le=130)] = 50.0
    signal_cycle_s: Annotated[float, Field(ge=10, le=600)] = 90.0  # the arterial intersections' fixed-time cycle
    # the intersections' signals: "fixed" (netconvert's fixed-time plan) or "actuated" (its gap-out control, the
    # cycle a maximum); phases "opposites" (opposing approaches together, lefts yielding) or "incoming" (each
    # approach alone: no left yields to oncoming traffic); offsets "none" or "alternate" (half a cycle at every
    # other intersection, a green wave at 2 x spacing / cycle)
    signals: Annotated[str, Field(pattern=r"^(fixed|actuated)$")] = "fixed"
    signal_phases: Annotated[str, Field(pattern=r"^(opposites|incoming)$")] = "opposites"
    signal_offsets: Annotated[str, Field(pattern=r"^(none|alternate)$")] = "none"
    boundary_length_m: Annotated[float, Field(ge=50, le=10_000)] | None = None  # default: spacing_m
    gate_cycle_s: Annotated[float, Field(ge=10, le=600)] = 60.0  # the perimeter gates' cycle
    meter_cycle_s: Annotated[float, Field(ge=2, le=600)] = 60.0  # the ramp meters' cycle
    metered_length_m: Annotated[float, Field(ge=10, le=10_000)] = 100.0  # on-ramp stretch after the meter
    lane_capacity_veh_h: Annotated[float, Field(ge=500, le=4000)] = 2000.0  # lanes = round(capacity / this)
    # a trip that starts and ends in the same region ends on a street whose middle lies within this Manhattan
    # distance of its start's middle (None: on any street of the region): a design lever for the trip lengths
    trip_radius_m: Annotated[float, Field(ge=100, le=100_000)] | None = None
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
    # with route_choice "sumo", a traveller who follows guidance: "via" (SUMO's rerouting device too, held to the
    # guided route by its boundary links and ramps as via edges: it navigates the streets, not the route) or
    # "fixed" (no device: the street path built at departure)
    guided_route: Annotated[str, Field(pattern=r"^(via|fixed)$")] = "via"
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
