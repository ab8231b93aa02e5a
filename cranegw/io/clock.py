"""The daemon's clock, injected: the monotonic clock in real time, a virtual one in lockstep."""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds on this clock."""


class MonotonicClock:
    """CLOCK_MONOTONIC (s): never steps when the wall clock does."""

    def now(self) -> float:
        return time.monotonic()


class VirtualClock:
    """Crane time (s) in lockstep: it moves only when the tick source says so."""

    def __init__(self, t: float = 0.0):
        self.t = t

    def now(self) -> float:
        return self.t

    def set(self, t: float) -> None:
        self.t = t
