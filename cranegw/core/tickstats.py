"""Tick timing statistics: lateness against the deadline, compute time, missed ticks (plain code).

The daemon's statistics cover its whole run in constant memory and answer in constant time: a
histogram with logarithmic buckets 1 % wide (from 1 µs to 100 s) per quantity, plus exact maxima. So a
`status` request costs the same after a week as after a second, and percentiles are within 1 %.
`percentiles()` gives exact nearest-rank figures of a finished sample set (replay, benchmarks).
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Sequence

_FLOOR_S = 1e-6
_GROWTH = 1.01
_BUCKETS = math.ceil(math.log(100.0 / _FLOOR_S) / math.log(_GROWTH)) + 2
_LOG_GROWTH = math.log(_GROWTH)


class _Histogram:
    __slots__ = ("count", "counts", "max")

    def __init__(self) -> None:
        self.counts = array("q", bytes(8 * _BUCKETS))
        self.count = 0
        self.max = 0.0

    def add(self, value_s: float) -> None:
        i = 0 if value_s <= _FLOOR_S else min(_BUCKETS - 1, 1 + int(math.log(value_s / _FLOOR_S) / _LOG_GROWTH))
        self.counts[i] += 1
        self.count += 1
        if value_s > self.max:
            self.max = value_s

    def quantile(self, q: float) -> float:
        """The upper edge of the bucket holding the nearest-rank q-quantile (s); NaN when empty."""
        if not self.count:
            return math.nan
        rank = max(1, math.ceil(q * self.count))
        seen = 0
        for i, n in enumerate(self.counts):
            seen += n
            if seen >= rank:
                return min(self.max, _FLOOR_S * _GROWTH**i)
        return self.max


class TickStats:
    """Lateness and compute time (s) of every tick of a run, and the ticks missed."""

    def __init__(self) -> None:
        self.lateness = _Histogram()
        self.compute = _Histogram()
        self.ticks = 0
        self.missed = 0

    def add(self, lateness_s: float, compute_s: float, missed: int = 0) -> None:
        self.ticks += 1
        self.missed += missed
        self.lateness.add(lateness_s)
        self.compute.add(compute_s)

    def summary(self) -> dict[str, float | int]:
        out: dict[str, float | int] = {"ticks": self.ticks, "missed": self.missed}
        for name, h in (("lateness", self.lateness), ("compute", self.compute)):
            out[f"{name}_p50_ms"] = h.quantile(0.50) * 1e3
            out[f"{name}_p99_ms"] = h.quantile(0.99) * 1e3
            out[f"{name}_max_ms"] = h.max * 1e3 if h.count else math.nan
        return out


def percentiles(values: Sequence[float]) -> dict[str, float]:
    """Exact p50, p99 and max of the samples (nearest-rank); NaN when there are none."""
    if not values:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan}
    s = sorted(values)
    n = len(s)
    return {"p50": s[min(n - 1, math.ceil(0.50 * n) - 1)], "p99": s[min(n - 1, math.ceil(0.99 * n) - 1)], "max": s[-1]}
