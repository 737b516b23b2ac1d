"""Model predictive control of guidance, perimeter rates and ramp metering (Section V).

At every control step k_c the controller starts from the current state, optimises the
controls over the prediction horizon N_p (N_c control moves, the last held to the end of
the horizon) with the particle swarm of :mod:`mixflow.control.pso`, applies the first
move and rolls on (Fig. 8). The objective is the TTS (35) of the prediction, origin
queues included; the constraint n <= n_max (36) holds inside the model by construction
(demand that does not fit waits in origin queues, which the TTS counts), and the box
constraints (37)-(39) are the optimiser's bounds.

* ``cgc``  -- all variables optimised jointly; the prediction knows the compliance.
* ``ncgc`` -- hierarchical, (40)-(41): the guidance is optimised with u = eta = 1 (J_G);
  the perimeter and metering rates are optimised assuming the logit-only assignment
  (J_C, guidance ignored); neither sees the other's decision; both are applied.
"""

from __future__ import annotations

import time

import numpy as np

from mixflow.control.pso import PSO, PSOOptions
from mixflow.model import equations as eq
from mixflow.model.records import NonFiniteError
from mixflow.model.reference import route_times
from mixflow.model.simulate import simulate
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State
from mixflow.scenario import MPCConfig

__all__ = ["MPCPolicy", "cost_to_go"]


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
    v = eq.mfd_speed(nr, A.r_vf, A.r_ncr, A.r_xi, A.r_gamma)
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


