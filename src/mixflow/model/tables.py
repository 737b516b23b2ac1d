"""The compiled network's layout: one record table per index space, as the kernel reads it.

:func:`~mixflow.model.spec.compile_spec` compiles a scenario straight into :class:`KernelTables`, where each
index space (regions, legs, cells, slots, ...) is *one* numpy record array whose fields are that space's
quantities, so that

* a stage keeps a handful of table pointers live, not dozens (they no longer spill to the stack);
* the index fields are unsigned where they cannot be negative (``u4``): numba then skips Python's
  negative-index wraparound on every read through them; ``-1`` sentinels stay signed (``i4``) and
  are read after their ``>= 0`` test;
* a batch call unboxes a dozen arrays instead of about 80 (that cost is per call, so it matters at
  small P);
* the parameters a loop needs sit beside its indices: each ramp carries its direction's ramp
  diagram, each cell its length, so the hot loops read no second table.

The numpy reference and the edges read :class:`~mixflow.model.spec.SpecArrays`, one array per quantity:
its parameters of regions, legs and expressway directions are views of these tables' fields (:data:`VIEWS`:
one copy of each number), its indices the signed arrays with their ``-1`` sentinels, so that the reference
stays an independent reading of the equations. The tables are built once per spec, at compile time.
"""

from __future__ import annotations

from collections import namedtuple
from functools import lru_cache
from typing import TYPE_CHECKING

import numpy as np

from mixflow.model.spec_parts import LEG_END_BOUNDARY, LEG_END_COMPLETE, LEG_END_ONRAMP

if TYPE_CHECKING:
    from mixflow.model.spec import NetworkSpec

__all__ = ["KernelTables", "RECORDS", "VIEWS", "build_tables", "kernel_tables", "kernel_arguments", "views"]

U4, I4, F8 = np.uint32, np.int32, np.float64


def _dtype(*fields):
    return np.dtype(list(fields), align=True)


REGION = _dtype(  # eqs. (13) or the trapezoid (trap 1, n2, njam), (19)
    ("vf", F8), ("ncr", F8), ("xi", F8), ("gamma", F8), ("trap", F8), ("n2", F8), ("njam", F8), ("nmax", F8),
    ("cmax", F8),
)  # fmt: skip
LEG = _dtype(
    ("atl", F8),  # ATL of its path type, m
    ("inv_atl", F8),  # 1 / ATL
    ("region", U4),
    ("end", U4),  # LEG_END_COMPLETE, LEG_END_BOUNDARY or LEG_END_ONRAMP
    ("exit", U4),  # the boundary direction or on-ramp it leaves by (per end; 0 when the trip ends)
    ("next", U4),  # after a boundary: the route's next region leg (0 otherwise)
    ("onramp_cls", U4),  # after an on-ramp: the route's class on it (0 otherwise)
)
BOUNDARY = _dtype(("to", U4))  # the region it leads into
EXPRESSWAY = _dtype(
    ("first", U4),  # its cells: first .. last, that is first .. end - 1
    ("last", U4),
    ("end", U4),
    ("orig_route0", U4),  # the routes starting at its upstream end: orig_route0 .. orig_route1 - 1
    ("orig_route1", U4),
    ("bottleneck", U4),  # 1: its on-ramp cells are merge bottlenecks, eq. (12)
    ("ls", F8),  # cell length, m
    ("vf1", F8),  # the mainline's triangle
    ("c1", F8),
    ("kj1", F8),
    ("w1", F8),
    ("cb", F8),  # eq. (12)
    ("kcb", F8),
    ("lam", F8),
    ("lr", F8),  # ramp cell length, m
)
CELL = _dtype(
    ("exp", U4),  # its direction
    ("slot0", U4),  # its slots: slot0 .. slot1 - 1
    ("slot1", U4),
    ("onramp", I4),  # the on-ramp merging into it, or -1
    ("offramp", I4),  # the off-ramp diverging from it, or -1
    ("ls", F8),  # its length (its direction's)
)
SLOT = _dtype(
    ("cell", U4),  # its cell g and class c: the state's K[g, c]
    ("cls", U4),
    ("next", I4),  # the slot of the same class in the next cell, or -1
    ("offramp_cls", I4),  # the class on the cell's off-ramp its vehicles join, or -1 (they go on)
)
RAMP = _dtype(  # on- and off-ramps alike
    ("exp", U4),  # its direction
    ("cell", U4),  # the mainline cell it merges into / diverges from
    ("region", U4),  # the region it comes from / discharges into
    ("ncls", U4),  # its classes
    ("vf", F8),  # its direction's ramp triangle
    ("c", F8),
    ("kj", F8),
    ("w", F8),
    ("lr", F8),  # its length
    ("ls", F8),  # the length of its direction's mainline cells
)
ROUTE = _dtype(
    ("leg0", U4),  # its region legs: leg0 .. leg0 + nlegs - 1
    ("nlegs", U4),
    ("exp_a", U4),  # its mainline cells exp_a .. exp_b (where exp >= 0)
    ("exp_b", U4),
    ("origin_node", U4),
    ("first_leg", I4),  # its first region leg, or -1 (it starts on an expressway)
    ("exp", I4),  # its expressway direction, or -1
    ("onramp", I4),  # its on-ramp, or -1
    ("offramp", I4),  # its off-ramp, or -1
    ("origin_exp", I4),  # the direction it starts upstream of, or -1
    ("first_slot", U4),  # the slot it enters there (0 where origin_exp is -1)
    ("origin_region", I4),  # the region of its first leg, or -1 (it starts on an expressway)
)
OD = _dtype(("nroutes", U4), ("route0", U4), ("goff", I4))  # its routes route0 .. route0 + nroutes - 1

