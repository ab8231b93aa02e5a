"""The CANopen path on real kernel SocketCAN vcan0, with can-utils watching the wire.

Run inside `scripts/vcan-vm` (this host kernel has no CAN; CI does). The VM's emulated CPU is ~17x slower
than the host: the gateway and the simulated nodes run in lockstep there (SYNC from the gateway's tick),
a functional check of boot, PDOs, heartbeats and the move; the kernel's broadcast manager is checked on its
own (`tick_source: sync`): SYNC at the period on the wire, and the gateway ticking on it.
"""

import itertools
import json
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from vcan import VCAN_CHANNEL

pytestmark = pytest.mark.vcan

ROOT = Path(__file__).resolve().parents[1]
BUS = f"socketcan:{VCAN_CHANNEL}"
PERIOD_S = 0.02        # a quarter of the ticks of 5 ms, for the VM's slow CPU
# the lockstep waits scaled for the emulated CPU, so that a stall of the VM holds a tick back rather than letting
# the gateway tick without its TPDOs or the drive send its frames again (either puts two of one frame in a period)
VM_CONFIG = "protocol: canopen\nsim:\n  lockstep_resend_s: 10.0\n  lockstep_command_timeout_s: 12.0\n" \
    f"daemon:\n  period_s: {PERIOD_S}\n  lockstep_wait_s: 5.0\n"
START_TIMEOUT_S = 180.0
MOVE_TIMEOUT_S = 400.0


class Candump:
    """`candump -L vcan0` in the background, its lines collected; ready once it has seen a marker frame."""

    MARKER = "7FF#C0FFEE"

    def __init__(self) -> None:
        self.proc = subprocess.Popen(["candump", "-L", VCAN_CHANNEL], stdout=subprocess.PIPE, text=True)
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()
        deadline = time.monotonic() + 60
        while not any(self.MARKER in line for line in self.lines):
            assert time.monotonic() < deadline, "candump did not start"
            subprocess.run(["cansend", VCAN_CHANNEL, self.MARKER], check=True, timeout=30)
            time.sleep(0.1)

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def frames(self) -> list[tuple[float, str, str]]:
        """(time s, ID, data) of every frame seen."""
        out = []
        for line in list(self.lines):
            stamp, _, frame = line.split()
            ident, _, data = frame.partition("#")
            out.append((float(stamp.strip("()")), ident, data))
        return out

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(30)
        self._thread.join(10)


def _cli(sock: Path, *args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cranegw", *args, "--socket", str(sock)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _finish(*procs: tuple[str, subprocess.Popen]) -> None:
    for _, proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    for name, proc in procs:
        try:
            _, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        print(f"--- {name} (exit {proc.returncode}) stderr:\n{(err or '')[-4000:]}")   # shown when a test fails


# per crane: its config, the move, the nodes, the RPDOs and the TPDOs between two SYNCs, the swing TPDO's data
CRANES = {
    "one axis": (VM_CONFIG, ("0.3",), (1, 2, 3), ("201",), ("181", "281", "182", "183"), 4),
    "two axes": ((ROOT / "config/two-axis.yaml").read_text().replace("daemon:\n  period_s: 0.005\n", "") + VM_CONFIG,
                 ("0.3", "0.2"), (1, 2, 3, 4, 5), ("201", "204"), ("181", "281", "182", "184", "284", "185", "183"),
                 8),
}


@pytest.mark.parametrize("crane", list(CRANES))
def test_canopen_boot_pdos_heartbeats_and_a_move_over_vcan_as_candump_sees_them(crane, tmp_path):
    text, target, nodes, rpdos, tpdos, swing_hex = CRANES[crane]
    config = tmp_path / "crane.yaml"
    config.write_text(text)
    sock, log_dir = tmp_path / "gw.sock", tmp_path / "logs"
    dump = Candump()
    drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", BUS, "--lockstep", "--config", str(config)],
                             cwd=ROOT, stderr=subprocess.PIPE, text=True)
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", BUS, "--tick-source", "lockstep",
                               "--config", str(config), "--socket", str(sock), "--log-dir", str(log_dir)],
                              cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while (enable := _cli(sock, "enable")).returncode != 0 and time.monotonic() < deadline:
            time.sleep(0.5)
        assert enable.returncode == 0, enable.stdout + enable.stderr
        move = _cli(sock, "move", *target, "--wait", "--timeout", str(MOVE_TIMEOUT_S), timeout=MOVE_TIMEOUT_S + 30)
        assert move.returncode == 0, move.stdout + move.stderr
        status = json.loads(_cli(sock, "status", "--json").stdout)
        assert status["state"] == "HOLDING" and status["protocol"] == "canopen"
        assert set(status["canopen"]) == {str(n) for n in nodes}
        assert abs(status["trolley_position_m"] - 0.3) < 1e-3
        if len(target) > 1:
            assert abs(status["axes"]["bridge"]["position_m"] - 0.2) < 1e-3
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(120) == 0
    finally:
        _finish(("daemon", daemon), ("drive", drive))
        dump.stop()
    frames = dump.frames()
    seen = {(ident, data) for _, ident, data in frames}
    for node in nodes:
        assert ("000", f"820{node}") in seen and ("000", f"010{node}") in seen     # reset communication, start
        assert (f"70{node}", "00") in seen and (f"70{node}", "05") in seen         # boot-up, operational heartbeat
        assert any(i == f"60{node}" for i, _ in seen) and any(i == f"58{node}" for i, _ in seen)   # SDO
    assert ("77F", "05") in seen                                                   # the gateway's heartbeat
    assert ("000", "8001") in seen                                                 # pre-operational at shut-down
    # in operation, between two SYNCs: one RPDO1 and every TPDO once
    ids = [ident for _, ident, _ in frames]
    syncs = [k for k, ident in enumerate(ids) if ident == "080"]
    started = ids.index("201")
    periods = [ids[a + 1:b] for a, b in itertools.pairwise(syncs) if a > started + 20]
    assert len(periods) > 100
    for between in periods[:-5]:
        assert sorted(i for i in between if i in rpdos + tpdos) == sorted(rpdos + tpdos), between
    for ident in rpdos:
        assert len(next(data for _, i, data in frames if i == ident)) == 8         # controlword + target torque
    assert len(next(data for _, i, data in frames if i == "183")) == swing_hex     # θ, and θy on two axes
    replay = subprocess.run([sys.executable, "-m", "cranegw", "replay", str(log_dir), "--rerun"], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, replay.stdout + replay.stderr


def test_the_kernel_broadcast_manager_sends_sync_at_the_period_and_the_tick_follows_it(tmp_path):
    config = tmp_path / "crane.yaml"
    config.write_text(VM_CONFIG + "  tick_source: sync\n")
    sock = tmp_path / "gw.sock"
    dump = Candump()
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", BUS, "--config", str(config),
                               "--socket", str(sock), "--log-dir", ""], cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while not sock.exists() and time.monotonic() < deadline:
            time.sleep(0.2)
        first = json.loads(_cli(sock, "status", "--json").stdout)["ticks"]
        time.sleep(5.0)
        last = json.loads(_cli(sock, "status", "--json").stdout)["ticks"]
    finally:
        _finish(("daemon", daemon))
        dump.stop()
    stamps = [t for t, ident, _ in dump.frames() if ident == "080"]
    assert len(stamps) > 100, "no SYNC from the broadcast manager"
    intervals = [b - a for a, b in itertools.pairwise(stamps)]
    assert statistics.median(intervals) == pytest.approx(PERIOD_S, rel=0.1)
    assert last - first > 0.5 * 5.0 / PERIOD_S          # the gateway ticks on the SYNCs (a slow VM misses some)


