"""mixflow: mixed expressway / arterial network model with cooperative guidance and control.

The model of Di et al., "Cooperative Route Guidance and Flow Control for Mixed Road
Networks Comprising Expressway and Arterial Network": a multi-class cell transmission
model of every expressway direction coupled with a route-specific MFD model of every
arterial region, logit route choice and partial compliance with guidance.

The package, by layer:

* ``mixflow.scenario`` -- the scenario schema (TOML), validated on load; ``mixflow.scenarios``
  the scenarios that come with it;
* ``mixflow.model`` -- the network compiled into index arrays (``compile_spec``), the state, the
  step (compiled ``kernel`` and numpy ``reference``), batched ``simulate``, controls by name;
* ``mixflow.plants`` -- what a closed loop controls: ``ModelPlant`` (the model itself);
* ``mixflow.control`` -- policies: NGNC, fixed, the MPC (``MPCProblem`` solved by PSO, CMA-ES or
  differential evolution) and feedback baselines;
* ``mixflow.loop.run_policy`` -- the closed loop; ``mixflow.results.RunResult`` what it returns;
* ``mixflow.experiments`` -- the paper's case study; ``mixflow.calibration`` -- SUMO calibration;
  ``mixflow.env`` -- a gymnasium environment; ``mixflow.cli`` -- the command line.
"""

from mixflow import scenarios  # the scenarios that come with mixflow
from mixflow._version import __version__
from mixflow.control.factory import make_policy  # noqa: E402
from mixflow.control.policy import POLICIES, Policy
from mixflow.loop import run_policy  # noqa: E402
from mixflow.model.controls import Controls, controls, no_control  # noqa: E402
from mixflow.model.simulate import Rollout, simulate  # noqa: E402
from mixflow.model.spec import NetworkSpec, compile_spec  # noqa: E402
from mixflow.model.state import State, initial_state  # noqa: E402
from mixflow.model.topology import Route, enumerate_routes  # noqa: E402
from mixflow.plants.base import Observation, Plant  # noqa: E402
from mixflow.plants.model import ModelPlant  # noqa: E402
from mixflow.results import RunResult  # noqa: E402
from mixflow.scenario import Scenario, ScenarioError, load_scenario, parse_scenario  # noqa: E402

__all__ = [
    "__version__",
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "parse_scenario",
    "scenarios",
    "NetworkSpec",
    "compile_spec",
    "State",
    "initial_state",
    "Route",
    "enumerate_routes",
    "Rollout",
    "simulate",
    "Controls",
    "controls",
    "no_control",
    "Plant",
    "Observation",
    "ModelPlant",
    "Policy",
    "POLICIES",
    "make_policy",
    "run_policy",
    "RunResult",
]
