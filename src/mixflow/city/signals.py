"""The imported network with the traffic lights perimeter gates and ramp meters need: ``OUT.net.xml.gz``.

A **gate** of boundary a -> b stands at the junction where each of its approach edges ends (the cars turning
there into region b are the ones it holds); a **meter** at the junction where an on-ramp is fed by the
streets. Where such a junction has no traffic light, netconvert adds one (``--tls.set``) with its default
program; nothing else is asked of it. The network then differs from the original by those lights, listed in
the layout (``signals``), and by the junction shapes netconvert recomputes around them: the edges whose length
changed by that are listed too, with their lengths before and after.
"""

from __future__ import annotations

from pathlib import Path

from mixflow.city.network import CityError

__all__ = ["signal_junctions", "add_signals"]


def signal_junctions(res) -> dict[str, list[str]]:
    """{"gates": junctions at the boundaries' approaches, "meters": junctions feeding the on-ramps} (SUMO ids)."""
    net, part = res.net, res.part
    gates = sorted({net.nodes[net.to_node[i]] for es in part.boundaries.values() for i in es})
    at = net.index
    meters = set()
    for r in res.layout["ramps"]:
        if r["kind"] != "on":
            continue
        fed = {at[e] for e in r["street_edges"]}
        for e in r["ramp_edges"]:
            i = at[e]
            if any(j in fed for j in net.pred[i]):
                meters.add(net.nodes[net.from_node[i]])
    return {"gates": gates, "meters": sorted(meters)}


def add_signals(res, out: Path, timeout_s: float = 300.0) -> dict:
    """Write ``out`` (``.net.xml.gz``): the network with a traffic light at every gate and meter junction that has
    none; what was added and what changed (see the module). :class:`CityError` where netconvert fails."""
    import subprocess

    import sumolib

    import mixflow.sumo_tools as st

    try:
        tools = st.find_sumo()
    except st.SumoMissing as exc:
        raise CityError(
            f"{res.net.path}: adding the gates' and meters' traffic lights needs netconvert: {exc}"
        ) from None
    want = signal_junctions(res)
    have = res.net.signalised
    new = sorted({n for ns in want.values() for n in ns} - set(have))
    before = {e.getID(): e.getLength() for e in sumolib.net.readNet(res.net.path).getEdges()}
    changed: dict[str, list[float]] = {}

    def only_the_lights(tmp: Path) -> None:
        after = sumolib.net.readNet(str(tmp))
        changed.update({e.getID(): [round(before[e.getID()], 2), round(e.getLength(), 2)] for e in after.getEdges()
                        if e.getID() in before and abs(e.getLength() - before[e.getID()]) > 0.01})  # fmt: skip
        lights = {n.getID() for n in after.getNodes() if n.getType() == "traffic_light"}
        missing = [n for n in new if n not in lights]
        if missing or set(before) != {e.getID() for e in after.getEdges()}:
            raise CityError(f"{res.net.path}: netconvert changed more than the traffic lights (junctions without "
                            f"one: {missing[:3]}, or edges added or removed)")  # fmt: skip

    args = ["-s", str(Path(res.net.path).resolve()), "--no-warnings", "true"]
    if new:
        args += ["--tls.set", ",".join(new)]
    out = Path(out)
    try:
        st.run_netconvert(tools, args, out, timeout_s=timeout_s, check=only_the_lights)
    except subprocess.TimeoutExpired:
        raise CityError(f"{res.net.path}: netconvert did not add the traffic lights within {timeout_s:g} s") from None
    except RuntimeError as exc:
        tail = str(exc)[-300:].strip().replace("\n", " | ")
        raise CityError(f"{res.net.path}: netconvert could not add the traffic lights: {tail}") from None
    return {"network": out.name, "added": new, "gates": want["gates"], "meters": want["meters"],
            "already_signalised": sorted(set(have) & {n for ns in want.values() for n in ns}),
            "edge_lengths_changed_m": changed}  # fmt: skip
