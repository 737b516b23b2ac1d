"""The MPC's optimal-control problem, apart from any optimiser (python-control's OptimalControlProblem).

At a decision, the problem is: from the estimated state, over the prediction horizon N_p, choose
N_c moves of some of the control variables (the rest held at ``base``) to minimise the total time
spent of the prediction, eq. (35) (origin queues and ramps included; optionally plus each vehicle's
expected remaining time in its current leg). The box constraints (37)-(39) are the bounds [0, 1];
(36) holds inside the model by construction. The objective takes a whole population of candidates,
``objective(X) -> (P,)`` with ``X`` of shape ``(P, dims)`` (pyswarms' convention), scored in one
batched model call, so any optimiser -- PSO, CMA-ES, differential evolution -- can solve it.
The prediction runs the compact model (vehicles by remaining path, :mod:`mixflow.model.compact`:
the same TTS with fewer classes), except with the terminal cost, which needs the per-route state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from mixflow.model import equations as eq
from mixflow.model.compact import compact_state
from mixflow.model.records import NonFiniteError
from mixflow.model.simulate import rollout
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State

__all__ = ["MPCProblem", "cost_to_go"]


@dataclass(frozen=True, eq=False)
class MPCProblem:
    """min over X of the predicted TTS (35), for the variables ``variables`` of the control vector.

    model        the controller's prediction model (may differ from the plant)
    state        the state the prediction starts from (one row)
    demand       [N_p T_c / T_s, n_od] the forecast demand over the horizon
    mu_per_s     the logit's mu the prediction assumes
    compliance   [n_od] the compliance the prediction assumes per OD pair (0: guidance unseen)
    variables    indices into the decision vector that the problem decides
    base         [n_decision] the values of all other decision variables
    to_controls  decision vectors [..., n_decision] -> control vectors [..., n_controls]; None: the decision
                 vector is the control vector (per-OD guidance; regional guidance maps, control/guidance.py)
    moves        N_c: the control moves; the last holds to the end of the horizon
    """

    model: NetworkSpec
    state: State
    demand: np.ndarray
    mu_per_s: float
    compliance: np.ndarray
    variables: np.ndarray
    base: np.ndarray
    moves: int = 1
    terminal_cost: bool = False
    parallel: bool | None = None
    decision: int = 0  # the decision's index, for messages
    to_controls: object = None

    @property
    def dims(self) -> int:
        return self.moves * len(self.variables)

    @property
    def lower(self) -> np.ndarray:
        return np.zeros(self.dims)

    @property
    def upper(self) -> np.ndarray:
        return np.ones(self.dims)

    def controls(self, X: np.ndarray) -> np.ndarray:
        """[P, moves, n_controls]: the full control sequences of the candidates ``X`` (P, dims)."""
        X = np.atleast_2d(X)
        P, nv = X.shape[0], len(self.variables)
        dec = np.broadcast_to(self.base, (P, self.moves, len(self.base))).copy()
        dec[:, :, self.variables] = X.reshape(P, self.moves, nv)
        return dec if self.to_controls is None else self.to_controls(dec)

    def objective(self, X: np.ndarray) -> np.ndarray:
        """(P,) veh s: the predicted TTS of every candidate, in one batched model call.

        The start state, the forecast and the compliance are checked once (as :func:`mixflow.simulate` checks
        them), the candidates' controls at every call; the model then runs without simulate's other checks."""
        X = np.atleast_2d(X)
        demand, eps = self._checked
        P = X.shape[0]
        ctrl = np.ascontiguousarray(self.controls(X), dtype=np.float64)  # (its shape: rollout checks it)
        if not (ctrl.size == 0 or (ctrl.min() >= 0.0 and ctrl.max() <= 1.0)):  # (NaN fails both)
            raise ValueError(f"the MPC's candidate controls of shape {ctrl.shape} are not in [0, 1]")
        batch = self._batches.get(P)
        if batch is None:
            batch = self._batches[P] = (self.state if self.terminal_cost else self._compact_state).repeat(P)
        ro = rollout(self.model, batch, ctrl, demand, self.mu_per_s, eps, record=False, parallel=self.parallel)
        val = ro.tts_veh_s + cost_to_go(self.model, ro.state) if self.terminal_cost else ro.tts_veh_s
        if not np.all(np.isfinite(val)):
            t = self.decision * self.model.steps_per_control * float(self.model.arrays.ts)
            raise NonFiniteError(
                f"the MPC's prediction produced a non-finite TTS at decision {self.decision} (t = {t:g} s); "
                "a parameter of the scenario is probably out of range"
            )
        return val

    @cached_property
    def _checked(self) -> tuple[np.ndarray, np.ndarray]:
        """(demand, compliance) as the kernel takes them, checked as simulate checks them (once per problem)."""
        from mixflow.model import checks

        checks.state_arg(self.model, self.state)
        checks.mu_arg(self.mu_per_s, "the MPC's mu_per_s")
        demand = checks.demand_arg(self.model, self.demand, "the MPC's forecast demand")
        eps = checks.compliance_arg(self.model, self.compliance, "the MPC's compliance")
        return demand, np.array(np.broadcast_to(eps, (len(self.model.od_pairs),)), dtype=np.float64, order="C")

    @cached_property
    def _batches(self) -> dict:
        """The start state repeated for a swarm of P, per P (the model copies it; it is never changed)."""
        return {}

    @cached_property
    def _compact_state(self):
        """The start state in the compact model (mixflow.model.compact: the same TTS with fewer classes),
        which the prediction runs unless the terminal cost needs the per-route state at its end."""
        return compact_state(self.model, self.state)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        return self.objective(X)


def cost_to_go(spec: NetworkSpec, st: State) -> np.ndarray:
    """[P] veh*s: the expected time still to be spent, at current speeds, by the vehicles of ``st``
    in the leg they are on (an optional terminal cost for the finite prediction horizon).

    In a region leg the MFD outflow n^y v / ATL empties the leg at rate v / ATL, so a vehicle's
    expected remaining time there is ATL / v (eqs. 14-17, 21). On the expressway it is the sum of
    the cell times L_s / V from its cell to its exit (24), plus the ramp times (22)-(23). A queued
    vehicle is charged its first leg. Later legs are not counted.
    """
    A = spec.arrays
    P = st.n.shape[0]
    nr = st.region_accumulation(spec)
    v = eq.region_speeds(nr, A)
    cost = (st.n * A.leg_atl / v[:, A.leg_region]).sum(1)
    Ktot = st.K.sum(2)
    if len(A.g_exp):
        e = A.g_exp
        tt = eq.cell_travel_time(A.e_ls[e], Ktot, A.e_vf1[e], A.e_w1[e], A.e_kj1[e])
        ttc = np.concatenate([np.zeros((P, 1)), np.cumsum(tt, axis=1)], axis=1)
        y_of_slot = A.c_route[A.g_exp[A.s_cell], A.s_cls]
        b = A.y_exp_b[y_of_slot]
        ks = st.K[:, A.s_cell, A.s_cls] * A.e_ls[A.g_exp[A.s_cell]]
        cost += (ks * (ttc[:, b + 1] - ttc[:, A.s_cell])).sum(1)
        eo, ef = A.o_exp, A.f_exp
        kon = st.Kon.sum(2)
        koff = st.Koff.sum(2)
        tt_on = eq.cell_travel_time(A.e_lr[eo], kon, A.e_vf2[eo], A.e_w2[eo], A.e_kj2[eo])
        tt_off = eq.cell_travel_time(A.e_lr[ef], koff, A.e_vf2[ef], A.e_w2[ef], A.e_kj2[ef])
        for o in range(len(eo)):
            for j in range(A.o_ncls[o]):
                y = A.c_route[eo[o], A.o_cls_main[o, j]]
                rest = tt_on[:, o] + ttc[:, A.y_exp_b[y] + 1] - ttc[:, A.o_cell[o]]
                cost += st.Kon[:, o, j] * A.e_lr[eo[o]] * rest
        cost += (koff * A.e_lr[ef] * tt_off).sum(1)
        for y in np.flatnonzero(A.y_origin_exp >= 0):
            cost += st.queue[:, y] * (ttc[:, A.y_exp_b[y] + 1] - ttc[:, A.y_exp_a[y]])
    for y in np.flatnonzero(A.y_first_leg >= 0):
        lg = A.y_first_leg[y]
        cost += st.queue[:, y] * A.leg_atl[lg] / v[:, A.leg_region[lg]]
    return cost
