"""The CANopen master against an independent slave set (`devtools.canopen_slaves`: written from the profiles,
not from `sim_drive/canopen/`), node IDs 10/11/12, a rotary drive on a gear and wheel, in lockstep.

One variant per way the issue's trial found real devices to differ (`VARIANTS`); each finding has its test
here, and the master boots, enables and moves on every variant.
"""

from __future__ import annotations

import json
import math
import signal
import struct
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

from cranegw.config import Config, with_overrides
from cranegw.daemon.metrics import PlantMetrics
from cranegw.gateway import GatewayState
from cranegw.io.hub import running_hub
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.nodes import NodeError, PositionCounter, crane_nodes
from cranegw.protocol.canopen.protocol import CanopenProtocol
from cranegw.protocol.canopen.sdo import SdoFailure, SdoRequest
from devtools.canopen_slaves.crane import (
    DRIVE,
    ENCODER,
    SENSOR,
    VARIANTS,
    SlaveCrane,
    SlaveRig,
    Variant,
    slave_config,
)
from devtools.canopen_slaves.devices import DriveQuirks
from devtools.canopen_slaves.shell import serve

ROOT = Path(__file__).resolve().parents[1]
INVALID, NO_RTR = 0x80000000, 0x40000000


def _rig(tmp_path: Path, variant: str | Variant = "plain", base: Config | None = None) -> SlaveRig:
    return SlaveRig(tmp_path / "eds", variant, base)


def _writes(rig: SlaveRig, node_id: int) -> list[tuple[int, int, int]]:
    """The SDO downloads the master sent to a node: (index, subindex, value)."""
    return [(d[2] << 8 | d[1], d[3], int.from_bytes(d[4:8], "little")) for d in rig.sent(0x600 + node_id)
            if d[0] & 0xE0 == 0x20]


def _aborts(rig: SlaveRig, node_id: int) -> list[int]:
    return [int.from_bytes(d[4:8], "little") for d in rig.got(0x580 + node_id) if d[0] == 0x80]


def _protocol_events(rig: SlaveRig) -> list[str]:
    return [e.message for e in rig.events if e.kind == "protocol"]


def _operational(rig: SlaveRig, max_s: float = 2.0) -> SlaveRig:
    """Every node booted (whether the drives may be enabled or not)."""
    assert rig.run_until(lambda: all(n.operational for n in rig.gw.protocol.nodes.values()), max_s), \
        rig.gw.protocol.not_ready()
    return rig


def _settle(rig: SlaveRig, target: float, max_s: float = 15.0) -> None:
    assert rig.request("move", target)["ok"]
    rig.step(2)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, max_s), (rig.state, rig.gw.fault)


# ---- every variant ------------------------------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_the_master_boots_enables_and_moves_on_every_variant(tmp_path, variant):
    rig = _operational(_rig(tmp_path, variant), max_s=5.0)
    if variant == "local_control":
        assert "drive in local control" in rig.request("enable")["error"]
        rig.drive.drive.set_local(False)
        rig.step(2)
    rig.enabled()
    start = len(rig.records)
    _settle(rig, 0.6)
    assert rig.gw.fault is None
    assert rig.drive.model.trolley_position == pytest.approx(0.6, abs=1e-3)
    swing = max(abs(r["swing_angle_rad"]) for r in rig.records[start:])
    assert 0.2 < math.degrees(swing) < 2.0
    # the force the gateway commanded, and the force the drive put on the trolley through gear and wheel
    commanded = max(abs(r["force_n"]) for r in rig.records[start:])
    applied = max(abs(f) for f in rig.applied_n[start:])
    assert applied == pytest.approx(commanded, rel=0.02, abs=0.2)


# ---- 1: bit 30 of the TPDO COB-IDs --------------------------------------------------------------------------

