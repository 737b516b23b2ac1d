"""Editing a scenario dict (as read from TOML), the one place for it: a dotted key set or scaled
(:func:`apply_setting`, ``mixflow sweep --grid`` and ``--override``), and the two ways of scaling a scenario,
each with its name: :func:`scale_demand` (every OD rate: the ``demand.scale`` key) and
:func:`scale_demand_and_initial` (the rates and the initial load of regions and expressways, ``--demand-scale``
of ``run``, ``reproduce``, ``sweep`` and the SUMO calibration's runs)."""

from __future__ import annotations

import copy

__all__ = ["apply_setting", "scale_demand", "scale_demand_and_initial"]


def scale_demand(data: dict, factor: float) -> None:
    """Every OD rate of ``data`` times ``factor`` (in place)."""
    for d in data["demand"]:
        for k in ("rate_veh_s", "rates_veh_s"):
            if d.get(k) is not None:
                d[k] = [x * float(factor) for x in d[k]] if isinstance(d[k], list) else d[k] * float(factor)


def scale_demand_and_initial(data: dict, factor: float, horizon_s: float | None = None) -> dict:
    """A copy of ``data`` with every OD rate, initial region accumulation and initial expressway density
    times ``factor`` (and the horizon ``horizon_s``, where given)."""
    d = copy.deepcopy(data)
    scale_demand(d, factor)
    for r in d["regions"]:
        r["initial_accumulation_veh"] = r.get("initial_accumulation_veh", 0.0) * factor
    for e in d.get("expressways", []):
        if "initial_density_veh_km" in e:
            e["initial_density_veh_km"] = e["initial_density_veh_km"] * factor
    if horizon_s is not None:
        d["simulation"]["horizon_s"] = float(horizon_s)
    return d


def apply_setting(data: dict, key: str, value) -> None:
    """Set the dotted ``key`` of the scenario dict ``data`` to ``value`` (in place); KeyError with the reason.
    A key ending in ``*`` multiplies the value there by ``value`` instead (``regions.*.xi*``: every region's
    xi, each times ``value``)."""
    if key.endswith("*"):
        _scale_setting(data, key[:-1], value)
        return
    if key == "demand.scale":
        scale_demand(data, float(value))
        return
    if _for_each_entry(data, key, apply_setting, value):
        return
    parts = key.split(".")
    _table(data, parts, create=True)[parts[-1]] = value


def apply_settings(data: dict, settings) -> None:
    """:func:`apply_setting` for each (dotted key, value) of ``settings``, in order (in place): what
    ``--override`` does; KeyError ``"--override KEY: reason"`` for the first key the scenario has not."""
    for key, value in settings:
        try:
            apply_setting(data, key, value)
        except KeyError as exc:
            raise KeyError(f"--override {key}: {exc.args[0]}") from None


def reparse(data: dict, source: str, limits=None):
    """The scenario dict ``data``, edited from a scenario loaded from ``source``, validated again as
    "``source`` (with command-line values)", without its warnings (they were given when it was loaded)."""
    import warnings

    from mixflow.scenario.load import parse_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return parse_scenario(data, source=f"{source} (with command-line values)", limits=limits)


def with_settings(data: dict, settings, *, source: str) -> dict:
    """The scenario dict ``data`` (not changed) with ``settings`` applied (:func:`apply_settings`) and validated
    again (:func:`reparse`); ``data`` itself when there are none. ValueError (one line) for a key the scenario has
    not, or a value that makes it invalid."""
    if not settings:
        return data
    from mixflow.scenario.load import scenario_to_dict

    data = copy.deepcopy(data)
    try:
        apply_settings(data, settings)
    except KeyError as exc:
        raise ValueError(exc.args[0]) from None
    return scenario_to_dict(reparse(data, source))


def _table(data: dict, parts: list[str], *, create: bool) -> dict:
    """The table of ``data`` that holds the last of the dotted ``parts``, entries of a list of named tables
    (regions, expressways) found by their name; tables the scenario leaves out are made where ``create``."""
    node = data
    for i, part in enumerate(parts[:-1]):
        if isinstance(node, list):  # a list of named tables: regions, expressways
            named = [x for x in node if isinstance(x, dict) and x.get("name") == part]
            if not named:
                raise KeyError(f"{'.'.join(parts[:i])} has no entry named {part!r}")
            node = named[0]
        elif isinstance(node, dict):
            if not create and part not in node:
                raise KeyError(f"{'.'.join(parts[: i + 1])} is not in the scenario")
            node = node.setdefault(part, {})
        else:
            raise KeyError(f"{'.'.join(parts[: i + 1])} is a value, not a table")
    if not isinstance(node, dict):
        raise KeyError(f"{'.'.join(parts[:-1])} is not a table")
    return node


def _for_each_entry(data: dict, key: str, fn, value) -> bool:
    """A key through every entry of a list of named tables (``regions.*.xi``): ``fn(data, key, value)`` with
    each entry's name for the ``*``; False (nothing done) where ``key`` has no ``*``."""
    parts = key.split(".")
    if "*" not in parts[:-1]:
        return False
    i = parts.index("*")
    entries = data
    for part in parts[:i]:
        entries = entries.get(part) if isinstance(entries, dict) else None
    if not isinstance(entries, list):
        raise KeyError(f"{'.'.join(parts[:i])} is not a list of named tables")
    for x in entries:
        fn(data, ".".join([*parts[:i], x["name"], *parts[i + 1 :]]), value)
    return True


def _scale_setting(data: dict, key: str, factor) -> None:
    """``key`` times ``factor`` (in place); names and ``*`` resolve as in :func:`apply_setting`."""
    if isinstance(factor, bool) or not isinstance(factor, int | float):
        raise KeyError(f"a factor must be a number (got {factor!r})")
    if _for_each_entry(data, key, _scale_setting, factor):
        return
    parts = key.split(".")
    table = _table(data, parts, create=False)
    if table.get(parts[-1]) is None:
        raise KeyError(f"{key} has no value to scale")
    value = table[parts[-1]]
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise KeyError(f"{key} is not a number, cannot scale it")
    table[parts[-1]] = value * float(factor)
