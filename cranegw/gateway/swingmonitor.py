"""Sway supervision: whether a move may start with the load swinging, and the growing-oscillation monitor.

- `start_refusal`: an automatic move is refused while the measured swing magnitude exceeds
  `planner.start_swing_limit_deg` (SIMOCRANE's E62); a planner that damps the measured swing may be configured
  to start anyway (`planner.start_with_swing`, sun-fang-measured only).
- `GrowingSwing`: the deviation of the measured swing from the planner's (the magnitude over the axes) has a peak
  in every pendulum period 2π·√(l/g); when that peak grows for `planner.growing_swing_periods` periods in a
  row, above `planner.growing_swing_floor_deg`, the oscillation is growing beyond the plan (a resonance the
  plan does not know, a wrong rope length, a loop that excites the load) and the gateway makes a controlled
  stop. Time is passed in (s).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

from cranegw.config import Config


def start_refusal(cfg: Config, swing_rad: float | None, damps_measured_swing: bool) -> str | None:
    """Why an automatic move must not start with the measured swing magnitude `swing_rad` (None: no swing
    sensor), or None."""
    p = cfg.planner
    limit = p.start_swing_limit_deg
    if limit is None or swing_rad is None or (p.start_with_swing and damps_measured_swing):
        return None
    if math.degrees(swing_rad) > limit:
        return (f"the load swings {math.degrees(swing_rad):.2f}° (planner.start_swing_limit_deg = {limit:g}°): "
                "let it settle, or stop it with a controlled stop")
    return None


class GrowingSwing:
    """The growing-oscillation monitor, fed the measured and planned swing of each axis every tick."""

    def __init__(self, cfg: Config):
        p = cfg.planner
        self.periods = p.growing_swing_periods
        self.floor = math.radians(p.growing_swing_floor_deg)
        self.gravity = cfg.crane.gravity_m_s2
        self.period_s = 0.0
        self.reset()

    @property
    def enabled(self) -> bool:
        return self.periods is not None

    def reset(self, now: float | None = None) -> None:
        self._window_start = now
        self._peak = 0.0
        self._peaks: list[float] = []

    def update(self, now: float, measured: Sequence[float], planned: Sequence[float], rope_length_m: float
               ) -> str | None:
        """One tick, with the rope as long as `rope_length_m` (m); the reason for a controlled stop once the
        deviation has grown for the configured number of periods, else None (the monitor then starts over)."""
        self.period_s = 2.0 * math.pi * math.sqrt(rope_length_m / self.gravity)
        if self._window_start is None:
            self._window_start = now
        deviation = math.hypot(*(m - p for m, p in zip(measured, planned, strict=True)))
        self._peak = max(self._peak, deviation)
        if now - self._window_start < self.period_s:
            return None
        peaks = self._peaks
        peaks.append(self._peak)
        self._window_start, self._peak = now, 0.0
        grown = 0
        for before, after in itertools.pairwise(peaks):
            grown = grown + 1 if after > before and after > self.floor else 0
        del peaks[:-(self.periods + 1)]
        if grown >= self.periods:
            history = ", ".join(f"{math.degrees(x):.2f}°" for x in peaks)
            self.reset(now)
            return (f"growing oscillation: the swing's deviation from the plan grew for {grown} pendulum periods "
                    f"in a row ({history}; period {self.period_s:.2f} s)")
        return None
