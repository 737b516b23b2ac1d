"""SUMO as the plant: the closed loop on a microsimulation (or SUMO's mesoscopic model) of the scenario.

:class:`SumoPlant` implements :class:`mixflow.plants.base.Plant`. It builds the scenario's SUMO
network (:func:`mixflow.plants.sumo_network.build_network`) and runs the simulation in a child
process (:class:`mixflow.plants.remote.Remote`: libsumo allows one simulation per process), where a
:class:`SumoSession` lives. SUMO runs in steps of 1 s (``--step-length 1``, fixed ``--seed``, no
GUI), in ``meso`` mode with ``--mesosim --meso-junction-control`` (signals act on the queues),
in ``micro`` mode car-following; a vehicle stuck for ``time_to_teleport_s`` is teleported and
counted (:meth:`SumoPlant.stats`).

**Initial state.** At t = 0 the scenario's initial state is loaded as vehicles: each region
leg's share of the region's initial accumulation (:func:`mixflow.model.state.initial_state`:
the split over routes in proportion to their demand at t = 0), rounded by largest remainder so
that the region total is ``round(n_i(0))``, each vehicle on a street of the region drawn in
proportion to its lane length, evenly spaced along the street and over its lanes, routed along
the rest of its route from that leg on; each mainline cell's ``round(k(0) L_s)`` vehicles, split
over the classes present there the same way, spread along the cell's mainline lanes, routed from
the cell to the class's exit and on. On-ramps, off-ramps and origin queues start empty, as in the
model. In micro every vehicle is on the road at t = 0 (the paper's 6000 + 3000 + 340 included):
region and cell totals match the model's to the rounding (< 1 veh each), the split by route to
the rounding of each leg. Meso inserts a vehicle only into a segment below its jam threshold,
and one it cannot insert holds back the rest of its street, so a congested start is only partly
placed: of the paper's SR1 (6000 veh, above n_cr) about 3800 are on the road at t = 0 (SR2's
3000: 2700), the rest wait for insertion (their region's origin queue) and enter as room frees;
a light start (the tests' fifth of the paper's) is placed to within 1%.

**Demand.** :func:`mixflow.plants.departures.poisson_departures` with a generator seeded from the
plant's seed; each departure is added in its second with a prebuilt route
(``vehicle.add``). A region origin or destination is a random street of the region (uniform
over its streets, never the same street for both), an expressway origin its first cell, an
expressway destination its last; a region trip starts and ends at a random point of its first and last
streets. Each traveller's route: :func:`~mixflow.plants.departures.choose_route`
with the route travel times the drivers know (recomputed every step of T_s; ``[plant.sumo]
route_choice``, :mod:`mixflow.plants.route_times`: the edges' times now, or the recent trips'
experienced times), the compliance epsilon (the scenario's unless given) and the guided OD pairs of
:meth:`SumoPlant.apply`. With ``route_choice = "sumo"`` SUMO's rerouting device then reroutes a share
of the drivers who do not follow guidance on its own averaged edge times (a guided traveller is of a
vehicle type without the device); a path it picks is counted on the mixflow route it passes the same
regions and expressways as, or as having left the route set (``stats``). A mixflow route
becomes SUMO edges by the shortest paths between its waypoints
(:func:`~mixflow.plants.sumo_network.route_waypoints`); of a boundary's links the one on the
shortest path, cached per (origin street, destination street, route).

**Actuators.** Perimeter rate u is the green fraction of a fixed cycle (``gate_cycle_s``), green
first, rounded to whole seconds, written as a complete program with ``trafficlight.setProgramLogic``
(1 -> all green, 0 -> all red); a program is rewritten only when its value changes, and then starts
its cycle anew. Metering rate eta is either the same (``meter = "block"``, on ``meter_cycle_s``) or
a real meter's one vehicle per lane per green (``"one_per_green"``: a 2 s green every 3600 / (eta
times the ramp's capacity per lane) s, within [``meter_min_cycle_s``, ``meter_max_cycle_s``]).
Guidance is the split of the compliant travellers' routes.

**Records** (:func:`mixflow.model.records.record_layout`), one row per step of T_s, from
measurements; where a column means something else than in the model, it says here:

* ``acc_R``: vehicles on region R's streets (and junctions, in micro) and on the boundary links'
  halves counted to R; ``acc_E``: vehicles on E's cells (acceleration lanes of merging cells
  included); ``ramps_E``: on E's on-ramps (queue and metered stretch) and off-ramps. At the end of
  the step.
* ``M_R``: trips ended in R plus boundary crossings out of R (passing the gate), ``F_R``:
  vehicles entering R's on-ramps, ``arrived_R``: trips ended in R, ``outflow_E``: trips ended at
  E's last cell (leaving the mainline's downstream end), ``boundary_A:B``: crossings of the gate
  A -> B, ``onramp_R:E``: vehicles leaving the metered stretch onto the mainline; all counts over
  the step / T_s (veh/s).
* ``queue_O``: vehicles due to depart but not yet inserted by SUMO (pending) with origin O.
  These are not in the model's sense held at an origin by a full region: SUMO inserts a vehicle
  once its first street has room.
* ``share_...``: the realised route shares of the step's departures of each OD pair with
  alternatives; held from the step before where the OD pair had no departure (equal shares at
  first).
* ``density_E.c``: vehicles on the cell / its length (veh/km, all lanes, as the model records it).
* ``tts_veh_s``: the sum over the step's seconds of the vehicles in the network and waiting for
  insertion (veh s), i.e. T_s times their mean over the step.
* ``conservation_error_veh``: generated - (arrived + in the network + waiting), counted vehicle
  by vehicle (an integer: 0 unless a vehicle is lost). SUMO holds a vehicle it teleports on no
  edge (in meso it may wait there for a free segment): such a vehicle counts in the network, in
  the region, cell or ramp of the edge its route is at.
* ``held_*``: 0 (not measured).

**Teleports.** SUMO teleports a vehicle stuck for ``time_to_teleport_s`` (-1: never) to the next
free edge of its route, which may lie past a red gate or meter. With ``[plant.sumo]
actuators_hold`` (the default) a vehicle whose route, from the edge it is on, still crosses a gate
or meter that is not all green is of a vehicle type SUMO never teleports (``timeToTeleport="-1"``;
its own type again once past, or once the actuator is all green), so a red gate or meter passes
nobody while teleports elsewhere still clear gridlocks; with no actuator restricting (no control)
no vehicle changes type and the run is the same as without. A teleport may also jump a counting
edge and miss one boundary or on-ramp count. Teleports are counted (SUMO's statistics) and by the
place they started from (SUMO's warnings, read from its log), and more than ``max_teleports`` fail
the run (:class:`~mixflow.plants.base.PlantFailure`). Conservation is not affected either way.
"""

from __future__ import annotations

import importlib.util
import re
import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from mixflow.model.records import check_finite, record_layout
from mixflow.model.spec import NetworkSpec
from mixflow.model.topology import ExpresswayLeg, RegionLeg, Route
from mixflow.plants.base import Observation, PlantBase, PlantFailure
from mixflow.plants.departures import choose_route, poisson_departures
from mixflow.plants.sumo_network import route_waypoints
from mixflow.scenario import sumo_config

__all__ = ["SUMO_MODES", "SumoSession", "SumoPlant", "libsumo_missing"]

