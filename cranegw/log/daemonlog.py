"""What the daemon logs to MCAP: its channels and the hooks that fill them.

Channels: `/cranegw/tick` (the tick record, `cranegw.gateway.record`), `/cranegw/event` (the gateway's
events) and `/can/frames` (every frame received and sent; with the protocol's own reading of it where the
protocol gives one: CANopen frames per node and object). Log time is the wall clock (ns); the publish
time of a message is the gateway's own clock at the moment it happened (ns), and its sequence number
the order of the hooks: `cranegw replay --rerun` feeds the frames and requests back into a gateway at
those times, in that order.
"""

from __future__ import annotations

import time
from typing import Any

import can

from cranegw.config import Config
from cranegw.gateway.events import EVENT_KINDS, Event
from cranegw.gateway.record import TICK_SCHEMA
from cranegw.log.canframes import FRAME_SCHEMA, FRAMES_TOPIC, frame_message
from cranegw.log.metadata import run_metadata
from cranegw.log.sinks import LogSink, ProcessLogSink, ThreadLogSink
from cranegw.protocol import frame_describer

TICK_TOPIC = "/cranegw/tick"
EVENT_TOPIC = "/cranegw/event"

EVENT_SCHEMA: dict[str, Any] = {
    "title": "cranegw.Event",
    "description": "state transitions, faults, target changes, operator commands (accepted or refused)",
    "type": "object",
    "properties": {
        "time_s": {"type": "number", "description": "daemon clock, s"},
        "kind": {"type": "string", "enum": list(EVENT_KINDS)},
        "message": {"type": "string"},
        "data": {"type": "object"},
    },
}

CHANNELS = {TICK_TOPIC: TICK_SCHEMA, EVENT_TOPIC: EVENT_SCHEMA, FRAMES_TOPIC: FRAME_SCHEMA}
SINKS = {"thread": ThreadLogSink, "process": ProcessLogSink}


def event_message(event: Event) -> dict[str, Any]:
    """The event-channel message of a gateway event."""
    return {"time_s": event.time, "kind": event.kind, "message": event.message, "data": event.data}


def _ns(t: float) -> int:
    return round(t * 1e9)


class DaemonLog:
    """Connects a GatewayDaemon's hooks to a `LogSink`.

    `writer`: "thread" (`ThreadLogSink`) or "process" (`ProcessLogSink`: the writer's JSON and zstd work
    on another core; what a lockstep run that logs faster than real time wants).
    """

    def __init__(self, cfg: Config, log_dir: str, writer: str = "thread", **sink_options: Any):
        if writer not in SINKS:
            raise ValueError(f"writer must be one of {', '.join(SINKS)}, not {writer!r}")
        self.sink: LogSink = SINKS[writer](log_dir, CHANNELS, run_metadata(cfg), **sink_options)
        self._describe = frame_describer(cfg)

    @classmethod
    def over(cls, sink: LogSink, cfg: Config | None = None) -> DaemonLog:
        """The same hooks over another sink (bench.logging records the messages in memory)."""
        log = cls.__new__(cls)
        log.sink = sink
        log._describe = frame_describer(cfg) if cfg is not None else None
        return log

    def attach(self, daemon: Any) -> None:
        daemon.on_tick.append(self.tick)
        daemon.on_event.append(self.event)
        daemon.on_frame.append(self.frame)
        daemon.backpressure.append(self.backlogged)

    def backlogged(self) -> bool:
        """About a second of logging at 5 ms is queued: a lockstep simulation waits for the writer."""
        return self.sink.backlogged()

    def tick(self, record: dict[str, Any]) -> None:
        self.sink.log(TICK_TOPIC, time.time_ns(), record, _ns(record["time_s"]))

    def event(self, event: Event) -> None:
        self.sink.log(EVENT_TOPIC, time.time_ns(), event_message(event), _ns(event.time))

    def frame(self, at: float, msg: can.Message, direction: str) -> None:
        message = frame_message(msg, direction.split(":")[0])
        if self._describe is not None and not msg.is_error_frame:
            decoded = self._describe(msg.arbitration_id, bytes(msg.data))
            if decoded is not None:
                message["decoded"] = decoded
        self.sink.log(FRAMES_TOPIC, time.time_ns(), message, _ns(at))

    def close(self) -> None:
        self.sink.close()
