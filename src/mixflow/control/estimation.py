"""State estimators: a plant's observation turned into a state of the controller's model.

The MPC predicts from a model state (:class:`mixflow.model.state.State`: vehicles by route in every
region leg, mainline cell, ramp and origin queue). A plant other than the model does not hand one over;
an estimator builds it from what the plant measures (:class:`mixflow.plants.base.Observation`).

* :class:`ModelStateEstimator` (``"exact"``): the model plant's exact state (the identity).
* :class:`MeasuredStateEstimator` (``"measured"``): every total the observation carries -- each region's
  vehicles by route leg where the plant knows routes (a microsimulation does; a traffic centre would
  need every vehicle's route, e.g. from navigation data), mainline densities per cell, ramp occupancy,
  origin queues -- split over routes where a total covers several, in proportion to each route's
  current share of new traffic (:func:`mixflow.model.state.route_weights`).
* :class:`DetectorStateEstimator` (``"detector"``): only what loop detectors give -- mainline densities
  per cell, ramp occupancy (counts in minus counts out), and the counts at the boundaries and ramps. A
  region's accumulation is then not measured: it is carried from one decision to the next by the count
  balance over its boundary links and ramps, with the trips that start and end inside it taken from the
  controller's model (the demand it expects, and the completion rate of eq. (13) at the estimate),
  and its split over legs from the route weights. Origin queues are not seen (taken as 0).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Protocol

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.spec import LEG_END_COMPLETE, NetworkSpec
from mixflow.model.state import State, state_from_totals
from mixflow.plants.base import Observation

__all__ = [
    "ESTIMATORS",
    "StateEstimator",
    "ModelStateEstimator",
    "MeasuredStateEstimator",
    "DetectorStateEstimator",
    "make_estimator",
    "noisy_observation",
]


class StateEstimator(Protocol):
    """Turns a plant's observation into a state of the controller's model (one row). An estimator that
    remembers what it saw may also have ``reset()``, which the MPC calls when a run starts."""

    def estimate(self, model: NetworkSpec, obs: Observation) -> State: ...


class ModelStateEstimator:
    """The identity on the model plant: its observation carries the exact model state."""

    name = "exact"

    def reset(self) -> None:
        pass

    def estimate(self, model: NetworkSpec, obs: Observation) -> State:
        if obs.state is None:
            raise ValueError("this plant's observations carry no model state: give the MPC a state estimator")
        return obs.state.row(0)


def _check_shapes(model: NetworkSpec, obs: Observation) -> None:
    A = model.arrays
    want = {
        "region_accumulation": len(A.r_vf),
        "cell_density": len(A.g_exp),
        "onramp_density": len(A.o_exp),
        "offramp_density": len(A.f_exp),
        "origin_queue": len(model.origin_nodes),
    }
    for name, n in want.items():
        got = np.shape(getattr(obs, name))
        if got != (n,):
            raise ValueError(f"observation {name} has shape {got}, the controller's model needs ({n},)")


class MeasuredStateEstimator:
    """The model state from every total the plant measures (see the module docstring)."""

    name = "measured"

    def reset(self) -> None:
        pass

    def estimate(self, model: NetworkSpec, obs: Observation) -> State:
        _check_shapes(model, obs)
        legs = obs.leg_accumulation
        if legs is not None and np.shape(legs) != (len(model.arrays.leg_region),):
            raise ValueError("observation leg_accumulation does not match the controller's model's region legs")
        return state_from_totals(
            model,
            np.asarray(obs.region_accumulation, float),
            np.asarray(obs.cell_density, float),
            np.asarray(obs.onramp_density, float),
            np.asarray(obs.offramp_density, float),
            queue=np.asarray(obs.origin_queue, float),
            legs=None if legs is None else np.asarray(legs, float),
            step=obs.step,
        )


class DetectorStateEstimator:
    """The model state from loop detectors only (see the module docstring).

    Needs the plant's cumulative counts (``obs.flows["counts"]``: veh crossed since the start at each
    boundary, into each on-ramp's metered stretch and onto the mainline from it, off each off-ramp into its
    region); the first estimate starts from the scenario's initial accumulations.
    """

    name = "detector"

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._n: np.ndarray | None = None
        self._counts: dict | None = None
        self._t = 0.0
        self._err: list[float] = []

    def stats(self) -> dict:
        """How far the estimated region accumulations were from the plant's own counts (which the
        estimate does not use): mean and largest relative error over the decisions."""
        e = np.array(self._err) if self._err else np.zeros(1)
        return {
            "region_accumulation_mean_rel_error": float(e.mean()),
            "region_accumulation_max_rel_error": float(e.max()),
        }

    def estimate(self, model: NetworkSpec, obs: Observation) -> State:
        _check_shapes(model, obs)
        A = model.arrays
        counts = obs.flows.get("counts") if obs.flows else None
        if counts is None:
            raise ValueError("the detector estimate needs the plant's cumulative counts (obs.flows['counts'])")
        if self._n is None or obs.time_s <= self._t:
            self._n = np.asarray(model.initial["region_veh"], float).copy()
            self._counts = {k: np.asarray(v, float).copy() for k, v in counts.items()}
            self._t = 0.0
        dt = obs.time_s - self._t
        d = {k: np.asarray(counts[k], float) - self._counts[k] for k in counts}
        nR = len(A.r_vf)
        net = np.zeros(nR)
        np.add.at(net, np.asarray(A.b_to, np.int64), d["boundary"])
        np.subtract.at(net, np.asarray(A.b_from, np.int64), d["boundary"])
        np.subtract.at(net, np.asarray(A.o_region, np.int64), d["onramp_in"])
        np.add.at(net, np.asarray(A.f_region, np.int64), d["offramp_out"])
        if dt > 0:
            # trips starting inside each region (the demand the controller expects) and ending there
            # (eq. (13) at the estimate, times the share of the region's vehicles ending there)
            ts = float(A.ts)
            k0 = min(int(self._t // ts), model.demand.shape[0] - 1)
            k1 = min(max(int(obs.time_s // ts), k0 + 1), model.demand.shape[0])
            rate = model.demand[k0:k1].mean(0)
            starts = np.zeros(nR)
            for di, routes in enumerate(model.od_route_index):
                lg = A.y_first_leg[routes[0]]
                if lg >= 0:
                    starts[A.leg_region[lg]] += rate[di]
            ends = _internal_completions(model, _with_regions(model, self._n, obs))
            net += dt * (starts - ends)
        self._n = np.maximum(self._n + net, 0.0)
        self._counts = {k: np.asarray(v, float).copy() for k, v in counts.items()}
        self._t = obs.time_s
        true = np.asarray(obs.region_accumulation, float)
        if true.sum() > 0:
            self._err.append(float(np.abs(self._n - true).sum() / true.sum()))
        return _with_regions(model, self._n, obs)


def _with_regions(model: NetworkSpec, n: np.ndarray, obs: Observation) -> State:
    """The model state with region accumulations ``n`` and the observed cells and ramps (no origin queues)."""
    return state_from_totals(
        model,
        n,
        np.asarray(obs.cell_density, float),
        np.asarray(obs.onramp_density, float),
        np.asarray(obs.offramp_density, float),
        step=obs.step,
    )


def _internal_completions(model: NetworkSpec, st: State) -> np.ndarray:
    """[n_regions] veh/s of trips ending inside each region: eq. (13)'s production over each completing
    leg's trip length (eq. (18)), summed per region."""
    A = model.arrays
    n = st.n[0]
    nr = st.region_accumulation(model)[0]
    out = np.zeros(len(nr))
    v = eq.region_speeds(nr, A)
    for lg in range(len(n)):
        if A.leg_end[lg] != LEG_END_COMPLETE or n[lg] <= 0:
            continue
        r = A.leg_region[lg]
        out[r] += eq.leg_outflow_demand(n[lg], v[r], A.leg_atl[lg])
    return out