@pytest.mark.parametrize("variant, nodes", [("rtr_held", (DRIVE, ENCODER)), ("rtr_refused", (ENCODER, SENSOR))])
def test_tpdo_cob_ids_are_written_with_bit_30_as_the_device_keeps_it(tmp_path, variant, nodes):
    rig = _rig(tmp_path, variant).booted()
    for node_id in nodes:
        written = [v for i, s, v in _writes(rig, node_id) if 0x1800 <= i < 0x1804 and s == 1]
        assert written and all(v & NO_RTR for v in written), [hex(v) for v in written]
        assert not _aborts(rig, node_id)
    assert all(node.operational for node in rig.gw.protocol.nodes.values())


def test_a_device_with_bit_30_clear_gets_it_clear(tmp_path):
    rig = _rig(tmp_path).booted()
    written = [v for i, s, v in _writes(rig, ENCODER) if i == 0x1800 and s == 1]
    assert written == [0x18B | INVALID, 0x18B]


# ---- 2: a fixed map, pdo_setup per node ------------------------------------------------------------------

def test_a_fixed_two_axis_map_is_read_and_used_on_a_one_axis_crane(tmp_path):
    rig = _rig(tmp_path, "fixed_map").booted()
    assert not [w for w in _writes(rig, SENSOR) if 0x1A00 <= w[0] < 0x1A04]      # a read-only map is not written
    sensor = next(s for s in rig.gw.protocol.specs if s.node_id == SENSOR)
    assert [e.variable.index for e in sensor.tpdos[0].entries] == [0x6010, 0x6020] and sensor.tpdos[0].fixed
    rig.drive.model.swing_angle = math.radians(1.5)
    rig.step(2)
    assert math.degrees(rig.gw.inputs["swing"].values["swing_angle_rad"]) == pytest.approx(1.5, abs=0.01)


def test_pdo_setup_is_per_node_check_for_the_sensor_configure_for_the_others(tmp_path):
    rig = _rig(tmp_path, "fixed_map_checked").booted()
    assert not [w for w in _writes(rig, SENSOR) if 0x1800 <= w[0] < 0x1C00]
    assert [w for w in _writes(rig, DRIVE) if w[0] == 0x1600]
    assert "node 12 (swing sensor): operational (PDOs checked)" in _protocol_events(rig)


def test_a_fixed_map_without_the_objects_needed_is_a_config_problem(tmp_path):
    cfg = slave_config(tmp_path / "eds", VARIANTS["fixed_map"])
    eds = Path(cfg.canopen.swing_sensor.eds)
    eds.write_text(eds.read_text().replace("DefaultValue=0x60100010", "DefaultValue=0x60110008"))
    with pytest.raises(NodeError, match=r"TPDO1's mapping is read-only \(0x1A00\) and maps 0x60110008, "
                                        r"0x60200010: the gateway needs 0x6010 there"):
        crane_nodes(cfg)


# ---- 3: SDO answers padded to 4 bytes ---------------------------------------------------------------------

def test_padded_expedited_answers_are_taken_at_the_objects_width(tmp_path):
    rig = _rig(tmp_path, "sdo_padded").booted()
    assert {d[0] for d in rig.got(0x580 + DRIVE) if d[0] & 0xE0 == 0x40} == {0x43}    # every upload: 4 bytes
    mode = next(s for s in rig.gw.protocol.specs if s.node_id == DRIVE).variable(co.MODES_OF_OPERATION_DISPLAY)
    read = SdoRequest(mode)
    assert read.answer(bytes([0x43, 0x61, 0x60, 0, 0xF6, 0xFF, 0xFF, 0xFF])) == -10    # I8, sign-extended
    assert read.answer(bytes([0x42, 0x61, 0x60, 0, 10, 0, 0, 0])) == 10                # size not indicated
    with pytest.raises(SdoFailure, match="not padding"):
        read.answer(bytes([0x43, 0x61, 0x60, 0, 10, 1, 0, 0]))


