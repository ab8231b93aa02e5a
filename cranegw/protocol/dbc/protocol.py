"""The DBC protocol: the gateway's own frames of `frames.dbc`, with alive counter and CRC-8 (E2E).

Inputs (a role that is not mapped is no input):
- `encoder` (role encoder): the trolley position; `bridge_encoder` on a two-axis crane;
- `swing` (role swing): the swing angle, its rate when the mapping has one, and on a two-axis crane θy;
- `status` (role status): the trolley drive's state, latched fault and applied force; `bridge_status`;
- `drive_heartbeat`, `bridge_drive_heartbeat`: the drives' heartbeats, due within
  `daemon.drive_heartbeat_timeout_periods` (1.5) of their DBC cycle time;
- a crane with a hoist: `hoist_encoder` (the rope length) and `hoist_status` (the hoist drive, axis
  `hoist`; its `actual_force_n` is the rope tension), and each tick a `hoist_command` frame;
- `master_switch` (role master_switch): the operator's deflections and enable bit (manual mode).
The protected roles go through an `E2EReceiver` each. Each tick sends each axis's command (role command,
bridge_command) and, at its DBC cycle time, the gateway heartbeat with the gateway's state; nothing before
every drive's first status frame is in.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from cranegw.config import BRIDGE, TROLLEY, Config, axis_names
from cranegw.protocol.base import (
    DRIVE_STATUS,
    HEARTBEAT,
    HOIST,
    MASTER_SWITCH,
    POSITION,
    ROPE,
    SWING,
    AxisCommand,
    DriveProtocol,
    Frame,
    HoistCommand,
    InputSpec,
    ProtocolFault,
    Received,
    Rejection,
    Sample,
)
from cranegw.protocol.dbc.check import mapping_problems
from cranegw.protocol.dbc.codec import FrameCodec, codec_for
from cranegw.protocol.e2e import COUNTER_MODULUS, AliveCounter, E2EReceiver

DEFAULT_HEARTBEAT_PERIOD_S = 0.05   # when the DBC gives the gateway heartbeat no cycle time

# per axis: (role, kind, label) of its inputs; its command role
_AXIS_INPUTS = {
    TROLLEY: (("encoder", POSITION, "encoder"), ("status", DRIVE_STATUS, "drive status"),
              ("drive_heartbeat", HEARTBEAT, "drive heartbeat")),
    BRIDGE: (("bridge_encoder", POSITION, "bridge encoder"), ("bridge_status", DRIVE_STATUS, "bridge drive status"),
             ("bridge_drive_heartbeat", HEARTBEAT, "bridge drive heartbeat")),
}
_HOIST_INPUTS = (("hoist_encoder", ROPE, "hoist encoder"), ("hoist_status", DRIVE_STATUS, "hoist drive status"))
_COMMANDS = {TROLLEY: "command", BRIDGE: "bridge_command"}
_POSITIONS = {"encoder": "trolley_position_m", "bridge_encoder": "bridge_position_m"}


class DbcProtocol(DriveProtocol):
    name = "dbc"

    def __init__(self, cfg: Config, codec: FrameCodec | None = None):
        self.codec = codec or codec_for(cfg)
        codec = self.codec
        self.axes = axis_names(cfg)
        roles = [(role, kind, label, axis) for axis in self.axes for role, kind, label in _AXIS_INPUTS[axis]]
        roles.insert(1, ("swing", SWING, "swing sensor", None))
        self.hoist = cfg.hoist.drive != "none"
        if self.hoist:
            roles += [(role, kind, label, HOIST) for role, kind, label in _HOIST_INPUTS]
        if cfg.manual.master_switch:
            roles.append(("master_switch", MASTER_SWITCH, "master switch", None))
        translators = {role: self._translator(role, kind) for role, kind, _, _ in roles if codec.has_role(role)}
        inputs = []
        for role, kind, label, axis in roles:
            if role not in translators:
                continue
            timeout = None
            if kind == HEARTBEAT:
                period = codec.period_s(role)
                if period is None:
                    continue        # a heartbeat without a cycle time cannot be supervised
                timeout = cfg.daemon.drive_heartbeat_timeout_periods * period
            resolution = (codec.resolution(role, _POSITIONS[role]) if kind == POSITION
                          else codec.resolution(role, "rope_length_m") if kind == ROPE else 0.0)
            quantities = tuple(translators[role](dict.fromkeys(codec.quantities(role), 0)))
            inputs.append(InputSpec(role, kind, axis, label, timeout, resolution, quantities))
        self.inputs = tuple(inputs)
        self._translate = {spec.name: translators[spec.name] for spec in inputs}
        fault_after = cfg.daemon.e2e_fault_after
        self._e2e = {spec.name: E2EReceiver(max_lost=1, fault_after=fault_after) for spec in self.inputs
                     if codec.is_protected(spec.name)}
        self._counters: dict[str, int] = {}
        self._commands = [_COMMANDS[axis] for axis in self.axes]
        self._command_ids = {codec.arbitration_id(role) for role in self._commands + ["hoist_command"] * self.hoist}
        self._hoist_counter = AliveCounter()
        self._command_counters = [AliveCounter() for _ in self.axes]
        self._heartbeat_counter = AliveCounter()
        self.heartbeat_period = codec.period_s("gateway_heartbeat") or DEFAULT_HEARTBEAT_PERIOD_S
        self._next_heartbeat: float | None = None
        self._gateway_states = codec.choices("gateway_heartbeat", "gateway_state")
        self.sync_id = codec.arbitration_id("sync") if codec.has_role("sync") else None
        # Nothing is sent before every drive's status is in: a command with DriveEnable = 0 acknowledges a
        # latched drive fault, and a restarted gateway must see that fault (a dead predecessor's watchdog
        # trip) before it can clear it.
        self._status_awaited = {spec.name for spec in self.inputs if spec.kind == DRIVE_STATUS}

    def _translator(self, role: str, kind: str) -> Callable[[dict[str, Any]], dict[str, Any]]:
        """The codec's quantities of `role` → its input's values (`cranegw.protocol.base`)."""
        if kind == POSITION:
            key = _POSITIONS[role]
            return lambda v: {"position_m": v[key]}
        if kind == ROPE:
            return lambda v: {"rope_length_m": v["rope_length_m"]}
        if kind in (SWING, MASTER_SWITCH):
            return lambda v: v      # the same names: swing_angle_rad, …; trolley_deflection, …, enable
        conditions = {v: k for k, v in self.codec.choices(role, "drive_state").items()}
        if kind == HEARTBEAT:
            return lambda v: {"condition": conditions.get(v["drive_state"], str(v["drive_state"]))}
        faults = {v: k for k, v in self.codec.choices(role, "fault_code").items()}

        def status(v: dict[str, Any]) -> dict[str, Any]:
            return {"condition": conditions.get(v["drive_state"], str(v["drive_state"])),
                    "fault": faults.get(v["fault_code"], str(v["fault_code"])), "actual_force_n": v["actual_force_n"]}

        return status

    @classmethod
    def config_problems(cls, cfg: Config) -> list[str]:
        return mapping_problems(cfg)

    def receive(self, now: float, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                is_remote_frame: bool = False) -> Received | None:
        if arbitration_id in self._command_ids and not is_extended_id:
            return ProtocolFault(f"masquerade: a frame with our command ID 0x{arbitration_id:03X} was sent "
                                 "by another node", "masquerade")
        if is_remote_frame:
            return None
        decoded = self.codec.decode(arbitration_id, data, is_extended_id)
        if decoded is None:
            return None
        role = decoded.role
        translate = self._translate.get(role)
        if translate is None:
            return None
        receiver = self._e2e.get(role)
        if receiver is None:
            self._status_awaited.discard(role)
            return Sample(role, translate(decoded.values), None, "ok")
        counter = decoded.counter
        status = receiver.check(counter, decoded.crc_ok)
        if not status.accepted:
            return Rejection(role, status.value, receiver.bad_in_row, receiver.fault_after)
        previous = self._counters.get(role)
        self._counters[role] = counter
        steps = None if previous is None else (counter - previous) % COUNTER_MODULUS or COUNTER_MODULUS
        self._status_awaited.discard(role)
        return Sample(role, translate(decoded.values), steps, status.value)

    def idle(self, input_name: str) -> None:
        self._e2e[input_name].no_new_data()

    def frames(self, now: float, state: str, commands: Sequence[AxisCommand], hoist: HoistCommand | None = None
               ) -> list[Frame]:
        if self._status_awaited:
            return []
        if self.hoist and hoist is None:
            raise ValueError("a crane with a hoist needs a hoist command every tick")
        frames = []
        for role, counter, command in zip(self._commands, self._command_counters, commands, strict=True):
            values = {"force_n": command.force_n, "enable": command.enable, "quick_stop": command.quick_stop}
            arbitration_id, data = self.codec.encode(role, values, counter.peek())
            frames.append(Frame(arbitration_id, data))
        if self.hoist:
            values = {"hoist_setpoint": hoist.setpoint, "enable": hoist.enable, "quick_stop": hoist.quick_stop}
            frames.append(Frame(*self.codec.encode("hoist_command", values, self._hoist_counter.peek())))
            self._hoist_counter.next()
        for counter in self._command_counters:
            counter.next()
        if self._next_heartbeat is None or now >= self._next_heartbeat - 1e-9:
            self._next_heartbeat = (self._next_heartbeat or now) + self.heartbeat_period
            if self._next_heartbeat <= now:
                self._next_heartbeat = now + self.heartbeat_period
            values = {"gateway_state": self._gateway_states[state]}
            arbitration_id, data = self.codec.encode("gateway_heartbeat", values, self._heartbeat_counter.next())
            frames.append(Frame(arbitration_id, data))
        return frames

    def reset(self) -> None:
        for receiver in self._e2e.values():
            receiver.reset()

    def receive_ids(self) -> list[int]:
        roles = [spec.name for spec in self.inputs] + ["sync", *self._commands] + ["hoist_command"] * self.hoist
        return [self.codec.arbitration_id(role) for role in roles if self.codec.has_role(role)]

    def e2e_counts(self) -> dict[str, dict[str, int]]:
        return {name: {s.value: n for s, n in receiver.counts.items() if n} for name, receiver in self._e2e.items()}

    def receiver(self, input_name: str) -> E2EReceiver:
        """The end-to-end check of a protected input (tests look at its counts)."""
        return self._e2e[input_name]
