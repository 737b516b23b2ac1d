"""The model as a plant: mixflow's CTM + MFD model, advanced in slices between control decisions."""

from __future__ import annotations

import numpy as np

from mixflow.model.compiled import Kernel
from mixflow.model.records import NonFiniteError, check_finite, record_layout
from mixflow.model.simulate import simulate
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State, initial_state
from mixflow.plants.base import Observation, PlantBase

__all__ = ["ModelPlant"]


class ModelPlant(PlantBase):
    """mixflow's model as the plant: one copy (batch 1) of the state, advanced with the controls applied.

    ``mu_per_s`` and ``compliance`` are the plant's drivers (default: the scenario's); a controller may
    assume others. ``state`` replaces the scenario's initial state. Every slice is checked for NaN or
    inf (:class:`~mixflow.model.records.NonFiniteError`) and for conservation.
    """

    name = "model"
    kernels = (Kernel(parallel=False, lanes=1),)  # one particle (mixflow.model.compiled.needed)

    def __init__(
        self,
        spec: NetworkSpec,
        *,
        state: State | None = None,
        mu_per_s: float | None = None,
        compliance: float | None = None,
    ):
        self.spec = spec
        self._initial = state
        self.mu_per_s = spec.mu_per_s if mu_per_s is None else float(mu_per_s)
        self.compliance = spec.compliance if compliance is None else float(compliance)
        self.reset()

    # ------------------------------------------------------------------ plant interface
    @property
    def state(self) -> State:
        """The current state (a copy: the plant's own is not handed out)."""
        return self._state.copy()

    def reset(self, *, seed: int | None = None) -> Observation:  # noqa: ARG002 - the model is deterministic
        self._state = (initial_state(self.spec) if self._initial is None else self._initial).row(0)
        self._step = 0
        self._max_error = 0.0
        self._controls = np.ones(self.spec.n_controls)
        self._eps_od = np.zeros(len(self.spec.od_pairs))
        self._last = None
        return self.observe()

    def apply(self, controls: np.ndarray, guided: np.ndarray) -> None:
        self._controls, g = self._checked(controls, guided)
        self._eps_od = np.where(g, self.compliance, 0.0)

    def advance(self, n_steps: int) -> np.ndarray:
        n = min(int(n_steps), self.spec.n_steps - self._step)
        if n <= 0:
            return np.zeros((0, len(record_layout(self.spec)[1])))
        ro = simulate(
            self.spec,
            self._state,
            controls=self._controls[None, None],
            start_step=self._step,
            n_steps=n,
            mu_per_s=self.mu_per_s,
            compliance=self._eps_od,
            record=True,
            parallel=False,
        )
        recs = ro.records[0]
        check_finite(self.spec, recs, start_step=self._step)
        for name, a in zip(("n", "K", "Kon", "Koff", "queue", "cum"), ro.state.arrays(), strict=True):
            if not np.all(np.isfinite(a)):
                raise NonFiniteError(
                    f"the model produced a non-finite state ({name}) at t = "
                    f"{(self._step + n) * float(self.spec.arrays.ts):g} s; a parameter of the scenario is probably "
                    "out of range"
                )
        self._state = ro.state
        self._step += n
        self._max_error = max(self._max_error, float(ro.max_error[0]))
        self._last = recs[-1]
        return recs

    def observe(self) -> Observation:
        spec, st = self.spec, self._state
        A = spec.arrays
        flows = {}
        if self._last is not None:
            groups, _, _ = record_layout(spec)
            flows = {
                g: self._last[groups[g]].copy()
                for g in ("region_M", "region_F", "boundary_flow", "onramp_flow", "exp_out")
            }
        queue_by_origin = np.zeros(len(spec.origin_nodes))
        np.add.at(queue_by_origin, np.asarray(A.y_origin_node, np.int64), st.queue[0])
        return Observation(
            time_s=self._step * float(A.ts),
            step=self._step,
            region_accumulation=st.region_accumulation(spec)[0],
            cell_density=st.K[0].sum(1),
            onramp_density=st.Kon[0].sum(1),
            offramp_density=st.Koff[0].sum(1),
            origin_queue=queue_by_origin,
            flows=flows,
            leg_accumulation=st.n[0].copy(),
            state=st.copy(),
        )
