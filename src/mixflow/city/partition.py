"""The arterial streets of an imported network in K connected regions, and the boundaries between them.

The regions partition the **street edges** (not the junctions), so that every street is in exactly one region.
Two street edges are adjacent where a car can turn from one onto the other, or where they are the two
directions of one street (weighted :data:`REVERSE_WEIGHT` times a turn, so that a street's two directions
stay in one region). The partition is METIS's (``pymetis``, k-way, contiguous): regions of about equal lane
length (each edge weighs its length times its lanes), connected, with the fewest turns between them cut --
the least traffic crossing boundaries a region's dynamics then has to carry. (A spectral or modularity
clustering would need a separate step for contiguity and does not fix K.)

A **boundary** ``a -> b`` consists of the street edges of region a from which a car turns into region b (the
approaches where traffic crosses, where a perimeter gate would stand).

Only the largest connected part of the street graph is partitioned; smaller parts (a car park's lanes, a road
cut off at the network's edge) are left out and listed, unless they hold more than
:data:`MAX_LEFT_OUT_SHARE` of the street length: then the network is refused as disconnected.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixflow.city.network import STREET, CityError, StreetNetwork

__all__ = [
    "Partition",
    "partition_streets",
    "partition_from_map",
    "read_region_map",
    "street_components",
    "MIN_EDGES_PER_REGION",
    "MAX_LEFT_OUT_SHARE",
]

#: a region has at least this many street edges, a block's (K above the street edges / this is refused)
MIN_EDGES_PER_REGION = 4
#: the most street length (a share) the parts outside the largest connected one may hold
MAX_LEFT_OUT_SHARE = 0.05
#: the weight of the link between a street's two directions, in turns
REVERSE_WEIGHT = 10


@dataclass(frozen=True)
class Partition:
    """``region[i]`` of every car edge ``i`` (-1: not a street, or left out); the boundaries' edges."""

    k: int
    region: np.ndarray
    boundaries: dict[tuple[int, int], tuple[int, ...]]  # (from region, to region) -> its approach edges
    left_out: tuple[int, ...]  # street edges outside the largest connected part
    method: str
    names: tuple[str, ...] = ()  # the regions' names (default R1, R2, ...)

    def __post_init__(self):
        if not self.names:
            object.__setattr__(self, "names", tuple(f"R{i + 1}" for i in range(self.k)))

    def region_of(self, edges) -> int | None:
        """The region most of ``edges`` lie in (the lowest of a tie), None where none lies in one."""
        reg = [self.region[e] for e in edges if self.region[e] >= 0]
        return int(np.bincount(reg).argmax()) if reg else None


def _street_links(net: StreetNetwork, streets: np.ndarray) -> dict[tuple[int, int], int]:
    """Undirected links between street edges (local indices) with their weights."""
    loc = {int(e): i for i, e in enumerate(streets)}
    w: dict[tuple[int, int], int] = {}
    for e in streets:
        a = loc[int(e)]
        for j in net.succ[e]:
            b = loc.get(int(j))
            if b is not None and b != a:
                key = (min(a, b), max(a, b))
                w[key] = w.get(key, 0) + 1
    by_nodes = {(int(net.from_node[e]), int(net.to_node[e])): loc[int(e)] for e in streets}
    for (u, v), a in by_nodes.items():
        b = by_nodes.get((v, u))
        if b is not None and b != a:
            key = (min(a, b), max(a, b))
            w[key] = w.get(key, 0) + REVERSE_WEIGHT
    return w


