"""The frame packing derived from the DBC (`layout.Packing`) is bit for bit cantools' general codec."""

from __future__ import annotations

import dataclasses
import random
from pathlib import Path

import cantools
import pytest

import cranegw.protocol.dbc.codec as codec_module
from cranegw.config import DEFAULT_DBC, load_config
from cranegw.protocol.dbc.codec import FrameCodec
from cranegw.protocol.dbc.layout import pack, packing, read, signal_range

DATA = Path(__file__).resolve().parent / "data"

# Motorola and Intel, signed and unsigned, odd lengths and offsets, a signal across every byte boundary
MIXED_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 300 Mixed: 8 A
 SG_ IntelSigned : 3|13@1- (0.25,-3) [-1027|1020] "" B
 SG_ MotorolaSigned : 23|11@0- (0.5,1) [-511|513] "" B
 SG_ MotorolaWide : 39|24@0+ (1e-05,-20) [-20|147.77215] "" B
 SG_ Flag : 63|1@0+ (1,0) [0|1] "" B
BO_ 301 Motorola64: 8 A
 SG_ All : 7|64@0+ (1,0) [0|18446744073709551615] "" B
BO_ 302 WithFloat: 8 A
 SG_ F : 0|32@1- (1,0) [0|0] "" B
 SG_ I : 32|16@1+ (1,0) [0|65535] "" B
SIG_VALTYPE_ 302 F : 1;
"""


def _databases(tmp_path: Path) -> list[cantools.database.Database]:
    mixed = tmp_path / "mixed.dbc"
    mixed.write_text(MIXED_DBC)
    return [cantools.database.load_file(str(p), database_format="dbc", strict=True)
            for p in (DEFAULT_DBC, DATA / "alt_crane.dbc", mixed)]


def test_every_message_packs_and_unpacks_as_cantools_does(tmp_path):
    rng = random.Random(25)
    checked = 0
    for db in _databases(tmp_path):
        for message in db.messages:
            p = packing(message)
            if p is None:
                assert any(s.is_float for s in message.signals)
                continue
            for _ in range(400):
                data = rng.randbytes(message.length)
                reference = message.decode(data, decode_choices=False, scaling=True)
                got = dict(zip((slot.signal for slot in p.slots), read(p.slots, data), strict=True))
                assert got == reference
                assert [type(v) for v in got.values()] == [type(reference[k]) for k in got]
                assert pack(p, got) == message.encode(reference, scaling=True, padding=False, strict=False)
                physical = {s.name: rng.uniform(*signal_range(s)) for s in message.signals}
                assert pack(p, physical) == message.encode(physical, scaling=True, padding=False, strict=False)
                checked += 1
    assert checked >= 400 * 15


def test_a_message_with_a_float_signal_is_left_to_cantools(tmp_path):
    db = _databases(tmp_path)[2]
    assert packing(db.get_message_by_name("WithFloat")) is None
    assert packing(db.get_message_by_name("Mixed")) is not None


@pytest.mark.parametrize("codec", [FrameCodec(), FrameCodec(two_axes=True, hoist=True),
                                   FrameCodec(load_config(DATA / "alt_crane.yaml").frames)],
                         ids=["one-axis", "two-axes-hoist", "alt-dbc"])
def test_every_role_encodes_and_decodes_as_through_cantools_with_counter_and_crc(codec):
    """Whole frames (values, E2E counter and CRC) against the same codec with cantools doing the bits."""
    slow = FrameCodec.__new__(FrameCodec)
    slow.__dict__.update(codec.__dict__)
    slow._layouts = {role: dataclasses.replace(lay, packing=None) for role, lay in codec._layouts.items()}
    slow._by_id = {lay.message.frame_id: codec_module._reader(lay) for lay in slow._layouts.values()}
    rng = random.Random(str(codec.roles))
    for role in codec.roles:
        for _ in range(300):
            values = {}
            for quantity in codec.quantities(role):
                lo, hi = codec.value_range(role, quantity)
                whole = codec.resolution(role, quantity) == 1 and lo == int(lo)
                values[quantity] = rng.randint(int(lo), int(hi)) if whole else rng.uniform(lo, hi)
            counter = rng.randrange(16) if codec.has_counter(role) else 0
            frame = codec.encode(role, values, counter)
            assert frame == slow.encode(role, values, counter)
            assert codec.decode(*frame) == slow.decode(*frame)
            data = rng.randbytes(len(frame[1]))
            assert codec.decode(frame[0], data) == slow.decode(frame[0], data)
