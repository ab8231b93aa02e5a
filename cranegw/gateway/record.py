"""The tick record: what one control tick used, planned, commanded and took, beside its JSON schema.

The gateway builds the record; the daemon's shell adds the timing fields (`deadline_ns`, `wake_ns`,
`lateness_s`, `compute_s`). `TICK_DECIMALS` gives the decimals the log writes of the fields where a
rounded value is all anyone needs (the log stays small); they are not in the schema, whose validators
would read a `multipleOf` as a rule the rounded binary floats break. The inputs and the output of the
control law (tick time, sensor values, force) are exact, so that `cranegw replay --rerun` can compare bit
for bit. A value that does not exist (no target yet, no swing-rate sensor, an input never received) is
None here and left out of the logged message: a schema property has one type, and null is not a number.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cranegw.config import field_name
from cranegw.core.law import ControlLaw
from cranegw.core.sensors import Measurement
from cranegw.gateway.supervision import Input
from cranegw.protocol.base import HEARTBEAT

_EXACT = {"type": "number"}
_DECIMALS = "decimals"  # taken out of the schema into TICK_DECIMALS below


def _num(decimals: int, doc: str) -> dict[str, Any]:
    return {"type": "number", "description": doc, _DECIMALS: decimals}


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
        "swing_rate_measured_rad_s": {**_EXACT, "description": "sensor swing rate used, rad/s (absent: estimated)"},
        "force_n": {**_EXACT, "description": "force commanded, N"},
        "trolley_velocity_m_s": _num(6, "estimated trolley velocity, m/s"),
        "swing_rate_rad_s": _num(6, "swing rate used by the planner, rad/s"),
        "target_m": {**_EXACT, "description": "current target, m (absent: none)"},
        "reference_position_m": _num(7, "xr, m"),
        "reference_velocity_m_s": _num(7, "ẋr, m/s"),
        "reference_acceleration_m_s2": _num(6, "ẍr, m/s²"),
        "model_swing_angle_rad": _num(7, "planner's swing θ (model or measured), rad"),
        "model_swing_rate_rad_s": _num(6, "planner's swing rate, rad/s"),
        "planned_position_m": _num(7, "xc, m"),
        "planned_velocity_m_s": _num(7, "ẋc, m/s"),
        "planned_acceleration_m_s2": _num(6, "ẍc, m/s²"),
        "error_m": _num(7, "e = x − xc, m"),
        "error_rate_m_s": _num(6, "ė, m/s"),
        "p_term_n": _num(4, "−kp·e, N"),
        "d_term_n": _num(4, "−kd·ė, N"),
        "friction_term_n": _num(4, "friction feed-forward, N"),
        "feedforward_n": _num(4, "(M + m)·ẍc when enabled, N"),
        "saturated": {"type": "boolean"},
        "swing_model": {"type": "boolean", "description": "swing sensor lost: the swing input is the model's"},
        "mode": {"type": "string", "enum": ["MANUAL", "SEMIAUTOMATIC", "BYPASS_ON"],
                 "description": "operational mode (OPC 40020): MANUAL while the operator's speed is followed, "
                                "BYPASS_ON while the anti-sway is bypassed"},
        "deflection": {**_EXACT, "description": "manual: the operator's deflection in force, a fraction −1 … 1 of "
                                                "the rated speed (0: none or lapsed)"},
        "speed_demand_m_s": {**_EXACT, "description": "manual: the speed the reference heads for, within the soft "
                                                      "limits, m/s"},
        "manual_enable": {"type": "boolean", "description": "manual: a speed command is in force (fresh, enabled)"},
        "hoist_deflection": {**_EXACT, "description": "manual, a crane with a hoist: the hoist's deflection in "
                                                      "force, a fraction −1 … 1 of its rated rope speed"},
        "hoist_speed_demand_m_s": {**_EXACT, "description": "manual, a crane with a hoist: the rope speed the rope's "
                                                            "plan heads for, within the hoist limits, m/s"},
        "enable": {"type": "boolean"},
        "missed_ticks": {"type": "integer"},
        "encoder_age_s": {**_EXACT, "description": "age of the encoder sample, s (absent: none received yet)"},
        "swing_age_s": {**_EXACT, "description": "age of the swing sample, s (absent: none received yet)"},
        "status_age_s": {**_EXACT, "description": "age of the drive status, s (absent: none received yet)"},
        "master_switch_age_s": {**_EXACT, "description": "age of the master switch's frame, s (absent: none "
                                                         "received yet)"},
        "deadline_ns": {"type": "integer", "description": "tick deadline, monotonic ns"},
        "wake_ns": {"type": "integer", "description": "wake-up, monotonic ns"},
        "lateness_s": _num(7, "wake-up − deadline, s"),
        "compute_s": _num(7, "wake-up to command sent, s"),
    },
}
# a crane with a hoist: the rope, its plan and the hoist's command and inputs
HOIST_PROPERTIES: dict[str, Any] = {
    "rope_length_m": {**_EXACT, "description": "hoist encoder: rope length used, m"},
    "rope_target_m": {**_EXACT, "description": "the rope length the hoist heads for now, m"},
    "planned_rope_length_m": _num(7, "planned rope length, m"),
    "planned_rope_rate_m_s": _num(7, "planned rope speed, m/s (positive: paying out)"),
    "planner_rope_length_m": _num(7, "the rope length the planner uses (plan + filtered tracking error), m"),
    "hoist_setpoint": {**_EXACT, "description": "hoist command: rope speed m/s (velocity mode) or length m "
                                                "(position mode)"},
    "hoist_enable": {"type": "boolean"},
    "rope_tension_n": _num(3, "rope tension the hoist drive reports, N (absent: none received yet)"),
    "hoist_encoder_age_s": {**_EXACT, "description": "age of the hoist encoder sample, s"},
    "hoist_status_age_s": {**_EXACT, "description": "age of the hoist drive status, s"},
}
TICK_DECIMALS: dict[str, int] = {name: prop.pop(_DECIMALS) for name, prop in
                                 (*TICK_SCHEMA["properties"].items(), *HOIST_PROPERTIES.items()) if _DECIMALS in prop}


# the fields of one axis, in the order of the record: the trolley's by these names, the bridge's prefixed
AXIS_FIELDS = ("trolley_position_m", "trolley_velocity_m_s", "swing_angle_rad", "swing_rate_measured_rad_s",
               "swing_rate_rad_s", "target_m", "reference_position_m", "reference_velocity_m_s",
               "reference_acceleration_m_s2", "model_swing_angle_rad", "model_swing_rate_rad_s", "planned_position_m",
               "planned_velocity_m_s", "planned_acceleration_m_s2", "error_m", "error_rate_m_s", "p_term_n",
               "d_term_n", "friction_term_n", "feedforward_n", "saturated", "force_n")


_PER_AXIS = (*AXIS_FIELDS, "encoder_age_s", "status_age_s", "deflection", "speed_demand_m_s")


def _names(key: str, axes: Sequence[str]) -> list[tuple[str, str]]:
    """(record field, axis or "") of a schema key on a crane of these axes."""
    return [(field_name(axis, key), axis) for axis in axes] if key in _PER_AXIS else [(key, "")]


def tick_schema(axes: Sequence[str], hoist: bool = False) -> dict[str, Any]:
    """The record's schema for a crane of these axes: each axis's fields (the bridge's describing y and θy), and
    with a hoist the rope's."""
    properties = {}
    for key, prop in TICK_SCHEMA["properties"].items():
        for name, axis in _names(key, axes):
            doc = prop.get("description", "")
            properties[name] = {**prop, "description": f"{axis}: {doc}"} if axis not in ("", "trolley") else prop
    if hoist:
        properties.update(HOIST_PROPERTIES)
    return {**TICK_SCHEMA, "properties": properties}


def tick_decimals(axes: Sequence[str], hoist: bool = False) -> dict[str, int]:
    """`TICK_DECIMALS` for a crane of these axes, with or without a hoist (the rope's fields have one name
    whatever the axes)."""
    return {name: places for key, places in TICK_DECIMALS.items() if hoist or key not in HOIST_PROPERTIES
            for name, _ in _names(key, axes)}


def tick_record(tick: int, now: float, state: str, law: ControlLaw, axes: Sequence[str],
                measurements: Sequence[Measurement], targets: Sequence[float | None], forces: Sequence[float],
                active: bool, missed_ticks: int, swing_model: bool, inputs: dict[str, Input]) -> dict[str, Any]:
    """The record of one tick (a fresh dict: the log serialises it later)."""
    rec: dict[str, Any] = {"tick": tick, "time_s": now, "state": state}
    for i, axis in enumerate(axes):
        sp = law.planner.setpoints[i]
        c = law.controllers[i].command
        x, th, rate = measurements[i]
        values = (
            x, law.velocities[i], th, rate, law.swing_rates[i], targets[i],
            sp.reference_position, sp.reference_velocity, sp.reference_acceleration, sp.swing_angle, sp.swing_rate,
            sp.position, sp.velocity, sp.acceleration,
            c.error if active else 0.0, c.error_rate if active else 0.0,
            c.proportional_term if active else 0.0, c.derivative_term if active else 0.0,
            c.friction_term if active else 0.0, c.acceleration_term if active else 0.0,
            bool(c.saturated) if active else False, forces[i])
        if axis == "trolley":
            rec.update(zip(AXIS_FIELDS, values, strict=True))
        else:
            rec.update((field_name(axis, key), value) for key, value in zip(AXIS_FIELDS, values, strict=True))
    rope = law.rope
    if rope is not None:
        planned_length, planned_rate, _ = rope.plan.sample(now)
        rec.update({"rope_length_m": law.rope_length, "rope_target_m": rope.plan.targets[-1],
                    "planned_rope_length_m": planned_length, "planned_rope_rate_m_s": planned_rate,
                    "planner_rope_length_m": rope.at(now)[0], "hoist_setpoint": law.hoist_command,
                    "hoist_enable": active})
        tension = inputs["hoist_status"].values.get("actual_force_n") if "hoist_status" in inputs else None
        rec["rope_tension_n"] = tension
    rec["enable"] = active
    rec["missed_ticks"] = missed_ticks
    rec["swing_model"] = swing_model
    for name, slot in inputs.items():
        if slot.spec.kind != HEARTBEAT:
            rec[f"{name}_age_s"] = slot.age(now) if slot.received_at is not None else None
    return rec
