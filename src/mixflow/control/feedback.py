"""Classic feedback baselines: ALINEA ramp metering and PI perimeter control.

They show what the MPC buys. Both act every control step T_c on measurements of the
current state, and can run alone or together (``alinea+perimeter``).

* **ALINEA** (Papageorgiou, Hadj-Salem & Blosseville 1991), in density terms: each
  on-ramp keeps a metered flow r(k) = r(k-1) + K_R (K* - K_merge(k)), clipped to
  [0, C_2], and applies eta = r / (the flow the ramp would send unmetered), clipped to
  [0, 1]. K* is the merge bottleneck's K_cb, or the mainline critical density. With a queue override
  (``queue_override`` q, as practice adds to ALINEA so that a ramp's queue does not spill back into the
  streets: Smaragdis & Papageorgiou 2003) a ramp denser than q K_j is opened, eta = 1, and r set to C_2.
* **Perimeter PI** (as Keyvan-Ekbatani et al. 2012): every boundary direction i -> j
  protects the receiving region: u(k) = u(k-1) - K_P (n_j(k) - n_j(k-1)) - K_I (n_j(k) - n*_j),
  clipped to [u_min, 1]; n* is n_cr or the production peak n_cr (xi gamma)^(-1/gamma).
"""

from __future__ import annotations

import numpy as np

from mixflow.control.policy import BasePolicy
from mixflow.model import equations as eq
from mixflow.model.spec import NetworkSpec
from mixflow.plants.base import Observation
from mixflow.scenario import AlineaConfig, PerimeterConfig

__all__ = ["FeedbackPolicy"]


class FeedbackPolicy(BasePolicy):
    """ALINEA (``alinea`` settings given), PI perimeter control (``perimeter`` given), or both."""

    open_loop = False

    def __init__(
        self,
        spec: NetworkSpec,
        *,
        alinea: AlineaConfig | None = None,
        perimeter: PerimeterConfig | None = None,
        model: NetworkSpec | None = None,
    ):
        """``model``: the network as the controller knows it, whose K* and n* it aims at (default ``spec``;
        a plant other than the model, such as SUMO, has its own critical densities and accumulations)."""
        if alinea is None and perimeter is None:
            raise ValueError("choose ALINEA, perimeter control or both")
        self.acfg, self.pcfg = alinea, perimeter
        self.model = model
        self.use_alinea = alinea is not None
        self.use_perimeter = perimeter is not None
        self.name = "+".join(n for n, on in (("alinea", self.use_alinea), ("perimeter", self.use_perimeter)) if on)
        self.reset(spec, mu_per_s=spec.mu_per_s, compliance=spec.compliance)

    def reset(self, spec, *, mu_per_s, compliance):
        A = spec.arrays
        self.r = A.e_c2[A.o_exp].copy()  # start unmetered
        self.u = np.ones(len(A.b_from))
        self.n_prev = None

    def targets(self, spec: NetworkSpec) -> tuple[np.ndarray, np.ndarray]:
        A = spec.arrays
        e = A.o_exp
        if self.acfg is not None and self.acfg.target_density_veh_km is not None:
            kstar = np.full(len(e), self.acfg.target_density_veh_km / 1000.0)
        else:
            kstar = np.where(A.e_bn[e] == 1, A.e_kcb[e], A.e_c1[e] / A.e_vf1[e])
        if self.pcfg is not None and self.pcfg.setpoint == "critical":
            nstar = A.r_ncr.copy()
        else:
            nstar = eq.peak_accumulation(A)  # the largest accumulation at the production peak
        return kstar, nstar

    def decide(self, spec: NetworkSpec, obs: Observation, k_ctrl: int) -> np.ndarray:
        A = spec.arrays
        ctrl = np.ones(spec.n_controls)
        sl = spec.control_slices()
        kstar, nstar = self.targets(self.model if self.model is not None else spec)
        if self.use_alinea and len(A.o_exp):
            kmerge = obs.cell_density[A.o_cell]  # a detector on each merge cell
            self.r = np.clip(self.r + self.acfg.gain_m_s * (kstar - kmerge), 0.0, A.e_c2[A.o_exp])
            e = A.o_exp
            send = np.minimum(
                eq.ctm_sending(obs.onramp_density, A.e_vf2[e], A.e_c2[e]),
                eq.ctm_receiving(kmerge, A.e_w1[e], A.e_kj1[e], A.e_c1[e]),
            )
            eta = np.where(send > 1e-9, self.r / np.maximum(send, 1e-9), 1.0)
            if self.acfg.queue_override is not None:  # the ramp's queue near its end: let it go
                full = obs.onramp_density >= self.acfg.queue_override * A.e_kj2[e]
                eta = np.where(full, 1.0, eta)
                self.r = np.where(full, A.e_c2[e], self.r)
            ctrl[sl["metering"]] = np.clip(eta, 0.0, 1.0)
        if self.use_perimeter and len(A.b_from):
            nr = obs.region_accumulation
            if self.n_prev is None:
                self.n_prev = nr.copy()
            j = A.b_to
            self.u = np.clip(
                self.u
                - self.pcfg.gain_p_per_veh * (nr[j] - self.n_prev[j])
                - self.pcfg.gain_i_per_veh * (nr[j] - nstar[j]),
                self.pcfg.u_min,
                1.0,
            )
            self.n_prev = nr.copy()
            ctrl[sl["perimeter"]] = self.u
        return ctrl
