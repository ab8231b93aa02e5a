"""The fault-injection suite through the real shells: daemon, simulated drive, buses, MCAP log, processes.

Each test states the pass criterion of issue 6 it checks. Lockstep where the criterion allows
(deterministic); the real-time ones keep their margins for a noisy shared 2-core machine: the gateway's
freshness deadline is relaxed to 10 periods there unless the deadline itself is under test, and a run
whose precondition failed (the drive tripped before the fault was injected) is retried only when a
`StallProbe` proves, in the same run, that the machine stalled for longer than the test's shortest
deadline while it ran: else the test fails.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import subprocess
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import pytest
from can.interfaces.virtual import VirtualBus

from cranegw.config import Config, with_overrides
from cranegw.control.client import ControlClient
from cranegw.core.tickstats import percentiles
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.gateway import GatewayState
from cranegw.io.hub import running_hub
from cranegw.log.daemonlog import EVENT_TOPIC, TICK_TOPIC
from cranegw.log.reader import read_messages
from cranegw.protocol.e2e import E2EStatus
from devtools import harness
from devtools.harness import Pair, retry_on_proven_stall
from sim_drive.node import DriveNode
from sim_drive.shell import DriveShell

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 0.005
WATCHDOG_PERIODS = Config().sim.watchdog_periods
RELAXED = {"encoder_timeout_periods": 10.0}
# the shortest stall that can fault the real-time tests that retry: 3 ticks without an E2E-protected sensor
# frame (the drive watchdog: 4 periods without a command, 20 ms; heartbeats due every 50 ms, late after 75 ms:
# 25 ms; the relaxed encoder deadline: 50 ms)
STALL_DEADLINE_S = Config().daemon.e2e_fault_after * PERIOD
# a lockstep tick whose sensor frame was dropped on purpose waits this long (wall) before ticking without it
SHORT_LOCKSTEP_WAIT = {"lockstep_wait_s": 0.05}


def running(cfg: Config | None = None, **options: Any) -> Any:
    """`devtools.harness.running` with the short lockstep wait."""
    return harness.running(with_overrides(cfg or Config(), daemon=SHORT_LOCKSTEP_WAIT), **options)


def _run(coro) -> Any:
    return asyncio.run(coro)


# ---- freshness, with the MCAP log ----------------------------------------------------------------------

def test_encoder_stops_20_ms_force_zero_one_tick_after_the_deadline_latched_logged_no_gap_in_the_log(tmp_path):
    async def scenario() -> tuple[Pair, float]:
        async with running(log_dir=tmp_path) as p:
            await p.start_move()
            last_good = p.gw.inputs["encoder"].received_at
            p.inject("stop", role="encoder", duration=0.020)
            await p.run_for(0.5)
            return p, last_good
    p, last_good = _run(scenario())
    fault = next(r for r in p.records if r["state"] == "FAULT")
    assert 0.015 < fault["time_s"] - last_good <= 0.015 + PERIOD + 1e-9
    assert fault["force_n"] == 0.0 and not fault["enable"]
    assert p.records[-1]["state"] == "FAULT"              # the encoder came back 20 ms later: still latched
    ticks = [m for _, _, m in read_messages(tmp_path, [TICK_TOPIC])]
    events = [m for _, _, m in read_messages(tmp_path, [EVENT_TOPIC])]
    assert [t["tick"] for t in ticks] == list(range(1, p.gw.tick_index + 1))      # every tick, no gap
    # the tick 20 ms on either finds no frame (the age deadline) or the late one with a counter 4 ahead
    assert any(e["kind"] == "fault" and e["message"].startswith("encoder:") for e in events)


def test_swing_sensor_stops_under_the_measured_planner_controlled_stop_logged_no_fault(tmp_path):
    async def scenario() -> Pair:
        async with running(planner="sun-fang-measured", log_dir=tmp_path) as p:
            await p.start_move(moving_s=2.0)
            p.inject("stop", role="swing", duration=0.1)
            await p.run_for(0.2)
            assert p.gw.state is GatewayState.MOVING and p.gw.swing_loss.reason
            assert await p.until(lambda: p.gw.state is GatewayState.HOLDING, 60.0)
            assert not p.daemon.request("move", 0.6)["ok"]          # moves refused until reset
            assert p.daemon.request("reset")["ok"]                   # the sensor is back
            return p
    p = _run(scenario())
    assert p.faults() == []
    events = [m for _, _, m in read_messages(tmp_path, [EVENT_TOPIC])]
    assert any(e["kind"] == "sensor" and "controlled stop" in e["message"] for e in events)
    assert abs(p.records[-1]["trolley_position_m"] - p.gw.axis.target) < 1e-3


# ---- protection through the bus --------------------------------------------------------------------------

@pytest.mark.parametrize(("kind", "keys", "reason"), [
    ("repeat", {"role": "encoder"}, None),
    ("drop", {"role": "encoder", "count": 1}, None),
    ("drop", {"role": "encoder", "count": 3}, "encoder"),
    ("flip", {"role": "encoder", "count": 1}, None),
    ("flip", {"role": "encoder", "count": 3}, "crc_error"),
    ("masquerade", {}, "masquerade"),
    ("error_frame", {}, "CAN error frame: protocol violation"),
    ("bus_off", {"duration": 0.1}, "bus-off"),
])
def test_frame_faults_through_the_bus(kind, keys, reason):
    async def scenario() -> Pair:
        async with running() as p:
            await p.start_move()
            p.inject(kind, **keys)
            await p.run_for(0.5)
            return p
    p = _run(scenario())
    counts = p.gw.protocol.receiver("encoder").counts
    if reason is None:
        assert p.gw.state is GatewayState.MOVING and p.faults() == []
        expected = {"repeat": E2EStatus.REPEATED, "drop": E2EStatus.SOME_LOST, "flip": E2EStatus.CRC_ERROR}[kind]
        assert counts[expected] == 1
    else:
        assert p.gw.state is GatewayState.FAULT
        assert reason in p.faults()[0]
        assert p.records[-1]["force_n"] == 0.0 and p.drive.node.force == 0.0


def test_a_flood_of_random_ids_gives_no_false_fault():
    async def scenario() -> Pair:
        async with running() as p:          # lockstep: default deadlines, no machine stall can interfere
            await p.start_move()
            p.inject("flood", count=40, duration=2.0)
            await p.run_for(3.0)
            return p
    p = _run(scenario())
    assert p.drive.faults.injected["flood"] >= 40 * 390     # 2 s of node time at 40 a period
    assert p.gw.state is not GatewayState.FAULT and p.faults() == []


@pytest.mark.slow
def test_a_flood_of_random_ids_keeps_tick_lateness_within_budget():
    async def window(p: Pair, seconds: float) -> dict[str, float]:
        start = len(p.records)
        await p.run_for(seconds)
        return percentiles([r["lateness_s"] for r in p.records[start:]])

    async def scenario() -> tuple[Pair, dict, dict]:
        # real time: the ticks go on after a fault (a loaded machine's stall may cause one; "no false fault"
        # is the lockstep test above), so the lateness is measured either way
        async with running(with_overrides(Config(), daemon=RELAXED), lockstep=False) as p:
            await p.start_move(moving_s=0.2)
            quiet = await window(p, 1.5)
            p.inject("flood", count=10, duration=1.5)      # 2000 foreign frames/s, ~40 % of a 500 kbit/s bus
            flooded = await window(p, 1.5)
            return p, quiet, flooded
    p, quiet, flooded = _run(scenario())
    print(f"tick lateness quiet {quiet}, flooded {flooded}")
    assert p.drive.faults.injected["flood"] >= 2000
    assert flooded["p50"] < quiet["p50"] + 0.5e-3
    assert flooded["p99"] < max(2e-3, 3 * quiet["p99"])


@pytest.mark.slow
def test_a_dropped_frame_stays_dropped_with_the_shipped_lockstep_waits():
    # The gateway gives up waiting for the dropped encoder frame before the drive re-sends its period's
    # frames; a re-send once came first, with a fresh encoder frame, and the drop was never seen.
    async def scenario() -> Pair:
        async with harness.running() as p:
            await p.start_move()
            p.inject("drop", role="encoder", count=3)
            await p.run_for(0.2, wall_s=20.0)
            return p
    p = _run(scenario())
    assert p.gw.state is GatewayState.FAULT          # three periods without the encoder: past its deadline
    assert "encoder" in p.faults()[0]
    assert p.drive.faults.injected["drop"] == 3


def test_send_buffer_full_faults_without_blocking():
    channel: list[str] = []

    def gateway_bus(name: str) -> can.BusABC:
        channel.append(name)
        return can.Bus(interface="virtual", channel=name)

    async def scenario() -> tuple[Pair, int]:
        async with running(gateway_bus=gateway_bus) as p:
            await p.start_move()
            stuck = VirtualBus(channel=channel[0], rx_queue_size=1)   # never reads: full after one frame
            before = p.gw.tick_index
            await p.run_for(0.2)
            stuck.shutdown()
            return p, before
    p, before = _run(scenario())
    assert p.gw.state is GatewayState.FAULT
    assert "send failure" in p.faults()[0] and "send_fault_after = 1" in p.faults()[0]
    fault = next(r for r in p.records if r["state"] == "FAULT")
    assert fault["tick"] <= before + 3
    assert max(r["compute_s"] for r in p.records[before:]) < 0.05        # a send never waited
    assert p.gw.tick_index > fault["tick"] + 10                             # and the loop went on


class _FailingBus(VirtualBus):
    """A virtual bus whose `recv` raises once `broken` is set (a driver failure)."""

    broken = False

    def _recv_internal(self, timeout):
        if self.broken:
            raise can.CanOperationError("recv failed: device gone (injected)")
        return super()._recv_internal(timeout)


def test_recv_raises_fault_within_one_tick_and_the_process_stays_up():
    buses: list[_FailingBus] = []

    def gateway_bus(name: str) -> can.BusABC:
        buses.append(_FailingBus(channel=name))
        return buses[0]

    async def scenario() -> tuple[Pair, int]:
        async with running(gateway_bus=gateway_bus) as p:
            await p.start_move()
            buses[0].broken = True
            broken_at = p.gw.tick_index
            await p.run_for(0.1)
            assert not any(t.done() for t in asyncio.all_tasks() if t is not asyncio.current_task())
            return p, broken_at
    p, broken_at = _run(scenario())
    fault = next(r for r in p.records if r["state"] == "FAULT")
    assert fault["tick"] <= broken_at + 1 and fault["force_n"] == 0.0
    assert "receive failed" in p.faults()[0] and "device gone" in p.faults()[0]
    assert p.gw.tick_index > fault["tick"] + 5


# ---- clocks and a blocked loop (real time) -----------------------------------------------------------------

@pytest.mark.slow
def test_the_wall_clock_jumping_1_h_gives_no_spurious_and_no_missed_timeout(monkeypatch):
    real_time = time.time
    started = time.monotonic()

    def jumping_wall_clock() -> float:     # ±1 h, flipping every 100 ms: bus timestamps jump with it
        return real_time() + (3600.0 if int((time.monotonic() - started) * 10) % 2 else -3600.0)

    monkeypatch.setattr(time, "time", jumping_wall_clock)
    # drive and daemon share one loop here: a machine stall must not trip the timeouts not under test
    spurious: list[str | None] = []

    async def attempt() -> tuple[Pair, float] | None:
        cfg = with_overrides(Config(), daemon={"encoder_timeout_periods": 20.0}, sim={"watchdog_periods": 40.0})
        async with running(cfg, lockstep=False) as p:
            p.gw.inputs["drive_heartbeat"].deadline = p.drive.node.heartbeat_timeout = 0.5
            await p.start_move(moving_s=0.0)
            await p.until(lambda: p.gw.state is not GatewayState.MOVING, 1.5)
            if p.gw.state is not GatewayState.MOVING:
                spurious.append(p.gw.fault)
                return None                   # a fault before the injection (see below)
            last_good = p.gw.inputs["encoder"].received_at
            p.inject("stop", role="encoder")
            assert await p.until(lambda: p.gw.state is GatewayState.FAULT, 2.0)   # no missed timeout
            return p, last_good
    for _ in range(5):
        # a wall-clock dependence would fault every attempt at the first jump; this machine's random stalls
        # (they trip the drive's 20 ms watchdog now and then) spoil one attempt at most
        if (result := _run(attempt())) is not None:
            break
    else:
        pytest.fail(f"no spurious timeout: failed in every attempt ({spurious})")
    p, last_good = result
    fault = next(r for r in p.records if r["state"] == "FAULT")
    assert "encoder: no valid frame" in p.faults()[0]
    assert 0.100 < fault["time_s"] - last_good < 0.100 + 0.1        # 20 periods, plus a stalled machine's tick


class _DriveThread:
    """The simulated drive in real time in its own thread and event loop (as if another process)."""

    def __init__(self, cfg: Config, bus: can.BusABC):
        self.shell = DriveShell(cfg, bus, lockstep=False)
        self.trace: list[tuple[float, float, float | None, str]] = []   # (now, force, last command, state)
        self.shell.on_period.append(self._record)
        self.loop: asyncio.AbstractEventLoop | None = None
        self.thread = threading.Thread(target=self._main, daemon=True)

    def _record(self, now: float, node: DriveNode) -> None:
        self.trace.append((now, node.force, node.last_command_at, node.state))

    def _main(self) -> None:
        async def main() -> None:
            self.loop = asyncio.get_running_loop()
            await self.shell.run()
        asyncio.run(main())

    def __enter__(self) -> _DriveThread:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        if self.loop is not None:
            self.loop.call_soon_threadsafe(self.shell.stop)
        self.thread.join(10)


def _watchdog_held(trace: list[tuple[float, float, float | None, str]], after: float) -> None:
    """Every drive period more than 4 periods after the last command it had applies zero force."""
    late = [(now, force) for now, force, last, _ in trace
            if now > after and last is not None and now - last > WATCHDOG_PERIODS * PERIOD + 1e-9]
    assert late, "the drive never saw its commands stop"
    assert all(force == 0.0 for _, force in late)


@pytest.mark.slow
def test_the_event_loop_blocked_30_ms_trips_the_drive_watchdog_and_the_daemon_ends_in_fault():
    async def attempt() -> tuple[Pair, _DriveThread, float] | None:
        channel = f"fault-{uuid.uuid4().hex[:8]}"
        cfg = with_overrides(Config(), daemon={**RELAXED, "tick_source": "timer"})
        daemon = GatewayDaemon(cfg, can.Bus(interface="virtual", channel=channel))
        with _DriveThread(cfg, can.Bus(interface="virtual", channel=channel)) as drive:
            pair = Pair(daemon, drive.shell)
            task = asyncio.create_task(daemon.run())
            try:
                reply = await pair.enable()
                if not reply["ok"]:
                    assert "cannot enable" in reply["error"], reply     # only stale sensors are a stall
                    return None                     # a machine stall left the sensors stale: try again
                await pair.move(0.6, moving_s=0.5)
                if drive.shell.node.state != "ENABLED" or pair.gw.state is not GatewayState.MOVING:
                    return None                     # a machine stall tripped the drive already: try again
                blocked_at = time.monotonic()
                time.sleep(0.030)                   # the daemon's loop is blocked (no await)
                await pair.run_for(1.0)
                return pair, drive, blocked_at
            finally:
                daemon.stop()
                await task
    pair, drive, blocked_at = retry_on_proven_stall(lambda: _run(attempt()), "enabling and moving before the block",
                                                     STALL_DEADLINE_S)
    _watchdog_held(drive.trace, blocked_at)
    assert any(state == "FAULT" for now, _, _, state in drive.trace if now > blocked_at)
    assert pair.gw.state is GatewayState.FAULT
    assert pair.records[-1]["state"] == "FAULT" and not pair.records[-1]["enable"]     # never resumed


# ---- separate processes: SIGKILL and SIGSTOP of `cranegw run` ---------------------------------------------

@pytest.fixture
def hub():
    with running_hub() as channel:
        yield f"remote:{channel}"


def _start_gateway(bus: str, tmp_path: Path) -> tuple[subprocess.Popen, str]:
    config = tmp_path / "crane.yaml"
    config.write_text("daemon:\n  encoder_timeout_periods: 10\n")
    sock = str(tmp_path / f"gw-{uuid.uuid4().hex[:6]}.sock")
    proc = subprocess.Popen([str(ROOT / ".venv/bin/cranegw"), "run", "--config", str(config), "--bus", bus,
                             "--socket", sock, "--log-dir", str(tmp_path / "logs")],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    return proc, sock


def _moving_gateway(bus: str, tmp_path: Path, drive: _DriveThread) -> tuple[subprocess.Popen, str] | None:
    """`cranegw run` moving the crane (on a fresh enable after any stall-induced fault), or None (retry)."""
    proc, sock = _start_gateway(bus, tmp_path)
    try:
        return _move(proc, sock, drive)
    except BaseException:
        proc.kill()
        proc.wait(10)
        raise


def _move(proc: subprocess.Popen, sock: str, drive: _DriveThread) -> tuple[subprocess.Popen, str] | None:
    deadline = time.monotonic() + 30
    while not os.path.exists(sock):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.poll() else "slow"
        time.sleep(0.05)
    with ControlClient(sock) as client:
        while time.monotonic() < deadline:
            state = client.request("status")["state"]
            if state == "FAULT":
                client.request("reset")
            elif state == "DISABLED":
                client.request("enable")
            elif state == "HOLDING":
                client.request("move", 1.5)
                time.sleep(0.8)
                if client.request("status")["state"] == "MOVING" and drive.shell.node.state == "ENABLED":
                    return proc, sock
            time.sleep(0.05)
    proc.kill()
    proc.wait(10)
    return None


@pytest.mark.slow
def test_daemon_sigkilled_mid_move_the_drive_zeroes_force_within_4_periods(hub, tmp_path):
    with _DriveThread(Config(), can.Bus(interface="remote", channel=hub.partition(":")[2])) as drive:
        proc, _ = retry_on_proven_stall(lambda: _moving_gateway(hub, tmp_path, drive), "moving before the kill",
                                         STALL_DEADLINE_S)
        killed_at = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        time.sleep(0.3)
    before = [force for now, force, _, _ in drive.trace if now < killed_at]
    assert any(force != 0.0 for force in before[-20:])        # it was moving when killed
    _watchdog_held(drive.trace, killed_at)
    trip = next(now for now, _, _, state in drive.trace if now > killed_at and state == "FAULT")
    last_command = max(last for now, _, last, _ in drive.trace if now > killed_at and last is not None)
    print(f"drive tripped {1e3 * (trip - last_command):.1f} ms after the last command it received")
    assert trip - last_command < WATCHDOG_PERIODS * PERIOD + 0.05    # 20 ms plus a stalled machine's tick


@pytest.mark.slow
def test_daemon_sigstopped_50_ms_then_continued_no_motion_until_reset(hub, tmp_path):
    def stop_continue_reset(drive: _DriveThread) -> tuple[float, float] | None:
        """(when stopped, how far the trolley moved after), or None when the gateway was not moving before
        the stop or faulted again right after the reset (which only a stalled machine excuses)."""
        prepared = _moving_gateway(hub, tmp_path, drive)
        if prepared is None:
            return None
        proc, sock = prepared
        try:
            stopped_at = time.monotonic()
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(0.050)
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(1.0)
            with ControlClient(sock) as client:
                status = client.request("status")
                x = drive.shell.node.model.trolley_position
                time.sleep(0.5)
                moved = abs(drive.shell.node.model.trolley_position - x)
                assert status["state"] == "FAULT", status
                assert client.request("status")["state"] == "FAULT"      # never resumes by itself
                assert client.request("reset")["ok"]
                after = client.request("status")
                if after["state"] != "DISABLED":
                    print(f"after the reset: {after['state']} ({after.get('fault')})")
                    return None
        finally:
            proc.kill()
            proc.wait(10)
        return stopped_at, moved

    with _DriveThread(Config(), can.Bus(interface="remote", channel=hub.partition(":")[2])) as drive:
        stopped_at, moved = retry_on_proven_stall(lambda: stop_continue_reset(drive),
                                                  "moving before the stop, DISABLED after the reset",
                                                  STALL_DEADLINE_S)
    _watchdog_held(drive.trace, stopped_at)
    settled = [force for now, force, _, _ in drive.trace if stopped_at + 0.1 < now]
    assert settled and all(force == 0.0 for force in settled)
    assert moved < 1e-3 and not math.isnan(moved)


# ---- the drive's fault control -------------------------------------------------------------------------------

def test_the_runtime_fault_control_socket(tmp_path):
    path = str(tmp_path / "drive.sock")

    async def ask(line: str) -> dict[str, Any]:
        reader, writer = await asyncio.open_unix_connection(path)
        writer.write(line.encode() + b"\n")
        reply = json.loads(await reader.readline())
        writer.close()
        return reply

    async def scenario() -> tuple[Pair, list[dict[str, Any]]]:
        async with running() as p:
            p.drive.control_path = path
            await p.until(lambda: os.path.exists(path), 5.0)
            await p.start_move()
            replies = [await ask('{"fault": "masquerade"}'), await ask('{"fault": "melt"}'), await ask("[1]"),
                       await ask('{"fault": "stop", "role": "swing"}'), await ask('{"status": true}'),
                       await ask('{"clear": null}'), await ask('{"status": true}')]
            await p.run_for(0.1)
            return p, replies
    p, replies = _run(scenario())
    assert replies[0]["ok"] and replies[0]["fault"]["fault"] == "masquerade"
    assert not replies[1]["ok"] and "unknown fault" in replies[1]["error"]
    assert not replies[2]["ok"]
    assert [f["fault"] for f in replies[4]["faults"]] == ["stop"] and replies[4]["injected"]["masquerade"] == 1
    assert replies[5] == {"ok": True, "cleared": 1} and replies[6]["faults"] == []
    assert p.gw.state is GatewayState.FAULT and "masquerade" in p.faults()[0]


def test_sim_drive_refuses_a_bad_fault_option(capsys):
    from sim_drive.__main__ import main

    assert main(["--fault", "drop:count=-1"]) == 2
    assert "count" in capsys.readouterr().err
