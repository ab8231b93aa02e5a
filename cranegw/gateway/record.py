"""The tick record: what one control tick used, planned, commanded and took, beside its JSON schema.

The gateway builds the record; the daemon's shell adds the timing fields (`deadline_ns`, `wake_ns`,
`lateness_s`, `compute_s`). Numbers carry `multipleOf` where a rounded value is all anyone needs (the
log stays small); the inputs and the output of the control law (tick time, sensor values, force) are
exact, so that `cranegw replay --rerun` can compare bit for bit.
"""

from __future__ import annotations

from typing import Any

from cranegw.core.law import ControlLaw
from cranegw.core.sensors import Measurement
from cranegw.gateway.supervision import Input
from cranegw.protocol.base import HEARTBEAT

_EXACT = {"type": "number"}
_NULLABLE = {"type": ["number", "null"]}


def _num(step: float, doc: str) -> dict[str, Any]:
    return {"type": "number", "multipleOf": step, "description": doc}


TICK_SCHEMA: dict[str, Any] = {
    "title": "cranegw.Tick",
    "description": "one control tick: sensors used, planner state, controller terms, command, timing",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "time_s": {**_EXACT, "description": "trajectory time (monotonic clock, or virtual in lockstep), s"},
        "state": {"type": "string", "enum": ["DISABLED", "ENABLING", "HOLDING", "MOVING", "FAULT"]},
        "trolley_position_m": {**_EXACT, "description": "encoder position used, m"},
        "swing_angle_rad": {**_EXACT, "description": "measured swing angle used, rad"},
        "swing_rate_measured_rad_s": {**_NULLABLE, "description": "sensor swing rate used (null: estimated)"},
        "force_n": {**_EXACT, "description": "force commanded, N"},
        "trolley_velocity_m_s": _num(1e-6, "estimated trolley velocity, m/s"),
        "swing_rate_rad_s": _num(1e-6, "swing rate used by the planner, rad/s"),
        "target_m": {**_NULLABLE, "description": "current target, m"},
        "reference_position_m": _num(1e-7, "xr, m"),
        "reference_velocity_m_s": _num(1e-7, "ẋr, m/s"),
        "reference_acceleration_m_s2": _num(1e-6, "ẍr, m/s²"),
        "model_swing_angle_rad": _num(1e-7, "planner's swing θ (model or measured), rad"),
        "model_swing_rate_rad_s": _num(1e-6, "planner's swing rate, rad/s"),
        "planned_position_m": _num(1e-7, "xc, m"),
        "planned_velocity_m_s": _num(1e-7, "ẋc, m/s"),
        "planned_acceleration_m_s2": _num(1e-6, "ẍc, m/s²"),
        "error_m": _num(1e-7, "e = x − xc, m"),
        "error_rate_m_s": _num(1e-6, "ė, m/s"),
        "p_term_n": _num(1e-4, "−kp·e, N"),
        "d_term_n": _num(1e-4, "−kd·ė, N"),
        "friction_term_n": _num(1e-4, "friction feed-forward, N"),
        "feedforward_n": _num(1e-4, "(M + m)·ẍc when enabled, N"),
        "saturated": {"type": "boolean"},
        "swing_model": {"type": "boolean", "description": "swing sensor lost: the swing input is the model's"},
        "enable": {"type": "boolean"},
        "missed_ticks": {"type": "integer"},
        "encoder_age_s": {"type": ["number", "null"], "description": "age of the encoder sample, s"},
        "swing_age_s": {"type": ["number", "null"], "description": "age of the swing sample, s"},
        "status_age_s": {"type": ["number", "null"], "description": "age of the drive status, s"},
        "deadline_ns": {"type": "integer", "description": "tick deadline, monotonic ns"},
        "wake_ns": {"type": "integer", "description": "wake-up, monotonic ns"},
        "lateness_s": _num(1e-7, "wake-up − deadline, s"),
        "compute_s": _num(1e-7, "wake-up to command sent, s"),
    },
}


def tick_record(tick: int, now: float, state: str, law: ControlLaw, measurement: Measurement, target: float | None,
                force: float, active: bool, missed_ticks: int, swing_model: bool,
                inputs: dict[str, Input]) -> dict[str, Any]:
    """The record of one tick of a one-axis crane (a fresh dict: the log serialises it later)."""
    sp = law.planner.setpoint
    c = law.controller.command
    x, th, rate = measurement
    rec: dict[str, Any] = {
        "tick": tick, "time_s": now, "state": state,
        "trolley_position_m": x, "trolley_velocity_m_s": law.trolley_velocity,
        "swing_angle_rad": th, "swing_rate_measured_rad_s": rate, "swing_rate_rad_s": law.swing_rate,
        "target_m": target,
        "reference_position_m": sp.reference_position, "reference_velocity_m_s": sp.reference_velocity,
        "reference_acceleration_m_s2": sp.reference_acceleration,
        "model_swing_angle_rad": sp.swing_angle, "model_swing_rate_rad_s": sp.swing_rate,
        "planned_position_m": sp.position, "planned_velocity_m_s": sp.velocity,
        "planned_acceleration_m_s2": sp.acceleration,
        "error_m": c.error if active else 0.0, "error_rate_m_s": c.error_rate if active else 0.0,
        "p_term_n": c.proportional_term if active else 0.0, "d_term_n": c.derivative_term if active else 0.0,
        "friction_term_n": c.friction_term if active else 0.0,
        "feedforward_n": c.acceleration_term if active else 0.0,
        "saturated": bool(c.saturated) if active else False,
        "force_n": force, "enable": active, "missed_ticks": missed_ticks,
        "swing_model": swing_model,
    }
    for name, slot in inputs.items():
        if slot.spec.kind != HEARTBEAT:
            rec[f"{name}_age_s"] = slot.age(now) if slot.received_at is not None else None
    return rec
