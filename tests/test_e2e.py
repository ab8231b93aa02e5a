"""End-to-end protection: the alive counter and the receiver's classification and fault latch."""

from __future__ import annotations

import pytest

from cranegw.protocol.dbc.codec import FrameCodec
from cranegw.protocol.e2e import COUNTER_MODULUS, AliveCounter, E2EReceiver, E2EStatus

S = E2EStatus


def _feed(rx: E2EReceiver, counters: list[int | None]) -> list[E2EStatus]:
    """None stands for a cycle without a frame."""
    return [rx.no_new_data() if c is None else rx.check(c, True) for c in counters]


def test_alive_counter_counts_0_to_15_and_wraps():
    counter = AliveCounter()
    assert [counter.next() for _ in range(18)] == [*range(16), 0, 1]
    assert AliveCounter(start=14).next() == 14
    with pytest.raises(ValueError, match="counter start"):
        AliveCounter(start=16)


def test_in_sequence_frames_are_ok_across_the_wrap():
    rx = E2EReceiver()
    statuses = _feed(rx, [13, 14, 15, 0, 1])
    assert statuses == [S.INITIAL, S.OK, S.OK, S.OK, S.OK]
    assert not rx.faulted and rx.bad_in_row == 0


@pytest.mark.parametrize(("last", "counter", "expected"), [
    (5, 5, S.REPEATED),
    (5, 6, S.OK),
    (5, 7, S.SOME_LOST),       # one frame lost: tolerated
    (5, 8, S.WRONG_SEQUENCE),  # two lost: more than max_lost = 1
    (5, 4, S.WRONG_SEQUENCE),  # an old frame (delta 15)
    (15, 0, S.OK),
    (15, 1, S.SOME_LOST),
    (14, 1, S.WRONG_SEQUENCE),
    (0, 15, S.WRONG_SEQUENCE),
])
def test_classification_of_one_frame(last, counter, expected):
    rx = E2EReceiver(max_lost=1)
    rx.check(last, True)
    assert rx.check(counter, True) is expected


def test_classification_matches_the_counter_delta_for_every_pair():
    for max_lost in (0, 1, 3):
        for last in range(COUNTER_MODULUS):
            for counter in range(COUNTER_MODULUS):
                rx = E2EReceiver(max_lost=max_lost)
                rx.check(last, True)
                delta = (counter - last) % 16
                expected = (S.REPEATED if delta == 0 else S.OK if delta == 1
                            else S.SOME_LOST if delta <= max_lost + 1 else S.WRONG_SEQUENCE)
                assert rx.check(counter, True) is expected, (max_lost, last, counter)


def test_wrong_sequence_resyncs_and_crc_errors_do_not():
    rx = E2EReceiver()
    assert _feed(rx, [3, 9, 10]) == [S.INITIAL, S.WRONG_SEQUENCE, S.OK]
    assert rx.check(11, False) is S.CRC_ERROR
    assert rx.check(11, True) is S.OK          # the corrupted frame did not move the counter
    assert rx.check(None, False) is S.CRC_ERROR
    assert rx.check(16, True) is S.WRONG_SEQUENCE  # a counter that cannot come from 4 bits


def test_accepted_statuses():
    assert {s for s in E2EStatus if s.accepted} == {S.INITIAL, S.OK, S.SOME_LOST}


def test_one_drop_is_tolerated_and_never_faults():
    rx = E2EReceiver(max_lost=1, fault_after=3)
    statuses = _feed(rx, [0, 1, None, 3, 4, None, 6, 7])
    assert statuses == [S.INITIAL, S.OK, S.NO_NEW_DATA, S.SOME_LOST, S.OK, S.NO_NEW_DATA, S.SOME_LOST, S.OK]
    assert not rx.faulted


def test_three_drops_in_a_row_fault_and_the_fault_is_latched():
    rx = E2EReceiver(max_lost=1, fault_after=3)
    _feed(rx, [0, 1, None, None])
    assert not rx.faulted and rx.bad_in_row == 2
    assert rx.no_new_data() is S.NO_NEW_DATA and rx.faulted
    assert rx.check(5, True) is S.WRONG_SEQUENCE
    assert _feed(rx, [6, 7]) == [S.OK, S.OK]
    assert rx.faulted and rx.bad_in_row == 0  # good frames again, but only a reset clears the fault
    rx.reset()
    assert not rx.faulted and rx.check(9, True) is S.INITIAL


def test_a_repeated_frame_is_discarded_and_counted():
    rx = E2EReceiver(fault_after=3)
    assert _feed(rx, [0, 1, 1, 2]) == [S.INITIAL, S.OK, S.REPEATED, S.OK]
    assert rx.counts[S.REPEATED] == 1 and not rx.faulted
    assert _feed(rx, [2, 2, 2]) == [S.REPEATED] * 3
    assert rx.faulted


def test_fault_after_is_configurable():
    rx = E2EReceiver(fault_after=1)
    rx.check(0, True)
    rx.check(0, False)
    assert rx.faulted
    with pytest.raises(ValueError, match="fault_after"):
        E2EReceiver(fault_after=0)
    with pytest.raises(ValueError, match="max_lost"):
        E2EReceiver(max_lost=15)


def test_with_the_codec_bit_flips_are_rejected_and_a_burst_faults():
    codec = FrameCodec()
    tx = AliveCounter()
    rx = E2EReceiver(max_lost=1, fault_after=3)
    statuses = []
    for i in range(12):
        arb_id, data = codec.encode("encoder", {"trolley_position_m": 0.001 * i}, tx.next())
        if i == 4 or 8 <= i <= 10:  # one flip, later a burst of three
            data = bytes([data[0], data[1] ^ 0x40, *data[2:]])
        frame = codec.decode(arb_id, data)
        statuses.append(rx.check(frame.counter, frame.crc_ok))
        if i == 7:
            assert not rx.faulted and rx.counts[S.CRC_ERROR] == 1
    assert statuses[4] is S.CRC_ERROR and statuses[5] is S.SOME_LOST
    assert statuses[8:11] == [S.CRC_ERROR] * 3 and rx.faulted
    assert statuses[11] is S.WRONG_SEQUENCE  # four frames since the last good one
