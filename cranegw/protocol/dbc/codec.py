"""The DBC protocol's codec: crane quantities (SI units) to frames and back, driven by the DBC.

Every frame is defined in one DBC file (default `cranegw/data/cranegw.dbc`, also `config/cranegw.dbc`).
`frames.roles` in the config maps each *role* (what the frame is for) to a DBC message and each
*quantity* (what the gateway and the drive compute with) to a signal of that message, so a user whose
encoder or drive uses other identifiers, scalings or layouts swaps the DBC and the mapping, never the code::

    frames:
      dbc: my-crane.dbc
      roles:
        encoder:
          message: EncoderPosition
          data_id: 0x2100                  # optional, 0..0xFFFF; default per role below
          signals: {trolley_position_m: Position, counter: Alive, crc: Checksum}
        ...

`roles` empty means the built-in `DEFAULT_ROLES`; a non-empty `roles` is the complete mapping.

End-to-end protection (`cranegw.protocol.crc`, `cranegw.protocol.e2e`) after AUTOSAR E2E profile 11:
the DBC puts the CRC in byte 0 and the counter in bits 8..11, profile 11's default offsets. Where we
differ: the counter runs 0..15 and wraps at 16 (profile 11: 0..14, 15 reserved), and the CRC and
counter positions are wherever the DBC puts them (the CRC must be one whole byte).

Speed: the range checks are done here (clearer messages than cantools'); the bits are packed and unpacked
by integer shifts derived once from the DBC at start (`layout.Packing`), bit for bit what cantools'
general codec gives (tests/test_frame_packing.py) at a fraction of its cost; a message with a float signal
is left to cantools. Nothing is written by hand per frame: the DBC stays the one source of the layout.
`bench/codec.py` measures it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any, NamedTuple

from cranegw.config import Config, ConfigError, FramesConfig, axis_names
from cranegw.protocol.base import CommandError
from cranegw.protocol.crc import crc8
from cranegw.protocol.dbc.layout import Field, Layout, Slot, build_layouts, format_number, pack, read
from cranegw.protocol.dbc.roles import BOOL, FLOAT
from cranegw.protocol.e2e import COUNTER_MODULUS


class FrameError(CommandError):
    """A value cannot be put into (or a role is unknown to) the frame layer."""


Value = float | int | bool


class DecodedFrame(NamedTuple):
    """One received frame in crane quantities. `crc_ok` is False for a CRC mismatch or a wrong length
    (then `values` is empty and `counter` None); unprotected frames always have `crc_ok` True."""

    role: str
    values: dict[str, Value]
    counter: int | None
    crc_ok: bool


class _Reader(NamedTuple):
    """What the decode of one identifier's frames needs, resolved once from its layout."""

    layout: Layout
    length: int                     # bytes
    crc_index: int | None           # None: unprotected
    signals: tuple[str, ...]        # the quantities' signals, then the counter's
    slots: tuple[Slot, ...]         # theirs, when the message is packed by shifts (else cantools decodes)
    quantities: tuple[tuple[str, type], ...]    # (quantity, its type) of each field
    counted: bool                   # the last signal is the counter


