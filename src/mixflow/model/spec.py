"""The network *spec*: a scenario compiled once into index arrays (SI units).

Everything the step functions need is here, as read-only numpy arrays gathered in the
namedtuple :class:`SpecArrays` (which numba accepts as one argument). Names, routes and
the column layout of recorded time series stay on :class:`NetworkSpec` for the edges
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

import numpy as np

from mixflow.model.topology import ExpresswayLeg, RegionLeg, Route, enumerate_routes, od_routes
from mixflow.scenario import Scenario, ScenarioError

__all__ = ["NetworkSpec", "SpecArrays", "compile_spec"]

KMH = 1 / 3.6
VEH_H = 1 / 3600.0
VEH_KM = 1 / 1000.0

LEG_END_COMPLETE, LEG_END_BOUNDARY, LEG_END_ONRAMP = 0, 1, 2  # how a region leg ends: its ``leg_end``

_FIELDS = (
    # scalars
    "ts",
    "tt_queue_aware",  # 1: region legs' travel times see what their exits hold back (docs/model.md)
    # regions [r]
    "r_vf",  # v_f, eq. (13)
    "r_ncr",  # n_cr, eq. (13)
    "r_xi",  # xi, eq. (13)
    "r_gamma",  # gamma, eq. (13)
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
    """Immutable compiled network. ``arrays`` is what the step functions read."""

    arrays: SpecArrays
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


def _ro(x, dtype):
    if np.ndim(x) == 0:  # scalars stay Python numbers (numba reads them as such)
        return float(x) if dtype is np.float64 else int(x)
    arr = np.ascontiguousarray(np.asarray(x, dtype=dtype))
    arr.setflags(write=False)
    return arr


def _pad(rows, width, fill, dtype):
    out = np.full((len(rows), max(width, 1)), fill, dtype=dtype)
    for i, row in enumerate(rows):
        out[i, : len(row)] = row
    return out


def _antiderivative(times, values, x):
    """The integral from 0 to ``x`` (array) of the piecewise-linear function (times, values).

    The function is held constant past its last point (a single point is a constant);
    ``times`` start at 0 and increase (checked on load). Exact, in O(n + len(x) log n).
    """
    t = np.asarray(times, float)
    v = np.asarray(values, float)
    x = np.asarray(x, float)
    if len(t) == 1:
        return v[0] * x
    F = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(t))])
    i = np.clip(np.searchsorted(t, x, side="right") - 1, 0, len(t) - 1)
    dx = x - t[i]
    last = i == len(t) - 1
    j = np.minimum(i + 1, len(t) - 1)
    slope = np.where(last, 0.0, (v[j] - v[i]) / np.where(last, 1.0, t[j] - t[i]))
    return F[i] + v[i] * dx + 0.5 * slope * dx * dx


def demand_matrix(sc: Scenario, od_pairs, n_steps: int, ts: float) -> np.ndarray:
    """[n_steps, n_od] veh/s: each OD's rate averaged over every step (exactly, for linear pieces)."""
    dem = np.zeros((n_steps, len(od_pairs)))
    index = {od: i for i, od in enumerate(od_pairs)}
    edges = np.arange(n_steps + 1) * ts
    for d in sc.demand:
        i = index[(d.origin, d.destination)]
        if d.times_s is not None:
            times, vals = d.times_s, d.rates_veh_s
        else:
            prof = sc.profiles[d.profile]
            times, vals = prof.times_s, np.asarray(prof.values, float) * d.rate_veh_s
        dem[:, i] = np.diff(_antiderivative(times, vals, edges)) / ts
    return np.maximum(dem, 0.0)


# ----------------------------------------------------------------------------------------------
# compile_spec, element by element: each builder returns its part, compile_spec assembles them.

F64, I64 = np.float64, np.int64


@dataclass
class _Regions:
    names: list[str]
    index: dict[str, int]
    fields: dict


