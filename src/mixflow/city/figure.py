"""``OUT.regions.png``: an imported network with its regions, expressways, ramps and boundaries coloured."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mixflow.city.network import MOTORWAY, RAMP, STREET

__all__ = ["regions_figure"]


def regions_figure(res, path: Path) -> Path:
    """Each street in its region's colour (grey: left out), the motorway black, the ramps red, the boundaries'
    approach edges thick; written to ``path``."""
    from matplotlib.collections import LineCollection

    from mixflow.plotting import pyplot, save_figure

    net, part = res.net, res.part
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 7), layout="constrained")
    seg = np.stack([net.node_xy[net.from_node], net.node_xy[net.to_node]], axis=1)
    cmap = plt.get_cmap("tab10" if part.k <= 10 else "tab20")
    streets = net.kind == STREET
    for r in range(part.k):
        sel = streets & (part.region == r)
        ax.add_collection(LineCollection(seg[sel], colors=[cmap(r % cmap.N)], lw=0.8, label=part.names[r]))
    out = streets & (part.region < 0)
    if out.any():
        ax.add_collection(LineCollection(seg[out], colors="0.75", lw=0.6, label="left out"))
    bnd = sorted({i for es in part.boundaries.values() for i in es})
    if bnd:
        ax.add_collection(LineCollection(seg[bnd], colors="k", lw=2.5, label="boundary approaches"))
    ax.add_collection(LineCollection(seg[net.kind == MOTORWAY], colors="k", lw=1.8, label="motorway"))
    ax.add_collection(LineCollection(seg[net.kind == RAMP], colors="tab:red", lw=1.5, label="ramps"))
    for e, d in zip(res.exps, res.data["expressways"], strict=True):
        a = net.node_xy[net.from_node[e.edges[0]]]
        ax.annotate(d["name"], a, fontsize=8, color="k", xytext=(3, 3), textcoords="offset points")
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set(title=f"{res.data['meta']['name']}: {part.k} regions", xlabel="x (m)", ylabel="y (m)")
    ax.text(0.0, 1.0, part.method, transform=ax.transAxes, fontsize=7, va="bottom")
    ax.legend(fontsize=7, loc="best")
    save_figure(fig, path)
    return Path(path)
