"""The CANopen protocol: the gateway as NMT master, SYNC producer and heartbeat consumer (docs/CANOPEN.md).

Per tick, in this order: the RPDO1 of every started drive (controlword + target torque; the hoist drive's
controlword + target velocity or position), boot frames (NMT, one SDO request per booting node), the
gateway's heartbeat when due, and SYNC last (unless `daemon.tick_source: sync`: then the interface's
periodic sender sends it, and the tick follows it). The nodes answer SYNC with their TPDOs, which the next
tick uses; a TPDO that has not arrived by the next tick is missing (`canopen.tpdo_missing_fault_after` in a
row fault).

Inputs (the first axis keeps the DBC protocol's names; the bridge's of a two-axis crane are prefixed,
`bridge_encoder`, `bridge_status`, `bridge_drive_heartbeat`, `bridge_encoder_heartbeat`):
- `encoder`: the CiA 406 encoder's 0x6004 (or the drive's 0x6064 without an encoder), m;
- `swing`: the CiA 410 slope 0x6010, rad, and on two axes the lateral slope 0x6020 as θy (no rates: the
  gateway differentiates the angles);
- `status`: the drive's statusword and torque actual (TPDO1): condition, fault, actual force;
- `drive_heartbeat`, `encoder_heartbeat`, `swing_heartbeat`: each node's heartbeat, due within 1.5 of
  `canopen.heartbeat_ms`;
- a crane with a hoist: `hoist_encoder` (the rope length: the hoist drive's position actual 0x6064, m),
  `hoist_status` (axis `hoist`: its statusword, and its torque actual 0x6077 as the rope tension in
  `actual_force_n`), `hoist_drive_heartbeat`.

All drives run under the gateway's one state machine: each tick's RPDO of every drive carries the
controlword towards the same state (ENABLING waits for every drive, the hoist's included; a FAULT
quick-stops every drive with zero torque, and the hoist's with zero speed or its rope length held).

Faults of its own (ProtocolFault, each naming the node): a failed boot (SDO abort, timeout, wrong device
type, PDO map that does not match), an EMCY, a boot-up message or another NMT state in a heartbeat after
the node was started, a TPDO missing after SYNC, a CiA 402 step not confirmed by the statusword in time, a
drive in local control (statusword bit 9 clear) while enabling or enabled, a foreign frame with one of the
gateway's own identifiers. Not faults: a node whose boot-up does not come (reset again, then awaited:
`enable` says why), a drive's warning (statusword bit 7: a protocol event).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import Any

from cranegw.config import Config, axis_controller, axis_names
from cranegw.protocol.base import (
    DRIVE_STATUS,
    HEARTBEAT,
    HEARTBEAT_TIMEOUT_PERIODS,
    HOIST,
    MASTER_SWITCH,
    POSITION,
    ROPE,
    SWING,
    AxisCommand,
    CommandError,
    DriveProtocol,
    Frame,
    HoistCommand,
    InputSpec,
    ProtocolFault,
    Received,
    Rejection,
    Sample,
)
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.boot import BOOT_UP, NMT, OPERATIONAL, SDO, BootFailure, NodeBoot, Step
from cranegw.protocol.canopen.check import canopen_problems
from cranegw.protocol.canopen.nodes import (
    CSP_MODE,
    CST_MODE,
    CSV_MODE,
    DriveScaling,
    NodeError,
    NodeSpec,
    Pdo,
    PositionCounter,
    crane_nodes,
    interpolation_period,
    lever_deflection,
    master_switch_levers,
)
from cranegw.protocol.canopen.sdo import SdoFailure, SdoRequest

OE, SOD, QSA, FAULT = "OPERATION ENABLED", "SWITCH ON DISABLED", "QUICK STOP ACTIVE", "FAULT"
_I16 = 32767
_I32 = 2**31 - 1
_EMCY = struct.Struct("<HB")


class _Node:
    """What the master knows of one node while it runs."""

    def __init__(self, spec: NodeSpec, cfg: Config):
        self.spec = spec
        section = getattr(cfg.canopen, spec.section)
        self.per_m = getattr(section, "increments_per_m", 1.0)     # position increments per m (drive, encoder)
        self.step_deg = getattr(section, "resolution_mdeg", 1) / 1000.0   # slope count, ° (inclinometer)
        self.offset_m = getattr(section, "position_offset_m", 0.0)        # the axis position at 0 counts
        self.boot_timeout_s = section.boot_timeout_s if section.boot_timeout_s is not None else \
            cfg.canopen.boot_timeout_s
        self.boot_retries = section.boot_retries if section.boot_retries is not None else cfg.canopen.boot_retries
        # the position object (encoder 0x6004, drive 0x6064) at its EDS width, followed across its wrap
        position = spec.variable(co.ENCODER_POSITION if spec.role == "encoder" else co.POSITION_ACTUAL) \
            if spec.role in ("encoder", "drive") else None
        self.position = PositionCounter(len(position) if position is not None else 32,
                                        position is not None and position.data_type in (0x02, 0x03, 0x04, 0x15))
        self.boot: NodeBoot | None = None
        self.started = False         # NMT start sent: its RPDOs go out
        self.operational = False     # started and every TPDO seen: supervised
        self.checking = False        # a SYNC went out since it became operational: its TPDOs are due
        self.nmt_state: int | None = None
        self.tpdo_ids = tuple(pdo.cob_id for pdo in spec.tpdos)
        self.tpdo_set = frozenset(self.tpdo_ids)
        self.seen: set[int] = set()                     # TPDOs since the last SYNC
        self.missing_in_row = dict.fromkeys(self.tpdo_ids, 0)
        self.waived: set[int] = set()                   # missing at the last check: lockstep does not wait
        self.last_emcy: tuple[int, int] | None = None
        self.heartbeat_at: float | None = None          # the master switch's: its heartbeat, supervised here
        self.heartbeat_lost = False


class _Drive:
    """A CiA 402 drive: its statusword, scaling and the controlword the master sends."""

    def __init__(self, node: _Node, cfg: Config):
        self.node = node
        self.cfg = getattr(cfg.canopen, node.spec.section)
        self.mode = node.spec.mode
        # an axis's force limit bounds its torque; the hoist's (velocity, position) has none of the gateway's
        self.force_limit_n = axis_controller(cfg, node.spec.axis).force_limit_n if self.mode is CST_MODE else None
        self.rpdo: Pdo = node.spec.rpdos[0]
        self.target = 0                                  # the RPDO's setpoint last sent (counts)
        self.scaling: DriveScaling | None = None        # once 0x6076 is read
        self.limit_permille = 0
        self.max_torque = 0
        self.statusword: int | None = None
        self.state = "UNKNOWN"
        self.controlword = 0
        self.step: tuple[str, int, float] | None = None  # (state, controlword, since) while a transition is due
        self.reset_since: float | None = None            # the operator's fault reset, until confirmed
        self.reset_low_sent = True                       # bit 7 was low in the last controlword: an edge is next
        self.reset_high_at: float | None = None          # when bit 7 went high (held fault_reset_hold_s at least)
        self.warnings = 0                                # statusword bit 7 (warning) rising edges seen
        self.error_code: int | None = None               # 0x603F, read when the drive reports FAULT
        self.error_sdo: SdoRequest | None = None
        self.error_sdo_at = 0.0
        self.position_m: float | None = None
        self.velocity_m_s: float | None = None
        self.force_n = 0.0

    def rated(self, value: int | None) -> str | None:
        if not value or value <= 0:
            return f"motor rated torque 0x6076 = {value}: must be positive"
        self.scaling = DriveScaling.of(self.cfg, value)
        if self.force_limit_n is None:
            self.max_torque = self.cfg.max_torque_permille or 0
            return None
        self.max_torque = self.scaling.max_torque_permille(self.cfg, self.force_limit_n)
        force_limit = math.floor(self.scaling.permille(self.force_limit_n) + 1e-9)
        self.limit_permille = min(self.max_torque, force_limit, _I16)
        return None

    def setpoint(self, command: AxisCommand | HoistCommand) -> int:
        """RPDO1's setpoint this tick: the target torque (‰, CST) or velocity (increments/s, CSV), zero unless
        enabled in Operation enabled; the target position (increments, CSP) always, the held rope included."""
        if isinstance(command, AxisCommand):         # an axis's drive, in CST
            force = command.force_n
            if not math.isfinite(force):
                raise CommandError(f"force {force!r} N is not finite")
            if not (command.enable and self.scaling is not None and self.state == OE):
                return 0
            return max(-self.limit_permille, min(self.limit_permille, round(self.scaling.permille(force))))
        value = command.setpoint
        unit = "m/s" if self.mode is CSV_MODE else "m"
        if not math.isfinite(value):
            raise CommandError(f"hoist setpoint {value!r} {unit} is not finite")
        if self.mode is CSV_MODE and not (command.enable and self.state == OE):
            return 0
        counts = round(value * self.node.per_m)
        if abs(counts) > _I32:
            raise CommandError(f"hoist setpoint {value:g} {unit} is {counts} increments: beyond the I32 range of "
                               f"0x{self.rpdo.entries[1].variable.index:04X}")
        return counts

    def fault_text(self) -> str:
        if self.error_code is not None:
            return f"0x603F = 0x{self.error_code:04X} {co.error_text(self.error_code)}"
        if self.node.last_emcy is not None:
            code = self.node.last_emcy[0]
            return f"EMCY 0x{code:04X} {co.error_text(code)}"
        return f"statusword 0x{self.statusword or 0:04X}"


class CanopenProtocol(DriveProtocol):
    name = "canopen"
    enable_handshake = True

    def __init__(self, cfg: Config):
        problems = canopen_problems(cfg)
        if problems:
            raise NodeError("canopen: " + "; ".join(problems))
        self.cfg = cfg
        self.period = cfg.daemon.period_s
        co_cfg = cfg.canopen
        self.specs = crane_nodes(cfg)
        self.nodes = {spec.node_id: _Node(spec, cfg) for spec in self.specs}
        self.drives = {spec.node_id: _Drive(self.nodes[spec.node_id], cfg) for spec in self.specs
                       if spec.role == "drive"}
        # the drives in the order of the axes, as the gateway's commands come
        self._axis_drives = [next(d for d in self.drives.values() if d.node.spec.axis == axis)
                             for axis in axis_names(cfg)]
        self._hoist_drive = next((d for d in self.drives.values() if d.node.spec.axis == HOIST), None)
        self.sync_from_tick = cfg.daemon.tick_source != "sync"
        self.sync_id = None if self.sync_from_tick else co.SYNC_ID
        self.heartbeat_id = co.HEARTBEAT_BASE + co_cfg.master_node_id
        self.heartbeat_period = co_cfg.heartbeat_ms / 1000.0
        self._next_heartbeat: float | None = None
        self._missing_limit = co_cfg.tpdo_missing_fault_after
        self._state_timeout = co_cfg.state_timeout_s
        self._pending: list[ProtocolFault | Rejection] = []
        self._notes: list[tuple[float, str, dict[str, Any]]] = []
        self._now = 0.0
        self._levers = master_switch_levers(cfg)
        self._heartbeat_timeout = HEARTBEAT_TIMEOUT_PERIODS * self.heartbeat_period
        self.inputs = self._input_specs()
        self._swing_keys = next((i.quantities for i in self.inputs if i.kind == SWING), ())
        self._slopes = (co.INCLINOMETER_SLOPE, co.INCLINOMETER_SLOPE_LATERAL)[:len(self._swing_keys)]
        self._tpdo = {pdo.cob_id: (self.nodes[spec.node_id], pdo) for spec in self.specs for pdo in spec.tpdos}
        self._pdo_names = pdo_describers(self.specs)
        self._masquerade = {pdo.cob_id: f"the RPDO of {spec.label}" for spec in self.specs for pdo in spec.rpdos}
        self._masquerade[self.heartbeat_id] = "the gateway's heartbeat"
        self._masquerade[co.NMT_ID] = "NMT (another NMT master)"
        if self.sync_from_tick:
            self._masquerade[co.SYNC_ID] = "SYNC (another SYNC producer)"
        for node in self.nodes.values():
            self._begin_boot(node, reset=True)

    # ---- set-up -------------------------------------------------------------------------------------

    def _input_specs(self) -> tuple[InputSpec, ...]:
        heartbeat_timeout = self.cfg.daemon.drive_heartbeat_timeout_periods * self.heartbeat_period
        specs = []
        for spec in self.specs:
            node = self.nodes[spec.node_id]
            for what, name in spec.inputs.items():
                if what == "position":
                    label = spec.label if spec.role == "encoder" else f"{spec.label} position actual"
                    specs.append(InputSpec(name, POSITION, spec.axis, label, None, 1.0 / node.per_m, ("position_m",)))
                elif what == "rope":
                    specs.append(InputSpec(name, ROPE, HOIST, f"{spec.label} rope length", None,
                                           1.0 / node.per_m, ("rope_length_m",)))
                elif what == "swing":
                    quantities = ("swing_angle_rad", "swing_angle_y_rad")[:len(axis_names(self.cfg))]
                    specs.append(InputSpec(name, SWING, None, spec.label, None, 0.0, quantities))
                elif what == "master_switch":     # its freshness: manual mode's deadman, as on DBC
                    quantities = (*(f"{lever}_deflection" for lever in self._levers), "enable")
                    specs.append(InputSpec(name, MASTER_SWITCH, None, spec.label, None, 0.0, quantities))
                elif what == "status":
                    specs.append(InputSpec(name, DRIVE_STATUS, spec.axis, f"{spec.label} status", None, 0.0,
                                           ("condition", "fault", "actual_force_n", "detail")))
                else:
                    specs.append(InputSpec(name, HEARTBEAT, spec.axis, f"{spec.label} heartbeat", heartbeat_timeout,
                                           0.0, ("condition",)))
        return tuple(specs)

    def _steps(self, node: _Node, reset: bool) -> list[Step]:
        spec, co_cfg = node.spec, self.cfg.canopen
        steps: list[Step] = []
        if reset:
            steps += [Step(NMT, "NMT reset communication", co.NMT_RESET_COMMUNICATION),
                      Step(BOOT_UP, "the boot-up message after NMT reset communication")]
        expected_type = spec.variable(co.DEVICE_TYPE).default

        def device_type(value: int | None) -> str | None:
            if value == expected_type:
                return None
            return (f"wrong device type 0x{value or 0:08X} (profile {(value or 0) & 0xFFFF}), expected "
                    f"0x{expected_type:08X} (profile {expected_type & 0xFFFF}, from {spec.eds})")

        steps.append(self._read(spec, co.DEVICE_TYPE, 0, device_type))
        drive = self.drives.get(spec.node_id)
        mode = spec.mode
        if drive is not None:
            bit = mode.supported_bit.bit_length() - 1
            steps.append(self._read(spec, co.SUPPORTED_DRIVE_MODES, 0, lambda v: None if (v or 0) & mode.supported_bit
                                    else f"0x6502 = 0x{v or 0:08X}: {mode.name.lower()} (bit {bit}) not supported"))
        configure = spec.pdo_setup == "configure"
        if configure:
            steps += self._unused_pdo_steps(spec)
        for pdo in (*spec.rpdos, *spec.tpdos):
            steps += self._pdo_steps(spec, pdo, configure)
        if drive is not None:
            value, index = interpolation_period(self.period)
            consumer = co_cfg.master_node_id << 16 | round(HEARTBEAT_TIMEOUT_PERIODS * co_cfg.heartbeat_ms)
            steps += [
                self._write(spec, co.MODES_OF_OPERATION, 0, mode.value),
                self._write(spec, co.INTERPOLATION_PERIOD, 1, value),
                self._write(spec, co.INTERPOLATION_PERIOD, 2, index),
                self._write(spec, co.CONSUMER_HEARTBEAT, 1, consumer),
                self._write(spec, co.ABORT_CONNECTION_OPTION, 0, drive.cfg.abort_connection_option),
                self._write(spec, co.QUICK_STOP_OPTION, 0, drive.cfg.quick_stop_option),
            ]
            # the torque scaling: force ↔ ‰ of the rated torque (the hoist's: the rope tension of its torque
            # actual); an axis's torque clamped at 0x6072, the hoist's only when configured
            steps.append(self._read(spec, co.RATED_TORQUE, 0, drive.rated))
            if mode is CST_MODE or drive.cfg.max_torque_permille is not None:
                steps.append(Step(SDO, "write 0x6072 (max torque)",
                                  request=lambda: SdoRequest(spec.variable(co.MAX_TORQUE), drive.max_torque)))
            display = self._read(spec, co.MODES_OF_OPERATION_DISPLAY, 0, lambda v: None if v == mode.value else
                                 f"modes of operation display 0x6061 = {v}: the drive did not take "
                                 f"{mode.name.lower()} ({mode.value})")
            display.poll_s = drive.cfg.mode_timeout_s
            steps.append(display)
        if spec.role == "inclinometer":
            steps.append(self._write(spec, co.INCLINOMETER_RESOLUTION, 0, co_cfg.swing_sensor.resolution_mdeg))
        steps += [self._write(spec, co.PRODUCER_HEARTBEAT, 0, co_cfg.heartbeat_ms),
                  Step(NMT, "NMT start", co.NMT_START),
                  Step(OPERATIONAL, "every TPDO after NMT start (" + ", ".join(p.name for p in spec.tpdos) + ")")]
        return steps

    @staticmethod
    def _read(spec: NodeSpec, index: int, subindex: int, check: Any) -> Step:
        variable = spec.variable(index, subindex)
        return Step(SDO, f"read 0x{index:04X}:{subindex:02X}", request=lambda: SdoRequest(variable), check=check)

    @staticmethod
    def _write(spec: NodeSpec, index: int, subindex: int, value: int) -> Step:
        variable = spec.variable(index, subindex)
        return Step(SDO, SdoRequest(variable, value).describe(), request=lambda: SdoRequest(variable, value))

    def _pdo_steps(self, spec: NodeSpec, pdo: Pdo, configure: bool) -> list[Step]:
        """Configure (or only check) one PDO. Its COB-ID keeps the device's bit 30 (RTR not allowed, which many
        devices hold at 1) and is compared without it; a read-only map (`pdo.fixed`) is read, never written."""
        comm, mapping = pdo.comm_index, pdo.map_index
        entries = [entry.mapping for entry in pdo.entries]
        steps = []
        if configure:
            kept = {"bits": 0}

            def keep(value: int | None) -> None:
                kept["bits"] = (value or 0) & co.PDO_NO_RTR

            def cob_id(extra: int) -> Step:
                variable = spec.variable(comm, 1)
                return Step(SDO, f"write 0x{comm:04X}:01 (COB-ID)",
                            request=lambda: SdoRequest(variable, pdo.cob_id | kept["bits"] | extra))

            steps += [self._read(spec, comm, 1, keep), cob_id(co.PDO_INVALID),
                      self._write(spec, comm, 2, co.SYNCHRONOUS)]
            if not pdo.fixed:
                steps.append(self._write(spec, mapping, 0, 0))
                steps += [self._write(spec, mapping, k, entry) for k, entry in enumerate(entries, 1)]
                steps.append(self._write(spec, mapping, 0, len(entries)))
            steps.append(cob_id(0))

        def expect(what: str, wanted: int, show: Any = hex, mask: int = 0xFFFFFFFF) -> Any:
            def check(value: int | None) -> str | None:
                if (value or 0) & mask == wanted & mask:
                    return None
                return f"{pdo.name} {what} is {show(value or 0)}, expected {show(wanted)}"
            return check

        def cob(value: int) -> str:
            return f"0x{value:X}" + (" (bit 30, RTR not allowed, is not compared)" if value & co.PDO_NO_RTR else "")

        steps += [self._read(spec, comm, 1, expect(f"COB-ID 0x{comm:04X}:01", pdo.cob_id, cob,
                                                   ~co.PDO_NO_RTR & 0xFFFFFFFF)),
                  self._read(spec, comm, 2, expect(f"transmission type 0x{comm:04X}:02", co.SYNCHRONOUS, str)),
                  self._read(spec, mapping, 0, expect(f"mapping 0x{mapping:04X}:00 (number of objects)", len(entries),
                                                      str))]
        for k, entry in enumerate(pdo.entries, 1):
            steps.append(self._read(spec, mapping, k, expect(f"mapping 0x{mapping:04X}:{k:02X}", entry.mapping,
                                                             lambda v: f"0x{v:08X}")))
        return steps

    def _unused_pdo_steps(self, spec: NodeSpec) -> list[Step]:
        """Every PDO of the EDS the gateway does not use is disabled (bit 31 of its COB-ID, the rest kept): no
        default TPDO the node would send, no RPDO it would take."""
        steps = []
        for comm in spec.unused_pdos():
            read = {"value": 0}

            def keep(value: int | None, read: dict = read) -> None:
                read["value"] = value or 0

            variable = spec.variable(comm, 1)
            steps += [self._read(spec, comm, 1, keep),
                      Step(SDO, f"write 0x{comm:04X}:01 (COB-ID, disabled)",
                           request=lambda variable=variable, read=read: SdoRequest(variable,
                                                                                   read["value"] | co.PDO_INVALID))]
        return steps

    def _begin_boot(self, node: _Node, reset: bool) -> None:
        co_cfg = self.cfg.canopen
        label, node_id = node.spec.label, node.spec.node_id
        node.boot = NodeBoot(self._steps(node, reset), co_cfg.sdo_timeout_s, node.boot_timeout_s, node.boot_retries,
                             lambda text: self._note(self._now, f"{label}: boot {text}", {"node": node_id,
                                                                                          "boot": "step"}))
        node.position.reset()
        node.started = node.operational = node.checking = False
        node.seen.clear()
        node.waived.clear()
        node.missing_in_row = dict.fromkeys(node.tpdo_ids, 0)
        node.heartbeat_at, node.heartbeat_lost = None, False
        drive = self.drives.get(node.spec.node_id)
        if drive is not None:
            drive.statusword, drive.state, drive.step, drive.error_code = None, "UNKNOWN", None, None
            drive.error_sdo = None          # the node's SDO channel is the boot's again

    @classmethod
    def config_problems(cls, cfg: Config) -> list[str]:
        return canopen_problems(cfg)

    # ---- receiving ----------------------------------------------------------------------------------

    def receive(self, now: float, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                is_remote_frame: bool = False) -> Received | None:
        if is_extended_id:
            return None
        self._now = now
        found = self._tpdo.get(arbitration_id)
        if found is not None and not is_remote_frame:
            return self._on_tpdo(now, found[0], found[1], data)
        masquerade = self._masquerade.get(arbitration_id)
        if masquerade is not None:
            return ProtocolFault(f"masquerade: a frame with the ID 0x{arbitration_id:03X} of {masquerade} was sent "
                                 "by another node", "masquerade")
        if is_remote_frame:
            return None
        function, node_id = arbitration_id & 0x780, arbitration_id & 0x7F
        if arbitration_id == co.SYNC_ID:
            self._on_sync(now)
            return None
        node = self.nodes.get(node_id)
        if node is None:
            return None
        if function == co.HEARTBEAT_BASE:
            return self._on_heartbeat(now, node, data)
        if function == co.EMCY_BASE:
            return self._on_emcy(node, data)
        if arbitration_id == co.SDO_TX_BASE + node_id:
            return self._on_sdo(now, node, data)
        return None

    def _on_tpdo(self, now: float, node: _Node, pdo: Pdo, data: bytes) -> Received | None:
        if len(data) != pdo.layout.size:
            return ProtocolFault(f"{node.spec.label}: {pdo.name} of {len(data)} bytes, its map says "
                                 f"{pdo.layout.size}", "wrong_length")
        node.seen.add(pdo.cob_id)
        if not node.operational and node.started and node.boot is not None and node.seen >= node.tpdo_set \
                and node.boot.reached(OPERATIONAL):
            node.boot = None
            self._booted(now, node)
        values = pdo.layout.unpack(data)
        spec = node.spec
        role = spec.role
        if role == "encoder":
            position = node.offset_m + node.position.update(values[pdo.position(co.ENCODER_POSITION)]) / node.per_m
            return Sample(spec.inputs["position"], {"position_m": position}, None, "ok")
        if role == "master_switch":
            return self._master_switch(now, node, pdo, values)
        if role == "inclinometer":      # 0x6010 θ, and on two axes 0x6020 θy
            slopes = (values[pdo.position(index)] for index in self._slopes)
            return Sample("swing", dict(zip(self._swing_keys, (math.radians(v * node.step_deg) for v in slopes),
                                            strict=True)), None, "ok")
        drive = self.drives[spec.node_id]
        if pdo.number == 2:
            counts = node.position.update(values[pdo.position(co.POSITION_ACTUAL)])
            drive.position_m = node.offset_m + counts / node.per_m
            drive.velocity_m_s = values[pdo.position(co.VELOCITY_ACTUAL)] / node.per_m
            if "rope" in spec.inputs:
                return Sample(spec.inputs["rope"], {"rope_length_m": drive.position_m}, None, "ok")
            name = spec.inputs.get("position")
            return None if name is None else Sample(name, {"position_m": drive.position_m}, None, "ok")
        return self._drive_status(now, drive, values[pdo.position(co.STATUSWORD)],
                                  values[pdo.position(co.TORQUE_ACTUAL)])

    def _master_switch(self, now: float, node: _Node, pdo: Pdo, values: tuple[int, ...]) -> Sample:
        """The levers' 0x6401 counts as deflections and the enable bit of 0x6000; with its heartbeat lost, a
        released master switch (no enable, no deflection): manual mode stops the crane under control."""
        ms = self.cfg.canopen.master_switch
        if self._master_switch_silent(now, node):
            return Sample("master_switch", {**{f"{lever}_deflection": 0.0 for lever in self._levers},
                                            "enable": False}, None, "heartbeat_lost")
        deflections = {f"{lever}_deflection": lever_deflection(
            values[pdo.position(co.ANALOG_INPUT_16, getattr(ms, lever).subindex)], getattr(ms, lever))
            for lever in self._levers}
        inputs = values[pdo.position(co.DIGITAL_INPUT_8, ms.enable_subindex)]
        return Sample("master_switch", {**deflections, "enable": bool(inputs >> ms.enable_bit & 1)}, None, "ok")

    def _master_switch_silent(self, now: float, node: _Node) -> bool:
        """Its heartbeat late (1.5 of canopen.heartbeat_ms since the last, or since it became operational); the
        loss and the return are noted once each."""
        if node.heartbeat_at is None:
            return False
        lost = now - node.heartbeat_at > self._heartbeat_timeout + 1e-9
        if lost != node.heartbeat_lost:
            node.heartbeat_lost = lost
            self._note(now, f"{node.spec.label}: " + (
                f"heartbeat lost ({(now - node.heartbeat_at) * 1000:.0f} ms, deadline "
                f"{self._heartbeat_timeout * 1000:.0f} ms): its levers are void" if lost else "heartbeat back"),
                {"node": node.spec.node_id, "heartbeat_lost": lost})
        return lost

    def _drive_status(self, now: float, drive: _Drive, statusword: int, torque: int) -> Sample:
        state = co.drive_state(statusword)
        if state == FAULT and drive.state != FAULT and drive.error_sdo is None:
            drive.error_code = None
            drive.error_sdo = SdoRequest(drive.node.spec.variable(co.ERROR_CODE))   # 0x603F, sent next tick
            drive.error_sdo_at = -1.0
        label = drive.node.spec.label
        if state != FAULT and drive.reset_since is not None:
            drive.reset_since = None
            drive.error_code = drive.node.last_emcy = None       # the fault is gone: so are its codes
            self._note(now, f"{label}: fault reset confirmed ({state})", {"node": drive.node.spec.node_id})
        warning = bool(statusword & co.SW_WARNING)
        if warning != bool((drive.statusword or 0) & co.SW_WARNING):
            drive.warnings += warning
            self._note(now, f"{label}: " + (f"warning (statusword 0x{statusword:04X} bit 7; 0x603F names it on "
                                             "most drives)" if warning else "warning gone (statusword bit 7)"),
                       {"node": drive.node.spec.node_id, "warning": warning})
        drive.statusword, drive.state = statusword, state
        drive.force_n = drive.scaling.force_n(torque) if drive.scaling is not None else 0.0
        condition = co.CONDITIONS.get(state, "DISABLED")
        detail = f"{state}, statusword 0x{statusword:04X}"
        fault = "NONE"
        if condition == "FAULT":
            fault = drive.fault_text()
            if drive.reset_since is not None:   # the operator's reset is on its way: not a new fault yet
                condition, detail = "DISABLED", f"{detail}, fault reset sent"
        return Sample(drive.node.spec.inputs["status"], {"condition": condition, "fault": fault,
                                                         "actual_force_n": drive.force_n, "detail": detail},
                      None, "ok")

    def _on_sync(self, now: float) -> None:
        """A SYNC from the interface's periodic sender (tick_source: sync): the TPDOs of the previous one are due."""
        self._pending += self._check_tpdos()
        self._sync_sent()

    def _on_heartbeat(self, now: float, node: _Node, data: bytes) -> Received | None:
        if len(data) < 1:
            return None
        state = data[0] & 0x7F
        node.nmt_state = state
        spec = node.spec
        if state == co.BOOT_UP:
            if node.boot is not None and (node.boot.reached(BOOT_UP) or node.boot.position == 0):
                return None          # the boot-up awaited, or one from before the boot began (its reset comes)
            was_running = node.started
            self._note(now, f"{spec.label}: boot-up message" + (" mid-run: booting it again" if was_running else ""),
                       {"node": spec.node_id})
            self._begin_boot(node, reset=False)
            if was_running:
                return ProtocolFault(f"{spec.label}: boot-up message mid-run (NMT state change: the node restarted)",
                                     "nmt_state")
            return None
        if node.operational and state != co.OPERATIONAL:
            node.operational = node.checking = node.started = False
            self._note(now, f"{spec.label}: NMT {co.nmt_state_name(state)}: booting it again", {"node": spec.node_id})
            self._begin_boot(node, reset=True)
            return ProtocolFault(f"{spec.label}: NMT state change to {co.nmt_state_name(state)} (expected "
                                 "OPERATIONAL)", "nmt_state")
        if spec.role == "master_switch":
            node.heartbeat_at = now
            self._master_switch_silent(now, node)
            return None
        return Sample(spec.inputs["heartbeat"], {"condition": co.nmt_state_name(state)}, None, "ok")

    def _on_emcy(self, node: _Node, data: bytes) -> Received | None:
        if len(data) < 3:
            return ProtocolFault(f"{node.spec.label}: EMCY of {len(data)} bytes", "emcy")
        code, register = _EMCY.unpack_from(data)
        if code & 0xFF00 == 0:
            self._note(self._now, f"{node.spec.label}: EMCY error reset", {"node": node.spec.node_id})
            return None
        node.last_emcy = (code, register)
        return ProtocolFault(f"{node.spec.label}: EMCY 0x{code:04X} {co.error_text(code)} (error register "
                             f"0x{register:02X})", "emcy")

    def _on_sdo(self, now: float, node: _Node, data: bytes) -> Received | None:
        drive = self.drives.get(node.spec.node_id)
        if drive is not None and drive.error_sdo is not None and drive.error_sdo_at >= 0 \
                and drive.error_sdo.answers(data):
            request, drive.error_sdo = drive.error_sdo, None
            try:
                drive.error_code = request.answer(data)
            except SdoFailure as exc:
                self._note(now, f"{node.spec.label}: 0x603F not read: {exc}", {"node": node.spec.node_id})
                return None
            self._note(now, f"{node.spec.label}: {drive.fault_text()}", {"node": node.spec.node_id,
                                                                        "error_code": drive.error_code})
            return None
        boot = node.boot
        if boot is None or boot.sdo is None:
            return None
        try:
            boot.answer(data, now)
        except BootFailure as exc:
            return self._boot_failed(now, node, str(exc))
        return None

    def _boot_failed(self, now: float, node: _Node, why: str) -> ProtocolFault:
        message = f"{node.spec.label}: boot refused: {why}; the node stays pre-operational (fix it, then power it " \
                  "up again or restart the gateway)"
        self._note(now, message, {"node": node.spec.node_id})
        return ProtocolFault(message, "boot_failed")

    def _booted(self, now: float, node: _Node) -> None:
        node.operational = True
        if node.spec.role == "master_switch" and node.heartbeat_at is None:
            node.heartbeat_at = now        # its heartbeat is due from here on
        drive = self.drives.get(node.spec.node_id)
        extra = ""
        if drive is not None and drive.scaling is not None and drive.force_limit_n is not None:
            extra = f"; max torque {drive.max_torque} ‰, command limit {drive.limit_permille} ‰"
        elif drive is not None:
            extra = f"; {drive.mode.name.lower()}"
        done = "configured" if node.spec.pdo_setup == "configure" else "checked"
        self._note(now, f"{node.spec.label}: operational (PDOs {done}{extra})", {"node": node.spec.node_id})

    # ---- the tick -----------------------------------------------------------------------------------

    def supervise(self, now: float) -> list[ProtocolFault | Rejection]:
        self._now = now
        found, self._pending = self._pending, []
        for node in self.nodes.values():
            if node.boot is not None and not node.boot.done:
                try:
                    waited = node.boot.overdue(now)
                except BootFailure as exc:
                    found.append(self._boot_failed(now, node, str(exc)))
                    continue
                if waited is not None:
                    self._note(now, f"{node.spec.label}: {waited}", {"node": node.spec.node_id, "boot": "wait"})
            elif node.operational and node.spec.role == "master_switch":
                self._master_switch_silent(now, node)
        if self.sync_from_tick:
            found += self._check_tpdos()
        for drive in self.drives.values():
            found += self._check_drive(now, drive)
        return found

    def _check_tpdos(self) -> list[ProtocolFault | Rejection]:
        found: list[ProtocolFault | Rejection] = []
        for node in self.nodes.values():
            if not node.checking:
                continue
            node.waived.clear()
            for cob_id in node.tpdo_ids:
                if cob_id in node.seen:
                    node.missing_in_row[cob_id] = 0
                    continue
                node.waived.add(cob_id)
                node.missing_in_row[cob_id] += 1
                missing = node.missing_in_row[cob_id]
                # the master switch's TPDO missing is its deadman's business (manual.command_timeout_s)
                if missing >= self._missing_limit and node.spec.role != "master_switch":
                    pdo = self._tpdo[cob_id][1]
                    found.append(ProtocolFault(
                        f"{node.spec.label}: {pdo.name} missing after SYNC ({missing} in a row; "
                        f"canopen.tpdo_missing_fault_after = {self._missing_limit})", "tpdo_missing"))
        return found

    def _check_drive(self, now: float, drive: _Drive) -> list[ProtocolFault]:
        label = drive.node.spec.label
        if drive.statusword is not None and not drive.statusword & co.SW_REMOTE and (drive.step is not None
                                                                                    or drive.state == OE):
            drive.step = None
            return [ProtocolFault(f"{label}: drive in local control (statusword 0x{drive.statusword:04X}: bit 9, "
                                  "remote, is 0): it does not take the gateway's controlword", "cia402_local")]
        if drive.error_sdo is not None and drive.error_sdo_at >= 0 and now - drive.error_sdo_at > \
                self.cfg.canopen.sdo_timeout_s + 1e-9:
            drive.error_sdo = None
            self._note(now, f"{label}: 0x603F not answered", {"node": drive.node.spec.node_id})
        if drive.reset_since is not None and now - drive.reset_since > self._state_timeout + 1e-9:
            drive.reset_since = None
            return [ProtocolFault(f"{label}: fault reset not confirmed by the statusword within "
                                  f"{self._state_timeout * 1000:.0f} ms (still {drive.state}: {drive.fault_text()})",
                                  "cia402_timeout")]
        if drive.step is None:
            return []
        state, controlword, since = drive.step
        if now - since > self._state_timeout + 1e-9 and drive.state == state:
            drive.step = None
            return [ProtocolFault(f"{label}: controlword 0x{controlword:04X} not confirmed by the statusword within "
                                  f"{self._state_timeout * 1000:.0f} ms (still {state}, statusword "
                                  f"0x{drive.statusword or 0:04X})", "cia402_timeout")]
        return []

    def frames(self, now: float, state: str, commands: Sequence[AxisCommand], hoist: HoistCommand | None = None
               ) -> list[Frame]:
        self._now = now
        out: list[Frame] = []
        for drive, command in zip(self._axis_drives, commands, strict=True):
            if drive.node.started:
                out.append(self._rpdo(now, drive, command))
        if self._hoist_drive is not None:
            if hoist is None:
                raise ValueError("a crane with a hoist needs a hoist command every tick")
            if self._hoist_drive.node.started:
                out.append(self._rpdo(now, self._hoist_drive, hoist))
        for node in self.nodes.values():
            self._boot_frames(now, node, out)
        for drive in self.drives.values():
            if drive.error_sdo is not None and drive.error_sdo_at < 0 and drive.node.boot is None:
                drive.error_sdo_at = now
                out.append(Frame(co.SDO_RX_BASE + drive.node.spec.node_id, drive.error_sdo.frame()))
        if self._next_heartbeat is None or now >= self._next_heartbeat - 1e-9:
            self._next_heartbeat = (self._next_heartbeat or now) + self.heartbeat_period
            if self._next_heartbeat <= now:
                self._next_heartbeat = now + self.heartbeat_period
            out.append(Frame(self.heartbeat_id, bytes((co.OPERATIONAL,))))
        if self.sync_from_tick:
            out.append(Frame(co.SYNC_ID, b""))
            self._sync_sent()
        return out

    def _sync_sent(self) -> None:
        for node in self.nodes.values():
            node.seen.clear()
            node.checking = node.operational

    def _boot_frames(self, now: float, node: _Node, out: list[Frame]) -> None:
        boot = node.boot
        if boot is None:
            return
        if boot.done:
            node.boot = None
            return
        request = boot.next_request(now)
        if request is None:
            return
        kind, payload = request
        if kind == NMT:
            out.append(Frame(co.NMT_ID, bytes((payload, node.spec.node_id))))
            if payload == co.NMT_START:
                node.started = True
            self._boot_frames(now, node, out)     # a wait or the next request begins in the same tick
        else:
            out.append(Frame(co.SDO_RX_BASE + node.spec.node_id, payload))

    def _rpdo(self, now: float, drive: _Drive, command: AxisCommand | HoistCommand) -> Frame:
        target = drive.setpoint(command)
        controlword = self._controlword(now, drive, command)
        drive.target = target
        return Frame(drive.rpdo.cob_id, drive.rpdo.layout.pack(controlword, target))

    def _controlword(self, now: float, drive: _Drive, command: AxisCommand | HoistCommand) -> int:
        """The next CiA 402 transition towards what the gateway wants, by python canopen's table; a fault is
        reset only on the operator's request (the rising edge of bit 7)."""
        state = drive.state
        if state in (FAULT, "FAULT REACTION ACTIVE"):
            if drive.reset_since is None or not drive.reset_low_sent:
                controlword = 0
                drive.reset_low_sent = True
                drive.reset_high_at = None
            else:
                controlword = co.FAULT_RESET
                if drive.reset_high_at is None:
                    drive.reset_high_at = now
            drive.step = None
        elif drive.reset_high_at is not None and now - drive.reset_high_at < drive.cfg.fault_reset_hold_s - 1e-9:
            controlword = co.FAULT_RESET                 # the drive needs the edge held: bit 7 stays high
        else:
            drive.reset_high_at = None
            if command.quick_stop:
                want = QSA if state in (OE, QSA) else SOD
            elif command.enable:
                want = OE
            else:
                want = SOD
            if state == want:
                controlword = {OE: 0x000F, QSA: 0x0002}.get(state, 0x0000)
                drive.step = None
            else:
                controlword = co.controlword_towards(state, want) if want == OE else \
                    (0x0002 if want == QSA else 0x0000)
                if command.enable and (drive.step is None or drive.step[:2] != (state, controlword)):
                    drive.step = (state, controlword, now)
                elif not command.enable:
                    drive.step = None
        drive.controlword = controlword
        return controlword

    def idle(self, input_name: str) -> None:
        """No end-to-end counters on CANopen: a missing TPDO is found after SYNC instead."""

    def reset(self) -> None:
        for drive in self.drives.values():
            if drive.state in (FAULT, "FAULT REACTION ACTIVE"):
                drive.reset_since = self._now
                drive.reset_low_sent = not drive.controlword & co.FAULT_RESET
        for node in self.nodes.values():
            node.missing_in_row = dict.fromkeys(node.tpdo_ids, 0)

    def receive_ids(self) -> list[int]:
        ids = {co.NMT_ID, co.SYNC_ID, self.heartbeat_id, *self._tpdo, *self._masquerade}
        for node_id in self.nodes:
            ids |= {co.EMCY_BASE + node_id, co.SDO_TX_BASE + node_id, co.HEARTBEAT_BASE + node_id}
        return sorted(ids)

    def stop(self, now: float) -> list[Frame]:
        """At shut-down: a disabled drive (disable voltage, zero torque or speed; in CSP the last target position),
        then every node pre-operational."""
        out = [Frame(d.rpdo.cob_id, d.rpdo.layout.pack(0, d.target if d.mode is CSP_MODE else 0))
               for d in self.drives.values() if d.node.started]
        if self.sync_from_tick:
            out.append(Frame(co.SYNC_ID, b""))
        out += [Frame(co.NMT_ID, bytes((co.NMT_COMMANDS["PRE-OPERATIONAL"], node_id))) for node_id in self.nodes]
        return out

    def periodic_frames(self) -> list[tuple[Frame, float]]:
        return [] if self.sync_from_tick else [(Frame(co.SYNC_ID, b""), self.period)]

    def not_ready(self) -> str:
        for node in self.nodes.values():
            boot = node.boot
            if boot is not None and boot.failure is not None:
                return f"{node.spec.label}: boot refused: {boot.failure}"
            if boot is not None:
                return f"{node.spec.label} is booting ({boot.describe()})"
        for drive in self.drives.values():
            word = drive.statusword
            if word is not None and not word & co.SW_REMOTE:
                return f"{drive.node.spec.label}: drive in local control (statusword 0x{word:04X}: bit 9, remote, " \
                       "is 0): switch it to remote (bus) control at the drive"
        return ""

    def booting(self) -> bool:
        return any(node.boot is not None and node.boot.failure is None for node in self.nodes.values())

    def lockstep_ready(self) -> bool:
        for node in self.nodes.values():
            boot = node.boot
            if boot is not None and boot.waiting:
                if boot.step is not None and boot.step.kind == OPERATIONAL:
                    if not node.seen >= node.tpdo_set:
                        return False
                elif boot.step is not None:
                    return False
            if node.checking and not node.seen >= node.tpdo_set - node.waived:
                return False
        return all(d.error_sdo is None or d.error_sdo_at < 0 for d in self.drives.values())

    def notes(self) -> list[tuple[float, str, dict[str, Any]]]:
        notes, self._notes = self._notes, []
        return notes

    def _note(self, now: float, message: str, data: dict[str, Any]) -> None:
        self._notes.append((now, message, data))

    def status_info(self) -> dict[str, Any]:
        nodes = {}
        for node in self.nodes.values():
            info: dict[str, Any] = {"name": node.spec.name, "role": node.spec.role,
                                    "nmt": None if node.nmt_state is None else co.nmt_state_name(node.nmt_state),
                                    "boot": node.boot.describe() if node.boot is not None else "done"}
            drive = self.drives.get(node.spec.node_id)
            if drive is not None:
                info.update(cia402=drive.state, statusword=drive.statusword, controlword=drive.controlword,
                            position_actual_m=drive.position_m, velocity_actual_m_s=drive.velocity_m_s,
                            error_code=drive.error_code, warnings=drive.warnings,
                            warning=bool((drive.statusword or 0) & co.SW_WARNING))
            if node.last_emcy is not None:
                info["last_emcy"] = f"0x{node.last_emcy[0]:04X} {co.error_text(node.last_emcy[0])}"
            nodes[str(node.spec.node_id)] = info
        return {"canopen": nodes, "fault_reset_pending": self.resets_pending()}

    def drive_position_m(self, axis: str) -> float | None:
        drive = next((d for d in self._axis_drives if d.node.spec.axis == axis), None)
        return None if drive is None else drive.position_m

    def resets_pending(self) -> list[str]:
        return [d.node.spec.label for d in self.drives.values() if d.reset_since is not None]

    def describe(self, arbitration_id: int, data: bytes) -> dict[str, Any] | None:
        return describe_frame(self, arbitration_id, data)