SUMO_MODES = ("meso", "micro")
PROGRAM_ID = "mixflow"
GUIDED_TYPE = "mixflow_guided"  # the vehicle type of travellers who follow guidance: no rerouting device
# the same types never teleported: a vehicle whose route still crosses a gate or meter that is not all green
HELD_TYPE = {"DEFAULT_VEHTYPE": "mixflow_held", GUIDED_TYPE: "mixflow_guided_held"}
HELD_TYPES_XML = """<additional>
    <vType id="mixflow_held" timeToTeleport="-1"/>
    <vType id="mixflow_guided_held" timeToTeleport="-1">
        <param key="has.rerouting.device" value="false"/>
    </vType>
</additional>
"""
# SUMO's warning of a teleport of a vehicle stuck too long, in meso: "... from edge 'EDGE':SEGMENT, ..."
_TELEPORT = re.compile(r"Teleporting vehicle '[^']*'; waited too long, from edge '([^']*)'")
MESO_SEGMENT_M = 98.0  # meso's segment length (SUMO's default)


def libsumo_missing() -> str | None:
    """Why the SUMO plant cannot run here (a one-line reason), or None."""
    from mixflow.calibration.sumo import INSTALL_HINT, SumoMissing, find_sumo

    try:
        find_sumo()
    except SumoMissing as exc:
        return str(exc)
    if importlib.util.find_spec("libsumo") is None:
        return f"{INSTALL_HINT} (no libsumo)"
    return None


def _largest_remainder(x: np.ndarray, total: int) -> np.ndarray:
    """Non-negative integers proportional to ``x`` that sum to ``total``."""
    x = np.maximum(np.asarray(x, float), 0.0)
    if total <= 0 or x.sum() <= 0:
        return np.zeros(len(x), dtype=np.int64)
    q = x / x.sum() * total
    n = np.floor(q).astype(np.int64)
    rest = total - int(n.sum())
    if rest > 0:
        n[np.argsort(-(q - n), kind="stable")[:rest]] += 1
    return n


# --------------------------------------------------------------------------- the child's side


