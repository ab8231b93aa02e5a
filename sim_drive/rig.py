"""The gateway core and the drive core wired frame by frame, without a bus: one period per step, deterministic.

Each step: the drive's frames of this period (through its `FaultInjector`) go to `Gateway.on_frame`, the
gateway ticks, its frames go to the drive (unless the drive is muted or `block_heartbeat` is set), the
drive's physics advance one period and its watchdog runs. Gateway and drive share the clock `t` (s).

The rig has the hook lists of a `GatewayDaemon` (`on_tick`, `on_event`, `on_frame`, `backpressure`), so
that the daemon's MCAP log attaches to it as it is: the tests, the one-hour log of `bench.replay` and the
writer figures of `bench.logging` all run this one wiring. Tick records carry the daemon's timing fields,
from the rig's virtual clock: deadline = wake-up = the virtual time, no lateness, no compute time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import can

from cranegw.config import Config
from cranegw.gateway import Event, Gateway
from sim_drive.faults import Fault, FaultInjector
from sim_drive.node import DriveNode


class CoreRig:
    def __init__(self, cfg: Config | None = None, planner: str | None = None, t0: float = 0.0):
        self.cfg = cfg or Config()
        self.gw = Gateway(self.cfg, planner_kind=planner)
        self.drive = DriveNode(self.cfg)
        self.faults = FaultInjector(self.drive.codec)
        self.period = self.cfg.daemon.period_s
        self.t0 = t0                 # the gateway's monotonic clock starts anywhere
        self.k = 0
        self.block_heartbeat = False
        self.on_tick: list[Callable[[dict[str, Any]], None]] = []
        self.on_event: list[Callable[[Event], None]] = []
        # (gateway time s, frame, "tx" or "rx" / "rx:<classification>"), as GatewayDaemon calls it
        self.on_frame: list[Callable[[float, can.Message, str], None]] = []
        # "the log writer is behind": whoever steps the rig faster than real time waits while one is true
        self.backpressure: list[Callable[[], bool]] = []
        self._heartbeat_id = self.gw.codec.arbitration_id("gateway_heartbeat")

    @property
    def t(self) -> float:
        return self.t0 + self.k * self.period

    def inject(self, kind: str, **keys: Any) -> Fault:
        """A drive fault starting now (node time)."""
        return self.faults.add(Fault(kind, **keys), self.drive.t)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._period()

    def _period(self) -> None:
        now = self.t
        for frame in self.faults.transform(self.drive.t, self.drive.output_frames(self.drive.t)):
            status = self.gw.on_frame(now, frame.arbitration_id, frame.data, False, frame.is_error_frame)
            self._frame_hooks(now, frame.arbitration_id, frame.data, "rx" if status is None else f"rx:{status}",
                              frame.is_error_frame)
        out, record = self.gw.tick(now)
        for arbitration_id, data in out:
            self._frame_hooks(now, arbitration_id, data, "tx")
            if arbitration_id == self._heartbeat_id and self.block_heartbeat:
                continue
            if self.faults.accepts_commands(self.drive.t):
                self.drive.on_frame(self.drive.t, arbitration_id, data)
        deadline_ns = round(now * 1e9)
        record.update(deadline_ns=deadline_ns, wake_ns=deadline_ns, lateness_s=0.0, compute_s=0.0)
        for hook in self.on_tick:
            hook(record)
        self._flush_events()
        self.drive.advance(self.period)
        self.drive.watchdog(self.drive.t)
        self.k += 1

    def _frame_hooks(self, now: float, arbitration_id: int, data: bytes, direction: str,
                     is_error_frame: bool = False) -> None:
        if self.on_frame:
            # the bus timestamp is the wall clock, as on a real bus: the log's frames are stamped with it
            msg = can.Message(timestamp=time.time(), arbitration_id=arbitration_id, data=data,
                              is_extended_id=False, is_error_frame=is_error_frame, is_rx=direction != "tx")
            for hook in self.on_frame:
                hook(now, msg, direction)

    def _flush_events(self) -> None:
        for event in self.gw.drain_events():
            for hook in self.on_event:
                hook(event)

    def run(self, seconds: float) -> None:
        self.step(round(seconds / self.period))

    def run_until(self, condition: Callable[[], bool], max_seconds: float) -> bool:
        for _ in range(round(max_seconds / self.period)):
            if condition():
                return True
            self.step()
        return condition()

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        """An operator command at the rig's current time; the reply as the control socket gives it."""
        reply = self.gw.request(self.t, command, target).as_dict()
        self._flush_events()
        return reply
