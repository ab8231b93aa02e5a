"""The CANopen path through the real shells: python canopen's own master against the simulated drive, the
daemon and the simulated nodes on a bus (lockstep), the MCAP log and a bit-exact rerun, the demo beside the
DBC path's, and real time across processes over cranegw-hub.
"""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402

from cranegw.analysis import replay
from cranegw.cli.demo import run_demo
from cranegw.cli.exitcodes import ExitCode
from cranegw.cli.main import main as cranegw_main
from cranegw.config import Config, with_overrides
from cranegw.gateway import GatewayState
from cranegw.io.hub import running_hub
from cranegw.log.canframes import FRAMES_TOPIC
from cranegw.log.reader import log_files, read_messages
from cranegw.protocol.canopen.nodes import crane_nodes
from cranegw.protocol.canopen.objects import RATED_TORQUE
from devtools.harness import RunningDaemon, retry_on_proven_stall, running
from sim_drive.shell import DriveShell

ROOT = Path(__file__).resolve().parents[1]
# a lockstep tick whose frame was dropped on purpose waits this long (wall) before ticking without it
CANOPEN = with_overrides(Config(), protocol="canopen", daemon={"lockstep_wait_s": 0.05})


class DriveThread:
    """A simulated CANopen crane in real time on a virtual bus, in a thread of its own."""

    def __init__(self, cfg: Config, channel: str):
        self.shell = DriveShell(cfg, can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
                                lockstep=False)
        self.loop: asyncio.AbstractEventLoop | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._started = threading.Event()

    def _main(self) -> None:
        async def serve() -> None:
            self.loop = asyncio.get_running_loop()
            self._started.set()
            await self.shell.run()

        asyncio.run(serve())

    def __enter__(self) -> DriveThread:
        self._thread.start()
        assert self._started.wait(10)
        return self

    def __exit__(self, *exc: object) -> None:
        self.loop.call_soon_threadsafe(self.shell.stop)
        self._thread.join(10)


