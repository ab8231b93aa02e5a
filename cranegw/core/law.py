"""One control update of the crane as plain code: estimates, planner step, a force per axis. The daemon's
gateway, `cranegw simulate` and the benchmarks all run this one law."""

from __future__ import annotations

from collections.abc import Sequence

from cranegw.config import Config, axis_controller, axis_crane, axis_names
from cranegw.core.controller import ForceCommand, TrackingController
from cranegw.core.estimator import RateEstimator
from cranegw.core.planner import Planner, make_planner
from cranegw.core.scurve import SCurve
from cranegw.core.sensors import Measurement


class ControlLaw:
    """Sensor samples in, drive forces out: per axis a velocity and a swing-rate estimate and a PD controller
    (with the axis's own masses, friction and force limit), one planner for all axes.

    `curve` replaces the configured S-curve (a speed-limited re-plan); everything else is the config's.
    """

    def __init__(self, cfg: Config, curve: SCurve | None = None):
        self.cfg = cfg
        self.names = axis_names(cfg)
        self.planner: Planner = make_planner(cfg, curve)
        self.controllers = tuple(TrackingController(axis_controller(cfg, name), axis_crane(cfg, name),
                                                    self.planner.feedforward_by_default) for name in self.names)
        self.velocity_estimators = tuple(RateEstimator(cfg.controller.velocity_filter_s) for _ in self.names)
        self.swing_rate_estimators = tuple(RateEstimator(cfg.planner.swing_rate_filter_s) for _ in self.names)
        self.velocities = [0.0] * len(self.names)     # estimated axis velocities, m/s
        self.swing_rates = [0.0] * len(self.names)    # swing rate in each axis's direction, rad/s

    def reset(self, t: float, positions: Sequence[float], swing_angles: Sequence[float] | None = None) -> None:
        """Start at rest where the axes are: the plan holds position (a restart never resumes motion)."""
        angles = swing_angles if swing_angles is not None else (0.0,) * len(self.names)
        self.planner.reset(t, positions)
        for i, (position, angle) in enumerate(zip(positions, angles, strict=True)):
            self.velocity_estimators[i].reset(t, position)
            self.swing_rate_estimators[i].reset(t, angle)
            self.velocities[i] = self.swing_rates[i] = 0.0

    def retarget(self, targets: Sequence[float]) -> None:
        self.planner.retarget(targets)

    def update(self, t: float, measurements: Sequence[Measurement]) -> tuple[ForceCommand, ...]:
        """The forces for the samples taken at time t (s), one `Measurement` per axis; a sensor's own swing
        rate when it has one."""
        for i, (position, swing_angle, swing_rate) in enumerate(measurements):
            self.velocities[i] = self.velocity_estimators[i].update(t, position)
            estimated_rate = self.swing_rate_estimators[i].update(t, swing_angle)
            self.swing_rates[i] = estimated_rate if swing_rate is None else swing_rate
        setpoints = self.planner.step(t, [m.swing_angle_rad for m in measurements], self.swing_rates, self.velocities)
        return tuple(controller.update(sp, m.position_m, v) for controller, sp, m, v
                     in zip(self.controllers, setpoints, measurements, self.velocities, strict=True))
