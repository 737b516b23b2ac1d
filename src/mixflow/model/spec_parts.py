"""The parts of a compiled spec (:func:`mixflow.model.spec.compile_spec` puts them together): the regions,
boundaries and expressways as index arrays, the routes laid out leg by leg, the mainline slots of each
class, the OD pairs and their guidance variables, and the demand per time step."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixflow.model.topology import ExpresswayLeg, RegionLeg, Route, kept_routes, od_routes
from mixflow.scenario import Scenario, ScenarioError

KMH = 1 / 3.6
VEH_H = 1 / 3600.0
VEH_KM = 1 / 1000.0

LEG_END_COMPLETE, LEG_END_BOUNDARY, LEG_END_ONRAMP = 0, 1, 2  # how a region leg ends: its ``leg_end``

__all__ = [
    "read_only",
    "padded",
    "antiderivative",
    "demand_matrix",
    "Regions",
    "build_regions",
    "Boundaries",
    "build_boundaries",
    "triangle",
    "Expressways",
    "build_expressways",
    "select_routes",
    "RouteLayout",
    "build_routes",
    "build_slots",
    "ODPairs",
    "build_od_pairs",
    "KMH",
    "VEH_H",
    "VEH_KM",
    "LEG_END_COMPLETE",
    "LEG_END_BOUNDARY",
    "LEG_END_ONRAMP",
    "F64",
    "I64",
]


def read_only(x, dtype):
    if np.ndim(x) == 0:  # scalars stay Python numbers (numba reads them as such)
        return float(x) if dtype is np.float64 else int(x)
    arr = np.ascontiguousarray(np.asarray(x, dtype=dtype))
    arr.setflags(write=False)
    return arr


def padded(rows, width, fill, dtype):
    out = np.full((len(rows), max(width, 1)), fill, dtype=dtype)
    for i, row in enumerate(rows):
        out[i, : len(row)] = row
    return out


def antiderivative(times, values, x):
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
        dem[:, i] = np.diff(antiderivative(times, vals, edges)) / ts
    return np.maximum(dem, 0.0)


# ----------------------------------------------------------------------------------------------
# compile_spec, element by element: each builder returns its part, compile_spec assembles them.

F64, I64 = np.float64, np.int64


@dataclass
class Regions:
    names: list[str]
    index: dict[str, int]
    fields: dict


def build_regions(sc: Scenario) -> Regions:
    """Regions: the MFD of eq. (13) (or the trapezoid) and the limits of eq. (19)."""
    R = sc.regions
    trap = [r.mfd_shape == "trapezoid" for r in R]
    return Regions(
        names=[r.name for r in R],
        index={r.name: i for i, r in enumerate(R)},
        fields=dict(
            r_vf=read_only([r.free_flow_speed_m_s for r in R], F64),
            r_ncr=read_only([r.critical_accumulation_veh for r in R], F64),
            r_xi=read_only([0.0 if t else r.xi for r, t in zip(R, trap, strict=True)], F64),  # v = v_f: unused
            r_gamma=read_only([1.0 if t else r.gamma for r, t in zip(R, trap, strict=True)], F64),
            r_trap=read_only([float(t) for t in trap], F64),
            r_n2=read_only([r.plateau_end_veh if t else 0.0 for r, t in zip(R, trap, strict=True)], F64),
            r_njam=read_only([r.jam_accumulation_veh if t else 0.0 for r, t in zip(R, trap, strict=True)], F64),
            r_nmax=read_only([r.max_accumulation_veh for r in R], F64),
            r_cmax=read_only([r.receiving_capacity_veh_s for r in R], F64),
        ),
    )


@dataclass
class Boundaries:
    labels: list[str]  # "SR1:SR2" = from SR1 to SR2
    index: dict[tuple[str, str], int]  # (from, to) -> b
    fields: dict


def build_boundaries(sc: Scenario, regions: Regions) -> Boundaries:
    """Boundary directions: each boundary in both directions, ``from -> to``."""
    labels, pairs = [], []
    for bd in sc.boundaries:
        a, c = bd.regions
        for x, z in ((a, c), (c, a)):
            labels.append(f"{x}:{z}")
            pairs.append((x, z))
    return Boundaries(
        labels=labels,
        index={p: i for i, p in enumerate(pairs)},
        fields=dict(
            b_from=read_only([regions.index[x] for x, _ in pairs], I64),
            b_to=read_only([regions.index[z] for _, z in pairs], I64),
        ),
    )


def triangle(fd) -> tuple[float, float, float, float]:
    """(V_f, C, K_j, w) in SI of a triangular fundamental diagram."""
    vf = fd.free_flow_speed_kmh * KMH
    c = fd.capacity_veh_h * VEH_H
    kj = fd.jam_density_veh_km * VEH_KM
    return vf, c, kj, c / (kj - c / vf)


@dataclass
class Expressways:
    names: list[str]
    index: dict[str, int]
    onramp_labels: list[str]  # "SR1:E12"
    offramp_labels: list[str]  # "E12:SR2"
    onramp_index: dict[tuple[str, str], int]  # (region, expressway) -> o
    offramp_index: dict[tuple[str, str], int]  # (expressway, region) -> f
    fields: dict


def build_expressways(sc: Scenario, regions: Regions) -> Expressways:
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
    main = [triangle(e.mainline) for e in E]
    ramp = [triangle(e.ramps) for e in E]
    bn = [e.merge_bottleneck for e in E]
    fields = dict(
        e_first=read_only(e_first, I64),
        e_last=read_only(e_last, I64),
        e_ls=read_only([e.cell_length_m for e in E], F64),
        e_lr=read_only([e.ramps.length_m for e in E], F64),
        e_bn=read_only([b is not None for b in bn], I64),
        e_cb=read_only([b.capacity_veh_h * VEH_H if b else 0.0 for b in bn], F64),
        e_kcb=read_only([b.critical_density_veh_km * VEH_KM if b else 0.0 for b in bn], F64),
        e_lam=read_only([b.drop if b else 0.0 for b in bn], F64),
        g_exp=read_only(g_exp, I64),
        g_onramp=read_only(g_onramp, I64),
        g_offramp=read_only(g_offramp, I64),
        o_exp=read_only([x[0] for x in on], I64),
        o_cell=read_only([x[1] for x in on], I64),
        o_region=read_only([regions.index[x[2]] for x in on], I64),
        f_exp=read_only([x[0] for x in off], I64),
        f_cell=read_only([x[1] for x in off], I64),
        f_region=read_only([regions.index[x[2]] for x in off], I64),
    )
    for i, key in enumerate(("vf", "c", "kj", "w")):
        fields[f"e_{key}1"] = read_only([m[i] for m in main], F64)
        fields[f"e_{key}2"] = read_only([r[i] for r in ramp], F64)
    return Expressways(
        names=[e.name for e in E],
        index={e.name: i for i, e in enumerate(E)},
        onramp_labels=[f"{r}:{E[ei].name}" for ei, _, r in on],
        offramp_labels=[f"{E[ei].name}:{r}" for ei, _, r in off],
        onramp_index={(r, E[ei].name): o for o, (ei, _, r) in enumerate(on)},
        offramp_index={(E[ei].name, r): f for f, (ei, _, r) in enumerate(off)},
        fields=fields,
    )


def select_routes(sc: Scenario, source: str) -> tuple[list, list[Route], tuple]:
    """The OD pairs with demand (in node order) and their routes, consecutive per OD pair."""
    by_od = od_routes(kept_routes(sc))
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


class RouteLayout:
    """Region legs and expressway classes, filled route by route (:func:`build_routes`)."""

    def __init__(self, sc: Scenario, source: str, regions: Regions, boundaries: Boundaries, exps: Expressways):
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
            leg_region=read_only(self.leg_region, I64),
            leg_route=read_only(self.leg_route, I64),
            leg_atl=read_only(self.leg_atl, F64),
            leg_inv_atl=read_only(1.0 / np.asarray(self.leg_atl, float), F64),
            leg_end=read_only(self.leg_end, I64),
            leg_exit=read_only(self.leg_exit, I64),
            leg_next=read_only(self.leg_next, I64),
            leg_onramp_cls=read_only(self.leg_onramp_cls, I64),
            e_ncls=read_only([len(c) for c in self.main_cls], I64),
            e_orig_route0=read_only([o[0] for o in orig], I64),
            e_orig_route1=read_only([o[1] for o in orig], I64),
            c_route=read_only(padded(self.main_cls, cls_width, -1, I64), I64),
            c_offramp_cls=read_only(padded(self.off_local, cls_width, -1, I64), I64),
            o_ncls=read_only([len(c) for c in self.on_cls], I64),
            o_cls_main=read_only(padded(self.on_cls, max([len(c) for c in self.on_cls] + [1]), -1, I64), I64),
            f_ncls=read_only([len(c) for c in self.off_cls], I64),
            f_cls_leg=read_only(padded(self.off_cls, max([len(c) for c in self.off_cls] + [1]), -1, I64), I64),
            y_first_leg=read_only(self.y_first_leg, I64),
            y_origin_exp=read_only(self.y_origin_exp, I64),
            y_first_cls=read_only(self.y_first_cls, I64),
            y_origin_node=read_only(self.y_origin_node, I64),
            y_nlegs=read_only(self.y_nlegs, I64),
            y_legs=read_only(padded(y_legs, max(self.y_nlegs), -1, I64), I64),
            y_leg0=read_only(self.y_leg0, I64),
            y_exp=read_only(exp_leg[:, 0], I64),
            y_exp_a=read_only(exp_leg[:, 1], I64),
            y_exp_b=read_only(exp_leg[:, 2], I64),
            y_onramp=read_only(exp_leg[:, 3], I64),
            y_offramp=read_only(exp_leg[:, 4], I64),
        )


def build_routes(sc: Scenario, routes, regions, boundaries, exps, source: str) -> RouteLayout:
    """Routes: their region legs (eqs. (14)-(18)) and mainline, on- and off-ramp classes (eqs. (1)-(10))."""
    layout = RouteLayout(sc, source, regions, boundaries, exps)
    for y, rt in enumerate(routes):
        layout.add_route(y, rt)
    return layout


def build_slots(exps: Expressways, layout: RouteLayout) -> dict:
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
        g_cls_exits=read_only(g_cls_exits, I64),
        s_cell=read_only(s_cell, I64),
        s_cls=read_only(s_cls, I64),
        s_next=read_only(s_next, I64),
        s_offramp_cls=read_only(s_offramp_cls, I64),
        g_slot0=read_only(g_slot0, I64),
        g_slot1=read_only(g_slot1, I64),
        y_first_slot=read_only(y_first_slot, I64),
        o_cls_slot=read_only(padded(on_slots, max([len(c) for c in on_slots] + [1]), -1, I64), I64),
    )


@dataclass
class ODPairs:
    guidance_labels: list[str]  # "SR1:SR2[1]" = guidance variable 1 of OD SR1 -> SR2
    fields: dict


def build_od_pairs(od_pairs, od_route_index, n_boundaries: int, n_onramps: int) -> ODPairs:
    """OD pairs and the control layout [u_b ..., eta_o ..., g ...] (m - 1 guidance variables per OD)."""
    d_nroutes = [len(r) for r in od_route_index]
    d_goff, labels = [], []
    for od, m in zip(od_pairs, d_nroutes, strict=True):
        d_goff.append(len(labels) if m >= 2 else -1)
        labels += [f"{od[0]}:{od[1]}[{j}]" for j in range(m - 1)]
    for routes in od_route_index:  # the kernel reads an OD's routes as d_route0 .. d_route0 + m - 1
        assert list(routes) == list(range(routes[0], routes[0] + len(routes)))
    return ODPairs(
        guidance_labels=labels,
        fields=dict(
            d_nroutes=read_only(d_nroutes, I64),
            d_routes=read_only(padded([list(r) for r in od_route_index], max(d_nroutes), -1, I64), I64),
            d_route0=read_only([r[0] for r in od_route_index], I64),
            d_goff=read_only(d_goff, I64),
            n_ctrl=read_only(n_boundaries + n_onramps + len(labels), I64),
            ctrl_u_start=read_only(0, I64),
            ctrl_eta_start=read_only(n_boundaries, I64),
            ctrl_g_start=read_only(n_boundaries + n_onramps, I64),
        ),
    )