def pdo_describers(specs: list[NodeSpec]) -> dict[int, tuple[Pdo, str, int, tuple[tuple[str, str], ...]]]:
    """Per PDO COB-ID: the PDO, its service name, its node and its objects (index:subindex, name), for
    `describe_frame`."""
    out = {}
    for spec in specs:
        for pdo in (*spec.tpdos, *spec.rpdos):
            objects = tuple((f"{e.variable.index:04X}:{e.variable.subindex:02X}", e.variable.name)
                            for e in pdo.entries)
            out[pdo.cob_id] = (pdo, pdo.name.split()[0], spec.node_id, objects)
    return out


_NMT_NAMES = {v: k for k, v in co.NMT_COMMANDS.items()}


def describe_frame(protocol: CanopenProtocol, arbitration_id: int, data: bytes) -> dict[str, Any] | None:
    """A CANopen frame per node and object, for the log (the keys of `cranegw.log.canframes`'s `decoded`: one
    type each, a PDO's objects a list, so that the viewers parse the schema)."""
    found = protocol._pdo_names.get(arbitration_id)
    if found is not None:
        pdo, service, node_id, objects = found
        if len(data) == pdo.layout.size:
            return {"service": service, "node": node_id,
                    "objects": [{"object": index, "name": name, "value": value}
                                for (index, name), value in zip(objects, pdo.layout.unpack(data), strict=True)]}
    if arbitration_id == co.NMT_ID and len(data) >= 2:
        return {"service": "NMT", "command": _NMT_NAMES.get(data[0], hex(data[0])), "node": data[1]}
    if arbitration_id == co.SYNC_ID:
        return {"service": "SYNC"}
    node_id = arbitration_id & 0x7F
    function = arbitration_id & 0x780
    if function == co.HEARTBEAT_BASE and data:
        return {"service": "heartbeat", "node": node_id, "state": co.nmt_state_name(data[0] & 0x7F)}
    if function == co.EMCY_BASE and len(data) >= 3:
        code, register = _EMCY.unpack_from(data)
        return {"service": "EMCY", "node": node_id, "error_code": code, "text": co.error_text(code),
                "error_register": register}
    if function in (co.SDO_TX_BASE, co.SDO_RX_BASE) and len(data) >= 8:
        command, index, subindex = struct.unpack_from("<BHB", data)
        out = {"service": "SDO response" if function == co.SDO_TX_BASE else "SDO request", "node": node_id,
               "object": f"{index:04X}:{subindex:02X}", "command": _SDO_COMMANDS.get(command & 0xE0, hex(command))}
        if command == 0x80:
            code = struct.unpack_from("<L", data, 4)[0]
            out.update(command="abort", abort_code=code, text=co.abort_text(code))
        elif command & 0x02:     # expedited: the value travels in bytes 4–7
            size = 4 - (command >> 2 & 0x3) if command & 0x01 else 4
            out["data"] = int.from_bytes(data[4:4 + size], "little")
        return out
    return None


# SDO command specifiers (bits 7–5), as the log names them: requests from the client, responses from the server
_SDO_COMMANDS = {0x20: "download", 0x40: "upload", 0x60: "download", 0x80: "abort"}
