"""One control update of the crane as plain code: estimates, planner step, a force per axis. The daemon's
gateway, `cranegw simulate` and the benchmarks all run this one law."""

from __future__ import annotations

from collections.abc import Sequence

from cranegw.config import Config, axis_controller, axis_crane, axis_names
from cranegw.core.controller import ForceCommand, TrackingController
from cranegw.core.estimator import RateEstimator, SwingAngleFusion, VelocityObserver
from cranegw.core.hoist import RopeEstimate, rope_estimate
from cranegw.core.manual import SpeedProfile, SpeedReference, rope_speed_profile
from cranegw.core.planner import Planner, make_planner
from cranegw.core.scurve import PositioningReference, SCurve
from cranegw.core.sensors import Measurement


class ControlLaw:
    """Sensor samples in, drive forces out: per axis a velocity, a swing-rate and a swing-angle estimate and a PD
    controller (with the axis's own masses, friction and force limit), one planner for all axes.

    With a hoist (`hoist.drive` velocity or position) it plans the rope too and gives `hoist_command`: the
    rope speed (m/s) in velocity mode, planned speed plus `hoist.position_gain_per_s` times the planned minus
    the measured length; the planned rope length (m) in position mode.

    `curve` replaces the configured S-curve (a speed-limited re-plan); everything else is the config's.
    `planner_rope` False keeps the rope from the planner (the constant-l planner of the benchmarks).
    """

    def __init__(self, cfg: Config, curve: SCurve | None = None, planner_rope: bool = True):
        self.cfg = cfg
        self.names = axis_names(cfg)
        self.rope: RopeEstimate | None = rope_estimate(cfg)
        self.planner: Planner = make_planner(cfg, curve, self.rope if planner_rope else None)
        self.hoist_command = 0.0 if cfg.hoist.drive == "velocity" else cfg.crane.rope_length_m
        self.rope_length = cfg.crane.rope_length_m    # the hoist encoder's last rope length, m
        self.controllers = tuple(TrackingController(axis_controller(cfg, name), axis_crane(cfg, name),
                                                    self.planner.feedforward_by_default) for name in self.names)
        c = cfg.controller
        self.velocity_estimators = tuple(
            VelocityObserver(c.velocity_observer_rad_s) if c.velocity_estimator == "observer"
            else RateEstimator(c.velocity_filter_s) for _ in self.names)
        self.swing_rate_estimators = tuple(RateEstimator(cfg.planner.swing_rate_filter_s) for _ in self.names)
        self.swing_angle_estimators = tuple(SwingAngleFusion(cfg.planner.swing_angle_filter_s) for _ in self.names)
        self.velocities = [0.0] * len(self.names)     # estimated axis velocities, m/s
        self.swing_rates = [0.0] * len(self.names)    # swing rate in each axis's direction, rad/s
        self.swing_angles = [0.0] * len(self.names)   # swing angle in each axis's direction, rad

    def reset(self, t: float, positions: Sequence[float], swing_angles: Sequence[float] | None = None,
              rope_length_m: float | None = None) -> None:
        """Start at rest where the axes (and the rope, m) are: the plan holds position (a restart never resumes
        motion)."""
        angles = swing_angles if swing_angles is not None else (0.0,) * len(self.names)
        if self.rope is not None:
            self.rope_length = self.rope_length if rope_length_m is None else rope_length_m
            self.rope.reset(t, self.rope_length)
            self._command_hoist(t)
        self.planner.reset(t, positions)
        for i, (position, angle) in enumerate(zip(positions, angles, strict=True)):
            self.velocity_estimators[i].reset(t, position)
            self.swing_rate_estimators[i].reset(t, angle)
            self.swing_angle_estimators[i].reset(t, angle)
            self.velocities[i] = self.swing_rates[i] = 0.0
            self.swing_angles[i] = angle

    def retarget(self, targets: Sequence[float], rope_lengths: Sequence[float] = ()) -> None:
        """Head for `targets` (m) from the last tick; with `rope_lengths` (m, one or two) the hoist heads for
        them in the same move (the second timed to arrive with the travel)."""
        self.planner.retarget(targets)
        if rope_lengths:
            if self.rope is None:
                raise ValueError("this crane has no hoist drive (hoist.drive: none)")
            self.rope.plan.retarget(self.planner.last_time, rope_lengths, self.planner.travel_time_s())

    def limit_speed(self, curve: SCurve) -> None:
        """From the last tick on, the travel's reference under `curve`'s (lower) velocity bound."""
        self.planner.limit_speed(curve)

    @property
    def manual(self) -> SpeedReference | None:
        """The manual mode's reference when the planner follows the operator's speed, else None."""
        reference = self.planner.reference
        return reference if isinstance(reference, SpeedReference) else None

    @property
    def manual_rope(self) -> SpeedReference | None:
        """With a hoist in manual mode: the rope's speed-following plan, else None."""
        reference = self.rope.plan.reference if self.rope is not None else None
        return reference if isinstance(reference, SpeedReference) else None

    def follow_speeds(self, profiles: tuple[SpeedProfile, ...]) -> SpeedReference:
        """From the last tick on, the planner's reference follows speed demands (manual mode) instead of heading
        for targets: it starts from the reference's position, velocity and acceleration there (bumpless), and
        the swing-elimination part carries on untouched. With a hoist the rope's plan follows a rope speed
        likewise (`rope_speed_profile`), the planners reading it as before."""
        planner = self.planner
        t, period = planner.last_time, self.cfg.daemon.period_s
        reference = SpeedReference(planner.reference.curve, profiles, period, t, planner.reference.sample(t))
        planner.reference = reference
        if self.rope is not None:
            plan = self.rope.plan
            plan.pending = None
            plan.reference = SpeedReference(plan.curve, (rope_speed_profile(self.cfg),), period, t,
                                            plan.reference.sample(t))
        return reference

    def head_for_targets(self) -> None:
        """Back from manual mode: the S-curve reference takes over the motion where the manual one leaves it
        (position and velocity continuous), braking until a retarget; the rope's likewise."""
        manual = self.manual
        if manual is None:
            return
        t = self.planner.last_time
        self.planner.reference = _taken_over(manual, t)
        rope = self.manual_rope
        if rope is not None:
            self.rope.plan.reference = _taken_over(rope, t)

    def take_over(self, other: ControlLaw) -> None:
        """Carry on `other`'s motion from its last tick, bumpless (a law for the same axes and the same
        estimators' config, another planner; `other` is left behind): its reference's position and velocity (a
        manual one as `head_for_targets` leaves it), its estimates, its rope. This law's swing elimination starts
        there on the swing as it is."""
        other.head_for_targets()
        self.rope, self.rope_length, self.hoist_command = other.rope, other.rope_length, other.hoist_command
        if self.planner.rope is not None:
            self.planner.rope = self.rope
        self.planner.take_over(other.planner.last_time, other.planner.reference)
        self.velocity_estimators = other.velocity_estimators
        self.swing_rate_estimators = other.swing_rate_estimators
        self.swing_angle_estimators = other.swing_angle_estimators
        self.velocities, self.swing_rates, self.swing_angles = other.velocities, other.swing_rates, other.swing_angles

    def stopping_targets(self) -> tuple[float, ...]:
        """A controlled stop: the axes' stopping positions; the rope brakes too and stays where it stops."""
        if self.rope is not None:
            self.rope.plan.stop(self.planner.last_time)
        return self.planner.stopping_positions()

    def _command_hoist(self, t: float) -> None:
        planned_length, planned_rate, _ = self.rope.plan.sample(t)
        if self.cfg.hoist.drive == "position":
            self.hoist_command = planned_length
        else:
            self.hoist_command = planned_rate + self.cfg.hoist.position_gain_per_s * (planned_length - self.rope_length)

    def update(self, t: float, measurements: Sequence[Measurement], rope_length_m: float | None = None
               ) -> tuple[ForceCommand, ...]:
        """The forces for the samples taken at time t (s), one `Measurement` per axis; a sensor's own swing
        rate when it has one; with a hoist, the hoist encoder's rope length (m), and `hoist_command` after.

        The velocity observers' accelerations are the ones planned at the last tick, which the axes were
        commanded to follow since."""
        if self.rope is not None:
            if rope_length_m is not None:
                self.rope_length = rope_length_m
            self.rope.plan.update(t)
            self.rope.measure(t, self.rope_length)
            self._command_hoist(t)
        for i, (position, swing_angle, swing_rate) in enumerate(measurements):
            planned = self.planner.setpoints[i].acceleration
            self.velocities[i] = self.velocity_estimators[i].update(t, position, planned)
            estimated_rate = self.swing_rate_estimators[i].update(t, swing_angle)
            self.swing_rates[i] = estimated_rate if swing_rate is None else swing_rate
            self.swing_angles[i] = self.swing_angle_estimators[i].update(t, swing_angle, self.swing_rates[i])
        setpoints = self.planner.step(t, self.swing_angles, self.swing_rates, self.velocities)
        return tuple(controller.update(sp, m.position_m, v) for controller, sp, m, v
                     in zip(self.controllers, setpoints, measurements, self.velocities, strict=True))


def _taken_over(manual: SpeedReference, t: float) -> PositioningReference:
    """An S-curve reference carrying on from a manual one's position and velocity at time t."""
    sample = manual.sample(t)
    return PositioningReference.moving(manual.curve, t, tuple(x for x, _, _ in sample), tuple(v for _, v, _ in sample))

