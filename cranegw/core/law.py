"""One control update of one axis as plain code: estimates, planner step, force. The daemon's gateway,
`cranegw simulate` and the benchmarks all run this one law."""

from __future__ import annotations

from cranegw.config import Config
from cranegw.core.controller import ForceCommand, TrackingController
from cranegw.core.estimator import RateEstimator, SwingAngleFusion, VelocityObserver
from cranegw.core.planner import Planner, make_planner
from cranegw.core.scurve import SCurve
from cranegw.core.sensors import Measurement


class ControlLaw:
    """Sensor samples in, drive force out: trolley-velocity, swing-rate and swing-angle estimates, planner,
    PD controller.

    `curve` replaces the configured S-curve (a speed-limited re-plan); everything else is the config's.
    """

    def __init__(self, cfg: Config, curve: SCurve | None = None):
        self.cfg = cfg
        self.planner: Planner = make_planner(cfg, curve)
        self.controller = TrackingController(cfg.controller, cfg.crane, self.planner.feedforward_by_default)
        c = cfg.controller
        self.velocity_estimator = (VelocityObserver(c.velocity_observer_rad_s) if c.velocity_estimator == "observer"
                                   else RateEstimator(c.velocity_filter_s))
        self.swing_rate_estimator = RateEstimator(cfg.planner.swing_rate_filter_s)
        self.swing_angle_estimator = SwingAngleFusion(cfg.planner.swing_angle_filter_s)
        self.trolley_velocity = 0.0
        self.swing_rate = 0.0
        self.swing_angle = 0.0

    def reset(self, t: float, trolley_position: float, swing_angle: float = 0.0) -> None:
        """Start at rest where the trolley is: the plan holds position (a restart never resumes motion)."""
        self.planner.reset(t, trolley_position)
        self.velocity_estimator.reset(t, trolley_position)
        self.swing_rate_estimator.reset(t, swing_angle)
        self.swing_angle_estimator.reset(t, swing_angle)
        self.trolley_velocity = self.swing_rate = 0.0
        self.swing_angle = swing_angle

    def retarget(self, target: float) -> None:
        self.planner.retarget(target)

    def update(self, t: float, measurement: Measurement) -> ForceCommand:
        """The force for the samples taken at time t (s); the sensor's own swing rate when it has one.

        The velocity observer's acceleration is the one planned at the last tick, which the trolley was
        commanded to follow since."""
        position, swing_angle, swing_rate = measurement
        sp = self.planner.setpoint
        self.trolley_velocity = self.velocity_estimator.update(t, position, sp.acceleration)
        estimated_rate = self.swing_rate_estimator.update(t, swing_angle)
        self.swing_rate = estimated_rate if swing_rate is None else swing_rate
        self.swing_angle = self.swing_angle_estimator.update(t, swing_angle, self.swing_rate)
        setpoint = self.planner.step(t, self.swing_angle, self.swing_rate, self.trolley_velocity)
        return self.controller.update(setpoint, position, self.trolley_velocity)
