"""What triggers a control tick (`daemon.tick_source`), as async iterators of `Tick`.

- `timer`: the daemon's own deadline clock (a timerfd at the configured period): production.
- `lockstep`: each complete set of sensor frames triggers exactly one tick, and the daemon's virtual
  clock advances one period per tick: deterministic, and as fast as the frames flow.
- `sync`: an external SYNC frame triggers the tick (time: the wake-up on the monotonic clock).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import AsyncIterator, Callable, Sequence
from dataclasses import dataclass

from cranegw.io.bus import BusPort
from cranegw.io.clock import VirtualClock
from cranegw.io.ticker import PeriodicTicker


@dataclass(frozen=True, slots=True)
class Tick:
    time_s: float       # the tick's time on the daemon's clock
    missed: int         # deadlines that passed without a tick since the previous one
    wake_ns: int        # when the loop woke for it (monotonic ns)
    deadline_ns: int    # when it was due (monotonic ns; the wake-up where there is no deadline)


async def timer_ticks(period_s: float, stopping: asyncio.Event) -> AsyncIterator[Tick]:
    ticker = PeriodicTicker(period_s)
    try:
        while not stopping.is_set():
            deadline_ns, missed = await ticker.wait()
            yield Tick(deadline_ns / 1e9, missed, time.monotonic_ns(), deadline_ns)
    finally:
        ticker.close()


async def lockstep_ticks(clock: VirtualClock, period_s: float, wait_s: float, port: BusPort,
                         drain: Callable[[], None], complete: Callable[[], bool],
                         backpressure: Sequence[Callable[[], bool]], stopping: asyncio.Event) -> AsyncIterator[Tick]:
    """A tick once `complete()` (after `drain()`), or after `wait_s` of wall time without
    (`daemon.lockstep_wait_s`); held back while any `backpressure` hook says so (a log writer that is behind)."""
    ticks = 0
    clock.set(0.0)
    while not stopping.is_set():
        waited = time.monotonic()
        drain()
        while not complete() and not stopping.is_set():
            remaining = wait_s - (time.monotonic() - waited)
            if remaining <= 0:
                break
            await port.wait(remaining)
            drain()
        if stopping.is_set():
            break
        while any(busy() for busy in backpressure) and not stopping.is_set():
            await asyncio.sleep(0.001)
        wake_ns = time.monotonic_ns()
        yield Tick(clock.now(), 0, wake_ns, wake_ns)
        ticks += 1
        clock.set(ticks * period_s)
        await asyncio.sleep(0)


async def sync_ticks(port: BusPort, sync_id: int, period_s: float, stopping: asyncio.Event) -> AsyncIterator[Tick]:
    """A tick per received SYNC frame; SYNCs queued behind the first count as missed."""
    while not stopping.is_set():
        port.poll()
        syncs = sum(1 for _, m in port.rx if m.arbitration_id == sync_id and not m.is_extended_id)
        if not syncs:
            await port.wait(3 * period_s)
            continue
        wake_ns = time.monotonic_ns()
        yield Tick(time.monotonic(), syncs - 1, wake_ns, wake_ns)