KernelTables = namedtuple(
    "KernelTables",
    (
        "ts",
        "tt_queue_aware",
        "ctrl_u_start",
        "ctrl_eta_start",
        "ctrl_g_start",
        "region",  # [r] REGION
        "leg",  # [l] LEG
        "boundary",  # [b] BOUNDARY
        "exp",  # [e] EXPRESSWAY
        "cell",  # [g] CELL
        "slot",  # [s] SLOT
        "onramp",  # [o] RAMP
        "offramp",  # [f] RAMP
        "route",  # [y] ROUTE
        "od",  # [d] OD
        "o_cls_slot",  # [o, j] u4: the mainline slot an on-ramp class merges into
        "f_cls_leg",  # [f, j] u4: the region leg an off-ramp class joins
        "max_routes",  # the most alternatives of an OD pair
        "route_leg",  # [i] u4: the region legs of the routes, route y's at leg0 .. leg0 + nlegs - 1
    ),
)


#: the record type of each table of :class:`KernelTables`
RECORDS = {
    "region": REGION,
    "leg": LEG,
    "boundary": BOUNDARY,
    "exp": EXPRESSWAY,
    "cell": CELL,
    "slot": SLOT,
    "onramp": RAMP,
    "offramp": RAMP,
    "route": ROUTE,
    "od": OD,
}


def _table(dtype, n, **columns):
    t = np.zeros(n, dtype)
    for name, values in columns.items():
        v = np.asarray(values)
        if np.issubdtype(t.dtype[name], np.unsignedinteger) and v.size and v.min() < 0:
            raise ValueError(f"kernel table field {name} must not be negative")
        t[name] = v
    t.setflags(write=False)
    return t


def _where(read, values):
    """``values`` where the kernel reads them (``read``), 0 elsewhere: they must be indices there."""
    values = np.asarray(values)
    if np.any(values[read] < 0):
        raise ValueError("a kernel table index is -1 where the kernel reads it")
    return np.where(read, values, 0)


def _uncls(a, ncls):
    """A padded [n, j] class table as u4 (the padding, -1, is never read: it becomes 0)."""
    a = np.asarray(a)
    read = np.arange(a.shape[1])[None, :] < np.asarray(ncls)[:, None]
    out = _where(read, a).astype(U4)
    out.setflags(write=False)
    return out


def readonly(a, dtype=None):
    """``a`` as an array (of ``dtype`` where given) that cannot be written to, as every table here."""
    a = np.asarray(a, dtype)
    a.setflags(write=False)
    return a


def _origin_region(first_leg, leg_region) -> np.ndarray:
    """Each route's origin region: the region of its first leg, -1 for a route without one (expressway only)."""
    first_leg, leg_region = np.asarray(first_leg, np.int64), np.asarray(leg_region, np.int64)
    out = np.full(first_leg.shape, -1, np.int64)
    has = first_leg >= 0
    out[has] = leg_region[first_leg[has]]
    return out


#: the quantities :class:`~mixflow.model.spec.SpecArrays` reads as views of a table: (table, the prefix of their
#: names there) -> the table's fields; ``r_vf`` is ``region["vf"]``, ``leg_atl`` is ``leg["atl"]``, ...
VIEWS = {
    ("region", "r_"): ("vf", "ncr", "xi", "gamma", "trap", "n2", "njam", "nmax", "cmax"),
    ("leg", "leg_"): ("atl", "inv_atl"),
    ("exp", "e_"): ("ls", "vf1", "c1", "kj1", "w1", "cb", "kcb", "lam", "lr"),
}


def views(tables: KernelTables) -> dict[str, np.ndarray]:
    """The :data:`VIEWS` of ``tables``, by their :class:`~mixflow.model.spec.SpecArrays` name (read-only)."""
    return {prefix + f: getattr(tables, t)[f] for (t, prefix), fields in VIEWS.items() for f in fields}


def kernel_tables(spec: NetworkSpec) -> KernelTables:
    """The tables of ``spec``, as :func:`~mixflow.model.spec.compile_spec` built them."""
    return spec.tables


