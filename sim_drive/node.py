"""The simulated drive node's functional core: command frames in, sensor and status frames out, no I/O.

It applies the gateway's force commands to the nonlinear crane model (the 2-D crane with one axis, the
3-D crane with two), publishes each axis's encoder, the swing sensor and each drive's status every period
through realistic sensors, and each drive has the watchdog of a real servo drive: no valid command for
`sim.watchdog_periods` (4) periods, or no gateway heartbeat for `sim.gateway_heartbeat_timeout_periods` (1.5)
of its cycle times, gives zero force and a latched COMMAND_TIMEOUT in its status. The fault clears when the
gateway sends a valid command with enable = 0 (it acknowledges), so motion never resumes by itself.

With a master-switch profile (`sim-drive --master-switch`) the node is also the operator's master switch
(`SimMasterSwitch`): it plays the profile's deflections and enable bit in the `master_switch` frame at its
DBC cycle time, on the crane's own clock from its start.

A crane with a hoist has a hoist drive too (`SimHoist`): it takes the hoist command (a rope speed or a
rope length) into the model's `HoistDrive` while enabled, holds the rope (speed 0: its brake) otherwise,
and reports the rope tension in its status, beside the hoist encoder's rope length.
"""

from __future__ import annotations

from cranegw.config import BRIDGE, TROLLEY, Config, axis_names
from cranegw.config.profile import MasterSwitchProfile
from cranegw.core.physics import CraneModel, CraneModel3D
from cranegw.core.sensors import Measurement, Sensors
from cranegw.protocol.base import HOIST
from cranegw.protocol.dbc.codec import DecodedFrame, FrameCodec, codec_for
from cranegw.protocol.e2e import AliveCounter, E2EReceiver
from sim_drive.faults import FrameTargets
from sim_drive.plant import Plant

# per axis: the roles of its drive's command, status and heartbeat, its encoder and its encoder quantity
ROLES = {TROLLEY: ("command", "status", "drive_heartbeat", "encoder", "trolley_position_m"),
         BRIDGE: ("bridge_command", "bridge_status", "bridge_drive_heartbeat", "bridge_encoder", "bridge_position_m"),
         HOIST: ("hoist_command", "hoist_status", "hoist_drive_heartbeat", "hoist_encoder", "rope_length_m")}


class SimDrive:
    """One simulated servo drive: its command check, state, watchdog, applied force and status frames."""

    setpoint_quantity = "force_n"     # what its command frame carries

    def __init__(self, axis: str, cfg: Config, codec: FrameCodec):
        self.axis = axis
        self.cfg = cfg
        self.codec = codec
        self.command_role, self.status_role, self.heartbeat_role, _, _ = ROLES[axis]
        self.period = cfg.daemon.period_s
        self.state = "DISABLED"
        self.fault_code = "NONE"
        self.force = 0.0                 # applied force, N
        self.commanded_force = 0.0
        self.enabled = False
        self.quick_stop = False
        self.last_command_at: float | None = None
        self.commands_received = 0
        self.commands_rejected = 0
        self._e2e = E2EReceiver(max_lost=1, fault_after=3)
        self._status_counter = AliveCounter()
        self._heartbeat_counter = AliveCounter()
        self._states = codec.choices(self.status_role, "drive_state")
        self._faults = codec.choices(self.status_role, "fault_code")
        self.heartbeat_period = codec.period_s(self.heartbeat_role) if codec.has_role(self.heartbeat_role) else None
        self._next_heartbeat = 0.0

    def on_command(self, now: float, decoded: DecodedFrame) -> bool:
        """A frame of this drive's command role; True when it was a valid command."""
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
        self.commanded_force = float(v[self.setpoint_quantity])
        self.state = "QUICK_STOP" if self.quick_stop else ("ENABLED" if self.enabled else "DISABLED")
        self.force = self.commanded_force if self.state == "ENABLED" else 0.0
        return True

    def _trip(self, code: str) -> None:
        if self.state != "FAULT":
            self.state, self.fault_code = "FAULT", code
            self.enabled = False
        self.force = 0.0

    @property
    def watching(self) -> bool:
        """The watchdog is armed: the power stage is on (enabled) or braking (quick stop)."""
        return self.state in ("ENABLED", "QUICK_STOP")

    def commands_lost(self) -> None:
        """Commands judged lost on another clock (lockstep's wall time): the watchdog trips."""
        if self.watching:
            self._trip("COMMAND_TIMEOUT")

    def watchdog(self, now: float, last_heartbeat_at: float | None, heartbeat_timeout: float | None) -> None:
        """The drive-side watchdog, checked every period on the node's clock."""
        if not self.watching:
            return
        command_late = (self.last_command_at is None
                        or now - self.last_command_at > self.cfg.sim.watchdog_periods * self.period + 1e-9)
        heartbeat_late = (heartbeat_timeout is not None and last_heartbeat_at is not None
                          and now - last_heartbeat_at > heartbeat_timeout + 1e-9)
        if command_late or heartbeat_late:
            self._trip("COMMAND_TIMEOUT")

    def heartbeat_frames(self, now: float) -> list[tuple[int, bytes]]:
        if self.heartbeat_period is None or now < self._next_heartbeat - 1e-9:
            return []
        # phase-locked to the first heartbeat: rounding each to the next tick must not add up
        self._next_heartbeat = max(self._next_heartbeat + self.heartbeat_period, now)
        return [self.codec.encode(self.heartbeat_role, {"drive_state": self._states[self.state]},
                                  self._heartbeat_counter.next())]

    def status_frame(self) -> tuple[int, bytes]:
        return self.codec.encode(self.status_role, {
            "drive_state": self._states[self.state], "fault_code": self._faults[self.fault_code],
            "actual_force_n": self.force}, self._status_counter.next())


