"""The daemon, the simulated drive and the CLI as separate processes on real kernel SocketCAN vcan0.

Run inside `scripts/vcan-vm` (this host kernel has no CAN). The VM's emulated CPU is ~17x slower than
the host, so the processes run in lockstep (the drive advances one period per command): a functional
check of the whole path — kernel sockets, receive filters, frames on the wire, control socket — not
of timing, which is measured on the host (docs/BENCHMARKS.md).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from vcan import VCAN_CHANNEL, stop_daemon_and_drive

pytestmark = pytest.mark.vcan

ROOT = Path(__file__).resolve().parents[1]
BUS = f"socketcan:{VCAN_CHANNEL}"
# a 20 ms period: a quarter of the ticks per move of the default 5 ms, for the VM's slow CPU (the
# control law at 5 ms is what the host tests run)
VM_CONFIG = "daemon:\n  period_s: 0.02\n"
START_TIMEOUT_S = 120.0
MOVE_TIMEOUT_S = 400.0


def _cli(sock: Path, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cranegw", *args, "--socket", str(sock)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def gateway_and_drive(tmp_path):
    sock, log_dir, config = tmp_path / "gw.sock", tmp_path / "logs", tmp_path / "crane.yaml"
    config.write_text(VM_CONFIG)
    drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", BUS, "--lockstep", "--config", str(config)],
                             cwd=ROOT, stderr=subprocess.PIPE, text=True)
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", BUS, "--tick-source", "lockstep",
                               "--config", str(config), "--socket", str(sock), "--log-dir", str(log_dir)],
                              cwd=ROOT, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not sock.exists() and time.monotonic() < deadline:
        time.sleep(0.2)
    assert sock.exists(), "the daemon did not open its control socket"
    yield sock, log_dir, daemon
    stop_daemon_and_drive(daemon, drive)


def test_move_candump_masquerade_and_stop_over_vcan(gateway_and_drive):
    """One start-up (slow in the VM) for the whole path: CLI, frames on the wire, a fault, SIGTERM, replay."""
    sock, log_dir, daemon = gateway_and_drive
    deadline = time.monotonic() + START_TIMEOUT_S
    while (enable := _cli(sock, "enable")).returncode != 0 and time.monotonic() < deadline:
        time.sleep(0.5)
    assert enable.returncode == 0, enable.stdout + enable.stderr
    move = _cli(sock, "move", "0.6", "--wait", "--timeout", str(MOVE_TIMEOUT_S), timeout=MOVE_TIMEOUT_S + 30)
    assert move.returncode == 0, move.stdout + move.stderr
    status = json.loads(_cli(sock, "status", "--json").stdout)
    assert status["state"] == "HOLDING"
    assert abs(status["trolley_position_m"] - 0.6) < 1e-3
    assert _cli(sock, "move", "99").returncode == 3           # outside the travel limits: refused

    dump = subprocess.Popen(["candump", "-L", f"{VCAN_CHANNEL},010:7FF"], stdout=subprocess.PIPE, text=True)
    time.sleep(5.0)
    dump.send_signal(signal.SIGINT)
    out, _ = dump.communicate(timeout=30)
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines, "candump saw no command frame"
    for line in lines:
        _, channel, frame = line.split()
        ident, data = frame.split("#")
        assert channel == VCAN_CHANNEL and ident == "010" and len(data) == 12   # DriveCommand: 6 bytes

    subprocess.run(["cansend", VCAN_CHANNEL, "010#000000000000"], check=True, timeout=30)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        status = json.loads(_cli(sock, "status", "--json").stdout)
        if status["state"] == "FAULT":
            break
        time.sleep(0.5)
    assert status["state"] == "FAULT" and "masquerade" in status["fault"]

    daemon.send_signal(signal.SIGTERM)
    assert daemon.wait(120) == 0
    replay = subprocess.run([sys.executable, "-m", "cranegw", "replay", str(log_dir), "--json"], cwd=ROOT,
                            capture_output=True, text=True, timeout=120)
    summary = json.loads(replay.stdout)
    first = summary["moves"][0]
    assert first["target_m"] == 0.6
    assert abs(first["final_error_m"]) < 1e-3 and first["theta_max_deg"] < 2.0
    assert any("masquerade" in f["reason"] for f in summary["faults"])


def test_daemon_rejects_a_bus_that_does_not_exist():
    out = subprocess.run([sys.executable, "-m", "cranegw", "run", "--bus", "socketcan:nocan9", "--socket", "",
                          "--log-dir", ""], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         env={**os.environ})
    assert out.returncode != 0 and "nocan9" in out.stderr
