"""The bus master switch over real kernel SocketCAN vcan0 (issue 24): sim-drive plays a profile on the
MasterSwitch frame, `cranegw run` drives the crane by it in manual mode and stops when it is let go.

The vcan test runs inside `scripts/vcan-vm` (this host kernel has no CAN); lockstep, a 20 ms period, as the
other vcan tests. The same processes meet on the loopback hub (`cranegw-hub`) on any machine.
"""

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from vcan import VCAN_CHANNEL, stop_daemon_and_drive

ROOT = Path(__file__).resolve().parents[1]
BUS = f"socketcan:{VCAN_CHANNEL}"
VM_CONFIG = "daemon:\n  period_s: 0.02\nmanual:\n  master_switch: true\n"
# the crane's clock (lockstep: a period per command): the operator holds the trolley's lever from the start,
# lets it go at 20 s
PROFILE = ("end_s: 1000.0\nsteps:\n  - {t_s: 0.0, enable: true, trolley: 1.0}\n"
           "  - {t_s: 20.0, enable: true, trolley: 0.0}\n")
TIMEOUT_S = 400.0


def _status(sock: Path) -> dict:
    out = subprocess.run([sys.executable, "-m", "cranegw", "status", "--json", "--socket", str(sock)], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    return json.loads(out.stdout) if out.returncode == 0 else {}


def _until(what: str, check, sock: Path) -> dict:
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        status = _status(sock)
        if status and check(status):
            return status
        time.sleep(0.5)
    raise AssertionError(f"not within {TIMEOUT_S:g} s: {what}; last status {status}")


@pytest.mark.vcan
def test_the_master_switch_on_vcan_drives_the_crane_and_its_release_stops_it(tmp_path):
    _drive_by_the_master_switch(BUS, tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_the_master_switch_across_processes_over_the_hub(tmp_path, protocol):
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    hub = subprocess.Popen([str(Path(sys.executable).parent / "cranegw-hub"), "--port", str(port)],
                           stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)
        _drive_by_the_master_switch(f"remote:ws://127.0.0.1:{port}/", tmp_path, protocol)
    finally:
        hub.terminate()
        hub.communicate(timeout=30)


def _drive_by_the_master_switch(bus: str, tmp_path: Path, protocol: str = "dbc") -> None:
    """On CANopen the master switch is the simulated CiA 401 node (docs/CANOPEN.md)."""
    sock, config, profile = tmp_path / "gw.sock", tmp_path / "crane.yaml", tmp_path / "profile.yaml"
    config.write_text(f"protocol: {protocol}\n{VM_CONFIG}")
    profile.write_text(PROFILE)
    drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", bus, "--lockstep", "--config", str(config),
                              "--master-switch", str(profile)], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", bus, "--tick-source", "lockstep",
                               "--config", str(config), "--socket", str(sock), "--log-dir", str(tmp_path / "logs")],
                              cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        while subprocess.run([sys.executable, "-m", "cranegw", "enable", "--socket", str(sock)], cwd=ROOT,
                             capture_output=True, timeout=60).returncode != 0:
            assert time.monotonic() < deadline, "the gateway did not enable"
            time.sleep(0.5)
        moving = _until("manual mode drives the trolley", lambda s: s.get("mode") == "MANUAL"
                        and (s.get("trolley_position_m") or 0.0) > 0.05, sock)
        assert moving["manual"]["source"] == "master switch"
        held = _until("released: the crane stops and settles", lambda s: s.get("state") == "HOLDING", sock)
        assert held["fault"] is None and held["trolley_position_m"] > moving["trolley_position_m"]
    finally:
        stop_daemon_and_drive(daemon, drive)
