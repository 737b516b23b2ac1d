"""SUMO's teleports, counted by the place each started from: in micro as they start (libsumo's list of the
step), in meso from SUMO's warnings in its log (libsumo's list stays empty there). SUMO writes its log in
blocks, so in meso the last few may show only later; the total is SUMO's own count."""

from __future__ import annotations

import re
from pathlib import Path

from mixflow.plants.sumo.places import Places

__all__ = ["Teleports"]

# SUMO's warning of a teleport of a vehicle stuck too long, in meso: "... from edge 'EDGE':SEGMENT, ..."
_TELEPORT = re.compile(r"Teleporting vehicle '[^']*'; waited too long, from edge '([^']*)'")


class Teleports:
    """The teleports of one simulation (``tc``: libsumo) in ``mode``, SUMO's warnings going to ``log_file``."""

    def __init__(self, tc, mode: str, places: Places, log_file: Path):
        self.tc, self.mode, self.places, self.log_file = tc, mode, places, Path(log_file)
        self.by_place: dict[str, int] = {}
        self._offset = 0

    def _count(self, edge: str) -> None:
        place = self.places.name(self.places.of(edge))
        self.by_place[place] = self.by_place.get(place, 0) + 1

    def step(self, veh: dict) -> None:
        """After a SUMO step, micro: count the teleports that started in it (``veh``: id -> (route, origin,
        destination code) of the vehicles still on their trips)."""
        tc, places = self.tc, self.places
        for v in tc.simulation.getStartingTeleportIDList():  # (micro; meso's list stays empty: its log says)
            try:
                route = tc.vehicle.getRoute(v)
                e = route[min(max(tc.vehicle.getRouteIndex(v), 0), len(route) - 1)] if route else ""
            except tc.TraCIException:  # teleported beyond its last edge, so ended: where its trip ends
                d = veh[v][2] if v in veh else places.other
                e = places.lay.regions[places.spec.region_names[d]].edges[0] if d < places.nR else ""
            self._count(e)

    def read_log(self) -> None:
        """Meso: count the teleports SUMO logged since the last call by the place they started from."""
        if self.mode != "meso":
            return
        try:
            with open(self.log_file, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except FileNotFoundError:
            return
        end = data.rfind(b"\n") + 1  # whole lines only
        self._offset += end
        for m in _TELEPORT.finditer(data[:end].decode("utf-8", "replace")):
            self._count(m.group(1))

    def total(self) -> int:
        """Teleports so far, from SUMO's statistics."""
        try:
            return int(float(self.tc.simulation.getParameter("", "stats.teleports.total")))
        except Exception:  # noqa: BLE001 - an older SUMO: its teleport counter
            return int(self.tc.simulation.getStartingTeleportNumber())
