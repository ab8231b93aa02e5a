"""End-to-end protection state: the sender's alive counter and the receiver's check, per protected role.

The receiver classifies every received frame of a role, and every control cycle in which none arrived,
after AUTOSAR E2E profile 11's check (E2E_P11Check):

- CRC_ERROR       the CRC (or the frame length) is wrong: discarded, the counter is not synced;
- INITIAL         the first good frame after start or `reset()`: accepted, syncs the counter
                  (profile 11 starts from counter 14 instead; a gateway must accept sensors already running);
- OK              counter = last + 1;
- SOME_LOST       last + 2 … last + 1 + max_lost: accepted, `max_lost` frames went missing;
- REPEATED        counter = last: the same frame again, discarded;
- WRONG_SEQUENCE  any other step (too many lost, or an old frame): discarded, syncs the counter
                  (as profile 11 does), so the next frame in sequence is OK again;
- NO_NEW_DATA     `no_new_data()`: a cycle without a frame of this role.

Counters run 0..15 and wrap at 16 (profile 11: 0..14). Late frames are caught by their age in the
daemon, not here: the counter wraps and cannot tell a delay. Every result that is not accepted
(including NO_NEW_DATA) counts towards `fault_after` in a row; reaching it latches `faulted` until
`reset()`. No clocks are read.
"""

from __future__ import annotations

import enum

COUNTER_MODULUS = 16  # 4-bit alive counter


class E2EStatus(enum.Enum):
    INITIAL = "initial"
    OK = "ok"
    SOME_LOST = "some_lost"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    CRC_ERROR = "crc_error"
    NO_NEW_DATA = "no_new_data"

    # a member is itself alone, so the identity hash will do: Enum's own hashes the name in Python, and the
    # counts are looked up for every protected frame
    __hash__ = object.__hash__

    accepted: bool      # the frame's values may be used (set below, once per member: read for every frame)


for _status in E2EStatus:
    _status.accepted = _status in (E2EStatus.INITIAL, E2EStatus.OK, E2EStatus.SOME_LOST)


class AliveCounter:
    """The sender side: 0, 1, … 15, 0, … one value per frame sent."""

    def __init__(self, start: int = 0):
        if not 0 <= start < COUNTER_MODULUS:
            raise ValueError(f"counter start {start}: must be 0 … {COUNTER_MODULUS - 1}")
        self._next = start

    def peek(self) -> int:
        """The counter the next frame will carry (does not advance)."""
        return self._next

    def next(self) -> int:
        """The counter for the frame about to be sent (advances)."""
        value = self._next
        self._next = (value + 1) % COUNTER_MODULUS
        return value


class E2EReceiver:
    """The receiver side for one protected role.

    `max_lost`: frames that may go missing between two accepted ones (1: one drop tolerated).
    `fault_after`: results in a row that are not accepted (incl. cycles without a frame) → `faulted`.
    """

    def __init__(self, max_lost: int = 1, fault_after: int = 3):
        if not 0 <= max_lost <= COUNTER_MODULUS - 2:
            raise ValueError(f"max_lost = {max_lost}: must be 0 … {COUNTER_MODULUS - 2}")
        if fault_after < 1:
            raise ValueError(f"fault_after = {fault_after}: must be ≥ 1")
        self.max_lost = max_lost
        self.fault_after = fault_after
        self.counts: dict[E2EStatus, int] = dict.fromkeys(E2EStatus, 0)
        self.reset()

    def reset(self) -> None:
        """Forget the counter and clear the fault (after an explicit operator reset)."""
        self._last: int | None = None
        self.bad_in_row = 0
        self.faulted = False
        self.last_status: E2EStatus | None = None

    def check(self, counter: int | None, crc_ok: bool) -> E2EStatus:
        """Classify one received frame (`counter` may be None when `crc_ok` is False)."""
        if not crc_ok or counter is None:
            return self._record(E2EStatus.CRC_ERROR)
        if not 0 <= counter < COUNTER_MODULUS:
            return self._record(E2EStatus.WRONG_SEQUENCE)
        last, self._last = self._last, counter
        if last is None:
            return self._record(E2EStatus.INITIAL)
        delta = (counter - last) % COUNTER_MODULUS
        if delta == 0:
            return self._record(E2EStatus.REPEATED)
        if delta == 1:
            return self._record(E2EStatus.OK)
        if delta <= self.max_lost + 1:
            return self._record(E2EStatus.SOME_LOST)
        return self._record(E2EStatus.WRONG_SEQUENCE)

    def no_new_data(self) -> E2EStatus:
        """Record a control cycle in which no frame of this role arrived."""
        return self._record(E2EStatus.NO_NEW_DATA)

    def _record(self, status: E2EStatus) -> E2EStatus:
        self.counts[status] += 1
        self.last_status = status
        if status.accepted:
            self.bad_in_row = 0
        else:
            self.bad_in_row += 1
            if self.bad_in_row >= self.fault_after:
                self.faulted = True
        return status
