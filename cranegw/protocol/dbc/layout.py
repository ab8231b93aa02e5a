"""The DBC protocol's frame layouts: the DBC file and the role mapping, checked into per-role layouts.

Every problem of the DBC and the mapping is collected with the key, the value and what is wrong; the
codec (`cranegw.protocol.dbc.codec`) works on the layouts.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import cantools
from cantools.database.can import Message, Signal

from cranegw.config import FramesConfig
from cranegw.protocol.crc import crc8
from cranegw.protocol.dbc.roles import (
    BOOL,
    BRIDGE_ROLES,
    HOIST_ROLE_NAMES,
    PROTECTION,
    QUANTITY_KINDS,
    ROLES,
    STANDARD_ID_MASK,
    builtin_roles,
)


def format_number(value: float) -> str:
    return f"{value:.10g}"


def signal_range(signal: Signal) -> tuple[float, float]:
    """The physical values the signal can carry: the DBC range within what its raw bits represent."""
    raw_lo = -(1 << (signal.length - 1)) if signal.is_signed else 0
    raw_hi = (1 << (signal.length - 1)) - 1 if signal.is_signed else (1 << signal.length) - 1
    ends = sorted((raw_lo * signal.scale + signal.offset, raw_hi * signal.scale + signal.offset))
    lo, hi = ends
    if signal.minimum is not None:
        lo = max(lo, signal.minimum)
    if signal.maximum is not None:
        hi = min(hi, signal.maximum)
    return lo, hi


@dataclass(frozen=True)
class Field:
    quantity: str
    signal: str
    kind: str
    lo: float
    hi: float
    unit: str
    scale: float


@dataclass(frozen=True)
class Slot:
    """Where one integer signal sits in the payload read as one unsigned integer: little-endian (Intel)
    signals in the payload read little-endian, big-endian (Motorola) ones in the payload read big-endian;
    both are one run of `length` bits starting `shift` bits above that integer's least significant bit."""

    signal: str
    big_endian: bool
    shift: int
    mask: int
    sign: int                                   # the sign bit's value; 0 for an unsigned signal
    to_raw: Callable[[float], int | float]      # the DBC's scaling, the same arithmetic cantools uses
    to_value: Callable[[int, bool], Any]


