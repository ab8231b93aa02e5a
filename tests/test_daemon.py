"""The daemon and the simulated drive over a CAN bus: in one process (lockstep) and in two (real time)."""

import asyncio
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from cranegw.analysis.simulation import simulate
from cranegw.cli.demo import run_demo
from cranegw.config import DEFAULT_DBC, Config, load_config, with_overrides
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.gateway import GatewayState
from cranegw.io.bus import no_delay
from cranegw.io.hub import running_hub
from cranegw.protocol.dbc.codec import FrameCodec
from devtools.harness import retry_on_proven_stall

ROOT = Path(__file__).resolve().parents[1]
TABLE_ONE = ("theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s")


@pytest.mark.parametrize("planner", ["sun-fang", "sun-fang-measured"])
def test_demo_over_can_matches_simulate_within_5_percent(planner):
    cfg = with_overrides(Config(), planner={"kind": planner})
    demo = asyncio.run(run_demo(cfg, 0.6, 15.0)).metrics
    sim = simulate(cfg, 0.6, 15.0).metrics
    for key in TABLE_ONE:
        a, b = getattr(demo, key), getattr(sim, key)
        assert a == pytest.approx(b, rel=0.05), key
    assert abs(demo.final_error_m) < 1e-4 and abs(sim.final_error_m) < 1e-4


def test_lockstep_is_deterministic():
    a = asyncio.run(run_demo(Config(), 0.6, 3.0)).records
    b = asyncio.run(run_demo(Config(), 0.6, 3.0)).records
    keys = ("time_s", "trolley_position_m", "swing_angle_rad", "force_n", "state")
    n = min(len(a), len(b))       # the demo stops on the wall clock, so the lengths may differ at the end
    assert n >= 600
    assert [[r[k] for k in keys] for r in a[:n]] == [[r[k] for k in keys] for r in b[:n]]


@pytest.fixture
def remote_hub():
    """A loopback hub: the bus between separate processes on this CAN-less kernel."""
    with running_hub() as channel:
        yield channel


# Every frame takes a hop through the Python hub process; on a shared 2-core machine (CI, or other work
# running beside it) that hop stalls past a 5 ms period's deadlines (encoder 15 ms, drive watchdog 20 ms)
# now and then. Those deadlines are tested in the fault suite; this test is about the move across
# processes, so it runs at a 10 ms period with 500 ms encoder and drive-watchdog deadlines, heartbeats
# every 400 ms and 15 ticks without an E2E frame (150 ms, the shortest deadline) before a fault (stalls of
# ~95 ms were seen here even under SCHED_FIFO: the machine's vCPUs get descheduled).
SHARED_MACHINE_CONFIG = ("daemon:\n  period_s: 0.01\n  encoder_timeout_periods: 50.0\n  e2e_fault_after: 15\n"
                         "sim:\n  watchdog_periods: 50.0\nframes:\n  dbc: slow-heartbeat.dbc\n")


def _slow_heartbeat_dbc(path: Path) -> None:
    text = DEFAULT_DBC.read_text(encoding="utf-8")
    for frame_id in (1793, 1794):  # GatewayHeartbeat, DriveHeartbeat
        old = f'BA_ "GenMsgCycleTime" BO_ {frame_id} 50;'
        assert old in text
        text = text.replace(old, f'BA_ "GenMsgCycleTime" BO_ {frame_id} 400;')
    path.write_text(text, encoding="utf-8")


