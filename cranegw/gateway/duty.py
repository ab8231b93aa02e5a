"""The crane's duty after ISO 4301-1, from the gateway's state changes: operating hours (the drives enabled:
HOLDING or MOVING) and move cycles (moves that ended at rest, MOVING → HOLDING). Times are the gateway's
clock (s), passed in; the totals carry over from a saved `as_dict` (a restart starts DISABLED)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

ENABLED = frozenset({"HOLDING", "MOVING"})


class DutyCounters:
    """Operating time and move cycles, fed `on_state(now, old, new)` with the gateway's state names."""

    def __init__(self, operating_s: float = 0.0, move_cycles: int = 0):
        self.operating_s = operating_s
        self.move_cycles = move_cycles
        self._enabled_since: float | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DutyCounters:
        """The totals `as_dict` saved; ValueError when they are not."""
        hours, cycles = data.get("operating_hours"), data.get("move_cycles")
        if not isinstance(hours, (int, float)) or isinstance(hours, bool) or not 0.0 <= hours < 1e7 \
                or not isinstance(cycles, int) or isinstance(cycles, bool) or cycles < 0:
            raise ValueError(f"duty counters: expected operating_hours ≥ 0 and move_cycles ≥ 0, got {dict(data)!r}")
        return cls(float(hours) * 3600.0, cycles)

    def on_state(self, now: float, old: str, new: str) -> None:
        if new in ENABLED and self._enabled_since is None:
            self._enabled_since = now
        elif new not in ENABLED and self._enabled_since is not None:
            self.operating_s += max(0.0, now - self._enabled_since)
            self._enabled_since = None
        if old == "MOVING" and new == "HOLDING":
            self.move_cycles += 1

    def operating_hours(self, now: float) -> float:
        """Hours enabled in all, the running stretch up to `now` included."""
        running = max(0.0, now - self._enabled_since) if self._enabled_since is not None else 0.0
        return (self.operating_s + running) / 3600.0

    def as_dict(self, now: float) -> dict[str, Any]:
        return {"operating_hours": self.operating_hours(now), "move_cycles": self.move_cycles}
