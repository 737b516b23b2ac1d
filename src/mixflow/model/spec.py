"""The network *spec*: a scenario compiled once into index arrays (SI units).

The compiled kernel reads the spec's record tables (:class:`~mixflow.model.tables.KernelTables`, one per
index space); the numpy reference and the edges read the same numbers as the namedtuple :class:`SpecArrays`,
one read-only array per quantity, its parameters views of the tables' fields (:data:`~mixflow.model.tables.VIEWS`).
Names, routes and the column layout of recorded time series stay on :class:`NetworkSpec` for the edges
(CLI, tables, plots).

Index spaces
------------
* regions ``r``; boundary directions ``b`` (``from -> to``);
* region legs ``l``: one per (route, region it drives through); the state holds the
  route-specific accumulation ``n_i^y`` of eq. (14)-(18) per leg;
* expressway directions ``e``; mainline cells ``g`` (all directions concatenated);
  mainline classes ``c`` are local to a direction (the routes that use it);
* on-ramps ``o`` and off-ramps ``f``, each with local classes;
* routes ``y``; OD pairs ``d`` with their alternative routes.

The control vector of one step is ``[u_b ..., eta_o ..., g ...]``: perimeter rates,
metering rates and guidance variables, each in [0, 1]. An OD with ``m`` alternatives
has ``m - 1`` guidance variables, mapped to route shares by stick breaking
(share_1 = g_1, share_2 = (1 - g_1) g_2, ..., the last takes the rest); for two
alternatives the variable is the paper's theta-hat of the first (shorter) route.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from mixflow.model.spec_parts import (
    F64,
    I64,
    LEG_END_BOUNDARY,
    LEG_END_COMPLETE,
    LEG_END_ONRAMP,
    VEH_KM,
    build_boundaries,
    build_expressways,
    build_od_pairs,
    build_regions,
    build_routes,
    build_slots,
    demand_matrix,
    read_only,
    select_routes,
)
from mixflow.model.tables import KernelTables, build_tables, views
from mixflow.model.topology import Route
from mixflow.scenario import Scenario

__all__ = ["NetworkSpec", "SpecArrays", "compile_spec", "LEG_END_COMPLETE", "LEG_END_BOUNDARY", "LEG_END_ONRAMP"]


_FIELDS = (
    # scalars
    "ts",
    "tt_queue_aware",  # 1: region legs' travel times see what their exits hold back (docs/model.md)
    # regions [r]
    "r_vf",  # v_f, eq. (13)
    "r_ncr",  # n_cr, eq. (13)
    "r_xi",  # xi, eq. (13)
    "r_gamma",  # gamma, eq. (13)
    "r_trap",  # 1: the region's MFD is the trapezoid (equations.trapezoid_speed) instead of eq. (13); 0: eq. (13)
    "r_n2",  # the trapezoid's flat top ends at n_2 (0 for eq. (13))
    "r_njam",  # the trapezoid's production falls to 0 at n_jam (0 for eq. (13))
    "r_nmax",  # n_max, eqs. (19), (36)
    "r_cmax",  # c_max, eq. (19): the receiving capacity (veh/s)
    # region legs [l]; the legs of a route are consecutive, in driving order
    "leg_region",
    "leg_route",
    "leg_atl",  # ATL of the leg's path type (alpha, beta), m
    "leg_inv_atl",  # 1 / ATL
    "leg_end",  # LEG_END_COMPLETE (the trip ends), LEG_END_BOUNDARY or LEG_END_ONRAMP
    "leg_exit",  # the boundary direction b or on-ramp o the leg leaves by (per leg_end); -1: none
    "leg_next",  # after a boundary: the next region leg of the route; -1 otherwise
    "leg_onramp_cls",  # after an on-ramp: the route's class j on that on-ramp; -1 otherwise
    # boundary directions [b]
    "b_from",
    "b_to",
    # expressway directions [e]; their cells are e_first .. e_last, consecutive
    "e_first",
    "e_last",
    "e_ls",  # L_s, cell length (m)
    "e_vf1",  # mainline V_f1, C_1, K_j1, w_1 (SI)
    "e_c1",
    "e_kj1",
    "e_w1",
    "e_vf2",  # ramps V_f2, C_2, K_j2, w_2
    "e_c2",
    "e_kj2",
    "e_w2",
    "e_lr",  # ramp cell length (m)
    "e_bn",  # 1: its on-ramp cells are merge bottlenecks, eq. (12)
    "e_cb",  # C_b, K_cb, lambda of eq. (12)
    "e_kcb",
    "e_lam",
    "e_ncls",  # mainline classes (routes using the direction)
    "e_orig_route0",  # the routes that start at its upstream end: e_orig_route0 .. e_orig_route1 - 1
    "e_orig_route1",
    # mainline cells [g]
    "g_exp",
    "g_onramp",  # the on-ramp o merging into the cell, or -1
    "g_offramp",  # the off-ramp f diverging from the cell, or -1
    "g_cls_exits",  # [g, c] 1 where class c leaves the mainline at the cell's off-ramp
    # sparse slots [s]: one per (cell, class) a route can occupy, sorted by cell
    "s_cell",
    "s_cls",
    "s_next",  # the slot of the same class in the next cell, or -1 (leaves: downstream end or off-ramp)
    "s_offramp_cls",  # the class on the cell's off-ramp that the slot's vehicles join, or -1 (they go on)
    "g_slot0",  # the slots of cell g: g_slot0 .. g_slot1 - 1
    "g_slot1",
    "y_first_slot",  # the slot a route starting upstream enters, or -1
    "o_cls_slot",  # [o, j] the mainline slot an on-ramp class merges into
    # mainline classes [e, c]
    "c_route",
    "c_offramp_cls",  # the class on the off-ramp it leaves by, or -1
    # on-ramps and their classes [o, j]
    "o_exp",
    "o_cell",
    "o_region",
    "o_ncls",
    "o_cls_main",
    # off-ramps and their classes [f, j]
    "f_exp",
    "f_cell",
    "f_region",
    "f_ncls",
    "f_cls_leg",  # [f, j] the region leg an off-ramp class joins
    # routes [y]; the routes of an OD pair are consecutive
    "y_first_leg",
    "y_origin_exp",
    "y_first_cls",
    "y_origin_node",
    "y_nlegs",
    "y_legs",  # [y, j] its region legs, padded with -1
    "y_leg0",  # its region legs are y_leg0 .. y_leg0 + y_nlegs - 1 (the rows of y_legs, unpadded)
    "y_exp",  # its expressway leg: direction, first and last cell, on- and off-ramp (-1: none)
    "y_exp_a",
    "y_exp_b",
    "y_onramp",
    "y_offramp",
    # OD pairs [d]
    "d_nroutes",
    "d_routes",  # [d, j] its routes, padded with -1
    "d_route0",  # its routes are d_route0 .. d_route0 + d_nroutes - 1 (the rows of d_routes, unpadded)
    "d_goff",  # where its m - 1 guidance variables start within the guidance block; -1: m = 1
    # control layout: [u_b ..., eta_o ..., g ...]
    "n_ctrl",
    "ctrl_u_start",  # the perimeter rates u_b
    "ctrl_eta_start",  # the metering rates eta_o
    "ctrl_g_start",  # the guidance variables
)
SpecArrays = namedtuple("SpecArrays", _FIELDS)


@dataclass(frozen=True, eq=False)
class NetworkSpec:
    """Immutable compiled network. ``tables`` is what the compiled kernel reads, ``arrays`` what the numpy
    reference reads (its parameters views of ``tables``)."""

    arrays: SpecArrays
    tables: KernelTables = field(repr=False, compare=False)
    scenario: Scenario
    region_names: tuple[str, ...]
    expressway_names: tuple[str, ...]
    boundary_labels: tuple[str, ...]  # "SR1:SR2" = from SR1 to SR2
    onramp_labels: tuple[str, ...]  # "SR1:E12"
    offramp_labels: tuple[str, ...]  # "E12:SR2"
    routes: tuple[Route, ...]
    od_pairs: tuple[tuple[str, str], ...]
    od_route_index: tuple[tuple[int, ...], ...]
    origin_nodes: tuple[str, ...]
    guidance_labels: tuple[str, ...]  # "SR1:SR2[1]" = guidance variable 1 of OD SR1 -> SR2
    demand: np.ndarray  # [n_steps, n_od] veh/s, mean over each step
    n_steps: int
    steps_per_control: int
    mu_per_s: float
    compliance: float
    initial: dict = field(repr=False)

    @property
    def n_controls(self) -> int:
        return int(self.arrays.n_ctrl)

    @property
    def n_control_steps(self) -> int:
        return -(-self.n_steps // self.steps_per_control)

    @property
    def control_labels(self) -> tuple[str, ...]:
        return (
            tuple(f"u[{b}]" for b in self.boundary_labels)
            + tuple(f"eta[{o}]" for o in self.onramp_labels)
            + tuple(f"g[{g}]" for g in self.guidance_labels)
        )

    def control_slices(self) -> dict[str, slice]:
        a = self.arrays
        return {
            "perimeter": slice(int(a.ctrl_u_start), int(a.ctrl_eta_start)),
            "metering": slice(int(a.ctrl_eta_start), int(a.ctrl_g_start)),
            "guidance": slice(int(a.ctrl_g_start), int(a.n_ctrl)),
        }


def compile_spec(sc, *, source: str = "<scenario>") -> NetworkSpec:
    """Compile a validated scenario into a :class:`NetworkSpec`, element by element.

    ``sc`` is a :class:`~mixflow.scenario.Scenario`, or what :func:`~mixflow.scenario.load_scenario` reads (a path)
    or :func:`~mixflow.scenario.parse_scenario` takes (a dict), validated on the way."""
    import os

    from mixflow.scenario import load_scenario, parse_scenario

    if isinstance(sc, str | os.PathLike):
        source = source if source != "<scenario>" else str(sc)
        sc = load_scenario(sc)
    elif isinstance(sc, dict):
        sc = parse_scenario(sc, source=source)
    elif not isinstance(sc, Scenario):
        raise TypeError(
            f"compile_spec: expected a Scenario, a path to a scenario file or a dict, got {type(sc).__name__}"
        )
    ts = sc.simulation.time_step_s
    regions = build_regions(sc)
    boundaries = build_boundaries(sc, regions)
    exps = build_expressways(sc, regions)
    od_pairs, routes, od_route_index = select_routes(sc, source)
    layout = build_routes(sc, routes, regions, boundaries, exps, source)
    slots = build_slots(exps, layout)
    ods = build_od_pairs(od_pairs, od_route_index, len(boundaries.labels), len(exps.onramp_labels))
    scalars = dict(ts=read_only(ts, F64), tt_queue_aware=read_only(sc.behaviour.travel_time == "queue_aware", I64))
    fields = {**scalars, **regions.fields, **boundaries.fields, **exps.fields, **layout.fields(), **slots, **ods.fields}
    tables = build_tables(SimpleNamespace(**fields))
    arrays = SpecArrays(**(fields | views(tables)))  # one copy of each parameter: the tables'

    n_steps = round(sc.simulation.horizon_s / ts)
    dem = demand_matrix(sc, od_pairs, n_steps, ts)
    dem.setflags(write=False)
    initial = {
        "region_veh": np.array([r.initial_accumulation_veh for r in sc.regions], float),
        "density_veh_m": np.array([e.initial_density_veh_km * VEH_KM for e in sc.expressways], float),
    }
    return NetworkSpec(
        arrays=arrays,
        tables=tables,
        scenario=sc,
        region_names=tuple(regions.names),
        expressway_names=tuple(exps.names),
        boundary_labels=tuple(boundaries.labels),
        onramp_labels=tuple(exps.onramp_labels),
        offramp_labels=tuple(exps.offramp_labels),
        routes=tuple(routes),
        od_pairs=tuple(od_pairs),
        od_route_index=od_route_index,
        origin_nodes=tuple(layout.origin_nodes),
        guidance_labels=tuple(ods.guidance_labels),
        demand=dem,
        n_steps=n_steps,
        steps_per_control=round(sc.simulation.control_step_s / ts),
        mu_per_s=sc.behaviour.mu_per_s,
        compliance=sc.behaviour.compliance,
        initial=initial,
    )