@pytest.mark.slow
def test_separate_processes_over_a_remote_hub_in_real_time(remote_hub, tmp_path):
    config = tmp_path / "crane.yaml"
    config.write_text(SHARED_MACHINE_CONFIG)
    _slow_heartbeat_dbc(tmp_path / "slow-heartbeat.dbc")

    def attempt() -> list[dict] | None:
        drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", f"remote:{remote_hub}",
                                  "--config", str(config)], cwd=ROOT, stderr=subprocess.PIPE, text=True)
        try:
            records = asyncio.run(_move_in_real_time(remote_hub, load_config(config)))
        finally:
            drive.terminate()
            _, err = drive.communicate(timeout=10)
        assert drive.returncode == 0, err
        return records if records and records[-1]["state"] == "HOLDING" else None

    cfg = load_config(config)
    deadline_s = min(cfg.daemon.e2e_fault_after, cfg.daemon.encoder_timeout_periods,
                     cfg.sim.watchdog_periods) * cfg.daemon.period_s  # heartbeats due every 400 ms: 200 ms
    records = retry_on_proven_stall(attempt, "the real-time move over the hub", deadline_s)
    final = records[-1]
    assert abs(final["trolley_position_m"] - 0.6) < 1e-3
    assert max(abs(r["swing_angle_rad"]) for r in records) < 0.0349  # 2°


async def _move_in_real_time(channel: str, cfg: Config) -> list[dict]:
    """The records of an enable and a move to 0.6 m in real time; they end in FAULT when the move faulted."""
    bus = can.Bus(interface="remote", channel=channel)
    no_delay(bus)
    daemon = GatewayDaemon(with_overrides(cfg, daemon={"tick_source": "timer"}), bus)
    records: list[dict] = []
    daemon.on_tick.append(records.append)
    task = asyncio.create_task(daemon.run())
    try:
        deadline = time.monotonic() + 20
        while not (enabled := daemon.request("enable"))["ok"] and time.monotonic() < deadline:
            await asyncio.sleep(0.05)   # enable refuses until sensor frames are fresh
        assert enabled["ok"], enabled
        assert daemon.request("move", 0.6)["ok"]
        deadline = time.monotonic() + 30
        while daemon.gateway.state is GatewayState.MOVING and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        assert daemon.gateway.state in (GatewayState.HOLDING, GatewayState.FAULT), daemon.gateway.state
        await asyncio.sleep(0.2)
    finally:
        daemon.stop()
        await task
    return records


def test_sync_tick_source_ticks_once_per_sync_frame():
    async def run() -> int:
        channel = "sync-test"
        gw_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        producer = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        daemon = GatewayDaemon(with_overrides(Config(), daemon={"tick_source": "sync"}), gw_bus)
        task = asyncio.create_task(daemon.run())
        sync_id = daemon.gateway.protocol.sync_id
        for counter in range(20):
            producer.send(can.Message(arbitration_id=sync_id, data=bytes([counter % 16]), is_extended_id=False))
            await asyncio.sleep(0.005)
        await asyncio.sleep(0.05)
        daemon.stop()
        await task
        producer.shutdown()
        return daemon.stats.ticks + daemon.stats.missed

    assert asyncio.run(run()) == 20   # one tick per SYNC; SYNCs that queued up behind one count as missed


@pytest.mark.slow
@pytest.mark.parametrize(("config", "args", "lockstep"), [("sim:\n  lockstep: true\n", [], True), ("", [], False),
                                                          ("sim:\n  lockstep: false\n", ["--lockstep"], True)])
def test_sim_drive_runs_lockstep_from_its_config_and_the_command_line_overrides_it(remote_hub, tmp_path, config,
                                                                                   args, lockstep):
    path = tmp_path / "bench.yaml"
    path.write_text(config)
    bus = can.Bus(interface="remote", channel=remote_hub)
    drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--config", str(path), "--bus", f"remote:{remote_hub}",
                              *args], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        encoder = FrameCodec(Config().frames).arbitration_id("encoder")
        first = bus.recv(30.0)
        assert first is not None
        frames, end = 0, time.monotonic() + 1.0      # lockstep: one period's frames until a command comes
        while (left := end - time.monotonic()) > 0:
            msg = bus.recv(left)
            frames += msg is not None and msg.arbitration_id == encoder
    finally:
        drive.terminate()
        _, err = drive.communicate(timeout=10)
        bus.shutdown()
    assert ("(lockstep)" if lockstep else "(real time)") in err
    assert (frames == 0) if lockstep else (frames > 50), frames
