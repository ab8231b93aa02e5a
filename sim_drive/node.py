"""The simulated drive's functional core: command frames in, sensor and status frames out, no I/O.

It applies the gateway's force command to the nonlinear crane model, publishes the encoder, swing
sensor and drive status every period through realistic sensors, and has the drive-side watchdog of a
real servo drive: no valid command for `sim.watchdog_periods` (4) periods, or no gateway heartbeat for
`sim.gateway_heartbeat_timeout_periods` (1.5) of its cycle times, gives zero force and a latched
COMMAND_TIMEOUT in the status. The fault clears when the gateway sends a valid command with enable = 0
(it acknowledges), so motion never resumes by itself.
"""

from __future__ import annotations

import math

from cranegw.config import Config
from cranegw.core.physics import CraneModel
from cranegw.core.sensors import Measurement, Sensors
from cranegw.protocol.dbc.codec import FrameCodec
from cranegw.protocol.e2e import AliveCounter, E2EReceiver


class DriveNode:
    """One simulated drive with its crane. Times are the node's own clock in s (physics time in lockstep)."""

    def __init__(self, cfg: Config, codec: FrameCodec | None = None):
        self.cfg = cfg
        self.codec = codec or FrameCodec(cfg.frames)
        self.period = cfg.daemon.period_s
        self.model = CraneModel(cfg.sim.plant(cfg.crane), cfg.sim.model_step_s, math.radians(cfg.sim.initial_swing_deg))
        # the swing sensor reports its rate when the frame mapping carries one; else the gateway differentiates
        with_rate = self.codec.has_role("swing") and "swing_rate_rad_s" in self.codec.quantities("swing")
        self.sensors = Sensors(cfg.sim.sensors, with_rate)
        self.state = "DISABLED"
        self.fault_code = "NONE"
        self.force = 0.0                 # applied force, N
        self.commanded_force = 0.0
        self.enabled = False
        self.quick_stop = False
        self.last_command_at: float | None = None
        self.last_heartbeat_at: float | None = None
        self.commands_received = 0
        self.commands_rejected = 0
        self._e2e = E2EReceiver(max_lost=1, fault_after=3)
        self._counters = {role: AliveCounter() for role in ("encoder", "swing", "status", "drive_heartbeat")}
        self._states = self.codec.choices("status", "drive_state")
        self._faults = self.codec.choices("status", "fault_code")
        hb = self.codec.period_s("gateway_heartbeat")
        self.heartbeat_timeout = cfg.sim.gateway_heartbeat_timeout_periods * hb if hb else None
        own_hb = self.codec.period_s("drive_heartbeat") if self.codec.has_role("drive_heartbeat") else None
        self.heartbeat_period = own_hb
        self._next_heartbeat = 0.0
        self._gust_done = cfg.sim.gust_time_s is None
        self.sensors.sample(0.0, self.model.trolley_position, self.model.swing_angle, self.model.swing_rate)

    @property
    def t(self) -> float:
        return self.model.t

    def on_frame(self, now: float, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> bool:
        """Take a received frame; True when it was a valid command (lockstep steps on those)."""
        decoded = self.codec.decode(arbitration_id, data, is_extended_id)
        if decoded is None:
            return False
        if decoded.role == "gateway_heartbeat":
            self.last_heartbeat_at = now
            return False
        if decoded.role != "command":
            return False
        status = self._e2e.check(decoded.counter, decoded.crc_ok)
        if not status.accepted:
            self.commands_rejected += 1
            if self._e2e.faulted:
                self._trip("COMMAND_INVALID")
            return False
        v = decoded.values
        self.commands_received += 1
        self.last_command_at = now
        if self.state == "FAULT":
            if not v["enable"]:
                self.state, self.fault_code = "DISABLED", "NONE"
                self._e2e.reset()
            return True
        self.quick_stop = bool(v["quick_stop"])
        self.enabled = bool(v["enable"]) and not self.quick_stop
        self.commanded_force = float(v["force_n"])
        self.state = "QUICK_STOP" if self.quick_stop else ("ENABLED" if self.enabled else "DISABLED")
        self._apply()
        return True

    def _apply(self) -> None:
        self.force = self.commanded_force if self.state == "ENABLED" else 0.0

    def _trip(self, code: str) -> None:
        if self.state != "FAULT":
            self.state, self.fault_code = "FAULT", code
            self.enabled = False
        self.force = 0.0

    def watchdog(self, now: float) -> None:
        """The drive-side watchdog, checked every period on the node's clock."""
        if not self.watching:
            return
        command_late = (self.last_command_at is None
                        or now - self.last_command_at > self.cfg.sim.watchdog_periods * self.period + 1e-9)
        heartbeat_late = (self.heartbeat_timeout is not None and self.last_heartbeat_at is not None
                          and now - self.last_heartbeat_at > self.heartbeat_timeout + 1e-9)
        if command_late or heartbeat_late:
            self._trip("COMMAND_TIMEOUT")

    @property
    def watching(self) -> bool:
        """The watchdog is armed: the power stage is on (enabled) or braking (quick stop)."""
        return self.state in ("ENABLED", "QUICK_STOP")

    def commands_lost(self) -> None:
        """The shell judged the commands lost on a clock of its own (lockstep: wall time, since the node's clock
        stands still without commands): the watchdog trips as it does in real time."""
        if self.watching:
            self._trip("COMMAND_TIMEOUT")

    def advance(self, duration: float) -> None:
        """Physics for `duration` s with the applied force held; the gust (if configured) on the way."""
        gust = self.cfg.sim.gust_time_s
        t0 = self.model.t
        if not self._gust_done and gust is not None and t0 <= gust < t0 + duration:
            if gust > t0:
                self.model.advance(self.force, gust - t0)
            self.model.payload_impulse(self.cfg.sim.gust_impulse_n_s)
            self._gust_done = True
            self.model.advance(self.force, t0 + duration - self.model.t)
        else:
            self.model.advance(self.force, duration)
        m = self.model
        self.sensors.sample(m.t, m.trolley_position, m.swing_angle, m.swing_rate)

    def reading(self) -> Measurement | None:
        return self.sensors.read(self.model.t)

    def output_frames(self, now: float) -> list[tuple[int, bytes]]:
        """The frames of one period: encoder, swing, heartbeat (when due), status last: a lockstep gateway
        ticks on the full set, so everything of the period must have arrived by then."""
        frames = []
        r = self.reading()
        if r is not None:
            frames.append(self.codec.encode("encoder", {"trolley_position_m": r.position_m},
                                            self._counters["encoder"].next()))
            if self.codec.has_role("swing"):
                values = {"swing_angle_rad": r.swing_angle_rad}
                if r.swing_rate_rad_s is not None:
                    values["swing_rate_rad_s"] = r.swing_rate_rad_s
                frames.append(self.codec.encode("swing", values, self._counters["swing"].next()))
        if self.heartbeat_period is not None and now >= self._next_heartbeat - 1e-9:
            # phase-locked to the first heartbeat: rounding each to the next tick must not add up
            self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_period, now)
            frames.append(self.codec.encode("drive_heartbeat", {"drive_state": self._states[self.state]},
                                            self._counters["drive_heartbeat"].next()))
        frames.append(self.codec.encode("status", {
            "drive_state": self._states[self.state], "fault_code": self._faults[self.fault_code],
            "actual_force_n": self.force}, self._counters["status"].next()))
        return frames
