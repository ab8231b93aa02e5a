"""The nodes of a CANopen crane, from the config and their EDS files: roles, labels, PDO maps, scaling.

The gateway needs, per axis of the crane (`axis_names`: the trolley, and the bridge of a two-axis crane),
a CiA 402 drive and (optionally) a CiA 406 encoder, and one CiA 410 swing sensor for the crane (optional;
on two axes it reports θy as its lateral slope 0x6020 beside θx, 0x6010). `AXES` names each axis's config
sections: an axis is a row here plus its `canopen.<axis>_drive` and `canopen.<axis>_encoder` sections
(the schema's dataclasses), not new code. A drive's mode of operation is a `DriveMode`: its 0x6060 value, its
bit in 0x6502 and its RPDO1 objects. The axes' drives run in cyclic synchronous torque (`CST_MODE`); a crane
with a hoist (`hoist.drive` velocity or position) has one more CiA 402 drive, `canopen.hoist_drive`, in
cyclic synchronous velocity or position (`HOIST_MODES`), whose position actual 0x6064 is the rope length
(the `hoist_encoder` input) and whose torque actual 0x6077 the rope tension. The inputs of the first axis
(the trolley) keep the DBC protocol's names (`encoder`, `status`, `swing`), so that tick records and tools
read the same keys on both protocols; another axis's carry its name as a prefix (`bridge_encoder`,
`bridge_status`, `bridge_drive_heartbeat`), and so do the hoist's (`hoist_encoder`, `hoist_status`,
`hoist_drive_heartbeat`, the DBC protocol's names of the hoist).
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

from canopen import import_od
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable

from cranegw.config import (
    CanopenConfig,
    CanopenDriveConfig,
    CanopenEncoderConfig,
    CanopenInclinometerConfig,
    CanopenLeverConfig,
    CanopenMasterSwitchConfig,
    Config,
    axis_names,
)
from cranegw.protocol.base import HOIST
from cranegw.protocol.canopen.objects import (
    ANALOG_INPUT_16,
    CONTROLWORD,
    CSP,
    CSP_SUPPORTED,
    CST,
    CST_SUPPORTED,
    CSV,
    CSV_SUPPORTED,
    DIGITAL_INPUT_8,
    ENCODER_POSITION,
    INCLINOMETER_SLOPE,
    INCLINOMETER_SLOPE_LATERAL,
    POSITION_ACTUAL,
    RPDO_BASES,
    RPDO_COMM,
    RPDO_MAP,
    STATUSWORD,
    TARGET_POSITION,
    TARGET_TORQUE,
    TARGET_VELOCITY,
    TORQUE_ACTUAL,
    TPDO_BASES,
    TPDO_COMM,
    TPDO_MAP,
    VELOCITY_ACTUAL,
    mapping_entry,
)

# axis name → (its drive's config section, its encoder's config section)
AXES = {"trolley": ("trolley_drive", "trolley_encoder"), "bridge": ("bridge_drive", "bridge_encoder")}
SWING_SECTION = "swing_sensor"
MASTER_SWITCH_SECTION = "master_switch"
HOIST_SECTION = "hoist_drive"
FIRST_AXIS = "trolley"


@dataclass(frozen=True)
class DriveMode:
    """A CiA 402 mode of operation as the gateway runs a drive in it."""

    name: str                      # as python canopen's OperationMode names it
    value: int                     # 0x6060 / 0x6061
    supported_bit: int             # its bit in the supported drive modes 0x6502
    rpdo: tuple[int, ...]          # RPDO1's objects: the controlword and the cyclic setpoint


CST_MODE = DriveMode("CYCLIC SYNCHRONOUS TORQUE", CST, CST_SUPPORTED, (CONTROLWORD, TARGET_TORQUE))
CSV_MODE = DriveMode("CYCLIC SYNCHRONOUS VELOCITY", CSV, CSV_SUPPORTED, (CONTROLWORD, TARGET_VELOCITY))
CSP_MODE = DriveMode("CYCLIC SYNCHRONOUS POSITION", CSP, CSP_SUPPORTED, (CONTROLWORD, TARGET_POSITION))
HOIST_MODES = {"velocity": CSV_MODE, "position": CSP_MODE}    # hoist.drive → the hoist drive's mode


class NodeError(ValueError):
    """The config or an EDS does not describe nodes the gateway can drive (the message says which)."""


@dataclass(frozen=True)
class PdoEntry:
    variable: ODVariable

    @property
    def mapping(self) -> int:
        return mapping_entry(self.variable.index, self.variable.subindex, len(self.variable))

    def describe(self) -> str:
        return f"0x{self.variable.index:04X}:{self.variable.subindex:02X} {self.variable.name}"


@dataclass(frozen=True)
class Pdo:
    """One PDO as the gateway sets it up: transmission type 1 (every SYNC). `entries` is its whole map; on a
    map the EDS declares read-only (`fixed`) the device's own, which may carry more objects than the gateway
    reads (`position` finds those it does)."""

    transmit: bool                 # a TPDO (the node sends it), else an RPDO
    number: int                    # 1 … 4
    cob_id: int
    entries: tuple[PdoEntry, ...]
    layout: struct.Struct          # the entries, little-endian, one after the other
    fixed: bool = False            # the device's map, read-only: read and compared, never written

    def position(self, index: int, subindex: int | None = None) -> int:
        """Where the object `index` (its `subindex`, when given) is among the PDO's values."""
        try:
            return self._positions[index, subindex]
        except KeyError:
            raise KeyError(f"{self.name} maps no object 0x{index:04X}"
                           + ("" if subindex is None else f":{subindex:02X}")) from None

    @functools.cached_property
    def _positions(self) -> dict[tuple[int, int | None], int]:
        """(index, subindex) and (index, None) → the first of the PDO's values that is that object: every
        received PDO is read by it."""
        where: dict[tuple[int, int | None], int] = {}
        for k, entry in enumerate(self.entries):
            where.setdefault((entry.variable.index, entry.variable.subindex), k)
            where.setdefault((entry.variable.index, None), k)
        return where

    @property
    def comm_index(self) -> int:
        return (TPDO_COMM if self.transmit else RPDO_COMM) + self.number - 1

    @property
    def map_index(self) -> int:
        return (TPDO_MAP if self.transmit else RPDO_MAP) + self.number - 1

    @property
    def name(self) -> str:
        return f"{'T' if self.transmit else 'R'}PDO{self.number} (0x{self.cob_id:03X})"


