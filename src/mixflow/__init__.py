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

from mixflow._version import __version__

# What ``mixflow.NAME`` is, imported on first use (PEP 562): ``import mixflow`` itself costs nothing, so that
# the command line starts at once (and is quiet on Ctrl-C from its first instruction: mixflow.cli).
_LAZY = {
    "scenarios": "mixflow.scenarios",  # the scenarios that come with mixflow
    "make_policy": "mixflow.control.factory",
    "POLICIES": "mixflow.control.policy",
    "Policy": "mixflow.control.policy",
    "run_policy": "mixflow.loop",
    "Controls": "mixflow.model.controls",
    "controls": "mixflow.model.controls",
    "no_control": "mixflow.model.controls",
    "Rollout": "mixflow.model.simulate",
    "simulate": "mixflow.model.simulate",
    "NetworkSpec": "mixflow.model.spec",
    "compile_spec": "mixflow.model.spec",
    "State": "mixflow.model.state",
    "initial_state": "mixflow.model.state",
    "Route": "mixflow.model.topology",
    "kept_routes": "mixflow.model.topology",
    "Observation": "mixflow.plants.base",
    "Plant": "mixflow.plants.base",
    "ModelPlant": "mixflow.plants.model",
    "RunResult": "mixflow.results",
    "Scenario": "mixflow.scenario",
    "ScenarioError": "mixflow.scenario",
    "load_scenario": "mixflow.scenario",
    "parse_scenario": "mixflow.scenario",
}


def __getattr__(name: str):
    import importlib

    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'mixflow' has no attribute {name!r}")
    mod = importlib.import_module(module)
    value = mod if name == "scenarios" else getattr(mod, name)
    globals()[name] = value  # once
    return value


def __dir__():
    return sorted({*globals(), *_LAZY})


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
    "kept_routes",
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
