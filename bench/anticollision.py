"""The cost of the anticollision supervision per tick (docs/ZONES.md): `Anticollision.update` over N zones.

    .venv/bin/python -m bench.anticollision

The room runs once per active tick on a crane with zones, before the control law's update; a crane without zones
pays the gateway's one test of its zone set. For N = 1, 2, 4, 10 and 32 zones (two-axis boxes, the load clear of
all of them, the worst case: no early return), the median over 7 rounds of 20 000 calls; the cost per zone is the
slope between 1 and 32 zones. Goal: at most 3 µs per zone (a few µs per zone).
"""

from __future__ import annotations

import statistics
import sys
import timeit

from cranegw.core.zones import Zone, ZoneSet
from cranegw.gateway.anticollision import Anticollision

COUNTS = (1, 2, 4, 10, 32)
CALLS = 20_000
ROUNDS = 7
GOAL_US_PER_ZONE = 3.0


def update_us(count: int) -> float:
    """The median time (µs) of one update over `count` zones."""
    zones = ZoneSet([Zone(f"z{i}", (1.0 + i, 1.2 + i), (0.5, 0.9), 1.0, 0.1) for i in range(count)])
    room = Anticollision(zones, 0.01, 2.0)
    call = lambda: room.update(0.0, (0.3, 0.2), 1.2, (0.01, 0.02), False)  # noqa: E731
    return statistics.median(timeit.repeat(call, number=CALLS, repeat=ROUNDS)) / CALLS * 1e6


def main() -> int:
    empty = ZoneSet(())
    test_us = statistics.median(timeit.repeat(lambda: bool(empty), number=CALLS, repeat=ROUNDS)) / CALLS * 1e6
    print("| zones | `Anticollision.update`, µs |")
    print("|---|---|")
    figures = {}
    for count in COUNTS:
        figures[count] = update_us(count)
        print(f"| {count} | {figures[count]:.2f} |")
    per_zone = (figures[COUNTS[-1]] - figures[COUNTS[0]]) / (COUNTS[-1] - COUNTS[0])
    met = per_zone <= GOAL_US_PER_ZONE
    print(f"\nper zone: {per_zone:.3f} µs (goal ≤ {GOAL_US_PER_ZONE:g} µs): {'met' if met else 'MISSED'}")
    print(f"a crane without zones: the gateway's test of its empty zone set, {test_us:.3f} µs per tick")
    print("\ncommand: python -m bench.anticollision")
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())
