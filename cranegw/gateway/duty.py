"""The crane's duty after ISO 4301-1, from the gateway's state changes: operating hours (the drives enabled:
HOLDING or MOVING) and move cycles (moves that ended at rest, MOVING → HOLDING); on a crane with a hoist drive,
the load spectrum: the time the drives were enabled, per load class, the load the rope tension's mass as a
fraction of the rated load. Times are the gateway's clock (s), passed in; the totals carry over from a saved
`as_dict` (a restart starts DISABLED)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

ENABLED = frozenset({"HOLDING", "MOVING"})
LOAD_CLASSES = 10       # classes of a tenth of the rated load each; the last one also holds every overload


def load_class(fraction: float) -> int:
    """The class (0 … LOAD_CLASSES − 1) of a load `fraction` of the rated load: class k holds k/10 ≤ fraction <
    (k+1)/10, a slack rope (≤ 0) the first, an overload (≥ 1) the last."""
    return min(LOAD_CLASSES - 1, max(0, math.floor(fraction * LOAD_CLASSES)))


class DutyCounters:
    """Operating time and move cycles, fed `on_state(now, old, new)` with the gateway's state names; the load
    spectrum fed `on_load(duration_s, fraction)` (`measured_load`: a hoist drive; without one nothing is added)."""

    def __init__(self, operating_s: float = 0.0, move_cycles: int = 0, measured_load: bool = False,
                 spectrum_s: list[float] | None = None, cubic_s: float = 0.0):
        self.operating_s = operating_s
        self.move_cycles = move_cycles
        self.measured_load = measured_load
        # a saved spectrum is kept (and saved again) on a crane whose hoist drive is configured away: nothing lost
        self.spectrum_s = list(spectrum_s) if spectrum_s else [0.0] * LOAD_CLASSES if measured_load else []
        self.cubic_s = cubic_s      # Σ fraction³ · duration (s)
        self._enabled_since: float | None = None

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], measured_load: bool = False) -> DutyCounters:
        """The totals `as_dict` saved (a file without a spectrum: an empty one); ValueError when they are not."""
        hours, cycles = data.get("operating_hours"), data.get("move_cycles")
        if not isinstance(hours, (int, float)) or isinstance(hours, bool) or not 0.0 <= hours < 1e7 \
                or not isinstance(cycles, int) or isinstance(cycles, bool) or cycles < 0:
            raise ValueError(f"duty counters: expected operating_hours ≥ 0 and move_cycles ≥ 0, got {dict(data)!r}")
        spectrum_h, cubic_h = data.get("load_spectrum_h") or [], data.get("load_cubic_h", 0.0)
        if not isinstance(spectrum_h, list) or len(spectrum_h) not in (0, LOAD_CLASSES) \
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v >= 0.0
                           for v in [*spectrum_h, cubic_h]):
            raise ValueError(f"duty counters: expected load_spectrum_h, {LOAD_CLASSES} hours ≥ 0, and "
                             f"load_cubic_h ≥ 0, got {dict(data)!r}")
        return cls(float(hours) * 3600.0, cycles, measured_load, [v * 3600.0 for v in spectrum_h],
                   float(cubic_h) * 3600.0)

    def on_state(self, now: float, old: str, new: str) -> None:
        if new in ENABLED and self._enabled_since is None:
            self._enabled_since = now
        elif new not in ENABLED and self._enabled_since is not None:
            self.operating_s += max(0.0, now - self._enabled_since)
            self._enabled_since = None
        if old == "MOVING" and new == "HOLDING":
            self.move_cycles += 1

    def on_load(self, duration_s: float, fraction: float) -> None:
        """`duration_s` (s) enabled with the load at `fraction` of the rated load."""
        if self.measured_load and duration_s > 0.0:
            self.spectrum_s[load_class(fraction)] += duration_s
            self.cubic_s += max(0.0, fraction) ** 3 * duration_s

    def spectrum_factor(self) -> float | None:
        """ISO 4301-1's km, the cubic mean Σ (load fraction)³ · (time fraction), over the time measured; None
        before any (or without a hoist drive)."""
        total = sum(self.spectrum_s)
        return self.cubic_s / total if total > 0.0 else None

    def operating_hours(self, now: float) -> float:
        """Hours enabled in all, the running stretch up to `now` included."""
        running = max(0.0, now - self._enabled_since) if self._enabled_since is not None else 0.0
        return (self.operating_s + running) / 3600.0

    def as_dict(self, now: float) -> dict[str, Any]:
        return {"operating_hours": self.operating_hours(now), "move_cycles": self.move_cycles,
                "load_spectrum_h": [s / 3600.0 for s in self.spectrum_s], "load_cubic_h": self.cubic_s / 3600.0,
                "load_spectrum_factor": self.spectrum_factor()}
