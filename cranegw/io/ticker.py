"""A deadline-based periodic tick for asyncio, from a Linux timerfd.

asyncio's own timers sleep in epoll with a 1 ms timeout resolution; a timerfd armed on
CLOCK_MONOTONIC expires on the kernel's high-resolution timer and wakes epoll within tens of µs.
Deadlines are absolute (start + k·period), so the tick never drifts; when the loop was held up, the
timerfd's expiration count says how many deadlines passed, which are counted as missed and skipped:
the trajectory time follows real time.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import time

CLOCK_MONOTONIC = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC
TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
_libc.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
_libc.timerfd_settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Itimerspec),
                                  ctypes.POINTER(_Itimerspec)]


def _timespec(ns: int) -> _Timespec:
    return _Timespec(ns // 1_000_000_000, ns % 1_000_000_000)


class PeriodicTicker:
    """`await ticker.wait()` returns (deadline_ns, missed) at each period boundary (CLOCK_MONOTONIC, ns).

    `missed` counts the deadlines that passed without a tick since the previous return.
    """

    def __init__(self, period_s: float, start_ns: int | None = None):
        self.period_ns = round(period_s * 1e9)
        if self.period_ns <= 0:
            raise ValueError(f"period must be positive, got {period_s}")
        self.fd = _libc.timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), "timerfd_create failed")
        first = (start_ns if start_ns is not None else time.monotonic_ns()) + self.period_ns
        spec = _Itimerspec(_timespec(self.period_ns), _timespec(first))
        if _libc.timerfd_settime(self.fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
            err = ctypes.get_errno()
            os.close(self.fd)
            raise OSError(err, "timerfd_settime failed")
        self.next_deadline_ns = first
        self._loop = asyncio.get_running_loop()
        self._waiter: asyncio.Future | None = None
        self._loop.add_reader(self.fd, self._on_readable)
        self._expirations = 0

    def _on_readable(self) -> None:
        try:
            self._expirations += int.from_bytes(os.read(self.fd, 8), "little")
        except BlockingIOError:
            return
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    async def wait(self) -> tuple[int, int]:
        while self._expirations == 0:
            self._waiter = self._loop.create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        count, self._expirations = self._expirations, 0
        deadline = self.next_deadline_ns + (count - 1) * self.period_ns
        self.next_deadline_ns = deadline + self.period_ns
        return deadline, count - 1

    def close(self) -> None:
        self._loop.remove_reader(self.fd)
        os.close(self.fd)
