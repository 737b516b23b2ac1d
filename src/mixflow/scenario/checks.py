"""Checks across fields that the schema cannot express: a scenario's semantics."""

from __future__ import annotations

import math

from mixflow.errors import ScenarioWarning
from mixflow.scenario.schema import (
    MAX_MFD_EXPONENT,
    MAX_VEHICLES,
    RESERVED_NAMES,
    TRIP_LENGTH_KEYS,
    Scenario,
    SumoConfig,
)

# --------------------------------------------------------------------------- semantics


#: each MFD shape's own keys of a region (the others' are errors there)
MFD_SHAPE_KEYS = {"exponential": ("xi", "gamma"), "trapezoid": ("plateau_end_veh", "jam_accumulation_veh")}


def _mfd_problems(f: str, r, fail) -> None:
    """A region's MFD: its shape's keys there and no other's, and a usable speed for 0 <= n <= n_max."""
    own = MFD_SHAPE_KEYS[r.mfd_shape]
    for shape, keys in MFD_SHAPE_KEYS.items():
        for key in keys:
            if shape != r.mfd_shape and getattr(r, key) is not None:
                fail(f"{f}.{key}", f"not a parameter of mfd_shape = {r.mfd_shape!r} (it takes {', '.join(own)})")
            elif shape == r.mfd_shape and getattr(r, key) is None:
                fail(f"{f}.{key}", f"missing: mfd_shape = {r.mfd_shape!r} needs it")
    if any(getattr(r, key) is None for key in own):
        return
    if r.mfd_shape == "trapezoid":
        if not r.critical_accumulation_veh < r.plateau_end_veh:
            fail(f"{f}.plateau_end_veh", "must exceed critical_accumulation_veh (the flat top runs from it)")
        elif not r.plateau_end_veh < r.jam_accumulation_veh:
            fail(f"{f}.jam_accumulation_veh", "must exceed plateau_end_veh (the production falls from it)")
        elif not r.max_accumulation_veh < r.jam_accumulation_veh:
            fail(
                f"{f}.jam_accumulation_veh",
                f"must exceed max_accumulation_veh = {r.max_accumulation_veh:g} (eq. (19) admits vehicles up to "
                "n_max, and at n_jam the region would be gridlocked for good)",
            )
        return
    ratio = r.max_accumulation_veh / r.critical_accumulation_veh
    try:
        exponent = r.xi * ratio**r.gamma
    except OverflowError:
        exponent = math.inf
    if not exponent <= MAX_MFD_EXPONENT:  # eq. (13) must stay a usable speed for 0 <= n <= n_max
        fail(
            f"{f}.xi",
            f"the MFD speed at max_accumulation_veh, v_f exp(-xi (n_max/n_cr)^gamma) = v_f exp(-{exponent:.4g}), "
            f"is degenerate (it underflows, and every travel time with it): xi (n_max/n_cr)^gamma must be at most "
            f"{MAX_MFD_EXPONENT:g}, a speed at n_max of at least 1e-12 v_f; lower xi or gamma, or raise "
            "critical_accumulation_veh",
        )