class FrameCodec:
    """Encodes crane quantities into frames and decodes received frames, per `FramesConfig`; `two_axes`:
    the built-in mapping is the two-axis one, and the bridge's roles must be mapped; `hoist`: the hoist's
    roles are built in and must be mapped.

    Raises `ConfigError` listing every problem of the DBC and the mapping.
    """

    def __init__(self, frames: FramesConfig | None = None, two_axes: bool = False, hoist: bool = False):
        frames = frames if frames is not None else FramesConfig()
        problems: list[str] = []
        self._layouts = build_layouts(frames, problems, two_axes, hoist)
        if problems:
            raise ConfigError(problems)
        self.dbc_path = frames.dbc
        self._by_id = {lay.message.frame_id: _reader(lay) for lay in self._layouts.values()}

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(self._layouts)

    def _layout(self, role: str) -> Layout:
        try:
            return self._layouts[role]
        except KeyError:
            raise FrameError(f"role {role!r} is not mapped (mapped: {', '.join(self._layouts)})") from None

    def layouts(self) -> tuple[Layout, ...]:
        """Every mapped role's layout, by identifier."""
        return tuple(sorted(self._layouts.values(), key=lambda lay: lay.message.frame_id))

    def has_role(self, role: str) -> bool:
        return role in self._layouts

    def arbitration_id(self, role: str) -> int:
        return self._layout(role).message.frame_id

    def message_name(self, role: str) -> str:
        return self._layout(role).message.name

    def is_protected(self, role: str) -> bool:
        """True when the role's frames carry counter and CRC."""
        return self._layout(role).protected

    def has_counter(self, role: str) -> bool:
        return self._layout(role).counter_signal is not None

    def data_id(self, role: str) -> int | None:
        return self._layout(role).data_id

    def quantities(self, role: str) -> tuple[str, ...]:
        return tuple(f.quantity for f in self._layout(role).fields)

    def period_s(self, role: str) -> float | None:
        """The DBC's nominal cycle time (GenMsgCycleTime), s; None when the DBC gives none."""
        cycle_ms = self._layout(role).message.cycle_time
        return cycle_ms / 1000.0 if cycle_ms else None

    def value_range(self, role: str, quantity: str) -> tuple[float, float]:
        """The physical range the frame can carry for a quantity (DBC range within the raw bits)."""
        for f in self._layout(role).fields:
            if f.quantity == quantity:
                return f.lo, f.hi
        raise FrameError(f"{role}: quantity {quantity!r} is not mapped")

    def resolution(self, role: str, quantity: str) -> float:
        """One step of the quantity's signal (its DBC scale), in the quantity's unit."""
        for f in self._layout(role).fields:
            if f.quantity == quantity:
                return f.scale
        raise FrameError(f"{role}: quantity {quantity!r} is not mapped")

    def choices(self, role: str, quantity: str) -> dict[str, int]:
        """The DBC value table of a quantity's signal, name → value (e.g. status drive_state FAULT → 3)."""
        lay = self._layout(role)
        for f in lay.fields:
            if f.quantity == quantity:
                signal = lay.message.get_signal_by_name(f.signal)
                return {str(name): int(value) for value, name in (signal.choices or {}).items()}
        raise FrameError(f"{role}: quantity {quantity!r} is not mapped")

    def encode(self, role: str, values: Mapping[str, Value], counter: int = 0) -> tuple[int, bytes]:
        """(arbitration ID, payload) of a frame; raises `FrameError` for a value that does not fit
        (out of range, NaN, inf, wrong type), a missing or unknown quantity, or a bad counter."""
        lay = self._layout(role)
        signals = dict(lay.constants)
        for f in lay.fields:
            try:
                value = values[f.quantity]
            except KeyError:
                raise FrameError(f"{role}: quantity {f.quantity} is missing") from None
            try:
                in_range = f.lo <= value <= f.hi
            except TypeError:
                raise FrameError(f"{role}.{f.quantity} = {value!r}: must be a number") from None
            if not in_range or (value.__class__ is bool if f.kind == FLOAT else value != round(value)):
                self._raise_range(role, f, value)
            signals[f.signal] = value
        if len(values) != len(lay.fields):
            unknown = sorted(set(values) - {f.quantity for f in lay.fields})
            raise FrameError(f"{role}: unknown quantities {', '.join(unknown)} "
                             f"(known: {', '.join(f.quantity for f in lay.fields)})")
        if lay.counter_signal is not None:
            if counter.__class__ is not int or not 0 <= counter < COUNTER_MODULUS:
                raise FrameError(f"{role}: counter = {counter!r}: must be an integer 0 … "
                                 f"{COUNTER_MODULUS - 1}")
            signals[lay.counter_signal] = counter
        message = lay.message
        if lay.crc_signal is None:
            return message.frame_id, self._pack(lay, signals)
        signals[lay.crc_signal] = 0
        payload = bytearray(self._pack(lay, signals))
        i = lay.crc_index
        payload[i] = crc8(payload[i + 1:], crc8(payload[:i], lay.crc_seed))
        return message.frame_id, bytes(payload)

    @staticmethod
    def _pack(lay: Layout, signals: dict[str, Value]) -> bytes:
        if lay.packing is not None:
            return pack(lay.packing, signals)
        return lay.message.encode(signals, scaling=True, padding=False, strict=False)

    @staticmethod
    def _raise_range(role: str, f: Field, value: Any) -> None:
        if f.kind == FLOAT and isinstance(value, bool):
            raise FrameError(f"{role}.{f.quantity} = {value!r}: must be a number, not a truth value")
        if not math.isfinite(value):
            raise FrameError(f"{role}.{f.quantity} = {value!r}: must be a finite number")
        if f.kind != FLOAT and value != round(value):
            raise FrameError(f"{role}.{f.quantity} = {value!r}: must be a whole number")
        unit = f" {f.unit}" if f.unit else ""
        raise FrameError(f"{role}.{f.quantity} = {value!r}{unit}: outside {f.signal}'s range "
                         f"{format_number(f.lo)} … {format_number(f.hi)}{unit}")

    def decode(self, arbitration_id: int, data: bytes | bytearray, is_extended_id: bool = False
               ) -> DecodedFrame | None:
        """The frame in quantities; None for an identifier no role uses (or an extended one)."""
        reader = self._by_id.get(arbitration_id)
        if reader is None or is_extended_id:
            return None
        lay = reader.layout
        if len(data) != reader.length:
            return DecodedFrame(lay.role, {}, None, False)
        crc_ok = True
        i = reader.crc_index
        if i is not None:
            crc_ok = crc8(data[i + 1:], crc8(data[:i], lay.crc_seed)) == data[i]
        if reader.slots:
            raw = read(reader.slots, data)
        else:
            decoded = lay.message.decode(data, decode_choices=False, scaling=True)
            raw = [decoded[name] for name in reader.signals]
        values: dict[str, Value] = {}
        for (quantity, cast), v in zip(reader.quantities, raw):  # noqa: B905 (raw ends with the counter's)
            values[quantity] = cast(v)
        return DecodedFrame(lay.role, values, int(raw[-1]) if reader.counted else None, crc_ok)


def _reader(lay: Layout) -> _Reader:
    signals = tuple(f.signal for f in lay.fields) + ((lay.counter_signal,) if lay.counter_signal is not None else ())
    slots = ()
    if lay.packing is not None:
        by_signal = {slot.signal: slot for slot in lay.packing.slots}
        slots = tuple(by_signal[name] for name in signals)
    casts = tuple((f.quantity, float if f.kind == FLOAT else bool if f.kind == BOOL else int) for f in lay.fields)
    return _Reader(lay, lay.message.length, lay.crc_index if lay.crc_signal is not None else None, signals, slots,
                   casts, lay.counter_signal is not None)


def codec_for(cfg: Config) -> FrameCodec:
    """The codec of the configured frames, axes and hoist."""
    return FrameCodec(cfg.frames, two_axes=len(axis_names(cfg)) == 2, hoist=cfg.hoist.drive != "none")
