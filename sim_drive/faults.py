"""Fault injection for the simulated drive: a pure transform of the frames the drive node sends.

Each period the shell passes the node's frames through `FaultInjector.transform(t, frames)` and sends
what comes out; `accepts_commands(t)` tells it whether the drive answers commands at all. Times are the
node's clock in s (physics time: in lockstep one period per command, in real time the elapsed time).
No I/O, no clocks; the random generator is seeded, so a fault run is reproducible.

A fault is given as `KIND[:key=value,…]` on the command line (`--fault drop:role=encoder,count=3`) or
as a JSON object on the runtime control (`{"fault": "drop", "role": "encoder", "count": 3}`):

  drop        the next `count` frames of `role` are not sent
  stop        `role` sends nothing for `duration` s (no duration: until cleared)
  freeze      `role` re-sends its last frame verbatim (counter stuck) for `duration` s
  delay       `role`'s frames go out `delay` s late, for `duration` s
  flip        `bits` random payload bits flipped in each of the next `count` frames of `role`
  repeat      the next `count` frames of `role` are sent twice
  masquerade  `count` foreign frames with the gateway's command ID (a valid-looking zero-force command)
  flood       `count` frames with random IDs not in the DBC, every period, for `duration` s
  error_frame `count` CAN error frames (protocol violation, bus error)
  bus_off     an error frame with the bus-off class, then silence for `duration` s, then "restarted"
  mute        the drive ignores every command for `duration` s (its watchdog trips)

CANopen nodes only (`node` names the node ID; the simulated nodes act on them, see sim_drive/canopen):

  emcy         the node sends an EMCY with error `code` (a drive also goes to FAULT with it in 0x603F)
  reboot       the node restarts by itself: boot-up message, pre-operational, its PDO set-up gone
  preop        the node falls back to pre-operational by itself (its heartbeat says so, its PDOs stop)
  sdo_abort    the node refuses SDO access to `index`:`subindex` with abort `code` (0x06090030 by default)
  device_type  the node's device type 0x1000 reads `value`
  pdo_map      the node's TPDO1 mapping is fixed to another one and ignores writes to it

Common keys: `role` (DBC: encoder, swing, status, drive_heartbeat; CANopen: encoder, swing, status,
drive_position, drive_heartbeat, encoder_heartbeat, swing_heartbeat; on a two-axis crane the bridge_ twins
of the axis roles; with a hoist, DBC: hoist_encoder, hoist_status; CANopen: hoist_status = the hoist drive's
TPDO1, hoist_encoder = its TPDO2 (the rope length), hoist_drive_heartbeat; none: every frame), `at` (node
time at which the fault starts; none: at once). Counts default to 1, bits to 1. Numbers may be hexadecimal
(0x…) for `code`, `index`, `subindex` and `value`.
"""

from __future__ import annotations

import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from cranegw.protocol.dbc.codec import FrameCodec

FRAME_KINDS = ("drop", "stop", "freeze", "delay", "flip", "repeat", "masquerade", "flood", "error_frame", "bus_off",
               "mute")
NODE_KINDS = ("emcy", "reboot", "preop", "sdo_abort", "device_type", "pdo_map")
KINDS = FRAME_KINDS + NODE_KINDS
DBC_ROLES = ("encoder", "swing", "status", "drive_heartbeat", "bridge_encoder", "bridge_status",
             "bridge_drive_heartbeat", "hoist_encoder", "hoist_status", "master_switch")
CANOPEN_ROLES = ("encoder", "swing", "status", "drive_position", "drive_heartbeat", "encoder_heartbeat",
                 "swing_heartbeat", "bridge_encoder", "bridge_status", "bridge_drive_position",
                 "bridge_drive_heartbeat", "bridge_encoder_heartbeat", "hoist_status", "hoist_encoder",
                 "hoist_drive_heartbeat")