def test_sdo_errors_show_cob_ids_and_mapping_entries_in_hex():
    spec = CanopenProtocol(with_overrides(Config(), protocol="canopen")).specs[0]
    assert SdoRequest(spec.variable(0x1A00, 1), 0x60410010).describe().endswith("= 0x60410010")
    assert SdoRequest(spec.variable(co.MODES_OF_OPERATION), 10).describe().endswith("= 10")


# ---- 4: 0x6004 across zero, an offset ---------------------------------------------------------------------

def test_position_counter_follows_the_wrap_both_ways():
    unsigned = PositionCounter(32, signed=False)
    assert unsigned.update(2**32 - 8) == -8                 # a U32 encoder 8 counts short of its zero
    assert unsigned.update(5) == 5
    assert unsigned.update(2**32 - 3) == -3
    signed = PositionCounter(32, signed=True)
    assert signed.update(2**31 - 1) == 2**31 - 1
    assert signed.update(-(2**31)) == 2**31                 # past the I32 range: counted on
    short = PositionCounter(16, signed=False)
    assert short.update(65535) == -1 and short.update(1) == 1


@pytest.mark.parametrize("variant", ["below_zero", "signed_encoder"])
def test_a_trolley_parked_a_few_um_below_the_encoders_zero_reads_so_and_moves(tmp_path, variant):
    rig = _rig(tmp_path, variant).enabled()
    assert rig.gw.inputs["encoder"].values["position_m"] == pytest.approx(-8e-6, abs=1e-6)
    assert rig.gw.fault is None
    _settle(rig, 0.2)
    _settle(rig, 0.0)                    # back to the rail's end, where a crane parks
    assert rig.gw.fault is None and abs(rig.gw.inputs["encoder"].values["position_m"]) < 1e-3


def test_position_offset_puts_the_encoders_zero_where_it_is_on_the_rail(tmp_path):
    rig = _rig(tmp_path, "offset_encoder").enabled()
    assert rig.drive.encoder.od.get(0x6004) == 250000          # 0.25 m from its zero, in µm
    assert rig.gw.inputs["encoder"].values["position_m"] == pytest.approx(0.0, abs=1e-6)
    _settle(rig, 0.3)
    assert rig.gw.inputs["encoder"].values["position_m"] == pytest.approx(rig.drive.model.trolley_position,
                                                                          abs=2e-5)


# ---- 5: a slow boot ---------------------------------------------------------------------------------------

def test_a_drive_that_takes_3_s_to_boot_boots_without_a_fault(tmp_path):
    rig = _rig(tmp_path, "slow_boot")
    rig.run(2.5)
    reply = rig.request("enable")
    assert not reply["ok"] and "node 10 (trolley drive) is booting (step 2/" in reply["error"]
    rig.booted(max_s=2.0)
    assert rig.gw.fault is None and not rig.faults_logged()


def test_a_node_that_boots_after_its_retries_is_booted_when_its_boot_up_arrives(tmp_path):
    base = with_overrides(Config(), canopen={"trolley_drive.boot_timeout_s": 0.3, "trolley_drive.boot_retries": 1})
    rig = _rig(tmp_path, Variant(drive=DriveQuirks(boot_silent_resets=2)), base)
    rig.drive.drive.boot_at = None                   # not powered yet: no boot-up, NMT resets unanswered
    rig.run(1.0)
    assert rig.state is GatewayState.DISABLED and rig.gw.fault is None
    reply = rig.request("enable")
    assert not reply["ok"] and "waiting for its boot-up message" in reply["error"], reply
    events = _protocol_events(rig)
    assert "node 10 (trolley drive): no boot-up within 300 ms: NMT reset communication again (try 2 of 2)" in events
    rig.drive.drive.power_on(rig.drive.t)            # powered up again: it sends its boot-up
    rig.booted(max_s=1.0)
    rig.enabled()
    assert not rig.faults_logged()
    steps = [m for m in _protocol_events(rig) if m.startswith("node 10 (trolley drive): boot step")]
    assert any("read 0x1000:00 (Device type): 0x20192" in m for m in steps), steps[:5]
    assert len(steps) > 40


