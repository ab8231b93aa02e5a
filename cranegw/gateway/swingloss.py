"""The swing-loss mode: a planner on the measured swing carries on without its swing sensor.

When the swing sensor of a `uses_measured_swing` planner falls silent while the drive is enabled, the
gateway does not fault. The swing-elimination part runs on `SwingModel` instead, started from the last
angle and rate the planner used; `daemon.swing_loss_reaction` says what else happens: `stop` brakes
with the anti-sway stop and refuses moves until reset; `fallback` lets the move end and plans the later
ones at most `daemon.swing_loss_speed_m_s`. A reset, once the sensor is back, ends the mode.
"""

from __future__ import annotations

from cranegw.config import Config
from cranegw.core.physics import Pendulum
from cranegw.core.scurve import SCurve

SWING_MODEL_STEP_S = 0.001


class SwingModel:
    """The payload pendulum (4) driven by the planned trolley acceleration, which the position controller
    makes the trolley follow: the stand-in for a lost swing sensor."""

    def __init__(self, rope_length_m: float, gravity_m_s2: float, max_step_s: float = SWING_MODEL_STEP_S):
        self.pendulum = Pendulum(rope_length_m, gravity_m_s2, max_step_s)
        self.t = 0.0

    def start(self, t: float, swing_angle: float, swing_rate: float) -> None:
        self.t = t
        self.pendulum.swing_angle, self.pendulum.swing_rate = swing_angle, swing_rate

    def step(self, t: float, trolley_acceleration: float) -> tuple[float, float]:
        """Advance to t (s) with the trolley acceleration (m/s²) held; returns (θ rad, θ̇ rad/s)."""
        if t > self.t:
            self.pendulum.advance(trolley_acceleration, t - self.t)
            self.t = t
        return self.pendulum.swing_angle, self.pendulum.swing_rate

    @property
    def swing_angle(self) -> float:
        return self.pendulum.swing_angle


class SwingLoss:
    """Whether the swing sensor is lost (until reset), why, and the speed limit of a fallback."""

    def __init__(self, cfg: Config):
        self.reaction = cfg.daemon.swing_loss_reaction
        self.speed_m_s = cfg.daemon.swing_loss_speed_m_s
        self.model = SwingModel(cfg.crane.rope_length_m, cfg.crane.gravity_m_s2)
        self.reason: str | None = None
        self.speed_limit: float | None = None   # kv of the speed-limited law, m/s

    @property
    def active(self) -> bool:
        return self.reason is not None

    def begin(self, t: float, reason: str, swing_angle: float, swing_rate: float) -> None:
        self.model.start(t, swing_angle, swing_rate)
        self.reason = reason

    def slow_curve(self, curve: SCurve) -> SCurve:
        """The S-curve with its velocity bound lowered to the fallback speed (the same ka and ε)."""
        kv = min(self.speed_m_s, curve.velocity_bound_m_s)
        self.speed_limit = kv
        return SCurve.from_bounds(kv, curve.acceleration_bound_m_s2, curve.epsilon)

    def clear(self) -> str | None:
        cleared, self.reason, self.speed_limit = self.reason, None, None
        return cleared
