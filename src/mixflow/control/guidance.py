"""How the MPC parameterises route guidance: per OD pair (the paper's) or per region and destination.

The control vector the plant receives always carries, per OD pair with m alternatives, the m - 1
stick-breaking variables of the shares theta-hat recommended to its travellers (eq. (33)). With
``[control.mpc] guidance = "od"`` (the default) the MPC decides those variables directly: one per
alternative beyond the first, so they grow with the OD pairs times their routes.

``guidance = "regional"`` lets it decide fewer: one split per *(node, destination)* over the next
nodes (neighbour regions, an expressway direction, an off-ramp's region) that the routes through the
node towards that destination take, shared by every OD pair with that destination -- the regional
path guidance of the multi-region MFD literature (a split per region, destination and next region).
An OD pair's recommended shares follow from its routes' tree: where its routes part at a node, each
branch gets the node's split for the destination, renormalised over the branches this OD pair has
there (a branch whose options all have share 0 splits evenly); a route's share is the product along
it. The variables are stick-breaking per split, in the order the splits and their options first
appear along ``spec.routes``. They grow with the nodes, destinations and next nodes, not with the
routes: 197 instead of 283 guidance variables on a 3 x 3 grid, 494 instead of 837 on 4 x 4
(`mixflow generate`). Where every OD pair's routes part at its origin, each split belongs to one
OD pair and the mapping is the identity: so on the paper's case (six OD pairs with two routes each,
parting at the origin) it reduces to the per-OD guidance, variable for variable.
"""

from __future__ import annotations

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.spec import NetworkSpec

__all__ = ["GUIDANCE_MODES", "RegionalGuidance"]

GUIDANCE_MODES = ("od", "regional")


