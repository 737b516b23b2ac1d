"""A gymnasium environment over the plant interface, for reinforcement learning (optional extra ``rl``).

    env = MixflowEnv(mixflow.compile_spec(mixflow.scenarios.paper()))
    obs, info = env.reset(seed=0)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

One step is one control step T_c. The action is the control vector ``[u ..., eta ..., g ...]``
(``spec.control_labels``, each in [0, 1]); with ``guidance=True`` every OD pair with alternatives
follows the guidance variables g with the scenario's compliance (as under CGC), with
``guidance=False`` none does and g is ignored. The observation is what a traffic centre could
measure (:class:`mixflow.plants.base.Observation`), flattened: the regions' accumulations (veh),
every mainline cell's density and every on- and off-ramp's (veh/km), the origin queues (veh) and
the elapsed share of the horizon. The reward is minus the total time spent during the step
(veh h), so an episode's return is minus the run's TTS (35). The episode ends with the horizon.
"""

from __future__ import annotations

import numpy as np

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - the message is the point
    from mixflow.errors import install_hint

    raise ImportError(f"mixflow.env needs gymnasium, the optional extra rl: {install_hint('rl')}") from exc

from mixflow.model.records import record_layout
from mixflow.model.spec import NetworkSpec
from mixflow.plants.base import Observation, Plant
from mixflow.plants.model import ModelPlant

__all__ = ["MixflowEnv"]


class MixflowEnv(gym.Env):
    """The closed loop of :func:`mixflow.loop.run_policy` as a gymnasium environment."""

    metadata = {"render_modes": []}

    def __init__(self, spec: NetworkSpec, *, plant: Plant | None = None, guidance: bool = True):
        super().__init__()
        self.network = spec  # (gymnasium's Env.spec is the registration's, not ours)
        self.plant = plant or ModelPlant(spec)
        A = spec.arrays
        self.guided = np.array([len(r) > 1 and guidance for r in spec.od_route_index], bool)
        self.action_space = spaces.Box(0.0, 1.0, shape=(spec.n_controls,), dtype=np.float32)
        kj = np.concatenate([A.e_kj1[A.g_exp], A.e_kj2[A.o_exp], A.e_kj2[A.f_exp]] if len(A.g_exp) else [np.zeros(0)])
        nmax = np.array([r.max_accumulation_veh for r in spec.scenario.regions])
        most = float(spec.demand.sum() * float(A.ts)) + 1.0  # no queue can hold more than all the demand
        high = np.concatenate([nmax, kj * 1000.0, np.full(len(spec.origin_nodes), most), [1.0]]).astype(np.float32)
        self.observation_space = spaces.Box(0.0, high, dtype=np.float32)
        self._tts_col = record_layout(spec)[0]["tts"].start
        self._k = 0

    def _vector(self, obs: Observation) -> np.ndarray:
        x = np.concatenate(
            [
                obs.region_accumulation,
                obs.cell_density * 1000.0,
                obs.onramp_density * 1000.0,
                obs.offramp_density * 1000.0,
                obs.origin_queue,
                [obs.step / self.network.n_steps],
            ]
        )
        return np.clip(x, self.observation_space.low, self.observation_space.high).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._k = 0
        obs = self.plant.reset(seed=seed)
        return self._vector(obs), {"time_s": obs.time_s}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64).reshape(self.network.n_controls), 0.0, 1.0)
        self.plant.apply(a, self.guided)
        recs = self.plant.advance(self.network.steps_per_control)
        tts_veh_h = float(recs[:, self._tts_col].sum() / 3600.0)
        self._k += 1
        obs = self.plant.observe()
        terminated = self.plant.step >= self.network.n_steps
        info = {
            "time_s": obs.time_s,
            "tts_veh_h": tts_veh_h,
            "conservation_error_veh": self.plant.conservation_error_veh,
        }
        return self._vector(obs), -tts_veh_h, terminated, False, info
