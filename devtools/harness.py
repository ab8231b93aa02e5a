"""Test and benchmark harnesses (not installed): the gateway core and the drive core wired frame by frame,
and the daemon with its control socket in a background thread.

- `CoreRig`: the gateway core and the drive core wired frame by frame, without a bus: one period per step,
  deterministic; `RecordingRig` also keeps what the tests assert on.
- `Pair` and `running()`: `cranegw.cli.demo.LocalCrane` (daemon and simulated drive on one virtual bus) with
  what its hooks saw, for asyncio tests.
- `RunningDaemon`: a `LocalCrane` with its control socket in a background thread, for tests that talk to it
  as operators do.
- `StallProbe`, `proving_stall`, `retry_on_proven_stall`: proof, from the same run, that the machine stalled
  for longer than a real-time test's deadline while it ran (the test may retry only then).

About `CoreRig`:

Each step: the drive's frames of this period (through its `FaultInjector`) go to `Gateway.on_frame`, the
gateway ticks, its frames go to the drive (unless the drive is muted or `block_heartbeat` is set), the
drive's physics advance one period and its watchdog runs. Gateway and drive share the clock `t` (s).

The rig has the hook lists of a `GatewayDaemon` (`on_tick`, `on_event`, `on_frame`, `backpressure`), so
that the daemon's MCAP log attaches to it as it is: the tests, the one-hour log of `bench.replay` and the
writer figures of `bench.logging` all run this one wiring. Tick records carry the daemon's timing fields,
from the rig's virtual clock: deadline = wake-up = the virtual time, no lateness, no compute time.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import subprocess
import sys
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from cranegw.cli.demo import LocalCrane
from cranegw.config import Config, load_config, with_overrides
from cranegw.control.server import ControlServer
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.gateway import Event, Gateway, GatewayState
from sim_drive.faults import Fault, FaultInjector
from sim_drive.shell import DriveShell, simulated_drive


def rig_config(spec: str | None) -> Config:
    """A benchmark's crane: None for the built-in defaults, else a config file, with "+hoist" for its hoist
    driven in velocity (`config/two-axis.yaml+hoist`)."""
    if spec is None:
        return Config()
    path, _, hoist = spec.partition("+")
    cfg = load_config(path)
    return with_overrides(cfg, hoist={"drive": "velocity"}) if hoist else cfg


class CoreRig:
    def __init__(self, cfg: Config | None = None, planner: str | None = None, t0: float = 0.0):
        self.cfg = cfg or Config()
        if planner is not None:
            self.cfg = with_overrides(self.cfg, planner={"kind": planner})
        self.gw = Gateway(self.cfg)
        self.drive = self.simulated()
        self.faults = FaultInjector(self.drive.fault_targets())
        self.period = self.cfg.daemon.period_s
        self.t0 = t0                 # the gateway's monotonic clock starts anywhere
        self.k = 0
        self.block_heartbeat = False
        self.on_tick: list[Callable[[dict[str, Any]], None]] = []
        self.on_event: list[Callable[[Event], None]] = []
        # (gateway time s, frame, "tx" or "rx" / "rx:<classification>"), as GatewayDaemon calls it
        self.on_frame: list[Callable[[float, can.Message, str], None]] = []
        # "the log writer is behind": whoever steps the rig faster than real time waits while one is true
        self.backpressure: list[Callable[[], bool]] = []
        self.status_sections: dict[str, Callable[[], dict[str, Any]]] = {}
        self.shell_events: list[Event] = []
        self.shell_event = self.shell_events.append
        self._heartbeat_id = self.drive.gateway_heartbeat_id

    @property
    def gateway(self) -> Gateway:
        """The gateway by the name a `GatewayDaemon` gives it (the log's scene reads its zones and leg)."""
        return self.gw

    def simulated(self) -> Any:
        """The drive side: the project's simulated drive of the config."""
        return simulated_drive(self.cfg)

    @property
    def t(self) -> float:
        return self.t0 + self.k * self.period

    def inject(self, kind: str, **keys: Any) -> Fault:
        """A drive fault starting now (node time)."""
        return self.faults.add(Fault(kind, **keys), self.drive.t)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self._period()

    def _period(self) -> None:
        now = self.t
        for frame in self.faults.transform(self.drive.t, self.drive.output_frames(self.drive.t)):
            status = self.gw.on_frame(now, frame.arbitration_id, frame.data, False, frame.is_error_frame)
            self._frame_hooks(now, frame.arbitration_id, frame.data, "rx" if status is None else f"rx:{status}",
                              frame.is_error_frame)
        out, record = self.gw.tick(now)
        for frame in out:
            self._frame_hooks(now, frame.arbitration_id, frame.data, "tx")
            if frame.arbitration_id == self._heartbeat_id and self.block_heartbeat:
                continue
            if self.faults.accepts_commands(self.drive.t):
                self.drive.on_frame(self.drive.t, frame.arbitration_id, frame.data)
        deadline_ns = round(now * 1e9)
        record.update(deadline_ns=deadline_ns, wake_ns=deadline_ns, lateness_s=0.0, compute_s=0.0)
        for hook in self.on_tick:
            hook(record)
        self._flush_events()
        self.drive.advance(self.period)
        self.drive.watchdog(self.drive.t)
        self.k += 1

    def _frame_hooks(self, now: float, arbitration_id: int, data: bytes, direction: str,
                     is_error_frame: bool = False) -> None:
        if self.on_frame:
            # the bus timestamp is the wall clock, as on a real bus: the log's frames are stamped with it
            msg = can.Message(timestamp=time.time(), arbitration_id=arbitration_id, data=data,
                              is_extended_id=False, is_error_frame=is_error_frame, is_rx=direction != "tx")
            for hook in self.on_frame:
                hook(now, msg, direction)

    def _flush_events(self) -> None:
        events = [*self.gw.drain_events(), *self.shell_events]
        self.shell_events.clear()
        for event in events:
            for hook in self.on_event:
                hook(event)

    def run(self, seconds: float) -> None:
        self.step(round(seconds / self.period))

    def run_until(self, condition: Callable[[], bool], max_seconds: float) -> bool:
        for _ in range(round(max_seconds / self.period)):
            if condition():
                return True
            self.step()
        return condition()

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        """An operator command at the rig's current time; the reply as the control socket gives it."""
        reply = self.gw.request(self.t, command, target).as_dict()
        self._flush_events()
        return reply


class CanopenRig(CoreRig):
    """A `CoreRig` on the CANopen protocol: the gateway and the simulated CANopen nodes frame by frame.

    As in a lockstep shell, the nodes step on SYNC: each step, their frames (TPDOs of the last SYNC, SDO
    answers, heartbeats, EMCYs) go to the gateway, the gateway ticks, its frames go to the nodes (the RPDO
    dropped while the drive is muted), and on its SYNC the drive's watchdog runs and the physics advance one
    period.
    """

    def __init__(self, cfg: Config | None = None, planner: str | None = None, t0: float = 0.0):
        super().__init__(with_overrides(cfg or Config(), protocol="canopen"), planner, t0)

    def _period(self) -> None:
        now, drive = self.t, self.drive
        for fault in self.faults.node_faults(drive.t):
            drive.apply(fault)
        for frame in self.faults.transform(drive.t, drive.output_frames(drive.t)):
            status = self.gw.on_frame(now, frame.arbitration_id, frame.data, False, frame.is_error_frame)
            self._frame_hooks(now, frame.arbitration_id, frame.data, "rx" if status is None else f"rx:{status}",
                              frame.is_error_frame)
        out, record = self.gw.tick(now)
        stepped = False
        for frame in out:
            self._frame_hooks(now, frame.arbitration_id, frame.data, "tx")
            if frame.arbitration_id == self._heartbeat_id and self.block_heartbeat:
                continue
            if frame.arbitration_id in drive.command_ids and not self.faults.accepts_commands(drive.t):
                continue
            stepped |= drive.on_frame(drive.t, frame.arbitration_id, frame.data)
        deadline_ns = round(now * 1e9)
        record.update(deadline_ns=deadline_ns, wake_ns=deadline_ns, lateness_s=0.0, compute_s=0.0)
        for hook in self.on_tick:
            hook(record)
        self._flush_events()
        if stepped:
            drive.watchdog(drive.t)
            drive.advance(self.period)
        self.k += 1


class RecordingRig(CoreRig):
    """A `CoreRig` recording tick records, events, frame classifications and what the drive applied."""

    def __init__(self, cfg: Config | None = None, planner: str | None = None, t0: float = 0.0):
        super().__init__(cfg, planner, t0)
        self.records: list[dict[str, Any]] = []
        self.events: list[Event] = []
        self.received: list[tuple[float, int, str | None]] = []     # (t, arbitration id, classification)
        self.drive_trace: list[tuple[float, float, float]] = []      # (t, force applied, true swing angle)
        self.on_tick.append(self.records.append)
        self.on_event.append(self.events.append)
        self.on_frame.append(self._received)

    def _received(self, now: float, msg: can.Message, direction: str) -> None:
        if direction != "tx":
            self.received.append((now, msg.arbitration_id, direction.partition(":")[2] or None))

    def _period(self) -> None:
        super()._period()
        self.drive_trace.append((self.drive.t, self.drive.force, self.drive.model.axis_states()[0][2]))

    def start_move(self, target: float = 0.6, warmup_s: float = 0.05) -> None:
        self.run(warmup_s)
        assert self.request("enable")["ok"]
        assert self.request("move", target)["ok"]

    @property
    def state(self) -> GatewayState:
        return self.gw.state

    def faults_logged(self) -> list[str]:
        return [e.message for e in self.events if e.kind == "fault"]

    def statuses(self, role: str) -> list[str | None]:
        arbitration_id = self.drive.codec.arbitration_id(role)
        return [s for _, i, s in self.received if i == arbitration_id]


class CanopenRecordingRig(CanopenRig, RecordingRig):
    """A recording `CanopenRig` (tick records, events, every frame both ways) with the steps a CANopen test
    takes: booted, enabled, moving, and the fault it ends in."""

    def __init__(self, cfg: Config | None = None, planner: str | None = None,
                 faults: tuple[tuple[str, dict[str, Any]], ...] = ()):
        super().__init__(cfg, planner)
        self.tx: list[tuple[float, can.Message]] = []
        self.rx: list[tuple[float, can.Message]] = []
        self.on_frame.append(lambda now, msg, d: (self.tx if d == "tx" else self.rx).append((now, msg)))
        for kind, keys in faults:
            self.inject(kind, **keys)

    def booted(self, max_s: float = 2.0) -> CanopenRecordingRig:
        assert self.run_until(lambda: self.gw.ready() and not self.gw.protocol.not_ready(), max_s), \
            (self.gw.protocol.not_ready(), self.gw.fault)
        return self

    def enabled(self) -> CanopenRecordingRig:
        self.booted()
        assert self.request("enable")["ok"]
        assert self.run_until(lambda: self.state is GatewayState.HOLDING, 0.5), (self.state, self.gw.fault)
        return self

    def moving(self, target: Any = 0.6, after_s: float = 1.0) -> CanopenRecordingRig:
        self.enabled()
        assert self.request("move", target)["ok"]
        self.run(after_s)
        assert self.state is GatewayState.MOVING, self.gw.fault
        return self

    def fault_after(self, max_s: float = 1.0) -> str:
        assert self.run_until(lambda: self.state is GatewayState.FAULT, max_s), "no fault"
        return self.gw.fault

    def sent(self, arbitration_id: int) -> list[bytes]:
        return [bytes(m.data) for _, m in self.tx if m.arbitration_id == arbitration_id]

    def got(self, arbitration_id: int) -> list[bytes]:
        return [bytes(m.data) for _, m in self.rx if m.arbitration_id == arbitration_id]


class Pair:
    """A daemon and a simulated drive (a `LocalCrane`'s, or the drive in a thread of its own) with what the
    daemon's hooks saw: tick records and events."""

    def __init__(self, daemon: GatewayDaemon, drive: DriveShell):
        self.daemon, self.drive = daemon, drive
        self.records: list[dict[str, Any]] = []
        self.events: list[Event] = []
        self.daemon.on_tick.append(self.records.append)
        self.daemon.on_event.append(self.events.append)

    @property
    def gw(self) -> Gateway:
        return self.daemon.gateway

    def inject(self, kind: str, **keys: Any) -> Fault:
        return self.drive.faults.add(Fault(kind, **keys), self.drive.node.t)

    async def until(self, condition: Callable[[], bool], wall_s: float = 20.0) -> bool:
        deadline = time.monotonic() + wall_s
        while not condition() and time.monotonic() < deadline:
            await asyncio.sleep(0.002)
        return condition()

    async def run_for(self, seconds: float, wall_s: float = 30.0) -> None:
        """`seconds` of the daemon's clock (virtual in lockstep)."""
        end = self.daemon.now() + seconds
        assert await self.until(lambda: self.daemon.now() >= end, wall_s)

    async def enable(self) -> dict[str, Any]:
        """Wait for the sensors, then `enable`; the reply (refused when a stall left the sensors stale)."""
        assert await self.until(self.gw.ready)
        await self.run_for(0.05)
        return self.daemon.request("enable")

    async def start_move(self, target: float = 0.6, moving_s: float = 1.0) -> None:
        reply = await self.enable()
        assert reply["ok"], (reply, self.gw.fault)
        await self.move(target, moving_s)

    async def move(self, target: float, moving_s: float) -> None:
        assert self.daemon.request("move", target)["ok"]
        await self.run_for(moving_s)
        if self.daemon.tick_source == "lockstep":
            assert self.gw.state is GatewayState.MOVING, self.gw.fault

    def faults(self) -> list[str]:
        return [e.message for e in self.events if e.kind == "fault"]


@contextlib.asynccontextmanager
async def running(cfg: Config | None = None, *, lockstep: bool = True, planner: str | None = None,
                  log_dir: Path | None = None, gateway_bus: Callable[[str], can.BusABC] | None = None
                  ) -> AsyncIterator[Pair]:
    """A `Pair` in lockstep (or on the timer), with the planner and an MCAP log if given."""
    cfg = with_overrides(cfg or Config(), daemon={"tick_source": "lockstep" if lockstep else "timer"})
    if planner is not None:
        cfg = with_overrides(cfg, planner={"kind": planner})
    options: dict[str, Any] = {"log_dir": log_dir}
    if gateway_bus is not None:
        options["gateway_bus"] = gateway_bus
    async with LocalCrane(cfg, **options) as crane:
        yield Pair(crane.daemon, crane.drive)


class RunningDaemon:
    """`with RunningDaemon(path) as d:` serves a `LocalCrane`'s control socket at `path` until the block ends,
    from a background thread. The tests talk to it over the socket from the test thread or from subprocesses,
    as operators do.

    Lockstep is paced to at most `lockstep_speed` × real time: flat out, the daemon's thread holds the GIL
    so much that a client in the test thread waited seconds for each reply (and the tick records piled up
    by the million).
    """

    def __init__(self, socket_path: Path, cfg: Config | None = None, tick_source: str = "timer",
                 group: str | None = None, lockstep_speed: float = 20.0, plant: Config | None = None,
                 **server_options: Any):
        self.socket_path = socket_path
        self.plant = plant
        self.lockstep_speed = lockstep_speed
        self.cfg = with_overrides(cfg or Config(), daemon={"tick_source": tick_source})
        self.tick_source = tick_source
        self.group = group
        self.server_options = server_options
        self.ticks: list[dict[str, Any]] = []
        self.events: list[Event] = []
        self.audits: list[Event] = []
        self.daemon: Any = None
        self.drive: Any = None                      # the simulated drive's shell (its `control` injects faults)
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
        crane = LocalCrane(self.cfg, plant=self.plant)
        self.daemon = crane.daemon
        self.drive = crane.drive
        self.daemon.on_tick.append(self.ticks.append)
        self.daemon.on_event.append(self.events.append)
        if self.tick_source == "lockstep":
            started = time.monotonic()
            self.daemon.backpressure.append(
                lambda: self.daemon.now() > (time.monotonic() - started) * self.lockstep_speed)
        self.server = ControlServer(self.socket_path, self.daemon, self.group,
                                    audit=lambda message, data: self.audits.append(
                                        Event(self.daemon.now(), "audit", message, data)),
                                    **{"daemon_clock": self.daemon.now, **self.server_options})
        await self.server.start()
        self.loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with crane:
            self._started.set()
            try:
                await self._stop.wait()
            finally:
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


# The probe reports every 1 ms sleep that took longer than this: below the shortest deadline of any test
# that retries (docs/SAFETY.md), so that the deadline, not the probe, decides.
STALL_REPORTED_S = 0.005
_PROBE = """
import os, sys, time
os.sched_setaffinity(0, {int(sys.argv[1])})
print("ready", flush=True)
last = time.monotonic()
while True:
    time.sleep(0.001)
    now = time.monotonic()
    if now - last > float(sys.argv[2]):
        print(last, now, flush=True)
    last = now
"""


@dataclass(frozen=True)
class Stall:
    """The probe pinned to `cpu` did not run from `start_s` to `end_s` (CLOCK_MONOTONIC, s): a 1 ms sleep
    that took that long."""

    cpu: int
    start_s: float
    end_s: float

    @property
    def length_s(self) -> float:
        return self.end_s - self.start_s

    def describe(self, attempt_started_s: float) -> str:
        return (f"{self.length_s * 1000:.0f} ms on CPU {self.cpu}, {self.start_s - attempt_started_s:.3f} s into "
                f"the attempt (monotonic {self.start_s:.3f}–{self.end_s:.3f} s)")


def proving_stall(stalls: list[Stall], started_s: float, ended_s: float, deadline_s: float) -> Stall | None:
    """The longest stall that overlapped the attempt [`started_s`, `ended_s`] and lasted longer than
    `deadline_s` (the attempt's shortest deadline: a shorter stall cannot have failed it), or None."""
    proofs = [s for s in stalls if s.start_s <= ended_s and s.end_s >= started_s and s.length_s > deadline_s]
    return max(proofs, key=lambda s: s.length_s, default=None)


class StallProbe:
    """`with StallProbe() as probe:` runs one process per CPU, pinned to it, that sleeps 1 ms at a time and
    reports every gap between its wake-ups longer than `STALL_REPORTED_S` (CLOCK_MONOTONIC is the same in
    every process): `stalls()` lists them."""

    def __init__(self) -> None:
        self._procs: list[subprocess.Popen] = []
        self._stalls: list[Stall] = []
        self._threads: list[threading.Thread] = []

    def __enter__(self) -> StallProbe:
        for cpu in sorted(os.sched_getaffinity(0)):
            proc = subprocess.Popen([sys.executable, "-c", _PROBE, str(cpu), str(STALL_REPORTED_S)],
                                    stdout=subprocess.PIPE, text=True)
            assert proc.stdout.readline().strip() == "ready"
            thread = threading.Thread(target=self._read, args=(proc, cpu), daemon=True)
            thread.start()
            self._procs.append(proc)
            self._threads.append(thread)
        return self

    def _read(self, proc: subprocess.Popen, cpu: int) -> None:
        for line in proc.stdout:
            start, end = map(float, line.split())
            self._stalls.append(Stall(cpu, start, end))

    def __exit__(self, *exc: object) -> None:
        for proc in self._procs:
            proc.kill()
            proc.wait(10)

    def stalls(self) -> list[Stall]:
        time.sleep(0.05)    # let the probes report a stall that is just ending
        return list(self._stalls)


def retry_on_proven_stall(attempt: Callable[[], Any], what: str, deadline_s: float, tries: int = 3) -> Any:
    """`attempt()`'s result, or None when its precondition failed. A failed precondition is retried only when
    a `StallProbe` proves that the machine stalled during that attempt for longer than `deadline_s`, the
    attempt's shortest deadline (a shorter stall cannot have failed it); else it fails the test. Each retry
    names its stall; after `tries` proven stalls, skips naming them (the machine cannot run the test, and the
    run shows it).

    `deadline_s` is the shortest stall that can trip one of the attempt's supervisions: a timeout minus the
    cycle of what it supervises (a heartbeat due every 50 ms and late after 75 ms trips on a 25 ms stall),
    or the whole timeout where every tick counts (three ticks without an E2E frame: 3 periods)."""
    import pytest

    proofs = []
    with StallProbe() as probe:
        for n in range(1, tries + 1):
            started = time.monotonic()
            result = attempt()
            if result is not None:
                return result
            ended = time.monotonic()
            stalls = probe.stalls()
            proof = proving_stall(stalls, started, ended, deadline_s)
            if proof is None:
                longest = proving_stall(stalls, started, ended, 0.0)
                pytest.fail(f"{what} failed although the machine did not stall for longer than the attempt's "
                            f"deadline {deadline_s * 1000:.0f} ms (longest 1 ms sleep on any CPU in its "
                            f"{ended - started:.1f} s: {longest.describe(started) if longest else 'none'}): "
                            "the code's failure, not the machine's")
            proofs.append(f"attempt {n}: {proof.describe(started)}")
            print(f"{what}: retrying after a stall longer than the deadline {deadline_s * 1000:.0f} ms: {proofs[-1]}")
    pytest.skip(f"{what}: the machine stalled for longer than the deadline {deadline_s * 1000:.0f} ms in every "
                "attempt (" + "; ".join(proofs) + ")")