def _build_regions(sc: Scenario) -> _Regions:
    """Regions: the MFD of eq. (13) and the limits of eq. (19)."""
    R = sc.regions
    return _Regions(
        names=[r.name for r in R],
        index={r.name: i for i, r in enumerate(R)},
        fields=dict(
            r_vf=_ro([r.free_flow_speed_m_s for r in R], F64),
            r_ncr=_ro([r.critical_accumulation_veh for r in R], F64),
            r_xi=_ro([r.xi for r in R], F64),
            r_gamma=_ro([r.gamma for r in R], F64),
            r_nmax=_ro([r.max_accumulation_veh for r in R], F64),
            r_cmax=_ro([r.receiving_capacity_veh_s for r in R], F64),
        ),
    )


@dataclass
class _Boundaries:
    labels: list[str]  # "SR1:SR2" = from SR1 to SR2
    index: dict[tuple[str, str], int]  # (from, to) -> b
    fields: dict


def _build_boundaries(sc: Scenario, regions: _Regions) -> _Boundaries:
    """Boundary directions: each boundary in both directions, ``from -> to``."""
    labels, pairs = [], []
    for bd in sc.boundaries:
        a, c = bd.regions
        for x, z in ((a, c), (c, a)):
            labels.append(f"{x}:{z}")
            pairs.append((x, z))
    return _Boundaries(
        labels=labels,
        index={p: i for i, p in enumerate(pairs)},
        fields=dict(
            b_from=_ro([regions.index[x] for x, _ in pairs], I64),
            b_to=_ro([regions.index[z] for _, z in pairs], I64),
        ),
    )


def _triangle(fd) -> tuple[float, float, float, float]:
    """(V_f, C, K_j, w) in SI of a triangular fundamental diagram."""
    vf = fd.free_flow_speed_kmh * KMH
    c = fd.capacity_veh_h * VEH_H
    kj = fd.jam_density_veh_km * VEH_KM
    return vf, c, kj, c / (kj - c / vf)


@dataclass
class _Expressways:
    names: list[str]
    index: dict[str, int]
    onramp_labels: list[str]  # "SR1:E12"
    offramp_labels: list[str]  # "E12:SR2"
    onramp_index: dict[tuple[str, str], int]  # (region, expressway) -> o
    offramp_index: dict[tuple[str, str], int]  # (expressway, region) -> f
    fields: dict


def _build_expressways(sc: Scenario, regions: _Regions) -> _Expressways:
    """Expressway directions: their fundamental diagrams, cells (all directions concatenated) and ramps."""
    E = sc.expressways
    e_first, e_last, g_exp, g_onramp, g_offramp = [], [], [], [], []
    on, off = [], []  # (direction, cell, region name)
    for ei, e in enumerate(E):
        first = len(g_exp)
        e_first.append(first)
        e_last.append(first + e.cells - 1)
        g_exp += [ei] * e.cells
        g_onramp += [-1] * e.cells
        g_offramp += [-1] * e.cells
        for rp in e.on_ramps:
            g_onramp[first + rp.cell - 1] = len(on)
            on.append((ei, first + rp.cell - 1, rp.region))
        for rp in e.off_ramps:
            g_offramp[first + rp.cell - 1] = len(off)
            off.append((ei, first + rp.cell - 1, rp.region))
    main = [_triangle(e.mainline) for e in E]
    ramp = [_triangle(e.ramps) for e in E]
    bn = [e.merge_bottleneck for e in E]
    fields = dict(
        e_first=_ro(e_first, I64),
        e_last=_ro(e_last, I64),
        e_ls=_ro([e.cell_length_m for e in E], F64),
        e_lr=_ro([e.ramps.length_m for e in E], F64),
        e_bn=_ro([b is not None for b in bn], I64),
        e_cb=_ro([b.capacity_veh_h * VEH_H if b else 0.0 for b in bn], F64),
        e_kcb=_ro([b.critical_density_veh_km * VEH_KM if b else 0.0 for b in bn], F64),
        e_lam=_ro([b.drop if b else 0.0 for b in bn], F64),
        g_exp=_ro(g_exp, I64),
        g_onramp=_ro(g_onramp, I64),
        g_offramp=_ro(g_offramp, I64),
        o_exp=_ro([x[0] for x in on], I64),
        o_cell=_ro([x[1] for x in on], I64),
        o_region=_ro([regions.index[x[2]] for x in on], I64),
        f_exp=_ro([x[0] for x in off], I64),
        f_cell=_ro([x[1] for x in off], I64),
        f_region=_ro([regions.index[x[2]] for x in off], I64),
    )
    for i, key in enumerate(("vf", "c", "kj", "w")):
        fields[f"e_{key}1"] = _ro([m[i] for m in main], F64)
        fields[f"e_{key}2"] = _ro([r[i] for r in ramp], F64)
    return _Expressways(
        names=[e.name for e in E],
        index={e.name: i for i, e in enumerate(E)},
        onramp_labels=[f"{r}:{E[ei].name}" for ei, _, r in on],
        offramp_labels=[f"{E[ei].name}:{r}" for ei, _, r in off],
        onramp_index={(r, E[ei].name): o for o, (ei, _, r) in enumerate(on)},
        offramp_index={(E[ei].name, r): f for f, (ei, _, r) in enumerate(off)},
        fields=fields,
    )


