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

Common keys: `role` (encoder, swing, status, drive_heartbeat, and the bridge_ twins of a two-axis crane;
none: every frame), `at` (node time at which the fault starts; none: at once). Counts default to 1, bits to 1.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Any, NamedTuple

from cranegw.protocol.dbc.codec import FrameCodec

KINDS = ("drop", "stop", "freeze", "delay", "flip", "repeat", "masquerade", "flood", "error_frame", "bus_off", "mute")
ROLES = ("encoder", "swing", "status", "drive_heartbeat", "bridge_encoder", "bridge_status", "bridge_drive_heartbeat")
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
    done: int = 0                    # frames affected so far
    started: bool = False
    ended: bool = False
    held: list[tuple[float, OutFrame]] = field(default_factory=list)   # delay: frames waiting
    last: OutFrame | None = None                                     # freeze: the stuck frame

    def active(self, t: float) -> bool:
        return self.at is not None and t >= self.at - 1e-9 and (
            self.duration is None or t < self.at + self.duration - 1e-9)

    def finished(self, t: float) -> bool:
        if self.kind in ("drop", "flip", "repeat", "masquerade", "error_frame"):
            return self.done >= self.count
        if self.kind == "delay" and self.held:
            return False
        if self.kind == "bus_off" and self.started:
            return self.ended
        return self.duration is not None and self.at is not None and t >= self.at + self.duration - 1e-9

    def as_dict(self) -> dict[str, Any]:
        return {"fault": self.kind, "role": self.role, "count": self.count, "bits": self.bits, "at": self.at,
                "duration": self.duration, "delay": self.delay, "done": self.done}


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
        else:
            raise ValueError(f"fault {kind}: unknown key {key!r} (role, count, bits, at, duration, delay)")
    if fault.kind == "flip" and not 1 <= fault.bits <= 64:
        raise ValueError(f"fault flip bits={fault.bits}: must be 1 … 64")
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


class FaultInjector:
    """The active faults of one drive and what they do to its frames."""

    def __init__(self, codec: FrameCodec, seed: int = 1):
        self.codec = codec
        self.rng = random.Random(seed)
        self.faults: list[Fault] = []
        self.injected: dict[str, int] = dict.fromkeys(KINDS, 0)
        self._roles = {codec.arbitration_id(role): role for role in ROLES if codec.has_role(role)}
        known = {codec.arbitration_id(role) for role in codec.roles}
        self._foreign_ids = [i for i in range(STANDARD_IDS) if i not in known]
        self._command_counter = 0

    def add(self, fault: Fault, t: float) -> Fault:
        if fault.at is None:
            fault.at = t
        self.faults.append(fault)
        return fault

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
            if fault.active(t) or (fault.kind == "delay" and fault.held) or (fault.kind == "bus_off" and fault.started):
                out = self._apply(fault, t, out)
        self.faults = [f for f in self.faults if not f.finished(t)]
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
            if fault.active(t):
                for frame in frames:
                    if self._matches(fault, frame):
                        fault.held.append((t + fault.delay, frame))
                        self._count(fault)
                    else:
                        out.append(frame)
            else:
                out = list(frames)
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
            frames.append(OutFrame(*self.codec.encode("command", {"force_n": 0.0, "enable": False, "quick_stop": False},
                                                      self._command_counter)))
            self._command_counter = (self._command_counter + 1) % 16
        return frames
