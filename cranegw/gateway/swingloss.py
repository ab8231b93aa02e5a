"""The swing-loss mode: a planner on the measured swing carries on without its swing sensor.

When the swing sensor of a `uses_measured_swing` planner falls silent while the drive is enabled, the
gateway does not fault. The swing-elimination part runs on `SwingModel` instead, started from the last
angles and rates the planner used; `daemon.swing_loss_reaction` says what else happens: `stop` brakes
with the anti-sway stop and refuses moves until reset; `fallback` lets the move end and plans the later
ones at most `daemon.swing_loss_speed_m_s`. A reset, once the sensor is back, ends the mode.
"""

from __future__ import annotations

from collections.abc import Sequence

from cranegw.config import Config, axis_names
from cranegw.core.physics import Pendulum, Pendulum3D, RopeMotion
from cranegw.core.scurve import SCurve

SWING_MODEL_STEP_S = 0.001


class SwingModel:
    """The payload pendulum driven by the planned accelerations, which the position controllers make the axes
    follow: the stand-in for a lost swing sensor. (4) with one axis, Remark 3's kinematics with two."""

    def __init__(self, rope_length_m: float, gravity_m_s2: float, axes: int = 1,
                 max_step_s: float = SWING_MODEL_STEP_S):
        self.axes = axes
        self.pendulum = (Pendulum(rope_length_m, gravity_m_s2, max_step_s) if axes == 1
                         else Pendulum3D(rope_length_m, gravity_m_s2, max_step_s))
        self.t = 0.0

    def start(self, t: float, swing_angles: Sequence[float], swing_rates: Sequence[float]) -> None:
        self.t = t
        if self.axes == 1:
            self.pendulum.swing_angle, self.pendulum.swing_rate = swing_angles[0], swing_rates[0]
        else:
            p = self.pendulum
            (p.swing_angle_x, p.swing_angle_y), (p.swing_rate_x, p.swing_rate_y) = swing_angles, swing_rates

    def step(self, t: float, accelerations: Sequence[float], rope: RopeMotion | None = None
             ) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Advance to t (s) with the accelerations (m/s², one per axis) held, on the rope's motion when a hoist
        changes it; (angles rad, rates rad/s)."""
        if t > self.t:
            if self.axes == 1:
                self.pendulum.advance(accelerations[0], t - self.t, rope, self.t)
            else:
                self.pendulum.advance(accelerations[0], accelerations[1], t - self.t, rope, self.t)
            self.t = t
        return self.swing_angles, self.swing_rates

    @property
    def swing_angles(self) -> tuple[float, ...]:
        p = self.pendulum
        return (p.swing_angle,) if self.axes == 1 else (p.swing_angle_x, p.swing_angle_y)

    @property
    def swing_rates(self) -> tuple[float, ...]:
        p = self.pendulum
        return (p.swing_rate,) if self.axes == 1 else (p.swing_rate_x, p.swing_rate_y)


class SwingLoss:
    """Whether the swing sensor is lost (until reset), why, and the speed limit of a fallback."""

    def __init__(self, cfg: Config):
        self.reaction = cfg.daemon.swing_loss_reaction
        self.speed_m_s = cfg.daemon.swing_loss_speed_m_s
        self.model = SwingModel(cfg.crane.rope_length_m, cfg.crane.gravity_m_s2, len(axis_names(cfg)))
        self.reason: str | None = None
        self.speed_limit: float | None = None   # kv of the speed-limited law, m/s

    @property
    def active(self) -> bool:
        return self.reason is not None

    def begin(self, t: float, reason: str, swing_angles: Sequence[float], swing_rates: Sequence[float]) -> None:
        self.model.start(t, swing_angles, swing_rates)
        self.reason = reason

    def slow_curve(self, curve: SCurve) -> SCurve:
        """The S-curve with its velocity bound lowered to the fallback speed (the same ka and ε)."""
        kv = min(self.speed_m_s, curve.velocity_bound_m_s)
        self.speed_limit = kv
        return SCurve.from_bounds(kv, curve.acceleration_bound_m_s2, curve.epsilon)

    def clear(self) -> str | None:
        cleared, self.reason, self.speed_limit = self.reason, None, None
        return cleared