def semantic_problems(sc: Scenario) -> list[tuple[str, str]]:  # noqa: C901 - a flat list of checks
    """Checks across fields that the schema cannot express; every problem, in file order."""
    out: list[tuple[str, str]] = []

    def fail(field: str, problem: str) -> None:
        out.append((field, problem))

    ts = sc.simulation.time_step_s
    names: dict[str, str] = {}
    for kind, items in (("regions", sc.regions), ("expressways", sc.expressways)):
        for i, it in enumerate(items):
            if it.name in RESERVED_NAMES:
                fail(f"{kind}[{i}].name", f"{it.name!r} is reserved (results use it for the sum of the columns)")
            if it.name in names:
                fail(f"{kind}[{i}].name", f"name {it.name!r} already used by {names[it.name]}")
            names.setdefault(it.name, f"{kind}[{i}]")
    region_names = {r.name for r in sc.regions}

    for i, r in enumerate(sc.regions):
        f = f"regions[{i}]"
        if r.critical_accumulation_veh >= r.max_accumulation_veh:
            fail(f"{f}.critical_accumulation_veh", "must be below max_accumulation_veh")
        if r.initial_accumulation_veh > r.max_accumulation_veh:
            fail(f"{f}.initial_accumulation_veh", "exceeds max_accumulation_veh")
        _mfd_problems(f, r, fail)
        if r.receiving_capacity_veh_s * ts > r.max_accumulation_veh:
            fail(f"{f}.receiving_capacity_veh_s", "times time_step_s exceeds max_accumulation_veh")
        for key in TRIP_LENGTH_KEYS:
            atl = getattr(r.trip_lengths_m, key)
            if atl is not None and r.free_flow_speed_m_s * ts > atl:
                fail(
                    f"{f}.trip_lengths_m.{key}",
                    f"{atl} m is shorter than free_flow_speed_m_s * time_step_s = "
                    f"{r.free_flow_speed_m_s * ts:g} m (a vehicle would finish in less than one step)",
                )

    seen_b = set()
    for i, b in enumerate(sc.boundaries):
        a, c = b.regions
        for k, nm in enumerate(b.regions):
            if nm not in region_names:
                fail(f"boundaries[{i}].regions[{k}]", f"unknown region {nm!r}")
        if a == c:
            fail(f"boundaries[{i}].regions", "a boundary joins two different regions")
        key = frozenset((a, c))
        if key in seen_b:
            fail(f"boundaries[{i}].regions", f"boundary {a}-{c} given twice")
        seen_b.add(key)

    for i, e in enumerate(sc.expressways):
        f = f"expressways[{i}]"
        for part, fd, length in (("mainline", e.mainline, e.cell_length_m), ("ramps", e.ramps, e.ramps.length_m)):
            vf = fd.free_flow_speed_kmh / 3.6
            kc = fd.capacity_veh_h / fd.free_flow_speed_kmh
            w = fd.capacity_veh_h / (fd.jam_density_veh_km - kc) / 3.6
            what = "cell_length_m" if part == "mainline" else "ramps.length_m"
            if vf * ts > length * (1 + 1e-12):
                fail(
                    f"{f}.{part}.free_flow_speed_kmh",
                    f"CFL violated: free-flow speed * time_step_s = {vf * ts:.4g} m exceeds {what} = {length:g} m",
                )
            if w * ts > length * (1 + 1e-12):
                fail(
                    f"{f}.{part}.jam_density_veh_km",
                    f"CFL violated: wave speed * time_step_s = {w * ts:.4g} m exceeds {what} = {length:g} m",
                )
        if e.initial_density_veh_km > e.mainline.jam_density_veh_km:
            fail(f"{f}.initial_density_veh_km", "exceeds the mainline jam density")
        if e.merge_bottleneck is not None:
            mb = e.merge_bottleneck
            if mb.capacity_veh_h > e.mainline.capacity_veh_h:
                fail(f"{f}.merge_bottleneck.capacity_veh_h", "exceeds the mainline capacity")
            if mb.critical_density_veh_km >= e.mainline.jam_density_veh_km:
                fail(f"{f}.merge_bottleneck.critical_density_veh_km", "must be below the mainline jam density")
        used_cells: dict[int, str] = {}
        for kind in ("on_ramps", "off_ramps"):
            seen_r = set()
            for j, rp in enumerate(getattr(e, kind)):
                g = f"{f}.{kind}[{j}]"
                if rp.region not in region_names:
                    fail(f"{g}.region", f"unknown region {rp.region!r}")
                if not 1 <= rp.cell <= e.cells:
                    fail(f"{g}.cell", f"cell {rp.cell} outside 1..{e.cells}")
                if rp.cell in used_cells:
                    fail(f"{g}.cell", f"cell {rp.cell} already has a ramp ({used_cells[rp.cell]}); one ramp per cell")
                used_cells.setdefault(rp.cell, f"{kind}[{j}]")
                if rp.region in seen_r:
                    fail(f"{g}.region", f"region {rp.region!r} has two {kind.replace('_', '-')[:-1]}s on {e.name}")
                seen_r.add(rp.region)
        on_cell = {rp.region: rp.cell for rp in e.on_ramps if 1 <= rp.cell <= e.cells}
        for j, rp in enumerate(e.off_ramps):
            if rp.region in on_cell and on_cell[rp.region] <= rp.cell <= e.cells:
                fail(
                    f"{f}.off_ramps[{j}].cell",
                    f"off-ramp to {rp.region} (cell {rp.cell}) must lie upstream of {rp.region}'s on-ramp "
                    f"(cell {on_cell[rp.region]})",
                )

    if sc.plant is not None and sc.plant.sumo is not None:
        out += sumo_problems(sc)

    horizon = sc.simulation.horizon_s
    for name, p in sc.profiles.items():
        f = f"profiles.{name}"
        if len(p.times_s) != len(p.values):
            fail(f"{f}.values", f"has {len(p.values)} entries but times_s has {len(p.times_s)}")
        _check_times(p.times_s, horizon, f"{f}.times_s", fail)

    seen_od = set()
    for i, d in enumerate(sc.demand):
        f = f"demand[{i}]"
        for key in ("origin", "destination"):
            nm = getattr(d, key)
            if nm not in names:
                fail(f"{f}.{key}", f"unknown region or expressway {nm!r}")
        if (d.origin, d.destination) in seen_od:
            fail(f"{f}", f"OD pair {d.origin} -> {d.destination} given twice")
        seen_od.add((d.origin, d.destination))
        inline = d.times_s is not None or d.rates_veh_s is not None
        shaped = d.profile is not None or d.rate_veh_s is not None
        if inline and shaped:
            fail(f, "give either times_s + rates_veh_s, or profile + rate_veh_s, not both")
        elif inline:
            if d.times_s is None or d.rates_veh_s is None:
                fail(f, "times_s and rates_veh_s go together")
            else:
                if len(d.times_s) != len(d.rates_veh_s):
                    fail(f"{f}.rates_veh_s", f"has {len(d.rates_veh_s)} entries but times_s has {len(d.times_s)}")
                _check_times(d.times_s, horizon, f"{f}.times_s", fail)
        elif shaped:
            if d.profile is None or d.rate_veh_s is None:
                fail(f, "profile and rate_veh_s go together")
            elif d.profile not in sc.profiles:
                fail(f"{f}.profile", f"unknown profile {d.profile!r}")
        else:
            fail(f, "missing demand: give times_s + rates_veh_s, or profile + rate_veh_s")
            continue
        peak = max(d.rates_veh_s) if inline and d.rates_veh_s else None
        if shaped and d.profile in sc.profiles and d.rate_veh_s is not None:
            peak = d.rate_veh_s * max(sc.profiles[d.profile].values)
        if peak is not None and peak * horizon > MAX_VEHICLES:
            fail(
                f,
                f"{peak:.3g} veh/s over {horizon:g} s is {peak * horizon:.3g} vehicles: more than {MAX_VEHICLES:.0e} "
                "is not a road network",
            )
    return out


