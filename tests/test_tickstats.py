"""Tick statistics: constant-time percentiles within 1 %, exact maxima, exact offline percentiles."""

import random

import pytest

from cranegw.core.tickstats import TickStats, percentiles


def test_histogram_percentiles_are_within_one_percent_of_exact():
    rng = random.Random(3)
    stats = TickStats()
    lateness = [rng.lognormvariate(-9, 0.8) for _ in range(50_000)]
    for value in lateness:
        stats.add(value, value / 2, 0)
    exact = percentiles(lateness)
    s = stats.summary()
    assert s["ticks"] == 50_000 and s["missed"] == 0
    assert s["lateness_p50_ms"] == pytest.approx(exact["p50"] * 1e3, rel=0.011)
    assert s["lateness_p99_ms"] == pytest.approx(exact["p99"] * 1e3, rel=0.011)
    assert s["lateness_max_ms"] == exact["max"] * 1e3
    assert s["compute_max_ms"] == exact["max"] * 1e3 / 2


def test_memory_and_so_summary_work_do_not_grow_with_the_run():
    stats = TickStats()
    size = len(stats.lateness.counts)
    for _ in range(200_000):
        stats.add(1e-4, 5e-5, 0)
    assert len(stats.lateness.counts) == size and len(stats.compute.counts) == size
    assert stats.summary()["lateness_p99_ms"] == pytest.approx(0.1, rel=0.011)


def test_missed_ticks_and_empty_stats():
    stats = TickStats()
    assert stats.summary()["lateness_p50_ms"] != stats.summary()["lateness_p50_ms"]  # NaN when empty
    stats.add(0.0, 0.0, 3)
    assert stats.summary()["missed"] == 3
    assert percentiles([1.0, 2.0, 3.0]) == {"p50": 2.0, "p99": 3.0, "max": 3.0}
