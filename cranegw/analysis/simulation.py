"""Offline lockstep runs of planner, controller and crane model, without CAN (`cranegw simulate`)."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from cranegw.config import Config, axis_crane, axis_names, axis_sensors, carriage_mass_kg, field_name
from cranegw.config.profile import MasterSwitchProfile
from cranegw.control.commands import MoveRefused, travel_problem
from cranegw.core.hoist import rope_estimate, rope_target_problem
from cranegw.core.law import ControlLaw
from cranegw.core.manual import speed_demands, speed_profiles
from cranegw.core.metrics import MoveMetrics, PlanarMetrics, SettleRule, move_metrics, planar_metrics
from cranegw.core.physics import KinematicPendulum, KinematicPendulum3D, crane_model
from cranegw.core.planner import make_planner
from cranegw.core.sensors import Measurement, Sensors, for_axis
from cranegw.protocol import create
from cranegw.protocol.base import swing_has_rate

AXIS_COLUMNS = ("trolley_position_m", "planned_position_m", "reference_position_m", "swing_angle_rad",
                "planner_swing_angle_rad", "force_n", "saturated")
ROPE_COLUMNS = ("rope_length_m", "planned_rope_length_m")    # a crane with a hoist: the actual and planned l


def trace_columns(axes: tuple[str, ...], hoist: bool = False) -> tuple[str, ...]:
    """time_s, then each axis's columns (the trolley's by their one-axis names, the bridge's prefixed), then
    the rope's with a hoist."""
    return ("time_s", *(field_name(axis, column) for axis in axes for column in AXIS_COLUMNS),
            *(ROPE_COLUMNS if hoist else ()))