@dataclass
class NodeSpec:
    """One node: its ID, role (drive, encoder, inclinometer), axis, EDS and PDOs."""

    node_id: int
    role: str
    axis: str | None
    name: str                      # "trolley drive"
    section: str                   # its config section: canopen.<section>
    od: ObjectDictionary
    eds: str
    mode: DriveMode | None = None  # a drive's mode of operation
    tpdos: tuple[Pdo, ...] = ()
    rpdos: tuple[Pdo, ...] = ()
    inputs: dict[str, str] = field(default_factory=dict)   # what its frames feed: "status" → input name, …
    pdo_setup: str = "configure"   # configure or check (canopen.<section>.pdo_setup, else canopen.pdo_setup)

    def unused_pdos(self) -> tuple[int, ...]:
        """The communication indices (0x1400…, 0x1800…) of the PDOs its EDS has and the gateway does not use:
        disabled at boot (bit 31 of their COB-ID)."""
        used = {pdo.comm_index for pdo in (*self.tpdos, *self.rpdos)}
        out = []
        for base in (RPDO_COMM, TPDO_COMM):
            for index in range(base, base + 4):
                if index in used or index not in self.od:
                    continue
                obj = self.od[index]
                if isinstance(obj, (ODRecord, ODArray)) and 1 in obj and "w" in obj[1].access_type:
                    out.append(index)
        return tuple(out)

    @property
    def label(self) -> str:
        return f"node {self.node_id} ({self.name})"

    def variable(self, index: int, subindex: int = 0) -> ODVariable:
        """The object of the EDS; `NodeError` when the EDS lacks it."""
        try:
            obj = self.od[index]
            if isinstance(obj, (ODRecord, ODArray)):
                obj = obj[subindex]
        except KeyError:
            raise NodeError(f"{self.label}: {self.eds} has no object 0x{index:04X}:{subindex:02X}") from None
        return obj


