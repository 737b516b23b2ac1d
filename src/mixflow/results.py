"""The result of a run: time series, summary, tables and plots (plots never mutate it)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mixflow.model.records import record_layout
from mixflow.model.spec import NetworkSpec

__all__ = ["RunResult", "CSV_MAX_COLUMNS", "DETAIL_GROUPS", "load_timeseries"]

# a time series wider than this keeps its per-element detail out of timeseries.csv (in timeseries_detail.npz)
CSV_MAX_COLUMNS = 500
DETAIL_GROUPS = ("boundary_flow", "onramp_flow", "share", "density", "held")  # (and the controls)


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
    compile_s: float = 0.0  # loading or compiling the model for this machine (mixflow.model.compiled), not in wall_s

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
    def table(self) -> tuple[list[str], np.ndarray]:
        """The time series as (column names, [n_steps, n_columns] array), built in one go: ``time_s``, every
        record column, each region's completion flow G = M + F, the controls."""
        _, cols, _ = record_layout(self.spec)
        names = ["time_s", *cols, *(f"completion_{r}" for r in self.spec.region_names), *self.spec.control_labels]
        values = np.hstack([self.time_s[:, None], self.records, self.completion_flow(), self.controls])
        return names, values

    def to_pandas(self):
        """The time series as a DataFrame (:meth:`table`)."""
        import pandas as pd

        names, values = self.table()
        return pd.DataFrame(values, columns=names)

    def write_timeseries(self, folder, *, max_csv_columns: int = CSV_MAX_COLUMNS) -> list[str]:
        """Write ``timeseries.csv`` (atomically) into ``folder``; return the files written. A series of more
        than ``max_csv_columns`` columns (a large network) keeps the per-element groups (:data:`DETAIL_GROUPS`:
        boundary and on-ramp flows, route shares, cell densities, vehicles held back) and the controls out
        of the CSV: every column, those included, goes to ``timeseries_detail.npz`` (``columns``, ``values``;
        :func:`load_timeseries` reads both back as one DataFrame)."""
        import io
        from pathlib import Path

        from mixflow.io import atomic_path, write_text

        folder = Path(folder)
        names, values = self.table()
        if len(names) <= max_csv_columns:
            keep = np.arange(len(names))
            files = ["timeseries.csv"]
        else:
            groups, _, _ = record_layout(self.spec)
            detail = np.zeros(len(names), bool)
            for g in DETAIL_GROUPS:
                sl = groups[g]
                detail[1 + sl.start : 1 + sl.stop] = True
            detail[len(names) - len(self.spec.control_labels) :] = True
            keep = np.flatnonzero(~detail)
            with atomic_path(folder / "timeseries_detail.npz") as tmp, open(tmp, "wb") as fh:
                np.savez_compressed(fh, columns=np.array(names), values=values)
            files = ["timeseries.csv", "timeseries_detail.npz"]
        header = ",".join(names[i] for i in keep)
        buf = io.StringIO()
        np.savetxt(buf, values[:, keep], fmt="%.6g", delimiter=",", header=header, comments="")
        write_text(folder / "timeseries.csv", buf.getvalue())
        return files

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
        vehicles its admission holds back inside the region, n (1 - phi) on the legs to it;
        ``share_below_1``: per gate (``perimeter``, boundary direction ``A:B``) and meter
        (``metering``, on-ramp ``R:E``), the share of the run's time steps its rate was below 1
        (flow control at work; 0 where it stayed open).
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
        sl = self.spec.control_slices()
        below = {  # the share of the run's time each gate and meter held back traffic (its rate below 1)
            kind: {
                name: float(np.mean(col < 1.0 - 1e-9)) if sel.any() else 0.0
                for name, col in zip(names, self.controls[sel, sl[kind]].T, strict=True)
            }
            for kind, names in (("perimeter", self.spec.boundary_labels), ("metering", self.spec.onramp_labels))
        }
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
            "share_below_1": below,
            "final_accumulation": {
                **{k: float(v) for k, v in zip(R, self.group("region_acc")[-1], strict=True)},
                **{k: float(v) for k, v in zip(E, self.group("exp_acc")[-1], strict=True)},
            },
            "tts_veh_h": float(self.group("tts")[sel].sum() / 3600.0),
            "vehicles_total": self.vehicles_total(),
            "conservation_error_veh": float(self.conservation_error_veh),
            "wall_s": float(self.wall_s),
            "compile_s": float(self.compile_s),
        }
        if window_s is not None:
            out["window_s"] = list(window_s)
        out.update(self.extra)
        return out

    # ----------------------------------------------------------------- plots
    def plot(self, kind: str = "overview", ax=None):
        """Draw the run; returns the matplotlib Figure. ``kind``: overview | density | mfd."""
        from mixflow.run_figures import plot_run

        return plot_run(self, kind=kind, ax=ax)


def load_timeseries(folder):
    """A run folder's time series as one DataFrame: ``timeseries.csv``, or every column of
    ``timeseries_detail.npz`` where the run wrote one (a large network: see :meth:`RunResult.write_timeseries`)."""
    from pathlib import Path

    import pandas as pd

    folder = Path(folder)
    detail = folder / "timeseries_detail.npz"
    if detail.exists():
        with np.load(detail) as z:
            return pd.DataFrame(z["values"], columns=[str(c) for c in z["columns"]])
    return pd.read_csv(folder / "timeseries.csv")
