"""Offline lockstep runs of planner, controller and crane model, without CAN (`cranegw simulate`)."""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field

import numpy as np

from cranegw.config import Config
from cranegw.core.law import ControlLaw
from cranegw.core.metrics import MoveMetrics, SettleRule, move_metrics
from cranegw.core.physics import CraneModel, KinematicPendulum
from cranegw.core.planner import make_planner
from cranegw.core.sensors import Measurement, Sensors
from cranegw.protocol import create
from cranegw.protocol.base import swing_has_rate

TRACE_COLUMNS = ("time_s", "trolley_position_m", "planned_position_m", "reference_position_m",
                 "swing_angle_rad", "planner_swing_angle_rad", "force_n", "saturated")


@dataclass
class Trace:
    """Signals sampled once per control tick."""

    columns: dict[str, list[float]] = field(default_factory=lambda: {c: [] for c in TRACE_COLUMNS})

    def append(self, *values: float) -> None:
        for name, value in zip(TRACE_COLUMNS, values, strict=True):
            self.columns[name].append(value)

    def array(self, name: str) -> np.ndarray:
        return np.asarray(self.columns[name], dtype=float)

    def write_csv(self, path: str) -> None:
        with open(path, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(TRACE_COLUMNS)
            w.writerows(zip(*(self.columns[c] for c in TRACE_COLUMNS), strict=True))


@dataclass
class SimulationResult:
    trace: Trace
    metrics: MoveMetrics
    target_m: float
    planner: str
    kinematic: bool


def _metrics(trace: Trace, cfg: Config, target: float) -> MoveMetrics:
    return move_metrics(trace.array("time_s"), trace.array("trolley_position_m"), trace.array("swing_angle_rad"),
                        trace.array("force_n"), target, SettleRule.from_config(cfg.planner))


def simulate_closed_loop(cfg: Config, target: float, duration_s: float) -> SimulationResult:
    """PD controller driving the nonlinear model; sensors quantised as configured for the simulated drive."""
    period = cfg.daemon.period_s
    plant = cfg.sim.plant(cfg.crane)
    model = CraneModel(plant, cfg.sim.model_step_s, math.radians(cfg.sim.initial_swing_deg))
    sensors = Sensors(cfg.sim.sensors, swing_has_rate(create(cfg)))
    law = ControlLaw(cfg)
    trace = Trace()
    gust_t = cfg.sim.gust_time_s
    n = round(duration_s / period)
    law.retarget(target)
    for k in range(n + 1):
        t = k * period
        sensors.sample(t, model.trolley_position, model.swing_angle, model.swing_rate)
        command = law.update(t, sensors.read(t) or Measurement(0.0, 0.0, None))
        sp = law.planner.setpoint
        trace.append(t, model.trolley_position, sp.position, sp.reference_position, model.swing_angle,
                     sp.swing_angle, command.force, command.saturated)
        if k == n:
            break
        if gust_t is not None and t <= gust_t < t + period:
            model.advance(command.force, gust_t - t) if gust_t > t else None
            model.payload_impulse(cfg.sim.gust_impulse_n_s)
            model.advance(command.force, t + period - gust_t)
        else:
            model.advance(command.force, period)
    return SimulationResult(trace, _metrics(trace, cfg, target), target, law.planner.kind, kinematic=False)


def simulate_kinematic(cfg: Config, target: float, duration_s: float) -> SimulationResult:
    """The paper's kinematic simulation: the planned acceleration substituted into (4), no force loop.

    The trolley is where the plan says; the payload follows (4) with ẍc held over each period. The force
    column is the Fa that (1) and (3) would need for that motion.
    """
    period = cfg.daemon.period_s
    plant = cfg.sim.plant(cfg.crane)
    pendulum = KinematicPendulum(plant, cfg.sim.model_step_s, math.radians(cfg.sim.initial_swing_deg))
    planner = make_planner(cfg)
    planner.retarget(target)
    trace = Trace()
    velocity = 0.0
    n = round(duration_s / period)
    for k in range(n + 1):
        t = k * period
        sp = planner.step(t, pendulum.swing_angle, pendulum.swing_rate, velocity)
        velocity = sp.velocity
        trace.append(t, sp.position, sp.position, sp.reference_position, pendulum.swing_angle, sp.swing_angle,
                     pendulum.implied_force(sp.velocity, sp.acceleration), False)
        if k < n:
            pendulum.advance(sp.acceleration, period)
    return SimulationResult(trace, _metrics(trace, cfg, target), target, planner.kind, kinematic=True)


def simulate(cfg: Config, target: float, duration_s: float, kinematic: bool = False) -> SimulationResult:
    if not (math.isfinite(target) and math.isfinite(duration_s)) or duration_s <= 0:
        raise ValueError(f"target and duration must be finite, duration positive: {target!r}, {duration_s!r}")
    run = simulate_kinematic if kinematic else simulate_closed_loop
    return run(cfg, target, duration_s)
