"""Frames this process sends on a `virtual` bus reach every receiver as their own plain can.Message."""

from __future__ import annotations

import copy

import can

from cranegw.io.bus import OwnFrame


def test_a_receiver_gets_a_plain_message_with_its_own_data():
    sent = OwnFrame(arbitration_id=0x10, data=b"\x01\x02\x03", is_extended_id=False, is_error_frame=False)
    with can.Bus(interface="virtual", channel="own-frame", receive_own_messages=False) as tx, \
            can.Bus(interface="virtual", channel="own-frame") as rx_a, \
            can.Bus(interface="virtual", channel="own-frame") as rx_b:
        tx.send(sent)
        a, b = rx_a.recv(1.0), rx_b.recv(1.0)
    assert type(a) is can.Message and type(b) is can.Message
    assert a.equals(b, timestamp_delta=None) and a.arbitration_id == 0x10 and bytes(a.data) == b"\x01\x02\x03"
    assert not a.is_extended_id and a.dlc == 3 and a.is_rx
    a.data[0] = 0xFF
    assert b.data[0] == 0x01 and sent.data[0] == 0x01


def test_its_copy_keeps_every_field():
    sent = OwnFrame(timestamp=1.5, arbitration_id=0x123, data=b"\xAA" * 8, is_extended_id=False, channel="x",
                    is_rx=False)
    plain = copy.deepcopy(can.Message(timestamp=1.5, arbitration_id=0x123, data=b"\xAA" * 8, is_extended_id=False,
                                      channel="x", is_rx=False))
    copied = copy.deepcopy(sent)
    assert type(copied) is can.Message
    assert all(getattr(copied, name) == getattr(plain, name) for name in can.Message.__slots__[1:])