class MPCPolicy:
    open_loop = False

    def __init__(
        self,
        spec: NetworkSpec,
        mode: str,
        config: MPCConfig | None = None,
        *,
        optimiser=None,
        parallel: bool | None = None,
    ):
        if mode not in ("cgc", "ncgc"):
            raise ValueError(f"mode must be 'cgc' or 'ncgc', not {mode!r}")
        self.name = mode
        self.mode = mode
        self.config = config or spec.scenario.control.mpc
        c = self.config
        self.optimiser = optimiser or PSO(
            PSOOptions(
                particles=c.particles,
                iterations=c.iterations,
                patience=c.patience,
                tolerance=c.tolerance,
                inertia_start=c.inertia_start,
                inertia_end=c.inertia_end,
                cognitive=c.cognitive,
                social=c.social,
            )
        )
        self.parallel = parallel
        sl = spec.control_slices()
        self.idx_control = np.r_[sl["perimeter"].start : sl["metering"].stop].astype(int)
        self.idx_guidance = (
            np.r_[sl["guidance"]].astype(int) if sl["guidance"].stop > sl["guidance"].start else np.zeros(0, int)
        )
        self.reset(spec, mu_per_s=spec.mu_per_s, compliance=spec.compliance)

    # ------------------------------------------------------------------ policy interface
    def reset(self, spec: NetworkSpec, *, mu_per_s: float, compliance: float) -> None:
        self.mu = float(mu_per_s)
        self.eps = float(compliance)
        root = np.random.default_rng(self.config.seed)
        self.rng_guidance, self.rng_control, self.rng_forecast = root.spawn(3)
        self.prev: dict[str, np.ndarray] = {}
        self.solve_s: list[float] = []
        self.nfev = 0
        self.iterations: list[int] = []
        if not hasattr(self, "warmup_s"):
            self.warmup_s = None  # compiled on the first decision, before its clock starts

    def _warm_up(self, spec: NetworkSpec) -> float:
        """Compile the model (or load it from numba's cache) before any decision is timed."""
        from mixflow.model.state import initial_state

        t0 = time.perf_counter()
        st = initial_state(spec, P=self.config.particles)
        simulate(spec, st, controls=np.ones(spec.n_controls), n_steps=1, record=False, parallel=self.parallel)
        return time.perf_counter() - t0

    def guided(self, spec: NetworkSpec) -> np.ndarray:
        return np.ones(len(spec.od_pairs), bool)

    def stats(self) -> dict:
        s = np.array(self.solve_s) if self.solve_s else np.zeros(1)
        c = self.config
        return {
            "mpc": {
                "decisions": len(self.solve_s),
                "mean_solve_s": float(s.mean()),
                "max_solve_s": float(s.max()),
                "model_evaluations": int(self.nfev),
                "model_steps": int(self.nfev * c.prediction_steps * self._spc),
                "mean_iterations": float(np.mean(self.iterations)) if self.iterations else 0.0,
                "warmup_s": float(self.warmup_s or 0.0),
                "prediction_steps": c.prediction_steps,
                "control_steps": c.control_steps,
                "particles": c.particles,
                "max_iterations": c.iterations,
                "seed": c.seed,
                "forecast": c.forecast.model_dump(),
            }
        }

    def decide(self, spec: NetworkSpec, state: State, k_ctrl: int) -> np.ndarray:
        if self.warmup_s is None:
            self.warmup_s = self._warm_up(spec)
        if not all(np.all(np.isfinite(a)) for a in state.arrays()):
            raise NonFiniteError(
                f"the state the MPC starts from at decision {k_ctrl} is not finite; a parameter of the scenario "
                "is probably out of range"
            )
        t0 = time.perf_counter()
        self._spc = spec.steps_per_control
        dem = self._forecast(spec, k_ctrl)
        n_od = len(spec.od_pairs)
        ctrl = np.ones(spec.n_controls)
        self._prepare(spec, state)
        if self.mode == "cgc":
            eps_od = np.full(n_od, self.eps)
            idx = np.r_[self.idx_control, self.idx_guidance] if self.eps > 0 else self.idx_control
            extra = []
            if self.config.search in ("blocks", "alternate") and self.eps > 0 and len(self.idx_guidance):
                # cooperative block search: guidance knowing the current flow control, then flow
                # control knowing that guidance; the joint search starts from their result
                prev = self.prev.get("joint")
                base = np.ones(spec.n_controls)
                if prev is not None:
                    base[idx] = np.concatenate([prev[1:], prev[-1:]])[0]
                xg = self._solve(
                    "g_block", spec, state, dem, self.idx_guidance, base, eps_od, self.rng_guidance, k_ctrl, full=True
                )
                base_g = base.copy()
                base_g[self.idx_guidance] = xg[0]
                xc = self._solve(
                    "c_block", spec, state, dem, self.idx_control, base_g, eps_od, self.rng_control, k_ctrl, full=True
                )
                both = np.empty((len(xc), len(idx)))
                pos = {v: i for i, v in enumerate(idx)}
                both[:, [pos[v] for v in self.idx_control]] = xc
                both[:, [pos[v] for v in self.idx_guidance]] = np.broadcast_to(xg[:1], (len(xc), len(xg[0])))
                extra.append(both.ravel())
            if self.config.search == "alternate" and extra:
                self.prev["joint"] = both
                x = both[0]
            else:
                x = self._solve(
                    "joint",
                    spec,
                    state,
                    dem,
                    idx,
                    np.ones(spec.n_controls),
                    eps_od,
                    self.rng_guidance,
                    k_ctrl,
                    extra_seeds=extra,
                )
            ctrl[idx] = x
        else:
            # (40): guidance with u = eta = 1, the compliance known
            if len(self.idx_guidance) and self.eps > 0:
                xg = self._solve(
                    "guidance",
                    spec,
                    state,
                    dem,
                    self.idx_guidance,
                    np.ones(spec.n_controls),
                    np.full(n_od, self.eps),
                    self.rng_guidance,
                    k_ctrl,
                )
                ctrl[self.idx_guidance] = xg
            else:
                ctrl[self.idx_guidance] = self._do_nothing[self.idx_guidance]
            # (41): flow control assuming the logit-only assignment (guidance unseen)
            xc = self._solve(
                "control",
                spec,
                state,
                dem,
                self.idx_control,
                np.ones(spec.n_controls),
                np.zeros(n_od),
                self.rng_control,
                k_ctrl,
            )
            ctrl[self.idx_control] = xc
        self.solve_s.append(time.perf_counter() - t0)
        return ctrl

    # ------------------------------------------------------------------ internals
    def _forecast(self, spec: NetworkSpec, k_ctrl: int) -> np.ndarray:
        c = self.config
        n = c.prediction_steps * spec.steps_per_control
        k0 = k_ctrl * spec.steps_per_control
        dem = spec.demand[k0 : k0 + n]
        if dem.shape[0] < n:  # beyond the horizon the last demand holds
            dem = np.concatenate([dem, np.repeat(spec.demand[-1:], n - dem.shape[0], axis=0)])
        f = c.forecast
        if f.kind == "noisy" or f.bias != 0.0:
            noise = self.rng_forecast.normal(0.0, f.noise_cv, dem.shape) if f.kind == "noisy" else 0.0
            dem = dem * np.maximum(1.0 + f.bias + noise, 0.0)
        return np.ascontiguousarray(dem)

    def _prepare(self, spec: NetworkSpec, state: State) -> None:
        """Once per decision: the "do nothing" seed (u = eta = 1, guidance = the current logit split)."""
        self._do_nothing = np.ones(spec.n_controls)
        if len(self.idx_guidance):
            self._do_nothing[self.idx_guidance] = self._no_guidance(spec, state)

    def _no_guidance(self, spec: NetworkSpec, state: State) -> np.ndarray:
        """Guidance variables that reproduce the current logit split (guidance that changes nothing)."""
        from mixflow.model.controls import shares_to_guidance

        st = state.row(0)
        T = route_times(spec, st)[0]  # as route choice sees them from this state (the scenario's reading)
        g = []
        for routes in spec.od_route_index:
            if len(routes) > 1:
                th = eq.logit_shares(T[list(routes)], self.mu)
                g.extend(shares_to_guidance(th))
        return np.array(g)

    def _solve(self, key, spec, state, dem, idx, base, eps_od, rng, k_ctrl, *, full=False, extra_seeds=()):
        c = self.config
        nc, nv = c.control_steps, len(idx)
        st1 = state.row(0)

        def objective(X):
            P = X.shape[0]
            ctrl = np.broadcast_to(base, (P, nc, spec.n_controls)).copy()
            ctrl[:, :, idx] = X.reshape(P, nc, nv)
            ro = simulate(
                spec,
                st1.repeat(P),
                controls=ctrl,
                demand=dem,
                mu_per_s=self.mu,
                compliance=eps_od,
                record=False,
                parallel=self.parallel,
            )
            val = ro.tts_veh_s + cost_to_go(spec, ro.state) if self.config.terminal_cost else ro.tts_veh_s
            if not np.all(np.isfinite(val)):
                raise NonFiniteError(
                    f"the MPC's prediction produced a non-finite TTS at decision {k_ctrl} "
                    f"(t = {k_ctrl * spec.steps_per_control * float(spec.arrays.ts):g} s); a parameter of the "
                    "scenario is probably out of range"
                )
            return val

        seeds = []
        if key in self.prev:  # warm start: the previous decision shifted by one step
            p = self.prev[key]
            seeds.append(np.concatenate([p[1:], p[-1:]]).ravel())
        seeds.append(np.tile(self._do_nothing[idx], nc))
        seeds.extend(extra_seeds)
        res = self.optimiser.minimise(objective, np.zeros(nc * nv), np.ones(nc * nv), rng=rng, x0=seeds)
        self.nfev += res.nfev
        self.iterations.append(res.nit)
        x = res.x.reshape(nc, nv)
        self.prev[key] = x
        return x if full else x[0]