def noisy_observation(model: NetworkSpec, obs: Observation, cv: float, rng: np.random.Generator) -> Observation:
    """``obs`` as imperfect sensors would report it: every measured total -- each region's accumulation,
    each mainline cell's and ramp cell's density, each origin queue -- times its own factor
    max(0, 1 + cv N(0, 1)), drawn from ``rng`` (``[control.mpc.measurement] noise_cv``). What a total
    covers is scaled with it, the composition kept: a region's legs, a cell's classes, an origin's
    routes (so an exact state, where the observation has one, stays consistent with its totals).
    The flows and counts are left as they are; ``cv = 0`` returns ``obs`` itself."""
    if cv <= 0:
        return obs
    A = model.arrays

    def factors(n: int) -> np.ndarray:
        return np.maximum(1.0 + cv * rng.standard_normal(n), 0.0)

    f_reg = factors(len(A.r_vf))
    f_cell = factors(len(A.g_exp))
    f_on = factors(len(A.o_exp))
    f_off = factors(len(A.f_exp))
    f_orig = factors(len(model.origin_nodes))
    leg_f = f_reg[np.asarray(A.leg_region, np.int64)]
    state = obs.state
    if state is not None:
        state = type(state)(
            state.n * leg_f,
            state.K * f_cell[None, :, None],
            state.Kon * f_on[None, :, None],
            state.Koff * f_off[None, :, None],
            state.queue * f_orig[np.asarray(A.y_origin_node, np.int64)],
            state.cum.copy(),
        )
    legs = obs.leg_accumulation
    return replace(
        obs,
        region_accumulation=np.asarray(obs.region_accumulation, float) * f_reg,
        leg_accumulation=None if legs is None else np.asarray(legs, float) * leg_f,
        cell_density=np.asarray(obs.cell_density, float) * f_cell,
        onramp_density=np.asarray(obs.onramp_density, float) * f_on,
        offramp_density=np.asarray(obs.offramp_density, float) * f_off,
        origin_queue=np.asarray(obs.origin_queue, float) * f_orig,
        state=state,
    )


ESTIMATORS = ("measured", "detector")


def make_estimator(name: str):
    """The estimator ``name`` names (``"measured"`` or ``"detector"``)."""
    if name == "measured":
        return MeasuredStateEstimator()
    if name == "detector":
        return DetectorStateEstimator()
    raise ValueError(f"estimator must be one of {ESTIMATORS}, not {name!r}")