def _slot(signal: Signal, payload_bytes: int) -> Slot:
    if signal.byte_order == "little_endian":
        big_endian, shift = False, signal.start
    else:
        # the DBC gives a Motorola signal's most significant bit as byte start // 8, bit start % 8
        msb = (payload_bytes - 1 - signal.start // 8) * 8 + signal.start % 8
        big_endian, shift = True, msb - signal.length + 1
    conversion = signal.conversion
    return Slot(signal.name, big_endian, shift, (1 << signal.length) - 1,
                1 << (signal.length - 1) if signal.is_signed else 0, conversion.numeric_scaled_to_raw,
                conversion.raw_to_scaled)


def pack(p: Packing, signals: Mapping[str, float]) -> bytes:
    """The payload of physical signal values (every signal of the message, each within its range)."""
    little = big = 0
    for slot in p.slots:
        raw = slot.to_raw(signals[slot.signal]) & slot.mask
        if slot.big_endian:
            big |= raw << slot.shift
        else:
            little |= raw << slot.shift
    if big:
        little |= int.from_bytes(big.to_bytes(p.length, "big"), "little")
    return little.to_bytes(p.length, "little")


def read(slots: tuple[Slot, ...], data: bytes | bytearray) -> list[Any]:
    """The physical values of these slots (some of a message's signals, in any order) in a payload of the
    message's length."""
    little = int.from_bytes(data, "little")
    big = None              # read as big-endian only for a Motorola signal
    values = []
    for slot in slots:
        if slot.big_endian:
            if big is None:
                big = int.from_bytes(data, "big")
            raw = (big >> slot.shift) & slot.mask
        else:
            raw = (little >> slot.shift) & slot.mask
        if raw & slot.sign:
            raw -= slot.sign << 1
        values.append(slot.to_value(raw, False))
    return values


@dataclass(frozen=True)
class Packing:
    """A message's signals as `Slot`s, derived once from the DBC, so that a frame is packed and unpacked
    with integer shifts instead of cantools' general codec (bit for bit the same; tests/test_frame_packing.py
    checks it against cantools). None for a message with a float signal (then cantools does the work)."""

    length: int
    slots: tuple[Slot, ...]


def packing(message: Message) -> Packing | None:
    if any(s.is_float for s in message.signals):
        return None
    return Packing(message.length, tuple(_slot(s, message.length) for s in message.signals))


@dataclass(frozen=True)
class Layout:
    role: str
    message: Message
    fields: tuple[Field, ...]
    counter_signal: str | None
    crc_signal: str | None
    crc_index: int
    crc_seed: int                   # running CRC after the data ID bytes
    data_id: int | None
    constants: dict[str, float]     # unmapped signals, sent at their initial value
    packing: Packing | None

    @property
    def protected(self) -> bool:
        return self.crc_signal is not None


def _initial(signal: Signal) -> float:
    if signal.initial is not None and not isinstance(signal.initial, str):
        return float(signal.initial)
    lo, hi = signal_range(signal)
    return min(max(0.0, lo), hi)


def _check_protection_signal(where: str, signal: Signal, bits: int, problems: list[str]) -> None:
    shape_ok = (signal.length == bits and not signal.is_signed and not signal.is_float
                and signal.scale == 1 and signal.offset == 0)
    if not shape_ok:
        problems.append(f"{where} = {signal.name!r}: must be an unsigned {bits}-bit integer signal with "
                        f"scale 1 and offset 0 (is {signal.length} bits, scale {signal.scale:g}, "
                        f"offset {signal.offset:g})")
    first_bit = 0 if signal.byte_order == "little_endian" else 7
    if bits == 8 and signal.start % 8 != first_bit:
        problems.append(f"{where} = {signal.name!r}: the CRC must fill one whole byte (starts at bit "
                        f"{signal.start})")


def _build_layout(role: str, entry: Any, db: cantools.database.Database,
                  problems: list[str]) -> Layout | None:
    where = f"frames.roles.{role}"
    spec = ROLES[role]
    if not isinstance(entry, Mapping):
        problems.append(f"{where}: must be a mapping with message, signals and optionally data_id")
        return None
    for key in sorted(set(entry) - {"message", "signals", "data_id"}, key=str):
        problems.append(f"{where}.{key}: unknown key (known: message, signals, data_id)")
    name = entry.get("message")
    try:
        message = db.get_message_by_name(name)
    except (KeyError, TypeError):
        known = ", ".join(m.name for m in db.messages)
        problems.append(f"{where}.message = {name!r}: no such message in the DBC (messages: {known})")
        return None
    before = len(problems)
    if message.is_extended_frame or message.frame_id > STANDARD_ID_MASK:
        problems.append(f"{where}.message = {name!r}: identifier 0x{message.frame_id:X} is not an 11-bit one")
    if message.length > 8 or message.is_fd:
        problems.append(f"{where}.message = {name!r}: {message.length} bytes; classical CAN carries ≤ 8")
    if message.is_multiplexed() or message.is_container:
        problems.append(f"{where}.message = {name!r}: multiplexed and container messages are not supported")
    signals = entry.get("signals")
    if not isinstance(signals, Mapping):
        problems.append(f"{where}.signals: must be a mapping of quantity → DBC signal name")
        return None
    allowed = set(spec.quantities) | set(spec.optional) | set(PROTECTION)
    for quantity in sorted(set(signals) - allowed, key=str):
        problems.append(f"{where}.signals.{quantity}: unknown quantity (known: {', '.join(sorted(allowed))})")
    for quantity in spec.quantities:
        if quantity not in signals:
            problems.append(f"{where}.signals: quantity {quantity} is missing")
    if spec.protected:
        problems.extend(f"{where}.signals: {q} is missing (a protected frame needs counter and crc)"
                        for q in PROTECTION if q not in signals)
    elif "crc" in signals and "counter" not in signals:
        problems.append(f"{where}.signals: a crc needs a counter")
    by_quantity: dict[str, Signal] = {}
    for quantity, signal_name in signals.items():
        if quantity not in allowed:
            continue
        try:
            signal = message.get_signal_by_name(signal_name)
        except (KeyError, TypeError):
            known = ", ".join(s.name for s in message.signals)
            problems.append(f"{where}.signals.{quantity} = {signal_name!r}: no such signal in {message.name} "
                            f"(signals: {known})")
            continue
        if signal.is_float:
            problems.append(f"{where}.signals.{quantity} = {signal_name!r}: float signals are not supported")
        by_quantity[quantity] = signal
    if len({s.name for s in by_quantity.values()}) != len(by_quantity):
        problems.append(f"{where}.signals: one DBC signal is mapped to two quantities")
    if "counter" in by_quantity:
        _check_protection_signal(f"{where}.signals.counter", by_quantity["counter"], 4, problems)
    if "crc" in by_quantity:
        _check_protection_signal(f"{where}.signals.crc", by_quantity["crc"], 8, problems)
    for quantity, signal in by_quantity.items():
        if QUANTITY_KINDS.get(quantity) == BOOL:
            lo, hi = signal_range(signal)
            if not (lo <= 0 and hi >= 1):
                problems.append(f"{where}.signals.{quantity} = {signal.name!r}: must carry 0 and 1 "
                                f"(range {lo:g} … {hi:g})")
    for quantity, names in spec.choices:
        signal = by_quantity.get(quantity)
        if signal is None:
            continue
        have = {str(v) for v in (signal.choices or {}).values()}
        missing = [n for n in names if n not in have]
        if missing:
            problems.append(f"{where}.signals.{quantity} = {signal.name!r}: its DBC value table (VAL_) must "
                            f"name {', '.join(missing)}")
    data_id = entry.get("data_id", spec.default_data_id if "crc" in signals else None)
    if "data_id" in entry and "crc" not in signals:
        problems.append(f"{where}.data_id: only meaningful with a crc signal")
    if data_id is not None and (isinstance(data_id, bool) or not isinstance(data_id, int)
                                or not 0 <= data_id <= 0xFFFF):
        problems.append(f"{where}.data_id = {data_id!r}: must be an integer 0 … 0xFFFF")
    elif data_id is None and "crc" in signals:
        problems.append(f"{where}.data_id: a frame with a crc needs a data ID (0 … 0xFFFF)")
    if len(problems) > before:
        return None
    crc_signal = by_quantity.get("crc")
    crc_index = 0
    if crc_signal is not None:
        crc_index = crc_signal.start // 8
    fields = tuple(Field(q, s.name, QUANTITY_KINDS[q], *signal_range(s), s.unit or "", abs(s.scale))
                   for q, s in by_quantity.items() if q not in PROTECTION)
    mapped = {s.name for s in by_quantity.values()}
    constants = {s.name: _initial(s) for s in message.signals if s.name not in mapped}
    seed = crc8((data_id & 0xFF, data_id >> 8)) if crc_signal is not None and data_id is not None else 0
    return Layout(role, message, fields, by_quantity["counter"].name if "counter" in by_quantity else None,
                   crc_signal.name if crc_signal is not None else None, crc_index, seed, data_id, constants,
                  packing(message))


def _load_dbc(path: str, problems: list[str]) -> cantools.database.Database | None:
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except OSError as exc:
        problems.append(f"frames.dbc = {path!r}: cannot read: {exc.strerror or exc}")
        return None
    except Exception as exc:  # cantools raises parser, value and its own errors for a broken file
        first_line = str(exc).splitlines()[0] if str(exc) else repr(exc)
        problems.append(f"frames.dbc = {path!r}: not a valid DBC: {first_line}")
        return None
    return db


def build_layouts(frames: FramesConfig, problems: list[str], two_axes: bool = False, hoist: bool = False
                  ) -> dict[str, Layout]:
    """The layout of every mapped role (`frames.roles`, or the built-in mapping of a one- or two-axis crane,
    with or without a hoist)."""
    db = _load_dbc(frames.dbc, problems)
    roles = frames.roles or builtin_roles(two_axes, hoist)
    if db is None:
        return {}
    if not isinstance(roles, Mapping):
        problems.append("frames.roles: must be a mapping of role → {message, signals, data_id}")
        return {}
    for role in sorted(set(roles) - set(ROLES), key=str):
        problems.append(f"frames.roles.{role}: unknown role (known: {', '.join(ROLES)})")
    for role, spec in ROLES.items():
        required = spec.needed or (two_axes and role in BRIDGE_ROLES) or (hoist and role in HOIST_ROLE_NAMES)
        if required and role not in roles:
            why = ("" if spec.needed else " (a crane with a hoist)" if role in HOIST_ROLE_NAMES
                   else " (a two-axis crane)")
            problems.append(f"frames.roles: role {role} is missing{why}")
    layouts: dict[str, Layout] = {}
    for role, entry in roles.items():
        if role in ROLES:
            layout = _build_layout(role, entry, db, problems)
            if layout is not None:
                layouts[role] = layout
    seen_ids: dict[int, str] = {}
    seen_data_ids: dict[int, str] = {}
    for role, layout in layouts.items():
        other = seen_ids.setdefault(layout.message.frame_id, role)
        if other != role:
            problems.append(f"frames.roles.{role}: identifier 0x{layout.message.frame_id:X} is {other}'s too")
        if layout.data_id is not None:
            other = seen_data_ids.setdefault(layout.data_id, role)
            if other != role:
                problems.append(f"frames.roles.{role}.data_id = 0x{layout.data_id:04X}: the same as "
                                f"{other}'s; data IDs must differ so that a misrouted frame fails its CRC")
    return layouts