class SimHoist(SimDrive):
    """The simulated hoist drive: velocity or position mode into the model's `HoistDrive`, never torque. Its
    status's `actual_force_n` is the rope tension (N); its `force` the applied setpoint (m/s or m)."""

    setpoint_quantity = "hoist_setpoint"

    def __init__(self, cfg: Config, codec: FrameCodec, plant: Plant):
        super().__init__(HOIST, cfg, codec)
        self.plant = plant

    def on_command(self, now: float, decoded: DecodedFrame) -> bool:
        valid = super().on_command(now, decoded)
        self._drive_hoist()
        return valid

    def _trip(self, code: str) -> None:
        super()._trip(code)
        self._drive_hoist()

    def _drive_hoist(self) -> None:
        model = self.plant.model
        if self.state == "ENABLED":
            model.hoist.command(model.t, self.force)
        else:
            model.hoist.hold(model.rope_length)

    def status_frame(self) -> tuple[int, bytes]:
        return self.codec.encode(self.status_role, {
            "drive_state": self._states[self.state], "fault_code": self._faults[self.fault_code],
            "actual_force_n": self.plant.model.rope_tension()}, self._status_counter.next())


def check_profile_levers(profile: MasterSwitchProfile, carried: set[str], axes: tuple[str, ...]) -> None:
    """ValueError when the profile deflects a lever the master switch does not have."""
    named = sorted(profile.axes_named() - carried)
    if named:
        raise ValueError(f"{profile.source}: the crane has no axis {', '.join(named)} (its axes: {', '.join(axes)})")


class SimMasterSwitch:
    """The operator's master switch playing a `MasterSwitchProfile` (times: the crane's clock, s)."""

    def __init__(self, codec: FrameCodec, profile: MasterSwitchProfile, axes: tuple[str, ...]):
        if not codec.has_role("master_switch"):
            raise ValueError("a simulated master switch needs the master_switch role in the frame mapping")
        carried = set(axes) | ({"hoist"} if "hoist_deflection" in codec.quantities("master_switch") else set())
        check_profile_levers(profile, carried, axes)
        self.codec = codec
        self.profile = profile
        self.axes = axes
        self.period = codec.period_s("master_switch") or 0.02
        self._next: float | None = None
        self._counter = AliveCounter()

    def frames(self, now: float) -> list[tuple[int, bytes]]:
        if self._next is not None and now < self._next - 1e-9:
            return []
        self._next = now + self.period if self._next is None else max(self._next + self.period, now)
        carried = self.axes + (("hoist",) if "hoist_deflection" in self.codec.quantities("master_switch") else ())
        deflections, enable = self.profile.at(now, carried)
        values = {f"{axis}_deflection": value for axis, value in zip(carried, deflections, strict=True)}
        return [self.codec.encode("master_switch", {**values, "enable": enable}, self._counter.next())]