def input_name(axis: str | None, what: str) -> str:
    """The gateway input of an axis's node: `encoder` on the first axis, `bridge_encoder` on another (and the
    hoist's: `hoist_status`)."""
    return what if axis in (None, FIRST_AXIS) else f"{axis}_{what}"


def _od(eds: str, node_id: int, label: str) -> ObjectDictionary:
    path = Path(eds)
    if not path.is_file():
        raise NodeError(f"{label}: EDS {eds}: no such file")
    try:
        return import_od(str(path), node_id)
    except Exception as exc:  # configparser, ValueError, KeyError: whatever a broken EDS raises
        raise NodeError(f"{label}: EDS {eds} cannot be read: {exc}") from None


def _fixed_map(node: NodeSpec, map_index: int) -> tuple[int, ...] | None:
    """The mapping entries of a map the EDS declares read-only (its sub-index 0 not writable), else None."""
    obj = node.od.get(map_index)
    if not isinstance(obj, (ODRecord, ODArray)) or 0 not in obj or obj[0].access_type not in ("ro", "const"):
        return None
    count = obj[0].default or 0
    entries = []
    for k in range(1, count + 1):
        if k not in obj or obj[k].default is None:
            raise NodeError(f"{node.label}: {node.eds}: read-only mapping 0x{map_index:04X} has {count} objects but "
                            f"no default value for 0x{map_index:04X}:{k:02X}")
        entries.append(obj[k].default)
    return tuple(entries)


def _object_name(key: tuple[int, int]) -> str:
    return f"0x{key[0]:04X}" + (f":{key[1]:02X}" if key[1] else "")


def _pdo(node: NodeSpec, transmit: bool, number: int, objects: tuple[int | tuple[int, int], ...]) -> Pdo:
    """`objects`: an index (its subindex 0) or (index, subindex) each, in the PDO's order."""
    map_index = (TPDO_MAP if transmit else RPDO_MAP) + number - 1
    fixed = _fixed_map(node, map_index)
    name = f"{'T' if transmit else 'R'}PDO{number}"
    keys = tuple((o, 0) if isinstance(o, int) else o for o in objects)
    if fixed is None:
        entries = tuple(PdoEntry(node.variable(*key)) for key in keys)
    else:
        entries = tuple(PdoEntry(node.variable(m >> 16, m >> 8 & 0xFF)) for m in fixed)
        for entry, mapping in zip(entries, fixed, strict=True):
            if entry.mapping != mapping:
                raise NodeError(f"{node.label}: {node.eds}: {name}'s read-only mapping entry 0x{mapping:08X} does not "
                                f"match {entry.describe()} of {len(entry.variable)} bits")
        have = [(entry.variable.index, entry.variable.subindex) for entry in entries]
        lacking = [key for key in keys if key not in have]
        if lacking or (not transmit and tuple(have) != keys):
            wanted = ", ".join(_object_name(key) for key in keys)
            raise NodeError(f"{node.label}: {node.eds}: {name}'s mapping is read-only (0x{map_index:04X}) and "
                            f"maps {', '.join(f'0x{m:08X}' for m in fixed) or 'nothing'}: the gateway needs {wanted}"
                            + (" there" if transmit else ", exactly, in this order"))
    formats = []
    for entry in entries:
        fmt = ODVariable.STRUCT_TYPES.get(entry.variable.data_type)
        if not isinstance(fmt, struct.Struct) or entry.variable.data_type in (0x08, 0x11):
            raise NodeError(f"{node.label}: {entry.describe()} has data type 0x{entry.variable.data_type or 0:04X}, "
                            "not an integer of 8, 16, 32 or 64 bits")
        formats.append(fmt.format.lstrip("<"))
    layout = struct.Struct("<" + "".join(formats))
    if layout.size > 8:
        raise NodeError(f"{node.label}: PDO {number} would hold {layout.size} bytes (8 at most)")
    base = (TPDO_BASES if transmit else RPDO_BASES)[number - 1]
    return Pdo(transmit, number, base + node.node_id, entries, layout, fixed is not None)