class RegionalGuidance:
    """The regional splits of ``spec``'s routes and their map to the per-OD guidance variables."""

    def __init__(self, spec: NetworkSpec):
        groups: dict[tuple[str, str], list[str]] = {}  # (node, destination) -> options (next nodes)
        # per OD pair with alternatives: for each of its routes, [(group, option, the branch's options)]
        self._od: list[tuple[int, list[list[tuple[tuple[str, str], str, tuple[str, ...]]]]]] = []
        for d, routes in enumerate(spec.od_route_index):
            if len(routes) < 2:
                continue
            dest = spec.od_pairs[d][1]
            nodes = [spec.routes[y].nodes for y in routes]
            per_route = []
            for nd in nodes:
                points = []
                for i in range(len(nd) - 1):
                    prefix = nd[: i + 1]
                    branches = tuple(dict.fromkeys(o[i + 1] for o in nodes if o[: i + 1] == prefix and len(o) > i + 1))
                    if len(branches) >= 2:
                        points.append(((nd[i], dest), nd[i + 1], branches))
                per_route.append(points)
            for points in per_route:
                for key, _, branches in points:
                    opts = groups.setdefault(key, [])
                    for b in branches:
                        if b not in opts:
                            opts.append(b)
            self._od.append((d, per_route))
        self.groups = list(groups)
        self.options = [groups[k] for k in self.groups]
        self._gvar0 = np.cumsum([0] + [len(o) - 1 for o in self.options])
        self._opt0 = np.cumsum([0] + [len(o) for o in self.options])
        self.n_variables = int(self._gvar0[-1])
        self.labels = [
            f"g[{node}>{dest}:{opt}]"
            for (node, dest), opts in zip(self.groups, self.options, strict=True)
            for opt in opts[:-1]
        ]
        gid = {k: i for i, k in enumerate(self.groups)}
        # flat tables: per route (in OD order) its branch points as (option id, branch id); branches as option sets
        branch_opts: list[list[int]] = []
        self._routes: list[tuple[int, list[tuple[int, int]]]] = []  # (OD index, [(option, branch)]) per route
        self._od_sizes = []
        for d, per_route in self._od:
            self._od_sizes.append((d, len(per_route)))
            seen: dict[tuple, int] = {}
            for points in per_route:
                entries = []
                for key, opt, branches in points:
                    g = gid[key]
                    ids = tuple(int(self._opt0[g] + self.options[g].index(b)) for b in branches)
                    if (key, ids) not in seen:
                        seen[(key, ids)] = len(branch_opts)
                        branch_opts.append(list(ids))
                    entries.append((int(self._opt0[g] + self.options[g].index(opt)), seen[(key, ids)]))
                self._routes.append((d, entries))
        n_opt = int(self._opt0[-1])
        self._B = np.zeros((n_opt, len(branch_opts)))  # option -> branch membership (branch sums = shares @ B)
        for b, ids in enumerate(branch_opts):
            self._B[ids, b] = 1.0
        self._branch_n = np.array([len(i) for i in branch_opts], float)
        depth = max((len(e) for _, e in self._routes), default=0)
        nr = len(self._routes)
        self._num = np.full((nr, max(depth, 1)), -1, np.int64)
        self._br = np.full((nr, max(depth, 1)), -1, np.int64)
        for i, (_, entries) in enumerate(self._routes):
            for j, (o, b) in enumerate(entries):
                self._num[i, j], self._br[i, j] = o, b
        self._pad = self._num < 0

    def option_shares(self, G: np.ndarray) -> np.ndarray:
        """[..., n_variables] regional variables -> [..., n_options] each split's option shares (stick breaking)."""
        G = np.asarray(G, float)
        out = np.empty(G.shape[:-1] + (int(self._opt0[-1]),))
        for g in range(len(self.groups)):
            out[..., self._opt0[g] : self._opt0[g + 1]] = eq.stick_breaking(G[..., self._gvar0[g] : self._gvar0[g + 1]])
        return out

    def route_shares(self, G: np.ndarray) -> np.ndarray:
        """[..., n_variables] -> [..., n_routes of OD pairs with alternatives] theta-hat, in OD and route order."""
        s = self.option_shares(G)
        sums = s @ self._B
        num = np.take(s, np.where(self._pad, 0, self._num), axis=-1)
        den = np.take(sums, np.where(self._pad, 0, self._br), axis=-1)
        even = 1.0 / self._branch_n[np.where(self._pad, 0, self._br)]
        f = np.where(den > 0, num / np.where(den > 0, den, 1.0), even)
        return np.where(self._pad, 1.0, f).prod(-1)

    def od_guidance(self, G: np.ndarray) -> np.ndarray:
        """[..., n_variables] regional variables -> [..., n_od_guidance] the per-OD stick-breaking variables
        of the control vector (``spec.control_slices()["guidance"]`` order)."""
        th = self.route_shares(G)
        parts, i = [], 0
        for _, m in self._od_sizes:
            t = th[..., i : i + m]
            i += m
            rest = 1.0 - np.concatenate([np.zeros(t.shape[:-1] + (1,)), np.cumsum(t[..., :-1], -1)], -1)
            g = np.where(
                rest[..., :-1] > 1e-12, t[..., :-1] / np.where(rest[..., :-1] > 1e-12, rest[..., :-1], 1.0), 0.0
            )
            parts.append(np.clip(g, 0.0, 1.0))
        return np.concatenate(parts, -1) if parts else np.zeros(np.shape(G)[:-1] + (0,))

    def from_route_shares(self, theta: list[np.ndarray]) -> np.ndarray:
        """Per OD pair with alternatives its route shares -> regional variables whose splits are, per option,
        the mean over the OD pairs' branches there of the share of the branch's traffic that takes it (what
        "do nothing" seeds the search with; exact where each split belongs to one OD pair)."""
        from mixflow.model.controls import shares_to_guidance

        n_opt = int(self._opt0[-1])
        total, count = np.zeros(n_opt), np.zeros(n_opt)
        k = 0
        for (_, m), t in zip(self._od_sizes, theta, strict=True):
            at_branch: dict[int, float] = {}
            via: dict[tuple[int, int], float] = {}
            for j in range(m):
                for o, b in self._routes[k + j][1]:
                    at_branch[b] = at_branch.get(b, 0.0) + float(t[j])
                    via[(o, b)] = via.get((o, b), 0.0) + float(t[j])
            for b, mass in at_branch.items():
                for o in np.flatnonzero(self._B[:, b]):
                    total[o] += via.get((int(o), b), 0.0) / mass if mass > 0 else 1.0 / self._branch_n[b]
                    count[o] += 1
            k += m
        G = []
        for g in range(len(self.groups)):
            sl = slice(self._opt0[g], self._opt0[g + 1])
            x = np.where(count[sl] > 0, total[sl] / np.maximum(count[sl], 1), 0.0)
            x = x / x.sum() if x.sum() > 0 else np.full(len(x), 1.0 / len(x))
            G.extend(shares_to_guidance(x))
        return np.array(G, float)
