"""The boot of one CANopen node, as steps run one per tick (CiA 302 style, simplified).

1. NMT reset communication, then the boot-up message (the node is pre-operational);
2. the device type 0x1000 checked against the EDS;
3. the PDO maps and communication parameters configured (or only checked) and read back;
4. the node's settings (CiA 402: its mode of operation, CST for an axis, CSV or CSP for the hoist,
   interpolation period, heartbeat consumer, quick stop and abort connection options, rated torque, max
   torque; CiA 410: resolution; every node: its heartbeat time);
5. NMT start, then every TPDO of the node once (it is operational).

A step is an NMT command (sent, done), a wait (for the boot-up message, for the TPDOs) or one SDO transfer
(`SdoRequest`); a step that fails, or is not answered in time, fails the boot with a message that names
the node, the object and what was wrong. Two waits are not failures: a boot-up that does not come is asked
for again (NMT reset communication, `retries` times), then awaited without a deadline (the node is missing,
not refused: it is booted when its boot-up arrives). A reset sent again may be answered by two boot-ups, the
second of which begins the boot again (the node has reset its communication objects): a reply that names
another object than the request in flight answers a request of the boot before and is ignored. A read with
`poll_s` (0x6061, which a drive may confirm late) is sent again until its check passes or `poll_s` has passed.
Nothing here sends or waits: the protocol sends `frame()` from its tick and feeds the answers back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cranegw.protocol.canopen.sdo import SdoFailure, SdoRequest

NMT, BOOT_UP, SDO, OPERATIONAL = "nmt", "boot-up", "sdo", "operational"


def _shown(request: SdoRequest, value: int | None) -> str:
    if value is None:
        return "none"
    return f"0x{value:X}" if request.index in (0x1000, 0x6502) or 0x1400 <= request.index < 0x1C00 else str(value)


class BootFailure(Exception):
    """The node cannot be brought up as configured; the message says why."""


@dataclass
class Step:
    kind: str                                          # NMT, BOOT_UP, SDO or OPERATIONAL
    what: str                                          # for messages
    nmt_command: int = 0
    request: Callable[[], SdoRequest] | None = None    # built when the step runs (values known by then)
    check: Callable[[int | None], str | None] | None = None   # the answer → a problem, or None
    poll_s: float = 0.0                                # read again while the check fails, for this long


class NodeBoot:
    """The steps of one node and where it is."""

    def __init__(self, steps: list[Step], sdo_timeout_s: float, wait_timeout_s: float, retries: int = 0,
                 on_step: Callable[[str], None] | None = None):
        self.steps = steps
        self.on_step = on_step                     # told of every step done, for the log
        self.sdo_timeout_s = sdo_timeout_s
        self.wait_timeout_s = wait_timeout_s
        self.retries = retries
        self.tries = 1                              # NMT resets sent for the boot-up awaited
        self.position = 0
        self.started_at: float | None = None       # when the current step began (request sent, wait begun)
        self.polled_since: float | None = None     # the first request of a polled read
        self.sdo: SdoRequest | None = None          # the request in flight
        self.failure: str | None = None
        self.missing: str | None = None            # no boot-up after every retry: why it waits without a deadline
        self._done: str | None = None              # what the current step did (an SDO transfer and its value)
        self.stale: str | None = None              # a reply to an earlier request, ignored while this one waits

    @property
    def step(self) -> Step | None:
        return self.steps[self.position] if self.position < len(self.steps) else None

    @property
    def done(self) -> bool:
        return self.failure is None and self.position >= len(self.steps)

    @property
    def waiting(self) -> bool:
        """A reply is due: a lockstep tick waits for it."""
        return self.failure is None and self.missing is None and self.started_at is not None and self.step is not None

    def describe(self) -> str:
        if self.failure is not None:
            return f"failed: {self.failure}"
        step = self.step
        if step is None:
            return "done"
        if self.missing is not None:
            return f"not booted: {self.missing}"
        what = self.sdo.describe() if self.sdo is not None else step.what
        return f"step {self.position + 1}/{len(self.steps)}: {what}"

    def next_request(self, now: float) -> tuple[str, int | bytes] | None:
        """What to send for the current step this tick: ("nmt", command) or ("sdo", 8 bytes), or None."""
        step = self.step
        if step is None or self.failure is not None or self.started_at is not None:
            return None
        self.started_at = now
        if step.kind == NMT:
            self._advance()
            return NMT, step.nmt_command
        if step.kind == SDO:
            self.sdo = step.request()
            return SDO, self.sdo.frame()
        return None                                  # a wait: begun now

    def answer(self, data: bytes, now: float) -> None:
        """The node's SDO reply to the request in flight; raises `BootFailure`."""
        if self.sdo is None:
            return
        request, step = self.sdo, self.step
        if len(data) >= 8 and not request.answers(data):
            self.stale = f"0x{data[2] << 8 | data[1]:04X}:{data[3]:02X}"
            return
        try:
            value = request.answer(data)
        except SdoFailure as exc:
            self._fail(f"{exc} on {request.describe()}")
        problem = step.check(value) if step.check is not None else None
        self.sdo = None
        self._done = request.describe() + ("" if request.writing else f": {_shown(request, value)}")
        if problem is not None and step.poll_s > 0:
            if self.polled_since is None:
                self.polled_since = self.started_at if self.started_at is not None else now
            if now - self.polled_since < step.poll_s - 1e-9:
                self.started_at = None               # the same read again next tick
                return
            problem += f" (read for {step.poll_s * 1000:.0f} ms)"
        if problem is not None:
            self._fail(problem)
        self._advance()

    def reached(self, kind: str) -> bool:
        """A wait of this kind is over (the boot-up arrived, the TPDOs arrived): True when it was the step."""
        step = self.step
        if self.failure is not None or step is None or step.kind != kind:
            return False
        self._advance()
        return True

    def overdue(self, now: float) -> str | None:
        """Raises `BootFailure` when the current step has waited past its deadline; a boot-up not come is no
        failure: the NMT reset goes out again (or the node is missing), and what happened is returned."""
        step = self.step
        if self.failure is not None or step is None or self.started_at is None or self.missing is not None:
            return None
        limit = self.sdo_timeout_s if step.kind == SDO else self.wait_timeout_s
        if now - self.started_at <= limit + 1e-9:
            return None
        what = self.sdo.describe() if self.sdo is not None else step.what
        if step.kind == BOOT_UP and self.position > 0 and self.steps[self.position - 1].kind == NMT:
            if self.tries <= self.retries:
                self.tries += 1
                self.position -= 1                   # NMT reset communication again
                self.started_at = None
                return f"no boot-up within {limit * 1000:.0f} ms: NMT reset communication again (try {self.tries} " \
                       f"of {self.retries + 1})"
            self.missing = f"no boot-up within {limit * 1000:.0f} ms after {self.tries} NMT reset communication; " \
                           "waiting for its boot-up message"
            return self.missing
        stale = f" (only a reply for {self.stale}, to an earlier request)" if self.stale and self.sdo else ""
        self._fail(f"no answer within {limit * 1000:.0f} ms to {what}{stale}")
        return None

    def _advance(self) -> None:
        if self.on_step is not None and self.step is not None:
            self.on_step(f"step {self.position + 1}/{len(self.steps)} done: {self._done or self.step.what}")
        self._done = None
        self.position += 1
        self.started_at = None
        self.polled_since = None
        self.missing = None
        self.stale = None

    def _fail(self, why: str) -> None:
        self.failure = why
        raise BootFailure(why)
