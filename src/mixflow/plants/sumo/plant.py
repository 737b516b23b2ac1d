"""SUMO as the plant, the parent's side: :class:`SumoPlant` runs a :class:`~mixflow.plants.sumo.session.SumoSession`
in a child process of its own (:class:`mixflow.plants.remote.Remote`: libsumo allows one simulation per
process) on the scenario's SUMO network (:func:`mixflow.plants.sumo.network.build_network`)."""

from __future__ import annotations

import importlib.util
import shutil
import tempfile
from pathlib import Path

import numpy as np

from mixflow.model.records import check_finite, record_layout
from mixflow.model.spec import NetworkSpec
from mixflow.plants.base import Observation, PlantBase, PlantFailure
from mixflow.plants.sumo.session import SUMO_MODES, SumoSession
from mixflow.scenario import sumo_config

__all__ = ["SumoPlant", "libsumo_missing"]


def libsumo_missing() -> str | None:
    """Why the SUMO plant cannot run here (a one-line reason), or None."""
    from mixflow.sumo_tools import INSTALL_HINT, SumoMissing, find_sumo

    try:
        find_sumo()
    except SumoMissing as exc:
        return str(exc)
    if importlib.util.find_spec("libsumo") is None:
        return f"{INSTALL_HINT} (no libsumo)"
    return None


class SumoPlant(PlantBase):
    """SUMO as the plant of a closed loop (see the module docstring); use it as a context manager
    or call :meth:`close`, which ends the SUMO child process.

    ``mode``: ``"meso"`` (default) or ``"micro"``; ``seed`` seeds SUMO and the departures and
    route choices; ``compliance`` (default: the scenario's) is the travellers' epsilon;
    ``folder`` keeps the built network (default: a temporary folder removed on close);
    ``timeout_s`` bounds each call into the child (it is killed past it).
    Raises :class:`mixflow.sumo_tools.SumoMissing` without SUMO or libsumo.
    """

    name = "sumo"

    def __init__(
        self,
        spec: NetworkSpec,
        *,
        mode: str = "meso",
        seed: int = 0,
        compliance: float | None = None,
        folder: str | Path | None = None,
        time_to_teleport_s: float | None = None,
        timeout_s: float | None = 600.0,
        sumo_args: tuple[str, ...] = (),
        measure: bool = False,
    ):
        from mixflow.plants.remote import Remote
        from mixflow.plants.sumo.network import build_network
        from mixflow.scenario import scenario_to_dict
        from mixflow.sumo_tools import SumoMissing

        if mode not in SUMO_MODES:
            raise ValueError(f"mode must be one of {', '.join(SUMO_MODES)}, not {mode!r}")
        why = libsumo_missing()
        if why is not None:
            raise SumoMissing(why)
        self.spec, self.mode, self.seed = spec, mode, int(seed)
        self.mu_per_s = float(spec.mu_per_s)  # the travellers' logit (eq. 20) and compliance, as the session's
        self.compliance = float(spec.compliance if compliance is None else compliance)
        self._remote = None
        self._tmp = None
        if folder is None:
            self._tmp = tempfile.mkdtemp(prefix="mixflow-sumo-")
            folder = self._tmp
        try:
            net = build_network(spec.scenario, folder)
            self._remote = Remote(
                SumoSession,
                str(net),
                scenario_to_dict(spec.scenario),
                mode=mode,
                seed=self.seed,
                compliance=compliance,
                time_to_teleport_s=time_to_teleport_s,
                sumo_args=tuple(sumo_args),
                measure=measure,
                timeout_s=timeout_s,
            )
        except BaseException:
            self.close()
            raise
        self.net_file = net
        self._step = 0
        self._max_error = 0.0
        self._fresh = True

    # ------------------------------------------------------------------ plant interface
    def reset(self, *, seed: int | None = None) -> Observation:
        if self._fresh and (seed is None or int(seed) == self.seed):
            obs = self._remote.call("observe")
        else:
            if seed is not None:
                self.seed = int(seed)
            obs = self._remote.call("reset", self.seed)
        self._fresh = False
        self._step = 0
        self._max_error = 0.0
        return obs

    def observe(self) -> Observation:
        return self._remote.call("observe")

    def apply(self, controls: np.ndarray, guided: np.ndarray) -> None:
        c, g = self._checked(controls, guided)
        self._fresh = False
        self._remote.call("apply", c, g)

    def advance(self, n_steps: int) -> np.ndarray:
        self._fresh = False
        recs = self._remote.call("advance", int(n_steps))
        check_finite(self.spec, recs, start_step=self._step, what="the SUMO plant")
        limit = sumo_config(self.spec.scenario).max_teleports
        if limit is not None:
            n = self._remote.call("teleports")
            if n > limit:
                where = self._remote.call("stats")["teleports_by_place"]
                worst = ", ".join(f"{k} {v}" for k, v in sorted(where.items(), key=lambda kv: -kv[1])[:3])
                raise PlantFailure(
                    f"SUMO teleported {n} vehicles by t = {(self._step + len(recs)) * float(self.spec.arrays.ts):g} s, "
                    f"more than [plant.sumo] max_teleports = {limit}: the run fails"
                    + (f" (most at {worst})" if worst else "")
                )
        self._step += len(recs)
        if len(recs):
            _, cols, _ = record_layout(self.spec)
            j = cols.index("conservation_error_veh")
            self._max_error = max(self._max_error, float(np.abs(recs[:, j]).max()))
        return recs

    def stats(self) -> dict:
        """What a run's summary reports of the plant: ``{"sumo": {...}}`` (teleports, never_inserted, ...)."""
        return {"sumo": self._remote.call("stats")}

    def measurements(self) -> dict:
        """The calibration data of :meth:`SumoSession.measurements` (the plant made with ``measure=True``)."""
        return self._remote.call("measurements")

    def close(self) -> None:
        if self._remote is not None:
            self._remote.close()
            self._remote = None
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> SumoPlant:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
