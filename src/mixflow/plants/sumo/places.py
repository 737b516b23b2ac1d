"""Where a SUMO edge counts: the bucket of the model's state it belongs to (a region, a mainline cell, an on- or
off-ramp, or nothing), and the name of each bucket in a report.

Buckets, in order: the regions, the mainline cells (the spec's global cell index), the on-ramps, the off-ramps,
one for anything else. A region's streets and the boundary links' halves on its side count to it; junctions to
the region, the cell (``X/E/pK``: before cell K + 1) or the on-ramp (``ON/R/E``) they belong to.
"""

from __future__ import annotations

import numpy as np

from mixflow.model.spec import NetworkSpec

__all__ = ["Places", "nearby_streets"]


class Places:
    """The buckets of ``spec`` on the SUMO layout ``lay`` (:func:`mixflow.plants.sumo.network.layout`)."""

    def __init__(self, spec: NetworkSpec, lay):
        A = spec.arrays
        self.spec, self.lay = spec, lay
        R, E = spec.region_names, spec.expressway_names
        self.nR, self.nE = len(R), len(E)
        self.nG, self.nO, self.nF = len(A.g_exp), len(spec.onramp_labels), len(spec.offramp_labels)
        self.ridx = {r: i for i, r in enumerate(R)}
        self.eidx = {e: i for i, e in enumerate(E)}
        self.oidx = {lab: i for i, lab in enumerate(spec.onramp_labels)}
        self.fidx = {lab: i for i, lab in enumerate(spec.offramp_labels)}
        self.cell0 = self.nR
        self.on0 = self.cell0 + self.nG
        self.off0 = self.on0 + self.nO
        self.other = self.off0 + self.nF
        self.n = self.other + 1
        self.edges: list[str] = []
        self.edge_buckets = np.zeros(0, dtype=np.int64)
        self.bucket_of: dict[str, int] = {}
        self.region_edges: list[tuple[str, int]] = []

    def index(self, all_edges: list[str]) -> None:
        """Index SUMO's edges (``edge.getIDList()``): each edge's bucket, and the edges of the regions."""
        self.edges = list(all_edges)
        self.edge_buckets = np.array([self.bucket(e) for e in self.edges], dtype=np.int64)
        self.bucket_of = dict(zip(self.edges, self.edge_buckets.tolist(), strict=True))
        self.region_edges = [(e, int(b)) for e, b in zip(self.edges, self.edge_buckets, strict=True) if b < self.nR]

    def of(self, edge: str) -> int:
        """The bucket of ``edge`` (an indexed one, or any other, junctions included)."""
        b = self.bucket_of.get(edge)
        return self.bucket(edge) if b is None else b

    def bucket(self, edge: str) -> int:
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
                return self.on0 + self.oidx[what]
            if k == "offramp":
                return self.off0 + self.fidx[what]
            if k == "cell":
                cw = self.lay.carriageways[what]
                e = self.eidx[what]
                return self.cell0 + int(self.spec.arrays.e_first[e]) + cw.edges.index(edge)
            return self.other
        if edge.startswith(":"):  # an internal (junction) edge, ":JUNCTION_k"
            return self._junction(edge[1:].rsplit("_", 1)[0])
        return self.other

    def _junction(self, j: str) -> int:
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
                return self.other
            return self.cell0 + int(A.e_first[e]) + min(max(k, 0), n_cells - 1)
        if parts[0] == "ON" and len(parts) >= 3:
            o = self.oidx.get(f"{parts[1]}:{parts[2]}")
            return self.other if o is None else self.on0 + o
        if parts[0] in self.ridx:
            return self.ridx[parts[0]]
        return self.other

    def name(self, bucket: int) -> str:
        """A bucket's name for a report: the region, ``E.c`` (mainline cell c of E), an on- or off-ramp, other."""
        spec = self.spec
        if bucket < self.nR:
            return spec.region_names[bucket]
        if bucket < self.on0:
            g = bucket - self.cell0
            e = int(spec.arrays.g_exp[g])
            return f"{spec.expressway_names[e]}.{g - int(spec.arrays.e_first[e]) + 1}"
        if bucket < self.off0:
            return f"onramp {spec.onramp_labels[bucket - self.on0]}"
        if bucket < self.other:
            return f"offramp {spec.offramp_labels[bucket - self.off0]}"
        return "other"

    def node_name(self, bucket: int) -> str | None:
        """The region or expressway a bucket lies in (a route's node), or None for a ramp or anything else."""
        if bucket < self.nR:
            return self.spec.region_names[bucket]
        if self.cell0 <= bucket < self.on0:
            return self.spec.expressway_names[int(self.spec.arrays.g_exp[bucket - self.cell0])]
        return None


def nearby_streets(lay, street_edges: dict[str, list[str]], radius_m: float | None) -> dict[str, list[str]]:
    """Each street's other streets of its region whose middles lie within ``radius_m`` (Manhattan) of its
    middle, at least the nearest ones (none: ``radius_m`` None)."""
    if radius_m is None:
        return {}
    ends = {e["id"]: (e["from"], e["to"]) for e in lay.edges}
    out = {}
    for edges in street_edges.values():
        mid = np.array([[(lay.nodes[a]["x"] + lay.nodes[b]["x"]) / 2.0, (lay.nodes[a]["y"] + lay.nodes[b]["y"]) / 2.0]
                        for a, b in (ends[e] for e in edges)])  # fmt: skip
        for i, e in enumerate(edges):
            d = np.abs(mid - mid[i]).sum(1)
            d[i] = np.inf
            near = np.flatnonzero(d <= radius_m)
            if near.size == 0:
                near = np.flatnonzero(d == d.min())
            out[e] = [edges[j] for j in near]
    return out