def sumo_config(sc: Scenario) -> SumoConfig:
    """The scenario's ``[plant.sumo]`` table, or its defaults (Section III-C) where it has none."""
    if sc.plant is not None and sc.plant.sumo is not None:
        return sc.plant.sumo
    return SumoConfig()


def sumo_problems(sc: Scenario) -> list[tuple[str, str]]:
    """``[plant.sumo]`` against the rest: region overrides name regions, once each; room for the ramps."""
    out: list[tuple[str, str]] = []
    cfg = sumo_config(sc)
    region_names = {r.name for r in sc.regions}
    grid = {r.name: cfg.grid for r in sc.regions}
    seen: dict[str, int] = {}
    for i, rc in enumerate(cfg.regions):
        f = f"plant.sumo.regions[{i}]"
        if rc.name not in region_names:
            known = ", ".join(r.name for r in sc.regions)
            out.append((f"{f}.name", f"unknown region {rc.name!r} (regions: {known})"))
        elif rc.name in seen:
            out.append((f"{f}.name", f"region {rc.name!r} already given in plant.sumo.regions[{seen[rc.name]}]"))
        else:
            seen[rc.name] = i
            if rc.grid is not None:
                grid[rc.name] = rc.grid
    ramps = {r.name: 0 for r in sc.regions}
    for e in sc.expressways:
        for rp in [*e.on_ramps, *e.off_ramps]:
            if rp.region in ramps:
                ramps[rp.region] += 1
    for ri, r in enumerate(sc.regions):
        n = grid[r.name]
        if ramps[r.name] > n * (n - 1):
            where = f"plant.sumo.regions[{seen[r.name]}].grid" if r.name in seen else "plant.sumo.grid"
            out.append(
                (
                    where,
                    f"region {r.name!r} (regions[{ri}]) has {ramps[r.name]} ramps but a {n}x{n} grid has only "
                    f"{n * (n - 1)} east-west blocks to land them on; use a larger grid",
                )
            )
    return out


