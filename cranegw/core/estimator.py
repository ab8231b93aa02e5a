"""State estimation from the sensor samples: trolley velocity and swing rate from quantised positions."""

from __future__ import annotations

import math


class RateEstimator:
    """The rate of a sampled signal: backward difference through a first-order low-pass.

    With a quantised encoder a bare difference jumps by one count per period (2 mm/s at 10 µm and 5 ms),
    which the friction feed-forward tanh(ẋ/ξ) would turn into force chatter; `time_constant_s` trades
    that noise against lag. Time constant 0 gives the bare difference.
    """

    def __init__(self, time_constant_s: float):
        self.time_constant = time_constant_s
        self.value = 0.0
        self.rate = 0.0
        self._t: float | None = None

    def reset(self, t: float, value: float) -> None:
        self._t, self.value, self.rate = t, value, 0.0

    def update(self, t: float, value: float) -> float:
        """Feed the sample taken at t; returns the rate estimate (units of value per second)."""
        if self._t is None:
            self.reset(t, value)
            return self.rate
        dt = t - self._t
        if dt <= 0.0:
            return self.rate
        raw = (value - self.value) / dt
        alpha = 1.0 if self.time_constant <= 0.0 else 1.0 - math.exp(-dt / self.time_constant)
        self.rate += (raw - self.rate) * alpha
        self.value, self._t = value, t
        return self.rate