class DriveNode:
    """The simulated drives of the crane with their crane. Times are the node's own clock in s (physics time
    in lockstep). The trolley drive's state is also the node's (`state`, `force`, … of one-axis code)."""

    answers_at_once = False       # it sends once per period, whatever it received

    def __init__(self, cfg: Config, codec: FrameCodec | None = None, master_switch: MasterSwitchProfile | None = None):
        self.cfg = cfg
        self.codec = codec or codec_for(cfg)
        self.axes = axis_names(cfg)
        self.period = cfg.daemon.period_s
        # the swing sensor reports its rate when the frame mapping carries one; else the gateway differentiates
        with_rate = self.codec.has_role("swing") and "swing_rate_rad_s" in self.codec.quantities("swing")
        self.plant = Plant(cfg, with_rate)
        self.drives = [SimDrive(axis, cfg, self.codec) for axis in self.axes]
        self.hoist = SimHoist(cfg, self.codec, self.plant) if cfg.hoist.drive != "none" else None
        self._all_drives = self.drives + ([self.hoist] if self.hoist is not None else [])  # the hoist's last
        self._by_command = {self.codec.arbitration_id(d.command_role): d for d in self._all_drives}
        self.command_ids = frozenset(self._by_command)
        self.step_ids = self.command_ids       # a lockstep period steps once every drive's command has arrived
        # per axis: its encoder's role, quantity and counter
        self._encoders = [(ROLES[axis][3], ROLES[axis][4], AliveCounter()) for axis in self.axes]
        self._has_swing = self.codec.has_role("swing")
        self._hoist_counter = AliveCounter()
        self._swing_counter = AliveCounter()
        self.last_heartbeat_at: float | None = None
        hb = self.codec.period_s("gateway_heartbeat")
        self.heartbeat_timeout = cfg.sim.gateway_heartbeat_timeout_periods * hb if hb else None
        self.gateway_heartbeat_id = self.codec.arbitration_id("gateway_heartbeat")
        self.master_switch = SimMasterSwitch(self.codec, master_switch, self.axes) if master_switch else None

    @property
    def model(self) -> CraneModel | CraneModel3D:
        return self.plant.model

    @property
    def sensors(self) -> list[Sensors]:
        return self.plant.sensors

    def fault_targets(self) -> FrameTargets:
        return FrameTargets.of_codec(self.codec)

    def repeat_frames(self, t: float) -> list[tuple[int, bytes]]:
        """Lockstep without a command for long: this period's frames again, freshly counted."""
        return self.output_frames(t)

    def apply(self, fault: object) -> None:
        """Node faults are CANopen's (the fault injector refuses them for this drive)."""
        raise ValueError("the DBC drive has no node faults")

    @property
    def trolley(self) -> SimDrive:
        return self.drives[0]

    @property
    def state(self) -> str:
        """The trolley drive's state (what one-axis code watches)."""
        return self.drives[0].state

    @property
    def fault_code(self) -> str:
        return self.drives[0].fault_code

    @property
    def force(self) -> float:
        """The force the trolley drive applies, N."""
        return self.drives[0].force

    @property
    def last_command_at(self) -> float | None:
        return self.drives[0].last_command_at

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
        drive = self._by_command.get(arbitration_id)
        return drive.on_command(now, decoded) if drive is not None else False

    def watchdog(self, now: float) -> None:
        """The drives' watchdogs, checked every period on the node's clock."""
        for drive in self._all_drives:
            drive.watchdog(now, self.last_heartbeat_at, self.heartbeat_timeout)

    @property
    def watching(self) -> bool:
        """A watchdog is armed: some drive's power stage is on (enabled) or braking (quick stop)."""
        return any(drive.watching for drive in self._all_drives)

    def commands_lost(self) -> None:
        """The shell judged the commands lost on a clock of its own (lockstep: wall time, since the node's clock
        stands still without commands): the watchdogs trip as they do in real time."""
        for drive in self._all_drives:
            drive.commands_lost()

    def advance(self, duration: float) -> None:
        """Physics for `duration` s with the applied forces held."""
        self.plant.advance(tuple(drive.force for drive in self.drives), duration)

    def reading(self) -> Measurement | None:
        """The trolley axis's newest delivered sensor reading."""
        return self.plant.readings()[0]

    def output_frames(self, now: float) -> list[tuple[int, bytes]]:
        """The frames of one period: encoders, swing, heartbeats (when due), statuses last: a lockstep gateway
        ticks on the full set, so everything of the period must have arrived by then."""
        frames = []
        readings = self.plant.readings()
        if all(r is not None for r in readings):
            encode = self.codec.encode
            for (role, quantity, counter), r in zip(self._encoders, readings, strict=True):
                frames.append(encode(role, {quantity: r.position_m}, counter.next()))
            if self._has_swing:
                frames.append(self.codec.encode("swing", self._swing_values(readings), self._swing_counter.next()))
            if self.hoist is not None:
                frames.append(self.codec.encode("hoist_encoder", {"rope_length_m": self.plant.rope_reading},
                                                self._hoist_counter.next()))
        for drive in self.drives:
            frames += drive.heartbeat_frames(now)
        if self.master_switch is not None:
            frames += self.master_switch.frames(self.t)
        frames += [drive.status_frame() for drive in self._all_drives]
        return frames

    def _swing_values(self, readings: list[Measurement]) -> dict[str, float]:
        quantities = self.codec.quantities("swing")
        values = {"swing_angle_rad": readings[0].swing_angle_rad}
        if readings[0].swing_rate_rad_s is not None:
            values["swing_rate_rad_s"] = readings[0].swing_rate_rad_s
        if len(readings) > 1 and "swing_angle_y_rad" in quantities:
            values["swing_angle_y_rad"] = readings[1].swing_angle_rad
            if "swing_rate_y_rad_s" in quantities and readings[1].swing_rate_rad_s is not None:
                values["swing_rate_y_rad_s"] = readings[1].swing_rate_rad_s
        return values
