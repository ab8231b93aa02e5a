"""The gateway daemon: the imperative shell around `Gateway` (bus, clock, ticks, hooks for log and socket).

Tick sources:
- `timer`: the daemon's own deadline clock (a timerfd at the configured period): production.
- `lockstep`: each complete set of sensor frames (encoder, swing, status) triggers exactly one tick and
  the trajectory time advances one period per tick: deterministic and as fast as the frames flow.
- `sync`: an external SYNC frame triggers the tick (time: the receive time on the monotonic clock).
"""

from __future__ import annotations

import asyncio
import gc
import logging
import os
import time
from collections.abc import Callable
from typing import Any

import can

from cranegw import sdnotify
from cranegw.bus import BusError, BusPort
from cranegw.config import Config
from cranegw.gateway import DriveState, Event, Gateway
from cranegw.ticker import PeriodicTicker
from cranegw.tickstats import TickStats

log = logging.getLogger("cranegw")

LOCKSTEP_WAIT_S = 1.0   # wall time a lockstep tick waits for its sensor frames before ticking without them


class GatewayDaemon:
    """Runs one `Gateway` on one bus until `stop()`; `on_tick`/`on_event`/`on_frame` hooks feed the log."""

    def __init__(self, cfg: Config, bus: can.BusABC, planner_kind: str | None = None,
                 tick_source: str | None = None):
        self.cfg = cfg
        self.bus = bus
        self.gateway = Gateway(cfg, planner_kind=planner_kind)
        self.tick_source = tick_source or cfg.daemon.tick_source
        self.period = cfg.daemon.period_s
        self.stats = TickStats()
        self.on_tick: list[Callable[[dict[str, Any]], None]] = []
        self.on_event: list[Callable[[Event], None]] = []
        self.on_frame: list[Callable[[float, can.Message, str], None]] = []
        # lockstep only: a simulation waits for these (e.g. a log writer's backlog) instead of dropping
        self.backpressure: list[Callable[[], bool]] = []
        self.port: BusPort | None = None
        self._stopping = asyncio.Event()
        self._ready_sent = False
        self._virtual_time = 0.0
        self._watchdog_interval = None
        self._last_watchdog = 0.0
        self.stop_requested_at: float | None = None

    def now(self) -> float:
        """The daemon's clock (s): the monotonic clock, or the trajectory time in lockstep."""
        return self._virtual_time if self.tick_source == "lockstep" else time.monotonic()

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        """An operator command (the control socket calls this); the reply as a dict."""
        reply = self.gateway.request(self.now(), command, target).as_dict()
        if command == "status":
            reply["tick_stats"] = self.stats.summary()
        self._flush_events()
        return reply

    def stop(self) -> None:
        self._stopping.set()

    async def controlled_stop(self, timeout_s: float = 20.0) -> None:
        """SIGTERM: brake with the anti-sway stop, wait until at rest (or the timeout), then end."""
        if self.gateway.state in (DriveState.MOVING, DriveState.HOLDING):
            self.request("stop")
            deadline = time.monotonic() + timeout_s
            while self.gateway.state is DriveState.MOVING and time.monotonic() < deadline:
                await asyncio.sleep(self.period)
        if self.gateway.state is DriveState.HOLDING:
            self.request("disable")
        await asyncio.sleep(3 * self.period)  # let the disabled commands go out
        self.stop()

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self.port = BusPort(self.bus, loop, self.now if self.tick_source == "lockstep" else time.monotonic)
        self.port.start()
        self._watchdog_interval = sdnotify.watchdog_timeout_s(os.environ, os.getpid())
        gc.collect()
        gc.freeze()  # start-up garbage is never collected again: no long GC pauses in the loop
        try:
            if self.tick_source == "timer":
                await self._run_timer()
            elif self.tick_source == "lockstep":
                await self._run_lockstep()
            else:
                await self._run_sync()
        finally:
            self.port.close()
            gc.unfreeze()

    async def _run_timer(self) -> None:
        ticker = PeriodicTicker(self.period)
        try:
            while not self._stopping.is_set():
                deadline_ns, missed = await ticker.wait()
                wake_ns = time.monotonic_ns()
                self._tick(deadline_ns / 1e9, missed, wake_ns, deadline_ns)
        finally:
            ticker.close()

    async def _run_lockstep(self) -> None:
        gw = self.gateway
        self._virtual_time = 0.0
        while not self._stopping.is_set():
            waited = time.monotonic()
            self._drain()
            while not self._sensor_set_complete() and not self._stopping.is_set():
                remaining = LOCKSTEP_WAIT_S - (time.monotonic() - waited)
                if remaining <= 0:
                    break
                await self.port.wait(remaining)
                self._drain()
            if self._stopping.is_set():
                break
            while any(busy() for busy in self.backpressure) and not self._stopping.is_set():
                await asyncio.sleep(0.001)
            wake_ns = time.monotonic_ns()
            self._tick(self._virtual_time, 0, wake_ns, wake_ns)
            self._virtual_time = gw.tick_index * self.period
            await asyncio.sleep(0)

    def _sensor_set_complete(self) -> bool:
        """The drive's status closes a period's frames (the drive sends it last); the encoder must be in too.
        A lost swing sensor then does not hold lockstep up (it is supervised like any other input)."""
        inputs = self.gateway.inputs
        return inputs["encoder"].fresh and ("status" not in inputs or inputs["status"].fresh)

    async def _run_sync(self) -> None:
        sync_id = self.gateway.codec.arbitration_id("sync")
        while not self._stopping.is_set():
            self.port.poll()
            syncs = sum(1 for _, m in self.port.rx if m.arbitration_id == sync_id and not m.is_extended_id)
            if not syncs:
                await self.port.wait(3 * self.period)
                continue
            wake_ns = time.monotonic_ns()
            self._tick(time.monotonic(), syncs - 1, wake_ns, wake_ns)  # SYNCs queued behind the first: missed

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

    def _tick(self, now: float, missed: int, wake_ns: int, deadline_ns: int) -> None:
        gw = self.gateway
        self._drain()
        frames, record = gw.tick(now, missed)
        for index, (arbitration_id, data) in enumerate(frames):
            try:
                self.port.send(arbitration_id, data)
            except BusError as exc:
                gw.on_send_failure(now, str(exc))
                break  # the rest of this tick is dropped, never queued: the next tick sends fresh frames
            if index == 0:
                gw.on_sent()
            if self.on_frame:
                msg = can.Message(timestamp=time.time(), arbitration_id=arbitration_id, data=data, is_extended_id=False)
                for hook in self.on_frame:
                    hook(now, msg, "tx")
        done_ns = time.monotonic_ns()
        lateness = (wake_ns - deadline_ns) / 1e9
        compute = (done_ns - wake_ns) / 1e9
        self.stats.add(lateness, compute, missed)
        record["deadline_ns"] = deadline_ns
        record["wake_ns"] = wake_ns
        record["lateness_s"] = lateness
        record["compute_s"] = compute
        for hook in self.on_tick:
            hook(record)
        self._flush_events()
        self._service_notify()

    def _flush_events(self) -> None:
        for event in self.gateway.drain_events():
            level = logging.WARNING if event.kind == "fault" else logging.INFO
            log.log(level, "%s: %s", event.kind, event.message)
            for hook in self.on_event:
                hook(event)

    def _service_notify(self) -> None:
        if not self._ready_sent and self.gateway.ready():
            self._ready_sent = True
            sdnotify.ready()
            sdnotify.status(f"ready, {self.gateway.state.value}")
        if self._watchdog_interval:
            wall = time.monotonic()
            if wall - self._last_watchdog >= self._watchdog_interval / 2:
                self._last_watchdog = wall
                sdnotify.watchdog()