def _select_routes(sc: Scenario, source: str) -> tuple[list, list[Route], tuple]:
    """The OD pairs with demand (in node order) and their routes, consecutive per OD pair."""
    by_od = od_routes(enumerate_routes(sc))
    for i, d in enumerate(sc.demand):
        if (d.origin, d.destination) not in by_od:
            raise ScenarioError(
                source, f"demand[{i}]", f"no route from {d.origin} to {d.destination} under the routing rules"
            )
    node_order = {n: i for i, n in enumerate([r.name for r in sc.regions] + [e.name for e in sc.expressways])}
    od_pairs = sorted(
        {(d.origin, d.destination) for d in sc.demand}, key=lambda od: (node_order[od[0]], node_order[od[1]])
    )
    routes = [rt for od in od_pairs for rt in by_od[od]]
    yidx = {rt.nodes: i for i, rt in enumerate(routes)}
    od_route_index = tuple(tuple(yidx[rt.nodes] for rt in by_od[od]) for od in od_pairs)
    return od_pairs, routes, od_route_index


class _RouteLayout:
    """Region legs and expressway classes, filled route by route (:func:`_build_routes`)."""

    def __init__(self, sc: Scenario, source: str, regions: _Regions, boundaries: _Boundaries, exps: _Expressways):
        self.sc, self.source, self.regions, self.boundaries, self.exps = sc, source, regions, boundaries, exps
        ne, no, nf = len(exps.names), len(exps.onramp_labels), len(exps.offramp_labels)
        # region legs [l]
        self.leg_region, self.leg_route, self.leg_atl, self.leg_end, self.leg_exit = [], [], [], [], []
        self.leg_next, self.leg_onramp_cls = [], []
        # classes
        self.main_cls = [[] for _ in range(ne)]  # [e][c] the route of each mainline class
        self.main_exit_off = [[] for _ in range(ne)]  # [e][c] the off-ramp it leaves by (-1: downstream end)
        self.off_local = [[] for _ in range(ne)]  # [e][c] its class on that off-ramp (-1: none)
        self.on_cls = [[] for _ in range(no)]  # [o][j] the mainline class of each on-ramp class
        self.off_cls = [[] for _ in range(nf)]  # [f][j] the region leg each off-ramp class joins
        # routes [y]
        self.origin_nodes: list[str] = []
        self.y_origin_node, self.y_first_leg, self.y_first_cls, self.y_origin_exp = [], [], [], []
        self.y_leg0, self.y_nlegs = [], []
        self.y_exp_leg = []  # (direction, first cell, last cell, on-ramp, off-ramp), -1 where none

    def add_route(self, y: int, rt: Route) -> None:
        """Append route ``y``'s legs and classes; ``link`` carries a leg's connection to the next one."""
        if rt.origin not in self.origin_nodes:
            self.origin_nodes.append(rt.origin)
        self.y_origin_node.append(self.origin_nodes.index(rt.origin))
        self.y_leg0.append(len(self.leg_region))
        exp_leg, first_leg, first_cls = (-1, -1, -1, -1, -1), -1, -1
        link = None  # ("leg", l): over a boundary into the next leg; ("onramp", l); ("offramp", f)
        for li, leg in enumerate(rt.legs):
            if isinstance(leg, RegionLeg):
                lg = self._region_leg(y, rt, leg, link)
                if li == 0:
                    first_leg = lg
                link = ("leg", lg) if leg.end == "boundary" else ("onramp", lg) if leg.end == "onramp" else None
            else:
                assert isinstance(leg, ExpresswayLeg)
                exp_leg, c, link = self._expressway_leg(y, rt.legs[li - 1] if li else None, leg, link)
                if li == 0:
                    first_cls = c
        self.y_first_leg.append(first_leg)
        self.y_first_cls.append(first_cls)
        self.y_origin_exp.append(exp_leg[0] if first_cls >= 0 else -1)
        self.y_nlegs.append(len(self.leg_region) - self.y_leg0[-1])
        self.y_exp_leg.append(exp_leg)

    def _region_leg(self, y: int, rt: Route, leg: RegionLeg, link) -> int:
        ri = self.regions.index[leg.region]
        atl = getattr(self.sc.regions[ri].trip_lengths_m, leg.trip_length_key)
        if atl is None:
            raise ScenarioError(
                self.source,
                f"regions[{ri}].trip_lengths_m.{leg.trip_length_key}",
                f"missing: route {rt.label} needs it",
            )
        lg = len(self.leg_region)
        if leg.end == "interior":
            end, exit_ = LEG_END_COMPLETE, -1
        elif leg.end == "boundary":
            end, exit_ = LEG_END_BOUNDARY, self.boundaries.index[(leg.region, leg.end_ref)]
        else:
            end, exit_ = LEG_END_ONRAMP, self.exps.onramp_index[(leg.region, leg.end_ref)]
        self.leg_region.append(ri)
        self.leg_route.append(y)
        self.leg_atl.append(atl)
        self.leg_end.append(end)
        self.leg_exit.append(exit_)
        self.leg_next.append(-1)
        self.leg_onramp_cls.append(-1)
        if link is not None and link[0] == "leg":  # over a boundary from the previous leg
            self.leg_next[link[1]] = lg
        elif link is not None and link[0] == "offramp":  # from an off-ramp: its class joins this leg
            self.off_cls[link[1]].append(lg)
        return lg

    def _expressway_leg(self, y: int, prev: RegionLeg | None, leg: ExpresswayLeg, link):
        X = self.exps
        ei = X.index[leg.expressway]
        c = len(self.main_cls[ei])
        self.main_cls[ei].append(y)
        first = int(X.fields["e_first"][ei])
        o = X.onramp_index[(prev.region, leg.expressway)] if leg.from_onramp else -1
        f = X.offramp_index[(leg.expressway, leg.exit_region)] if leg.to_offramp else -1
        if o >= 0:  # the previous leg feeds this on-ramp class
            self.leg_onramp_cls[link[1]] = len(self.on_cls[o])
            self.on_cls[o].append(c)
        self.main_exit_off[ei].append(f)
        self.off_local[ei].append(len(self.off_cls[f]) if f >= 0 else -1)  # the class the next leg will join
        exp_leg = (ei, first + leg.entry_cell - 1, first + leg.exit_cell - 1, o, f)
        return exp_leg, c, (("offramp", f) if f >= 0 else None)

    def origin_routes(self, e: int) -> tuple[int, int]:
        """The routes starting at the upstream end of direction ``e``: ``y0 .. y1 - 1`` (consecutive, as
        the OD pairs are sorted by origin)."""
        ys = [y for y, oe in enumerate(self.y_origin_exp) if oe == e]
        if not ys:
            return 0, 0
        assert ys == list(range(ys[0], ys[-1] + 1))
        return ys[0], ys[-1] + 1

    def fields(self) -> dict:
        cls_width = max([len(c) for c in self.main_cls] + [1])  # the mainline classes of the widest direction
        exp_leg = np.array(self.y_exp_leg, dtype=I64).reshape(-1, 5)
        orig = [self.origin_routes(e) for e in range(len(self.main_cls))]
        y_legs = [list(range(a, a + m)) for a, m in zip(self.y_leg0, self.y_nlegs, strict=True)]
        return dict(
            leg_region=_ro(self.leg_region, I64),
            leg_route=_ro(self.leg_route, I64),
            leg_atl=_ro(self.leg_atl, F64),
            leg_inv_atl=_ro(1.0 / np.asarray(self.leg_atl, float), F64),
            leg_end=_ro(self.leg_end, I64),
            leg_exit=_ro(self.leg_exit, I64),
            leg_next=_ro(self.leg_next, I64),
            leg_onramp_cls=_ro(self.leg_onramp_cls, I64),
            e_ncls=_ro([len(c) for c in self.main_cls], I64),
            e_orig_route0=_ro([o[0] for o in orig], I64),
            e_orig_route1=_ro([o[1] for o in orig], I64),
            c_route=_ro(_pad(self.main_cls, cls_width, -1, I64), I64),
            c_offramp_cls=_ro(_pad(self.off_local, cls_width, -1, I64), I64),
            o_ncls=_ro([len(c) for c in self.on_cls], I64),
            o_cls_main=_ro(_pad(self.on_cls, max([len(c) for c in self.on_cls] + [1]), -1, I64), I64),
            f_ncls=_ro([len(c) for c in self.off_cls], I64),
            f_cls_leg=_ro(_pad(self.off_cls, max([len(c) for c in self.off_cls] + [1]), -1, I64), I64),
            y_first_leg=_ro(self.y_first_leg, I64),
            y_origin_exp=_ro(self.y_origin_exp, I64),
            y_first_cls=_ro(self.y_first_cls, I64),
            y_origin_node=_ro(self.y_origin_node, I64),
            y_nlegs=_ro(self.y_nlegs, I64),
            y_legs=_ro(_pad(y_legs, max(self.y_nlegs), -1, I64), I64),
            y_leg0=_ro(self.y_leg0, I64),
            y_exp=_ro(exp_leg[:, 0], I64),
            y_exp_a=_ro(exp_leg[:, 1], I64),
            y_exp_b=_ro(exp_leg[:, 2], I64),
            y_onramp=_ro(exp_leg[:, 3], I64),
            y_offramp=_ro(exp_leg[:, 4], I64),
        )


