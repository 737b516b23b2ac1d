"""The model state: arrays with a leading batch axis (one row per particle / copy)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.spec import NetworkSpec
from mixflow.model.travel_times import route_travel_times

__all__ = ["State", "initial_state", "route_weights", "state_from_totals"]


@dataclass(frozen=True, eq=False)
class StateArrays:
    """The arrays of a model state, each with a leading batch axis (one row per particle / copy):
    vehicles in region legs ``n``, mainline classes ``K``, on- and off-ramp classes ``Kon``, ``Koff``,
    origin queues ``queue`` and the cumulative counts ``cum``; what their classes are is the subclass's."""

    n: np.ndarray
    K: np.ndarray
    Kon: np.ndarray
    Koff: np.ndarray
    queue: np.ndarray
    cum: np.ndarray

    @property
    def batch(self) -> int:
        return self.n.shape[0]

    def arrays(self) -> tuple[np.ndarray, ...]:
        return (self.n, self.K, self.Kon, self.Koff, self.queue, self.cum)

    def repeat(self, P: int):
        """This (single-row) state copied into P rows."""
        return type(self)(*(np.repeat(a[:1], P, axis=0) for a in self.arrays()))

    def row(self, i: int):
        return type(self)(*(a[i : i + 1].copy() for a in self.arrays()))

    def copy(self):
        return type(self)(*(a.copy() for a in self.arrays()))


@dataclass(frozen=True, eq=False)
class State(StateArrays):
    """Vehicles in the network, by route.

    n      [P, n_legs]               veh in each region leg (n_i^y of eq. (18))
    K      [P, n_cells, C]           veh/m of each mainline class (K^y of eqs. (1)-(10))
    Kon    [P, n_onramps, Con]       veh/m on each on-ramp cell, by class
    Koff   [P, n_offramps, Coff]     veh/m on each off-ramp cell, by class
    queue  [P, n_routes]             veh waiting at their origin
    cum    [P, 2]                    cumulative veh entered (generated) and exited
    """

    def region_accumulation(self, spec: NetworkSpec) -> np.ndarray:
        """[P, n_regions] n_i = sum over the region's legs of n_i^y (Section III-B)."""
        A = spec.arrays
        nr = np.zeros((self.batch, len(A.r_vf)))
        np.add.at(nr.T, A.leg_region, self.n.T)
        return nr

    def totals(self, spec: NetworkSpec) -> dict[str, np.ndarray]:
        A = spec.arrays
        ls = A.e_ls[A.g_exp]
        inside = (
            self.n.sum(1)
            + (self.K.sum(2) * ls).sum(1)
            + (self.Kon.sum(2) * A.e_lr[A.o_exp]).sum(1)
            + (self.Koff.sum(2) * A.e_lr[A.f_exp]).sum(1)
        )
        return {"inside": inside, "queued": self.queue.sum(1), "entered": self.cum[:, 0], "exited": self.cum[:, 1]}

    def conservation_error(self, spec: NetworkSpec) -> np.ndarray:
        t = self.totals(spec)
        return t["entered"] - t["exited"] - t["inside"] - t["queued"]


def empty_state(spec: NetworkSpec, P: int = 1) -> State:
    A = spec.arrays
    return State(
        n=np.zeros((P, len(A.leg_region))),
        K=np.zeros((P, len(A.g_exp), A.c_route.shape[1])),
        Kon=np.zeros((P, len(A.o_exp), A.o_cls_main.shape[1])),
        Koff=np.zeros((P, len(A.f_exp), A.f_cls_leg.shape[1])),
        queue=np.zeros((P, len(A.y_first_leg))),
        cum=np.zeros((P, 2)),
    )


def _batch_size(spec: NetworkSpec, P) -> int:
    """``P`` as a batch size: an integer of at least 1 whose state fits in the memory :class:`mixflow.limits.Limits`
    allow (half this machine's by default); ``spec`` a NetworkSpec (TypeError / ValueError naming the argument)."""
    from mixflow.limits import Limits, _gib
    from mixflow.model.args import integer_arg, spec_arg

    spec_arg(spec)
    P = integer_arg(P, "P", lo=1)
    per_row = sum(a[0].nbytes for a in empty_state(spec, 1).arrays())
    limit = Limits().memory
    if P * per_row > limit:
        raise ValueError(f"P: {P} rows of this state take {_gib(P * per_row)}; the memory limit is {_gib(limit)}")
    return P


def initial_state(spec: NetworkSpec, P: int = 1) -> State:
    """The scenario's initial state, split over routes.

    A region's initial accumulation n_i(0) and an expressway's initial density are split
    over the legs / classes present there in proportion to each route's demand at t = 0
    (its OD's rate times its logit share at the initial state, with the travel times of eq. (21):
    nothing is held back before the first step); where no route present
    has demand at t = 0 the split is equal. The initial vehicles count as entered.
    """
    P = _batch_size(spec, P)
    A = spec.arrays
    k0 = spec.initial["density_veh_m"]
    ktot = k0[A.g_exp] if len(A.g_exp) else np.zeros(0)
    st = state_from_totals(spec, spec.initial["region_veh"], ktot, np.zeros(len(A.o_exp)), np.zeros(len(A.f_exp)))
    return st.repeat(P) if P != 1 else st


def route_weights(
    spec: NetworkSpec, nr: np.ndarray, k: np.ndarray, kon: np.ndarray, koff: np.ndarray, step: int = 0
) -> np.ndarray:
    """[n_routes] each route's share of new traffic at ``step``: its OD's rate times its logit
    share (eq. (33)) under the travel times of eq. (21) at the given totals."""
    T = route_travel_times(spec, nr[None], k[None], kon[None], koff[None])[0]
    row = spec.demand[min(max(int(step), 0), spec.demand.shape[0] - 1)]
    w = np.zeros(len(spec.arrays.y_first_leg))
    for d, routes in enumerate(spec.od_route_index):
        r = np.array(routes)
        w[r] = row[d] * eq.logit_shares(T[r], spec.mu_per_s)
    return w