def test_the_independent_slaves_boot_enable_and_move_over_vcan(tmp_path):
    """`devtools.canopen_slaves` (written from the profiles, not from sim_drive) in its "market" variant: TPDO
    COB-IDs with bit 30 held and a write without it refused, SDO answers padded to 4 bytes, a drive slow to
    take its mode, a fixed two-axis inclinometer map, a U32 encoder 8 µm short of its zero."""
    base = tmp_path / "base.yaml"
    # the slaves' clocks are the SYNCs counted (lockstep): a heartbeat time that is a whole number of periods
    base.write_text(VM_CONFIG + "canopen:\n  heartbeat_ms: 60\n")
    out, sock, log_dir = tmp_path / "slaves", tmp_path / "gw.sock", tmp_path / "logs"
    out.mkdir()
    dump = Candump()
    slaves = subprocess.Popen([sys.executable, "-m", "devtools.canopen_slaves", "--bus", BUS, "--variant", "market",
                               "--write-config", str(out), "--config", str(base)], cwd=ROOT, stderr=subprocess.PIPE,
                              text=True)
    deadline = time.monotonic() + START_TIMEOUT_S
    while not (out / "crane.yaml").exists() and time.monotonic() < deadline and slaves.poll() is None:
        time.sleep(0.2)
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", BUS, "--tick-source", "lockstep",
                               "--config", str(out / "crane.yaml"), "--socket", str(sock), "--log-dir", str(log_dir)],
                              cwd=ROOT, stderr=subprocess.PIPE, text=True)
    try:
        while (enable := _cli(sock, "enable")).returncode != 0 and time.monotonic() < deadline:
            time.sleep(0.5)
        assert enable.returncode == 0, enable.stdout + enable.stderr
        status = json.loads(_cli(sock, "status", "--json", timeout=START_TIMEOUT_S).stdout)
        assert abs(status["trolley_position_m"] + 8e-6) < 2e-6          # below the encoder's zero, not 4294 m
        move = _cli(sock, "move", "0.3", "--wait", "--timeout", str(MOVE_TIMEOUT_S), timeout=MOVE_TIMEOUT_S + 30)
        assert move.returncode == 0, move.stdout + move.stderr
        status = json.loads(_cli(sock, "status", "--json", timeout=START_TIMEOUT_S).stdout)
        assert status["state"] == "HOLDING" and set(status["canopen"]) == {"10", "11", "12"}
        assert abs(status["trolley_position_m"] - 0.3) < 1e-3
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(120) == 0
    finally:
        _finish(("daemon", daemon), ("slaves", slaves))
        dump.stop()
    seen = {(ident, data) for _, ident, data in dump.frames()}
    for node in ("A", "B", "C"):
        assert ("000", f"820{node}") in seen and ("000", f"010{node}") in seen
        assert (f"70{node}", "00") in seen and (f"70{node}", "05") in seen
    ids = {ident for ident, _ in seen}
    assert {"18A", "28A", "18B", "18C", "20A"} <= ids
    assert not ids & {"38A", "48A", "28B"}                 # the unused default TPDOs, disabled at boot
    replay = subprocess.run([sys.executable, "-m", "cranegw", "replay", str(log_dir), "--rerun"], cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, replay.stdout + replay.stderr