def _build_routes(sc: Scenario, routes, regions, boundaries, exps, source: str) -> _RouteLayout:
    """Routes: their region legs (eqs. (14)-(18)) and mainline, on- and off-ramp classes (eqs. (1)-(10))."""
    layout = _RouteLayout(sc, source, regions, boundaries, exps)
    for y, rt in enumerate(routes):
        layout.add_route(y, rt)
    return layout


def _build_slots(exps: _Expressways, layout: _RouteLayout) -> dict:
    """Sparse slots: the kernel's layout of the mainline densities, one per (cell, class) a route occupies."""
    X = exps.fields
    e_first, e_last, g_exp = X["e_first"], X["e_last"], X["g_exp"]
    y_a, y_b = [x[1] for x in layout.y_exp_leg], [x[2] for x in layout.y_exp_leg]
    n_cells = len(g_exp)
    cls_width = max([len(c) for c in layout.main_cls] + [1])
    g_cls_exits = np.zeros((n_cells, cls_width), dtype=I64)
    for offs in layout.main_exit_off:
        for c, f in enumerate(offs):
            if f >= 0:
                g_cls_exits[X["f_cell"][f], c] = 1
    s_cell, s_cls, g_slot0, g_slot1, slot_of = [], [], [], [], {}
    for g in range(n_cells):
        g_slot0.append(len(s_cell))
        for c, y in enumerate(layout.main_cls[g_exp[g]]):
            if y_a[y] <= g <= y_b[y]:
                slot_of[(g, c)] = len(s_cell)
                s_cell.append(g)
                s_cls.append(c)
        g_slot1.append(len(s_cell))
    s_next, s_offramp_cls = [], []
    for g, c in zip(s_cell, s_cls, strict=True):
        ei = g_exp[g]
        leaves = bool(g_cls_exits[g, c])
        s_offramp_cls.append(layout.off_local[ei][c] if leaves else -1)
        s_next.append(-1 if leaves or g == e_last[ei] else slot_of.get((g + 1, c), -1))
    y_first_slot = [
        slot_of[(e_first[oe], layout.y_first_cls[y])] if oe >= 0 else -1 for y, oe in enumerate(layout.y_origin_exp)
    ]
    on_slots = [[slot_of[(X["o_cell"][o], c)] for c in cls] for o, cls in enumerate(layout.on_cls)]
    return dict(
        g_cls_exits=_ro(g_cls_exits, I64),
        s_cell=_ro(s_cell, I64),
        s_cls=_ro(s_cls, I64),
        s_next=_ro(s_next, I64),
        s_offramp_cls=_ro(s_offramp_cls, I64),
        g_slot0=_ro(g_slot0, I64),
        g_slot1=_ro(g_slot1, I64),
        y_first_slot=_ro(y_first_slot, I64),
        o_cls_slot=_ro(_pad(on_slots, max([len(c) for c in on_slots] + [1]), -1, I64), I64),
    )