ROLES = tuple(dict.fromkeys(DBC_ROLES + CANOPEN_ROLES))
CAN_ERR_PROT, CAN_ERR_BUSERROR, CAN_ERR_BUSOFF, CAN_ERR_RESTARTED = 0x008, 0x080, 0x040, 0x100
STANDARD_IDS = 0x800


class OutFrame(NamedTuple):
    """A frame for the shell to send."""

    arbitration_id: int
    data: bytes
    is_error_frame: bool = False


@dataclass
class Fault:
    kind: str
    role: str | None = None
    count: int = 1
    bits: int = 1
    at: float | None = None          # node time s; None: when added
    duration: float | None = None    # s; None: until cleared (timed kinds)
    delay: float = 0.0               # s (delay)
    node: int | None = None          # CANopen node ID (node kinds)
    code: int | None = None          # EMCY error code, SDO abort code
    index: int | None = None         # object (sdo_abort)
    subindex: int = 0
    value: int | None = None         # device_type
    done: int = 0                    # frames affected so far
    started: bool = False
    ended: bool = False
    held: list[tuple[float, OutFrame]] = field(default_factory=list)   # delay: frames waiting
    last: OutFrame | None = None                                     # freeze: the stuck frame

    def active(self, t: float) -> bool:
        return self.at is not None and t >= self.at - 1e-9 and (
            self.duration is None or t < self.at + self.duration - 1e-9)

    def finished(self, t: float) -> bool:
        if self.kind in ("drop", "flip", "repeat", "masquerade", "error_frame", *NODE_KINDS):
            return self.done >= self.count
        if self.kind == "delay" and self.held:
            return False
        if self.kind == "bus_off" and self.started:
            return self.ended
        return self.duration is not None and self.at is not None and t >= self.at + self.duration - 1e-9

    def as_dict(self) -> dict[str, Any]:
        out = {"fault": self.kind, "role": self.role, "count": self.count, "bits": self.bits, "at": self.at,
               "duration": self.duration, "delay": self.delay, "done": self.done}
        if self.kind in NODE_KINDS:
            out.update(node=self.node, code=self.code, index=self.index, subindex=self.subindex, value=self.value)
        return out


def _number(key: str, value: Any, integer: bool = False) -> float | int:
    if isinstance(value, str):
        try:
            value = int(value) if integer else float(value)
        except ValueError:
            raise ValueError(f"fault {key}={value!r}: not a number") from None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
        raise ValueError(f"fault {key}={value!r}: must be {'an integer' if integer else 'a number'}")
    if not value >= 0 or value == float("inf"):
        raise ValueError(f"fault {key}={value!r}: must be finite and ≥ 0")
    return value


def _integer(key: str, value: Any) -> int:
    if isinstance(value, str):
        try:
            return int(value, 0)
        except ValueError:
            raise ValueError(f"fault {key}={value!r}: not an integer") from None
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"fault {key}={value!r}: must be an integer ≥ 0")
    return value


def fault_from_mapping(spec: dict[str, Any]) -> Fault:
    """A `Fault` from {"fault": KIND, key: value, …}; ValueError names what is wrong."""
    spec = dict(spec)
    kind = spec.pop("fault", None)
    if kind not in KINDS:
        raise ValueError(f"unknown fault {kind!r} (known: {', '.join(KINDS)})")
    fault = Fault(kind)
    for key, value in spec.items():
        if key == "role":
            if value not in ROLES:
                raise ValueError(f"fault role={value!r}: must be one of {', '.join(ROLES)}")
            fault.role = value
        elif key in ("count", "bits"):
            setattr(fault, key, _number(key, value, integer=True))
        elif key in ("at", "duration", "delay"):
            setattr(fault, key, float(_number(key, value)))
        elif key in ("node", "code", "index", "subindex", "value") and kind in NODE_KINDS:
            setattr(fault, key, _integer(key, value))
        else:
            keys = "node, code, index, subindex, value, at" if kind in NODE_KINDS else \
                "role, count, bits, at, duration, delay"
            raise ValueError(f"fault {kind}: unknown key {key!r} ({keys})")
    if fault.kind == "flip" and not 1 <= fault.bits <= 64:
        raise ValueError(f"fault flip bits={fault.bits}: must be 1 … 64")
    if fault.kind in NODE_KINDS:
        if fault.node is None or not 1 <= fault.node <= 127:
            raise ValueError(f"fault {kind}: needs node=1 … 127 (the CANopen node ID)")
        if kind == "emcy" and fault.code is None:
            raise ValueError("fault emcy: needs code= (the EMCY error code, e.g. 0x2310)")
        if kind == "sdo_abort" and fault.index is None:
            raise ValueError("fault sdo_abort: needs index= (the object refused, e.g. 0x6060)")
        if kind == "device_type" and fault.value is None:
            raise ValueError("fault device_type: needs value= (the device type read, e.g. 0x00010196)")
    return fault


