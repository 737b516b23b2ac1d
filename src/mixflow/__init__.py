"""mixflow: mixed expressway / arterial network model with cooperative guidance and control.

The model of Di et al., "Cooperative Route Guidance and Flow Control for Mixed Road
Networks Comprising Expressway and Arterial Network": a multi-class cell transmission
model of every expressway direction coupled with a route-specific MFD model of every
arterial region, logit route choice and partial compliance with guidance.
"""

__version__ = "0.1.0"

from mixflow.control.policy import make_policy
from mixflow.loop import run_policy
from mixflow.model.controls import Controls, controls, no_control  # noqa: E402
from mixflow.model.simulate import Rollout, simulate
from mixflow.model.spec import NetworkSpec, compile_spec
from mixflow.model.state import State, initial_state
from mixflow.model.topology import Route, enumerate_routes
from mixflow.results import RunResult
from mixflow.scenario import Scenario, ScenarioError, load_scenario, parse_scenario

__all__ = [
    "__version__",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "NetworkSpec",
    "compile_spec",
    "State",
    "initial_state",
    "Route",
    "enumerate_routes",
    "Rollout",
    "simulate",
    "RunResult",
    "run_policy",
    "make_policy",
    "Controls",
    "controls",
    "no_control",
]
