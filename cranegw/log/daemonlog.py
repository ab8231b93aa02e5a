"""What the daemon logs to MCAP: its channels and the hooks that fill them.

Channels: `/cranegw/tick` (the tick record, `cranegw.gateway.record`), `/cranegw/event` (the gateway's
events), `/cranegw/log` (the same events as `foxglove.Log`, for the Log panels of Foxglove and
Lichtblick), `/can/frames` (every frame received and sent, with the protocol's own reading of it where
the protocol gives one: CANopen frames per node and object; the frames logged one after another go in
one message) and `/scene` (the crane, its zones, path and targets in Foxglove's 3D panel, `cranegw.log.scene`,
every `daemon.scene_interval_s`: `SceneFeed`). The publish time of a message is the gateway's own clock at
the moment it happened (ns), and its sequence number the order of the hooks: `cranegw replay --rerun` feeds
the frames and requests back into a gateway at those times, in that order. Log time is the wall clock (ns
since the epoch); in lockstep it is the crane time (the gateway clock, from 0), and so are the frames' bus
stamps, so that a viewer's timeline shows the crane's seconds, not the few wall seconds a lockstep run takes.

The hooks are cheap: a frame is kept as a tuple (`frameblock.frame_row`) that the log's writer makes its
dict of (`FrameRows`), and a tick's messages go to the sink in one hand-over; in lockstep those of
`LOCKSTEP_HOLD_TICKS` ticks together (an event or the close hands over what is held at once); a scene is
handed over as its values (`Scene`), whose message the writer makes. Any other sink (the live view) gets
every message as its dict, one by one, but a scene as its `Scene` (made only for a subscriber).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import Any

import can

from cranegw.config import Config, axis_names, field_name
from cranegw.gateway import Gateway
from cranegw.gateway.events import EVENT_KINDS, Event, event_level
from cranegw.gateway.record import tick_decimals, tick_schema
from cranegw.log.canframes import FRAMES_TOPIC
from cranegw.log.frameblock import FrameRows, frame_row, frames_schema
from cranegw.log.metadata import run_metadata
from cranegw.log.scene import SCENE_SCHEMA, SCENE_TOPIC, CranePose, Scene, crane_geometry
from cranegw.log.sinks import LogSink, ProcessLogSink, ThreadLogSink
from cranegw.protocol import describes_frames, frame_describer

TICK_TOPIC = "/cranegw/tick"
EVENT_TOPIC = "/cranegw/event"
LOG_TOPIC = "/cranegw/log"

# the keys of an event's `data` (each kind has a few), for the viewers' path completion: key → (type, meaning).
# `old`, `new` and `target` are not declared, as their type depends on the kind (a state's name, a target in m,
# a list of rope lengths, a command's argument): a schema property has one type.
EVENT_DATA: dict[str, tuple[str, str]] = {
    "accepted": ("boolean", "command: accepted (or refused)"),
    "action": ("string", "zone: add or remove"),
    "axis": ("string", "target: the axis (trolley, bridge, hoist)"),
    "boot": ("string", "protocol: a CANopen boot's step or wait"),
    "bytes": ("integer", "audit: bytes of replies a peer left unread"),
    "cause": ("string", "log: why logging stopped (disk_full, file_removed, writer_died, …)"),
    "cleared": ("string", "fault, sensor, mode: what a reset or a return cleared"),
    "client": ("integer", "audit: the live-view client"),
    "clearance_m": ("number", "anticollision: the measured load's distance to the zone's box, m"),
    "command": ("string", "command: the operator command"),
    "count": ("integer", "audit: how many times since the last report"),
    "cycle": ("string", "cycle: the cycle's name"),
    "duration_s": ("number", "log: how long logging was stopped, s"),
    "entries": ("integer", "cycle: how many entries the cycle has"),
    "entry": ("string", "cycle: the entry's name"),
    "error_code": ("integer", "protocol: the drive's error code (0x603F)"),
    "failure": ("string", "bus: receive or send"),
    "file": ("string", "log: the file being written; zone: the state file"),
    "frame_index": ("integer", "bus: the tick's frame that could not be sent"),
    "gid": ("integer", "audit: the peer's group id"),
    "heartbeat_lost": ("boolean", "protocol: a node's heartbeat lost (or back)"),
    "index": ("integer", "cycle: the entry's number in the list, from 1"),
    "leg": ("object", "path: the leg's plan (rope lengths, lift height, travel delay, lowering start, zones crossed)"),
    "lost": ("integer", "log: messages lost"),
    "margin_m": ("number", "anticollision: the zone's margin, m"),
    "mode": ("string", "mode: the operational mode a lapse concerns"),
    "node": ("integer", "protocol: the CANopen node ID"),
    "override": ("boolean", "mode: the operator's deflection ended an automatic move"),
    "phase": ("string", "path: the phase issued (travel, rope) or cancelled"),
    "peer": ("string", "audit: the metrics scraper"),
    "persisted": ("boolean", "zone: the state file written (false: the zones hold until a restart)"),
    "pid": ("integer", "audit: the peer's process id"),
    "reaction": ("string", "sensor: the configured swing-loss reaction"),
    "reason": ("string", "fault, sensor, mode, sway, bus, audit, log, cycle, zone: why"),
    "repeat": ("integer", "cycle: its rounds"),
    "request": ("string", "audit: the refused request (its first 200 bytes)"),
    "reset_time_s": ("number", "sensor: when the control law restarted, s"),
    "resumed_in": ("string", "log: the file logging resumed in"),
    "round": ("integer", "cycle: the round, from 1"),
    "server": ("string", "audit: the server that refused (liveview, metrics)"),
    "source": ("string", "mode: where the manual command came from (the socket, the master switch)"),
    "speed_fraction": ("number", "mode: the bypass's fraction of the rated speed"),
    "speed_limit_m_s": ("number", "sensor, mode: the speed limit in force, m/s"),
    "state": ("string", "cycle: the entry's state (pending, active, reached, skipped) or the cycle's (running, "
                        "done, stopped, ended)"),
    "swing_deg": ("number", "cycle: the measured swing magnitude on arrival, °"),
    "swing_source": ("string", "sensor: measured or model"),
    "trip": ("string", "anticollision: margin (a controlled stop) or collision (a fault)"),
    "uid": ("integer", "audit: the peer's user id"),
    "waiting": ("boolean", "cycle: the entry waits for the operator's confirmation"),
    "warning": ("boolean", "protocol: a drive's warning bit set (or cleared)"),
    "writing": ("boolean", "log: logging is being written"),
    "zone": ("object", "zone: the zone added or removed (the config entry's keys)"),
    "zone_name": ("string", "anticollision: the zone"),
}
EVENT_SCHEMA: dict[str, Any] = {
    "title": "cranegw.Event",
    "description": "state transitions, faults, target changes, operator commands (accepted or refused)",
    "type": "object",
    "properties": {
        "time_s": {"type": "number", "description": "daemon clock, s"},
        "kind": {"type": "string", "enum": list(EVENT_KINDS)},
        "message": {"type": "string"},
        "data": {"type": "object", "description": "the event's details (keys depend on the kind; also old, new "
                                                  "and target, whose type depends on it)",
                 "properties": {key: {"type": kind, "description": doc, **({"properties": {}} if kind == "object"
                                                                             else {})}
                                for key, (kind, doc) in EVENT_DATA.items()}},
    },
}
# the keys of `data` left undeclared (see EVENT_DATA)
EVENT_DATA_UNTYPED = ("old", "new", "target")

# Foxglove's well-known log message (the schema name and field names are what its Log panel reads)
FOXGLOVE_LEVELS = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}
FOXGLOVE_LOG_SCHEMA: dict[str, Any] = {
    "title": "foxglove.Log",
    "description": "a gateway event as a log line",
    "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "description": "when it happened (log time)",
                      "properties": {"sec": {"type": "integer", "minimum": 0},
                                     "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}},
        "level": {"title": "foxglove.LogLevel", "description": "log level",
                  "oneOf": [{"title": name, "const": value} for name, value in FOXGLOVE_LEVELS.items()]},
        "message": {"type": "string", "description": "the event's message"},
        "name": {"type": "string", "description": "the event's kind, e.g. cranegw.fault"},
        "file": {"type": "string", "description": "unused (empty)"},
        "line": {"type": "integer", "minimum": 0, "description": "unused (0)"},
    },
}



def channels(cfg: Config) -> dict[str, dict[str, Any]]:
    """The daemon's channels for the configured crane (the tick record names every axis's fields) and protocol
    (its frames with its own reading of them, where it gives one)."""
    out = {TICK_TOPIC: tick_schema(axis_names(cfg), cfg.hoist.drive != "none"), EVENT_TOPIC: EVENT_SCHEMA,
           LOG_TOPIC: FOXGLOVE_LOG_SCHEMA, FRAMES_TOPIC: frames_schema(describes_frames(cfg))}
    if cfg.daemon.scene_interval_s > 0:
        out[SCENE_TOPIC] = SCENE_SCHEMA
    return out


def decimals(cfg: Config) -> dict[str, dict[str, int]]:
    """The decimals the log writes of each channel's rounded fields."""
    return {TICK_TOPIC: tick_decimals(axis_names(cfg), cfg.hoist.drive != "none")}
