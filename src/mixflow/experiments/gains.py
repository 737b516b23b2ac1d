"""A policy's gain over a baseline across seeds: the paired difference and its 95% confidence interval.

In SUMO each seed is a different draw of trips and of the simulation's randomness, and a policy and its
baseline run on the same seed see the same trips: the comparison is paired. For seeds s = 1..n with the
baseline's TTS b_s and the policy's p_s, the differences d_s = p_s - b_s have mean d and standard
deviation s_d; the interval is d +- t_{0.975, n-1} s_d / sqrt(n) (Student's t, the seeds taken as
independent draws), and the relative gain is d / mean(b) with that interval divided the same way (the
baseline's mean taken as known, a first-order reading). Pure Python: no SciPy needed.
"""

from __future__ import annotations

import math
import statistics
from dataclasses import dataclass

__all__ = ["PairedGain", "paired_gain", "t_quantile_975"]

# t_{0.975, df} for df = 1 .. 30 (to 4 decimals; beyond, the Cornish-Fisher expansion below)
_T975 = (
    12.7062, 4.3027, 3.1824, 2.7764, 2.5706, 2.4469, 2.3646, 2.3060, 2.2622, 2.2281,
    2.2010, 2.1788, 2.1604, 2.1448, 2.1314, 2.1199, 2.1098, 2.1009, 2.0930, 2.0860,
    2.0796, 2.0739, 2.0687, 2.0639, 2.0595, 2.0555, 2.0518, 2.0484, 2.0452, 2.0423,
)  # fmt: skip


def t_quantile_975(df: int) -> float:
    """Student's t quantile at 0.975 with ``df`` degrees of freedom (the two-sided 95% bound)."""
    if df < 1:
        raise ValueError("a t quantile needs at least 1 degree of freedom")
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


@dataclass(frozen=True)
class PairedGain:
    """The policy against the baseline over ``n`` paired seeds (values in the unit given, e.g. veh h)."""

    n: int
    baseline_mean: float
    policy_mean: float
    diff_mean: float  # mean of policy - baseline
    diff_low: float  # its 95% interval (NaN below 2 seeds)
    diff_high: float

    @property
    def pct(self) -> float:
        return 100.0 * self.diff_mean / self.baseline_mean

    @property
    def pct_low(self) -> float:
        return 100.0 * self.diff_low / self.baseline_mean

    @property
    def pct_high(self) -> float:
        return 100.0 * self.diff_high / self.baseline_mean

    @property
    def resolved(self) -> bool:
        """The interval excludes 0: the gain (or loss) is not the seeds' noise at this level."""
        return self.n >= 2 and (self.diff_high < 0 or self.diff_low > 0)

    def text(self) -> str:
        """ "-12.3% (-18.1 .. -6.5)" (relative to the baseline's mean; no interval below 2 seeds)."""
        if self.n < 2:
            return f"{self.pct:+.1f}% (1 seed)"
        return f"{self.pct:+.1f}% ({self.pct_low:+.1f} .. {self.pct_high:+.1f})"


def paired_gain(baseline: dict, policy: dict) -> PairedGain:
    """The paired gain over the seeds both ``{seed: value}`` dicts have (a ValueError if none)."""
    seeds = sorted(set(baseline) & set(policy))
    if not seeds:
        raise ValueError("no seed in common between the policy and its baseline")
    b = [float(baseline[s]) for s in seeds]
    d = [float(policy[s]) - float(baseline[s]) for s in seeds]
    n = len(seeds)
    mean_d = statistics.fmean(d)
    if n >= 2:
        half = t_quantile_975(n - 1) * statistics.stdev(d) / math.sqrt(n)
        low, high = mean_d - half, mean_d + half
    else:
        low = high = float("nan")
    return PairedGain(n, statistics.fmean(b), statistics.fmean(b) + mean_d, mean_d, low, high)
