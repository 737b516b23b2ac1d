"""What a controller can ask of the traffic it controls: the plant interface.

A *plant* is whatever the closed loop runs on -- mixflow's own model (:class:`ModelPlant`) or SUMO, in meso or
micro (:class:`mixflow.plants.sumo.SumoPlant`). The loop (:func:`mixflow.loop.run_policy`) talks to it through four
calls, as UXsim's run-in-slices loop and sym-metanet's ``F(x, u, d) -> x+`` do:

* ``reset(seed=)`` starts it again from its initial state and returns the first observation;
* ``observe()`` returns an :class:`Observation`: what a traffic centre could measure now;
* ``apply(controls, guided)`` sets the control vector ``[u ..., eta ..., g ...]``
  (``spec.control_labels``) and which OD pairs receive the guidance, held until the next call;
* ``advance(n_steps)`` runs ``n_steps`` steps of T_s and returns their per-step records
  (``[n_steps, n_cols]`` in the layout of :func:`mixflow.model.records.record_layout`).

Controllers see observations, never the plant's internals. An MPC keeps its own prediction model
and a state estimator that turns an observation into a model state (on the model plant the
observation carries the exact state, so the estimate is the identity).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State

__all__ = ["Observation", "Plant", "PlantBase", "PlantFailure"]


class PlantFailure(RuntimeError):
    """The plant ran, but not as a valid run: e.g. SUMO teleported more vehicles than the scenario allows
    (``[plant.sumo] max_teleports``). One line; the command line exits 1."""


@dataclass(frozen=True, eq=False)
class Observation:
    """What can be measured at one moment (SI units: veh, veh/m, veh/s, s).

    time_s               time since the start
    step                 steps of T_s elapsed
    region_accumulation  [n_regions] veh in each region
    leg_accumulation     [n_legs] veh in each region leg (by route), where the plant knows routes
    cell_density         [n_cells] veh/m on each mainline cell
    onramp_density       [n_onramps] veh/m on each on-ramp cell
    offramp_density      [n_offramps] veh/m on each off-ramp cell
    origin_queue         [n_origins] veh waiting to enter at each origin (spec.origin_nodes)
    flows                the last step's flows by record group (``region_M``, ``region_F``,
                         ``boundary_flow``, ``onramp_flow``, ``exp_out``), veh/s; where the plant has
                         loop detectors also ``counts``: veh counted since the reset at each boundary
                         (``boundary``), into and out of each on-ramp (``onramp_in``, ``onramp_out``)
                         and off each off-ramp (``offramp_out``)
    route_travel_time_s  [n_routes] current travel-time estimates, where measured
    state                the exact model state, where the plant is the model (else None)
    """

    time_s: float
    step: int
    region_accumulation: np.ndarray
    cell_density: np.ndarray
    onramp_density: np.ndarray
    offramp_density: np.ndarray
    origin_queue: np.ndarray
    flows: dict = field(default_factory=dict)
    leg_accumulation: np.ndarray | None = None
    route_travel_time_s: np.ndarray | None = None
    state: State | None = None


@runtime_checkable
class Plant(Protocol):
    """The traffic a closed loop controls (see the module docstring)."""

    name: str
    spec: NetworkSpec  # the network as the plant knows it: names, layout of controls and records

    @property
    def step(self) -> int:
        """Steps of T_s run since the last reset."""

    @property
    def conservation_error_veh(self) -> float:
        """The largest |generated - exited - inside - queued| seen so far (veh)."""

    def reset(self, *, seed: int | None = None) -> Observation: ...

    def observe(self) -> Observation: ...

    def apply(self, controls: np.ndarray, guided: np.ndarray) -> None: ...

    def advance(self, n_steps: int) -> np.ndarray: ...


class PlantBase:
    """What every plant keeps the same way: the steps run since the reset and the largest
    conservation error seen (``_step``, ``_max_error``, set by the plant's ``reset``/``advance``)."""

    spec: NetworkSpec
    _step: int = 0
    _max_error: float = 0.0

    @property
    def step(self) -> int:
        return self._step

    @property
    def conservation_error_veh(self) -> float:
        return self._max_error

    def _checked(self, controls, guided) -> tuple[np.ndarray, np.ndarray]:
        """``apply``'s arguments as arrays, or ValueError: controls [n_controls] in [0, 1],
        guided [n_od] (truth values)."""
        c = np.asarray(controls, float)
        if c.shape != (self.spec.n_controls,):
            raise ValueError(f"controls must have shape ({self.spec.n_controls},), not {c.shape}")
        if not np.all((c >= 0.0) & (c <= 1.0)):
            raise ValueError("controls must lie in [0, 1]")
        g = np.asarray(guided, bool)
        if g.shape != (len(self.spec.od_pairs),):
            raise ValueError(f"guided must have shape ({len(self.spec.od_pairs)},), not {g.shape}")
        return c.copy(), g
