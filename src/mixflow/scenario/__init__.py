"""Scenario files: a TOML schema, validated on load.

A scenario describes the regions, their boundaries, the expressway directions and
their ramps, the time-varying demand of every OD pair, the behaviour parameters and
the simulation clock. Everything is checked when the file is read: a missing or
unknown key, a wrong type, NaN, a negative capacity, a ramp outside the expressway,
an off-ramp downstream of its region's on-ramp, a time step that breaks the CFL
condition, ... each raises :class:`ScenarioError`, whose text is one line naming the
file, the field and the problem.

Units are part of every key name (``_m_s``, ``_kmh``, ``_veh_h``, ``_veh_km`` ...);
internally everything is converted to SI (m, s, veh) by :mod:`mixflow.model.spec`.

The package: ``schema`` (the tables and keys, their bounds and units), ``load`` (reading a file or a dict,
every problem reported), ``checks`` (what the schema cannot express: names, ramps, routes, controls, SUMO).
"""

from mixflow.errors import ScenarioError, ScenarioWarning
from mixflow.scenario.checks import fixed_control_problems, sumo_config, sumo_problems
from mixflow.scenario.load import load_scenario, parse_scenario, scenario_to_dict, scenario_to_toml
from mixflow.scenario.schema import (
    MAX_MU_PER_S,
    RESERVED_NAMES,
    TRIP_LENGTH_KEYS,
    AlineaConfig,
    MPCConfig,
    PerimeterConfig,
    Scenario,
    SumoConfig,
)

__all__ = [
    "ScenarioError",
    "ScenarioWarning",
    "Scenario",
    "load_scenario",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_to_toml",
    "fixed_control_problems",
    "TRIP_LENGTH_KEYS",
    "RESERVED_NAMES",
    "MAX_MU_PER_S",
    "AlineaConfig",
    "MPCConfig",
    "PerimeterConfig",
    "SumoConfig",
    "sumo_config",
    "sumo_problems",
]
