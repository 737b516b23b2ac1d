"""One SUMO simulation (libsumo) of a scenario, measured and actuated step by step: the child's side of the
SUMO plant (:mod:`mixflow.plants.sumo`, whose docstring says what it does and measures)."""

from __future__ import annotations

import shutil
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from mixflow.model.records import record_layout
from mixflow.plants.base import Observation
from mixflow.plants.departures import choose_route, poisson_departures
from mixflow.plants.sumo.actuators import GUIDED_TYPE, HELD_TYPES_XML, Actuators
from mixflow.plants.sumo.detectors import Detectors
from mixflow.plants.sumo.guided import GuidedPaths
from mixflow.plants.sumo.initial import MESO_SEGMENT_M, insert_initial
from mixflow.plants.sumo.measure import Measurement
from mixflow.plants.sumo.places import Places, nearby_streets
from mixflow.plants.sumo.routes import Routes, leg_index
from mixflow.plants.sumo.teleports import Teleports

__all__ = ["SUMO_MODES", "SumoSession"]

SUMO_MODES = ("meso", "micro")


class SumoSession:
    """One SUMO simulation (libsumo) of a scenario, measured and actuated step by step.

    Lives in the child process of a :class:`~mixflow.plants.sumo.plant.SumoPlant`; every public method is called
    through :class:`~mixflow.plants.remote.Remote` and returns picklable values. ``scenario`` is the scenario's
    dict (:func:`mixflow.scenario.scenario_to_dict`), compiled here.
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
        from mixflow.plants.sumo.layout import gateway_edges
        from mixflow.plants.sumo.network import layout
        from mixflow.scenario import parse_scenario, sumo_config

        if mode not in SUMO_MODES:
            raise ValueError(f"mode must be one of {', '.join(SUMO_MODES)}, not {mode!r}")
        self.tc = libsumo
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the parent has seen the scenario's warnings
            sc = parse_scenario(scenario)
        self.spec = spec = compile_spec(sc)
        self.lay = layout(sc)
        self.gateways = gateway_edges(self.lay)  # a guided traveller's via edges (guided_route = "via")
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
        self.places = Places(spec, self.lay)
        self.groups, self.columns, _ = record_layout(spec)
        A = spec.arrays
        self.street_edges = {r: list(self.lay.regions[r].edges) for r in spec.region_names}
        self.street_region = {e: r for r, es in self.street_edges.items() for e in es}
        self.nearby = nearby_streets(self.lay, self.street_edges, self.cfg.trip_radius_m)
        self.origin_of_route = [spec.origin_nodes.index(rt.origin) for rt in spec.routes]
        self.leg_of = {(int(A.leg_route[lg]), int(A.leg_region[lg])): lg for lg in range(len(A.leg_region))}
        self.leg_key = [
            spec.routes[int(A.leg_route[lg])].legs[leg_index(spec, int(A.leg_route[lg]), lg)].trip_length_key
            for lg in range(len(A.leg_region))
        ]
        self.first_leg_of_region = {
            r: int(np.flatnonzero(A.leg_region == r)[0]) for r in range(self.places.nR) if (A.leg_region == r).any()
        }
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

    # ------------------------------------------------------------------ SUMO
    def _args(self, seed: int) -> list[str]:
        from mixflow.sumo_tools import find_sumo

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
        if self.route_choice == "sumo":  # the device on a share of the drivers (a guided one: guided_route, _add)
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
        from mixflow.plants.route_times import ExperiencedTimes

        tc, spec = self.tc, self.spec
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
        self.dep = poisson_departures(spec, r_dep)
        self.places.index(list(tc.edge.getIDList()))
        self.routes = Routes(tc, spec, self.lay, self.places)
        self.veh: dict[str, tuple[int, int, int]] = {}  # id -> (route, origin node, destination code)
        self.experienced = ExperiencedTimes(
            len(spec.routes), window_s=self.cfg.experienced_window_s, min_trips=self.cfg.experienced_min_trips
        )
        self._rerouting: dict[str, str] = {}  # equipped vehicle -> the route id it was last seen on
        self.rerouted = 0  # equipped vehicles' route changes seen
        self.left_route_set = 0  # of those, onto a path that is none of the OD pair's routes
        self.guided_paths = GuidedPaths(tc, self.gateways)  # guided travellers with the device (guided_route)
        self._teleports = Teleports(tc, self.mode, self.places, self._log_file)
        self.generated = 0
        self.arrived = 0
        self.route_departures = np.zeros(len(spec.routes), dtype=np.int64)
        self.step = 0
        self.max_error = 0
        self.controls = np.ones(spec.n_controls)
        self.guided = np.zeros(len(spec.od_pairs), bool)
        self.actuators = Actuators(tc, spec, self.lay, self.cfg, holds=self.holds)
        self.share = np.array([1.0 / len(rs) for rs in spec.od_route_index if len(rs) > 1 for _ in rs], dtype=float)
        self.detectors = Detectors(tc, spec, self.lay, self.places, self.veh)
        self.measurement = (
            Measurement(tc, spec, self.places, self.veh, self.leg_of, self.leg_key) if self.measure else None
        )
        self._rep_edges = [self.routes.edges(y, 0, None, None) for y in range(len(spec.routes))]
        insert_initial(tc, spec, self.lay, self.mode, self.routes, self._add, self._random_street, r_init)
        # one SUMO second inserts the initial vehicles: plant time 0 is SUMO time 1 from here on
        nb, no = len(spec.boundary_labels), self.places.nO
        self._second(np.zeros(nb), np.zeros(no), np.zeros(no), np.zeros(self.places.nR + self.places.nE))
        self.detectors.zero()  # counted from plant time 0 on
        if self.measurement is not None:
            self.measurement.zero()
        self.route_times = self._measure_route_times()
        self._last = None
        return self.observe()

    def close(self) -> None:
        if self._started:
            self.tc.close()
            self._started = False
        shutil.rmtree(self._files, ignore_errors=True)

    # ------------------------------------------------------------------ travellers
    def _measure_route_times(self) -> np.ndarray:
        """Each route's travel time as the travellers know it ([plant.sumo] route_choice): the edges' times now
        summed along its representative path, or the experienced times of its recent trips (falling back to
        the first where too few), mixflow.plants.route_times."""
        get = self.tc.edge.getTraveltime
        now = np.array([sum(get(e) for e in edges) for edges in self._rep_edges], dtype=float)
        if self.route_choice == "experienced":
            return self.experienced.times(self.step * self.ts, now)
        return now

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
        "sumo" SUMO gives a share of the drivers its rerouting device (its own seeded draw); a ``guided`` one
        (complying with guidance) too, held to its route by the route's boundary links and ramps as via edges, with
        ``guided_route = "via"``, and never with ``"fixed"``: then it is of the vehicle type that has none."""
        dest = self.routes.dest_code(y)
        arrival = "random" if dest < self.places.nR else "max"  # a trip into a region ends anywhere on its last street
        fixed = guided and self.route_choice == "sumo" and self.cfg.guided_route == "fixed"
        equipped = self.route_choice == "sumo" and not fixed
        base = GUIDED_TYPE if fixed else "DEFAULT_VEHTYPE"
        vtype = self.actuators.vehicle_type(vid, rid, base, self.routes.edges_of.get(rid))
        self.tc.vehicle.add(
            vid, rid, typeID=vtype, depart="now", departLane=lane, departPos=pos, departSpeed=speed, arrivalPos=arrival
        )
        if guided and equipped:  # SUMO reroutes it through its route's boundary links and ramps only
            self.guided_paths.add(vid, self.routes.edges_of[rid])
        self.veh[vid] = (y, origin_node, dest)
        self.generated += 1
        if t is not None:
            self.experienced.depart(vid, y, t)
        if equipped:
            self._rerouting[vid] = rid  # (equipped or not: a route SUMO changed shows in its id)

    def _random_street(self, region: str, rng, avoid: str | None = None) -> str:
        """A street of ``region`` drawn at random, not ``avoid`` where there is another; with ``[plant.sumo]
        trip_radius_m`` and ``avoid`` a street of ``region`` (a trip's start), one near it."""
        near = self.nearby.get(avoid) if avoid is not None else None
        if near is not None and self.street_region[avoid] == region:
            return near[int(rng.integers(len(near)))]
        edges = self.street_edges[region]
        e = edges[int(rng.integers(len(edges)))]
        if e == avoid and len(edges) > 1:
            e = edges[(edges.index(e) + 1 + int(rng.integers(len(edges) - 1))) % len(edges)]
        return e

    def _depart(self, t0: float, t1: float, route_count: np.ndarray) -> None:
        spec, ridx = self.spec, self.places.ridx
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
            if o in ridx:
                origin = self._random_street(o, self.rng)
            else:
                origin = self.lay.carriageways[o].first_edge
            dest = self._random_street(dn, self.rng, avoid=origin) if dn in ridx else None
            rid = self.routes.route_id(y, 0, origin, dest)
            # a trip from a region starts anywhere on its first street (random point to random point, as the
            # trip lengths of Section III-C), one from an expressway at its upstream end
            self._add(
                f"v{i}",
                rid,
                y,
                self.origin_of_route[y],
                pos="random" if o in ridx else "base",
                t=t0,
                guided=complied,
            )
            if self.measurement is not None:
                self.measurement.depart(f"v{i}", rid, self.routes.edges_of[rid], o in ridx, dn in ridx)
            route_count[y] += 1
            self.route_departures[y] += 1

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
            edges = tc.vehicle.getRoute(v)
            y = self.routes.route_of_path(self.veh[v][0], edges)
            if v in self.guided_paths.path and self.guided_paths.rerouted(v, edges, y == self.veh[v][0]):
                self._rerouting[v] = tc.vehicle.getRouteID(v)  # (the route it is back on)
                continue
            if y < 0:
                self.left_route_set += 1
                continue
            _, origin_node, dest = self.veh[v]
            self.veh[v] = (y, origin_node, dest)
            self.experienced.reroute(v, y)
            if self.actuators.red:
                self.actuators.update_holds([v])

    # ------------------------------------------------------------------ the plant's steps
    def apply(self, controls, guided) -> None:
        c = np.asarray(controls, float)
        self.controls = c.copy()
        self.guided = np.asarray(guided, bool).copy()
        self.actuators.apply(c, self.veh)

    def _second(self, boundary, on_in, on_out, done) -> None:
        """One SUMO step of 1 s, its arrivals, teleports and crossings added to the counters."""
        tc = self.tc
        tc.simulationStep()
        now = tc.simulation.getTime() - 1.0  # plant time (SUMO's first second placed the initial state)
        self._teleports.step(self.veh)
        for v in tc.simulation.getArrivedIDList():
            info = self.veh.pop(v, None)
            self.arrived += 1
            self.experienced.arrive(v, now)
            self._rerouting.pop(v, None)
            self.guided_paths.forget(v)
            self.actuators.forget(v)
            if info is not None:
                done[info[2]] += 1
                if self.measurement is not None:
                    self.measurement.arrived(v, info)
        m = self.measurement
        self.detectors.second(boundary, on_in, on_out, None if m is None else m.leg_done_by_id)

    def advance(self, n_steps: int) -> np.ndarray:
        """Run ``n_steps`` steps of T_s (at most to the horizon); their records, one row per step."""
        spec, p = self.spec, self.places
        n = min(int(n_steps), spec.n_steps - self.step)
        rows = np.zeros((max(n, 0), len(self.columns)))
        for k in range(max(n, 0)):
            t_start = (self.step + k) * self.ts
            boundary = np.zeros(len(spec.boundary_labels))
            on_in = np.zeros(p.nO)
            on_out = np.zeros(p.nO)
            done = np.zeros(p.nR + p.nE)
            route_count = np.zeros(len(spec.routes))
            tts = 0.0
            for s in range(self.spt):
                t = t_start + s
                self._depart(t, t + 1.0, route_count)
                self._second(boundary, on_in, on_out, done)
                tts += float(self.generated - self.arrived)  # in the network or waiting, for 1 s
            if self._rerouting:
                self._follow_rerouting()
            self.actuators.release_passed()
            counts, pending, _ = self.detectors.counts()
            if self.measurement is not None:
                self.measurement.sample(self.detectors)
            err = self.generated - (self.arrived + int(round(counts.sum())) + len(pending))
            self.max_error = max(self.max_error, abs(err))
            self._record(rows[k], counts, self.detectors.origin_queues(pending), boundary, on_in, on_out, done)
            self._update_shares(route_count)
            rows[k][self.groups["share"]] = self.share
            rows[k][self.groups["tts"]] = tts
            rows[k][self.groups["cons_err"]] = err
            self.route_times = self._measure_route_times()
            self._last = rows[k].copy()
        self.step += max(n, 0)
        return rows

    def _record(self, row, counts, queue, boundary, on_in, on_out, done) -> None:
        """A step's record (the model's columns, :func:`mixflow.model.records.record_layout`) from its counts."""
        A, p, g, ts = self.spec.arrays, self.places, self.groups, self.ts
        nR = p.nR
        row[g["region_acc"]] = counts[:nR]
        cells = counts[p.cell0 : p.on0]
        ramps = np.zeros(p.nE)
        np.add.at(ramps, np.asarray(A.o_exp, np.int64), counts[p.on0 : p.off0])
        np.add.at(ramps, np.asarray(A.f_exp, np.int64), counts[p.off0 : p.other])
        exp_acc = np.zeros(p.nE)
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
        row[g["density"]] = cells / np.asarray(A.e_ls, float)[np.asarray(A.g_exp, np.int64)] * 1000.0  # veh/km
        row[g["held"]] = 0.0

    def _update_shares(self, route_count: np.ndarray) -> None:
        """The realised route shares of the step's departures of each OD pair with alternatives (kept where the
        pair had none)."""
        j = 0
        for routes in self.spec.od_route_index:
            if len(routes) < 2:
                continue
            c = route_count[list(routes)]
            if c.sum() > 0:
                self.share[j : j + len(routes)] = c / c.sum()
            j += len(routes)

    def observe(self) -> Observation:
        A, p = self.spec.arrays, self.places
        counts, pending, off = self.detectors.counts()
        legs = np.zeros(len(A.leg_region))
        for v, r in self.detectors.region_vehicles(off):
            info = self.veh.get(v)
            lg = self.leg_of.get((info[0], r)) if info is not None else None
            if lg is None:
                lg = self.first_leg_of_region.get(r)
            if lg is not None:
                legs[lg] += 1
        flows = {}
        if self._last is not None:
            flows = {
                k: self._last[self.groups[k]].copy()
                for k in ("region_M", "region_F", "boundary_flow", "onramp_flow", "exp_out")
            }
        flows["counts"] = {k: v.copy() for k, v in self.detectors.cum.items()}
        lr = np.asarray(A.e_lr, float)
        return Observation(
            time_s=self.step * self.ts,
            step=self.step,
            region_accumulation=counts[: p.nR].copy(),
            cell_density=counts[p.cell0 : p.on0] / np.asarray(A.e_ls, float)[np.asarray(A.g_exp, np.int64)],
            onramp_density=counts[p.on0 : p.off0] / lr[np.asarray(A.o_exp, np.int64)],
            offramp_density=counts[p.off0 : p.other] / lr[np.asarray(A.f_exp, np.int64)],
            origin_queue=self.detectors.origin_queues(pending),
            flows=flows,
            leg_accumulation=legs,
            route_travel_time_s=self.route_times.copy(),
            state=None,
        )

    def measurements(self) -> dict:
        """What a calibration of the controller's model needs (with ``measure=True``):
        :meth:`mixflow.plants.sumo.measure.Measurement.data`."""
        if self.measurement is None:
            raise RuntimeError("the SUMO session was not made with measure=True")
        return self.measurement.data()

    def teleports(self) -> int:
        """Teleports so far, from SUMO's statistics (by place: :meth:`stats`)."""
        return self._teleports.total()

    def stats(self) -> dict:
        pending = len(self.tc.simulation.getPendingVehicles())
        self._teleports.read_log()
        return {
            "mode": self.mode,
            "seed": self.seed,
            "vehicles_generated": int(self.generated),
            "trips_completed": int(self.arrived),
            "in_network_at_end": int(self.generated - self.arrived - pending),
            "never_inserted": int(pending),
            "teleports": self._teleports.total(),
            "teleports_by_place": dict(sorted(self._teleports.by_place.items())),
            "actuators_hold": bool(self.cfg.actuators_hold),
            "time_to_teleport_s": float(self.time_to_teleport_s),
            "held_at_actuators_max": int(self.actuators.held_max),
            "route_choice": self.route_choice,
            "guided_route": self.cfg.guided_route,
            "rerouted": int(self.rerouted),
            "rerouted_off_the_route_set": int(self.left_route_set),
            "guided_kept_on_route": int(self.guided_paths.kept),
            "guided_left_route": int(self.guided_paths.left),
            "max_off_road": int(self.detectors.off_road_max),
            "conservation_error_veh": int(self.max_error),
            "routes_built": len(self.routes),
            "departures_by_route": {
                rt.label: int(n) for rt, n in zip(self.spec.routes, self.route_departures, strict=True)
            },
            "sumo_wall_s": time.perf_counter() - self.t0_wall,
        }
