"""The gates and ramp meters of the SUMO plant: controls as traffic-light programs, and actuators that hold.

Perimeter rate u is the green fraction of a fixed cycle (``gate_cycle_s``), green first, rounded to whole
seconds, written as a complete program with ``trafficlight.setProgramLogic`` (1 -> all green, 0 -> all red); a
program is rewritten only when its value changes, and then starts its cycle anew. Metering rate eta is either the
same (``meter = "block"``, on ``meter_cycle_s``) or a real meter's one vehicle per lane per green
(``"one_per_green"``: a 2 s green every 3600 / (eta times the ramp's capacity per lane) s, within
[``meter_min_cycle_s``, ``meter_max_cycle_s``]).

**Holding** (``[plant.sumo] actuators_hold``, in micro): a vehicle whose route, from the edge it is on, still
crosses a gate or meter that is not all green is of a vehicle type SUMO never teleports (:data:`HELD_TYPE`,
``timeToTeleport="-1"``), and of its own type again once past it or once it is all green; with no actuator
restricting no vehicle changes type.
"""

from __future__ import annotations

import numpy as np

from mixflow.model.spec import NetworkSpec

__all__ = ["Actuators", "GUIDED_TYPE", "HELD_TYPE", "HELD_TYPES_XML", "PROGRAM_ID"]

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