@dataclass
class _ODPairs:
    guidance_labels: list[str]  # "SR1:SR2[1]" = guidance variable 1 of OD SR1 -> SR2
    fields: dict


def _build_od_pairs(od_pairs, od_route_index, n_boundaries: int, n_onramps: int) -> _ODPairs:
    """OD pairs and the control layout [u_b ..., eta_o ..., g ...] (m - 1 guidance variables per OD)."""
    d_nroutes = [len(r) for r in od_route_index]
    d_goff, labels = [], []
    for od, m in zip(od_pairs, d_nroutes, strict=True):
        d_goff.append(len(labels) if m >= 2 else -1)
        labels += [f"{od[0]}:{od[1]}[{j}]" for j in range(m - 1)]
    for routes in od_route_index:  # the kernel reads an OD's routes as d_route0 .. d_route0 + m - 1
        assert list(routes) == list(range(routes[0], routes[0] + len(routes)))
    return _ODPairs(
        guidance_labels=labels,
        fields=dict(
            d_nroutes=_ro(d_nroutes, I64),
            d_routes=_ro(_pad([list(r) for r in od_route_index], max(d_nroutes), -1, I64), I64),
            d_route0=_ro([r[0] for r in od_route_index], I64),
            d_goff=_ro(d_goff, I64),
            n_ctrl=_ro(n_boundaries + n_onramps + len(labels), I64),
            ctrl_u_start=_ro(0, I64),
            ctrl_eta_start=_ro(n_boundaries, I64),
            ctrl_g_start=_ro(n_boundaries + n_onramps, I64),
        ),
    )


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
    regions = _build_regions(sc)
    boundaries = _build_boundaries(sc, regions)
    exps = _build_expressways(sc, regions)
    od_pairs, routes, od_route_index = _select_routes(sc, source)
    layout = _build_routes(sc, routes, regions, boundaries, exps, source)
    slots = _build_slots(exps, layout)
    ods = _build_od_pairs(od_pairs, od_route_index, len(boundaries.labels), len(exps.onramp_labels))
    scalars = dict(ts=_ro(ts, F64), tt_queue_aware=_ro(sc.behaviour.travel_time == "queue_aware", I64))
    fields = {**scalars, **regions.fields, **boundaries.fields, **exps.fields, **layout.fields(), **slots, **ods.fields}
    arrays = SpecArrays(**fields)

    n_steps = round(sc.simulation.horizon_s / ts)
    dem = demand_matrix(sc, od_pairs, n_steps, ts)
    dem.setflags(write=False)
    initial = {
        "region_veh": np.array([r.initial_accumulation_veh for r in sc.regions], float),
        "density_veh_m": np.array([e.initial_density_veh_km * VEH_KM for e in sc.expressways], float),
    }
    return NetworkSpec(
        arrays=arrays,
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