# ---- 6: 0x6061 confirmed late ------------------------------------------------------------------------------

def test_a_drive_that_takes_50_ms_to_switch_modes_boots(tmp_path):
    rig = _rig(tmp_path, "slow_mode").booted()
    reads = [d for d in rig.sent(0x600 + DRIVE) if d[:4] == bytes([0x40, 0x61, 0x60, 0])]
    assert len(reads) >= 2                            # read again until it showed CST
    assert rig.gw.fault is None


def test_a_drive_that_never_takes_the_mode_is_refused_after_mode_timeout_s(tmp_path):
    base = with_overrides(Config(), canopen={"trolley_drive.mode_timeout_s": 0.2})
    rig = _rig(tmp_path, Variant(drive=DriveQuirks(mode_delay_s=100.0)), base)
    assert "node 10 (trolley drive): boot refused: modes of operation display 0x6061 = 8: the drive did not take " \
           "cyclic synchronous torque (10) (read for 200 ms)" in rig.fault_after(2.0)


# ---- 7: unused PDOs disabled ------------------------------------------------------------------------------

def test_every_pdo_the_gateway_does_not_use_is_disabled(tmp_path):
    rig = _rig(tmp_path).booted()
    since = len(rig.rx)
    rig.run(0.5)
    pdo_ids = {m.arbitration_id for _, m in rig.rx[since:] if 0x180 <= m.arbitration_id < 0x580}
    assert pdo_ids == {0x180 + DRIVE, 0x280 + DRIVE, 0x180 + ENCODER, 0x180 + SENSOR}
    drive = rig.drive.drive.od
    assert all(drive.get(0x1400 + k, 1) & INVALID for k in (1, 2, 3))     # RPDO2–4
    assert all(drive.get(0x1800 + k, 1) & INVALID for k in (2, 3))        # TPDO3–4
    assert rig.drive.encoder.od.get(0x1801, 1) & INVALID                   # the encoder's TPDO2


# ---- 8: statusword bits 9 and 7, reset ------------------------------------------------------------------------

def test_a_drive_in_local_control_is_not_enabled_and_going_local_faults(tmp_path):
    rig = _operational(_rig(tmp_path, "local_control"))
    reply = rig.request("enable")
    assert not reply["ok"] and "node 10 (trolley drive): drive in local control (statusword 0x0040: bit 9, " \
        "remote, is 0)" in reply["error"]
    rig.drive.drive.set_local(False)
    rig.enabled()
    rig.drive.drive.set_local(True)
    assert "node 10 (trolley drive): drive in local control" in rig.fault_after(0.1)


def test_a_drive_warning_is_logged_and_counted_without_a_fault(tmp_path):
    rig = _rig(tmp_path)
    metrics = PlantMetrics(rig.gw, "crane7")
    metrics.attach(rig)
    rig.enabled()
    rig.drive.drive.set_warning(True)
    rig.step(3)
    rig.drive.drive.set_warning(False)
    rig.step(3)
    events = [e for e in rig.events if e.kind == "protocol" and "warning" in e.data]
    assert [e.data["warning"] for e in events] == [True, False]
    assert events[0].message.startswith("node 10 (trolley drive): warning (statusword 0x02B7 bit 7")
    assert rig.gw.status(rig.t)["canopen"][str(DRIVE)]["warnings"] == 1
    assert metrics.registry.get_sample_value("cranegw_drive_warnings_total", {"instance": "crane7", "node": "10"}) == 1
    assert rig.state is GatewayState.HOLDING


