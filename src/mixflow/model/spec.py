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

LEG_END_COMPLETE, LEG_END_BOUNDARY, LEG_END_ONRAMP = 0, 1, 2

_FIELDS = (
    # scalars
    "ts",
    "tt_queue_aware",  # 1: region legs' travel times see what their exits hold back (docs/model.md)
    # regions
    "r_vf",
    "r_ncr",
    "r_xi",
    "r_gamma",
    "r_nmax",
    "r_cmax",
    # region legs
    "leg_region",
    "leg_route",
    "leg_atl",
    "leg_inv_atl",
    "leg_end",
    "leg_end_ref",
    "leg_next",
    # boundary directions
    "b_from",
    "b_to",
    # expressway directions
    "e_first",
    "e_last",
    "e_ls",
    "e_vf1",
    "e_c1",
    "e_kj1",
    "e_w1",
    "e_vf2",
    "e_c2",
    "e_kj2",
    "e_w2",
    "e_lr",
    "e_bn",
    "e_cb",
    "e_kcb",
    "e_lam",
    "e_ncls",
    # mainline cells
    "g_exp",
    "g_on",
    "g_off",
    "g_exits",
    # sparse slots: one per (cell, class) a route can occupy, sorted by cell
    "s_cell",
    "s_cls",
    "s_next",
    "s_off_cls",
    "g_s0",
    "g_s1",
    "y_first_slot",
    "o_cls_slot",
    # mainline classes [e, c]
    "c_route",
    "c_off_local",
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
    "f_cls_leg",
    # routes
    "y_first_leg",
    "y_origin_exp",
    "y_first_cls",
    "y_origin_node",
    "y_nlegs",
    "y_legs",
    "y_exp",
    "y_exp_a",
    "y_exp_b",
    "y_on",
    "y_off",
    # OD pairs
    "d_nroutes",
    "d_routes",
    "d_goff",
    # control layout
    "n_ctrl",
    "u_off",
    "eta_off",
    "g_off_",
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
            "perimeter": slice(int(a.u_off), int(a.eta_off)),
            "metering": slice(int(a.eta_off), int(a.g_off_)),
            "guidance": slice(int(a.g_off_), int(a.n_ctrl)),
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


def compile_spec(sc: Scenario, *, source: str = "<scenario>") -> NetworkSpec:  # noqa: C901
    """Compile a validated scenario into a :class:`NetworkSpec`."""
    ts = sc.simulation.time_step_s
    regions = [r.name for r in sc.regions]
    exps = [e.name for e in sc.expressways]
    ridx = {n: i for i, n in enumerate(regions)}
    eidx = {n: i for i, n in enumerate(exps)}

    all_routes = enumerate_routes(sc)
    by_od = od_routes(all_routes)
    od_pairs = []
    for i, d in enumerate(sc.demand):
        od = (d.origin, d.destination)
        if od not in by_od:
            raise ScenarioError(
                source, f"demand[{i}]", f"no route from {d.origin} to {d.destination} under the routing rules"
            )
    node_order = {n: i for i, n in enumerate(regions + exps)}
    od_pairs = sorted(
        {(d.origin, d.destination) for d in sc.demand}, key=lambda od: (node_order[od[0]], node_order[od[1]])
    )
    routes: list[Route] = [rt for od in od_pairs for rt in by_od[od]]
    yidx = {rt.nodes: i for i, rt in enumerate(routes)}
    od_route_index = tuple(tuple(yidx[rt.nodes] for rt in by_od[od]) for od in od_pairs)

    # ---- boundaries (both directions) ----
    b_labels, b_from, b_to = [], [], []
    for b in sc.boundaries:
        a, c = b.regions
        for x, z in ((a, c), (c, a)):
            b_labels.append(f"{x}:{z}")
            b_from.append(ridx[x])
            b_to.append(ridx[z])
    bidx = {(regions[f], regions[t]): i for i, (f, t) in enumerate(zip(b_from, b_to, strict=True))}

    # ---- expressway cells and ramps ----
    e_first, e_last = [], []
    g_exp, g_on, g_off = [], [], []
    o_exp, o_cell, o_region, o_labels = [], [], [], []
    f_exp, f_cell, f_region, f_labels = [], [], [], []
    on_index, off_index = {}, {}
    n_cells = 0
    for ei, e in enumerate(sc.expressways):
        e_first.append(n_cells)
        e_last.append(n_cells + e.cells - 1)
        for _ in range(e.cells):
            g_exp.append(ei)
            g_on.append(-1)
            g_off.append(-1)
        for rp in e.on_ramps:
            g = n_cells + rp.cell - 1
            g_on[g] = len(o_exp)
            on_index[(rp.region, e.name)] = len(o_exp)
            o_exp.append(ei)
            o_cell.append(g)
            o_region.append(ridx[rp.region])
            o_labels.append(f"{rp.region}:{e.name}")
        for rp in e.off_ramps:
            g = n_cells + rp.cell - 1
            g_off[g] = len(f_exp)
            off_index[(e.name, rp.region)] = len(f_exp)
            f_exp.append(ei)
            f_cell.append(g)
            f_region.append(ridx[rp.region])
            f_labels.append(f"{e.name}:{rp.region}")
        n_cells += e.cells

    # ---- legs and classes ----
    leg_region, leg_route, leg_atl, leg_end, leg_end_ref, leg_next = [], [], [], [], [], []
    main_cls: list[list[int]] = [[] for _ in exps]  # route per class
    main_exit_off: list[list[int]] = [[] for _ in exps]
    on_cls: list[list[int]] = [[] for _ in o_exp]  # main class per on-ramp class
    off_cls: list[list[int]] = [[] for _ in f_exp]  # region leg per off-ramp class
    off_local: list[list[int]] = [[] for _ in exps]
    y_first_leg, y_origin_exp, y_first_cls, y_origin_node = [], [], [], []
    y_legs, y_exp, y_exp_a, y_exp_b, y_on, y_off = [], [], [], [], [], []
    origin_nodes: list[str] = []
    for y, rt in enumerate(routes):
        if rt.origin not in origin_nodes:
            origin_nodes.append(rt.origin)
        y_origin_node.append(origin_nodes.index(rt.origin))
        legs_here: list[int] = []
        exp_leg = None
        pending_link = None  # ("leg", leg index) or ("onramp", o, cls)
        first_leg, first_cls, origin_exp = -1, -1, -1
        for li, leg in enumerate(rt.legs):
            if isinstance(leg, RegionLeg):
                atl = getattr(sc.regions[ridx[leg.region]].trip_lengths_m, leg.trip_length_key)
                if atl is None:
                    raise ScenarioError(
                        source,
                        f"regions[{ridx[leg.region]}].trip_lengths_m.{leg.trip_length_key}",
                        f"missing: route {rt.label} needs it",
                    )
                lg = len(leg_region)
                leg_region.append(ridx[leg.region])
                leg_route.append(y)
                leg_atl.append(atl)
                if leg.end == "interior":
                    leg_end.append(LEG_END_COMPLETE)
                    leg_end_ref.append(-1)
                elif leg.end == "boundary":
                    leg_end.append(LEG_END_BOUNDARY)
                    leg_end_ref.append(bidx[(leg.region, leg.end_ref)])
                else:
                    leg_end.append(LEG_END_ONRAMP)
                    leg_end_ref.append(on_index[(leg.region, leg.end_ref)])
                leg_next.append(-1)
                if pending_link is not None:
                    kind, ref = pending_link[0], pending_link[1]
                    if kind == "leg":
                        leg_next[ref] = lg
                    else:  # came from an off-ramp: off-ramp class -> this leg
                        off_cls[ref].append(lg)
                if li == 0:
                    first_leg = lg
                legs_here.append(lg)
                pending_link = ("leg", lg) if leg.end == "boundary" else None
                if leg.end == "onramp":
                    pending_link = ("onramp", lg)
            else:
                assert isinstance(leg, ExpresswayLeg)
                ei = eidx[leg.expressway]
                c = len(main_cls[ei])
                main_cls[ei].append(y)
                a = e_first[ei] + leg.entry_cell - 1
                b = e_first[ei] + leg.exit_cell - 1
                o = on_index[(rt.legs[li - 1].region, leg.expressway)] if leg.from_onramp else -1
                f = off_index[(leg.expressway, leg.exit_region)] if leg.to_offramp else -1
                exp_leg = (ei, a, b, o, f)
                if o >= 0:
                    lg_prev = pending_link[1]
                    leg_next[lg_prev] = len(on_cls[o])  # on-ramp class index
                    on_cls[o].append(c)
                if li == 0:
                    first_cls, origin_exp = c, ei
                if f >= 0:
                    main_exit_off[ei].append(f)
                    off_local[ei].append(len(off_cls[f]))
                    pending_link = ("offramp", f)
                else:
                    main_exit_off[ei].append(-1)
                    off_local[ei].append(-1)
                    pending_link = None
        y_first_leg.append(first_leg)
        y_first_cls.append(first_cls)
        y_origin_exp.append(origin_exp)
        y_legs.append(legs_here)
        if exp_leg is None:
            exp_leg = (-1, -1, -1, -1, -1)
        y_exp.append(exp_leg[0])
        y_exp_a.append(exp_leg[1])
        y_exp_b.append(exp_leg[2])
        y_on.append(exp_leg[3])
        y_off.append(exp_leg[4])

    ncls = [len(c) for c in main_cls]
    cmax = max(ncls + [1])
    g_exits = np.zeros((n_cells, cmax), dtype=np.int64)
    c_off_local = _pad(off_local, cmax, -1, np.int64)
    for ei in range(len(exps)):
        for c, f in enumerate(main_exit_off[ei]):
            if f >= 0:
                g_exits[f_cell[f], c] = 1

    # ---- sparse slots (the kernel's layout of the mainline densities) ----
    s_cell, s_cls, g_s0, g_s1 = [], [], [], []
    slot_of = {}
    for g in range(n_cells):
        ei = g_exp[g]
        g_s0.append(len(s_cell))
        for c, y in enumerate(main_cls[ei]):
            if y_exp_a[y] <= g <= y_exp_b[y]:
                slot_of[(g, c)] = len(s_cell)
                s_cell.append(g)
                s_cls.append(c)
        g_s1.append(len(s_cell))
    s_next, s_off_cls = [], []
    for g, c in zip(s_cell, s_cls, strict=True):
        ei = g_exp[g]
        if g_exits[g, c]:
            s_next.append(-1)
            s_off_cls.append(off_local[ei][c])
        else:
            s_next.append(slot_of.get((g + 1, c), -1) if g != e_last[ei] else -1)
            s_off_cls.append(-1)
    y_first_slot = [
        slot_of[(e_first[y_origin_exp[y]], y_first_cls[y])] if y_origin_exp[y] >= 0 else -1 for y in range(len(routes))
    ]
    o_cls_slot = _pad(
        [[slot_of[(o_cell[o], c)] for c in on_cls[o]] for o in range(len(o_exp))],
        max([len(c) for c in on_cls] + [1]),
        -1,
        np.int64,
    )

    # ---- OD pairs and control layout ----
    d_nroutes = [len(r) for r in od_route_index]
    d_goff, guidance_labels, ng = [], [], 0
    for od, m in zip(od_pairs, d_nroutes, strict=True):
        d_goff.append(ng if m >= 2 else -1)
        for j in range(m - 1):
            guidance_labels.append(f"{od[0]}:{od[1]}[{j}]")
        ng += max(m - 1, 0)
    nb, non = len(b_from), len(o_exp)
    u_off, eta_off, g_off_ = 0, nb, nb + non
    n_ctrl = nb + non + ng

    def fd(e, part):
        f = getattr(e, part)
        vf = f.free_flow_speed_kmh * KMH
        c = f.capacity_veh_h * VEH_H
        kj = f.jam_density_veh_km * VEH_KM
        w = c / (kj - c / vf)
        return vf, c, kj, w

    E = sc.expressways
    arrays = SpecArrays(
        ts=_ro(ts, np.float64),
        tt_queue_aware=_ro(sc.behaviour.travel_time == "queue_aware", np.int64),
        r_vf=_ro([r.free_flow_speed_m_s for r in sc.regions], np.float64),
        r_ncr=_ro([r.critical_accumulation_veh for r in sc.regions], np.float64),
        r_xi=_ro([r.xi for r in sc.regions], np.float64),
        r_gamma=_ro([r.gamma for r in sc.regions], np.float64),
        r_nmax=_ro([r.max_accumulation_veh for r in sc.regions], np.float64),
        r_cmax=_ro([r.receiving_capacity_veh_s for r in sc.regions], np.float64),
        leg_region=_ro(leg_region, np.int64),
        leg_route=_ro(leg_route, np.int64),
        leg_atl=_ro(leg_atl, np.float64),
        leg_inv_atl=_ro(1.0 / np.asarray(leg_atl, float), np.float64),
        leg_end=_ro(leg_end, np.int64),
        leg_end_ref=_ro(leg_end_ref, np.int64),
        leg_next=_ro(leg_next, np.int64),
        b_from=_ro(b_from, np.int64),
        b_to=_ro(b_to, np.int64),
        e_first=_ro(e_first, np.int64),
        e_last=_ro(e_last, np.int64),
        e_ls=_ro([e.cell_length_m for e in E], np.float64),
        e_vf1=_ro([fd(e, "mainline")[0] for e in E], np.float64),
        e_c1=_ro([fd(e, "mainline")[1] for e in E], np.float64),
        e_kj1=_ro([fd(e, "mainline")[2] for e in E], np.float64),
        e_w1=_ro([fd(e, "mainline")[3] for e in E], np.float64),
        e_vf2=_ro([fd(e, "ramps")[0] for e in E], np.float64),
        e_c2=_ro([fd(e, "ramps")[1] for e in E], np.float64),
        e_kj2=_ro([fd(e, "ramps")[2] for e in E], np.float64),
        e_w2=_ro([fd(e, "ramps")[3] for e in E], np.float64),
        e_lr=_ro([e.ramps.length_m for e in E], np.float64),
        e_bn=_ro([e.merge_bottleneck is not None for e in E], np.int64),
        e_cb=_ro([(e.merge_bottleneck.capacity_veh_h * VEH_H if e.merge_bottleneck else 0.0) for e in E], np.float64),
        e_kcb=_ro(
            [(e.merge_bottleneck.critical_density_veh_km * VEH_KM if e.merge_bottleneck else 0.0) for e in E],
            np.float64,
        ),
        e_lam=_ro([(e.merge_bottleneck.drop if e.merge_bottleneck else 0.0) for e in E], np.float64),
        e_ncls=_ro(ncls, np.int64),
        g_exp=_ro(g_exp, np.int64),
        g_on=_ro(g_on, np.int64),
        g_off=_ro(g_off, np.int64),
        g_exits=_ro(g_exits, np.int64),
        s_cell=_ro(s_cell, np.int64),
        s_cls=_ro(s_cls, np.int64),
        s_next=_ro(s_next, np.int64),
        s_off_cls=_ro(s_off_cls, np.int64),
        g_s0=_ro(g_s0, np.int64),
        g_s1=_ro(g_s1, np.int64),
        y_first_slot=_ro(y_first_slot, np.int64),
        o_cls_slot=_ro(o_cls_slot, np.int64),
        c_route=_ro(_pad(main_cls, cmax, -1, np.int64), np.int64),
        c_off_local=_ro(c_off_local, np.int64),
        o_exp=_ro(o_exp, np.int64),
        o_cell=_ro(o_cell, np.int64),
        o_region=_ro(o_region, np.int64),
        o_ncls=_ro([len(c) for c in on_cls], np.int64),
        o_cls_main=_ro(_pad(on_cls, max([len(c) for c in on_cls] + [1]), -1, np.int64), np.int64),
        f_exp=_ro(f_exp, np.int64),
        f_cell=_ro(f_cell, np.int64),
        f_region=_ro(f_region, np.int64),
        f_ncls=_ro([len(c) for c in off_cls], np.int64),
        f_cls_leg=_ro(_pad(off_cls, max([len(c) for c in off_cls] + [1]), -1, np.int64), np.int64),
        y_first_leg=_ro(y_first_leg, np.int64),
        y_origin_exp=_ro(y_origin_exp, np.int64),
        y_first_cls=_ro(y_first_cls, np.int64),
        y_origin_node=_ro(y_origin_node, np.int64),
        y_nlegs=_ro([len(x) for x in y_legs], np.int64),
        y_legs=_ro(_pad(y_legs, max(len(x) for x in y_legs), -1, np.int64), np.int64),
        y_exp=_ro(y_exp, np.int64),
        y_exp_a=_ro(y_exp_a, np.int64),
        y_exp_b=_ro(y_exp_b, np.int64),
        y_on=_ro(y_on, np.int64),
        y_off=_ro(y_off, np.int64),
        d_nroutes=_ro(d_nroutes, np.int64),
        d_routes=_ro(_pad([list(r) for r in od_route_index], max(d_nroutes), -1, np.int64), np.int64),
        d_goff=_ro(d_goff, np.int64),
        n_ctrl=_ro(n_ctrl, np.int64),
        u_off=_ro(u_off, np.int64),
        eta_off=_ro(eta_off, np.int64),
        g_off_=_ro(g_off_, np.int64),
    )

    n_steps = round(sc.simulation.horizon_s / ts)
    steps_per_control = round(sc.simulation.control_step_s / ts)
    dem = demand_matrix(sc, od_pairs, n_steps, ts)
    dem.setflags(write=False)
    initial = {
        "region_veh": np.array([r.initial_accumulation_veh for r in sc.regions], float),
        "density_veh_m": np.array([e.initial_density_veh_km * VEH_KM for e in E], float),
    }
    return NetworkSpec(
        arrays=arrays,
        scenario=sc,
        region_names=tuple(regions),
        expressway_names=tuple(exps),
        boundary_labels=tuple(b_labels),
        onramp_labels=tuple(o_labels),
        offramp_labels=tuple(f_labels),
        routes=tuple(routes),
        od_pairs=tuple(od_pairs),
        od_route_index=od_route_index,
        origin_nodes=tuple(origin_nodes),
        guidance_labels=tuple(guidance_labels),
        demand=dem,
        n_steps=n_steps,
        steps_per_control=steps_per_control,
        mu_per_s=sc.behaviour.mu_per_s,
        compliance=sc.behaviour.compliance,
        initial=initial,
    )