def _check_times(times: list[float], horizon: float, field: str, fail) -> None:
    """A piecewise-linear profile starts at 0, increases strictly and reaches the horizon.

    A single point is a constant rate.
    """
    import numpy as np

    t = np.asarray(times, float)
    if not t.size:  # (the schema refuses an empty list first; a list built in Python may still be one)
        fail(field, "is empty: give at least one time (a single point is a constant rate)")
        return
    if t[0] != 0:
        fail(field, f"must start at 0 (starts at {t[0]:g})")
        return
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        a, b = t[bad[0]], t[bad[0] + 1]
        fail(field, f"times must increase strictly ({a:g} then {b:g})")
        return
    if len(t) > 1 and t[-1] < horizon and not math.isclose(t[-1], horizon):
        fail(field, f"ends at {t[-1]:g} s, before horizon_s = {horizon:g} s (a single point is a constant rate)")


def route_problems(sc: Scenario, by_od: dict, source: str) -> list[tuple[str, str]]:
    """The checks that need the routes: every OD has one, every leg its trip length; fixed controls."""
    import warnings

    from mixflow.model.topology import RegionLeg

    out: list[tuple[str, str]] = []
    ridx = {r.name: i for i, r in enumerate(sc.regions)}
    for i, d in enumerate(sc.demand):
        if (d.origin, d.destination) not in by_od:
            out.append((f"demand[{i}]", f"no route from {d.origin} to {d.destination} under the routing rules"))
    missing: dict[str, str] = {}
    used = set()
    for routes in by_od.values():
        for rt in routes:
            for leg in rt.legs:
                if isinstance(leg, RegionLeg):
                    used.add((leg.region, leg.trip_length_key))
                    ri = ridx[leg.region]
                    if getattr(sc.regions[ri].trip_lengths_m, leg.trip_length_key) is None:
                        missing.setdefault(f"regions[{ri}].trip_lengths_m.{leg.trip_length_key}", rt.label)
    out += [(field, f"missing: route {label} needs it") for field, label in missing.items()]
    out += _initial_load_problems(sc, by_od)
    for ri, r in enumerate(sc.regions):
        for key, val in r.trip_lengths_m.model_dump().items():
            if val is not None and (r.name, key) not in used:
                warnings.warn(
                    ScenarioWarning(
                        f"{source}: regions[{ri}].trip_lengths_m.{key}: given but no route with demand uses it"
                    ),
                    stacklevel=4,
                )
    out += fixed_control_problems(sc, sc.fixed_control.model_dump(), by_od, prefix="fixed_control.")
    return out