def test_reset_answers_when_the_drive_confirms_and_clears_the_old_error_code(tmp_path):
    rig = _rig(tmp_path).enabled()
    rig.drive.drive.fail(0x2310)
    rig.fault_after(0.1)
    rig.step(5)
    assert rig.gw.status(rig.t)["canopen"][str(DRIVE)]["error_code"] == 0x2310
    reply = rig.request("reset")
    assert reply["message"].startswith("fault reset sent to node 10 (trolley drive) (cleared once confirmed")
    assert rig.gw.status(rig.t)["fault_reset_pending"] == ["node 10 (trolley drive)"]
    rig.step(5)
    status = rig.gw.status(rig.t)
    assert status["fault_reset_pending"] == [] and status["state"] == "DISABLED"
    assert status["canopen"][str(DRIVE)]["error_code"] is None and "last_emcy" not in status["canopen"][str(DRIVE)]
    rig.enabled()


def test_a_fault_the_drive_cannot_clear_is_said_so(tmp_path):
    rig = _rig(tmp_path, Variant(drive=DriveQuirks(fault_stays=True))).enabled()
    rig.drive.drive.fail(0x4210)
    rig.fault_after(0.1)
    rig.step(5)
    assert rig.request("reset")["message"].startswith("fault reset sent to node 10")
    message = rig.fault_after(1.0)
    assert message.startswith("node 10 (trolley drive): fault reset not confirmed by the statusword within 500 ms "
                              "(still FAULT: 0x603F = 0x4210 excess temperature of the device)"), message


def test_fault_reset_hold_keeps_bit_7_high_for_a_drive_that_needs_it(tmp_path):
    rig = _rig(tmp_path, "reset_held").enabled()
    rig.drive.drive.fail(0x2310)
    rig.fault_after(0.1)
    rig.step(3)
    since = len(rig.sent(0x200 + DRIVE))
    rig.request("reset")
    rig.step(20)
    words = [struct.unpack_from("<H", d)[0] for d in rig.sent(0x200 + DRIVE)[since:]]
    high = [w & 0x80 for w in words]
    first = high.index(0x80)
    assert all(high[first:first + 8])                      # 40 ms at 5 ms
    assert rig.gw.status(rig.t)["state"] == "DISABLED" and rig.gw.fault is None


# ---- python canopen's own master against the independent drive ---------------------------------------------

