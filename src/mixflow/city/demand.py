"""A SUMO routes or trips file read as OD demand between an imported network's regions and expressway ends.

Every ``<trip>``, ``<vehicle>`` (with its ``<route>``, or the ``<route id>`` its ``route`` attribute names: the
first and last edge) and ``<flow>`` (its ``number``, or ``vehsPerHour`` / ``period`` / ``probability`` (the
expected count) over ``begin`` .. ``end``, SUMO's default end 24 h; spread evenly) counts where it departs and
where it ends:

* on a street: its region;
* on a motorway edge: that direction chain, as an origin its upstream end and as a destination its downstream
  end (the model's expressway ends; a trip starting mid-chain counts from the chain's start);
* on a ramp: the region at the ramp's street end (an on-ramp's origin, an off-ramp's destination), or, for an
  interchange's links, the chain they lead to (origin) or come from (destination);
* on a street left out of the regions (a part of the street graph not connected to the rest): not mapped,
  and counted as such.

An edge the network does not have is an error (the file is for another network).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mixflow.city.network import MOTORWAY, RAMP, STREET, CityError, StreetNetwork

__all__ = ["OdDemand", "read_demand", "edge_places"]


@dataclass
class OdDemand:
    """Departures per OD pair and time bin: ``counts[(origin, destination)]`` [n_bins]."""

    bin_s: float
    n_bins: int
    counts: dict[tuple[str, str], np.ndarray] = field(default_factory=dict)
    trips: int = 0  # read
    unmapped: int = 0  # on a left-out street
    files: tuple[str, ...] = ()

    def add(self, od: tuple[str, str], t: float, n: float = 1.0) -> None:
        b = min(int(t // self.bin_s), self.n_bins - 1)
        self.counts.setdefault(od, np.zeros(self.n_bins))[b] += n

    @property
    def mapped(self) -> float:
        return float(sum(c.sum() for c in self.counts.values()))


def edge_places(net: StreetNetwork, part, chains, ramps, chain_names):
    """Per car edge: (the place a trip departing there starts from, the place one ending there ends at), None
    where it is left out (see the module); ``part`` the regions (:class:`~mixflow.city.partition.Partition`)."""
    region, region_names = part.region, part.names
    chain_of = {e: chain_names[c] for c, ch in enumerate(chains) for e in ch}
    origin: list[str | None] = [None] * len(net.edges)
    dest: list[str | None] = [None] * len(net.edges)
    for i in range(len(net.edges)):
        if net.kind[i] == STREET and region[i] >= 0:
            origin[i] = dest[i] = region_names[region[i]]
        elif net.kind[i] == MOTORWAY:
            origin[i] = dest[i] = chain_of.get(i)
    for r in ramps:  # a ramp's edges: the region most of its street end's edges lie in
        ri = part.region_of(r.street_edges)
        name = None if ri is None else region_names[ri]
        for e in r.ramp_edges:
            origin[e] = origin[e] or name
            dest[e] = dest[e] or name
    for i in np.flatnonzero(net.kind == RAMP):  # interchange links: the chains at their ends
        if origin[i] is None:
            nxt = [chain_of[j] for j in net.succ[i] if j in chain_of]
            prv = [chain_of[j] for j in net.pred[i] if j in chain_of]
            origin[i] = nxt[0] if nxt else (prv[0] if prv else None)
            dest[i] = prv[0] if prv else (nxt[0] if nxt else None)
    return origin, dest


def _attr(el, key: str):
    """An attribute of a sumolib element, or None (sumolib names a Python keyword's attribute ``attr_KEY``)."""
    v = el.getAttributeSecure(key, None)
    return el.getAttributeSecure(f"attr_{key}", None) if v is None else v


def _float(el, key: str, path: str, default=None) -> float | None:
    v = _attr(el, key)
    if v is None:
        return default
    try:
        return float(v)
    except ValueError:
        raise CityError(f"{path}: {key}={v!r} is not a number") from None


def read_demand(paths, net: StreetNetwork, places, bin_s: float = 300.0, horizon_s: float | None = None) -> OdDemand:
    """The departures of the routes / trips files ``paths`` by OD pair and ``bin_s`` bin (see the module)."""
    origin, dest = places
    at = net.index
    events: list[tuple[float, str, str, float]] = []
    for path in paths:
        events += _events(path, net, at)
    end = max([t for t, *_ in events] + [0.0]) if horizon_s is None else horizon_s
    d = OdDemand(bin_s, max(1, int(np.ceil((end + 1e-9) / bin_s))), files=tuple(str(p) for p in paths))
    for t, frm, to, n in events:
        d.trips += n
        o, ds = origin[at[frm]], dest[at[to]]
        if o is None or ds is None:
            d.unmapped += n
            continue
        d.add((o, ds), t, n)
    return d


#: a flow's end where it gives none (SUMO's default: 24 h)
FLOW_END_S = 86400.0


def _events(path, net: StreetNetwork, at: dict) -> list[tuple[float, str, str, float]]:
    """(departure s, from edge, to edge, vehicles) of every trip, vehicle and flow of one file (see the module)."""
    import xml.etree.ElementTree as ET
    import xml.sax

    import sumolib

    shown = str(path)
    if not Path(path).is_file():
        raise CityError(f"{shown}: no such file")
    routes: dict[str, list[str]] = {}
    out = []
    try:
        for el in sumolib.xml.parse(str(path), ["route", "trip", "vehicle", "flow"]):
            if el.name == "route":  # a route of its own, for the vehicles that name it (route="ID")
                if _attr(el, "id") is not None:
                    routes[_attr(el, "id")] = (_attr(el, "edges") or "").split()
                continue
            frm, to = _attr(el, "from"), _attr(el, "to")
            ref = _attr(el, "route")
            edges = (_attr(el.getChild("route")[0], "edges") or "").split() if el.hasChild("route") else None
            if edges is None and ref is not None:
                if ref not in routes:
                    raise CityError(
                        f"{shown}: {el.name} {_attr(el, 'id')!r} names route {ref!r}, not defined before it"
                    )
                edges = routes[ref]
            if edges:
                frm, to = edges[0], edges[-1]
            if frm is None or to is None:
                raise CityError(f"{shown}: {el.name} {_attr(el, 'id')!r} has no from/to edges")
            for e in (frm, to):
                if e not in at:
                    raise CityError(f"{shown}: {el.name} {_attr(el, 'id')!r} uses edge {e!r}, "
                                    f"which {net.path} does not have")  # fmt: skip
            if el.name == "flow":
                out += _flow(el, shown, frm, to)
            else:
                out.append((_float(el, "depart", shown, 0.0), frm, to, 1.0))
    except (xml.sax.SAXException, ET.ParseError) as exc:
        raise CityError(f"{shown}: not a readable SUMO routes file ({exc})") from None
    return out


def _flow(el, shown: str, frm: str, to: str) -> list[tuple[float, str, str, float]]:
    """A flow's vehicles, spread evenly over begin .. end: ``number``, or ``vehsPerHour``, ``period`` or
    ``probability`` (its expected count) over the interval."""
    t0, t1 = _float(el, "begin", shown, 0.0), _float(el, "end", shown, FLOW_END_S)
    number = _float(el, "number", shown)
    if number is None:
        vph, period, prob = (_float(el, k, shown) for k in ("vehsPerHour", "period", "probability"))
        rate = vph / 3600.0 if vph is not None else 1.0 / period if period else prob
        if rate is None:
            raise CityError(f"{shown}: flow {_attr(el, 'id')!r} gives no number, vehsPerHour, period or probability")
        number = (t1 - t0) * rate
    k = max(1, int(np.ceil(number)))
    return [(t0 + (j + 0.5) * (t1 - t0) / k, frm, to, number / k) for j in range(k)]
