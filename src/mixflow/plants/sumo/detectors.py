"""What the SUMO plant counts: vehicles per bucket (:mod:`mixflow.plants.sumo.places`), and crossings of the
counting edges a traffic centre's loop detectors would see (gates, on-ramps, off-ramps), per SUMO second."""

from __future__ import annotations

import numpy as np

from mixflow.model.spec import NetworkSpec
from mixflow.plants.sumo.places import Places

__all__ = ["Detectors"]


class Detectors:
    """The counters of one simulation (``tc``: libsumo); ``veh``: the session's vehicles still on their trips."""

    def __init__(self, tc, spec: NetworkSpec, lay, places: Places, veh: dict):
        self.tc, self.spec, self.lay, self.places, self.veh = tc, spec, lay, places, veh
        self.counters = self._counting_edges()
        self._prev_ids = {e: set() for e, _, _ in self.counters}
        self.b_from = [int(x) for x in spec.arrays.b_from]
        self.o_region = [int(x) for x in spec.arrays.o_region]
        self.cum = {
            "boundary": np.zeros(len(spec.boundary_labels)),
            "onramp_in": np.zeros(places.nO),
            "onramp_out": np.zeros(places.nO),
            "offramp_out": np.zeros(places.nF),
        }
        self.off_road_max = 0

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

    def zero(self) -> None:
        """Count from now on (plant time 0)."""
        for v in self.cum.values():
            v[:] = 0.0

    def second(self, boundary, on_in, on_out, leg_ended=None) -> None:
        """After a SUMO step: the crossings of the counting edges added to ``boundary``, ``on_in`` and ``on_out``
        (per boundary and on-ramp) and to the cumulative counts; ``leg_ended(vehicle, region)`` for each
        vehicle that entered a gate's far half or an on-ramp (it ended its leg in the region it leaves)."""
        tc, cum = self.tc, self.cum
        for e, what, i in self.counters:
            cur = set(tc.edge.getLastStepVehicleIDs(e))
            prev = self._prev_ids[e]
            if what in ("boundary", "onramp_in"):  # vehicles entering: each ends its leg in the region it leaves
                new = cur - prev
                m = len(new)
                (boundary if what == "boundary" else on_in)[i] += m
                if leg_ended is not None:
                    left = self.b_from[i] if what == "boundary" else self.o_region[i]
                    for v in new:
                        leg_ended(v, left)
            elif what == "onramp_out":
                m = len(prev - cur)
                on_out[i] += m
            else:
                m = len(prev - cur)
            cum[what][i] += m
            self._prev_ids[e] = cur

    def counts(self) -> tuple[np.ndarray, list[str], list[str]]:
        """(vehicles per bucket, ids waiting for insertion, ids of the vehicles off every edge).

        Vehicles on the road are counted on their edges. SUMO also holds vehicles on no edge while it
        teleports them (in meso they wait there for a free segment): those count in the bucket of
        the edge their route is at, found vehicle by vehicle when SUMO's count of vehicles still
        expected exceeds those on edges and waiting."""
        tc, p = self.tc, self.places
        get = tc.edge.getLastStepVehicleNumber
        n = np.array([get(e) for e in p.edges], dtype=float)
        counts = np.bincount(p.edge_buckets, weights=n, minlength=p.n)
        pending = list(tc.simulation.getPendingVehicles())
        off: list[str] = []
        if tc.simulation.getMinExpectedNumber() > int(round(counts.sum())) + len(pending):
            off = sorted(self.veh.keys() - set(tc.vehicle.getIDList()) - set(pending))
            for v in off:
                counts[p.bucket_of.get(self._route_edge(v), p.other)] += 1
            self.off_road_max = max(self.off_road_max, len(off))
        return counts, pending, off

    def _route_edge(self, v: str) -> str:
        route = self.tc.vehicle.getRoute(v)
        return route[min(max(self.tc.vehicle.getRouteIndex(v), 0), len(route) - 1)] if route else ""

    def region_vehicles(self, off: list[str]) -> list[tuple[str, int]]:
        """(vehicle, region) of every vehicle counted in a region (those off the road by their route's edge)."""
        p = self.places
        get_ids = self.tc.edge.getLastStepVehicleIDs
        on_region = [(v, r) for e, r in p.region_edges for v in get_ids(e)]
        for v in off:
            e = self._route_edge(v)
            if p.bucket_of.get(e, p.other) < p.nR:
                on_region.append((v, p.bucket_of[e]))
        return on_region

    def origin_queues(self, pending: list[str]) -> np.ndarray:
        """Vehicles waiting for insertion per origin node (``pending``: SUMO's list)."""
        queue = np.zeros(len(self.spec.origin_nodes))
        for v in pending:
            info = self.veh.get(v)
            queue[info[1] if info is not None else 0] += 1
        return queue