class SumoSession:
    """One SUMO simulation (libsumo) of a scenario, measured and actuated step by step.

    Lives in the child process of a :class:`SumoPlant` (see the module docstring); every public
    method is called through :class:`~mixflow.plants.remote.Remote` and returns picklable values.
    ``scenario`` is the scenario's dict (:func:`mixflow.scenario.scenario_to_dict`), compiled here.
    """

    def __init__(
        self,
        net_file: str,
        scenario: dict,
        *,
        mode: str = "meso",
        seed: int = 0,
        compliance: float | None = None,
        time_to_teleport_s: float | None = None,
        sumo_args: tuple[str, ...] = (),
        measure: bool = False,
    ):
        import libsumo

        from mixflow.model.spec import compile_spec
        from mixflow.plants.sumo_network import layout
        from mixflow.scenario import parse_scenario, sumo_config

        if mode not in SUMO_MODES:
            raise ValueError(f"mode must be one of {', '.join(SUMO_MODES)}, not {mode!r}")
        self.tc = libsumo
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the parent has seen the scenario's warnings
            sc = parse_scenario(scenario)
        self.spec = spec = compile_spec(sc)
        self.lay = layout(sc)
        self.cfg = sumo_config(sc)
        self.net_file, self.mode = str(net_file), mode
        if time_to_teleport_s is None:
            time_to_teleport_s = self.cfg.time_to_teleport_s
        self.time_to_teleport_s, self.sumo_args = float(time_to_teleport_s), tuple(sumo_args)
        self.route_choice = self.cfg.route_choice
        self.compliance = spec.compliance if compliance is None else float(compliance)
        self.measure = bool(measure)
        ts = float(spec.arrays.ts)
        if abs(ts - round(ts)) > 1e-9 or ts < 1:
            raise ValueError(f"the SUMO plant needs a time step of whole seconds, not {ts:g} s")
        self.ts, self.spt = ts, round(ts)
        self._index()
        self._started = False
        # the held vehicle types and SUMO's log of warnings (its teleports, by place) in a folder of this session
        self._files = tempfile.mkdtemp(prefix="mixflow-sumo-session-")
        self._types_file = str(Path(self._files) / "held.add.xml")
        Path(self._types_file).write_text(HELD_TYPES_XML)
        self._log_file = Path(self._files) / "sumo-warnings.log"
        # actuators that hold: in micro by the held vehicle types; SUMO's meso (1.28) ignores a type's teleport
        # time (measured: the same run with and without), so there SUMO teleports no vehicle at all
        self.holds = self.cfg.actuators_hold and self.time_to_teleport_s > 0 and mode == "micro"
        if self.cfg.actuators_hold and mode == "meso":
            self.time_to_teleport_s = -1.0
        self.reset(seed)

    # ------------------------------------------------------------------ static indices
    def _index(self) -> None:
        spec, lay, A = self.spec, self.lay, self.spec.arrays
        R, E = spec.region_names, spec.expressway_names
        self.nR, self.nE = len(R), len(E)
        self.nG, self.nO, self.nF = len(A.g_exp), len(spec.onramp_labels), len(spec.offramp_labels)
        self.ridx = {r: i for i, r in enumerate(R)}
        self.eidx = {e: i for i, e in enumerate(E)}
        self.oidx = {lab: i for i, lab in enumerate(spec.onramp_labels)}
        self.fidx = {lab: i for i, lab in enumerate(spec.offramp_labels)}
        self.bidx = {lab: i for i, lab in enumerate(spec.boundary_labels)}
        # buckets: regions, cells, on-ramps, off-ramps, anything else
        self.b_cell0 = self.nR
        self.b_on0 = self.b_cell0 + self.nG
        self.b_off0 = self.b_on0 + self.nO
        self.b_other = self.b_off0 + self.nF
        self.n_buckets = self.b_other + 1
        self.groups, self.columns, _ = record_layout(spec)
        self.alt_routes = [y for routes in spec.od_route_index if len(routes) > 1 for y in routes]
        self.street_edges = {r: list(lay.regions[r].edges) for r in R}
        self.origin_of_route = [spec.origin_nodes.index(rt.origin) for rt in spec.routes]
        self.leg_of = {(int(A.leg_route[lg]), int(A.leg_region[lg])): lg for lg in range(len(A.leg_region))}
        self.first_leg_of_region = {
            r: int(np.flatnonzero(A.leg_region == r)[0]) for r in range(self.nR) if (A.leg_region == r).any()
        }
        self._b_from = [int(x) for x in A.b_from]
        self._meters = {}  # meter tls -> (the ramp's capacity in veh/h, its lanes)
        for lab in spec.onramp_labels:
            r, e = lab.split(":")
            tls = lay.onramps[(r, e)].meter_tls
            self._meters[tls] = (float(A.e_c2[self.eidx[e]]) * 3600.0, lay.programs[tls][1])
        # the edge a vehicle enters as it passes an actuator -> the actuator (gate or meter traffic light)
        self._past_actuator = {e_out: g.tls_id for g in lay.gates.values() for _, e_out in g.links}
        self._past_actuator.update({o.metered_edge: o.meter_tls for o in lay.onramps.values()})
        self._o_region = [int(x) for x in A.o_region]
        self.leg_key = [
            spec.routes[int(A.leg_route[lg])].legs[self._route_leg_index(int(A.leg_route[lg]), lg)].trip_length_key
            for lg in range(len(A.leg_region))
        ]

    def _edge_bucket(self, edge: str) -> int:
        kind = self.lay.edge_kind.get(edge)
        if kind is not None:
            k, what = kind
            if k == "region":
                return self.ridx[what]
            if k == "boundary_in":
                return self.ridx[what.split(":")[0]]
            if k == "boundary_out":
                return self.ridx[what.split(":")[1]]
            if k in ("onramp_queue", "onramp_metered"):
                return self.b_on0 + self.oidx[what]
            if k == "offramp":
                return self.b_off0 + self.fidx[what]
            if k == "cell":
                cw = self.lay.carriageways[what]
                e = self.eidx[what]
                return self.b_cell0 + int(self.spec.arrays.e_first[e]) + cw.edges.index(edge)
            return self.b_other
        if edge.startswith(":"):  # an internal (junction) edge, ":JUNCTION_k"
            return self._junction_bucket(edge[1:].rsplit("_", 1)[0])
        return self.b_other

    def _junction_bucket(self, j: str) -> int:
        parts = j.split("/")
        if parts[0] == "B" and len(parts) >= 3 and parts[1] in self.ridx:  # a gate: the region it leaves
            return self.ridx[parts[1]]
        if parts[0] == "X" and len(parts) == 3 and parts[1] in self.eidx:  # "X/E/pK": before cell K + 1
            e = self.eidx[parts[1]]
            A = self.spec.arrays
            n_cells = int(A.e_last[e] - A.e_first[e] + 1)
            try:
                k = int(parts[2][1:])
            except ValueError:
                return self.b_other
            return self.b_cell0 + int(A.e_first[e]) + min(max(k, 0), n_cells - 1)
        if parts[0] == "ON" and len(parts) >= 3:
            o = self.oidx.get(f"{parts[1]}:{parts[2]}")
            return self.b_other if o is None else self.b_on0 + o
        if parts[0] in self.ridx:
            return self.ridx[parts[0]]
        return self.b_other

    # ------------------------------------------------------------------ SUMO
    def _args(self, seed: int) -> list[str]:
        from mixflow.calibration.sumo import find_sumo

        args = [
            find_sumo().sumo,
            "-n", self.net_file,
            "--seed", str(int(seed)),
            "--step-length", "1",
            "--begin", "0",
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--time-to-teleport", f"{self.time_to_teleport_s:g}",
            "--duration-log.disable", "true",
            "--additional-files", self._types_file,
            "--error-log", str(self._log_file),  # (warnings off the console: --no-warnings; its teleports read)
        ]  # fmt: skip
        if self.mode == "meso":
            args += ["--mesosim", "true", "--meso-junction-control", "true", "--meso-edgelength", f"{MESO_SEGMENT_M:g}"]
        if self.route_choice == "sumo":  # the device on a share of the drivers, but never on a guided one (_add)
            cfg = self.cfg
            args += [
                "--device.rerouting.probability", f"{cfg.reroute_share:g}",
                "--device.rerouting.period", f"{cfg.reroute_period_s:g}",
                "--device.rerouting.pre-period", "0",  # the route at departure is mixflow's (the logit's)
                "--device.rerouting.adaptation-interval", "1",
                "--device.rerouting.adaptation-steps", str(max(1, round(cfg.reroute_adaptation_s))),
            ]  # fmt: skip
        return args + list(self.sumo_args)

    def reset(self, seed: int | None = None) -> Observation:
        """(Re)start SUMO with ``seed`` (default: the last one) and load the initial state."""
        tc = self.tc
        if seed is not None:
            self.seed = int(seed)
        if self._started:
            tc.close()
        tc.start(self._args(self.seed))
        self._started = True
        if self.route_choice == "sumo":
            tc.vehicletype.copy("DEFAULT_VEHTYPE", GUIDED_TYPE)
            tc.vehicletype.setParameter(GUIDED_TYPE, "has.rerouting.device", "false")
        self.t0_wall = time.perf_counter()
        ss = np.random.SeedSequence(self.seed)
        r_dep, self.rng, r_init = (np.random.default_rng(s) for s in ss.spawn(3))
        self.dep = poisson_departures(self.spec, r_dep)
        self.next_dep = 0
        self._all_edges = list(tc.edge.getIDList())
        self._edge_buckets = np.array([self._edge_bucket(e) for e in self._all_edges], dtype=np.int64)
        self._bucket_of = dict(zip(self._all_edges, self._edge_buckets.tolist(), strict=True))
        self._region_edges = [
            (e, int(b)) for e, b in zip(self._all_edges, self._edge_buckets, strict=True) if b < self.nR
        ]
        self._paths: dict[tuple[str, str], tuple[str, ...]] = {}
        self._routes: dict[tuple, str] = {}
        self._rid_edges: dict[str, list[str]] = {}
        self.veh: dict[str, tuple[int, int, int]] = {}  # id -> (route, origin node, destination code)
        from mixflow.plants.route_times import ExperiencedTimes

        self.experienced = ExperiencedTimes(
            len(self.spec.routes), window_s=self.cfg.experienced_window_s, min_trips=self.cfg.experienced_min_trips
        )
        self._rerouting: dict[str, str] = {}  # equipped vehicle -> the route id it was last seen on
        self.rerouted = 0  # equipped vehicles' route changes seen
        self.left_route_set = 0  # of those, onto a path that is none of the OD pair's routes
        self.teleports_by_place: dict[str, int] = {}
        self._log_offset = 0
        self._red: set[str] = set()  # actuators not all green now
        self._held: set[str] = set()  # vehicles of a held type
        self._guided_veh: set[str] = set()  # vehicles of GUIDED_TYPE (or its held type)
        self._rid_actuators: dict[str, tuple[tuple[int, str], ...]] = {}
        self.held_max = 0
        self.generated = 0
        self.arrived = 0
        self.off_road_max = 0
        self.route_departures = np.zeros(len(self.spec.routes), dtype=np.int64)
        self.step = 0
        self.max_error = 0
        self.controls = np.ones(self.spec.n_controls)
        self.guided = np.zeros(len(self.spec.od_pairs), bool)
        self._programs: dict[str, float] = {}
        for tls in self.lay.programs:  # all green, explicitly (the base program for no control)
            self._set_green(tls, 1.0)
        self.share = np.array(
            [1.0 / len(rs) for rs in self.spec.od_route_index if len(rs) > 1 for _ in rs], dtype=float
        )
        self._counters = self._counting_edges()
        n_legs = len(self.spec.arrays.leg_region)
        self.leg_distance_m = np.zeros(n_legs)  # the route lengths of the ended legs
        self.leg_completions = np.zeros(n_legs)  # legs ended: trip ends, boundary crossings, on-ramp entries
        self._veh_leg_m: dict[str, dict] = {}  # vehicle (departed while measured) -> {region: its leg's length}
        self._rid_leg_m: dict[str, dict] = {}
        self.production_series: list[list[float]] = []  # [step][region] veh m/s
        self.leg_acc_series: list[list[float]] = []  # [step][leg] veh on the road
        nb = len(self.spec.boundary_labels)
        self.cum_counts = {
            "boundary": np.zeros(nb),
            "onramp_in": np.zeros(self.nO),
            "onramp_out": np.zeros(self.nO),
            "offramp_out": np.zeros(self.nF),
        }
        self._prev_ids = {e: set() for e, _, _ in self._counters}
        self._rep_edges = [self._route_edges(y, 0, None, None) for y in range(len(self.spec.routes))]
        self._insert_initial(r_init)
        # one SUMO second inserts the initial vehicles: plant time 0 is SUMO time 1 from here on
        nb, no = len(self.spec.boundary_labels), self.nO
        self._second(np.zeros(nb), np.zeros(no), np.zeros(no), np.zeros(self.nR + self.nE))
        for v in self.cum_counts.values():  # counted from plant time 0 on
            v[:] = 0.0
        self.leg_completions[:] = 0.0
        self.route_times = self._measure_route_times()
        self._last = None
        return self.observe()

    def close(self) -> None:
        if self._started:
            self.tc.close()
            self._started = False
        shutil.rmtree(self._files, ignore_errors=True)

    # ------------------------------------------------------------------ routes
    def _path(self, a: str, b: str) -> tuple[str, ...]:
        key = (a, b)
        p = self._paths.get(key)
        if p is None:
            if a == b:
                p = (a,)
            else:
                p = tuple(self.tc.simulation.findRoute(a, b).edges)
                if not p:
                    raise RuntimeError(f"SUMO finds no path from edge {a} to edge {b}")
            self._paths[key] = p
        return p

    def _join(self, wps: list[str]) -> list[str]:
        edges = [wps[0]]
        for b in wps[1:]:
            if b == edges[-1]:
                continue
            edges.extend(self._path(edges[-1], b)[1:])
        return edges

    def _route_edges(self, y: int, li: int, origin: str | None, dest: str | None, entry_cell: int | None = None):
        """SUMO edges of route ``y`` from its leg ``li`` on (that leg started inside its region or at
        mainline cell ``entry_cell``), from edge ``origin`` (default: the representative) to ``dest``."""
        rt = self.spec.routes[y]
        legs = list(rt.legs[li:])
        first = legs[0]
        if li > 0 and isinstance(first, RegionLeg):
            legs[0] = RegionLeg(first.region, "interior", None, first.end, first.end_ref)
        if entry_cell is not None:
            assert isinstance(first, ExpresswayLeg)
            legs[0] = ExpresswayLeg(
                first.expressway, entry_cell, False, first.exit_cell, first.to_offramp, first.exit_region
            )
        wps = route_waypoints(self.lay, Route(rt.nodes, tuple(legs)))
        picked = [w.edge for w in wps]
        if origin is not None:
            picked[0] = origin
        if dest is not None and wps[-1].kind == "region":
            picked[-1] = dest
        for k in range(1, len(wps) - 1):  # of a boundary's links, the one on the shortest way
            w = wps[k]
            if len(w.edges) > 1:
                nxt = picked[k + 1]
                best = min(
                    w.edges,
                    key=lambda e: (len(self._path(picked[k - 1], e)) + len(self._path(e, nxt)), w.edges.index(e)),
                )
                picked[k] = best
        return self._join(picked)

    def _route_id(self, y: int, li: int, origin: str, dest: str | None, entry_cell: int | None = None) -> str:
        key = (y, li, origin, dest, entry_cell)
        rid = self._routes.get(key)
        if rid is None:
            rid = f"r{len(self._routes)}"
            edges = self._route_edges(y, li, origin, dest, entry_cell)
            self.tc.route.add(rid, edges)
            self._routes[key] = rid
            self._rid_edges[rid] = edges
        return rid

    def _dest_code(self, y: int) -> int:
        rt = self.spec.routes[y]
        d = rt.destination
        return self.ridx[d] if d in self.ridx else self.nR + self.eidx[d]

    def _measure_route_times(self) -> np.ndarray:
        """Each route's travel time as the travellers know it ([plant.sumo] route_choice): the edges' times now
        summed along its representative path, or the experienced times of its recent trips (falling back to
        the first where too few), mixflow.plants.route_times."""
        get = self.tc.edge.getTraveltime
        now = np.array([sum(get(e) for e in edges) for edges in self._rep_edges], dtype=float)
        if self.route_choice == "experienced":
            return self.experienced.times(self.step * self.ts, now)
        return now

    # ------------------------------------------------------------------ vehicles
    def _add(
        self,
        vid: str,
        rid: str,
        y: int,
        origin_node: int,
        *,
        lane="best",
        pos="base",
        speed="max",
        t=None,
        guided=False,
    ) -> None:
        """Add vehicle ``vid`` on route ``rid`` (mixflow route ``y``); ``t``: its departure (a trip whose time
        counts in the experienced route times: not one placed on the road at the start). With route_choice
        "sumo" SUMO gives a share of the drivers its rerouting device (its own seeded draw), a ``guided`` one
        (complying with guidance) never: it is of the vehicle type that has none."""
        dest = self._dest_code(y)
        arrival = "random" if dest < self.nR else "max"  # a trip into a region ends anywhere on its last street
        vtype = GUIDED_TYPE if guided and self.route_choice == "sumo" else "DEFAULT_VEHTYPE"
        if vtype == GUIDED_TYPE:
            self._guided_veh.add(vid)
        if self._red and self._crosses_red(self._actuators_of(rid), 0):
            vtype = HELD_TYPE[vtype]
            self._held.add(vid)
        self.tc.vehicle.add(
            vid, rid, typeID=vtype, depart="now", departLane=lane, departPos=pos, departSpeed=speed, arrivalPos=arrival
        )
        self.veh[vid] = (y, origin_node, dest)
        self.generated += 1
        if t is not None:
            self.experienced.depart(vid, y, t)
        if self.route_choice == "sumo" and not guided:
            self._rerouting[vid] = rid  # (equipped or not: a route SUMO changed shows in its id)

    def _random_street(self, region: str, rng, avoid: str | None = None) -> str:
        edges = self.street_edges[region]
        e = edges[int(rng.integers(len(edges)))]
        if e == avoid and len(edges) > 1:
            e = edges[(edges.index(e) + 1 + int(rng.integers(len(edges) - 1))) % len(edges)]
        return e

    def _insert_initial(self, rng) -> None:
        from mixflow.model.state import initial_state

        spec, A, tc = self.spec, self.spec.arrays, self.tc
        st = initial_state(spec)
        nr0 = spec.initial["region_veh"]
        placed: dict[str, list[tuple[int, int, str | None, int, int | None]]] = {}  # edge -> vehicles
        # region legs
        for r, region in enumerate(spec.region_names):
            legs = np.flatnonzero(A.leg_region == r)
            if len(legs) == 0:
                continue
            counts = _largest_remainder(st.n[0, legs], round(float(nr0[r])))
            node = spec.origin_nodes.index(region) if region in spec.origin_nodes else 0
            streets = self.street_edges[region]
            room = np.array([tc.lane.getLength(f"{e}_0") * tc.edge.getLaneNumber(e) for e in streets])
            room = room / room.sum()  # streets drawn in proportion to their lane length
            for lg, m in zip(legs, counts, strict=True):
                y = int(A.leg_route[lg])
                li = self._route_leg_index(y, int(lg))
                for j in rng.choice(len(streets), size=int(m), p=room):
                    e = streets[int(j)]
                    dest = self._random_street(region, rng, avoid=e) if self._dest_code(y) < self.nR else None
                    placed.setdefault(e, []).append((y, li, dest, node, None))
        # mainline cells
        for g in range(self.nG):
            e = int(A.g_exp[g])
            name = spec.expressway_names[e]
            total = round(float(spec.initial["density_veh_m"][e] * A.e_ls[e]))
            cls = [c for c in range(int(A.e_ncls[e])) if A.y_exp_a[A.c_route[e, c]] <= g <= A.y_exp_b[A.c_route[e, c]]]
            if total <= 0 or not cls:
                continue
            w = st.K[0, g, cls]
            counts = _largest_remainder(w if w.sum() > 0 else np.ones(len(cls)), total)
            edge = self.lay.carriageways[name].edges[g - int(A.e_first[e])]
            node = spec.origin_nodes.index(name) if name in spec.origin_nodes else 0
            for c, m in zip(cls, counts, strict=True):
                y = int(A.c_route[e, c])
                li = next(i for i, leg in enumerate(spec.routes[y].legs) if isinstance(leg, ExpresswayLeg))
                for _ in range(int(m)):
                    dest = (
                        self._random_street(spec.routes[y].destination, rng) if self._dest_code(y) < self.nR else None
                    )
                    placed.setdefault(edge, []).append((y, li, dest, node, g - int(A.e_first[e]) + 1))
        k = 0
        for edge, vehs in placed.items():
            lanes = tc.edge.getLaneNumber(edge)
            length = tc.lane.getLength(f"{edge}_0")
            kind = self.lay.edge_kind.get(edge, ("", ""))[0]
            lane0, nl = 0, lanes
            if kind == "cell":
                cw = self.lay.carriageways[self.lay.edge_kind[edge][1]]
                lane0, nl = lanes - cw.lanes, cw.lanes  # the mainline lanes (acceleration lanes are the rightmost)
            per_lane = -(-len(vehs) // nl)
            pos_of = [(i // nl + 0.5) * length / per_lane for i in range(len(vehs))]
            # evenly spaced, over the lanes. Micro: the ones furthest downstream first, so that each follows a
            # vehicle already there (it inserts a vehicle only where the one behind can still brake). Meso: one
            # vehicle per segment in turn, since a vehicle its segment cannot take holds back the rest of the edge
            order = list(reversed(range(len(vehs))))
            if self.mode == "meso":
                seg = [int(x // MESO_SEGMENT_M) for x in pos_of]
                rank = [sum(1 for j in range(i) if seg[j] == seg[i]) for i in range(len(vehs))]
                order.sort(key=lambda i: (rank[i], -pos_of[i]))
            for i in order:
                y, li, dest, node, cell = vehs[i]
                rid = self._route_id(y, li, edge, dest, cell)
                pos = pos_of[i]
                self._add(f"i{k}", rid, y, node, lane=str(lane0 + i % nl), pos=f"{min(pos, length - 0.1):.2f}")
                k += 1

    def _route_leg_index(self, y: int, lg: int) -> int:
        """The position in ``routes[y].legs`` of the spec's region leg ``lg``."""
        A = self.spec.arrays
        k = list(A.y_legs[y][: A.y_nlegs[y]]).index(lg)
        region_legs = [i for i, leg in enumerate(self.spec.routes[y].legs) if isinstance(leg, RegionLeg)]
        return region_legs[k]

    def _depart(self, t0: float, t1: float, route_count: np.ndarray) -> None:
        spec = self.spec
        sl = self.dep.between(t0, t1)
        for i in range(sl.start, sl.stop):
            d = int(self.dep.od[i])
            y, complied = choose_route(
                spec,
                d,
                self.route_times,
                self.controls,
                guided=bool(self.guided[d]),
                compliance=self.compliance,
                rng=self.rng,
            )
            o, dn = spec.od_pairs[d]
            if o in self.ridx:
                origin = self._random_street(o, self.rng)
            else:
                origin = self.lay.carriageways[o].first_edge
            dest = self._random_street(dn, self.rng, avoid=origin) if dn in self.ridx else None
            rid = self._route_id(y, 0, origin, dest)
            # a trip from a region starts anywhere on its first street (random point to random point, as the
            # trip lengths of Section III-C), one from an expressway at its upstream end
            self._add(
                f"v{i}",
                rid,
                y,
                self.origin_of_route[y],
                pos="random" if o in self.ridx else "base",
                t=t0,
                guided=complied,
            )
            if self.measure:
                self._veh_leg_m[f"v{i}"] = self._leg_lengths(rid, self._rid_edges[rid], o in self.ridx, dn in self.ridx)
            route_count[y] += 1
            self.route_departures[y] += 1

    # ------------------------------------------------------------------ actuators
    def _meter_program(self, tls: str, eta: float) -> tuple[float, float]:
        """(cycle, green) in whole seconds of a meter releasing one vehicle per lane per green at rate ``eta``
        times the ramp's capacity ([plant.sumo] meter = "one_per_green"): a 2 s green every 3600 / (rate per
        lane) s, bounded to [meter_min_cycle_s, meter_max_cycle_s]; all green (0 red) where that cycle is
        shorter than the bound, all red (0 green) at eta = 0, the bound's rate where it is longer."""
        cfg = self.cfg
        cap_h, lanes = self._meters[tls]
        rate = float(eta) * cap_h / lanes  # veh/h per lane
        if rate <= 0:
            return cfg.meter_max_cycle_s, 0.0
        cycle = 3600.0 / rate
        if cycle < cfg.meter_min_cycle_s:
            return cfg.meter_min_cycle_s, cfg.meter_min_cycle_s
        cycle = float(max(round(min(cycle, cfg.meter_max_cycle_s)), 3))
        return cycle, 2.0

    def _set_green(self, tls: str, frac: float) -> None:
        cycle, n_links = self.lay.programs[tls]
        if tls in self._meters and self.cfg.meter == "one_per_green":
            cycle, g = self._meter_program(tls, frac)
        else:
            g = round(float(frac) * cycle)
        if self._programs.get(tls) == (cycle, g):
            return
        P = self.tc.trafficlight.Phase
        if g >= cycle:
            phases = [P(cycle, "G" * n_links)]
        elif g <= 0:
            phases = [P(cycle, "r" * n_links)]
        else:
            phases = [P(g, "G" * n_links), P(cycle - g, "r" * n_links)]
        self.tc.trafficlight.setProgramLogic(tls, self.tc.trafficlight.Logic(PROGRAM_ID, 0, 0, phases))
        self._programs[tls] = (cycle, g)

    def apply(self, controls, guided) -> None:
        spec = self.spec
        c = np.asarray(controls, float)
        self.controls = c.copy()
        self.guided = np.asarray(guided, bool).copy()
        sl = spec.control_slices()
        for b, u in zip(spec.boundary_labels, c[sl["perimeter"]], strict=True):
            f, t = b.split(":")
            self._set_green(self.lay.gates[(f, t)].tls_id, u)
        for lab, eta in zip(spec.onramp_labels, c[sl["metering"]], strict=True):
            r, e = lab.split(":")
            self._set_green(self.lay.onramps[(r, e)].meter_tls, eta)
        if self.holds:
            red = {tls for tls, (cycle, g) in self._programs.items() if g < cycle}
            if red != self._red:
                self._red = red
                self._update_holds(list(self.veh))

    # ------------------------------------------------------------------ actuators that hold
    def _actuators_of(self, rid: str, edges=None) -> tuple[tuple[int, str], ...]:
        """(position in the route of the edge past the actuator, the actuator) for each gate or meter on route
        ``rid`` (its ``edges``, where it is not one of ours: SUMO's rerouting made it)."""
        got = self._rid_actuators.get(rid)
        if got is None:
            if edges is None:
                edges = self._rid_edges.get(rid) or self.tc.route.getEdges(rid)
            got = tuple((i, self._past_actuator[e]) for i, e in enumerate(edges) if e in self._past_actuator)
            self._rid_actuators[rid] = got
        return got

    def _crosses_red(self, actuators, index: int) -> bool:
        return any(i > index and tls in self._red for i, tls in actuators)

    def _update_holds(self, vehicles) -> None:
        """Give each vehicle the held type (never teleported) while its route, from the edge it is on, still
        crosses an actuator that is not all green, and its own type again once it does not."""
        tc = self.tc
        for v in vehicles:
            try:
                rid = tc.vehicle.getRouteID(v)
                want = self._crosses_red(self._actuators_of(rid), max(tc.vehicle.getRouteIndex(v), 0))
                if want == (v in self._held):
                    continue
                base = GUIDED_TYPE if v in self._guided_veh else "DEFAULT_VEHTYPE"
                tc.vehicle.setType(v, HELD_TYPE[base] if want else base)
            except tc.TraCIException:  # (not known to SUMO at the moment: teleporting, or not yet inserted)
                continue
            (self._held.add if want else self._held.discard)(v)
        self.held_max = max(self.held_max, len(self._held))

    def _count_teleport(self, edge: str) -> None:
        b = self._bucket_of.get(edge)
        place = self._place_name(self._edge_bucket(edge) if b is None else b)
        self.teleports_by_place[place] = self.teleports_by_place.get(place, 0) + 1

    def _read_teleports(self) -> None:
        """Meso: count the teleports SUMO logged since the last call by the place they started from (SUMO writes
        its log in blocks: the last few may come later; micro counts them as they start)."""
        if self.mode != "meso":
            return
        try:
            with open(self._log_file, "rb") as f:
                f.seek(self._log_offset)
                data = f.read()
        except FileNotFoundError:
            return
        end = data.rfind(b"\n") + 1  # whole lines only
        self._log_offset += end
        for m in _TELEPORT.finditer(data[:end].decode("utf-8", "replace")):
            self._count_teleport(m.group(1))

    # ------------------------------------------------------------------ measuring
    def _counting_edges(self) -> list[tuple[str, str, int]]:
        """(edge, what it counts, index): vehicles entering a gate's far half ("boundary"), entering an
        on-ramp ("onramp_in"), leaving a metered stretch onto the mainline ("onramp_out"), leaving an
        off-ramp into its region ("offramp_out"): the loop detectors of a traffic centre."""
        out = []
        for b, lab in enumerate(self.spec.boundary_labels):
            f, t = lab.split(":")
            out += [(e_out, "boundary", b) for _, e_out in self.lay.gates[(f, t)].links]
        for o, lab in enumerate(self.spec.onramp_labels):
            r, e = lab.split(":")
            ramp = self.lay.onramps[(r, e)]
            out += [(ramp.queue_edge, "onramp_in", o), (ramp.metered_edge, "onramp_out", o)]
        for f, lab in enumerate(self.spec.offramp_labels):
            e, r = lab.split(":")
            out.append((self.lay.offramps[(e, r)].edge, "offramp_out", f))
        return out

    def _counts(self) -> tuple[np.ndarray, list[str], list[str]]:
        """(vehicles per bucket, ids waiting for insertion, ids of the vehicles off every edge).

        Vehicles on the road are counted on their edges. SUMO also holds vehicles on no edge while it
        teleports them (in meso they wait there for a free segment): those count in the bucket of
        the edge their route is at, found vehicle by vehicle when SUMO's count of vehicles still
        expected exceeds those on edges and waiting."""
        tc = self.tc
        get = tc.edge.getLastStepVehicleNumber
        n = np.array([get(e) for e in self._all_edges], dtype=float)
        counts = np.bincount(self._edge_buckets, weights=n, minlength=self.n_buckets)
        pending = list(tc.simulation.getPendingVehicles())
        off: list[str] = []
        if tc.simulation.getMinExpectedNumber() > int(round(counts.sum())) + len(pending):
            off = sorted(self.veh.keys() - set(tc.vehicle.getIDList()) - set(pending))
            for v in off:
                route = tc.vehicle.getRoute(v)
                e = route[min(max(tc.vehicle.getRouteIndex(v), 0), len(route) - 1)] if route else ""
                counts[self._bucket_of.get(e, self.b_other)] += 1
            self.off_road_max = max(self.off_road_max, len(off))
        return counts, pending, off

    def _leg_done(self, v: str, y: int, region: int) -> None:
        """Vehicle ``v`` (route ``y``) ended its leg in ``region``: the distance it drove on it counts, unless
        it was placed mid-leg at t = 0 or began the leg before the measuring did."""
        lg = self.leg_of.get((int(y), int(region)))
        lengths = self._veh_leg_m.get(v)
        if lg is not None and lengths is not None and region in lengths:
            self.leg_completions[lg] += 1
            self.leg_distance_m[lg] += lengths[region]

    def _leg_lengths(self, rid: str, edges: list[str], random_start: bool, random_end: bool) -> dict[int, float]:
        """{region: length of the route's stretch in it (m)}: its streets and boundary halves there, the first
        and last street counted half where the trip starts or ends at a random point of it."""
        got = self._rid_leg_m.get(rid)
        if got is None:
            got = {}
            last = len(edges) - 1
            for i, e in enumerate(edges):
                r = self._bucket_of.get(e, self.b_other)
                if r >= self.nR:
                    continue
                length = self.tc.lane.getLength(f"{e}_0")
                if (i == 0 and random_start) or (i == last and random_end):
                    length *= 0.5
                got[r] = got.get(r, 0.0) + length
            self._rid_leg_m[rid] = got
        return got

    def _leg_done_by_id(self, v: str, region: int) -> None:
        info = self.veh.get(v)
        if info is not None:
            self._leg_done(v, info[0], region)

    def _region_vehicles(self, off: list[str]) -> list[tuple[str, int]]:
        """(vehicle, region) of every vehicle counted in a region (those off the road by their route's edge)."""
        get_ids = self.tc.edge.getLastStepVehicleIDs
        on_region = [(v, r) for e, r in self._region_edges for v in get_ids(e)]
        for v in off:
            route = self.tc.vehicle.getRoute(v)
            e = route[min(max(self.tc.vehicle.getRouteIndex(v), 0), len(route) - 1)] if route else ""
            if self._bucket_of.get(e, self.b_other) < self.nR:
                on_region.append((v, self._bucket_of[e]))
        return on_region

    def _sample_production(self) -> None:
        """Each region's production now (the sum of its vehicles' speeds, veh m/s) and its vehicles by route
        leg: the data of eq. (13)."""
        speed = self.tc.vehicle.getSpeed
        prod = np.zeros(self.nR)
        legs = np.zeros(len(self.leg_key))
        for v, r in self._region_vehicles([]):  # on the road (those off it, teleporting, drive nowhere)
            sp = max(float(speed(v)), 0.0)
            prod[r] += sp
            info = self.veh.get(v)
            lg = self.leg_of.get((info[0], r)) if info is not None else None
            if lg is not None:
                legs[lg] += 1
        self.production_series.append(prod.tolist())
        self.leg_acc_series.append(legs.tolist())

    def measurements(self) -> dict:
        """What a calibration of the controller's model needs (with ``measure=True``): per step of T_s each
        region's production (veh m/s) and the vehicles on each region leg; per region leg the legs ended (by
        the vehicles that departed in the run) and the sum of their lengths along the vehicles' routes."""
        return {
            "production_veh_m_s": np.array(self.production_series, float),
            "leg_acc": np.array(self.leg_acc_series, float),
            "leg_distance_m": self.leg_distance_m.copy(),
            "leg_completions": self.leg_completions.copy(),
            "leg_key": list(self.leg_key),
            "leg_region": [int(x) for x in self.spec.arrays.leg_region],
        }

    def _place_name(self, bucket: int) -> str:
        """A bucket's name for a report: the region, ``E.c`` (mainline cell c of E), an on- or off-ramp, other."""
        spec = self.spec
        if bucket < self.nR:
            return spec.region_names[bucket]
        if bucket < self.b_on0:
            g = bucket - self.b_cell0
            e = int(spec.arrays.g_exp[g])
            return f"{spec.expressway_names[e]}.{g - int(spec.arrays.e_first[e]) + 1}"
        if bucket < self.b_off0:
            return f"onramp {spec.onramp_labels[bucket - self.b_on0]}"
        if bucket < self.b_other:
            return f"offramp {spec.offramp_labels[bucket - self.b_off0]}"
        return "other"

    def _route_of_path(self, v: str, edges) -> int:
        """The mixflow route of vehicle ``v``'s OD pair whose regions and expressways its SUMO path passes in
        order, or -1 (a path that is none of them: SUMO's rerouting may leave mixflow's route set)."""
        y0 = self.veh[v][0]
        rt = self.spec.routes[y0]
        nodes = []
        for e in edges:
            b = self._bucket_of.get(e, self.b_other)
            name = self.spec.region_names[b] if b < self.nR else None
            if name is None and self.b_cell0 <= b < self.b_on0:
                name = self.spec.expressway_names[int(self.spec.arrays.g_exp[b - self.b_cell0])]
            if name is not None and (not nodes or nodes[-1] != name):
                nodes.append(name)
        od = self.spec.od_pairs.index((rt.origin, rt.destination))
        for y in self.spec.od_route_index[od]:
            if list(self.spec.routes[y].nodes) == nodes:
                return int(y)
        return -1

    def _follow_rerouting(self) -> None:
        """Equipped vehicles whose route SUMO changed: counted on the mixflow route their path now is (in the
        records, the observation and the experienced times), or as having left the route set."""
        tc = self.tc
        for v, rid in list(self._rerouting.items()):
            try:
                now = tc.vehicle.getRouteID(v)
            except tc.TraCIException:  # (not known to SUMO at the moment)
                continue
            if now == rid:
                continue
            self._rerouting[v] = now
            self.rerouted += 1
            y = self._route_of_path(v, tc.vehicle.getRoute(v))
            if y < 0:
                self.left_route_set += 1
                continue
            _, origin_node, dest = self.veh[v]
            self.veh[v] = (y, origin_node, dest)
            self.experienced.reroute(v, y)
            if self._red:
                self._update_holds([v])

    def _second(self, boundary, on_in, on_out, done) -> None:
        """One SUMO step of 1 s, its arrivals, teleports and crossings added to the counters."""
        tc = self.tc
        tc.simulationStep()
        now = tc.simulation.getTime() - 1.0  # plant time (SUMO's first second placed the initial state)
        for v in tc.simulation.getStartingTeleportIDList():  # (micro; meso's list stays empty: its log says)
            try:
                route = tc.vehicle.getRoute(v)
                e = route[min(max(tc.vehicle.getRouteIndex(v), 0), len(route) - 1)] if route else ""
            except tc.TraCIException:  # teleported beyond its last edge, so ended: where its trip ends
                d = self.veh[v][2] if v in self.veh else self.b_other
                e = self.street_edges[self.spec.region_names[d]][0] if d < self.nR else ""
            self._count_teleport(e)
        for v in tc.simulation.getArrivedIDList():
            info = self.veh.pop(v, None)
            self._held.discard(v)
            self._guided_veh.discard(v)
            self.arrived += 1
            self.experienced.arrive(v, now)
            self._rerouting.pop(v, None)
            if info is not None:
                done[info[2]] += 1
                if self.measure and info[2] < self.nR:
                    self._leg_done(v, info[0], info[2])
                self._veh_leg_m.pop(v, None)
        cum = self.cum_counts
        for e, what, i in self._counters:
            cur = set(tc.edge.getLastStepVehicleIDs(e))
            prev = self._prev_ids[e]
            if what in ("boundary", "onramp_in"):  # vehicles entering: each ends its leg in the region it leaves
                new = cur - prev
                m = len(new)
                (boundary if what == "boundary" else on_in)[i] += m
                if self.measure:
                    left = self._b_from[i] if what == "boundary" else self._o_region[i]
                    for v in new:
                        self._leg_done_by_id(v, left)
            elif what == "onramp_out":
                m = len(prev - cur)
                on_out[i] += m
            else:
                m = len(prev - cur)
            cum[what][i] += m
            self._prev_ids[e] = cur

    def advance(self, n_steps: int) -> np.ndarray:
        spec, A = self.spec, self.spec.arrays
        g = self.groups
        n = min(int(n_steps), spec.n_steps - self.step)
        rows = np.zeros((max(n, 0), len(self.columns)))
        nR, nB, nO = self.nR, len(spec.boundary_labels), self.nO
        for k in range(max(n, 0)):
            t_start = (self.step + k) * self.ts
            boundary = np.zeros(nB)
            on_in = np.zeros(nO)
            on_out = np.zeros(nO)
            done = np.zeros(nR + self.nE)
            route_count = np.zeros(len(spec.routes))
            tts = 0.0
            for s in range(self.spt):
                t = t_start + s
                self._depart(t, t + 1.0, route_count)
                self._second(boundary, on_in, on_out, done)
                tts += float(self.generated - self.arrived)  # in the network or waiting, for 1 s
            if self._rerouting:
                self._follow_rerouting()
            if self._held:  # those past their red actuators teleport as any other again
                self.held_max = max(self.held_max, len(self._held))
                self._update_holds(list(self._held))
            counts, pending, _ = self._counts()
            if self.measure:
                self._sample_production()
            queue = np.zeros(len(spec.origin_nodes))
            for v in pending:
                info = self.veh.get(v)
                queue[info[1] if info is not None else 0] += 1
            inside = int(round(counts.sum()))
            err = self.generated - (self.arrived + inside + len(pending))
            self.max_error = max(self.max_error, abs(err))
            row = rows[k]
            ts = self.ts
            row[g["region_acc"]] = counts[:nR]
            cells = counts[self.b_cell0 : self.b_on0]
            ramps = np.zeros(self.nE)
            np.add.at(ramps, np.asarray(A.o_exp, np.int64), counts[self.b_on0 : self.b_off0])
            np.add.at(ramps, np.asarray(A.f_exp, np.int64), counts[self.b_off0 : self.b_other])
            exp_acc = np.zeros(self.nE)
            np.add.at(exp_acc, np.asarray(A.g_exp, np.int64), cells)
            row[g["exp_acc"]] = exp_acc
            row[g["ramp_acc"]] = ramps
            out_of = np.zeros(nR)
            np.add.at(out_of, np.asarray(A.b_from, np.int64), boundary)
            row[g["region_M"]] = (done[:nR] + out_of) / ts
            f_of = np.zeros(nR)
            np.add.at(f_of, np.asarray(A.o_region, np.int64), on_in)
            row[g["region_F"]] = f_of / ts
            row[g["region_done"]] = done[:nR] / ts
            row[g["exp_out"]] = done[nR:] / ts
            row[g["boundary_flow"]] = boundary / ts
            row[g["onramp_flow"]] = on_out / ts
            row[g["queue"]] = queue
            j = 0
            for routes in spec.od_route_index:
                if len(routes) < 2:
                    continue
                c = route_count[list(routes)]
                if c.sum() > 0:
                    self.share[j : j + len(routes)] = c / c.sum()
                j += len(routes)
            row[g["share"]] = self.share
            row[g["density"]] = cells / np.asarray(A.e_ls, float)[np.asarray(A.g_exp, np.int64)] * 1000.0  # veh/km
            row[g["tts"]] = tts
            row[g["cons_err"]] = err
            row[g["held"]] = 0.0
            self.route_times = self._measure_route_times()
            self._last = row.copy()
        self.step += max(n, 0)
        return rows

    def observe(self) -> Observation:
        spec, A = self.spec, self.spec.arrays
        counts, pending, off = self._counts()
        legs = np.zeros(len(A.leg_region))
        for v, r in self._region_vehicles(off):
            info = self.veh.get(v)
            lg = self.leg_of.get((info[0], r)) if info is not None else None
            if lg is None:
                lg = self.first_leg_of_region.get(r)
            if lg is not None:
                legs[lg] += 1
        queue = np.zeros(len(spec.origin_nodes))
        for v in pending:
            info = self.veh.get(v)
            queue[info[1] if info is not None else 0] += 1
        flows = {}
        if self._last is not None:
            flows = {
                k: self._last[self.groups[k]].copy()
                for k in ("region_M", "region_F", "boundary_flow", "onramp_flow", "exp_out")
            }
        flows["counts"] = {k: v.copy() for k, v in self.cum_counts.items()}
        lr = np.asarray(A.e_lr, float)
        return Observation(
            time_s=self.step * self.ts,
            step=self.step,
            region_accumulation=counts[: self.nR].copy(),
            cell_density=counts[self.b_cell0 : self.b_on0] / np.asarray(A.e_ls, float)[np.asarray(A.g_exp, np.int64)],
            onramp_density=counts[self.b_on0 : self.b_off0] / lr[np.asarray(A.o_exp, np.int64)],
            offramp_density=counts[self.b_off0 : self.b_other] / lr[np.asarray(A.f_exp, np.int64)],
            origin_queue=queue,
            flows=flows,
            leg_accumulation=legs,
            route_travel_time_s=self.route_times.copy(),
            state=None,
        )

    def teleports(self) -> int:
        """Teleports so far, from SUMO's statistics (by place: :meth:`stats`, from SUMO's log of warnings)."""
        try:
            return int(float(self.tc.simulation.getParameter("", "stats.teleports.total")))
        except Exception:  # noqa: BLE001 - an older SUMO: its teleport counter
            return int(self.tc.simulation.getStartingTeleportNumber())

    def stats(self) -> dict:
        pending = len(self.tc.simulation.getPendingVehicles())
        self._read_teleports()
        return {
            "mode": self.mode,
            "seed": self.seed,
            "vehicles_generated": int(self.generated),
            "trips_completed": int(self.arrived),
            "in_network_at_end": int(self.generated - self.arrived - pending),
            "never_inserted": int(pending),
            "teleports": self.teleports(),
            "teleports_by_place": dict(sorted(self.teleports_by_place.items())),
            "actuators_hold": bool(self.cfg.actuators_hold),
            "time_to_teleport_s": float(self.time_to_teleport_s),
            "held_at_actuators_max": int(self.held_max),
            "route_choice": self.route_choice,
            "rerouted": int(self.rerouted),
            "rerouted_off_the_route_set": int(self.left_route_set),
            "max_off_road": int(self.off_road_max),
            "conservation_error_veh": int(self.max_error),
            "routes_built": len(self._routes),
            "departures_by_route": {
                rt.label: int(n) for rt, n in zip(self.spec.routes, self.route_departures, strict=True)
            },
            "sumo_wall_s": time.perf_counter() - self.t0_wall,
        }


# --------------------------------------------------------------------------- the parent's side


class SumoPlant(PlantBase):
    """SUMO as the plant of a closed loop (see the module docstring); use it as a context manager
    or call :meth:`close`, which ends the SUMO child process.

    ``mode``: ``"meso"`` (default) or ``"micro"``; ``seed`` seeds SUMO and the departures and
    route choices; ``compliance`` (default: the scenario's) is the travellers' epsilon;
    ``folder`` keeps the built network (default: a temporary folder removed on close);
    ``timeout_s`` bounds each call into the child (it is killed past it).
    Raises :class:`mixflow.calibration.sumo.SumoMissing` without SUMO or libsumo.
    """

    name = "sumo"

    def __init__(
        self,
        spec: NetworkSpec,
        *,
        mode: str = "meso",
        seed: int = 0,
        compliance: float | None = None,
        folder: str | Path | None = None,
        time_to_teleport_s: float | None = None,
        timeout_s: float | None = 600.0,
        sumo_args: tuple[str, ...] = (),
        measure: bool = False,
    ):
        from mixflow.calibration.sumo import SumoMissing
        from mixflow.plants.remote import Remote
        from mixflow.plants.sumo_network import build_network
        from mixflow.scenario import scenario_to_dict

        if mode not in SUMO_MODES:
            raise ValueError(f"mode must be one of {', '.join(SUMO_MODES)}, not {mode!r}")
        why = libsumo_missing()
        if why is not None:
            raise SumoMissing(why)
        self.spec, self.mode, self.seed = spec, mode, int(seed)
        self.mu_per_s = float(spec.mu_per_s)  # the travellers' logit (eq. 20) and compliance, as the session's
        self.compliance = float(spec.compliance if compliance is None else compliance)
        self._remote = None
        self._tmp = None
        if folder is None:
            self._tmp = tempfile.mkdtemp(prefix="mixflow-sumo-")
            folder = self._tmp
        try:
            net = build_network(spec.scenario, folder)
            self._remote = Remote(
                SumoSession,
                str(net),
                scenario_to_dict(spec.scenario),
                mode=mode,
                seed=self.seed,
                compliance=compliance,
                time_to_teleport_s=time_to_teleport_s,
                sumo_args=tuple(sumo_args),
                measure=measure,
                timeout_s=timeout_s,
            )
        except BaseException:
            self.close()
            raise
        self.net_file = net
        self._step = 0
        self._max_error = 0.0
        self._fresh = True

    # ------------------------------------------------------------------ plant interface
    def reset(self, *, seed: int | None = None) -> Observation:
        if self._fresh and (seed is None or int(seed) == self.seed):
            obs = self._remote.call("observe")
        else:
            if seed is not None:
                self.seed = int(seed)
            obs = self._remote.call("reset", self.seed)
        self._fresh = False
        self._step = 0
        self._max_error = 0.0
        return obs

    def observe(self) -> Observation:
        return self._remote.call("observe")

    def apply(self, controls: np.ndarray, guided: np.ndarray) -> None:
        c, g = self._checked(controls, guided)
        self._fresh = False
        self._remote.call("apply", c, g)

    def advance(self, n_steps: int) -> np.ndarray:
        self._fresh = False
        recs = self._remote.call("advance", int(n_steps))
        check_finite(self.spec, recs, start_step=self._step, what="the SUMO plant")
        limit = sumo_config(self.spec.scenario).max_teleports
        if limit is not None:
            n = self._remote.call("teleports")
            if n > limit:
                where = self._remote.call("stats")["teleports_by_place"]
                worst = ", ".join(f"{k} {v}" for k, v in sorted(where.items(), key=lambda kv: -kv[1])[:3])
                raise PlantFailure(
                    f"SUMO teleported {n} vehicles by t = {(self._step + len(recs)) * float(self.spec.arrays.ts):g} s, "
                    f"more than [plant.sumo] max_teleports = {limit}: the run fails"
                    + (f" (most at {worst})" if worst else "")
                )
        self._step += len(recs)
        if len(recs):
            _, cols, _ = record_layout(self.spec)
            j = cols.index("conservation_error_veh")
            self._max_error = max(self._max_error, float(np.abs(recs[:, j]).max()))
        return recs

    def stats(self) -> dict:
        """What a run's summary reports of the plant: ``{"sumo": {...}}`` (teleports, never_inserted, ...)."""
        return {"sumo": self._remote.call("stats")}

    def measurements(self) -> dict:
        """The calibration data of :meth:`SumoSession.measurements` (the plant made with ``measure=True``)."""
        return self._remote.call("measurements")

    def close(self) -> None:
        if self._remote is not None:
            self._remote.close()
            self._remote = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> SumoPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
