"""The one worker entry point of every study: a run request in, its result out.

The case study, the SUMO study, sweeps and the calibration to a SUMO plant describe each run as a
:class:`RunRequest` (the plant's scenario, the controller's model, the policy, the plant and its seed) and run
it with :func:`execute`, in a worker process of :mod:`mixflow.executors` or in this one. What each study keeps of
the result (its summary, its records in :class:`mixflow.experiments.runs.RunStore`, a row) is the study's.
The scenarios arrive as dicts, validated where the study loaded them: their warnings were shown there, so
the worker compiles them quietly.
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass, field

__all__ = ["RunRequest", "Executed", "execute", "compile_quietly"]


@dataclass(frozen=True)
class RunRequest:
    plant: dict  # the plant's scenario (a dict, as read from TOML)
    policy: str
    controller: dict | None = None  # the controller's model (None: the plant's scenario)
    plant_kind: str = "model"  # "model" (mixflow's model) or "sumo"
    seed: int = 0  # SUMO's seed (plant_kind "sumo")
    mode: str = "meso"  # SUMO's mode
    estimator: str | None = None  # the MPC's state estimate on SUMO (mixflow.control.estimation); None: measured
    measure: bool = False  # SUMO: keep the measurements the calibration fits (SumoPlant.measurements)
    timeout_s: float = 3600.0  # SUMO: the longest a step may take


@dataclass(frozen=True)
class Executed:
    result: object  # mixflow.results.RunResult
    spec: object  # the plant's compiled network (mixflow.model.spec.NetworkSpec)
    measurements: dict | None = None  # SUMO's, where the request asked for them
    sumo: dict = field(default_factory=dict)  # SUMO's stats (SumoPlant.stats()["sumo"]); empty on the model


def compile_quietly(data: dict, source: str):
    """The compiled network of scenario ``data`` (a copy: ``data`` is not touched), its warnings not shown."""
    from mixflow.model.spec import compile_spec
    from mixflow.scenario import parse_scenario

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return compile_spec(parse_scenario(json.loads(json.dumps(data)), source=source))


def execute(req: RunRequest, on_step=None) -> Executed:
    """Run ``req`` in closed loop, one thread (runs in parallel use the cores); ``on_step(k, n)`` after each step."""
    from mixflow.control.factory import make_policy
    from mixflow.loop import run_policy

    spec = compile_quietly(req.plant, "the plant's scenario")
    model = None if req.controller is None else compile_quietly(req.controller, "the controller's scenario")
    est = None
    if req.plant_kind == "sumo" and req.policy in ("cgc", "ncgc"):
        from mixflow.control.estimation import make_estimator

        est = make_estimator(req.estimator or "measured")
    policy = make_policy(spec, req.policy, model=model, estimator=est)
    if hasattr(policy, "parallel"):
        policy.parallel = False
    if req.plant_kind != "sumo":
        return Executed(run_policy(spec, policy, progress=False, on_step=on_step), spec)
    from mixflow.plants.sumo import SumoPlant

    with SumoPlant(spec, mode=req.mode, seed=req.seed, measure=req.measure, timeout_s=req.timeout_s) as plant:
        res = run_policy(spec, policy, plant=plant, progress=False, on_step=on_step)
        measured = plant.measurements() if req.measure else None
        stats = plant.stats()["sumo"]
    return Executed(res, spec, measured, stats)
