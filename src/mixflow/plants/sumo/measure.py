"""What calibrating the controller's model to SUMO needs (a plant made with ``measure=True``): each region's
production and its vehicles by route leg per step of T_s (the data of eq. (13)), and per region leg the legs
ended by the vehicles that departed in the run with the sum of their lengths along the vehicles' routes (the
trip lengths)."""

from __future__ import annotations

import numpy as np

from mixflow.model.spec import NetworkSpec
from mixflow.plants.sumo.detectors import Detectors
from mixflow.plants.sumo.places import Places

__all__ = ["Measurement"]


class Measurement:
    """The calibration data of one simulation (``tc``: libsumo; ``veh``: the session's vehicles on their trips;
    ``leg_of``: (route, region) -> the spec's region leg; ``leg_key``: each leg's trip-length key)."""

    def __init__(self, tc, spec: NetworkSpec, places: Places, veh: dict, leg_of: dict, leg_key: list[str]):
        self.tc, self.spec, self.places, self.veh, self.leg_of, self.leg_key = tc, spec, places, veh, leg_of, leg_key
        n_legs = len(spec.arrays.leg_region)
        self.leg_distance_m = np.zeros(n_legs)  # the route lengths of the ended legs
        self.leg_completions = np.zeros(n_legs)  # legs ended: trip ends, boundary crossings, on-ramp entries
        self._veh_leg_m: dict[str, dict] = {}  # vehicle (departed while measured) -> {region: its leg's length}
        self._rid_leg_m: dict[str, dict] = {}
        self.production_series: list[list[float]] = []  # [step][region] veh m/s
        self.leg_acc_series: list[list[float]] = []  # [step][leg] veh on the road

    def depart(self, v: str, rid: str, edges: list[str], random_start: bool, random_end: bool) -> None:
        """Vehicle ``v`` departs on route ``rid`` (``edges``): its legs' lengths count when it ends them."""
        self._veh_leg_m[v] = self._leg_lengths(rid, edges, random_start, random_end)

    def zero(self) -> None:
        """Count the legs ended from now on (plant time 0)."""
        self.leg_completions[:] = 0.0

    def leg_done(self, v: str, y: int, region: int) -> None:
        """Vehicle ``v`` (route ``y``) ended its leg in ``region``: the distance it drove on it counts, unless
        it was placed mid-leg at t = 0 or began the leg before the measuring did."""
        lg = self.leg_of.get((int(y), int(region)))
        lengths = self._veh_leg_m.get(v)
        if lg is not None and lengths is not None and region in lengths:
            self.leg_completions[lg] += 1
            self.leg_distance_m[lg] += lengths[region]

    def leg_done_by_id(self, v: str, region: int) -> None:
        info = self.veh.get(v)
        if info is not None:
            self.leg_done(v, info[0], region)

    def arrived(self, v: str, info) -> None:
        """Vehicle ``v`` ended its trip (``info``: its (route, origin, destination code), or None)."""
        if info is not None and info[2] < self.places.nR:
            self.leg_done(v, info[0], info[2])
        self._veh_leg_m.pop(v, None)

    def _leg_lengths(self, rid: str, edges: list[str], random_start: bool, random_end: bool) -> dict[int, float]:
        """{region: length of the route's stretch in it (m)}: its streets and boundary halves there, the first
        and last street counted half where the trip starts or ends at a random point of it."""
        got = self._rid_leg_m.get(rid)
        if got is None:
            got = {}
            p = self.places
            last = len(edges) - 1
            for i, e in enumerate(edges):
                r = p.bucket_of.get(e, p.other)
                if r >= p.nR:
                    continue
                length = self.tc.lane.getLength(f"{e}_0")
                if (i == 0 and random_start) or (i == last and random_end):
                    length *= 0.5
                got[r] = got.get(r, 0.0) + length
            self._rid_leg_m[rid] = got
        return got

    def sample(self, detectors: Detectors) -> None:
        """Each region's production now (the sum of its vehicles' speeds, veh m/s) and its vehicles by route
        leg: the data of eq. (13)."""
        speed = self.tc.vehicle.getSpeed
        prod = np.zeros(self.places.nR)
        legs = np.zeros(len(self.leg_key))
        for v, r in detectors.region_vehicles([]):  # on the road (those off it, teleporting, drive nowhere)
            sp = max(float(speed(v)), 0.0)
            prod[r] += sp
            info = self.veh.get(v)
            lg = self.leg_of.get((info[0], r)) if info is not None else None
            if lg is not None:
                legs[lg] += 1
        self.production_series.append(prod.tolist())
        self.leg_acc_series.append(legs.tolist())

    def data(self) -> dict:
        """Per step of T_s each region's production (veh m/s) and the vehicles on each region leg; per region leg
        the legs ended (by the vehicles that departed in the run) and the sum of their lengths."""
        return {
            "production_veh_m_s": np.array(self.production_series, float),
            "leg_acc": np.array(self.leg_acc_series, float),
            "leg_distance_m": self.leg_distance_m.copy(),
            "leg_completions": self.leg_completions.copy(),
            "leg_key": list(self.leg_key),
            "leg_region": [int(x) for x in self.spec.arrays.leg_region],
        }