def _initial_load_problems(sc: Scenario, by_od: dict) -> list[tuple[str, str]]:
    """An initial load where no route with demand goes could not be placed: the vehicles would be lost.

    ``mixflow.model.state.initial_state`` splits a region's n_i(0) over the route legs in it and a cell's
    initial density over the routes passing the cell; with none there, the scenario is refused."""
    from mixflow.model.topology import ExpresswayLeg, RegionLeg

    in_region: set[str] = set()
    cells: dict[str, set[int]] = {}
    for routes in by_od.values():
        for rt in routes:
            for leg in rt.legs:
                if isinstance(leg, RegionLeg):
                    in_region.add(leg.region)
                elif isinstance(leg, ExpresswayLeg):
                    cells.setdefault(leg.expressway, set()).update(range(leg.entry_cell, leg.exit_cell + 1))
    out = []
    for ri, r in enumerate(sc.regions):
        if r.initial_accumulation_veh > 0 and r.name not in in_region:
            out.append(
                (
                    f"regions[{ri}].initial_accumulation_veh",
                    f"{r.initial_accumulation_veh:g} veh in {r.name}, but no route with demand passes {r.name}: "
                    "they would have nowhere to go (set it to 0, or give demand that uses the region)",
                )
            )
    for ei, e in enumerate(sc.expressways):
        empty = sorted(set(range(1, e.cells + 1)) - cells.get(e.name, set()))
        if e.initial_density_veh_km > 0 and empty:
            which = f"cells {_spans(empty)}" if len(empty) > 1 else f"cell {empty[0]}"
            out.append(
                (
                    f"expressways[{ei}].initial_density_veh_km",
                    f"no route with demand passes {which} of {e.name}: the initial vehicles there would have nowhere "
                    "to go (set it to 0, or give demand that uses those cells)",
                )
            )
    return out


def _spans(values: list[int]) -> str:
    """[1, 2, 3, 7, 9, 10] -> "1-3, 7, 9-10"."""
    parts, start = [], values[0]
    for a, b in zip(values, [*values[1:], None], strict=True):
        if b != a + 1:
            parts.append(f"{start}-{a}" if a != start else f"{a}")
            start = b
    return ", ".join(parts)


def fixed_control_problems(sc: Scenario, fc: dict, by_od: dict, *, prefix: str = "") -> list[tuple[str, str]]:
    """Problems of a ``[fixed_control]``-shaped dict: labels that exist, shares in [0, 1] that sum to 1.

    ``by_od`` maps (origin, destination) to the OD's routes in guidance order. Used for the
    scenario's table and for ``--set`` values alike.
    """
    out: list[tuple[str, str]] = []
    boundaries = [f"{x}:{z}" for b in sc.boundaries for x, z in (b.regions, b.regions[::-1])]
    onramps = [f"{rp.region}:{e.name}" for e in sc.expressways for rp in e.on_ramps]
    for kind, known, what in (("perimeter", boundaries, "boundary direction"), ("metering", onramps, "on-ramp")):
        for label, val in fc.get(kind, {}).items():
            field = f"{prefix}{kind}.{label}"
            if label not in known:
                out.append((field, f"unknown {what} (known: {', '.join(known) or 'none'})"))
            elif not (isinstance(val, int | float) and 0.0 <= val <= 1.0):
                out.append((field, f"{val!r} is outside [0, 1]"))
    for label, shares in fc.get("guidance", {}).items():
        field = f"{prefix}guidance.{label}"
        od = tuple(label.split(":", 1)) if ":" in label else None
        routes = by_od.get(od) if od else None
        if routes is None:
            out.append((field, "unknown OD pair (give ORIGIN:DESTINATION with demand)"))
            continue
        if len(routes) < 2:
            out.append((field, "this OD pair has a single route"))
            continue
        if len(shares) != len(routes):
            order = ", ".join(rt.label for rt in routes)
            out.append((field, f"give {len(routes)} route shares, in the order {order} (got {len(shares)})"))
            continue
        if any(not (0.0 <= s <= 1.0) for s in shares):
            out.append((field, f"route shares must lie in [0, 1] (got {shares})"))
        elif abs(sum(shares) - 1.0) > 1e-6:
            out.append((field, f"route shares sum to {sum(shares):g}, not 1"))
    return out