@dataclass
class Trace:
    """Signals sampled once per control tick."""

    axes: tuple[str, ...] = ("trolley",)
    hoist: bool = False
    columns: dict[str, list[float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.columns = {c: [] for c in trace_columns(self.axes, self.hoist)}

    def append(self, t: float, rows: list[tuple[float, ...]], rope: tuple[float, float] = ()) -> None:
        """One tick: the time, one row of `AXIS_COLUMNS` values per axis, and with a hoist the rope's
        (actual, planned) length (m)."""
        self.columns["time_s"].append(t)
        for axis, row in zip(self.axes, rows, strict=True):
            for column, value in zip(AXIS_COLUMNS, row, strict=True):
                self.columns[field_name(axis, column)].append(value)
        if self.hoist:
            for column, value in zip(ROPE_COLUMNS, rope, strict=True):
                self.columns[column].append(value)

    def array(self, name: str) -> np.ndarray:
        return np.asarray(self.columns[name], dtype=float)

    def write_csv(self, path: str) -> None:
        names = list(self.columns)
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(names)
            w.writerows(zip(*(self.columns[c] for c in names), strict=True))


@dataclass
class SimulationResult:
    trace: Trace
    metrics: MoveMetrics | PlanarMetrics
    targets: tuple[float, ...]
    planner: str
    kinematic: bool


def _require_finite(t: float, what: str, values: Sequence[float]) -> None:
    """Stop a run whose control law has diverged, before the crane model is fed a non-finite value."""
    if not all(math.isfinite(v) for v in values):
        raise RuntimeError(f"the control law diverged at t = {t:.3f} s: {what} {', '.join(map(repr, values))}")


def trace_metrics(trace: Trace, cfg: Config, targets: tuple[float, ...]) -> MoveMetrics | PlanarMetrics:
    """The Table-I indices of the trace: `move_metrics` for one axis, `planar_metrics` for two; with a hoist,
    the rope's range too."""
    rule = SettleRule.from_config(cfg)
    t = trace.array("time_s")
    series = [tuple(trace.array(field_name(axis, c)) for c in ("trolley_position_m", "swing_angle_rad", "force_n"))
              for axis in trace.axes]
    rope = trace.array("rope_length_m") if trace.hoist else None
    if len(trace.axes) == 1:
        (x, th, f), = series
        return move_metrics(t, x, th, f, targets[0], rule, rope)
    return planar_metrics(t, trace.axes, series, targets, rule, rope)


def simulate_closed_loop(cfg: Config, targets: tuple[float, ...], duration_s: float,
                         retarget: tuple[float, tuple[float, ...]] | None = None,
                         hoist: tuple[float, ...] = (), planner_rope: bool = True,
                         manual: MasterSwitchProfile | None = None) -> SimulationResult:
    """PD controllers driving the nonlinear model; sensors quantised as configured for the simulated drive.
    `retarget`: (time s, new targets) of a retarget mid-move (Remark 2); `hoist`: the move's rope targets (m);
    `planner_rope` False: the constant-l planner (it believes the start length); `manual`: manual mode driven
    by a master-switch profile instead of a move to `targets` (the metrics' targets are then where the
    axes end)."""
    period = cfg.daemon.period_s
    axes = axis_names(cfg)
    model = crane_model(cfg)
    with_rate = swing_has_rate(create(cfg))
    sensors = [Sensors(for_axis(axis_sensors(cfg, axis), i), with_rate) for i, axis in enumerate(axes)]
    law = ControlLaw(cfg, planner_rope=planner_rope)
    hoisting = law.rope is not None
    rope_quantum = cfg.sim.sensors.rope_length_resolution_m
    if hoisting:
        law.reset(0.0, (0.0,) * len(axes), rope_length_m=round(model.rope_length / rope_quantum) * rope_quantum)
    trace = Trace(axes, hoisting)
    gust_t = cfg.sim.gust_time_s
    gust = (cfg.sim.gust_impulse_n_s, cfg.sim.gust_impulse_y_n_s)
    n = round(duration_s / period)
    if manual is None:
        law.retarget(targets, hoist)
    else:
        profiles = speed_profiles(cfg)
        law.follow_speeds(profiles)
    for k in range(n + 1):
        t = k * period
        if retarget is not None and k == round(retarget[0] / period):
            law.retarget(retarget[1])
            targets = retarget[1]
        states = model.axis_states()
        for sensor, (position, _, angle, rate) in zip(sensors, states, strict=True):
            sensor.sample(t, position, angle, rate)
        measured_rope = round(model.rope_length / rope_quantum) * rope_quantum if hoisting else None
        commands = law.update(t, [sensor.read(t) or Measurement(0.0, 0.0, None) for sensor in sensors], measured_rope)
        if manual is not None:
            deflections, enable = manual.at(t, axes)
            law.manual.follow(t, speed_demands(profiles, deflections if enable else None))
        trace.append(t, [(position, sp.position, sp.reference_position, angle, sp.swing_angle, c.force, c.saturated)
                         for (position, _, angle, _), sp, c in zip(states, law.planner.setpoints, commands,
                                                                   strict=True)],
                     (model.rope_length, law.rope.plan.sample(t)[0]) if hoisting else ())
        if k == n:
            break
        if hoisting:
            model.hoist.command(t, law.hoist_command)
        forces = tuple(c.force for c in commands)
        _require_finite(t, f"the {law.planner.kind} planner and the PD gave the force(s)", forces)
        if gust_t is not None and t <= gust_t < t + period:
            model.apply(forces, gust_t - t) if gust_t > t else None
            model.impulse(*gust)
            model.apply(forces, t + period - gust_t)
        else:
            model.apply(forces, period)
    if manual is not None:
        targets = tuple(trace.columns[field_name(axis, "reference_position_m")][-1] for axis in axes)
    return SimulationResult(trace, trace_metrics(trace, cfg, targets), targets, law.planner.kind, kinematic=False)


def simulate_kinematic(cfg: Config, targets: tuple[float, ...], duration_s: float,
                       hoist: tuple[float, ...] = (), planner_rope: bool = True) -> SimulationResult:
    """The paper's kinematic simulation: the planned acceleration substituted into (4) (Remark 3's kinematics
    with two axes), no force loop.

    The axes are where the plan says; the payload follows the kinematics with ẍc held over each period. The
    force columns are the forces the crane model would need for that motion. With a hoist the rope follows
    its plan exactly; `planner_rope` False gives the planner no rope (it holds the start length: the
    constant-l planner that the benchmarks compare with).
    """
    period = cfg.daemon.period_s
    axes = axis_names(cfg)
    plant = cfg.sim.plant(cfg.crane)
    rope = rope_estimate(cfg)
    if rope is not None:
        rope.reset(0.0, plant.rope_length_m)     # the rope as it is: the planner's too (measured exactly)
    planner = make_planner(cfg, rope=rope if planner_rope else None)
    planner.retarget(targets)
    if hoist:
        if rope is None:
            raise ValueError("a hoist target needs a crane with a hoist drive (hoist.drive: velocity or position)")
        rope.plan.retarget(0.0, hoist, planner.travel_time_s())
    motion = rope.plan.sample if rope is not None else None
    trace = Trace(axes, rope is not None)

    def pendulum_motion(t: float) -> tuple[float, float, float]:
        """The pendulum's (l, l̇, l̈): the rope's, the hook offset below its end."""
        length, rate, acceleration = motion(t)
        return length + plant.hook_offset_m, rate, acceleration

    def rope_columns(t: float) -> tuple[float, ...]:
        return (motion(t)[0],) * 2 if motion is not None else ()

    n = round(duration_s / period)
    if len(axes) == 1:
        pendulum = KinematicPendulum(axis_crane(cfg, "trolley", plant), cfg.sim.model_step_s,
                                     math.radians(cfg.sim.initial_swing_deg))
        velocity = 0.0
        for k in range(n + 1):
            t = k * period
            if rope is not None:
                rope.plan.update(t)
            (sp,) = planner.step(t, (pendulum.swing_angle,), (pendulum.swing_rate,), (velocity,))
            _require_finite(t, f"the {planner.kind} planner gave the acceleration", (sp.acceleration,))
            velocity = sp.velocity
            force = pendulum.implied_force(sp.velocity, sp.acceleration, pendulum_motion(t) if motion else None)
            trace.append(t, [(sp.position, sp.position, sp.reference_position, pendulum.swing_angle, sp.swing_angle,
                              force, False)], rope_columns(t))
            if k < n:
                pendulum.advance(sp.acceleration, period, pendulum_motion if motion else None, t)
    else:
        trolley = axis_crane(cfg, "trolley", plant)
        pendulum3 = KinematicPendulum3D(trolley, carriage_mass_kg(cfg, "bridge"), trolley,
                                        axis_crane(cfg, "bridge", plant), cfg.sim.model_step_s,
                                        math.radians(cfg.sim.initial_swing_deg),
                                        math.radians(cfg.sim.initial_swing_y_deg))
        velocities = (0.0, 0.0)
        for k in range(n + 1):
            t = k * period
            if rope is not None:
                rope.plan.update(t)
            angles = (pendulum3.swing_angle_x, pendulum3.swing_angle_y)
            sps = planner.step(t, angles, (pendulum3.swing_rate_x, pendulum3.swing_rate_y), velocities)
            _require_finite(t, f"the {planner.kind} planner gave the accelerations", [sp.acceleration for sp in sps])
            velocities = tuple(sp.velocity for sp in sps)
            forces = pendulum3.implied_forces(velocities, tuple(sp.acceleration for sp in sps),
                                              motion(t) if motion else None)
            trace.append(t, [(sp.position, sp.position, sp.reference_position, angle, sp.swing_angle, force, False)
                             for sp, angle, force in zip(sps, angles, forces, strict=True)], rope_columns(t))
            if k < n:
                pendulum3.advance(sps[0].acceleration, sps[1].acceleration, period, motion, t)
    return SimulationResult(trace, trace_metrics(trace, cfg, targets), targets, planner.kind, kinematic=True)


def simulate(cfg: Config, targets: float | tuple[float, ...], duration_s: float, kinematic: bool = False,
             retarget: tuple[float, tuple[float, ...]] | None = None, hoist: tuple[float, ...] = (),
             planner_rope: bool = True) -> SimulationResult:
    """Move the configured crane to `targets` (m: a number for one axis, one per axis otherwise); closed loop,
    `retarget` (time s, targets) changes them mid-move; `hoist`: the rope targets of the same move (m: one,
    or two for lift-travel-lower); `planner_rope` False: the constant-l planner. A move the gateway would
    refuse (outside the travel or hoist limits) raises `MoveRefused`."""
    targets = (targets,) if isinstance(targets, (int, float)) else tuple(targets)
    if len(targets) != len(axis_names(cfg)):
        raise ValueError(f"{len(targets)} target(s) for the axes {', '.join(axis_names(cfg))}")
    if not (all(math.isfinite(x) for x in targets) and math.isfinite(duration_s)) or duration_s <= 0:
        raise ValueError(f"targets and duration must be finite, duration positive: {targets!r}, {duration_s!r}")
    # refused as the gateway refuses the move
    problem = travel_problem(cfg, targets) or (rope_target_problem(cfg, hoist) if hoist else None)
    if problem:
        raise MoveRefused(problem)
    if kinematic:
        if retarget is not None:
            raise ValueError("a retarget mid-move is simulated in closed loop only")
        return simulate_kinematic(cfg, targets, duration_s, tuple(hoist), planner_rope)
    return simulate_closed_loop(cfg, targets, duration_s, retarget, tuple(hoist), planner_rope)
