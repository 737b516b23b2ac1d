"""Demand of the calibration experiments (Section III-C, Fig. 5): peaks that form and dissolve.

Three loading scenarios, each a piecewise-linear total demand rate (veh/s) over time, are run with
several shares ``s`` of expressway-bound demand (ETV).  An ATV (arterial travel vehicle) goes from a
random point of an arterial edge to a random point of another; an ETV from a random arterial point to
the end of one of the four expressway carriageways (chosen uniformly), which it reaches through an
on-ramp of SUMO's choosing (the fastest at its insertion).

Trips are drawn with ``numpy.random.Generator`` from a seed per loading scenario (recorded in every
run's result).  All shares ``s``
of one scenario use the same draws (common random numbers): the same departure times, origins and
destinations, and vehicle ``i`` is an ETV when its uniform draw ``u_i < s``; so the runs of one
scenario differ only by the share.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["LoadingScenario", "LOADING_SCENARIOS", "QUICK_SCALE", "Trip", "draw_trips", "trips_xml", "expected_count"]


@dataclass(frozen=True)
class LoadingScenario:
    """A demand profile: total rate ``rates_veh_s`` at ``times_s`` (linear in between, 0 after)."""

    name: str
    times_s: tuple[float, ...]
    rates_veh_s: tuple[float, ...]
    description: str = ""

    def scaled(self, rate_factor: float, time_factor: float) -> LoadingScenario:
        return LoadingScenario(
            self.name,
            tuple(t * time_factor for t in self.times_s),
            tuple(r * rate_factor for r in self.rates_veh_s),
            self.description,
        )

    @property
    def end_s(self) -> float:
        return float(self.times_s[-1])

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "times_s": list(self.times_s),
            "rates_veh_s": list(self.rates_veh_s),
            "expected_vehicles": expected_count(self),
            "description": self.description,
        }


# chosen (Fig. 5 gives shapes, not numbers): three peaks over a light base load of 1 veh/s, of
# different height and length, around the most the grid completes (G tops out near 5 veh/s in
# SUMO micro): one below it, a short one well above it, and a long one at it.
LOADING_SCENARIOS: tuple[LoadingScenario, ...] = (
    LoadingScenario(
        "L1", (0, 600, 1800, 3000, 4200, 4800), (1.0, 1.0, 4.0, 4.0, 1.0, 1.0),
        "trapezoid: plateau 4.0 veh/s for 20 min (12000 vehicles)",
    ),
    LoadingScenario(
        "L2", (0, 600, 3000, 5400, 6000), (1.0, 1.0, 7.0, 1.0, 1.0),
        "triangle: peak 7.0 veh/s at 50 min (20400 vehicles)",
    ),
    LoadingScenario(
        "L3", (0, 600, 1800, 3600, 4800, 5400), (1.0, 1.0, 5.5, 5.5, 1.0, 1.0),
        "trapezoid: plateau 5.5 veh/s for 30 min (18900 vehicles)",
    ),
)  # fmt: skip

QUICK_SCALE = (0.95, 0.5)  # quick mode: rates x 0.95, times x 0.5 (SUMO mesoscopic)


def expected_count(sc: LoadingScenario) -> int:
    """Integral of the piecewise-linear rate: the number of vehicles drawn."""
    t = np.asarray(sc.times_s, float)
    r = np.asarray(sc.rates_veh_s, float)
    return int(round(float(np.sum((r[1:] + r[:-1]) / 2.0 * np.diff(t)))))


@dataclass(frozen=True)
class Trip:
    id: str
    kind: str  # "atv" | "etv"
    depart_s: float
    from_edge: str
    depart_pos_m: float
    to_edge: str
    arrival_pos_m: float | str


def _departure_times(sc: LoadingScenario, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` departure times of the inhomogeneous Poisson process with rate ``sc`` (given its count)."""
    t = np.asarray(sc.times_s, float)
    r = np.asarray(sc.rates_veh_s, float)
    fine = np.linspace(t[0], t[-1], int(max(2, (t[-1] - t[0]) + 1)))
    lam = np.interp(fine, t, r)
    cum = np.concatenate([[0.0], np.cumsum((lam[1:] + lam[:-1]) / 2.0 * np.diff(fine))])
    u = np.sort(rng.uniform(0.0, cum[-1], size=n))
    return np.interp(u, cum, fine)


def draw_trips(
    sc: LoadingScenario,
    share: float,
    seed: int | list[int],
    arterial_edges: list[tuple[str, float]],
    exits: list[str],
) -> list[Trip]:
    """Draw the trips of scenario ``sc`` at ETV share ``share`` (common random numbers across shares).

    ``arterial_edges`` lists (edge id, length m); origins and ATV destinations are uniform over the
    arterial lane-kilometres, so a trip starts at a uniformly random point of the arterial network
    (the "random point within subregion i" of Section III-B).
    """
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"share {share} outside [0, 1]")
    rng = np.random.default_rng(seed)
    n = expected_count(sc)
    ids = [e for e, _ in arterial_edges]
    lengths = np.array([length for _, length in arterial_edges], float)
    p = lengths / lengths.sum()
    times = _departure_times(sc, n, rng)
    o = rng.choice(len(ids), size=n, p=p)
    d = rng.choice(len(ids), size=n, p=p)
    for _ in range(100):  # a trip ends on another edge than it starts on
        same = d == o
        if not same.any():
            break
        d[same] = rng.choice(len(ids), size=int(same.sum()), p=p)
    fo = rng.uniform(0.05, 0.95, size=n)
    fd = rng.uniform(0.05, 0.95, size=n)
    x = rng.integers(0, len(exits), size=n)
    u = rng.uniform(0.0, 1.0, size=n)
    trips = []
    for i in range(n):
        etv = bool(u[i] < share)
        oe = ids[o[i]]
        trips.append(
            Trip(
                id=f"{'etv' if etv else 'atv'}{i}",
                kind="etv" if etv else "atv",
                depart_s=round(float(times[i]), 2),
                from_edge=oe,
                depart_pos_m=round(float(fo[i] * lengths[o[i]]), 2),
                to_edge=exits[x[i]] if etv else ids[d[i]],
                arrival_pos_m="max" if etv else round(float(fd[i] * lengths[d[i]]), 2),
            )
        )
    return trips


VTYPES = """    <vType id="atv" vClass="custom1" length="5.0" minGap="2.5" accel="2.6" decel="4.5" sigma="0.5"
           maxSpeed="33.33" speedFactor="1.0" speedDev="0.1" guiShape="passenger"/>
    <vType id="etv" vClass="custom2" length="5.0" minGap="2.5" accel="2.6" decel="4.5" sigma="0.5"
           maxSpeed="33.33" speedFactor="1.0" speedDev="0.1" guiShape="passenger" color="1,0,0"/>
"""


def trips_xml(trips: list[Trip]) -> str:
    """The SUMO routes file: two identical vehicle types that differ only in their permissions.

    ATVs are ``custom1`` (not allowed on ramps and expressways, so they stay on the arterial grid);
    ETVs are ``custom2`` (allowed on on-ramps and expressways, not on off-ramps).
    """
    out = ["<routes>", VTYPES]
    for t in trips:
        out.append(
            f'    <trip id={quoteattr(t.id)} type="{t.kind}" depart="{t.depart_s:.2f}" from={quoteattr(t.from_edge)} '
            f'to={quoteattr(t.to_edge)} departPos="{t.depart_pos_m}" arrivalPos="{t.arrival_pos_m}" '
            f'departLane="best" departSpeed="0"/>'
        )
    out.append("</routes>\n")
    return "\n".join(out)