def test_canopens_own_basenode402_enables_the_simulated_drive_in_cst_and_a_target_torque_moves_the_trolley():
    # a standard master: python canopen's BaseNode402 with its blocking calls, SYNC and RPDO1 from its own
    # periodic tasks; the drive's RPDO watchdog is relaxed for the thread-based periodic sends of a busy machine
    cfg = with_overrides(CANOPEN, sim={"watchdog_periods": 100.0})
    channel = f"bn402-{uuid.uuid4().hex[:8]}"
    with DriveThread(cfg, channel) as drive:
        network = canopen.Network()
        network.connect(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            node = BaseNode402(1, cfg.canopen.trolley_drive.eds)
            network.add_node(node)
            node.nmt.send_command(0x80)                       # pre-operational: the PDO set-up is read by SDO
            node.setup_402_state_machine()
            assert 0x6041 in node.tpdo_values and 0x6040 in node.rpdo_pointers
            node.nmt.state = "OPERATIONAL"
            network.sync.start(cfg.daemon.period_s)
            node.rpdo[1].start(cfg.daemon.period_s)          # a synchronous RPDO: the master sends it every cycle
            node.state = "OPERATION ENABLED"
            assert node.state == "OPERATION ENABLED"
            node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
            assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
            x0 = drive.shell.node.model.trolley_position
            node.rpdo[1]["Target torque"].raw = 250          # 250 ‰ of 20 N: 5 N on the trolley
            deadline = time.monotonic() + 10.0
            while drive.shell.node.model.trolley_position - x0 < 0.01 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert drive.shell.node.model.trolley_position - x0 >= 0.01, "the trolley did not move"
            assert node.tpdo[1]["Torque actual value"].raw == 250
            node.rpdo[1]["Target torque"].raw = 0
            node.state = "SWITCH ON DISABLED"
            assert drive.shell.node.force == 0.0
        finally:
            network.sync.stop()
            network.disconnect()


def test_canopens_own_basenode402_runs_the_simulated_hoist_drive_in_csv_and_a_target_velocity_lifts():
    # the same standard master on the hoist drive (node 6): cyclic synchronous velocity, 0x60FF in increments/s
    cfg = with_overrides(CANOPEN, hoist={"drive": "velocity"}, sim={"watchdog_periods": 100.0})
    channel = f"bn402-hoist-{uuid.uuid4().hex[:8]}"
    with DriveThread(cfg, channel) as drive:
        network = canopen.Network()
        network.connect(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            node = BaseNode402(6, cfg.canopen.hoist_drive.eds)
            network.add_node(node)
            node.nmt.send_command(0x80)
            node.setup_402_state_machine()
            node.nmt.state = "OPERATIONAL"
            network.sync.start(cfg.daemon.period_s)
            node.rpdo[1].start(cfg.daemon.period_s)
            node.op_mode = "CYCLIC SYNCHRONOUS VELOCITY"
            assert node.op_mode == "CYCLIC SYNCHRONOUS VELOCITY"
            node.state = "OPERATION ENABLED"
            assert node.state == "OPERATION ENABLED"
            model = drive.shell.node.model
            l0 = model.rope_length
            node.rpdo[1]["Target velocity"].raw = -5000          # −0.05 m/s at 100000 increments per m: lifting
            deadline = time.monotonic() + 10.0
            while l0 - model.rope_length < 0.01 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert l0 - model.rope_length >= 0.01, "the rope did not shorten"
            assert node.tpdo[2]["Position actual value"].raw < round(l0 * 100000)
            assert node.tpdo[1]["Torque actual value"].raw > 0   # the rope tension, ‰ of the rated 50 N
            node.state = "SWITCH ON DISABLED"
            time.sleep(0.2)
            assert abs(model.rope_rate) < 1e-3                   # the brake holds
        finally:
            network.sync.stop()
            network.disconnect()


def _lockstep(cfg: Config = CANOPEN) -> Config:
    return with_overrides(cfg, daemon={"tick_source": "lockstep"})


def test_the_daemon_boots_enables_moves_and_a_rerun_of_its_log_is_bit_exact(tmp_path):
    async def scenario() -> None:
        async with running(_lockstep(), log_dir=tmp_path) as p:
            assert await p.until(lambda: p.gw.ready() and not p.gw.protocol.not_ready())
            assert p.daemon.request("enable")["ok"]
            assert await p.until(lambda: p.gw.state is GatewayState.HOLDING)
            await p.move(0.4, 2.0)
            p.inject("emcy", node=2, code=0x7300)            # a fault, its reset and a second move in the log
            assert await p.until(lambda: p.gw.state is GatewayState.FAULT)
            await p.run_for(0.1)
            assert p.daemon.request("reset")["ok"]
            assert p.daemon.request("enable")["ok"]
            assert await p.until(lambda: p.gw.state is GatewayState.HOLDING)
            await p.move(0.2, 1.0)

    asyncio.run(scenario())
    files = log_files([tmp_path])
    result = replay.rerun(files, replay.config_of(files))
    assert result.ticks > 500 and result.differing == 0, result.first_difference
    decoded = [f["decoded"] for _, _, m in read_messages(files, topics=[FRAMES_TOPIC]) for f in m["frames"]
               if "decoded" in f]
    services = {d["service"] for d in decoded}
    assert {"NMT", "SYNC", "SDO request", "SDO response", "heartbeat", "EMCY", "TPDO1", "TPDO2", "RPDO1"} <= services
    tpdo = next(d for d in decoded if d["service"] == "TPDO1" and d["node"] == 2)
    assert [(o["object"], o["name"]) for o in tpdo["objects"]] == [("6004:00", "Position value")]
    summary = replay.analyse(replay.load_run(files), replay.SettleRule.from_config(CANOPEN))
    assert any("EMCY 0x7300" in f["reason"] for f in summary["faults"])


def test_a_log_of_the_canopen_path_names_its_protocol_in_the_metadata_and_replays_with_it(tmp_path):
    async def scenario() -> None:
        async with running(_lockstep(), log_dir=tmp_path) as p:
            assert await p.until(lambda: p.gw.ready() and not p.gw.protocol.not_ready())

    asyncio.run(scenario())
    assert replay.config_of(log_files([tmp_path])).protocol == "canopen"


@pytest.mark.slow
def test_the_canopen_demo_reproduces_the_dbc_demos_indices_within_5_percent():
    dbc = asyncio.run(run_demo(Config())).metrics.as_dict()
    co = asyncio.run(run_demo(CANOPEN)).metrics.as_dict()
    for key in ("xf_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s"):   # Table I's columns
        assert co[key] == pytest.approx(dbc[key], rel=0.05), key
    assert co["tsp_s"] == pytest.approx(dbc["tsp_s"], rel=0.05) and co["tst_s"] == pytest.approx(dbc["tst_s"], rel=0.05)
    # the final error and the residual swing are a few sensor steps (10 µm, 0.01°): both settle alike
    assert abs(co["final_error_m"]) < 1e-4 and abs(dbc["final_error_m"]) < 1e-4
    assert abs(co["residual_swing_deg"] - dbc["residual_swing_deg"]) <= 0.02 + 1e-9


@pytest.mark.slow
def test_cranegw_demo_protocol_canopen_json(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cranegw", "demo", "--protocol", "canopen", "--json", "--log-dir",
                          str(tmp_path)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    # the drive's torque comes in whole ‰ of its rated force 0x6076: at standstill the controller's force
    # rounds to zero within half a ‰ of it, which kp turns into a band of position (plus an encoder count)
    drive = crane_nodes(CANOPEN)[0]
    rated_n = drive.variable(RATED_TORQUE).default / 1000.0
    band_m = 0.5e-3 * rated_n / CANOPEN.controller.kp_n_m + 1.0 / CANOPEN.canopen.trolley_encoder.increments_per_m
    assert abs(result["final_error_m"]) <= band_m and result["theta_max_deg"] < 1.5
    rerun = subprocess.run([sys.executable, "-m", "cranegw", "replay", str(tmp_path), "--rerun"], cwd=ROOT,
                           capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0 and " 0 differ" in rerun.stdout, rerun.stdout + rerun.stderr


@pytest.mark.slow
def test_real_time_across_processes_over_the_hub(tmp_path):
    """`sim-drive --protocol canopen` and `cranegw run --protocol canopen` as processes on a cranegw-hub, in
    real time: SYNC, RPDO and heartbeat from the gateway's own tick (the hub's periodic sends cannot change
    their data). Deadlines relaxed for a shared machine (the deadlines themselves are tested in lockstep)."""
    config = tmp_path / "crane.yaml"
    config.write_text("protocol: canopen\ncanopen:\n  tpdo_missing_fault_after: 20\n"
                      "daemon:\n  encoder_timeout_periods: 20\nsim:\n  watchdog_periods: 20\n")

    def attempt() -> dict | None:
        with running_hub() as channel:
            bus = f"remote:{channel}"
            sock = tmp_path / f"gw-{time.monotonic_ns()}.sock"
            drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", bus, "--config", str(config)],
                                     cwd=ROOT, stderr=subprocess.DEVNULL)
            daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", bus, "--config",
                                       str(config), "--socket", str(sock), "--log-dir", str(tmp_path / "logs")],
                                      cwd=ROOT, stderr=subprocess.PIPE, text=True)
            try:
                cli = [sys.executable, "-m", "cranegw"]
                deadline = time.monotonic() + 60
                while time.monotonic() < deadline:
                    enable = subprocess.run([*cli, "enable", "--socket", str(sock)], capture_output=True, text=True)
                    if enable.returncode == 0:
                        break
                    time.sleep(0.3)
                else:
                    return None
                move = subprocess.run([*cli, "move", "0.3", "--wait", "--timeout", "30", "--socket", str(sock)],
                                      capture_output=True, text=True, timeout=60)
                status = json.loads(subprocess.run([*cli, "status", "--json", "--socket", str(sock)],
                                                   capture_output=True, text=True).stdout)
                if move.returncode != 0:
                    return None if "FAULT" in (status.get("state") or "") else {"move": move, "status": status}
                return {"move": move, "status": status}
            finally:
                for proc in (daemon, drive):
                    proc.terminate()
                    proc.wait(30)

    result = retry_on_proven_stall(attempt, "a real-time CANopen move over the hub")
    assert result["move"].returncode == 0, result["move"].stderr
    status = result["status"]
    assert status["protocol"] == "canopen" and status["state"] == "HOLDING"
    assert abs(status["trolley_position_m"] - 0.3) < 2e-3
    assert {n["nmt"] for n in status["canopen"].values()} == {"OPERATIONAL"}


def test_cranegw_enable_returns_once_the_drive_confirmed_so_that_a_move_can_follow(tmp_path, capsys):
    sock = tmp_path / "gw.sock"
    with RunningDaemon(sock, CANOPEN, tick_source="lockstep") as daemon:
        daemon.wait_until(lambda: not daemon.daemon.gateway.protocol.not_ready(), 30.0, "the nodes booted")
        daemon.wait_until(daemon.daemon.gateway.ready, 30.0, "the TPDOs flow")
        assert cranegw_main(["enable", "--socket", str(sock)]) == ExitCode.OK
        assert daemon.state() == "HOLDING"
        assert cranegw_main(["move", "0.1", "--socket", str(sock)]) == ExitCode.OK
        out = capsys.readouterr().out
        assert "enabling" in out and "moving to 0.1 m" in out
        states = [e.data["new"] for e in daemon.events if e.kind == "state"]
        assert states[:3] == ["ENABLING", "HOLDING", "MOVING"]


def test_cranegw_enable_while_the_nodes_boot_waits_and_says_why(tmp_path, capsys):
    sock = tmp_path / "gw.sock"
    # lockstep at a fifth of real time: the boot (0.28 s) lasts long enough for enable to find it running
    with RunningDaemon(sock, CANOPEN, tick_source="lockstep", lockstep_speed=0.2) as daemon:
        assert cranegw_main(["enable", "--socket", str(sock)]) == ExitCode.OK
        assert daemon.state() == "HOLDING"
        err = capsys.readouterr().err
        assert "cranegw: waiting: cannot enable: node 1 (trolley drive) is booting (step " in err, err


def test_cranegw_reset_returns_once_the_drive_confirmed_the_fault_reset(tmp_path, capsys):
    sock = tmp_path / "gw.sock"
    with RunningDaemon(sock, CANOPEN, tick_source="lockstep") as daemon:
        assert cranegw_main(["enable", "--socket", str(sock)]) == ExitCode.OK
        assert daemon.call(lambda: daemon.drive.control('{"fault": "emcy", "node": 1, "code": 8976}'))["ok"]
        daemon.wait_until(lambda: daemon.daemon.gateway.state.value == "FAULT", 10.0, "the drive fault")
        daemon.wait_until(lambda: daemon.daemon.gateway.protocol.drives[1].state == "FAULT", 10.0, "its statusword")
        capsys.readouterr()
        assert cranegw_main(["reset", "--socket", str(sock)]) == ExitCode.OK
        out = capsys.readouterr().out
        assert "fault reset sent to node 1 (trolley drive)" in out and \
            "fault reset confirmed by node 1 (trolley drive)" in out, out
        assert daemon.daemon.gateway.protocol.drives[1].state != "FAULT"


# ---- the fault suite on the CANopen path, through the bus --------------------------------------------------

async def _moving(p) -> None:
    assert await p.until(lambda: p.gw.ready() and not p.gw.protocol.not_ready())
    assert p.daemon.request("enable")["ok"]
    assert await p.until(lambda: p.gw.state is GatewayState.HOLDING)
    await p.move(0.6, 1.0)


@pytest.mark.parametrize(("kind", "keys", "reason"), [
    ("drop", {"role": "encoder", "count": 1}, "node 2 (trolley encoder): TPDO1 (0x182) missing after SYNC"),
    ("stop", {"role": "drive_heartbeat"}, "node 1 (trolley drive) heartbeat: none for"),
    ("masquerade", {}, "masquerade: a frame with the ID 0x201"),
    ("error_frame", {}, "CAN error frame: protocol violation"),
    ("bus_off", {"duration": 0.1}, "bus-off"),
    ("emcy", {"node": 3, "code": 0x5000}, "node 3 (swing sensor): EMCY 0x5000 device hardware"),
    ("reboot", {"node": 2}, "node 2 (trolley encoder): boot-up message mid-run"),
    ("mute", {"duration": 1.0}, "node 1 (trolley drive): EMCY 0x8250 RPDO timeout"),
])
def test_frame_and_node_faults_through_the_bus(kind, keys, reason):
    async def scenario():
        async with running(_lockstep()) as p:
            await _moving(p)
            p.inject(kind, **keys)
            await p.run_for(0.5)
            return p

    p = asyncio.run(scenario())
    assert p.gw.state is GatewayState.FAULT
    assert p.faults()[0].startswith(reason) or reason in p.faults()[0], p.faults()
    assert p.records[-1]["force_n"] == 0.0 and p.drive.node.force == 0.0


def test_a_flood_of_random_ids_gives_no_false_fault_on_canopen():
    async def scenario():
        async with running(_lockstep()) as p:
            await _moving(p)
            p.inject("flood", count=40, duration=1.0)
            await p.run_for(1.5)
            return p

    p = asyncio.run(scenario())
    assert p.drive.faults.injected["flood"] >= 40 * 190
    assert p.gw.state is GatewayState.MOVING and p.faults() == []


def test_the_runtime_fault_control_takes_canopen_node_faults(tmp_path):
    path = str(tmp_path / "drive.sock")

    async def ask(line: str) -> dict:
        reader, writer = await asyncio.open_unix_connection(path)
        writer.write(line.encode() + b"\n")
        reply = json.loads(await reader.readline())
        writer.close()
        return reply

    async def scenario():
        async with running(_lockstep()) as p:
            p.drive.control_path = path
            await _moving(p)
            replies = [await ask('{"fault": "emcy", "node": 1, "code": "0x2310"}'),
                       await ask('{"fault": "emcy", "code": 1}'),
                       await ask('{"fault": "stop", "role": "drive_position"}'),
                       await ask('{"status": true}')]
            await p.run_for(0.1)
            return p, replies

    p, replies = asyncio.run(scenario())
    assert replies[0]["ok"] and replies[0]["fault"]["code"] == 0x2310
    assert not replies[1]["ok"] and "node=" in replies[1]["error"]
    assert replies[2]["ok"]
    assert replies[3]["state"] == "FAULT" and replies[3]["fault_code"] == "0x2310 continuous over-current"
    assert p.faults()[0] == "node 1 (trolley drive): EMCY 0x2310 continuous over-current (error register 0x01)"


def test_sim_drive_refuses_node_faults_where_there_are_no_canopen_nodes(capsys):
    from sim_drive.__main__ import main

    assert main(["--fault", "emcy:node=1,code=0x2310"]) == 2
    assert "only CANopen nodes act on it" in capsys.readouterr().err
    assert main(["--protocol", "canopen", "--fault", "emcy:code=0x2310"]) == 2
    assert "needs node=" in capsys.readouterr().err
    assert main(["--protocol", "canopen", "--fault", "stop:role=drive_position,duration=x"]) == 2
