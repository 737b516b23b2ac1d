"""A SUMO network read for import (``mixflow import-sumo``): its car edges as arrays, each a street, a motorway or
a ramp.

Only the edges a passenger car may use count (``allows("passenger")``; footways, rail, waterways are left
out), internal (junction) edges not. An edge is

* a **motorway** where its type is ``highway.motorway`` (netconvert's types from OpenStreetMap). A network without
  ``highway.*`` types (built by hand or from another source) has its motorways found by their design instead:
  at least :data:`MOTORWAY_KMH` km/h and 2 lanes (:attr:`StreetNetwork.rule` says which rule was used);
* a **ramp** where its type is ``highway.motorway_link``; without types, an edge that is not a motorway but leaves
  or enters one directly;
* a **street** otherwise.

The successors of an edge are the edges its lanes connect to (SUMO's connections), cars only.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["StreetNetwork", "CityError", "read_network", "STREET", "MOTORWAY", "RAMP", "MOTORWAY_KMH"]

STREET, MOTORWAY, RAMP = 0, 1, 2
#: without highway types: a motorway is an edge this fast (km/h) with at least 2 lanes
MOTORWAY_KMH = 80.0


class CityError(ValueError):
    """A network, routes file or region map that cannot be imported: one line naming the file and the problem."""


@dataclass(frozen=True)
class StreetNetwork:
    """The car edges of a SUMO network, edge ``i`` in every array."""

    path: str
    edges: tuple[str, ...]
    kind: np.ndarray  # STREET, MOTORWAY or RAMP
    from_node: np.ndarray  # index into nodes
    to_node: np.ndarray
    length_m: np.ndarray
    lanes: np.ndarray
    speed_m_s: np.ndarray
    succ: tuple[tuple[int, ...], ...]  # the edges each one's lanes lead to
    pred: tuple[tuple[int, ...], ...]
    nodes: tuple[str, ...]
    node_xy: np.ndarray  # [n_nodes, 2] m
    rule: str  # "highway types" or "speed and lanes"
    signalised: frozenset[str]  # the ids of the nodes that are traffic lights

    @property
    def index(self) -> dict[str, int]:
        return {e: i for i, e in enumerate(self.edges)}

    def of_kind(self, kind: int) -> np.ndarray:
        return np.flatnonzero(self.kind == kind)


def _sumolib(path: str):
    try:
        import sumolib
    except ImportError:
        raise CityError(f"{path}: reading a SUMO network needs sumolib (pip install 'mixflow[sumo]')") from None
    return sumolib


def _root_tag(p: Path) -> str | None:
    """The XML root element's name of ``p`` (gzipped or not), None where it is no XML."""
    import gzip
    import xml.etree.ElementTree as ET

    try:
        with gzip.open(p, "rb") if p.name.endswith(".gz") else open(p, "rb") as f:
            for _, el in ET.iterparse(f, events=("start",)):
                return el.tag
    except (ET.ParseError, OSError, EOFError):
        return None
    return None


def read_network(path: str | Path) -> StreetNetwork:
    """Read ``path`` (``.net.xml`` or ``.net.xml.gz``); :class:`CityError` where it is no readable SUMO network or
    has no car edges."""
    import xml.sax

    shown = str(path)
    p = Path(path)
    if not p.is_file():
        raise CityError(f"{shown}: no such file")
    sumolib = _sumolib(shown)
    tag = _root_tag(p)
    if tag != "net":
        what = "no XML" if tag is None else f"its root element is <{tag}>, not <net>"
        raise CityError(f"{shown}: not a readable SUMO network ({what})")
    try:
        net = sumolib.net.readNet(str(p), withInternal=False)
    except (xml.sax.SAXException, OSError, EOFError, ValueError, KeyError, AttributeError, TypeError) as exc:
        raise CityError(f"{shown}: not a readable SUMO network ({type(exc).__name__}: {exc})") from None
    cars = [e for e in net.getEdges() if e.allows("passenger")]
    if not cars:
        raise CityError(f"{shown}: not a SUMO network with roads (no edge a passenger car may use)")
    ids = tuple(e.getID() for e in cars)
    at = {e: i for i, e in enumerate(ids)}
    node_ids = sorted({n.getID() for e in cars for n in (e.getFromNode(), e.getToNode())})
    nat = {n: i for i, n in enumerate(node_ids)}
    xy = np.zeros((len(node_ids), 2))
    for e in cars:
        for n in (e.getFromNode(), e.getToNode()):
            xy[nat[n.getID()]] = n.getCoord()[:2]
    succ = [tuple(sorted({at[o.getID()] for o in e.getOutgoing() if o.getID() in at})) for e in cars]
    pred: list[list[int]] = [[] for _ in cars]
    for i, s in enumerate(succ):
        for j in s:
            pred[j].append(i)
    speed = np.array([e.getSpeed() for e in cars], float)
    lanes = np.array([e.getLaneNumber() for e in cars], int)
    types = [e.getType() or "" for e in cars]
    typed = any(t.startswith("highway.") for t in types)
    if typed:
        mw = np.array([t == "highway.motorway" for t in types])
        ramp = np.array([t == "highway.motorway_link" for t in types])
        rule = "highway types"
    else:
        mw = (speed * 3.6 >= MOTORWAY_KMH - 1e-9) & (lanes >= 2)
        touches = np.array([any(mw[j] for j in succ[i]) or any(mw[j] for j in pred[i]) for i in range(len(cars))])
        ramp = ~mw & touches
        rule = "speed and lanes"
    kind = np.where(mw, MOTORWAY, np.where(ramp, RAMP, STREET)).astype(np.int8)
    tls = frozenset(n.getID() for n in net.getNodes() if n.getType() == "traffic_light")
    return StreetNetwork(
        path=shown,
        edges=ids,
        kind=kind,
        from_node=np.array([nat[e.getFromNode().getID()] for e in cars]),
        to_node=np.array([nat[e.getToNode().getID()] for e in cars]),
        length_m=np.array([e.getLength() for e in cars], float),
        lanes=lanes,
        speed_m_s=speed,
        succ=tuple(succ),
        pred=tuple(tuple(x) for x in pred),
        nodes=tuple(node_ids),
        node_xy=xy,
        rule=rule,
        signalised=tls,
    )
