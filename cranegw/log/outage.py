"""When the log cannot be written: why, since when, what was lost, and when to try again.

Pure bookkeeping: times are passed in (monotonic s), nothing here touches a file. A writer that fails (a
full disk, its directory removed, the writer itself dying) stops logging; from then on every message is
dropped and counted, never queued, and the writer tries again after `retry_first_s`, doubling up to
`retry_max_s`. Logging is not a safety function: none of this ever reaches the control loop but as a
status and an event.
"""

from __future__ import annotations

import errno
from dataclasses import dataclass, field
from typing import Any

RETRY_FIRST_S = 0.5
RETRY_MAX_S = 8.0

# why logging stopped, as a metric label: the reason itself is free text
DISK_FULL = "disk_full"
FILE_REMOVED = "file_removed"
WRITER_DIED = "writer_died"
WRITE_FAILED = "write_failed"
CAUSES = (DISK_FULL, FILE_REMOVED, WRITER_DIED, WRITE_FAILED)


def cause_of(exc: BaseException) -> str:
    """The cause of a writer's failure: a full disk (or quota), its directory gone, or anything else."""
    if isinstance(exc, OSError):
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return DISK_FULL
        if exc.errno == errno.ENOENT:
            return FILE_REMOVED
    return WRITE_FAILED


def describe(exc: BaseException) -> str:
    """A failure in a line: the OS's words for an OSError, the exception's type and text otherwise."""
    if isinstance(exc, OSError) and exc.strerror:
        return f"{exc.strerror}" + (f": {exc.filename}" if exc.filename else "")
    return f"{type(exc).__name__}: {exc}"


@dataclass
class WriterHealth:
    """Whether the log is being written, and its outages: the current one, the last one ended, the totals.

    `lost` counts the messages of the current outage: those the writer had not yet put in a closed chunk
    when it failed, those of a file that was removed, and every message offered while it was stopped.
    """

    retry_first_s: float = RETRY_FIRST_S
    retry_max_s: float = RETRY_MAX_S
    writing: bool = True
    cause: str = ""
    reason: str = ""
    stopped_at: float = 0.0
    lost: int = 0
    lost_total: int = 0
    outages: int = 0
    outages_by_cause: dict[str, int] = field(default_factory=dict)
    retries: int = 0
    next_retry_at: float = 0.0
    last_outage: dict[str, Any] | None = None
    _delay_s: float = 0.0

    def stopped(self, now: float, cause: str, reason: str, lost: int = 0) -> None:
        """The writer failed at `now`, losing `lost` messages it held; the first retry is due after
        `retry_first_s`. A failure while stopped (a retry that failed) only updates the reason."""
        if not self.writing:
            self.cause, self.reason = cause, reason
            self.lose(lost)
            return
        self.writing = False
        self.cause, self.reason, self.stopped_at = cause, reason, now
        self.lost = 0
        self.lose(lost)
        self.outages += 1
        self.outages_by_cause[cause] = self.outages_by_cause.get(cause, 0) + 1
        self.retries = 0
        self._delay_s = self.retry_first_s
        self.next_retry_at = now + self._delay_s

    def lose(self, n: int = 1) -> None:
        """`n` messages that will never be in a file."""
        self.lost += n
        self.lost_total += n

    def retry_due(self, now: float) -> bool:
        return not self.writing and now >= self.next_retry_at

    def retry_failed(self, now: float, reason: str) -> None:
        """A retry failed: the next one after twice the wait, at most `retry_max_s`."""
        self.reason = reason
        self.retries += 1
        self._delay_s = min(self.retry_max_s, 2 * self._delay_s)
        self.next_retry_at = now + self._delay_s

    def resumed(self, now: float, file: str) -> None:
        """Logging goes on in `file` (a new file of the rotated set); the outage becomes `last_outage`."""
        self.last_outage = {"cause": self.cause, "reason": self.reason, "duration_s": round(now - self.stopped_at, 3),
                            "lost": self.lost, "resumed_in": file}
        self.writing = True
        self.cause = self.reason = ""
        self.lost = 0

    def as_dict(self, now: float) -> dict[str, Any]:
        """The status: `writing`, and while stopped why (`cause`, `reason`), for how long, what it lost so far,
        and when it tries again; the totals and the last outage ended."""
        status: dict[str, Any] = {"writing": self.writing}
        if not self.writing:
            status.update(cause=self.cause, reason=self.reason, stopped_s=round(now - self.stopped_at, 3),
                          lost=self.lost, retries=self.retries,
                          next_retry_s=round(max(0.0, self.next_retry_at - now), 3))
        status.update(outages=self.outages, lost_total=self.lost_total, outages_by_cause=dict(self.outages_by_cause),
                      last_outage=self.last_outage)
        return status