def street_components(net: StreetNetwork) -> tuple[np.ndarray, np.ndarray]:
    """(the street edges, the connected part each is in, 0 the largest)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    streets = np.flatnonzero(net.kind == STREET)
    links = _street_links(net, streets)
    if links:
        r, c = np.array(list(links)).T
    else:
        r = c = np.zeros(0, int)
    adj = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(streets), len(streets)))
    _, lab = connected_components(adj, directed=False)
    size = np.bincount(lab, weights=net.length_m[streets])
    order = np.argsort(-size, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return streets, rank[lab]


def _check_left_out(net: StreetNetwork, streets: np.ndarray, comp: np.ndarray) -> None:
    if len(streets) == 0:
        raise CityError(f"{net.path}: no arterial streets (every car edge is a motorway or a ramp)")
    length = net.length_m[streets]
    out_share = float(length[comp > 0].sum() / length.sum())
    if out_share > MAX_LEFT_OUT_SHARE:
        raise CityError(
            f"{net.path}: the street graph is disconnected: {100 * out_share:.1f}% of the street length lies outside "
            f"its largest connected part (at most {100 * MAX_LEFT_OUT_SHARE:g}% is left out)"
        )


def partition_streets(net: StreetNetwork, k: int) -> Partition:
    """K connected regions of the streets (see the module); :class:`CityError` where K cannot be had."""
    streets, comp = street_components(net)
    _check_left_out(net, streets, comp)
    main = streets[comp == 0]
    left_out = tuple(int(e) for e in streets[comp > 0])
    if not (isinstance(k, int) and k >= 1):
        raise CityError(f"{net.path}: --regions must be a whole number of at least 1 (got {k!r})")
    if k > len(main) // MIN_EDGES_PER_REGION:
        raise CityError(
            f"{net.path}: --regions {k} is more than the street graph allows: {len(main)} connected street edges, "
            f"at least {MIN_EDGES_PER_REGION} per region, so at most {max(1, len(main) // MIN_EDGES_PER_REGION)}"
        )
    region = np.full(len(net.edges), -1, int)
    if k == 1:
        region[main] = 0
        method = "one region"
    else:
        region[main] = _metis(net, main, k)
        method = "METIS k-way, contiguous (pymetis)"
    if k > 1:
        _make_connected(net, main, region, k)
    return Partition(k, region, _boundaries(net, main, region), left_out, method)


def _boundaries(net: StreetNetwork, main, region) -> dict[tuple[int, int], tuple[int, ...]]:
    bounds: dict[tuple[int, int], list[int]] = {}
    for e in main:
        a = region[e]
        for b in sorted({int(region[j]) for j in net.succ[e] if region[j] >= 0 and region[j] != a}):
            bounds.setdefault((int(a), b), []).append(int(e))
    return {key: tuple(v) for key, v in sorted(bounds.items())}


def read_region_map(path) -> dict[str, str]:
    """A user's edge -> region map: a CSV file of ``edge,region`` rows (a header row ``edge,region`` allowed) or a
    JSON object ``{"edge": "region"}``; :class:`CityError` naming the file and the row where it is malformed."""
    import csv
    import json
    import re
    from pathlib import Path

    p = Path(path)
    if not p.is_file():
        raise CityError(f"{path}: no such file")
    try:
        text = p.read_text(errors="replace")
    except OSError as exc:
        raise CityError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if p.suffix == ".json":
        try:
            data = json.loads(text)
        except ValueError as exc:
            raise CityError(f"{path}: not JSON ({exc})") from None
        if not isinstance(data, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise CityError(f'{path}: must be one JSON object of "edge": "region" strings')
        rows = list(data.items())
    else:
        rows = []
        for n, row in enumerate(csv.reader(text.splitlines()), 1):
            if not row or (n == 1 and [c.strip() for c in row] == ["edge", "region"]):
                continue
            if len(row) != 2:
                raise CityError(f"{path}: row {n}: expected 'edge,region', got {len(row)} fields")
            rows.append((row[0].strip(), row[1].strip()))
    out: dict[str, str] = {}
    for e, r in rows:
        if not re.fullmatch(r"[A-Za-z0-9_.\-]{1,64}", r):
            raise CityError(f"{path}: edge {e!r}: region name {r!r} is not a name (letters, digits, _ . -)")
        if e in out and out[e] != r:
            raise CityError(f"{path}: edge {e!r} is in two regions, {out[e]!r} and {r!r}")
        out[e] = r
    return out


def partition_from_map(net: StreetNetwork, mapping: dict[str, str], path) -> Partition:
    """The user's regions (``mapping``: edge -> region, :func:`read_region_map`): every street edge of the largest
    connected part in one, each region connected; the boundaries as for :func:`partition_streets`."""
    streets, comp = street_components(net)
    _check_left_out(net, streets, comp)
    main = streets[comp == 0]
    at = net.index
    bad = [e for e in mapping if e not in at]
    if bad:
        raise CityError(f"{path}: edge {bad[0]!r} is not in {net.path} ({len(bad)} unknown edges)")
    kinds = {1: "a motorway", 2: "a ramp"}
    odd = [e for e in mapping if net.kind[at[e]] != STREET]
    if odd:
        raise CityError(f"{path}: edge {odd[0]!r} is {kinds[int(net.kind[at[odd[0]]])]}, not a street")
    missing = [net.edges[i] for i in main if net.edges[i] not in mapping]
    if missing:
        raise CityError(f"{path}: {len(missing)} street edges have no region, the first {missing[0]!r}")
    names = tuple(dict.fromkeys(mapping[net.edges[i]] for i in main))
    idx = {n: i for i, n in enumerate(names)}
    region = np.full(len(net.edges), -1, int)
    for i in main:
        region[i] = idx[mapping[net.edges[i]]]
    pieces = _pieces(main, region, _street_links(net, main))
    if len(pieces) != len(names):
        r = next(r for r in range(len(names)) if sum(1 for q, _ in pieces if q == r) > 1)
        n = sum(1 for q, _ in pieces if q == r)
        raise CityError(f"{path}: region {names[r]!r} is not connected (its streets fall into {n} parts)")
    left = tuple(int(e) for e in streets[comp > 0])
    return Partition(len(names), region, _boundaries(net, main, region), left, f"from {path}", names)


def _metis(net: StreetNetwork, main: np.ndarray, k: int) -> np.ndarray:
    try:
        import pymetis
    except ImportError:
        raise CityError(f"{net.path}: partitioning the streets needs pymetis (pip install 'mixflow[city]')") from None
    links = _street_links(net, main)
    nbrs: list[list[tuple[int, int]]] = [[] for _ in main]
    for (a, b), w in links.items():
        nbrs[a].append((b, w))
        nbrs[b].append((a, w))
    xadj = np.zeros(len(main) + 1, int)
    xadj[1:] = np.cumsum([len(x) for x in nbrs])
    adjncy = [b for x in nbrs for b, _ in sorted(x)]
    ew = [w for x in nbrs for _, w in sorted(x)]
    vw = np.maximum(1, np.round(net.length_m[main] * net.lanes[main])).astype(int)
    opts = pymetis.Options(seed=0, contig=1)  # (k-way; seeded: the same regions every time)
    adjacency = pymetis.CSRAdjacency(xadj.tolist(), adjncy)
    _, parts = pymetis.part_graph(k, adjacency, vweights=vw.tolist(), eweights=ew, recursive=False, options=opts)
    parts = np.asarray(parts, int)
    if len(np.unique(parts)) != k:
        raise CityError(f"{net.path}: --regions {k}: METIS found only {len(np.unique(parts))} connected regions")
    return parts


def _pieces(main: np.ndarray, region: np.ndarray, links: dict) -> list[tuple[int, np.ndarray]]:
    """Every connected piece of every region: (region, local indices into ``main``), the largest of each first."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    out = []
    reg = region[main]
    for r in np.unique(reg):
        sel = np.flatnonzero(reg == r)
        at = {int(i): n for n, i in enumerate(sel)}
        pairs = [(at[a], at[b]) for a, b in links if a in at and b in at]
        rr, cc = np.array(pairs).T if pairs else (np.zeros(0, int), np.zeros(0, int))
        _, lab = connected_components(coo_matrix((np.ones(len(rr)), (rr, cc)), shape=(len(sel),) * 2), directed=False)
        sizes = np.bincount(lab)
        out += [(int(r), sel[lab == c]) for c in np.argsort(-sizes, kind="stable")]
    return out


