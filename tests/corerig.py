"""`sim_drive.rig.CoreRig` recording what the tests assert on: tick records, events, frame classifications
and what the drive applied."""

from __future__ import annotations

from typing import Any

import can

from cranegw.config import Config
from cranegw.gateway import DriveState, Event
from sim_drive import rig


class CoreRig(rig.CoreRig):
    def __init__(self, cfg: Config | None = None, planner: str | None = None, t0: float = 0.0):
        super().__init__(cfg, planner, t0)
        self.records: list[dict[str, Any]] = []
        self.events: list[Event] = []
        self.received: list[tuple[float, int, str | None]] = []     # (t, arbitration id, classification)
        self.drive_trace: list[tuple[float, float, float]] = []      # (t, force applied, true swing angle)
        self.on_tick.append(self.records.append)
        self.on_event.append(self.events.append)
        self.on_frame.append(self._received)

    def _received(self, now: float, msg: can.Message, direction: str) -> None:
        if direction != "tx":
            self.received.append((now, msg.arbitration_id, direction.partition(":")[2] or None))

    def _period(self) -> None:
        super()._period()
        self.drive_trace.append((self.drive.t, self.drive.force, self.drive.model.swing_angle))

    def start_move(self, target: float = 0.6, warmup_s: float = 0.05) -> None:
        self.run(warmup_s)
        assert self.request("enable")["ok"]
        assert self.request("move", target)["ok"]

    @property
    def state(self) -> DriveState:
        return self.gw.state

    def faults_logged(self) -> list[str]:
        return [e.message for e in self.events if e.kind == "fault"]

    def statuses(self, role: str) -> list[str | None]:
        arbitration_id = self.gw.codec.arbitration_id(role)
        return [s for _, i, s in self.received if i == arbitration_id]
