"""Model predictive control of guidance, perimeter rates and ramp metering (Section V).

At every control step k_c the controller estimates the state from the plant's observation, poses
the optimal-control problem over the prediction horizon N_p (:class:`~mixflow.control.problem.MPCProblem`:
N_c control moves, the last held to the end of the horizon, TTS (35) of its own prediction model),
solves it with its optimiser (PSO by default; CMA-ES or differential evolution,
:mod:`mixflow.control.optim`), applies the first move and rolls on (Fig. 8).

The policies are small search strategies over that problem:

* ``ncgc`` -- hierarchical, (40)-(41): the guidance is optimised with u = eta = 1 (J_G, the
  compliance known); the perimeter and metering rates are optimised assuming the logit-only
  assignment (J_C, guidance unseen); neither sees the other's decision; both are applied.
* ``cgc`` -- cooperative: every variable in one objective with the compliance known. With
  ``search = "blocks"`` (the default) a block sweep comes first -- guidance optimised knowing the
  current flow control, then flow control knowing that guidance -- and the joint search starts
  from its result; ``"joint"`` is the plain joint search, ``"alternate"`` the block sweep alone.

Every search starts from the previous decision shifted by one step and from "do nothing" (u = eta
= 1, guidance equal to the current logit split), so no decision is worse in prediction than
doing nothing. With ``min_gain`` g > 0 (a deadband) the decision is applied only where its predicted TTS,
held over the horizon with the compliance known, is more than g below doing nothing's; otherwise the MPC does
nothing at that step: u = eta = 1 and no traveller guided (NGNC's step).
"""

from __future__ import annotations

import time

import numpy as np

from mixflow.control.estimation import ModelStateEstimator, StateEstimator, noisy_observation
from mixflow.control.optim import optimiser_for
from mixflow.control.policy import BasePolicy
from mixflow.control.problem import MPCProblem, cost_to_go
from mixflow.model import equations as eq
from mixflow.model.flows import route_times
from mixflow.model.records import NonFiniteError
from mixflow.model.simulate import simulate
from mixflow.model.spec import NetworkSpec
from mixflow.model.state import State
from mixflow.plants.base import Observation
from mixflow.scenario import MPCConfig

__all__ = ["MPCPolicy", "cost_to_go"]