def _make_connected(net: StreetNetwork, main: np.ndarray, region: np.ndarray, k: int) -> None:
    """METIS's contiguity is best effort: each region keeps its largest piece, and every other piece joins the
    neighbouring region it has the most links with (in place), until every region is one piece."""
    links = _street_links(net, main)
    for _ in range(len(main)):
        pieces = _pieces(main, region, links)
        seen: set[int] = set()
        stray = []
        for r, idx in pieces:
            (stray.append(idx) if r in seen else seen.add(r))
        if not stray:
            break
        idx = min(stray, key=len)  # the smallest stray piece first
        inside = set(int(i) for i in idx)
        votes: dict[int, int] = {}
        for (a, b), w in links.items():
            if (a in inside) != (b in inside):
                other = int(region[main[b if a in inside else a]])
                votes[other] = votes.get(other, 0) + w
        own = int(region[main[idx[0]]])
        votes.pop(own, None)
        if not votes:
            raise CityError(f"{net.path}: --regions {k}: a piece of region {own} has no neighbouring region")
        region[main[idx]] = max(sorted(votes), key=votes.get)
    if len({r for r, _ in _pieces(main, region, links)}) != k or len(_pieces(main, region, links)) != k:
        raise CityError(f"{net.path}: --regions {k}: the streets do not fall into {k} connected regions")