SINKS = {"thread": ThreadLogSink, "process": ProcessLogSink}
LOCKSTEP_HOLD_TICKS = 10     # 50 ms of crane time at 5 ms ticks, a few ms of wall time

log = logging.getLogger("cranegw")


def event_message(event: Event) -> dict[str, Any]:
    """The event-channel message of a gateway event."""
    return {"time_s": event.time, "kind": event.kind, "message": event.message, "data": event.data}


def log_message(event: Event, log_time_ns: int) -> dict[str, Any]:
    """The `foxglove.Log` message of a gateway event."""
    return {"timestamp": {"sec": log_time_ns // 1_000_000_000, "nsec": log_time_ns % 1_000_000_000},
            "level": FOXGLOVE_LEVELS[event_level(event)], "message": event.message,
            "name": f"cranegw.{event.kind}", "file": "", "line": 0}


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
        sink = SINKS[writer](log_dir, channels(cfg), run_metadata(cfg), decimals=decimals(cfg), **sink_options)
        self._setup(sink, cfg)
        self.watch = LogWatch(sink)

    @classmethod
    def over(cls, sink: LogSink, cfg: Config) -> DaemonLog:
        """The same hooks over another sink (bench.logging records the messages in memory)."""
        daemon_log = cls.__new__(cls)
        daemon_log._setup(sink, cfg)
        daemon_log.watch = None
        return daemon_log

    def _setup(self, sink: LogSink, cfg: Config) -> None:
        self.sink = sink
        self.crane_time = cfg.daemon.tick_source == "lockstep"
        self.interface = cfg.bus.channel
        self._rows: list[tuple] = []          # the pending frames (`frame_row`)
        self._frames_times = (0, 0)           # log time and publish time of the first pending frame
        self._describe = frame_describer(cfg)
        # the log's own writers make the frames' dicts in the writer and take a tick's messages in one hand-over;
        # any other sink (the live view) gets the messages one by one, as they are read
        self._writer_sink = isinstance(sink, ThreadLogSink | ProcessLogSink)
        # in lockstep the ticks' messages are handed over `LOCKSTEP_HOLD_TICKS` ticks at a time (a write to
        # the writer process's pipe costs about as much as a tick's frames); in real time every tick's at once
        self._hold = LOCKSTEP_HOLD_TICKS if self.crane_time and self._writer_sink else 1
        self._held: list[tuple[str, int, Any, int]] = []
        self._held_ticks = 0
        self._cfg = cfg
        self.scene: SceneFeed | None = None   # the daemon's scene, once attached to one (it draws its gateway)

    def attach(self, daemon: Any) -> None:
        daemon.on_tick.append(self.tick)
        daemon.on_event.append(self.event)
        daemon.on_frame.append(self.frame)
        daemon.backpressure.append(self.backlogged)
        if self._cfg.daemon.scene_interval_s > 0:
            self.scene = SceneFeed(self._cfg, daemon.gateway)
        if self.watch is not None:
            self.watch.attach(daemon)

    def backlogged(self) -> bool:
        """About a second of logging at 5 ms is queued: a lockstep simulation waits for the writer."""
        return self.sink.backlogged()

    def _log_ns(self, publish_ns: int) -> int:
        return publish_ns if self.crane_time else time.time_ns()

    def _frames_entry(self) -> tuple[str, int, Any, int]:
        """The pending frames as a message to log (and none pending any more)."""
        log_ns, publish_ns = self._frames_times
        rows = FrameRows(self.interface, self._rows)
        self._rows = []
        return FRAMES_TOPIC, log_ns, rows if self._writer_sink else rows.message(), publish_ns

    def _log(self, entries: list[tuple[str, int, Any, int]]) -> None:
        """Hand `entries` to the sink now, after what is held."""
        if self._held:
            entries = self._held + entries
            self._held = []
        self._held_ticks = 0
        if self._writer_sink:
            if entries:
                self.sink.log_all(entries)
        else:
            for entry in entries:
                self.sink.log(*entry)

    def tick(self, record: dict[str, Any]) -> None:
        publish = _ns(record["time_s"])
        entry = (TICK_TOPIC, self._log_ns(publish), record, publish)
        entries = [self._frames_entry(), entry] if self._rows else [entry]
        if self.scene is not None and record["time_s"] >= self.scene.next_s:
            entries.append((SCENE_TOPIC, entry[1], self.scene.scene(record, entry[1]), publish))
        self._held_ticks += 1
        if self._held_ticks < self._hold:
            self._held += entries
        else:
            self._log(entries)

    def event(self, event: Event) -> None:
        publish = _ns(event.time)
        log_ns = self._log_ns(publish)
        entries = [self._frames_entry()] if self._rows else []
        entries += [(EVENT_TOPIC, log_ns, event_message(event), publish),
                    (LOG_TOPIC, log_ns, log_message(event, log_ns), publish)]
        self._log(entries)

    def frame(self, at: float, msg: can.Message, direction: str) -> None:
        publish = _ns(at)
        if not self._rows:
            self._frames_times = (self._log_ns(publish), publish)
        decoded = None
        if self._describe is not None and not msg.is_error_frame:
            decoded = self._describe(msg.arbitration_id, bytes(msg.data))
        self._rows.append(frame_row(msg, direction.split(":")[0], publish - self._frames_times[1],
                                    at if self.crane_time else msg.timestamp, decoded))

    def close(self) -> None:
        self._log([self._frames_entry()] if self._rows else [])
        self.sink.close()
        if self.watch is not None:
            self.watch.closed()


class SceneFeed:
    """The `/scene` messages of a daemon's ticks (`cranegw.log.scene`): one at the first tick and then at most
    every `daemon.scene_interval_s` of the gateway's clock, from the tick record (the crane's pose) and the
    gateway's zones, its leg under way and the targets of its cycle while one runs. Between two messages a tick
    costs one comparison; a message's tick the `Scene` tuple (the writer, or a subscribed live view, makes the
    message of it)."""

    PATH_STEP_S = 0.1       # the planned path's points, s apart

    def __init__(self, cfg: Config, gateway: Gateway):
        self.interval_s = cfg.daemon.scene_interval_s
        self.crane = crane_geometry(cfg)
        self.next_s = -math.inf              # the tick time from which the next message is due
        self._scheduled_s = -math.inf
        self._slack_s = cfg.daemon.period_s / 2    # a tick's time within half a period counts as on time
        self.gateway = gateway
        axes = axis_names(cfg)
        self._positions = [field_name(axis, "trolley_position_m") for axis in axes]
        self._swings = [field_name(axis, "swing_angle_rad") for axis in axes]
        self._rope_m = None if cfg.hoist.drive != "none" else cfg.crane.rope_length_m   # None: the hoist's reading
        self._shown: frozenset[str] = frozenset()
        self._leg: Any = None
        self._path: tuple[tuple[float, float, float], ...] = ()

    def pose(self, record: dict[str, Any]) -> CranePose | None:
        """The crane's measured pose in a tick record; None while a reading is missing (none received yet)."""
        positions = [record.get(name) for name in self._positions]
        swings = [record.get(name) for name in self._swings]
        rope = self._rope_m if self._rope_m is not None else record.get("rope_length_m")
        if rope is None or None in positions or None in swings:
            return None
        return CranePose(tuple(positions), rope, tuple(swings))

    def path(self, now: float) -> tuple[tuple[float, float, float], ...]:
        """The planned path of the hook while its leg is under way (its points made once per leg)."""
        leg = self.gateway.leg if not self.gateway.leg_done(now) else None
        if leg is not self._leg:
            self._leg = leg
            self._path = leg.points(self.PATH_STEP_S) if leg is not None else ()
        return self._path

    def scene(self, record: dict[str, Any], log_ns: int) -> Scene:
        """The scene at this tick, for the log's writer to make its message of (the next one due an interval
        later)."""
        now = record["time_s"]
        self._scheduled_s += self.interval_s
        if self._scheduled_s <= now:        # the first message, or the clock jumped: count from now
            self._scheduled_s = now + self.interval_s
        self.next_s = self._scheduled_s - self._slack_s
        cycle = self.gateway.cycle
        scene = Scene(log_ns, self.crane, self.pose(record), self.gateway.zones.all(), self.path(now),
                      cycle.targets() if cycle.running else (), self._shown)
        self._shown = scene.ids()
        return scene


class LogWatch:
    """Tells the daemon when its log stops being written and when it resumes (a `log` event each time), and
    gives the log's part of the status (`status --json`'s `log`). Watched every tick: a few attribute reads
    while nothing changes."""

    def __init__(self, sink: ThreadLogSink | ProcessLogSink):
        self.sink = sink
        self._version = 0
        self._report: Callable[[Event], None] | None = None

    def attach(self, daemon: Any) -> None:
        daemon.on_tick.append(self.tick)
        daemon.status_sections["log"] = self.status
        self._report = daemon.shell_event

    def status(self) -> dict[str, Any]:
        return {**self.sink.health(), "dropped": self.sink.dropped}

    def tick(self, record: dict[str, Any]) -> None:
        version = self.sink.watch()
        if version != self._version:
            self._version = version
            self._report(self.event(record["time_s"]))

    def event(self, at: float) -> Event:
        """The `log` event of the log's health now: stopped (why, what is lost so far) or resumed (after how
        long, in which file, what was lost)."""
        health = self.sink.health()
        if not health["writing"]:
            return Event(at, "log", f"logging stopped: {health['reason']}; messages are dropped and counted until "
                         "it resumes", {"writing": False, "cause": health["cause"], "reason": health["reason"],
                                        "lost": health["lost"], "file": health["file"]})
        last = health["last_outage"]
        return Event(at, "log", f"logging resumed in {last['resumed_in']} after {last['duration_s']:.1f} s: "
                     f"{last['lost']} messages lost ({last['reason']})", {"writing": True, **last})

    def closed(self) -> None:
        health = self.sink.health()
        if not health["writing"]:
            log.warning("the MCAP log was stopped at the end (%s): %d messages lost", health["reason"],
                        health["lost"])
