"""The result of a run: time series, summary, tables and plots (plots never mutate it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mixflow.model.records import record_layout
from mixflow.model.spec import NetworkSpec

__all__ = ["RunResult"]


@dataclass(frozen=True, eq=False)
class RunResult:
    """One simulated run of a policy over the scenario's horizon.

    records   [n_steps, n_cols]  per-step record (``records.record_layout``)
    controls  [n_steps, n_ctrl]  the controls applied at each step
    guided    [n_od] bool        which OD pairs received guidance (None: not known)
    """

    spec: NetworkSpec
    policy: str
    records: np.ndarray
    controls: np.ndarray
    conservation_error_veh: float
    wall_s: float
    mu_per_min: float
    compliance: float
    extra: dict = field(default_factory=dict)
    guided: np.ndarray | None = None
    plant: str = "model"  # what the run was simulated on (mixflow.plants)

    # ----------------------------------------------------------------- access
    @property
    def time_s(self) -> np.ndarray:
        return np.arange(self.records.shape[0]) * float(self.spec.arrays.ts)

    def group(self, name: str) -> np.ndarray:
        groups, _, _ = record_layout(self.spec)
        return self.records[:, groups[name]]

    def series(self, column: str) -> np.ndarray:
        _, cols, _ = record_layout(self.spec)
        return self.records[:, cols.index(column)]

    def completion_flow(self) -> np.ndarray:
        """[n_steps, n_regions] G = M + F: all flow leaving each region's arterial network."""
        return self.group("region_M") + self.group("region_F")

    def table2_flow(self) -> tuple[np.ndarray, str]:
        """[n_steps, n_regions] the regions' trip completion flow as the scenario reads Table II
        (``meta.paper_table2_flows``: M + F or M), and its name."""
        if self.spec.scenario.meta.paper_table2_flows == "M":
            return self.group("region_M"), "M"
        return self.completion_flow(), "M + F"

    def vehicles_total(self) -> float:
        """Vehicles the run handled: the initial load plus all demand generated (what conservation counts)."""
        sp = self.spec
        init = float(sp.initial["region_veh"].sum())
        A = sp.arrays
        if len(A.g_exp):
            init += float((sp.initial["density_veh_m"][A.g_exp] * A.e_ls[A.g_exp]).sum())
        return init + float(sp.demand[: self.records.shape[0]].sum() * float(A.ts))

    @property
    def tts_veh_h(self) -> float:
        return float(self.group("tts").sum() / 3600.0)

    # ----------------------------------------------------------------- tables
    def to_pandas(self):
        """The time series as a DataFrame: ``time_s``, every record column, the controls."""
        import pandas as pd

        _, cols, _ = record_layout(self.spec)
        df = pd.DataFrame(self.records, columns=cols)
        for i, r in enumerate(self.spec.region_names):
            df[f"completion_{r}"] = self.completion_flow()[:, i]
        for j, lab in enumerate(self.spec.control_labels):
            df[lab] = self.controls[:, j]
        df.insert(0, "time_s", self.time_s)
        return df

    def summary(self, *, window_s: tuple[float, float] | None = None) -> dict:
        """Averages over the run (the columns of Tables II and III), TTS and conservation.

        ``avg_accumulation``: regions, expressway mainlines (veh), and their ``total``;
        ``avg_completion_flow``: each region's trip completion flow G = M + F (every
        vehicle leaving its arterial network: trips ended and boundary transfers, M of
        eqs. (14)-(15), plus transfers to on-ramps, F of eqs. (16)-(17), which the paper
        calls external trip completion rates) and each expressway's last-cell outflow
        (veh/s), and their ``total`` (Section VI-B); ``avg_internal_completion_flow``:
        the other reading of Table II, a region's M alone (the expressways' as before);
        ``avg_held_back_veh``: per region exit (on-ramp ``R:E``, boundary ``A:B``), the
        vehicles its admission holds back inside the region, n (1 - phi) on the legs to it.
        """
        b = self.spec.scenario.behaviour
        t = self.time_s
        sel = np.ones(len(t), bool) if window_s is None else (t >= window_s[0]) & (t < window_s[1])
        R, E = self.spec.region_names, self.spec.expressway_names
        acc = {
            **dict(zip(R, self.group("region_acc")[sel].mean(0), strict=True)),
            **dict(zip(E, self.group("exp_acc")[sel].mean(0), strict=True)),
        }
        flw = {
            **dict(zip(R, self.completion_flow()[sel].mean(0), strict=True)),
            **dict(zip(E, self.group("exp_out")[sel].mean(0), strict=True)),
        }
        internal = {
            **dict(zip(R, self.group("region_M")[sel].mean(0), strict=True)),
            **dict(zip(E, self.group("exp_out")[sel].mean(0), strict=True)),
        }
        acc = {k: float(v) for k, v in acc.items()}
        flw = {k: float(v) for k, v in flw.items()}
        internal = {k: float(v) for k, v in internal.items()}
        acc["total"] = float(sum(acc.values()))
        flw["total"] = float(sum(flw.values()))
        internal["total"] = float(sum(internal.values()))
        _, cols, _ = record_layout(self.spec)
        held_cols = cols[record_layout(self.spec)[0]["held"]]
        held = {c[len("held_") :]: float(v) for c, v in zip(held_cols, self.group("held")[sel].mean(0), strict=True)}
        queue = self.group("queue")[sel]
        out = {
            "scenario": self.spec.scenario.meta.name,
            "policy": self.policy,
            "plant": self.plant,
            "mu_per_min": self.mu_per_min,
            "mu": self.mu_per_min / 60.0 if b.mu_unit == "s" else self.mu_per_min,
            "mu_unit": b.mu_unit,
            "travel_time": b.travel_time,
            "compliance": self.compliance,
            "horizon_s": float(len(t) * self.spec.arrays.ts),
            "avg_accumulation": acc,
            "avg_completion_flow": flw,
            "avg_internal_completion_flow": internal,
            "avg_held_back_veh": held,
            "avg_arterial_flow_M": {k: float(v) for k, v in zip(R, self.group("region_M")[sel].mean(0), strict=True)},
            "avg_flow_to_onramps_F": {k: float(v) for k, v in zip(R, self.group("region_F")[sel].mean(0), strict=True)},
            "avg_ramp_accumulation": {k: float(v) for k, v in zip(E, self.group("ramp_acc")[sel].mean(0), strict=True)},
            "avg_origin_queue": {k: float(v) for k, v in zip(self.spec.origin_nodes, queue.mean(0), strict=True)},
            "max_origin_queue_veh": float(queue.sum(1).max()) if len(queue) else 0.0,
            "final_accumulation": {
                **{k: float(v) for k, v in zip(R, self.group("region_acc")[-1], strict=True)},
                **{k: float(v) for k, v in zip(E, self.group("exp_acc")[-1], strict=True)},
            },
            "tts_veh_h": float(self.group("tts")[sel].sum() / 3600.0),
            "vehicles_total": self.vehicles_total(),
            "conservation_error_veh": float(self.conservation_error_veh),
            "wall_s": float(self.wall_s),
        }
        if window_s is not None:
            out["window_s"] = list(window_s)
        out.update(self.extra)
        return out

    # ----------------------------------------------------------------- plots
    def plot(self, kind: str = "overview", ax=None):
        """Draw the run; returns the matplotlib Figure. ``kind``: overview | density | mfd."""
        from mixflow.plotting import plot_run

        return plot_run(self, kind=kind, ax=ax)