def _node(section: str, node_cfg: CanopenDriveConfig | CanopenEncoderConfig | CanopenInclinometerConfig
          | CanopenMasterSwitchConfig, role: str, axis: str | None, name: str, pdo_setup: str) -> NodeSpec:
    node_id = node_cfg.node_id
    label = f"node {node_id} ({name}, canopen.{section})"
    return NodeSpec(node_id, role, axis, name, section, _od(node_cfg.eds, node_id, label), node_cfg.eds,
                    pdo_setup=node_cfg.pdo_setup or pdo_setup)


def _drive(section: str, drive_cfg: CanopenDriveConfig, axis: str, mode: DriveMode, pdo_setup: str) -> NodeSpec:
    """A CiA 402 drive in `mode`: RPDO1 its mode's objects, TPDO1 statusword + torque actual, TPDO2 position
    actual + velocity actual."""
    drive = _node(section, drive_cfg, "drive", axis, f"{axis} drive", pdo_setup)
    drive.mode = mode
    drive.rpdos = (_pdo(drive, False, 1, mode.rpdo),)
    drive.tpdos = (_pdo(drive, True, 1, (STATUSWORD, TORQUE_ACTUAL)),
                   _pdo(drive, True, 2, (POSITION_ACTUAL, VELOCITY_ACTUAL)))
    drive.inputs = {"status": input_name(axis, "status"), "heartbeat": input_name(axis, "drive_heartbeat")}
    return drive


def crane_nodes(cfg: Config) -> list[NodeSpec]:
    """Every node of the configured crane, axis by axis (drive, then encoder), then the hoist drive of a crane
    with a hoist, the swing sensor last; `NodeError` names the first problem."""
    co: CanopenConfig = cfg.canopen
    nodes: list[NodeSpec] = []
    axes = axis_names(cfg)
    for axis in axes:
        drive_section, encoder_section = AXES[axis]
        drive_cfg = getattr(co, drive_section)
        encoder_cfg = getattr(co, encoder_section)
        drive = _drive(drive_section, drive_cfg, axis, CST_MODE, co.pdo_setup)
        nodes.append(drive)
        if encoder_cfg.node_id is None:
            drive.inputs["position"] = input_name(axis, "encoder")
        else:
            encoder = _node(encoder_section, encoder_cfg, "encoder", axis, f"{axis} encoder", co.pdo_setup)
            encoder.tpdos = (_pdo(encoder, True, 1, (ENCODER_POSITION,)),)
            encoder.inputs = {"position": input_name(axis, "encoder"),
                              "heartbeat": input_name(axis, "encoder_heartbeat")}
            nodes.append(encoder)
    if cfg.hoist.drive != "none":       # its position actual is the rope length: the hoist encoder
        hoist = _drive(HOIST_SECTION, co.hoist_drive, HOIST, HOIST_MODES[cfg.hoist.drive], co.pdo_setup)
        hoist.inputs["rope"] = input_name(HOIST, "encoder")
        nodes.append(hoist)
    swing = co.swing_sensor
    if swing.node_id is not None:
        sensor = _node(SWING_SECTION, swing, "inclinometer", None, "swing sensor", co.pdo_setup)
        slopes = (INCLINOMETER_SLOPE, INCLINOMETER_SLOPE_LATERAL) if len(axes) > 1 else (INCLINOMETER_SLOPE,)
        sensor.tpdos = (_pdo(sensor, True, 1, slopes),)
        sensor.inputs = {"swing": "swing", "heartbeat": "swing_heartbeat"}
        nodes.append(sensor)
    if cfg.manual.master_switch:
        nodes.append(master_switch_node(cfg))
    ids = [node.node_id for node in nodes] + [co.master_node_id]
    for node in nodes:
        if ids.count(node.node_id) > 1:
            raise NodeError(f"{node.label}: node ID {node.node_id} is used twice (canopen.master_node_id included)")
    return nodes


def master_switch_levers(cfg: Config) -> tuple[str, ...]:
    """The levers of the master switch: one per axis, and the hoist's on a crane with a hoist."""
    return axis_names(cfg) + ((HOIST,) if cfg.hoist.drive != "none" else ())