def build_tables(A) -> KernelTables:
    """The tables of the compiled quantities ``A`` (anything with :class:`~mixflow.model.spec.SpecArrays`'s
    names: :func:`~mixflow.model.spec.compile_spec` passes them as it builds them). Every number is copied,
    not recomputed."""
    e_on, e_off = A.o_exp, A.f_exp
    ends = np.asarray(A.leg_end)
    starts_upstream = np.asarray(A.y_origin_exp) >= 0
    on_expressway = np.asarray(A.y_exp) >= 0

    def ramps(e, cell, region, ncls):
        return _table(
            RAMP, len(e), exp=e, cell=cell, region=region, ncls=ncls, vf=A.e_vf2[e], c=A.e_c2[e], kj=A.e_kj2[e],
            w=A.e_w2[e], lr=A.e_lr[e], ls=A.e_ls[e],
        )  # fmt: skip

    return KernelTables(
        ts=float(A.ts),
        tt_queue_aware=int(A.tt_queue_aware),
        ctrl_u_start=int(A.ctrl_u_start),
        ctrl_eta_start=int(A.ctrl_eta_start),
        ctrl_g_start=int(A.ctrl_g_start),
        region=_table(
            REGION,
            len(A.r_vf),
            vf=A.r_vf,
            ncr=A.r_ncr,
            xi=A.r_xi,
            gamma=A.r_gamma,
            trap=A.r_trap,
            n2=A.r_n2,
            njam=A.r_njam,
            nmax=A.r_nmax,
            cmax=A.r_cmax,
        ),  # fmt: skip
        leg=_table(
            LEG,
            len(A.leg_region),
            atl=A.leg_atl,
            inv_atl=A.leg_inv_atl,
            region=A.leg_region,
            end=A.leg_end,
            exit=_where(ends != LEG_END_COMPLETE, A.leg_exit),
            next=_where(ends == LEG_END_BOUNDARY, A.leg_next),
            onramp_cls=_where(ends == LEG_END_ONRAMP, A.leg_onramp_cls),
        ),
        boundary=_table(BOUNDARY, len(A.b_to), to=A.b_to),
        exp=_table(
            EXPRESSWAY,
            len(A.e_first),
            first=A.e_first,
            last=A.e_last,
            end=np.asarray(A.e_last) + 1,
            orig_route0=A.e_orig_route0,
            orig_route1=A.e_orig_route1,
            bottleneck=A.e_bn,
            ls=A.e_ls,
            vf1=A.e_vf1,
            c1=A.e_c1,
            kj1=A.e_kj1,
            w1=A.e_w1,
            cb=A.e_cb,
            kcb=A.e_kcb,
            lam=A.e_lam,
            lr=A.e_lr,
        ),
        cell=_table(
            CELL,
            len(A.g_exp),
            exp=A.g_exp,
            slot0=A.g_slot0,
            slot1=A.g_slot1,
            onramp=A.g_onramp,
            offramp=A.g_offramp,
            ls=A.e_ls[A.g_exp],
        ),
        slot=_table(SLOT, len(A.s_cell), cell=A.s_cell, cls=A.s_cls, next=A.s_next, offramp_cls=A.s_offramp_cls),
        onramp=ramps(e_on, A.o_cell, A.o_region, A.o_ncls),
        offramp=ramps(e_off, A.f_cell, A.f_region, A.f_ncls),
        route=_table(
            ROUTE,
            len(A.y_first_leg),
            leg0=A.y_leg0,
            nlegs=A.y_nlegs,
            exp_a=_where(on_expressway, A.y_exp_a),
            exp_b=_where(on_expressway, A.y_exp_b),
            origin_node=A.y_origin_node,
            first_leg=A.y_first_leg,
            exp=A.y_exp,
            onramp=A.y_onramp,
            offramp=A.y_offramp,
            origin_exp=A.y_origin_exp,
            first_slot=_where(starts_upstream, A.y_first_slot),
            origin_region=_origin_region(A.y_first_leg, A.leg_region),
        ),
        od=_table(OD, len(A.d_nroutes), nroutes=A.d_nroutes, route0=A.d_route0, goff=A.d_goff),
        o_cls_slot=_uncls(A.o_cls_slot, A.o_ncls),
        f_cls_leg=_uncls(A.f_cls_leg, A.f_ncls),
        max_routes=int(A.d_routes.shape[1]),
        route_leg=readonly(
            np.arange(len(A.leg_region)), U4
        ),  # a route's legs are consecutive (compact: model/compact.py)
    )


@lru_cache(maxsize=64)
def kernel_arguments(spec: NetworkSpec) -> KernelTables:
    """:func:`kernel_tables` with each record table as its bytes (``uint8``), as the kernel takes them.

    numba's dispatcher types an array of numbers in C on every call, but an array of records in
    Python (about 50 us each, every call); the kernel views the bytes as the records again, once
    per call (:func:`mixflow.model.kernel.rollout_serial`).
    """
    T = kernel_tables(spec)
    return T._replace(**{name: getattr(T, name).view(np.uint8) for name in RECORDS})
