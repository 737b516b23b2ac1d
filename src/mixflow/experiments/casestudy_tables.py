"""The case study's tables: Tables II and III beside the paper's, and the readings of the paper compared
(``readings.md``, ``readings.json``)."""

from __future__ import annotations

from pathlib import Path

__all__ = ["PAPER_TABLE2", "PAPER_TABLE3", "PAPER_MU_TOTALS", "PAPER_READING", "tables", "flow_key", "reading_of",
           "reading_label", "reading_summary", "write_readings"]  # fmt: skip


PAPER_TABLE2 = {  # average trip completion flows (veh/s)
    "ngnc": {"SR1": 3.676, "SR2": 3.656, "E12": 1.213, "E21": 1.216, "total": 9.761},
    "ncgc": {"SR1": 3.958, "SR2": 3.978, "E12": 1.220, "E21": 1.215, "total": 10.371},
    "cgc": {"SR1": 4.073, "SR2": 3.990, "E12": 1.307, "E21": 1.311, "total": 10.681},
}


PAPER_TABLE3 = {  # average accumulations (veh)
    "ngnc": {"SR1": 5354, "SR2": 4688, "E12": 560, "E21": 548, "total": 11150},
    "ncgc": {"SR1": 4924, "SR2": 4132, "E12": 475, "E21": 480, "total": 10011},
    "cgc": {"SR1": 3930, "SR2": 3351, "E12": 494, "E21": 484, "total": 8259},
}


PAPER_MU_TOTALS = {0.05: 11319, 0.5: 11150, 2.0: 10901}  # Section VI-B, Fig. 11


def tables(summaries: dict, flow_key: str = "avg_completion_flow") -> tuple[str, str, str]:
    cols = ["SR1", "SR2", "E12", "E21", "total"]
    md, csv = [], ["table,policy,column,ours,paper,difference_pct"]
    which = "M + F, every vehicle leaving the arterial network" if flow_key == "avg_completion_flow" else "M alone"
    for title, key, paper, fmt in (
        (
            f"Table II: average trip completion flows (veh/s); regions: {which}; expressways: last-cell outflow",
            flow_key,
            PAPER_TABLE2,
            "{:.3f}",
        ),
        ("Table III: average accumulations (veh)", "avg_accumulation", PAPER_TABLE3, "{:.0f}"),
    ):
        md.append(f"### {title}\n")
        md.append("| policy | " + " | ".join(f"{c} ours | {c} paper" for c in cols) + " |")
        md.append("|---|" + "---|---|" * len(cols))
        for pol in ("ngnc", "ncgc", "cgc"):
            if pol not in summaries:
                continue
            ours = summaries[pol][key]
            cells = []
            for c in cols:
                o, p = ours.get(c, float("nan")), paper[pol][c]
                cells.append(f"{fmt.format(o)} | {fmt.format(p)}")
                csv.append(f"{'II' if 'flow' in key else 'III'},{pol},{c},{o:.6g},{p},{100 * (o - p) / p:.2f}")
            md.append(f"| {pol.upper()} | " + " | ".join(cells) + " |")
        md.append("")
    rel = []
    if all(p in summaries for p in ("ngnc", "ncgc", "cgc")):
        a = {p: summaries[p]["avg_accumulation"]["total"] for p in ("ngnc", "ncgc", "cgc")}
        t = {p: summaries[p]["tts_veh_h"] for p in ("ngnc", "ncgc", "cgc")}
        rel.append("### Policies compared (total accumulation, TTS)\n")
        rel.append("| comparison | ours: accumulation | paper: accumulation | ours: TTS |")
        rel.append("|---|---|---|---|")
        for x, y in (("cgc", "ngnc"), ("cgc", "ncgc"), ("ncgc", "ngnc")):
            pa = 100 * (PAPER_TABLE3[x]["total"] / PAPER_TABLE3[y]["total"] - 1)
            rel.append(
                f"| {x.upper()} vs {y.upper()} | {100 * (a[x] / a[y] - 1):+.1f}% | {pa:+.1f}% | "
                f"{100 * (t[x] / t[y] - 1):+.1f}% |"
            )
        rel.append("")
    return "\n".join(md), "\n".join(csv) + "\n", "\n".join(rel)


def flow_key(data: dict) -> str:
    return "avg_internal_completion_flow" if reading_of(data)["table2"] == "M" else "avg_completion_flow"


def reading_of(data: dict) -> dict:
    """How a scenario reads the paper: travel times, the unit of mu, Table II's region columns."""
    b = data["behaviour"]
    return {
        "travel_time": b.get("travel_time", "instantaneous"),
        "mu_unit": "s" if "logit_mu_per_s" in b else "min",
        "table2": data["meta"].get("paper_table2_flows", "M+F"),
    }


def reading_label(r: dict) -> str:
    return f"travel times {r['travel_time'].replace('_', '-')}, mu per {r['mu_unit']}, Table II regions {r['table2']}"


