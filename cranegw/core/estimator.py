"""State estimation from the sensor samples: trolley velocity from quantised positions, swing angle and rate.

With a quantised encoder a bare difference jumps by one count per period (2 mm/s at 10 µm and 5 ms).
Two estimators of the trolley velocity are selectable (`controller.velocity_estimator`): the filtered
difference of the paper's experiment (`RateEstimator`) and a kinematic observer driven by the planned
acceleration (`VelocityObserver`), which smooths a count step ten times more at the same lag during a
move. `SwingAngleFusion` blends the quantised swing angle with the integral of the swing rate.
"""

from __future__ import annotations

import math


class RateEstimator:
    """The rate of a sampled signal: backward difference through a first-order low-pass.

    `time_constant_s` trades the quantisation noise against lag. Time constant 0 gives the bare difference.
    """

    def __init__(self, time_constant_s: float):
        self.time_constant = time_constant_s
        self.value = 0.0
        self.rate = 0.0
        self._t: float | None = None

    def reset(self, t: float, value: float) -> None:
        self._t, self.value, self.rate = t, value, 0.0

    def update(self, t: float, value: float, acceleration: float = 0.0) -> float:
        """Feed the sample taken at t; returns the rate estimate (units of value per second).
        `acceleration` is ignored (the signature of `VelocityObserver.update`)."""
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


class VelocityObserver:
    """Trolley position and velocity from encoder samples and the acceleration the trolley was commanded.

    A kinematic observer (predict with ẍ held over the period, correct with the encoder), its error
    dynamics a double pole at e^(−ω·h): gains l1 = 1 − p², l2 = (1 − p)²/h with p = e^(−ω·h). The planned
    acceleration carries the move, so a low bandwidth ω does not lag it; a one-count step of the encoder
    (10 µm) moves the estimate by at most about 0.4·ω·10 µm per second (75 µm/s at 20 rad/s) instead of the
    filtered difference's 0.8 mm/s.
    """

    def __init__(self, bandwidth_rad_s: float):
        if not bandwidth_rad_s > 0.0:
            raise ValueError(f"observer bandwidth must be positive, got {bandwidth_rad_s!r}")
        self.bandwidth = bandwidth_rad_s
        self.position = 0.0
        self.rate = 0.0
        self._t: float | None = None

    def reset(self, t: float, position: float) -> None:
        self._t, self.position, self.rate = t, position, 0.0

    def update(self, t: float, position: float, acceleration: float = 0.0) -> float:
        """Feed the encoder position (m) sampled at t (s) and the acceleration (m/s²) held since the last
        sample; returns the velocity estimate (m/s)."""
        if self._t is None:
            self.reset(t, position)
            return self.rate
        h = t - self._t
        if h <= 0.0:
            return self.rate
        p = math.exp(-self.bandwidth * h)
        predicted = self.position + h * (self.rate + 0.5 * h * acceleration)
        rate = self.rate + h * acceleration
        residual = position - predicted
        self.position = predicted + (1.0 - p * p) * residual
        self.rate = rate + (1.0 - p) ** 2 / h * residual
        self._t = t
        return self.rate


class SwingAngleFusion:
    """The swing angle from the quantised angle sensor and the integral of the swing rate (a complementary
    filter): θ̂ follows ∫θ̇ at high frequency and the angle sensor below 1/(2π·τ).

    The swing angle quantum (0.01° in the simulated sensor) is a step of λ·0.01° = 1.4 mm/s in the
    planned velocity of `sun-fang-measured` at λ = 8; the rate channel resolves 1e-4 rad/s. Time
    constant 0 passes the measured angle through unchanged.
    """

    def __init__(self, time_constant_s: float):
        self.time_constant = time_constant_s
        self.angle = 0.0
        self._rate = 0.0
        self._t: float | None = None

    def reset(self, t: float, angle: float, rate: float = 0.0) -> None:
        self._t, self.angle, self._rate = t, angle, rate

    def update(self, t: float, angle: float, rate: float) -> float:
        """Feed the angle (rad) and rate (rad/s) sampled at t (s); returns the fused angle (rad)."""
        if self.time_constant <= 0.0 or self._t is None:
            self.reset(t, angle, rate)
            return self.angle
        h = t - self._t
        if h <= 0.0:
            return self.angle
        predicted = self.angle + 0.5 * (rate + self._rate) * h
        self.angle = predicted + (angle - predicted) * (1.0 - math.exp(-h / self.time_constant))
        self._t, self._rate = t, rate
        return self.angle