def _split(total: float, wt: np.ndarray) -> np.ndarray:
    """``total`` over the entries of ``wt`` in proportion to them (equal where they are all 0)."""
    wt = wt / wt.sum() if wt.sum() > 0 else np.full(len(wt), 1.0 / len(wt))
    return total * wt


def state_from_totals(
    spec: NetworkSpec,
    nr: np.ndarray,
    k: np.ndarray,
    kon: np.ndarray,
    koff: np.ndarray,
    *,
    queue: np.ndarray | None = None,
    legs: np.ndarray | None = None,
    step: int = 0,
) -> State:
    """A model state (one row) from totals: veh per region ``nr`` [n_regions], veh/m per mainline cell
    ``k`` [n_cells], per on-ramp ``kon`` and off-ramp ``koff``, veh waiting per origin ``queue``
    [n_origins]; where a total covers several routes it is split over the legs / classes present in
    proportion to :func:`route_weights` at ``step``. ``legs`` [n_legs], where known, replaces the split of
    the regions. Everything in it counts as entered.

    A total above what the model can hold there -- a density above the cell's or ramp's jam density, an
    accumulation above the region's n_max, as a microsimulation's queues can measure -- is cut to it: the
    model's equations need k <= k_j (a negative supply would run its flows backwards). What is cut is not in
    the model's state (the plant keeps it); :func:`held_beyond_jam` says how much that is."""
    A = spec.arrays
    nr, k, kon, koff = _within_jam(spec, nr, k, kon, koff)
    if legs is not None:
        legs = np.asarray(legs, float)
        have = np.bincount(A.leg_region, weights=legs, minlength=len(nr))
        nmax = np.asarray(A.r_nmax, float)
        legs = legs * np.where(have > nmax, nmax / np.where(have > 0, have, 1.0), 1.0)[A.leg_region]
    w = route_weights(spec, np.asarray(nr, float), k, kon, koff, step)
    n = np.zeros(len(A.leg_region))
    if legs is not None:
        n[:] = legs
    else:
        for reg in range(len(nr)):
            sel = np.flatnonzero(A.leg_region == reg)
            if len(sel):
                n[sel] = _split(nr[reg], w[A.leg_route[sel]])
    st = empty_state(spec, 1)
    K = np.zeros(st.K.shape[1:])
    for g in range(len(A.g_exp)):
        e = A.g_exp[g]
        present = [c for c in range(A.e_ncls[e]) if _class_present(spec, e, c, g)]
        if present:
            K[g, present] = _split(k[g], np.array([w[A.c_route[e, c]] for c in present]))
    Kon = np.zeros(st.Kon.shape[1:])
    for o in range(len(A.o_exp)):
        cls = A.o_cls_main[o, : A.o_ncls[o]]
        if len(cls) and kon[o] != 0:
            Kon[o, : len(cls)] = _split(kon[o], w[A.c_route[A.o_exp[o], cls]])
    Koff = np.zeros(st.Koff.shape[1:])
    for f in range(len(A.f_exp)):
        cls_legs = A.f_cls_leg[f, : A.f_ncls[f]]
        if len(cls_legs) and koff[f] != 0:
            Koff[f, : len(cls_legs)] = _split(koff[f], w[A.leg_route[cls_legs]])
    q = np.zeros(len(A.y_first_leg))
    if queue is not None:
        for o in range(len(queue)):
            ys = np.flatnonzero(A.y_origin_node == o)
            if len(ys) and queue[o] != 0:
                q[ys] = _split(queue[o], w[ys])
    st = State(n=n[None], K=K[None], Kon=Kon[None], Koff=Koff[None], queue=q[None], cum=st.cum)
    t = st.totals(spec)
    st.cum[:, 0] = t["inside"] + t["queued"]
    return st


def _within_jam(spec: NetworkSpec, nr, k, kon, koff):
    """The totals cut to what the model holds: [0, n_max] per region, [0, k_j] per cell and ramp."""
    A = spec.arrays
    nr = np.clip(np.asarray(nr, float), 0.0, np.asarray(A.r_nmax, float))
    k = np.clip(np.asarray(k, float), 0.0, np.asarray(A.e_kj1, float)[A.g_exp])
    kon = np.clip(np.asarray(kon, float), 0.0, np.asarray(A.e_kj2, float)[A.o_exp])
    koff = np.clip(np.asarray(koff, float), 0.0, np.asarray(A.e_kj2, float)[A.f_exp])
    return nr, k, kon, koff


def held_beyond_jam(spec: NetworkSpec, nr, k, kon, koff) -> float:
    """Vehicles in the totals beyond what the model can hold (what :func:`state_from_totals` leaves out)."""
    A = spec.arrays
    cut = _within_jam(spec, nr, k, kon, koff)
    lengths = (
        None,
        np.asarray(A.e_ls, float)[A.g_exp],
        np.asarray(A.e_lr, float)[A.o_exp],
        np.asarray(A.e_lr)[A.f_exp],
    )
    out = 0.0
    for raw, kept, length in zip((nr, k, kon, koff), cut, lengths, strict=True):
        d = np.maximum(np.asarray(raw, float) - kept, 0.0)
        out += float(d.sum() if length is None else (d * length).sum())
    return out


def _class_present(spec: NetworkSpec, e: int, c: int, g: int) -> bool:
    A = spec.arrays
    y = A.c_route[e, c]
    return A.y_exp_a[y] <= g <= A.y_exp_b[y]