def parse_fault(text: str) -> Fault:
    """`KIND[:key=value,…]` (the command-line form) → `Fault`."""
    kind, _, rest = text.partition(":")
    spec: dict[str, Any] = {"fault": kind.strip()}
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"fault {text!r}: {item!r} is not key=value")
        spec[key.strip()] = value.strip()
    return fault_from_mapping(spec)


@dataclass(frozen=True)
class FrameTargets:
    """What a fault can aim at on one protocol: the frames of each role, every identifier in use, a command
    frame that looks valid (the masquerade), and the node faults the protocol's nodes can act on."""

    roles: dict[str, int]                       # role → arbitration ID
    known_ids: frozenset[int]
    command: Callable[[int], tuple[int, bytes]]  # counter → a zero-force command frame
    node_kinds: tuple[str, ...] = ()

    @classmethod
    def of_codec(cls, codec: FrameCodec) -> FrameTargets:
        """The DBC protocol's frames."""

        def command(counter: int) -> tuple[int, bytes]:
            return codec.encode("command", {"force_n": 0.0, "enable": False, "quick_stop": False}, counter)

        return cls({role: codec.arbitration_id(role) for role in DBC_ROLES if codec.has_role(role)},
                   frozenset(codec.arbitration_id(role) for role in codec.roles), command)