def reading_summary(path: str, data: dict, s: dict) -> dict:
    """What readings.json says of one reading (``s``: summaries of READING_RUNS by run name)."""
    cols = ["SR1", "SR2", "E12", "E21"]
    acc = {p: s[p]["avg_accumulation"]["total"] for p in ("ngnc", "ncgc", "cgc", "cgc_eps0")}
    fkey = flow_key(data)
    ngnc_acc = {c: s["ngnc"]["avg_accumulation"][c] for c in cols}
    ngnc_flow = {c: s["ngnc"][fkey][c] for c in cols}
    diff = {f"accumulation {c}": 100 * (ngnc_acc[c] / PAPER_TABLE3["ngnc"][c] - 1) for c in cols}
    diff |= {f"completion flow {c}": 100 * (ngnc_flow[c] / PAPER_TABLE2["ngnc"][c] - 1) for c in cols}
    return {
        "scenario": path,
        **reading_of(data),
        "label": reading_label(reading_of(data)),
        "ngnc": acc["ngnc"],
        "ncgc": acc["ncgc"],
        "cgc": acc["cgc"],
        "cgc_eps0": acc["cgc_eps0"],
        "mu_sweep": {
            "0.05": s["ngnc_mu0.05"]["avg_accumulation"]["total"],
            "0.5": acc["ngnc"],
            "2": s["ngnc_mu2"]["avg_accumulation"]["total"],
        },  # fmt: skip
        "tts_veh_h": {p: s[p]["tts_veh_h"] for p in ("ngnc", "ncgc", "cgc", "cgc_eps0")},
        "ngnc_columns": {"accumulation": ngnc_acc, "completion_flow": ngnc_flow, "completion_flow_key": fkey},
        "ngnc_difference_pct": diff,
        "ngnc_max_abs_difference_pct": max(abs(v) for v in diff.values()),
        "ncgc_vs_ngnc_pct": 100 * (acc["ncgc"] / acc["ngnc"] - 1),
        "cgc_vs_ncgc_pct": 100 * (acc["cgc"] / acc["ncgc"] - 1),
        "cgc_vs_ngnc_pct": 100 * (acc["cgc"] / acc["ngnc"] - 1),
        "cgc_eps0_vs_ngnc_pct": 100 * (acc["cgc_eps0"] / acc["ngnc"] - 1),
        "conservation_error_veh": max(abs(x["conservation_error_veh"]) for x in s.values()),
    }


PAPER_READING = {
    "ngnc": PAPER_TABLE3["ngnc"]["total"],
    "ncgc": PAPER_TABLE3["ncgc"]["total"],
    "cgc": PAPER_TABLE3["cgc"]["total"],
    "mu_sweep": {f"{k:g}": v for k, v in PAPER_MU_TOTALS.items()},
    "ncgc_vs_ngnc_pct": 100 * (PAPER_TABLE3["ncgc"]["total"] / PAPER_TABLE3["ngnc"]["total"] - 1),
    "cgc_vs_ncgc_pct": 100 * (PAPER_TABLE3["cgc"]["total"] / PAPER_TABLE3["ncgc"]["total"] - 1),
    "cgc_vs_ngnc_pct": 100 * (PAPER_TABLE3["cgc"]["total"] / PAPER_TABLE3["ngnc"]["total"] - 1),
    "table2_ngnc": {k: v for k, v in PAPER_TABLE2["ngnc"].items() if k != "total"},
    "table3_ngnc": {k: v for k, v in PAPER_TABLE3["ngnc"].items() if k != "total"},
    "cgc_eps0": "not given (Fig. 16: the weakest of the CGC runs)",
}


def write_readings(out: Path, by_reading: dict) -> None:
    """readings.json and readings.md: the case study under each reading, beside the paper."""
    from mixflow.io import write_json, write_text

    rs = {name: reading_summary(path, d, s) for name, (path, d, s) in by_reading.items()}
    write_json(out / "readings.json", {"paper": PAPER_READING, "readings": rs})
    lines = [
        "# The case study under each reading of the paper\n",
        "Mean total accumulation (veh) of each policy (Table III's total column); NGNC columns are each",
        "reading's NGNC run against Tables II-III (Table II's region columns read as that reading says:",
        "M + F, every vehicle leaving the arterial network, or M, eqs. 14-15 alone); mu values in the",
        "reading's unit.\n",
        "| reading | scenario | NGNC columns: largest difference | NGNC | NCGC (vs NGNC) | CGC (vs NCGC) "
        "| CGC, epsilon = 0 (vs NGNC) | NGNC at mu = 0.05 / 0.5 / 2 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rs.values():
        m = r["mu_sweep"]
        lines.append(
            f"| {r['label']} | `{Path(r['scenario']).name}` | {r['ngnc_max_abs_difference_pct']:.1f}% "
            f"| {r['ngnc']:.0f} | {r['ncgc']:.0f} ({r['ncgc_vs_ngnc_pct']:+.1f}%) "
            f"| {r['cgc']:.0f} ({r['cgc_vs_ncgc_pct']:+.1f}%) "
            f"| {r['cgc_eps0']:.0f} ({r['cgc_eps0_vs_ngnc_pct']:+.1f}%) "
            f"| {m['0.05']:.0f} / {m['0.5']:.0f} / {m['2']:.0f} |"
        )
    p = PAPER_READING
    lines.append(
        f"| **the paper** (Tables II-III, Fig. 11) | | | {p['ngnc']} | {p['ncgc']} ({p['ncgc_vs_ngnc_pct']:+.1f}%) "
        f"| {p['cgc']} ({p['cgc_vs_ncgc_pct']:+.1f}%) | not given | {p['mu_sweep']['0.05']} / {p['mu_sweep']['0.5']} / "
        f"{p['mu_sweep']['2']} |"
    )
    lines += ["", "### NGNC columns against Tables II and III, per reading (difference, %)\n"]
    keys = list(next(iter(rs.values()))["ngnc_difference_pct"])
    lines.append("| reading | " + " | ".join(keys) + " |")
    lines.append("|---|" + "---|" * len(keys))
    for r in rs.values():
        lines.append(f"| {r['label']} | " + " | ".join(f"{r['ngnc_difference_pct'][k]:+.1f}" for k in keys) + " |")
    cons = max(r["conservation_error_veh"] for r in rs.values())
    lines += ["", f"Largest conservation error over these runs: {cons:.2e} veh.", ""]
    write_text(out / "readings.md", "\n".join(lines))