class MPCPolicy(BasePolicy):
    """CGC or NCGC over the controller's own model ``model`` (default: the plant's network).

    ``config`` is the MPC's settings (``[control.mpc]``); ``estimator`` turns observations into model
    states (default: :class:`ModelStateEstimator`); ``optimiser`` overrides ``config.optimiser``.
    """

    open_loop = False

    def __init__(
        self,
        spec: NetworkSpec,
        mode: str,
        config: MPCConfig,
        *,
        model: NetworkSpec | None = None,
        estimator: StateEstimator | None = None,
        optimiser=None,
        parallel: bool | None = None,
    ):
        if mode not in ("cgc", "ncgc"):
            raise ValueError(f"mode must be 'cgc' or 'ncgc', not {mode!r}")
        self.name = mode
        self.mode = mode
        self.config = config
        self.model = model or spec
        self.own_model = model is not None and model is not spec  # then its behaviour is what the MPC assumes
        self.estimator = estimator or ModelStateEstimator()
        self.optimiser = optimiser or optimiser_for(config)
        self.parallel = parallel
        sl = self.model.control_slices()
        # the MPC decides a *decision vector*: the control vector itself ("od" guidance), or its flow controls
        # followed by regional guidance splits, mapped to the control vector's per-OD guidance (control/guidance.py)
        self.idx_control = np.r_[sl["perimeter"].start : sl["metering"].stop].astype(int)
        self.regional = None
        n_guidance = sl["guidance"].stop - sl["guidance"].start
        if config.guidance == "regional" and n_guidance:
            from mixflow.control.guidance import RegionalGuidance

            self.regional = RegionalGuidance(self.model)
            n_guidance = self.regional.n_variables
        self.n_decision = len(self.idx_control) + n_guidance
        self.idx_guidance = np.arange(len(self.idx_control), self.n_decision, dtype=int)
        self._g_slice = sl["guidance"]
        self.warmup_s = None  # the model is compiled before the first decision, outside its clock
        self.reset(spec, mu_per_s=self.model.mu_per_s, compliance=self.model.compliance)

    # ------------------------------------------------------------------ policy interface
    def reset(self, spec: NetworkSpec, *, mu_per_s: float, compliance: float) -> None:
        """A new run: the travellers' logit mu and compliance are the plant's (as ``run_policy`` says them),
        unless the MPC was given a model of its own, whose behaviour is then what it assumes."""
        if self.own_model:
            mu_per_s, compliance = self.model.mu_per_s, self.model.compliance
        self.mu = float(mu_per_s)
        self.eps = float(compliance)
        root = np.random.default_rng(self.config.seed)
        # (a fourth stream leaves the first three as they were)
        self.rng_guidance, self.rng_control, self.rng_forecast, self.rng_measurement = root.spawn(4)
        self.prev: dict[str, np.ndarray] = {}
        self.solve_s: list[float] = []
        self.nfev = 0
        self.iterations: list[int] = []
        self.held = 0  # decisions the deadband (min_gain) turned into doing nothing
        self._holding = False
        if hasattr(self.estimator, "reset"):  # an estimator that remembers (optional)
            self.estimator.reset()

    def guided(self, spec: NetworkSpec) -> np.ndarray:
        """Every OD pair, but none during a step the deadband (``min_gain``) made the MPC do nothing."""
        return np.full(len(spec.od_pairs), not self._holding, bool)

    @property
    def kernels(self) -> tuple:
        """The compiled kernel the swarm's predictions run (mixflow.model.compiled), loaded before the run."""
        from mixflow.model.compiled import kernel_for

        return (kernel_for(self.config.particles, self.parallel),)

    def stats(self) -> dict:
        s = np.array(self.solve_s) if self.solve_s else np.zeros(1)
        c = self.config
        return {
            "mpc": {
                "decisions": len(self.solve_s),
                "mean_solve_s": float(s.mean()),
                "max_solve_s": float(s.max()),
                "model_evaluations": int(self.nfev),
                "model_steps": int(self.nfev * c.prediction_steps * self.model.steps_per_control),
                "mean_iterations": float(np.mean(self.iterations)) if self.iterations else 0.0,
                "min_gain": c.min_gain,
                "decisions_held_by_min_gain": int(self.held),
                "warmup_s": float(self.warmup_s or 0.0),
                "prediction_steps": c.prediction_steps,
                "control_steps": c.control_steps,
                "particles": c.particles,
                "max_iterations": c.iterations,
                "optimiser": c.optimiser,
                "guidance": c.guidance,
                "decision_variables": int(self.n_decision),
                "seed": c.seed,
                "forecast": c.forecast.model_dump(),
                "measurement": c.measurement.model_dump(),
                "estimator": getattr(self.estimator, "name", type(self.estimator).__name__),
                **({"estimation": self.estimator.stats()} if hasattr(self.estimator, "stats") else {}),
            }
        }

    def decide(self, spec: NetworkSpec, obs: Observation, k_ctrl: int) -> np.ndarray:
        if self.warmup_s is None:
            self.warmup_s = self._warm_up()
        noise = self.config.measurement.noise_cv
        if noise > 0:
            obs = noisy_observation(self.model, obs, noise, self.rng_measurement)
        state = self.estimator.estimate(self.model, obs)
        if not all(np.all(np.isfinite(a)) for a in state.arrays()):
            raise NonFiniteError(
                f"the state the MPC starts from at decision {k_ctrl} is not finite; a parameter of the scenario "
                "is probably out of range"
            )
        t0 = time.perf_counter()
        model = self.model
        dem = self._forecast(k_ctrl)
        n_od = len(model.od_pairs)
        self._do_nothing = self._no_control(state)
        pose = _Poser(self, state, dem, k_ctrl)
        if self.mode == "cgc":
            dec = self._cgc(pose, np.full(n_od, self.eps))
        else:
            dec = self._ncgc(pose, np.full(n_od, self.eps))
        self._holding = self.config.min_gain > 0 and not self._pays(pose, dec, n_od)
        if self._holding:  # no control and no guidance this step: NGNC's
            dec = self._do_nothing.copy()
            self.held += 1
        self.solve_s.append(time.perf_counter() - t0)
        return self.to_controls(dec)

    def to_controls(self, D: np.ndarray) -> np.ndarray:
        """Decision vectors [..., n_decision] -> control vectors [..., n_controls] (the identity for "od" guidance)."""
        if self.regional is None:
            return np.asarray(D, float)
        D = np.asarray(D, float)
        nf = len(self.idx_control)
        out = np.empty(D.shape[:-1] + (self.model.n_controls,))
        out[..., :nf] = D[..., :nf]
        out[..., self._g_slice] = self.regional.od_guidance(D[..., nf:])
        return out

    # ------------------------------------------------------------------ strategies
    def _ncgc(self, pose, eps_od) -> np.ndarray:
        ctrl = np.ones(self.n_decision)
        ones = np.ones(self.n_decision)
        # (40): guidance with u = eta = 1, the compliance known
        if len(self.idx_guidance) and self.eps > 0:
            ctrl[self.idx_guidance] = self._search(
                "guidance", pose(self.idx_guidance, ones, eps_od), self.rng_guidance
            )[0]
        else:
            ctrl[self.idx_guidance] = self._do_nothing[self.idx_guidance]
        # (41): flow control assuming the logit-only assignment (guidance unseen)
        unseen = np.zeros_like(eps_od)
        ctrl[self.idx_control] = self._search("control", pose(self.idx_control, ones, unseen), self.rng_control)[0]
        return ctrl

    def _cgc(self, pose, eps_od) -> np.ndarray:
        ctrl = np.ones(self.n_decision)
        idx = np.r_[self.idx_control, self.idx_guidance] if self.eps > 0 else self.idx_control
        extra = []
        if self.config.search in ("blocks", "alternate") and self.eps > 0 and len(self.idx_guidance):
            # cooperative block sweep: guidance knowing the current flow control, then flow control
            # knowing that guidance; the joint search starts from their result
            prev = self.prev.get("joint")
            base = np.ones(self.n_decision)
            if prev is not None:
                base[idx] = np.concatenate([prev[1:], prev[-1:]])[0]
            xg = self._search("g_block", pose(self.idx_guidance, base, eps_od), self.rng_guidance)
            base_g = base.copy()
            base_g[self.idx_guidance] = xg[0]
            xc = self._search("c_block", pose(self.idx_control, base_g, eps_od), self.rng_control)
            both = np.empty((len(xc), len(idx)))
            pos = {v: i for i, v in enumerate(idx)}
            both[:, [pos[v] for v in self.idx_control]] = xc
            both[:, [pos[v] for v in self.idx_guidance]] = np.broadcast_to(xg[:1], (len(xc), len(xg[0])))
            extra.append(both.ravel())
        if self.config.search == "alternate" and extra:
            self.prev["joint"] = both
            x = both[0]
        else:
            x = self._search("joint", pose(idx, np.ones(self.n_decision), eps_od), self.rng_guidance, extra)[0]
        ctrl[idx] = x
        return ctrl

    def _pays(self, pose, dec: np.ndarray, n_od: int) -> bool:
        """Whether ``dec``, held over the horizon, is predicted to save more than ``min_gain`` of doing nothing's
        TTS (the cooperative objective, the compliance known), both scored in one batched call."""
        every = np.arange(self.n_decision)
        problem = pose(every, np.ones(self.n_decision), np.full(n_od, self.eps))
        X = np.repeat(np.tile(self._do_nothing, problem.moves)[None], max(2, self.config.particles), axis=0)
        X[0] = np.tile(dec, problem.moves)  # (a swarm's batch: the kernel the search loaded)
        j, j0 = problem.objective(X)[:2]
        self.nfev += len(X)
        return bool(j0 - j > self.config.min_gain * j0)

    def _search(self, key: str, problem: MPCProblem, rng, extra_seeds=()) -> np.ndarray:
        """Solve ``problem`` warm-started; return its moves [N_c, n_variables] (remembered under ``key``)."""
        nc, nv = problem.moves, len(problem.variables)
        seeds = []
        if key in self.prev:  # warm start: the previous decision shifted by one step
            p = self.prev[key]
            seeds.append(np.concatenate([p[1:], p[-1:]]).ravel())
        seeds.append(np.tile(self._do_nothing[problem.variables], nc))
        seeds.extend(extra_seeds)
        res = self.optimiser.minimise(problem.objective, problem.lower, problem.upper, rng=rng, x0=seeds)
        self.nfev += res.nfev
        self.iterations.append(res.nit)
        x = res.x.reshape(nc, nv)
        self.prev[key] = x
        return x

    # ------------------------------------------------------------------ internals
    def _warm_up(self) -> float:
        """Compile the model (or load it from numba's cache) before any decision is timed."""
        from mixflow.model.state import initial_state

        t0 = time.perf_counter()
        st = initial_state(self.model, P=self.config.particles)
        simulate(
            self.model, st, controls=np.ones(self.model.n_controls), n_steps=1, record=False, parallel=self.parallel
        )
        return time.perf_counter() - t0

    def _forecast(self, k_ctrl: int) -> np.ndarray:
        c, model = self.config, self.model
        n = c.prediction_steps * model.steps_per_control
        k0 = k_ctrl * model.steps_per_control
        dem = model.demand[k0 : k0 + n]
        if dem.shape[0] < n:  # beyond the horizon the last demand holds
            dem = np.concatenate([dem, np.repeat(model.demand[-1:], n - dem.shape[0], axis=0)])
        f = c.forecast
        if f.kind == "noisy" or f.bias != 0.0:
            noise = self.rng_forecast.normal(0.0, f.noise_cv, dem.shape) if f.kind == "noisy" else 0.0
            dem = dem * np.maximum(1.0 + f.bias + noise, 0.0)
        return np.ascontiguousarray(dem)

    def _no_control(self, state: State) -> np.ndarray:
        """ "Do nothing": u = eta = 1 and guidance reproducing the current logit split (route choice's times), as
        a decision vector (regional splits: the split each OD pair's logit shares imply, averaged over them)."""
        from mixflow.model.controls import shares_to_guidance

        c = np.ones(self.n_decision)
        if len(self.idx_guidance):
            T = route_times(self.model, state)[0]
            shares = [eq.logit_shares(T[list(r)], self.mu) for r in self.model.od_route_index if len(r) > 1]
            if self.regional is None:
                c[self.idx_guidance] = np.concatenate([shares_to_guidance(x) for x in shares])
            else:
                c[self.idx_guidance] = self.regional.from_route_shares(shares)
        return c


class _Poser:
    """Poses the decision's problems: one state, one forecast, different variables and bases."""

    def __init__(self, policy: MPCPolicy, state: State, demand: np.ndarray, k_ctrl: int):
        self.policy, self.state, self.demand, self.k_ctrl = policy, state, demand, k_ctrl

    def __call__(self, variables, base, compliance) -> MPCProblem:
        p = self.policy
        return MPCProblem(
            model=p.model,
            state=self.state,
            demand=self.demand,
            mu_per_s=p.mu,
            compliance=compliance,
            variables=np.asarray(variables, int),
            base=np.asarray(base, float),
            to_controls=None if p.regional is None else p.to_controls,
            moves=p.config.control_steps,
            terminal_cost=p.config.terminal_cost,
            parallel=p.parallel,
            decision=self.k_ctrl,
        )
