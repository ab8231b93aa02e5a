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
the node, the object and what was wrong. Nothing here sends or waits: the protocol sends `frame()` from its
tick and feeds the answers back.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from cranegw.protocol.canopen.sdo import SdoFailure, SdoRequest

NMT, BOOT_UP, SDO, OPERATIONAL = "nmt", "boot-up", "sdo", "operational"


class BootFailure(Exception):
    """The node cannot be brought up as configured; the message says why."""


@dataclass
class Step:
    kind: str                                          # NMT, BOOT_UP, SDO or OPERATIONAL
    what: str                                          # for messages
    nmt_command: int = 0
    request: Callable[[], SdoRequest] | None = None    # built when the step runs (values known by then)
    check: Callable[[int | None], str | None] | None = None   # the answer → a problem, or None


class NodeBoot:
    """The steps of one node and where it is."""

    def __init__(self, steps: list[Step], sdo_timeout_s: float, wait_timeout_s: float):
        self.steps = steps
        self.sdo_timeout_s = sdo_timeout_s
        self.wait_timeout_s = wait_timeout_s
        self.position = 0
        self.started_at: float | None = None       # when the current step began (request sent, wait begun)
        self.sdo: SdoRequest | None = None          # the request in flight
        self.failure: str | None = None

    @property
    def step(self) -> Step | None:
        return self.steps[self.position] if self.position < len(self.steps) else None

    @property
    def done(self) -> bool:
        return self.failure is None and self.position >= len(self.steps)

    @property
    def waiting(self) -> bool:
        """A reply is due: a lockstep tick waits for it."""
        return self.failure is None and self.started_at is not None and self.step is not None

    def describe(self) -> str:
        if self.failure is not None:
            return f"failed: {self.failure}"
        step = self.step
        if step is None:
            return "done"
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

    def answer(self, data: bytes) -> None:
        """The node's SDO reply to the request in flight; raises `BootFailure`."""
        if self.sdo is None:
            return
        request, step = self.sdo, self.step
        try:
            value = request.answer(data)
        except SdoFailure as exc:
            self._fail(f"{exc} on {request.describe()}")
        problem = step.check(value) if step.check is not None else None
        if problem is not None:
            self._fail(problem)
        self.sdo = None
        self._advance()

    def reached(self, kind: str) -> bool:
        """A wait of this kind is over (the boot-up arrived, the TPDOs arrived): True when it was the step."""
        step = self.step
        if self.failure is not None or step is None or step.kind != kind:
            return False
        self._advance()
        return True

    def overdue(self, now: float) -> None:
        """Raises `BootFailure` when the current step has waited past its deadline."""
        step = self.step
        if self.failure is not None or step is None or self.started_at is None:
            return
        limit = self.sdo_timeout_s if step.kind == SDO else self.wait_timeout_s
        if now - self.started_at > limit + 1e-9:
            what = self.sdo.describe() if self.sdo is not None else step.what
            self._fail(f"no answer within {limit * 1000:.0f} ms to {what}")

    def _advance(self) -> None:
        self.position += 1
        self.started_at = None

    def _fail(self, why: str) -> None:
        self.failure = why
        raise BootFailure(why)
