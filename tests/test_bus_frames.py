"""Frames this process sends on a `virtual` bus reach every receiver as their own plain can.Message."""

from __future__ import annotations

import copy
import time

import can

from cranegw.io.bus import BusPort, LocalBus, OwnFrame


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


def test_a_local_bus_talks_to_virtual_buses_on_its_channel_both_ways():
    with LocalBus("local-bus") as local, can.Bus(interface="virtual", channel="local-bus") as plain:
        local.send(OwnFrame(arbitration_id=0x20, data=b"\x05", is_extended_id=False))
        plain.send(can.Message(arbitration_id=0x21, data=b"\x06\x07", is_extended_id=False))
        got_plain, got_local = plain.recv(1.0), local.recv(1.0)
        assert local.recv(0.0) is None and plain.recv(0.0) is None     # nothing twice, nothing of its own
    assert (got_plain.arbitration_id, bytes(got_plain.data), got_plain.is_rx) == (0x20, b"\x05", True)
    assert (got_local.arbitration_id, bytes(got_local.data), got_local.is_rx) == (0x21, b"\x06\x07", True)


def test_a_local_bus_keeps_the_order_and_a_blocking_receive_waits_for_its_timeout():
    with LocalBus("local-order") as rx, LocalBus("local-order") as tx:
        for i in range(5):
            tx.send(OwnFrame(arbitration_id=0x30 + i, data=bytes([i]), is_extended_id=False))
        assert rx.queue.qsize() == 5
        assert [rx.recv(0.0).arbitration_id for _ in range(5)] == [0x30 + i for i in range(5)]
        started = time.monotonic()
        assert rx.recv(0.05) is None
        assert time.monotonic() - started >= 0.05


def test_a_polled_local_bus_fills_the_port_and_a_shut_down_one_leaves_its_channel():
    with LocalBus("local-port") as rx, LocalBus("local-port") as tx:
        port = BusPort(rx, None)
        tx.send(OwnFrame(arbitration_id=0x40, data=b"", is_extended_id=False))
        port.poll()
        assert [msg.arbitration_id for _, msg in port.rx] == [0x40] and port.error is None
    assert "local-port" not in can.interfaces.virtual.channels