class FaultInjector:
    """The active faults of one drive and what they do to its frames."""

    def __init__(self, targets: FrameCodec | FrameTargets, seed: int = 1):
        if isinstance(targets, FrameCodec):
            targets = FrameTargets.of_codec(targets)
        self.targets = targets
        self.rng = random.Random(seed)
        self.faults: list[Fault] = []
        self.injected: dict[str, int] = dict.fromkeys(KINDS, 0)
        self._roles = {arbitration_id: role for role, arbitration_id in targets.roles.items()}
        self._foreign_ids = [i for i in range(STANDARD_IDS) if i not in targets.known_ids]
        self._command_counter = 0

    def add(self, fault: Fault, t: float) -> Fault:
        """Start a fault (at `t`, node time, unless it says when); ValueError when this protocol has no such
        role or cannot act on the kind."""
        if fault.role is not None and fault.role not in self.targets.roles:
            raise ValueError(f"fault role={fault.role!r}: this drive's roles are {', '.join(self.targets.roles)}")
        if fault.kind in NODE_KINDS and fault.kind not in self.targets.node_kinds:
            raise ValueError(f"fault {fault.kind}: only CANopen nodes act on it (sim-drive --protocol canopen)")
        if fault.at is None:
            fault.at = t
        self.faults.append(fault)
        return fault

    def node_faults(self, t: float) -> list[Fault]:
        """The node faults whose time has come (each once): the nodes act on them."""
        due = [f for f in self.faults if f.kind in NODE_KINDS and f.active(t)]
        for fault in due:
            self._count(fault)
        self.faults = [f for f in self.faults if f not in due]
        return due

    def clear(self, kind: str | None = None) -> int:
        """Remove the faults of `kind` (None: all); frames held back by `delay` are dropped too."""
        before = len(self.faults)
        self.faults = [f for f in self.faults if kind is not None and f.kind != kind]
        return before - len(self.faults)

    def accepts_commands(self, t: float) -> bool:
        return not any(f.kind == "mute" and f.active(t) for f in self.faults)

    def transform(self, t: float, frames: list[tuple[int, bytes]]) -> list[OutFrame]:
        """The frames to send this period instead of `frames`."""
        out = [OutFrame(i, d) for i, d in frames]
        for fault in self.faults:
            if fault.kind in NODE_KINDS:
                continue
            if fault.active(t) or (fault.kind == "delay" and fault.held) or (fault.kind == "bus_off" and fault.started):
                out = self._apply(fault, t, out)
        self.faults = [f for f in self.faults if f.kind in NODE_KINDS or not f.finished(t)]
        return out

    def _matches(self, fault: Fault, frame: OutFrame) -> bool:
        return not frame.is_error_frame and (fault.role is None or self._roles.get(frame.arbitration_id) == fault.role)

    def _count(self, fault: Fault, n: int = 1) -> None:
        fault.done += n
        self.injected[fault.kind] += n

    def _apply(self, fault: Fault, t: float, frames: list[OutFrame]) -> list[OutFrame]:
        kind = fault.kind
        if kind == "bus_off":
            if not fault.started:
                fault.started = True
                self._count(fault)
                return [OutFrame(CAN_ERR_BUSOFF, bytes(8), True)]
            if not fault.active(t):
                fault.ended = True
                return [OutFrame(CAN_ERR_RESTARTED, bytes(8), True), *frames]
            return []
        if kind in ("masquerade", "error_frame", "flood"):
            return frames + self._foreign(fault)
        if kind == "mute":
            return frames
        out: list[OutFrame] = []
        if kind == "delay":
            for frame in frames:
                if not self._matches(fault, frame):
                    out.append(frame)
                elif fault.active(t):
                    fault.held.append((t + fault.delay, frame))
                    self._count(fault)
                elif fault.held:
                    fault.held.append((fault.held[-1][0], frame))   # a queue: nothing overtakes what it holds
                else:
                    out.append(frame)
            due = [frame for release, frame in fault.held if release <= t + 1e-9]
            fault.held = [(release, frame) for release, frame in fault.held if release > t + 1e-9]
            return out + due
        for frame in frames:
            if not self._matches(fault, frame) or (fault.finished(t) and kind != "freeze"):
                out.append(frame)
                continue
            if kind in ("drop", "stop"):
                self._count(fault)
            elif kind == "freeze":
                if fault.last is None:
                    fault.last = frame   # the first frame after the freeze began is the one that sticks
                self._count(fault)
                out.append(fault.last)
            elif kind == "flip":
                out.append(frame._replace(data=self._flip(frame.data, fault.bits)))
                self._count(fault)
            elif kind == "repeat":
                out += [frame, frame]
                self._count(fault)
        return out

    def _flip(self, data: bytes, bits: int) -> bytes:
        flipped = bytearray(data)
        for bit in self.rng.sample(range(8 * len(data)), min(bits, 8 * len(data))):
            flipped[bit // 8] ^= 1 << (bit % 8)
        return bytes(flipped)

    def _foreign(self, fault: Fault) -> list[OutFrame]:
        if fault.kind == "flood":
            frames = []
            for _ in range(fault.count):
                data = bytes(self.rng.randrange(256) for _ in range(self.rng.randrange(9)))
                frames.append(OutFrame(self.rng.choice(self._foreign_ids), data))
            self.injected["flood"] += fault.count
            return frames
        n = fault.count - fault.done
        self._count(fault, n)
        if fault.kind == "error_frame":
            return [OutFrame(CAN_ERR_PROT | CAN_ERR_BUSERROR, bytes(8), True) for _ in range(n)]
        frames = []
        for _ in range(n):
            frames.append(OutFrame(*self.targets.command(self._command_counter)))
            self._command_counter = (self._command_counter + 1) % 16
        return frames
