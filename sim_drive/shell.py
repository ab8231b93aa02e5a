"""The simulated drive's shell: the `DriveNode` on a python-can bus, in real time or in lockstep.

Its output goes through a `FaultInjector` (sim_drive/faults.py). `control` (a Unix socket path) opens
the runtime fault control: one JSON object per line, one JSON reply per line:

    {"fault": "stop", "role": "encoder", "duration": 0.02}   → {"ok": true, "fault": {…}}
    {"clear": "stop"}  or  {"clear": null}  (all)             → {"ok": true, "cleared": 1}
    {"status": true}                                           → {"ok": true, "t": …, "faults": […], …}
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterable
from typing import Any

import can

from cranegw.config import Config, with_overrides
from cranegw.config.profile import MasterSwitchProfile
from cranegw.io.bus import BusPort, OwnFrame
from cranegw.io.ticker import PeriodicTicker
from sim_drive.canopen.crane import CanopenCrane
from sim_drive.faults import Fault, FaultInjector, OutFrame, fault_from_mapping
from sim_drive.node import DriveNode

CONTROL_LINE_MAX = 4096

log = logging.getLogger("sim-drive")


def simulated_drive(cfg: Config, master_switch: MasterSwitchProfile | None = None) -> DriveNode | CanopenCrane:
    """The simulated drive (and its sensors) of the configured protocol; with a profile, the operator's master
    switch too (DBC: the MasterSwitch frame; CANopen: a CiA 401 node, `canopen.master_switch`)."""
    if cfg.protocol == "canopen":
        if master_switch is not None:
            cfg = with_overrides(cfg, manual={"master_switch": True})
        return CanopenCrane(cfg, master_switch)
    return DriveNode(cfg, master_switch=master_switch)


class DriveShell:
    """Runs a `DriveNode` until `stop()`. `lockstep`: one physics period per received command.

    `on_period` hooks are called after every period with the node's time of that period (s) and the node
    (tests watch the force through them).
    """

    def __init__(self, cfg: Config, bus: can.BusABC, lockstep: bool, faults: Iterable[Fault] = (),
                 fault_seed: int = 1, control: str | None = None, master_switch: MasterSwitchProfile | None = None):
        self.cfg = cfg
        self.bus = bus
        self.lockstep = lockstep
        self.node = simulated_drive(cfg, master_switch)
        self.faults = FaultInjector(self.node.fault_targets(), fault_seed)
        for fault in faults:
            self.faults.add(fault, 0.0)
        self.control_path = control
        self.period = cfg.daemon.period_s
        self.port: BusPort | None = None
        self.on_period: list[Callable[[float, DriveNode | CanopenCrane], None]] = []
        self._stopping = asyncio.Event()
        self.send_failures = 0
        self._period_frames: list[OutFrame] = []

    def stop(self) -> None:
        self._stopping.set()

    def _send(self, now: float) -> None:
        for fault in self.faults.node_faults(self.node.t):
            self.node.apply(fault)
        self._period_frames = self.faults.transform(self.node.t, self.node.output_frames(now))
        self._transmit(self._period_frames)
        for hook in self.on_period:
            hook(now, self.node)

    def _answer(self, now: float) -> None:
        """Real time, a node that answers at once: what the frames just received call for (TPDOs after SYNC,
        SDO answers), now rather than at the next period."""
        self._transmit(self.faults.transform(self.node.t, self.node.output_frames(now)))

    def _resend(self) -> None:
        """Lockstep, no command came: this period's frames again, freshly counted (an identical copy would be
        a repeat to the gateway's E2E check), but only those that went out: a frame the fault injector
        dropped stays dropped, and the re-send uses up no fault's count."""
        sent = {frame.arbitration_id for frame in self._period_frames if not frame.is_error_frame}
        self._transmit([OutFrame(arbitration_id, data) for arbitration_id, data in self.node.repeat_frames(self.node.t)
                        if arbitration_id in sent])

    def _transmit(self, frames: list[OutFrame]) -> None:
        for frame in frames:
            msg = OwnFrame(arbitration_id=frame.arbitration_id, data=frame.data, is_extended_id=False,
                           is_error_frame=frame.is_error_frame)
            try:
                self.bus.send(msg, timeout=0.0)
            except Exception:  # a full queue or a lost hub: the drive carries on, like a real node would
                self.send_failures += 1

    def _drain(self, now: float) -> set[int]:
        """Feed the received frames to the node; the identifiers received of those a lockstep period steps on
        (every drive's command on DBC, SYNC on CANopen: `node.step_ids`)."""
        commands: set[int] = set()
        answering = self.faults.accepts_commands(self.node.t)
        command_ids, step_ids = self.node.command_ids, self.node.step_ids
        self.port.poll()
        while self.port.rx:
            received_at, msg = self.port.rx.popleft()
            if msg.is_error_frame:
                continue
            if not answering and msg.arbitration_id in command_ids and not msg.is_extended_id:
                # muted: the command is not taken, but a lockstep drive still steps its clock on it
                if msg.arbitration_id in step_ids:
                    commands.add(msg.arbitration_id)
                continue
            if self.node.on_frame(now if self.lockstep else received_at, msg.arbitration_id, bytes(msg.data),
                                  msg.is_extended_id):
                commands.add(msg.arbitration_id)
        return commands

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        self.port = BusPort(self.bus, loop)
        self.port.start()
        server = await self._start_control()
        try:
            await (self._run_lockstep() if self.lockstep else self._run_realtime())
        finally:
            if server is not None:
                server.close()
                with contextlib.suppress(OSError):
                    os.unlink(self.control_path)
            self.port.close()

    async def _run_realtime(self) -> None:
        ticker = PeriodicTicker(self.period)
        node = self.node
        answering = asyncio.create_task(self._answer_at_once()) if node.answers_at_once else None
        try:
            while not self._stopping.is_set():
                _, missed = await ticker.wait()
                now = time.monotonic()
                self._drain(now)
                node.watchdog(now)
                node.advance(self.period * (1 + missed))
                self._send(now)
        finally:
            ticker.close()
            if answering is not None:
                answering.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await answering

    async def _answer_at_once(self) -> None:
        while not self._stopping.is_set():
            await self.port.wait(0.05)
            if self.port.rx:
                now = time.monotonic()
                self._drain(now)
                self._answer(now)
            elif self.port.error is not None:
                return

    async def _run_lockstep(self) -> None:
        """One period per command. Without commands (wall time, `sim.lockstep_*`): the period's frames again
        after `lockstep_resend_s` (longer than the gateway's own give-up, `daemon.lockstep_wait_s`: a gateway
        waiting for a frame the fault injector dropped ticks without it before a re-send could bring a fresh
        one), and COMMAND_TIMEOUT after `lockstep_command_timeout_s`, announced at once."""
        node, sim = self.node, self.cfg.sim
        self._send(node.t)
        last_sent = last_command = time.monotonic()
        commanded: set[int] = set()
        while not self._stopping.is_set():
            commanded |= self._drain(node.t)
            if commanded >= node.step_ids:
                commanded.clear()
                # as in real time: the watchdog judges what has arrived by now, then the physics runs on
                # (after the advance, a frame of the same tick still in flight would look late)
                node.watchdog(node.t)
                node.advance(self.period)
                self._send(node.t)
                last_sent = last_command = time.monotonic()
                await asyncio.sleep(0)
                continue
            now = time.monotonic()
            silent = now - last_command
            if node.watching and silent >= sim.lockstep_command_timeout_s:
                node.commands_lost()
                log.warning("no command for %.1f s (sim.lockstep_command_timeout_s): COMMAND_TIMEOUT", silent)
                self._resend()
                last_sent = now
                continue
            remaining = sim.lockstep_resend_s - (now - last_sent)
            if remaining <= 0:
                self._resend()
                last_sent = now
                continue
            if node.watching:
                remaining = min(remaining, sim.lockstep_command_timeout_s - silent)
            await self.port.wait(remaining)

    # ---- runtime fault control ----------------------------------------------------------------------

    async def _start_control(self) -> asyncio.AbstractServer | None:
        if not self.control_path:
            return None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.control_path)
        server = await asyncio.start_unix_server(self._serve_control, self.control_path, limit=CONTROL_LINE_MAX)
        os.chmod(self.control_path, 0o600)
        log.info("fault control on %s", self.control_path)
        return server

    async def _serve_control(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            while line := await reader.readline():
                writer.write((json.dumps(self.control(line)) + "\n").encode())
                await writer.drain()
        except (ValueError, ConnectionError):  # an over-long line or a peer gone: close this connection
            pass
        finally:
            writer.close()

    def control(self, line: bytes | str) -> dict[str, Any]:
        """One runtime control request (a JSON object) → its reply."""
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("a request is a JSON object")
            if "clear" in request:
                return {"ok": True, "cleared": self.faults.clear(request["clear"])}
            if "status" in request:
                return {"ok": True, "t": self.node.t, "state": self.node.state, "fault_code": self.node.fault_code,
                        "faults": [f.as_dict() for f in self.faults.faults], "injected": self.faults.injected}
            fault = self.faults.add(fault_from_mapping(request), self.node.t)
        except ValueError as exc:
            return {"ok": False, "error": str(exc)}
        log.info("fault injected: %s", fault.as_dict())
        return {"ok": True, "fault": fault.as_dict()}
