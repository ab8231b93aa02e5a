"""The gateway daemon: the imperative shell around `Gateway` (bus, clock, ticks, hooks for log and socket).

The tick source is `daemon.tick_source` (`cranegw.io.ticksource`): timer, lockstep or sync. Hooks:
`on_tick(record)`, `on_event(event)`, `on_frame(time, message, direction)` with direction "tx", "rx" or
"rx:<classification>", and `backpressure` (lockstep waits while one is true).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import os
import time
from collections.abc import AsyncIterator, Callable
from typing import Any

import can

from cranegw.config import Config
from cranegw.core.tickstats import TickStats
from cranegw.daemon import sdnotify
from cranegw.gateway import Event, Gateway, GatewayState
from cranegw.gateway.events import event_level
from cranegw.io.bus import BusError, BusPort
from cranegw.io.clock import Clock, MonotonicClock, VirtualClock
from cranegw.io.ticksource import Tick, lockstep_ticks, sync_ticks, timer_ticks
from cranegw.protocol.base import POSITION, SWING, Frame

log = logging.getLogger("cranegw")

# the events after which the line `systemctl status` shows has changed
STATUS_EVENTS = frozenset({"state", "fault", "target", "sensor", "log", "cycle"})


def service_status(gateway: Gateway) -> str:
    """The one line systemd shows for the service (STATUS=): before READY what it waits for; then the state,
    with a fault's reason, where the axes hold or move to (m), the cycle that runs, and a degraded swing source."""
    if not gateway.ready():
        waiting = ", ".join(slot.spec.label for slot in gateway.inputs.values()
                            if slot.spec.kind in (POSITION, SWING) and slot.received_at is None)
        return f"starting: waiting for the first frames of the {waiting}"
    state = gateway.state
    if state is GatewayState.FAULT:
        text = f"FAULT: {gateway.fault}; reset to clear"
    elif state.active:
        where = ", ".join(("" if len(gateway.axes) == 1 else f"{axis.name} ") +
                          ("—" if axis.target is None else f"{axis.target:.4f} m") for axis in gateway.axes)
        text = f"{state.value} {'to' if state is GatewayState.MOVING else 'at'} {where}"
    else:
        text = state.value
    cycle = gateway.cycle
    if cycle.running:
        entry = cycle.cycle.entries[cycle.index]
        text += (f"; cycle {cycle.cycle.name} round {cycle.round}/{cycle.cycle.repeat}, entry {cycle.index + 1}/"
                 f"{len(cycle.cycle.entries)} ({entry.name}) {cycle.phase}")
    if gateway.swing_loss.reason is not None:
        text += f"; degraded: {gateway.swing_loss.reason}"
    return text