class Actuators:
    """The traffic lights of the gates and meters of one simulation (``tc``: libsumo, started); ``holds``: hold
    vehicles bound across a restricting actuator (the held types must be loaded, :data:`HELD_TYPES_XML`)."""

    def __init__(self, tc, spec: NetworkSpec, lay, cfg, *, holds: bool):
        A = spec.arrays
        self.tc, self.spec, self.lay, self.cfg, self.holds = tc, spec, lay, cfg, bool(holds)
        self.meters = {}  # meter tls -> (the ramp's capacity in veh/h, its lanes)
        eidx = {e: i for i, e in enumerate(spec.expressway_names)}
        for lab in spec.onramp_labels:
            r, e = lab.split(":")
            tls = lay.onramps[(r, e)].meter_tls
            self.meters[tls] = (float(A.e_c2[eidx[e]]) * 3600.0, lay.programs[tls][1])
        # the edge a vehicle enters as it passes an actuator -> the actuator (gate or meter traffic light)
        self.past_actuator = {e_out: g.tls_id for g in lay.gates.values() for _, e_out in g.links}
        self.past_actuator.update({o.metered_edge: o.meter_tls for o in lay.onramps.values()})
        self.programs: dict[str, tuple[float, float]] = {}
        self.red: set[str] = set()  # actuators not all green now
        self.held: set[str] = set()  # vehicles of a held type
        self.guided: set[str] = set()  # vehicles of GUIDED_TYPE (or its held type)
        self._route_actuators: dict[str, tuple[tuple[int, str], ...]] = {}
        self.held_max = 0
        for tls in lay.programs:  # all green, explicitly (the base program for no control)
            self.set_green(tls, 1.0)

    # ------------------------------------------------------------------ programs
    def meter_program(self, tls: str, eta: float) -> tuple[float, float]:
        """(cycle, green) in whole seconds of a meter releasing one vehicle per lane per green at rate ``eta``
        times the ramp's capacity ([plant.sumo] meter = "one_per_green"): a 2 s green every 3600 / (rate per
        lane) s, bounded to [meter_min_cycle_s, meter_max_cycle_s]; all green (0 red) where that cycle is
        shorter than the bound, all red (0 green) at eta = 0, the bound's rate where it is longer."""
        cfg = self.cfg
        cap_h, lanes = self.meters[tls]
        rate = float(eta) * cap_h / lanes  # veh/h per lane
        if rate <= 0:
            return cfg.meter_max_cycle_s, 0.0
        cycle = 3600.0 / rate
        if cycle < cfg.meter_min_cycle_s:
            return cfg.meter_min_cycle_s, cfg.meter_min_cycle_s
        cycle = float(max(round(min(cycle, cfg.meter_max_cycle_s)), 3))
        return cycle, 2.0

    def set_green(self, tls: str, frac: float) -> None:
        cycle, n_links = self.lay.programs[tls]
        if tls in self.meters and self.cfg.meter == "one_per_green":
            cycle, g = self.meter_program(tls, frac)
        else:
            g = round(float(frac) * cycle)
        if self.programs.get(tls) == (cycle, g):
            return
        P = self.tc.trafficlight.Phase
        if g >= cycle:
            phases = [P(cycle, "G" * n_links)]
        elif g <= 0:
            phases = [P(cycle, "r" * n_links)]
        else:
            phases = [P(g, "G" * n_links), P(cycle - g, "r" * n_links)]
        self.tc.trafficlight.setProgramLogic(tls, self.tc.trafficlight.Logic(PROGRAM_ID, 0, 0, phases))
        self.programs[tls] = (cycle, g)

    def apply(self, controls: np.ndarray, vehicles) -> None:
        """Set every gate's and meter's program from ``controls`` (the spec's control vector); where the set of
        restricting actuators changes, update the holds of ``vehicles`` (all the simulation's)."""
        spec = self.spec
        sl = spec.control_slices()
        for b, u in zip(spec.boundary_labels, controls[sl["perimeter"]], strict=True):
            f, t = b.split(":")
            self.set_green(self.lay.gates[(f, t)].tls_id, u)
        for lab, eta in zip(spec.onramp_labels, controls[sl["metering"]], strict=True):
            r, e = lab.split(":")
            self.set_green(self.lay.onramps[(r, e)].meter_tls, eta)
        if self.holds:
            red = {tls for tls, (cycle, g) in self.programs.items() if g < cycle}
            if red != self.red:
                self.red = red
                self.update_holds(list(vehicles))

    # ------------------------------------------------------------------ holding
    def vehicle_type(self, vid: str, rid: str, base: str, edges) -> str:
        """The type of a vehicle added now on route ``rid`` (``edges``) of its own type ``base``."""
        if base == GUIDED_TYPE:
            self.guided.add(vid)
        if self.red and self._crosses_red(self._actuators_of(rid, edges), 0):
            self.held.add(vid)
            return HELD_TYPE[base]
        return base

    def forget(self, vid: str) -> None:
        """A vehicle that has ended its trip."""
        self.held.discard(vid)
        self.guided.discard(vid)

    def _actuators_of(self, rid: str, edges=None) -> tuple[tuple[int, str], ...]:
        """(position in the route of the edge past the actuator, the actuator) for each gate or meter on route
        ``rid`` (its ``edges``; SUMO's, where it is not one of ours: its rerouting made it)."""
        got = self._route_actuators.get(rid)
        if got is None:
            if edges is None:
                edges = self.tc.route.getEdges(rid)
            got = tuple((i, self.past_actuator[e]) for i, e in enumerate(edges) if e in self.past_actuator)
            self._route_actuators[rid] = got
        return got

    def _crosses_red(self, actuators, index: int) -> bool:
        return any(i > index and tls in self.red for i, tls in actuators)

    def update_holds(self, vehicles) -> None:
        """Give each vehicle the held type (never teleported) while its route, from the edge it is on, still
        crosses an actuator that is not all green, and its own type again once it does not."""
        tc = self.tc
        for v in vehicles:
            try:
                rid = tc.vehicle.getRouteID(v)
                want = self._crosses_red(self._actuators_of(rid), max(tc.vehicle.getRouteIndex(v), 0))
                if want == (v in self.held):
                    continue
                base = GUIDED_TYPE if v in self.guided else "DEFAULT_VEHTYPE"
                tc.vehicle.setType(v, HELD_TYPE[base] if want else base)
            except tc.TraCIException:  # (not known to SUMO at the moment: teleporting, or not yet inserted)
                continue
            (self.held.add if want else self.held.discard)(v)
        self.held_max = max(self.held_max, len(self.held))

    def release_passed(self) -> None:
        """Once a control step: the held vehicles past their restricting actuators teleport as any other again."""
        if self.held:
            self.held_max = max(self.held_max, len(self.held))
            self.update_holds(list(self.held))
