"""Travellers who follow guidance and keep SUMO's rerouting device (``[plant.sumo] guided_route = "via"``).

Such a traveller navigates the streets as the others do but keeps the route it was given: SUMO routes it through
its route's boundary links and ramps (via edges, :func:`mixflow.plants.sumo.layout.gateway_edges`), and where a new
path SUMO finds for it still leaves the guided route (crossing a boundary back, say) it stays on its previous
street path from where it is.
"""

from __future__ import annotations

__all__ = ["GuidedPaths"]


class GuidedPaths:
    """The street paths of the guided travellers with the device, in one simulation (``tc``: libsumo, started)."""

    def __init__(self, tc, gateways: frozenset[str]):
        self.tc, self.gateways = tc, gateways
        self.path: dict[str, tuple[str, ...]] = {}  # vehicle -> its street path
        self.kept = 0  # SUMO's new paths that left the guided route, undone
        self.left = 0  # those that could not be undone

    def add(self, v: str, edges) -> None:
        """Guided traveller ``v`` just added on the street path ``edges``: its via edges set."""
        self.path[v] = tuple(edges)
        via = [e for e in edges if e in self.gateways]
        if via:
            self.tc.vehicle.setVia(v, via)

    def rerouted(self, v: str, edges, on_route: bool) -> bool:
        """SUMO gave ``v`` the path ``edges``. On its guided route (``on_route``) it takes it: False. Else it goes back
        on its previous path from where it is: True; False where that path does not pass here (counted)."""
        if on_route:
            self.path[v] = tuple(edges)
            return False
        tc, old = self.tc, self.path[v]
        here = edges[tc.vehicle.getRouteIndex(v)]
        if here not in old:
            self.left += 1
            return False
        tc.vehicle.setRoute(v, list(old[old.index(here) :]))
        self.kept += 1
        return True

    def forget(self, v: str) -> None:
        self.path.pop(v, None)
