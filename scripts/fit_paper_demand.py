"""Fit the demand of scenarios/paper.toml to the NGNC rows of Tables II and III.

Fig. 9 gives the demand as a trapezoid without numbers. This script searches the
plateau rates of the OD types, the off-peak level of the trapezoid, a factor on the
demand leaving SR2 (the paper makes the regions identical, not their demand) and,
with --fit-times, the corners of the trapezoid, so that the NGNC run's averages land
near the paper's; it starts from the scenario's values and prints the values to paste.
It is how the demand in scenarios/paper.toml was chosen (first a run with
--fit-times and a symmetric demand, then a run from that result).

    python scripts/fit_paper_demand.py [--scenario S.toml] [--iters 400] [--restarts 1] [--fit-times]
                                       [--write OUT.toml | --update]

The scenario's own reading of the paper is kept: travel times instantaneous or queue-aware,
mu per minute or per second, and Table II's region columns (``meta.paper_table2_flows``) as
``M+F`` (every vehicle leaving the arterial network) or ``M`` (eqs. 14-15 alone), which is the
flow the fit aims at. ``--write`` writes the scenario with the fitted demand to a new file;
``--update`` rewrites the demand numbers of ``--scenario`` in place, keeping its comments.
It needs SciPy (the optional extra ``optimisers``, which the test environment has).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np
from scipy.optimize import minimize

from mixflow import compile_spec, initial_state, load_scenario
from mixflow.loop import run_policy
from mixflow.scenario import parse_scenario, scenario_to_dict

ROOT = Path(__file__).resolve().parents[1]
TABLE3 = {"SR1": 5354, "SR2": 4688, "E12": 560, "E21": 548}  # veh
TABLE2 = {"SR1": 3.676, "SR2": 3.656, "E12": 1.213, "E21": 1.216}  # veh/s
KINDS = ("ii", "ij", "iEij", "iEji", "EE", "Ei", "Ej")


def od_kind(o: str, d: str) -> str:
    ri, ei = o.startswith("SR"), d.startswith("SR")
    if ri and ei:
        return "ii" if o == d else "ij"
    if ri:  # region -> expressway end
        return "iEij" if d[1] == o[2] else "iEji"
    if ei:
        return "Ei" if d[2] == o[1] else "Ej"
    return "EE"


def scenario_with(base: dict, rates: dict, low: float, times=None, side2: float = 1.0) -> dict:
    data = {**base}
    prof = dict(data["profiles"]["trapezoid"])
    prof["values"] = [low, low, 1.0, 1.0, low, low]
    if times is not None:
        prof["times_s"] = [float(t) for t in times]
    data["profiles"] = {"trapezoid": prof}
    data["demand"] = [
        {
            **d,
            "rate_veh_s": round(
                float(rates[od_kind(d["origin"], d["destination"])] * (side2 if d["origin"] == "SR2" else 1.0)), 4
            ),
        }
        for d in base["demand"]
    ]
    return data


def _times(x):
    # rise start, rise length, plateau length, fall length (s); horizon 10800 s
    a, b, c, d = (
        300 + 3000 / (1 + np.exp(-x[0])),
        600 + 2400 / (1 + np.exp(-x[1])),
        600 + 3600 / (1 + np.exp(-x[2])),
        600 + 2400 / (1 + np.exp(-x[3])),
    )
    t = np.round(np.cumsum([0, a, b, c, d]) / 10) * 10
    return list(t) + [10800.0] if t[-1] < 10800 else None


def evaluate(base: dict, x: np.ndarray, fit_times: bool):
    rates = dict(zip(KINDS, np.exp(x[:7]), strict=True))
    low = float(1 / (1 + np.exp(-x[7])))
    side2 = float(np.exp(x[8]))
    times = _times(x[9:13]) if fit_times else base["profiles"]["trapezoid"]["times_s"]
    if times is None:
        return None, (rates, low, side2), times
    sc = parse_scenario(scenario_with(base, rates, low, times, side2))
    spec = compile_spec(sc)
    res = run_policy(spec, "ngnc", state=initial_state(spec), progress=False)
    s = res.summary()
    return s, (rates, low, side2), times


def update_in_place(path: Path, data: dict) -> None:
    """Rewrite the trapezoid's values and every demand's rate_veh_s in ``path``, keeping its comments."""
    text = path.read_text()
    vals = ", ".join(f"{v:g}" for v in data["profiles"]["trapezoid"]["values"])
    text, n = re.subn(
        r"(\[profiles\.trapezoid\]\ntimes_s = \[[^\]]*\]\s*\nvalues = )\[[^\]]*\]", rf"\g<1>[{vals}]", text, count=1
    )
    assert n == 1, "no [profiles.trapezoid] values line"
    times = ", ".join(f"{t:g}" for t in data["profiles"]["trapezoid"]["times_s"])
    text = re.sub(r"(\[profiles\.trapezoid\]\ntimes_s = )\[[^\]]*\]", rf"\g<1>[{times}]", text, count=1)
    rates = iter(d["rate_veh_s"] for d in data["demand"])
    text, n = re.subn(r"(?m)^rate_veh_s = [0-9.eE+-]+", lambda m: f"rate_veh_s = {next(rates):g}", text)
    assert n == len(data["demand"]), "rate_veh_s lines do not match the demand entries"
    path.write_text(text)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "paper.toml"))
    ap.add_argument("--iters", type=int, default=400, help="model runs per Nelder-Mead search")
    ap.add_argument("--restarts", type=int, default=1, help="searches, each from the best point so far")
    ap.add_argument("--fit-times", action="store_true", help="also move the corners of the trapezoid")
    out = ap.add_mutually_exclusive_group()
    out.add_argument("--write", metavar="OUT.toml", help="write the scenario with the fitted demand here")
    out.add_argument("--update", action="store_true", help="rewrite --scenario's demand numbers in place")
    args = ap.parse_args()
    base = scenario_to_dict(load_scenario(args.scenario))
    table2 = base["meta"].get("paper_table2_flows", "M+F")
    flow_key = "avg_completion_flow" if table2 == "M+F" else "avg_internal_completion_flow"
    rate0 = {od_kind(d["origin"], d["destination"]): d["rate_veh_s"] for d in base["demand"] if d["origin"] != "SR2"}
    r2 = {od_kind(d["origin"], d["destination"]): d["rate_veh_s"] for d in base["demand"] if d["origin"] == "SR2"}
    side0 = r2["ii"] / rate0["ii"]
    low0 = base["profiles"]["trapezoid"]["values"][0]
    x0 = [np.log(rate0[k]) for k in KINDS] + [np.log(low0 / (1 - low0)), np.log(side0)]
    x0 = np.array(x0 + ([0.0] * 4 if args.fit_times else []))

    def loss(x):
        s, _, _ = evaluate(base, x, args.fit_times)
        if s is None:
            return 10.0
        acc, flw = s["avg_accumulation"], s[flow_key]
        e3 = sum(((acc[k] - v) / v) ** 2 for k, v in TABLE3.items())
        e2 = sum(((flw[k] - v) / v) ** 2 for k, v in TABLE2.items())
        # prefer a network that has recovered by the end (the peak of Fig. 9 dissolves)
        final = s["final_accumulation"]
        rec = sum(max(final[k] / TABLE3[k] - 1.0, 0.0) ** 2 for k in TABLE3)
        return e3 + 0.5 * e2 + 0.2 * rec

    best = None
    for _ in range(args.restarts):  # Nelder-Mead restarted from its best point with a fresh simplex
        res = minimize(loss, x0, method="Nelder-Mead", options={"maxfev": args.iters, "xatol": 1e-3, "fatol": 1e-6})
        if best is None or res.fun < best.fun:
            best = res
        x0 = best.x
    s, (rates, low, side2), times = evaluate(base, best.x, args.fit_times)
    print(
        f"loss {best.fun:.5f} after {best.nfev} runs; off-peak level {low:.4f}; SR2 factor {side2:.4f}; "
        f"times {[float(t) for t in times]}"
    )
    for k in KINDS:
        print(f"  {k:5s} {rates[k]:.4f} veh/s")
    for key, table in (("avg_accumulation", TABLE3), (flow_key, TABLE2)):
        for k, v in table.items():
            ours = s[key][k]
            print(f"  {key} {k}: ours {ours:.4g}, paper {v:.4g} ({(ours - v) / v:+.1%})")
    data = scenario_with(base, rates, low, times, side2)
    if args.update:
        update_in_place(Path(args.scenario), data)
        print(f"updated {args.scenario}")
    elif args.write:
        import tomli_w

        b = base["behaviour"]
        mu_key = "logit_mu_per_s" if "logit_mu_per_s" in b else "logit_mu_per_min"
        head = (
            f"# {Path(args.scenario).name} read with travel times {b.get('travel_time', 'instantaneous')}, "
            f"mu per {mu_key.rsplit('_', 1)[1]}, Table II's region columns as {table2}:\n"
            f"# its demand refitted to the NGNC rows of Tables II and III with\n"
            f"#   python scripts/fit_paper_demand.py --scenario {Path(args.scenario).name} "
            f"--iters {args.iters} --restarts {args.restarts}{' --fit-times' if args.fit_times else ''} "
            f"--write {Path(args.write).name}\n"
            f"# (loss {best.fun:.5f}; scenarios/paper.toml explains every other value)\n\n"
        )
        Path(args.write).write_text(head + tomli_w.dumps(data))
        print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
