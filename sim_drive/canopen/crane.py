"""The simulated CANopen crane: per axis a CiA 402 drive and a CiA 406 encoder, and a CiA 410 swing sensor, on
canopen's `LocalNode`, around one crane model (`sim_drive.plant`: the 3-D crane on two axes, whose y the
bridge drive moves and whose θy the swing sensor reports as its lateral slope 0x6020). A crane with a hoist
has a CiA 402 hoist drive too (`SimHoist402`): in cyclic synchronous velocity or position it drives the
model's `HoistDrive` while Operation enabled and holds the rope otherwise (its brake); its position actual
0x6064 is the rope length, its torque actual 0x6077 the rope tension.

Each node has its EDS as object dictionary, canopen's SDO server and NMT slave (boot-up, heartbeat from
0x1017, NMT commands), canopen's EMCY producer and PDO maps (read from its own object dictionary at NMT
start). What LocalNode leaves out is done here: TPDOs go out on SYNC (transmission type 1–240), a
synchronous RPDO takes effect at the next SYNC, process values (statusword, positions, slope) are read
through callbacks from the one store that holds them, and NMT reset communication restores the
communication objects. The drive runs the CiA 402 state machine (`sim_drive.canopen.cia402`); in cyclic
synchronous torque its target torque (‰ of 0x6076, clamped at 0x6072) is the force on the trolley.

Its watchdogs, as a real drive is configured: no RPDO for `sim.watchdog_periods` periods while operation
is enabled → FAULT with EMCY 0x8250 (RPDO timeout); the gateway's heartbeat (consumer 0x1016) lost → EMCY
0x8130, and the abort connection option 0x6007 (1 fault, 2 disable voltage, 3 quick stop).

A crane with `manual.master_switch` has the operator's master switch as a CiA 401 generic I/O node
(`SimMasterSwitch401`): at each SYNC it samples a `MasterSwitchProfile` (`sim-drive --master-switch`) on the
crane's clock, each lever's deflection as its analog input 0x6401 (counts of full scale) and the enable bit in
its digital inputs 0x6000, where `canopen.master_switch` puts them; without a profile it rests (no enable).

The simulated 410 node stands for a rope-angle sensor at the trolley: an accelerometer-only inclinometer
on the hook would read about zero swing (the specific force on a pendulum lies along the rope).

The crane answers frames as `DriveNode` does (`on_frame`, `watchdog`, `advance`, `output_frames`), so that
`sim_drive.shell.DriveShell` and the test rigs run either; here SYNC, not the command, is what steps a
lockstep period.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from typing import Any

from canopen import LocalNode, import_od
from canopen.objectdictionary import ODVariable
from canopen.pdo.base import PdoMap
from canopen.sdo.exceptions import SdoAbortedError

from cranegw.config import Config, axis_names
from cranegw.config.profile import MasterSwitchProfile
from cranegw.core.sensors import Measurement
from cranegw.protocol.base import HOIST
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.nodes import DriveScaling, NodeSpec, crane_nodes, input_name, master_switch_levers
from sim_drive.canopen.cia402 import FAULT, Cia402
from sim_drive.canopen.network import FrameNetwork
from sim_drive.faults import NODE_KINDS, Fault, FrameTargets
from sim_drive.node import check_profile_levers
from sim_drive.plant import Plant

COMMUNICATION_OBJECTS = range(0x1000, 0x2000)
_UNSIGNED = {8: "B", 16: "H", 32: "L", 64: "Q"}
VALUE_RANGE_EXCEEDED = 0x06090030
TORQUE_OFFSET = 0x60B2
RPDO_TIMEOUT, HEARTBEAT_ERROR = 0x8250, 0x8130


class _Local(LocalNode):
    """LocalNode whose SDO server refuses the objects a fault names (internal reads are not refused)."""

    def __init__(self, node_id: int, od: Any):
        super().__init__(node_id, od)
        self.aborts: dict[tuple[int, int], int] = {}

    def get_data(self, index: int, subindex: int, check_readable: bool = False) -> bytes:
        if check_readable and (index, subindex) in self.aborts:
            raise SdoAbortedError(self.aborts[(index, subindex)])
        return super().get_data(index, subindex, check_readable)

    def set_data(self, index: int, subindex: int, data: bytes, check_writable: bool = False) -> None:
        if check_writable and (index, subindex) in self.aborts:
            raise SdoAbortedError(self.aborts[(index, subindex)])
        super().set_data(index, subindex, data, check_writable)


class SimNode:
    """One simulated node: EDS, SDO server, NMT slave with heartbeat, EMCY, TPDOs on SYNC."""

    def __init__(self, network: FrameNetwork, spec: NodeSpec):
        self.spec = spec
        self.local = _Local(spec.node_id, import_od(spec.eds, spec.node_id))
        network.add_node(self.local)
        network.unsubscribe(co.NMT_ID, self.local.nmt.on_command)    # LocalNode's NMT sends no boot-up
        network.subscribe(co.NMT_ID, self._on_nmt)
        self.local.add_read_callback(self._read)
        self.local.add_write_callback(self._write)
        self.live: dict[tuple[int, int], Callable[[], int]] = {(co.ERROR_REGISTER, 0): lambda: self.error_register}
        self.fixed: dict[tuple[int, int], int] = {}     # what a fault makes an object read
        self.error_register = 0
        self._tpdo_layouts: list[tuple[int, struct.Struct, list[Callable[[], int]], list[int]]] = []
        self.latched: list[tuple[int, int, bytes]] = []  # the last synchronous RPDO, applied at the next SYNC
        for pdo in self.local.rpdo.map.values():
            pdo.add_callback(self._on_rpdo)

    @property
    def operational(self) -> bool:
        return self.local.nmt.state == "OPERATIONAL"

    # ---- NMT ----------------------------------------------------------------------------------------

    def power_on(self) -> None:
        self._reset(communication_only=False)

    def _reset(self, communication_only: bool) -> None:
        """Reset node or communication: the objects back to their EDS values, boot-up, pre-operational."""
        store = self.local.data_store
        for index in list(store):
            if not communication_only or index in COMMUNICATION_OBJECTS:
                del store[index]
        self._tpdo_layouts = []
        self.latched = []
        self.left_operational()
        self.parameters()
        self.local.nmt.send_command(co.NMT_RESET_COMMUNICATION)          # → INITIALISING: the boot-up message
        self.local.nmt.send_command(co.NMT_COMMANDS["PRE-OPERATIONAL"])  # → heartbeat per 0x1017

    def _on_nmt(self, can_id: int, data: bytes, timestamp: float) -> None:
        if len(data) < 2 or data[1] not in (0, self.spec.node_id):
            return
        command = data[0]
        if command in (co.NMT_COMMANDS["RESET"], co.NMT_RESET_COMMUNICATION):
            self._reset(communication_only=command == co.NMT_RESET_COMMUNICATION)
        elif command == co.NMT_START:
            self.local.nmt.send_command(command)
            self.local.tpdo.read()
            self.local.rpdo.read()
            self._tpdo_layouts = [self._compile(p) for p in self.local.tpdo.map.values()
                                  if p.enabled and 1 <= (p.trans_type or 0) <= 240]
        elif command in (co.NMT_COMMANDS["STOPPED"], co.NMT_COMMANDS["PRE-OPERATIONAL"]):
            if self.operational:
                self.left_operational()
            self.local.nmt.send_command(command)

    def left_operational(self) -> None:
        """What a node does when it stops being operational (a drive: its abort connection option)."""

    def parameters(self) -> None:
        """After a reset: the parameters the node works with, from its (restored) object dictionary."""

    # ---- objects ------------------------------------------------------------------------------------

    def _read(self, index: int, subindex: int, od: Any) -> int | None:
        key = (index, subindex)
        if key in self.fixed:
            return self.fixed[key]
        getter = self.live.get(key)
        return None if getter is None else getter()

    def _write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        """Writes the node acts on (a drive's controlword, its mode); raises SdoAbortedError to refuse."""

    def value(self, index: int, subindex: int = 0) -> int:
        """An object's value from the one store (a live value, else what was written, else the EDS default)."""
        obj = self.local.object_dictionary[index]
        if not isinstance(obj, ODVariable):
            obj = obj[subindex]
        return obj.decode_raw(self.local.get_data(index, subindex))

    # ---- PDOs ---------------------------------------------------------------------------------------

    def _on_rpdo(self, pdo: PdoMap) -> None:
        if self.operational:
            self.latched = [(var.index, var.subindex, bytes(var.get_data())) for var in pdo]

    def apply_rpdo(self, now: float) -> bool:
        """SYNC: the synchronous RPDO received since the last one takes effect; True when there was one."""
        latched, self.latched = self.latched, []
        for index, subindex, data in latched:
            self.local.set_data(index, subindex, data)
        return bool(latched)

    def _compile(self, pdo: PdoMap) -> tuple[int, struct.Struct, list[Callable[[], int]], list[int]]:
        """A TPDO as canopen's map says (objects, bit lengths), packed in one go: each object's live value or
        its stored one, cut to its mapped length."""
        getters, masks = [], []
        for var in pdo:
            key = (var.index, var.subindex)
            getter = self.live.get(key) if key not in self.fixed else None
            getters.append(getter or (lambda var=var, key=key: int(var.od.decode_raw(self.local.get_data(*key)))))
            masks.append((1 << var.length) - 1)
        layout = struct.Struct("<" + "".join(_UNSIGNED[var.length] for var in pdo))
        return pdo.cob_id, layout, getters, masks

    def transmit_tpdos(self) -> None:
        if not self.operational:
            return
        send = self.local.network.send_message
        for cob_id, layout, getters, masks in self._tpdo_layouts:
            send(cob_id, layout.pack(*[get() & mask for get, mask in zip(getters, masks, strict=True)]))

    def sample(self, readings: list[Measurement | None]) -> None:
        """The sensor values at this SYNC: one reading per axis of the crane."""

    # ---- faults -------------------------------------------------------------------------------------

    def emcy(self, code: int) -> None:
        self.error_register |= 0x01 | (0x10 if code & 0xFF00 == 0x8100 else 0)
        self.local.emcy.send(code, self.error_register)

    def inject(self, fault: Fault) -> None:
        kind = fault.kind
        if kind == "emcy":
            self.emcy(fault.code)
        elif kind == "reboot":
            self._reset(communication_only=False)
        elif kind == "preop":
            if self.operational:
                self.left_operational()
            self.local.nmt.send_command(co.NMT_COMMANDS["PRE-OPERATIONAL"])
        elif kind == "sdo_abort":
            self.local.aborts[(fault.index, fault.subindex)] = fault.code or VALUE_RANGE_EXCEEDED
        elif kind == "device_type":
            self.fixed[(co.DEVICE_TYPE, 0)] = fault.value
        elif kind == "pdo_map":
            # a fixed TPDO1 map that ignores writes: its first object mapped with half its length
            first = self.local.object_dictionary[co.TPDO_MAP][1].default
            self.fixed[(co.TPDO_MAP, 0)] = 1
            self.fixed[(co.TPDO_MAP, 1)] = first & ~0xFF | max(8, (first & 0xFF) // 2)


class SimDrive402(SimNode):
    """The CiA 402 drive in cyclic synchronous torque, moving the crane model."""

    modes: tuple[int, ...] = (co.CST,)       # the modes of operation 0x6060 it takes

    def __init__(self, network: FrameNetwork, spec: NodeSpec, cfg: Config, master_node_id: int):
        super().__init__(network, spec)
        self.cfg = cfg
        self.drive_cfg = getattr(cfg.canopen, spec.section)
        self.period = cfg.daemon.period_s
        self.device = Cia402()
        self.mode = 0
        self.error_code = 0
        self.last_rpdo_at: float | None = None
        self.consumer: tuple[int, float] | None = None   # (node watched, timeout s) from 0x1016:01
        self.master_heartbeat_at: float | None = None
        self.heartbeat_lost = False
        self.position_m = 0.0
        self.velocity_m_s = 0.0
        self.master_node_id = master_node_id
        self.max_torque = self.target_torque = self.torque_offset = 0
        self.scaling: DriveScaling | None = None
        per_m = self.drive_cfg.increments_per_m
        self.live.update({
            (co.STATUSWORD, 0): lambda: self.device.statusword,
            (co.MODES_OF_OPERATION_DISPLAY, 0): lambda: self.mode,
            (co.POSITION_ACTUAL, 0): lambda: round(self.position_m * per_m),
            (co.VELOCITY_ACTUAL, 0): lambda: round(self.velocity_m_s * per_m),
            (co.TORQUE_ACTUAL, 0): lambda: round(self.torque_permille()),
            (co.ERROR_CODE, 0): lambda: self.error_code,
        })

    def _write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        value = od.decode_raw(data)
        if index == co.CONTROLWORD:
            was = self.device.state
            self.device.evaluate(value)
            if was == FAULT and self.device.state != FAULT:
                self.error_code = 0
                self.error_register = 0
                self.local.emcy.reset()
        elif index == co.MODES_OF_OPERATION:
            if value not in (0, *self.modes):
                raise SdoAbortedError(VALUE_RANGE_EXCEEDED)     # a mode the simulated drive does not run
            self.mode = value
        elif index == co.QUICK_STOP_OPTION:
            self.device.quick_stop_option = value
        elif index == co.TARGET_TORQUE:
            self.target_torque = value
        elif index == co.MAX_TORQUE:
            self.max_torque = value
        elif index == TORQUE_OFFSET:
            self.torque_offset = value
        elif index == co.RATED_TORQUE:
            self.scaling = DriveScaling.of(self.drive_cfg, value) if value > 0 else None
        elif index == co.CONSUMER_HEARTBEAT and subindex == 1:
            node, ms = value >> 16 & 0x7F, value & 0xFFFF
            self.consumer = (node, ms / 1000.0) if node and ms else None
            self.master_heartbeat_at = None

    def parameters(self) -> None:
        self.max_torque = self.value(co.MAX_TORQUE)
        rated = self.value(co.RATED_TORQUE)
        self.scaling = DriveScaling.of(self.drive_cfg, rated) if rated > 0 else None
        self.mode = self.value(co.MODES_OF_OPERATION)
        self.device.quick_stop_option = self.value(co.QUICK_STOP_OPTION)
        self.setpoints()

    def setpoints(self) -> None:
        """The cyclic setpoints of its modes, from the (restored) object dictionary: target torque and offset."""
        self.target_torque = self.value(co.TARGET_TORQUE)
        self.torque_offset = self.value(TORQUE_OFFSET)

    def torque_permille(self) -> float:
        if not self.device.torque_on or self.mode != co.CST:
            return 0.0
        limit = self.max_torque
        return float(max(-limit, min(limit, self.target_torque + self.torque_offset)))

    @property
    def force(self) -> float:
        permille = self.torque_permille()
        if permille == 0.0 or self.scaling is None:
            return 0.0
        return self.scaling.force_n(permille)

    def apply_rpdo(self, now: float) -> bool:
        if super().apply_rpdo(now):
            self.last_rpdo_at = now
            return True
        return False

    def on_heartbeat(self, now: float, node_id: int) -> None:
        if self.consumer is not None and node_id == self.consumer[0]:
            self.master_heartbeat_at = now
            self.heartbeat_lost = False

    def watchdog(self, now: float) -> None:
        if self.device.torque_on:
            limit = self.cfg.sim.watchdog_periods * self.period
            if self.last_rpdo_at is None or now - self.last_rpdo_at > limit + 1e-9:
                self.trip(RPDO_TIMEOUT)
        if self.consumer is not None and self.master_heartbeat_at is not None and not self.heartbeat_lost \
                and now - self.master_heartbeat_at > self.consumer[1] + 1e-9:
            self.heartbeat_lost = True
            self.emcy(HEARTBEAT_ERROR)
            self.abort_connection(HEARTBEAT_ERROR)

    def abort_connection(self, code: int) -> None:
        option = self.value(co.ABORT_CONNECTION_OPTION)
        if option == 1:
            self.trip(code, emcy=False)
        elif option == 2:
            self.device.disable_voltage()
        elif option == 3:
            self.device.quick_stop()

    def left_operational(self) -> None:
        if self.device.torque_on:
            self.abort_connection(HEARTBEAT_ERROR)
        self.device.disable_voltage()

    def trip(self, code: int, emcy: bool = True) -> None:
        if self.device.state != FAULT:
            self.device.trip()
            self.error_code = code
            if emcy:
                self.emcy(code)

    def inject(self, fault: Fault) -> None:
        if fault.kind == "emcy":
            self.trip(fault.code)
        else:
            super().inject(fault)


class SimHoist402(SimDrive402):
    """The hoist's CiA 402 drive on the rope drum: in cyclic synchronous velocity (target velocity 0x60FF,
    increments/s) or position (target position 0x607A, increments) it drives the model's `HoistDrive` from each
    SYNC while Operation enabled, and holds the rope (its brake) otherwise. It takes the mode of `hoist.drive`
    only (the model's). Its position actual 0x6064 is the rope length, its velocity actual 0x606C the rope
    speed, its torque actual 0x6077 the rope tension in ‰ of the rated force 0x6076 (held by the brake when
    disabled, so reported then too)."""

    def __init__(self, network: FrameNetwork, spec: NodeSpec, cfg: Config, master_node_id: int, plant: Plant):
        super().__init__(network, spec, cfg, master_node_id)
        self.plant = plant
        self.modes = (co.CSV,) if cfg.hoist.drive == "velocity" else (co.CSP,)
        self.per_m = self.drive_cfg.increments_per_m
        self.target_velocity = self.target_position = 0
        self.driving = False         # the model has the drive's target (else the brake holds)
        model = plant.model
        self.live.update({
            (co.POSITION_ACTUAL, 0): lambda: round(model.rope_length * self.per_m),
            (co.VELOCITY_ACTUAL, 0): lambda: round(model.rope_rate * self.per_m),
        })

    def _write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        super()._write(index, subindex, od, data)
        if index == co.TARGET_VELOCITY:
            self.target_velocity = od.decode_raw(data)
        elif index == co.TARGET_POSITION:
            self.target_position = od.decode_raw(data)

    def setpoints(self) -> None:
        """Target velocity and target position."""
        self.target_velocity = self.value(co.TARGET_VELOCITY)
        self.target_position = self.value(co.TARGET_POSITION)

    def torque_permille(self) -> float:
        if self.scaling is None:
            return 0.0
        return max(-32768.0, min(32767.0, self.scaling.permille(self.plant.model.rope_tension())))

    def apply_rpdo(self, now: float) -> bool:
        """SYNC: the RPDO's controlword and target take effect, and the model gets the target (or holds)."""
        applied = super().apply_rpdo(now)
        model = self.plant.model
        if self.device.torque_on and self.mode in self.modes:
            target = self.target_velocity if self.mode == co.CSV else self.target_position
            model.hoist.command(model.t, target / self.per_m)
            self.driving = True
        else:
            self.hold()
        return applied

    def hold(self) -> None:
        model = self.plant.model
        model.hoist.hold(model.rope_length)
        self.driving = False

    def watchdog(self, now: float) -> None:
        """The drive's watchdogs, and the brake at once when it left Operation enabled between SYNCs (a trip,
        its own quick stop on the gateway's heartbeat lost)."""
        super().watchdog(now)
        if self.driving and not self.device.torque_on:
            self.hold()


class SimEncoder406(SimNode):
    """The CiA 406 encoder of the axis `axis_index` (the crane's order of axes)."""

    def __init__(self, network: FrameNetwork, spec: NodeSpec, cfg: Config, axis_index: int):
        super().__init__(network, spec)
        per_m = getattr(cfg.canopen, spec.section).increments_per_m
        self.axis_index = axis_index
        self.position_m = 0.0
        self.live[(co.ENCODER_POSITION, 0)] = lambda: round(self.position_m * per_m)

    def sample(self, readings: list[Measurement | None]) -> None:
        reading = readings[self.axis_index]
        if reading is not None:
            self.position_m = reading.position_m


class SimInclinometer410(SimNode):
    """The swing sensor: θ (along x) as its slope long16 0x6010, θy (along y) as its slope lateral16 0x6020."""

    def __init__(self, network: FrameNetwork, spec: NodeSpec):
        super().__init__(network, spec)
        self.angles_rad = [0.0, 0.0]
        self.step_deg = 0.01
        self.live[(co.INCLINOMETER_SLOPE, 0)] = lambda: self._slope(0)
        self.live[(co.INCLINOMETER_SLOPE_LATERAL, 0)] = lambda: self._slope(1)

    def parameters(self) -> None:
        self.step_deg = self.value(co.INCLINOMETER_RESOLUTION) / 1000.0

    def _write(self, index: int, subindex: int, od: Any, data: bytes) -> None:
        if index == co.INCLINOMETER_RESOLUTION:
            value = od.decode_raw(data)
            if value <= 0:
                raise SdoAbortedError(VALUE_RANGE_EXCEEDED)
            self.step_deg = value / 1000.0

    def _slope(self, axis_index: int) -> int:
        return max(-32768, min(32767, round(math.degrees(self.angles_rad[axis_index]) / self.step_deg)))

    def sample(self, readings: list[Measurement | None]) -> None:
        for i, reading in enumerate(readings):
            if reading is not None:
                self.angles_rad[i] = reading.swing_angle_rad


class SimMasterSwitch401(SimNode):
    """The master switch, a CiA 401 node: its levers' analog inputs 0x6401 and enable bit in 0x6000 play the
    profile at the crane's time of each SYNC."""

    def __init__(self, network: FrameNetwork, spec: NodeSpec, cfg: Config, plant: Plant,
                 profile: MasterSwitchProfile | None):
        super().__init__(network, spec)
        ms = cfg.canopen.master_switch
        self.levers = master_switch_levers(cfg)
        if profile is not None:
            check_profile_levers(profile, set(self.levers), axis_names(cfg))
        self.plant = plant
        self.profile = profile
        self.counts = dict.fromkeys(self.levers, 0)
        self.enable = False
        for lever in self.levers:
            self.live[(co.ANALOG_INPUT_16, getattr(ms, lever).subindex)] = \
                lambda lever=lever: self.counts[lever]
        self.live[(co.DIGITAL_INPUT_8, ms.enable_subindex)] = lambda: int(self.enable) << ms.enable_bit
        self.full_scale = {lever: getattr(ms, lever).full_scale_counts for lever in self.levers}

    def sample(self, readings: list[Measurement | None]) -> None:
        if self.profile is None:
            return
        deflections, self.enable = self.profile.at(self.plant.t, self.levers)
        for lever, deflection in zip(self.levers, deflections, strict=True):
            self.counts[lever] = round(deflection * self.full_scale[lever])


class CanopenCrane:
    """The crane's CANopen nodes on one `FrameNetwork`, stepped by SYNC in lockstep. The trolley drive's state
    is also the crane's (`drive`, `state`, `force`, … of one-axis code)."""

    answers_at_once = True        # in real time, SYNC and SDO requests are answered when they arrive

    def __init__(self, cfg: Config, master_switch: MasterSwitchProfile | None = None):
        self.cfg = cfg
        self.period = cfg.daemon.period_s
        self.axes = axis_names(cfg)
        self.plant = Plant(cfg, with_rate=False)
        self.network = FrameNetwork()
        self.nodes: dict[int, SimNode] = {}
        self.drives: dict[str, SimDrive402] = {}      # axis → its drive
        self.hoist: SimHoist402 | None = None
        for spec in crane_nodes(cfg):
            if spec.role == "drive" and spec.axis == HOIST:
                node: SimNode = SimHoist402(self.network, spec, cfg, cfg.canopen.master_node_id, self.plant)
                self.hoist = node
            elif spec.role == "drive":
                node = SimDrive402(self.network, spec, cfg, cfg.canopen.master_node_id)
                self.drives[spec.axis] = node
            elif spec.role == "encoder":
                node = SimEncoder406(self.network, spec, cfg, self.axes.index(spec.axis))
            elif spec.role == "master_switch":
                node = SimMasterSwitch401(self.network, spec, cfg, self.plant, master_switch)
            else:
                node = SimInclinometer410(self.network, spec)
            self.nodes[spec.node_id] = node
        self.drive: SimDrive402 | None = self.drives.get(self.axes[0])
        self.command_ids = frozenset(pdo.cob_id for n in self.nodes.values() for pdo in n.spec.rpdos)
        self.step_ids = frozenset((co.SYNC_ID,))
        self.gateway_heartbeat_id = co.HEARTBEAT_BASE + cfg.canopen.master_node_id
        self._sync_pending = False
        for node in self.nodes.values():
            node.power_on()

    @property
    def t(self) -> float:
        return self.plant.t

    @property
    def model(self) -> Any:
        return self.plant.model

    @property
    def forces(self) -> tuple[float, ...]:
        """The force each axis's drive applies, N."""
        return tuple(self.drives[axis].force if axis in self.drives else 0.0 for axis in self.axes)

    @property
    def force(self) -> float:
        return self.drive.force if self.drive is not None else 0.0

    @property
    def state(self) -> str:
        return self.drive.device.state if self.drive is not None else "NONE"

    @property
    def fault_code(self) -> str:
        code = self.drive.error_code if self.drive is not None else 0
        return f"0x{code:04X} {co.error_text(code)}" if code else "NONE"

    def on_frame(self, now: float, arbitration_id: int, data: bytes, is_extended_id: bool = False) -> bool:
        """Take a received frame; True for SYNC (a lockstep period steps on it)."""
        if is_extended_id:
            return False
        if arbitration_id == co.SYNC_ID:
            for node in self.nodes.values():
                node.apply_rpdo(now)
            self._sync_pending = True
            return True
        if arbitration_id & 0x780 == co.HEARTBEAT_BASE:
            for node in self.nodes.values():
                if isinstance(node, SimDrive402):
                    node.on_heartbeat(now, arbitration_id & 0x7F)
        self.network.notify(arbitration_id, bytearray(data), now)
        return False

    def watchdog(self, now: float) -> None:
        for node in self.nodes.values():
            if isinstance(node, SimDrive402):
                node.watchdog(now)

    @property
    def watching(self) -> bool:
        """A drive's RPDO watchdog is armed: its power stage is on."""
        return any(isinstance(node, SimDrive402) and node.device.torque_on for node in self.nodes.values())

    def commands_lost(self) -> None:
        """The shell judged the RPDOs lost on a clock of its own (lockstep: wall time, since the node's clock
        stands still without SYNC): the drives' RPDO watchdogs trip as they do in real time."""
        for node in self.nodes.values():
            if isinstance(node, SimDrive402) and node.device.torque_on:
                node.trip(RPDO_TIMEOUT)

    def advance(self, duration: float) -> None:
        self.plant.advance(self.forces, duration)
        for axis, (position, velocity, _, _) in zip(self.axes, self.plant.model.axis_states(), strict=True):
            drive = self.drives.get(axis)
            if drive is not None:
                drive.position_m, drive.velocity_m_s = position, velocity

    def output_frames(self, now: float) -> list[tuple[int, bytes]]:
        """What the nodes send now: SDO answers, boot-ups, EMCYs, heartbeats due, and after a SYNC the TPDOs."""
        self.network.tick(now)
        if self._sync_pending:
            self._sync_pending = False
            readings = self.plant.readings()
            for node in self.nodes.values():
                node.sample(readings)
                node.transmit_tpdos()
        return self.network.take()

    def repeat_frames(self, t: float) -> list[tuple[int, bytes]]:
        """Lockstep without SYNC for long: nothing to repeat (the gateway's SYNC paces every node)."""
        return []

    def apply(self, fault: Fault) -> None:
        node = self.nodes.get(fault.node)
        if node is None:
            raise ValueError(f"fault {fault.kind}: no simulated node {fault.node} (nodes: "
                             f"{', '.join(map(str, self.nodes))})")
        node.inject(fault)

    def fault_targets(self) -> FrameTargets:
        """The roles a fault can aim at: the trolley's by the gateway's input names (`status`, `encoder`, …),
        the bridge's prefixed (`bridge_status`, `bridge_drive_position`, …), the drive's TPDO2 as
        `drive_position`; the hoist drive's as `hoist_status`, `hoist_encoder` (its TPDO2, the rope length),
        `hoist_drive_heartbeat`."""
        roles: dict[str, int] = {}
        for node in self.nodes.values():
            spec = node.spec
            heartbeat = co.HEARTBEAT_BASE + spec.node_id
            if spec.role == "drive":     # the hoist's TPDO2 is its rope length: hoist_encoder
                position = "encoder" if spec.axis == HOIST else "drive_position"
                pairs = (("status", spec.tpdos[0].cob_id), (position, spec.tpdos[1].cob_id),
                         ("drive_heartbeat", heartbeat))
            elif spec.role == "encoder":
                pairs = (("encoder", spec.tpdos[0].cob_id), ("encoder_heartbeat", heartbeat))
            elif spec.role == "master_switch":
                pairs = (("master_switch", spec.tpdos[0].cob_id), ("master_switch_heartbeat", heartbeat))
            else:
                pairs = (("swing", spec.tpdos[0].cob_id), ("swing_heartbeat", heartbeat))
            roles.update((input_name(spec.axis, role), cob_id) for role, cob_id in pairs)
        known = {co.NMT_ID, co.SYNC_ID, co.HEARTBEAT_BASE + self.cfg.canopen.master_node_id}
        for node_id, node in self.nodes.items():
            known |= {co.EMCY_BASE + node_id, co.SDO_TX_BASE + node_id, co.SDO_RX_BASE + node_id,
                      co.HEARTBEAT_BASE + node_id, *(p.cob_id for p in (*node.spec.tpdos, *node.spec.rpdos))}
        rpdo = self.drive.spec.rpdos[0] if self.drive is not None else None

        def command(counter: int) -> tuple[int, bytes]:
            return rpdo.cob_id, rpdo.layout.pack(0, 0)

        return FrameTargets(roles, frozenset(known), command, NODE_KINDS)