def test_canopens_own_basenode402_maps_enables_and_moves_the_independent_drive_in_cst(tmp_path):
    # the slaves' PDO rules and state machine checked by another master than ours: python canopen sets up
    # the maps by SDO the CiA 301 way, its BaseNode402 enables the drive, SYNC and RPDO1 from its own tasks
    cfg = slave_config(tmp_path / "eds", VARIANTS["plain"])
    crane = SlaveCrane(cfg, VARIANTS["plain"])
    channel = f"slaves-{uuid.uuid4().hex[:8]}"
    stop = threading.Event()
    with can.Bus(interface="virtual", channel=channel, receive_own_messages=False) as bus:
        thread = threading.Thread(target=serve, args=(crane, bus, cfg.daemon.period_s, stop.is_set), daemon=True)
        thread.start()
        network = canopen.Network()
        network.connect(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            node = BaseNode402(DRIVE, cfg.canopen.trolley_drive.eds)
            network.add_node(node)
            node.nmt.send_command(0x80)
            node.tpdo.read()
            node.rpdo.read()
            for pdo, objects in ((node.rpdo[1], (0x6040, 0x6071)), (node.tpdo[1], (0x6041, 0x6077))):
                pdo.clear()
                for index in objects:
                    pdo.add_variable(index)
                pdo.trans_type = 1
                pdo.enabled = True
            for k in (2, 3, 4):                              # the defaults not used, as an integrator disables them
                node.rpdo[k].enabled = node.tpdo[k].enabled = False
            node.rpdo.save()
            node.tpdo.save()
            assert crane.drive.od.get(0x1600, 2) == 0x60710010 and crane.drive.od.get(0x1A00, 0) == 2
            node.setup_402_state_machine()
            node.nmt.state = "OPERATIONAL"
            network.sync.start(cfg.daemon.period_s)
            node.rpdo[1].start(cfg.daemon.period_s)
            node.state = "OPERATION ENABLED"
            assert node.state == "OPERATION ENABLED"
            node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
            assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
            x0 = crane.model.trolley_position
            node.rpdo[1]["Target torque"].raw = 60          # 60 ‰ of 1 Nm through 10:1 at 90 % on 5 cm: 10.8 N
            deadline = time.monotonic() + 10.0
            while crane.model.trolley_position - x0 < 0.01 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert crane.model.trolley_position - x0 >= 0.01, "the trolley did not move"
            assert node.tpdo[1]["Torque actual value"].raw == 60
            node.rpdo[1]["Target torque"].raw = 0
            node.state = "SWITCH ON DISABLED"
            assert crane.drive.force() == 0.0
        finally:
            network.sync.stop()
            network.disconnect()
            stop.set()
            thread.join(5)


# ---- the installed daemon against the slaves, as processes ----------------------------------------------------

@pytest.mark.slow
def test_cranegw_run_boots_enables_and_moves_the_market_slaves_over_the_hub(tmp_path):
    """`cranegw run` (the installed entry point) and `python -m devtools.canopen_slaves` as processes on a
    cranegw-hub, lockstep on the gateway's SYNC; the log reruns bit for bit."""
    bin_dir = Path(sys.executable).parent
    base, out, sock, logs = tmp_path / "base.yaml", tmp_path / "slaves", tmp_path / "gw.sock", tmp_path / "logs"
    # the slaves' clocks are the SYNCs counted: a heartbeat time that is a whole number of periods
    base.write_text("daemon:\n  period_s: 0.01\ncanopen:\n  heartbeat_ms: 50\n")
    out.mkdir()

    def cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
        return subprocess.run([str(bin_dir / "cranegw"), *args, "--socket", str(sock)], capture_output=True,
                              text=True, timeout=timeout)

    with running_hub() as channel:
        bus = f"remote:{channel}"
        slaves = subprocess.Popen([sys.executable, "-m", "devtools.canopen_slaves", "--bus", bus, "--variant",
                                   "market", "--write-config", str(out), "--config", str(base)], cwd=ROOT,
                                  stderr=subprocess.PIPE, text=True)
        daemon = None
        try:
            deadline = time.monotonic() + 60
            while not (out / "crane.yaml").exists():
                assert time.monotonic() < deadline and slaves.poll() is None, slaves.stderr.read()
                time.sleep(0.1)
            daemon = subprocess.Popen([str(bin_dir / "cranegw"), "run", "--bus", bus, "--tick-source", "lockstep",
                                       "--config", str(out / "crane.yaml"), "--socket", str(sock), "--log-dir",
                                       str(logs)], stderr=subprocess.PIPE, text=True)
            while not sock.exists():
                assert time.monotonic() < deadline and daemon.poll() is None, daemon.stderr.read()
                time.sleep(0.1)
            enable = cli("enable", timeout=90)
            assert enable.returncode == 0, enable.stdout + enable.stderr
            status = json.loads(cli("status", "--json").stdout)
            assert status["trolley_position_m"] == pytest.approx(-8e-6, abs=2e-6)
            move = cli("move", "0.3", "--wait", "--timeout", "120", timeout=150)
            assert move.returncode == 0, move.stdout + move.stderr
            status = json.loads(cli("status", "--json").stdout)
            assert status["state"] == "HOLDING" and set(status["canopen"]) == {"10", "11", "12"}
            assert status["trolley_position_m"] == pytest.approx(0.3, abs=1e-3)
            daemon.send_signal(signal.SIGTERM)
            assert daemon.wait(60) == 0
        finally:
            for proc in (daemon, slaves):
                if proc is not None and proc.poll() is None:
                    proc.terminate()
                    proc.wait(30)
    rerun = subprocess.run([str(bin_dir / "cranegw"), "replay", str(logs), "--rerun"], capture_output=True, text=True,
                           timeout=300)
    assert rerun.returncode == 0 and "0 differ" in rerun.stdout, rerun.stdout + rerun.stderr