def master_switch_node(cfg: Config) -> NodeSpec:
    """The CiA 401 master switch: its TPDO maps each lever's analog input 0x6401:<subindex> and the digital
    inputs 0x6000:<enable_subindex> that carry the enable bit."""
    co: CanopenConfig = cfg.canopen
    ms = co.master_switch
    node = _node(MASTER_SWITCH_SECTION, ms, "master_switch", None, "master switch", co.pdo_setup)
    subindices: dict[str, int] = {}
    for lever in master_switch_levers(cfg):
        subindex = getattr(ms, lever).subindex
        twin = next((other for other, sub in subindices.items() if sub == subindex), None)
        if twin is not None:
            raise NodeError(f"{node.label}: canopen.master_switch.{lever}.subindex = {subindex} is also "
                            f"{twin}'s: each lever needs its own analog input")
        subindices[lever] = subindex
    objects = (*((ANALOG_INPUT_16, sub) for sub in subindices.values()), (DIGITAL_INPUT_8, ms.enable_subindex))
    node.tpdos = (_pdo(node, True, ms.tpdo, objects),)
    node.inputs = {"master_switch": "master_switch"}
    return node


def lever_deflection(counts: int, lever: CanopenLeverConfig) -> float:
    """A lever's analog input (counts) as its deflection −1 … 1: beyond full scale ±1, inside the deadband 0,
    in between rescaled so that the deadband's edge is 0 and full scale 1."""
    fraction = max(-1.0, min(1.0, counts / lever.full_scale_counts))
    size = abs(fraction) - lever.deadband
    if size <= 0.0:
        return 0.0
    return math.copysign(size / (1.0 - lever.deadband), fraction)


class PositionCounter:
    """A position object of its EDS width (0x6004 U32 or I32, 0x6064 I32) followed across its wrap: an unsigned
    value in the upper half of its range is below zero (an encoder a few counts short of its zero), and each
    change is taken the short way round, so that a trolley parked at the rail's end reads a few counts below
    zero, not 2³² counts away."""

    def __init__(self, bits: int, signed: bool):
        self.span = 1 << bits
        self.signed = signed
        self.last: int | None = None
        self.count = 0

    def reset(self) -> None:
        self.last = None

    def update(self, raw: int) -> int:
        if self.last is None:
            count = raw - self.span if not self.signed and raw >= self.span // 2 else raw
        else:
            delta = (raw - self.last) % self.span
            count = self.count + (delta - self.span if delta >= self.span // 2 else delta)
        self.last, self.count = raw, count
        return count


def interpolation_period(period_s: float) -> tuple[int, int]:
    """0x60C2:01 (value, U8) and :02 (index, I8) for the period: value × 10^index s, the coarsest exact one."""
    for index in range(-3, -7, -1):
        value = period_s / 10.0 ** index
        if abs(value - round(value)) < 1e-6 and 1 <= round(value) <= 255:
            return round(value), index
    raise NodeError(f"daemon.period_s = {period_s:g}: not a whole number of ms, 0.1 ms, 10 µs or µs below 256 "
                    "(the drive's interpolation period 0x60C2)")


@dataclass(frozen=True)
class DriveScaling:
    """Force in N ↔ torque in ‰ of the rated torque 0x6076; position and velocity increments ↔ m, m/s."""

    permille_per_n: float          # ‰ of the rated torque per N of force on the axis
    increments_per_m: float

    @classmethod
    def of(cls, drive: CanopenDriveConfig, rated: int) -> DriveScaling:
        """`rated`: 0x6076, mN (linear motor) or mNm (rotary: T = F·r / (i·η))."""
        metres = 1.0 if drive.motor == "linear" else drive.radius_m / (drive.gear_ratio * drive.efficiency)
        return cls(1e6 * metres / rated, drive.increments_per_m)

    def permille(self, force_n: float) -> float:
        return force_n * self.permille_per_n

    def force_n(self, permille: int) -> float:
        return permille / self.permille_per_n

    def max_torque_permille(self, drive: CanopenDriveConfig, force_limit_n: float) -> int:
        """0x6072 as written at boot: the configured value, else the force limit rounded up to a whole ‰."""
        if drive.max_torque_permille is not None:
            return drive.max_torque_permille
        return min(32767, math.ceil(self.permille(force_limit_n) - 1e-9))
