"""What the daemon logs to MCAP: the channels, their JSON schemas, and the hooks that fill them.

Numbers carry `multipleOf` where a rounded value is all anyone needs (the log stays small); the inputs
and output of the control law (tick time, sensor values, force) are logged at full precision so that
`cranegw replay --rerun` can feed them through the current code and compare bit for bit.
"""

from __future__ import annotations

import time
from typing import Any

import can

from cranegw.config import Config
from cranegw.gateway import Event
from cranegw.mcaplog import (
    FRAME_SCHEMA,
    FRAMES_TOPIC,
    McapLogger,
    McapProcessLogger,
    frame_message,
    run_metadata,
)

TICK_TOPIC = "/cranegw/tick"
EVENT_TOPIC = "/cranegw/event"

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
        "state": {"type": "string", "enum": ["DISABLED", "HOLDING", "MOVING", "FAULT"]},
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

EVENT_SCHEMA: dict[str, Any] = {
    "title": "cranegw.Event",
    "description": "state transitions, faults, target changes, operator commands (accepted or refused)",
    "type": "object",
    "properties": {
        "time_s": {**_EXACT, "description": "daemon clock, s"},
        "kind": {"type": "string", "enum": ["state", "fault", "command", "target", "sensor", "audit"]},
        "message": {"type": "string"},
        "data": {"type": "object"},
    },
}

# zstd 19 makes the files ~20 % smaller than 9 but costs the writer ~10× the CPU (bench/logging.py:
# 14 % of a core at 200 ticks/s against 1 %), which the daemon's CPU budget cannot spare
ZSTD_LEVEL = 9
CHANNELS = {TICK_TOPIC: TICK_SCHEMA, EVENT_TOPIC: EVENT_SCHEMA, FRAMES_TOPIC: FRAME_SCHEMA}


def event_message(event: Event) -> dict[str, Any]:
    """The event-channel message of a gateway event."""
    return {"time_s": event.time, "kind": event.kind, "message": event.message, "data": event.data}


WRITERS = {"thread": McapLogger, "process": McapProcessLogger}


class DaemonLog:
    """Connects a GatewayDaemon's hooks to an MCAP logger (log time: the wall clock, ns).

    `writer`: "thread" (`McapLogger`) or "process" (`McapProcessLogger`: the writer's JSON and zstd work
    on another core; what a lockstep run that logs faster than real time wants).
    """

    def __init__(self, cfg: Config, log_dir: str, channel: str, writer: str = "thread", **logger_options: Any):
        if writer not in WRITERS:
            raise ValueError(f"writer must be one of {', '.join(WRITERS)}, not {writer!r}")
        self.channel = channel
        logger_options.setdefault("zstd_level", ZSTD_LEVEL)
        self.logger = WRITERS[writer](log_dir, CHANNELS, run_metadata(cfg), **logger_options)

    @classmethod
    def over(cls, logger: Any, channel: str) -> DaemonLog:
        """The same hooks over another logger: anything with `log(topic, log_time_ns, message)`,
        `backlogged()` and `close()` (bench.logging records the messages in memory)."""
        log = cls.__new__(cls)
        log.channel, log.logger = channel, logger
        return log

    def attach(self, daemon: Any) -> None:
        daemon.on_tick.append(self.tick)
        daemon.on_event.append(self.event)
        daemon.on_frame.append(self.frame)
        daemon.backpressure.append(self.backlogged)

    def backlogged(self) -> bool:
        """About a second of logging at 5 ms is queued: a lockstep simulation waits for the writer."""
        return self.logger.backlogged()

    def tick(self, record: dict[str, Any]) -> None:
        self.logger.log(TICK_TOPIC, time.time_ns(), record)

    def event(self, event: Event) -> None:
        self.logger.log(EVENT_TOPIC, time.time_ns(), event_message(event))

    def frame(self, received_at: float, msg: can.Message, direction: str) -> None:
        self.logger.log(FRAMES_TOPIC, time.time_ns(), frame_message(msg, direction.split(":")[0]))

    def close(self) -> None:
        self.logger.close()
