"""A real GatewayDaemon, the simulated drive and a ControlServer on a `virtual` bus, in a background thread.

The tests talk to it over its control socket from the test thread or from subprocesses, as operators do.
Lockstep is paced to at most `lockstep_speed` × real time: flat out, the daemon's thread holds the GIL
so much that a client in the test thread waited seconds for each reply (and the tick records piled up
by the million).
"""

from __future__ import annotations

import asyncio
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from cranegw.config import Config
from cranegw.control_socket import ControlServer
from cranegw.daemon import GatewayDaemon
from cranegw.gateway import Event
from sim_drive.shell import DriveShell


class RunningDaemon:
    """`with RunningDaemon(path) as d:` serves the control socket at `path` until the block ends."""

    def __init__(self, socket_path: Path, cfg: Config | None = None, tick_source: str = "timer",
                 group: str | None = None, lockstep_speed: float = 20.0, **server_options: Any):
        self.socket_path = socket_path
        self.lockstep_speed = lockstep_speed
        self.cfg = cfg or Config()
        self.tick_source = tick_source
        self.group = group
        self.server_options = server_options
        self.ticks: list[dict[str, Any]] = []
        self.events: list[Event] = []
        self.audits: list[Event] = []
        self.daemon: GatewayDaemon | None = None
        self.server: ControlServer | None = None
        self.loop: asyncio.AbstractEventLoop | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._main, name="daemon-under-test", daemon=True)

    def __enter__(self) -> RunningDaemon:
        self._thread.start()
        if not self._started.wait(20.0):
            raise RuntimeError("the daemon under test did not start within 20 s")
        if self._error is not None:
            raise self._error
        return self

    def __exit__(self, *exc: object) -> None:
        if self.loop is not None and self._stop is not None:
            self.loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(20.0)
        if self._error is not None:
            raise self._error

    def _main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # reported to the test thread
            self._error = exc
            self._started.set()

    async def _serve(self) -> None:
        channel = f"cranegw-test-{uuid.uuid4().hex[:8]}"
        gw_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        self.daemon = GatewayDaemon(self.cfg, gw_bus, tick_source=self.tick_source)
        self.daemon.on_tick.append(self.ticks.append)
        self.daemon.on_event.append(self.events.append)
        if self.tick_source == "lockstep":
            started = time.monotonic()
            self.daemon.backpressure.append(
                lambda: self.daemon.now() > (time.monotonic() - started) * self.lockstep_speed)
        drive = DriveShell(self.cfg, drive_bus, lockstep=self.tick_source == "lockstep")
        self.server = ControlServer(self.socket_path, self.daemon, self.group, audit=self.audits.append,
                                    **self.server_options)
        await self.server.start()
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        tasks = [asyncio.create_task(drive.run()), asyncio.create_task(self.daemon.run())]
        self._started.set()
        try:
            await self._stop.wait()
        finally:
            self.daemon.stop()
            drive.stop()
            await asyncio.gather(*tasks, return_exceptions=True)
            await self.server.close()

    def call(self, fn: Callable[[], Any], timeout_s: float = 10.0) -> Any:
        """Run `fn` in the daemon's thread (between ticks) and return its result."""

        async def run() -> Any:
            return fn()

        return asyncio.run_coroutine_threadsafe(run(), self.loop).result(timeout_s)

    def wait_until(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not self.call(predicate):
            if time.monotonic() > deadline:
                raise AssertionError(f"not within {timeout_s:g} s: {what}")
            time.sleep(0.02)

    def enable(self, timeout_s: float = 20.0) -> None:
        """Enable once the sensors (including the drive's status) are in."""
        self.wait_until(lambda: self.daemon.request("enable")["ok"], timeout_s, "the gateway enables")

    def state(self) -> str:
        return self.call(lambda: self.daemon.gateway.state.value)