class GatewayDaemon:
    """Runs one `Gateway` on one bus until `stop()`."""

    def __init__(self, cfg: Config, bus: can.BusABC):
        self.cfg = cfg
        self.bus = bus
        self.gateway = Gateway(cfg)
        self.tick_source = cfg.daemon.tick_source
        self.period = cfg.daemon.period_s
        self.clock: Clock = VirtualClock() if self.tick_source == "lockstep" else MonotonicClock()
        self.stats = TickStats()
        self.on_tick: list[Callable[[dict[str, Any]], None]] = []
        self.on_event: list[Callable[[Event], None]] = []
        self.on_frame: list[Callable[[float, can.Message, str], None]] = []
        # lockstep only: a simulation waits for these (e.g. a log writer's backlog) instead of dropping
        self.backpressure: list[Callable[[], bool]] = []
        # the shells' own parts of the status reply (the log's health), and their events (`shell_event`)
        self.status_sections: dict[str, Callable[[], dict[str, Any]]] = {}
        self._shell_events: list[Event] = []
        self.port: BusPort | None = None
        self._stopping = asyncio.Event()
        self._ready_sent = False
        self._watchdog_interval: float | None = None
        self._last_watchdog = 0.0

    def now(self) -> float:
        """The daemon's clock (s): the monotonic clock, or the trajectory time in lockstep."""
        return self.clock.now()

    @property
    def ticks(self) -> int:
        return self.gateway.tick_index

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        """An operator command (the control socket calls this); the reply as a dict."""
        reply = self.gateway.request(self.now(), command, target).as_dict()
        if command == "status":
            reply["tick_stats"] = self.stats.summary()
            for name, section in self.status_sections.items():
                reply[name] = section()
        self._flush_events()
        return reply

    def shell_event(self, event: Event) -> None:
        """An event of the daemon's shell (the log stopped or resumed): to the hooks with the gateway's."""
        self._shell_events.append(event)

    def stop(self) -> None:
        self._stopping.set()

    async def controlled_stop(self, timeout_s: float = 20.0) -> None:
        """SIGTERM: brake with the anti-sway stop, wait until at rest (or the timeout), then end."""
        if self.gateway.state.active:
            self.request("stop")
            deadline = time.monotonic() + timeout_s
            while self.gateway.state is GatewayState.MOVING and time.monotonic() < deadline:
                await asyncio.sleep(self.period)
        if self.gateway.state in (GatewayState.HOLDING, GatewayState.ENABLING):
            self.request("disable")
        await asyncio.sleep(3 * self.period)  # let the disabled commands go out
        self.stop()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self.port = BusPort(self.bus, loop, self.clock)
        self.port.start()
        self._watchdog_interval = sdnotify.watchdog_timeout_s(os.environ, os.getpid())
        sdnotify.status(service_status(self.gateway))
        gc.collect()
        gc.freeze()  # start-up garbage is never collected again: no long GC pauses in the loop
        periodic: list[can.broadcastmanager.CyclicSendTaskABC] = []
        try:
            self._send(self.gateway.protocol.start(self.now()))
            periodic = self._start_periodic()
            async for tick in self._ticks():
                self._tick(tick)
            for task in periodic:
                task.stop()
            periodic = []
            self._send(self.gateway.protocol.stop(self.now()))
        finally:
            for task in periodic:
                task.stop()
            self.port.close()
            gc.unfreeze()

    def _start_periodic(self) -> list[can.broadcastmanager.CyclicSendTaskABC]:
        """The protocol's periodic frames through the interface's own sender (on socketcan the kernel's
        broadcast manager: a SYNC at the period, whatever the loop does)."""
        tasks = []
        for frame, period in self.gateway.protocol.periodic_frames():
            msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False)
            try:
                tasks.append(self.bus.send_periodic(msg, period))
            except Exception as exc:  # no broadcast manager, a closed socket: the daemon cannot run as configured
                for task in tasks:
                    task.stop()
                raise BusError(f"periodic send of 0x{frame.arbitration_id:03X} every {period * 1000:g} ms failed: "
                               f"{exc}") from exc
            log.info("0x%03X every %g ms by the interface's periodic sender", frame.arbitration_id, period * 1000)
        return tasks

    def _ticks(self) -> AsyncIterator[Tick]:
        if self.tick_source == "timer":
            return timer_ticks(self.period, self._stopping)
        if self.tick_source == "lockstep":
            return lockstep_ticks(self.clock, self.period, self.cfg.daemon.lockstep_wait_s, self.port, self._drain,
                                  self.gateway.lockstep_complete, self.backpressure, self._stopping)
        sync_id = self.gateway.protocol.sync_id
        if sync_id is None:
            raise BusError(f"daemon.tick_source = sync, but the {self.gateway.protocol.name} protocol has no SYNC "
                           "frame")
        return sync_ticks(self.port, sync_id, self.period, self._stopping)

    def _drain(self) -> None:
        port, gw = self.port, self.gateway
        port.poll()
        while port.rx:
            received_at, msg = port.rx.popleft()
            status = gw.on_frame(received_at, msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                                 msg.is_error_frame, msg.is_remote_frame)
            for hook in self.on_frame:
                hook(received_at, msg, "rx" if status is None else f"rx:{status}")
        if port.error is not None:
            gw.on_bus_failure(self.now(), f"receive failed: {port.error!r}")
            port.error = None

    def _send(self, frames: list[Frame]) -> None:
        """Frames outside the tick (start-up, shut-down): sent as far as the bus takes them."""
        for frame in frames:
            try:
                self.port.send(frame.arbitration_id, frame.data)
            except BusError as exc:
                log.warning("%s", exc)
                return

    def _tick(self, tick: Tick) -> None:
        gw, now = self.gateway, tick.time_s
        self._drain()
        frames, record = gw.tick(now, tick.missed)
        for index, frame in enumerate(frames):
            handed_to_bus = time.time()
            try:
                self.port.send(frame.arbitration_id, frame.data)
            except BusError as exc:
                gw.on_send_failure(now, str(exc), index)
                break  # the rest of this tick is dropped, never queued: the next tick sends fresh frames
            if index == 0:
                gw.on_sent()
            if self.on_frame:
                # stamped when handed to the bus, as a receiver's stamp is taken when it came off it
                msg = can.Message(timestamp=handed_to_bus, arbitration_id=frame.arbitration_id, data=frame.data,
                                  is_extended_id=frame.is_extended_id, is_rx=False)
                for hook in self.on_frame:
                    hook(now, msg, "tx")
        done_ns = time.monotonic_ns()
        lateness = (tick.wake_ns - tick.deadline_ns) / 1e9
        compute = (done_ns - tick.wake_ns) / 1e9
        self.stats.add(lateness, compute, tick.missed)
        record["deadline_ns"] = tick.deadline_ns
        record["wake_ns"] = tick.wake_ns
        record["lateness_s"] = lateness
        record["compute_s"] = compute
        for hook in self.on_tick:
            hook(record)
        self._flush_events()
        self._service_notify()

    def _flush_events(self) -> None:
        changed = False
        events = self.gateway.drain_events()
        if self._shell_events:
            events, self._shell_events = [*events, *self._shell_events], []
        for event in events:
            log.log(logging.getLevelName(event_level(event)), "%s: %s", event.kind, event.message)
            changed = changed or event.kind in STATUS_EVENTS
            for hook in self.on_event:
                hook(event)
        if changed and self._ready_sent:
            sdnotify.status(self._status_line())

    def _status_line(self) -> str:
        """`service_status`, and while the log is not written, that logging stopped and why."""
        line = service_status(self.gateway)
        log_section = self.status_sections.get("log")
        if log_section is not None and not (health := log_section())["writing"]:
            line += f"; logging stopped: {health['reason']}"
        return line

    def _service_notify(self) -> None:
        if not self._ready_sent and self.gateway.ready():
            self._ready_sent = True
            sdnotify.ready()
            sdnotify.status(self._status_line())
        if self._watchdog_interval:
            wall = time.monotonic()
            if wall - self._last_watchdog >= self._watchdog_interval / 2:
                self._last_watchdog = wall
                sdnotify.watchdog()
