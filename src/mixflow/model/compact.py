"""The model with vehicles kept by *remaining path* instead of by route: the same dynamics, fewer classes.

The per-route state (:class:`~mixflow.model.state.State`) keeps every route's vehicles apart in every
element: a region leg per (route, region), a mainline slot per (cell, route), a ramp class per (ramp,
route). From a given element on, though, vehicles of two routes whose remaining paths are the same
behave identically:

* a mainline class's flow is its density times the cell's sending ratio sigma / K, held back by the
  cell's one FIFO factor (eqs. (1), (8), (10)), and on- and off-ramp classes are discharged in
  proportion to their density (eqs. (6), (7)): every flow is linear in the class's own density, with
  coefficients that depend only on the element's totals and on where the class goes next;
* a region leg's exit demand is n^y v / ATL (eqs. (14)-(17)) and its exit admits the same share phi of
  every leg that leaves by it (eqs. (19), (20)): linear in n^y, with coefficients set by the region, the
  leg's ATL and its exit.

So the sum of two such classes obeys the equations of one, and merging every set of elements that
share (element, what they do there, everything downstream) is exact: the totals, flows, travel times,
route choice and TTS are those of the per-route model, up to the order of floating-point sums
(tested to 1e-9 relative). Route choice and the origin queues stay per route: a route's travel time
(21)-(31) only reads totals and the exits' phi, which merged elements share.

This module builds, from a spec's kernel tables, the tables of that *compact* model (the same record
layout, so the same compiled kernel runs it) and maps a per-route state onto it by summation. It is
what the MPC's predictions run (:class:`~mixflow.control.problem.MPCProblem`), where only the TTS of a
rollout is needed; a per-route state cannot be recovered from a compact one, so plants and recorded
runs keep the per-route model. On the paper's network it has 68 mainline slots instead of 112; on
``mixflow generate grid 9 --seed 0``, 1,237 instead of 2,995.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from mixflow.model.spec import LEG_END_BOUNDARY, LEG_END_ONRAMP, NetworkSpec
from mixflow.model.state import StateArrays
from mixflow.model.tables import CELL, LEG, RAMP, RECORDS, ROUTE, SLOT, U4, KernelTables, kernel_tables, readonly

__all__ = ["CompactModel", "CompactState", "compact_model", "compact_state"]

_LEG, _SLOT, _ON, _OFF = 0, 1, 2, 3  # the element kinds


@dataclass(frozen=True, eq=False)
class CompactModel:
    """The compact tables of a spec and the maps from its per-route elements onto them.

    tables     :class:`~mixflow.model.tables.KernelTables` of the compact model
    arguments  the same with each record table as bytes, as the kernel takes them
    leg_of     [n_legs] the compact leg of each per-route leg
    slot_of    [n_slots] the compact slot of each per-route slot
    on_of      [n_onramps, Con] the compact class of each on-ramp class (-1: padding)
    off_of     [n_offramps, Coff] the compact class of each off-ramp class (-1: padding)
    """

    tables: KernelTables
    arguments: KernelTables
    leg_of: np.ndarray
    slot_of: np.ndarray
    on_of: np.ndarray
    off_of: np.ndarray

    @property
    def shape(self) -> tuple:
        """(n_legs, (n_cells, C), (n_onramps, Con), (n_offramps, Coff)) of a compact state's arrays, C the most
        slots of a cell (a slot's class is its position in its cell)."""
        T = self.tables
        width = int(T.slot["cls"].max(initial=0)) + 1
        return (T.leg.shape[0], (T.cell.shape[0], width), T.o_cls_slot.shape, T.f_cls_leg.shape)

    @property
    def n_slots(self) -> int:
        return self.tables.slot.shape[0]

    @property
    def n_legs(self) -> int:
        return self.tables.leg.shape[0]


def _signatures(T: KernelTables) -> dict:
    """The class of every element: equal classes for equal (element, behaviour there, successor's class).

    Each element has one successor at most (a region leg: the next leg or its on-ramp class; an on-ramp
    class: the slot it merges into; a slot: the next cell's slot or the off-ramp class it joins; an
    off-ramp class: the leg it joins), so the classes are found from the downstream end, iteratively
    (a route may drive hundreds of cells).
    """
    leg, slot = T.leg, T.slot

    def successor(node):
        kind, i, j = node
        if kind == _LEG:
            end = int(leg[i]["end"])
            if end == LEG_END_BOUNDARY:
                return (_LEG, int(leg[i]["next"]), 0)
            if end == LEG_END_ONRAMP:
                return (_ON, int(leg[i]["exit"]), int(leg[i]["onramp_cls"]))
            return None
        if kind == _SLOT:
            f = int(T.cell[slot[i]["cell"]]["offramp"])
            if slot[i]["offramp_cls"] >= 0:
                return (_OFF, f, int(slot[i]["offramp_cls"]))
            return (_SLOT, int(slot[i]["next"]), 0) if slot[i]["next"] >= 0 else None
        if kind == _ON:
            return (_SLOT, int(T.o_cls_slot[i, j]), 0)
        return (_LEG, int(T.f_cls_leg[i, j]), 0)

    def own(node):
        """What the element is and does, apart from its successor."""
        kind, i, j = node
        if kind == _LEG:
            L = leg[i]
            return (kind, int(L["region"]), float(L["atl"]), float(L["inv_atl"]), int(L["end"]), int(L["exit"]))
        if kind == _SLOT:
            return (kind, int(slot[i]["cell"]))
        return (kind, i)

    nodes = [(_LEG, i, 0) for i in range(leg.shape[0])] + [(_SLOT, i, 0) for i in range(slot.shape[0])]
    nodes += [(_ON, o, j) for o in range(T.onramp.shape[0]) for j in range(int(T.onramp[o]["ncls"]))]
    nodes += [(_OFF, f, j) for f in range(T.offramp.shape[0]) for j in range(int(T.offramp[f]["ncls"]))]
    cls: dict = {}
    ids: dict = {}
    for start in nodes:
        chain = []
        node = start
        while node is not None and node not in cls:
            chain.append(node)
            node = successor(node)
        nxt = cls[node] if node is not None else -1
        for nd in reversed(chain):
            key = (own(nd), nxt)
            nxt = cls[nd] = ids.setdefault(key, len(ids))
    return cls


def _first_of(of: np.ndarray) -> np.ndarray:
    """[n] the first per-route element of each compact one, given each per-route element's compact index
    ``of`` (compact indices are numbered in order of first appearance, 0 .. n - 1)."""
    return np.unique(of, return_index=True)[1]


@lru_cache(maxsize=32)
def compact_model(spec: NetworkSpec) -> CompactModel:
    """The compact model of ``spec`` (built once per spec)."""
    T = kernel_tables(spec)
    cls = _signatures(T)
    nL, nS, nC = T.leg.shape[0], T.slot.shape[0], T.cell.shape[0]
    nO, nF = T.onramp.shape[0], T.offramp.shape[0]

    def number(kind, items):
        """Compact indices for the elements ``items`` of one kind, in order of first appearance."""
        index, of = {}, []
        for it in items:
            of.append(index.setdefault(cls[(kind, *it)], len(index)))
        return index, np.asarray(of, np.int64)

    _, leg_of = number(_LEG, [(i, 0) for i in range(nL)])
    # slots: numbered cell by cell (the kernel's slots of a cell are consecutive); a slot's class within
    # its cell is its position there (the kernel only links slots through ``next``)
    _, slot_of = number(_SLOT, [(i, 0) for i in range(nS)])  # sorted by cell already
    first_full = _first_of(slot_of)  # a representative per-route slot of each
    s_cell = T.slot["cell"][first_full]
    if np.any(np.diff(s_cell.astype(np.int64)) < 0):
        raise AssertionError("compact slots must stay sorted by cell")
    slot0 = np.searchsorted(s_cell, np.arange(nC), side="left")
    slot1 = np.searchsorted(s_cell, np.arange(nC), side="right")
    s_pos = np.arange(len(s_cell)) - slot0[s_cell]

    def ramp_classes(kind, ramps):
        maps, widths = [], []
        for r in range(ramps.shape[0]):
            idx = {}
            maps.append([idx.setdefault(cls[(kind, r, j)], len(idx)) for j in range(int(ramps[r]["ncls"]))])
            widths.append(len(idx))
        width = max(widths + [1])
        of = np.full((ramps.shape[0], max([len(m) for m in maps] + [1])), -1, np.int64)
        for r, m in enumerate(maps):
            of[r, : len(m)] = m
        return of, np.asarray(widths, np.int64), width

    on_of, on_n, on_w = ramp_classes(_ON, T.onramp)
    off_of, off_n, off_w = ramp_classes(_OFF, T.offramp)

    leg_rep = _first_of(leg_of)
    leg = np.array(T.leg[leg_rep], LEG)
    b = leg["end"] == LEG_END_BOUNDARY
    leg["next"][b] = leg_of[T.leg["next"][leg_rep[b]]]
    o = leg["end"] == LEG_END_ONRAMP
    leg["onramp_cls"][o] = on_of[T.leg["exit"][leg_rep[o]], T.leg["onramp_cls"][leg_rep[o]]]

    slot = np.zeros(len(s_cell), SLOT)
    slot["cell"] = s_cell
    slot["cls"] = s_pos
    full = T.slot[first_full]
    slot["next"] = np.where(full["next"] >= 0, slot_of[np.maximum(full["next"], 0)], -1)
    f_of_cell = T.cell["offramp"][full["cell"]]
    diverging = full["offramp_cls"] >= 0  # (none where the network has no off-ramp)
    slot["offramp_cls"] = -1
    slot["offramp_cls"][diverging] = off_of[f_of_cell[diverging], full["offramp_cls"][diverging]]

    cell = np.array(T.cell, CELL)
    cell["slot0"], cell["slot1"] = slot0, slot1
    onramp = np.array(T.onramp, RAMP)
    onramp["ncls"] = on_n
    offramp = np.array(T.offramp, RAMP)
    offramp["ncls"] = off_n
    o_cls_slot = np.zeros((nO, on_w), np.uint32)
    for r in range(nO):
        for j in range(int(T.onramp[r]["ncls"])):
            o_cls_slot[r, on_of[r, j]] = slot_of[T.o_cls_slot[r, j]]
    f_cls_leg = np.zeros((nF, off_w), np.uint32)
    for r in range(nF):
        for j in range(int(T.offramp[r]["ncls"])):
            f_cls_leg[r, off_of[r, j]] = leg_of[T.f_cls_leg[r, j]]

    route = np.array(T.route, ROUTE)
    up = route["first_leg"] >= 0
    route["first_leg"][up] = leg_of[T.route["first_leg"][up]]
    st = route["origin_exp"] >= 0
    route["first_slot"][st] = slot_of[T.route["first_slot"][st]]

    tables = T._replace(
        leg=readonly(leg),
        slot=readonly(slot),
        cell=readonly(cell),
        onramp=readonly(onramp),
        offramp=readonly(offramp),
        route=readonly(route),
        o_cls_slot=readonly(o_cls_slot),
        f_cls_leg=readonly(f_cls_leg),
        route_leg=readonly(leg_of[np.asarray(T.route_leg, np.int64)], U4),
    )
    arguments = tables._replace(**{name: getattr(tables, name).view(np.uint8) for name in RECORDS})
    return CompactModel(tables, arguments, readonly(leg_of), readonly(slot_of), readonly(on_of), readonly(off_of))


@dataclass(frozen=True, eq=False)
class CompactState(StateArrays):
    """A state of the compact model (leading batch axis P): the arrays of
    :class:`~mixflow.model.state.State`, each element's vehicles those of every per-route element it merges;
    ``queue`` and ``cum`` are per route, as there."""


def compact_state(spec: NetworkSpec, state) -> CompactState:
    """The compact state of a per-route :class:`~mixflow.model.state.State` (any batch), by summation."""
    cm = compact_model(spec)
    T = kernel_tables(spec)
    P = state.batch
    nl, (nc, cw), (no, onw), (nf, offw) = cm.shape
    n2 = np.zeros((P, nl))
    np.add.at(n2.T, cm.leg_of, state.n.T)
    flat = np.zeros((P, cm.n_slots))
    np.add.at(flat.T, cm.slot_of, state.K[:, T.slot["cell"], T.slot["cls"]].T)
    K2 = np.zeros((P, nc, cw))
    K2[:, cm.tables.slot["cell"], cm.tables.slot["cls"]] = flat
    Kon2 = _ramp_sum(state.Kon, cm.on_of, (P, no, onw))
    Koff2 = _ramp_sum(state.Koff, cm.off_of, (P, nf, offw))
    return CompactState(n2, K2, Kon2, Koff2, state.queue.copy(), state.cum.copy())


def _ramp_sum(K, of, shape):
    out = np.zeros(shape)
    r, j = np.nonzero(of >= 0)
    if len(r):
        np.add.at(out.transpose(1, 2, 0), (r, of[r, j]), K[:, r, j].T)
    return out
