"""Two axes over CANopen (issue 14's CANopen part): the bridge's CiA 402 drive and CiA 406 encoder beside the
trolley's, the CiA 410 lateral slope 0x6020 as θy, one state machine over both drives.

Every supervision row of a bridge node faults here with the message naming the node, and every fault leaves
both drives at zero torque. Deterministic: the gateway and the simulated nodes frame by frame
(`devtools.harness.CanopenRecordingRig`, the nodes stepping on the gateway's SYNC), except the demo tests
at the end, which run the daemon over a virtual bus and the log.
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from cranegw.analysis import replay
from cranegw.cli.demo import run_demo
from cranegw.config import Config, config_to_mapping, load_config, with_overrides
from cranegw.gateway import GatewayState
from cranegw.log.reader import log_files
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.protocol import CanopenProtocol
from devtools.harness import CanopenRecordingRig as Rig
from sim_drive.canopen.cia402 import OE, SOD

ROOT = Path(__file__).resolve().parents[1]
DBC_TWO = load_config(ROOT / "config/two-axis.yaml")
TWO = with_overrides(DBC_TWO, protocol="canopen")      # the built-in canopen section: bridge nodes 4 and 5
SHIPPED = ROOT / "config/canopen-two-axis.yaml"
TARGET = {"trolley": 0.6, "bridge": 0.4}
BRIDGE_DRIVE, BRIDGE_ENCODER = "node 4 (bridge drive)", "node 5 (bridge encoder)"
TROLLEY_RPDO, BRIDGE_RPDO = 0x201, 0x204
TABLE_I = ("xf_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s")


def _rig(cfg: Config = TWO, faults: tuple = ()) -> Rig:
    return Rig(cfg, faults=faults)


def _moving(cfg: Config = TWO) -> Rig:
    return _rig(cfg).moving(TARGET)


def _rpdo(rig: Rig, cob_id: int) -> tuple[int, int]:
    """(controlword, target torque ‰) of the last RPDO1 sent to a drive."""
    return struct.unpack("<Hh", rig.sent(cob_id)[-1])


def _both_at_zero_torque(rig: Rig) -> None:
    """One state machine: whichever node faulted, both drives get zero torque (quick stop, or disable voltage
    once the drive is switched off; no RPDO at all to a drive that is booting again), and neither simulated
    drive applies a force."""
    since = rig.t
    rig.run(0.05)
    assert rig.state is GatewayState.FAULT
    for node_id, cob_id in ((1, TROLLEY_RPDO), (4, BRIDGE_RPDO)):
        rpdos = [struct.unpack("<Hh", bytes(m.data)) for t, m in rig.tx if m.arbitration_id == cob_id and t >= since]
        if not rpdos:
            assert not rig.gw.protocol.nodes[node_id].started, node_id
        assert all(torque == 0 and controlword in (0x0002, 0x0000) for controlword, torque in rpdos), (node_id, rpdos)
    assert rig.drive.forces == (0.0, 0.0)
    assert rig.records[-1]["force_n"] == 0.0 and rig.records[-1]["bridge_force_n"] == 0.0


# ---- the nodes, the config ------------------------------------------------------------------------------

def test_a_two_axis_crane_on_canopen_has_the_bridge_drive_and_encoder_at_the_documented_node_ids():
    protocol = CanopenProtocol(TWO)
    assert [(s.node_id, s.role, s.axis) for s in protocol.specs] == [
        (1, "drive", "trolley"), (2, "encoder", "trolley"), (4, "drive", "bridge"), (5, "encoder", "bridge"),
        (3, "inclinometer", None)]
    labels = {spec.name: spec.label for spec in protocol.inputs}
    assert labels == {
        "status": "node 1 (trolley drive) status", "drive_heartbeat": "node 1 (trolley drive) heartbeat",
        "encoder": "node 2 (trolley encoder)", "encoder_heartbeat": "node 2 (trolley encoder) heartbeat",
        "bridge_status": f"{BRIDGE_DRIVE} status", "bridge_drive_heartbeat": f"{BRIDGE_DRIVE} heartbeat",
        "bridge_encoder": BRIDGE_ENCODER, "bridge_encoder_heartbeat": f"{BRIDGE_ENCODER} heartbeat",
        "swing": "node 3 (swing sensor)", "swing_heartbeat": "node 3 (swing sensor) heartbeat"}
    positions = {spec.axis: spec.name for spec in protocol.inputs if spec.kind == "position"}
    assert positions == {"trolley": "encoder", "bridge": "bridge_encoder"}
    swing = next(spec for spec in protocol.inputs if spec.kind == "swing")
    assert swing.quantities == ("swing_angle_rad", "swing_angle_y_rad")
    [sensor_tpdo] = protocol.specs[-1].tpdos
    assert [e.mapping for e in sensor_tpdo.entries] == [0x60100010, 0x60200010]    # slope long16, lateral16
    # a one-axis crane keeps its three nodes and the one slope
    assert [s.node_id for s in CanopenProtocol(with_overrides(Config(), protocol="canopen")).specs] == [1, 2, 3]


def test_config_canopen_two_axis_is_the_two_axis_crane_over_the_default_nodes_on_can0():
    shipped = load_config(SHIPPED)
    assert CanopenProtocol.config_problems(shipped) == []
    assert (shipped.protocol, shipped.bus.interface, shipped.daemon.tick_source) == ("canopen", "socketcan", "sync")
    crane_keys = ("crane", "axes", "planner", "controller", "limits", "sim", "frames")
    ours, theirs = config_to_mapping(shipped), config_to_mapping(DBC_TWO)
    assert {k: ours[k] for k in crane_keys} == {k: theirs[k] for k in crane_keys}
    assert {**ours["daemon"], "tick_source": None} == {**theirs["daemon"], "tick_source": None}
    for section in ("trolley_drive", "trolley_encoder", "bridge_drive", "bridge_encoder", "swing_sensor"):
        node, built_in = getattr(shipped.canopen, section), getattr(Config().canopen, section)
        assert Path(node.eds).read_bytes() == Path(built_in.eds).read_bytes()
        assert {k: v for k, v in vars(node).items() if k != "eds"} == \
               {k: v for k, v in vars(built_in).items() if k != "eds"}, section


def test_a_bridge_node_id_that_clashes_is_refused():
    clash = with_overrides(TWO, canopen={"bridge_encoder.node_id": 3})
    assert any("node ID 3 is used twice" in p for p in CanopenProtocol.config_problems(clash))


def test_both_drives_are_booted_in_cst_with_their_own_force_limit_and_the_sensor_maps_both_slopes():
    rig = _rig().booted()
    nmt = rig.sent(co.NMT_ID)
    assert all(bytes((0x82, n)) in nmt and bytes((0x01, n)) in nmt for n in (1, 2, 3, 4, 5))
    for node_id, max_torque in ((1, 3000), (4, 10000)):        # 60 N and axes.bridge's 200 N of 20 N rated
        writes = {(d[2] << 8 | d[1], d[3]): int.from_bytes(d[4:8], "little") for d in rig.sent(0x600 + node_id)
                  if d[0] & 0xE0 == 0x20}
        assert writes[(0x6060, 0)] == 10 and writes[(0x6072, 0)] == max_torque, node_id
        assert writes[(0x1016, 1)] == 127 << 16 | 75 and writes[(0x1017, 0)] == 50
    sensor_writes = {(d[2] << 8 | d[1], d[3]): int.from_bytes(d[4:8], "little") for d in rig.sent(0x603)
                     if d[0] & 0xE0 == 0x20}
    assert (sensor_writes[(0x1A00, 1)], sensor_writes[(0x1A00, 2)], sensor_writes[(0x1A00, 0)]) == \
        (0x60100010, 0x60200010, 2)
    assert all(node.operational for node in rig.gw.protocol.nodes.values())
    assert len(rig.got(0x183)[-1]) == 4                          # θ and θy in one TPDO


def test_the_lateral_slope_is_the_swing_in_y_in_hundredths_of_a_degree():
    rig = _rig(with_overrides(TWO, sim={"initial_swing_deg": 1.0, "initial_swing_y_deg": -2.0})).booted()
    sensor = rig.drive.nodes[3]
    values = rig.gw.inputs["swing"].values
    for key, angle in (("swing_angle_rad", sensor.angles_rad[0]), ("swing_angle_y_rad", sensor.angles_rad[1])):
        assert values[key] == pytest.approx(math.radians(round(math.degrees(angle) * 100) / 100), abs=1e-12)
    # the payload swings in both directions in phase: θy at its −2° swings out when θ is at its 1°
    assert rig.run_until(lambda: rig.gw.inputs["swing"].values["swing_angle_y_rad"] < math.radians(-1.95), 2.0)
    assert rig.gw.inputs["swing"].values["swing_angle_rad"] > math.radians(0.95)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    record, values = rig.records[-1], rig.gw.inputs["swing"].values
    assert (record["swing_angle_rad"], record["bridge_swing_angle_rad"]) == (values["swing_angle_rad"],
                                                                             values["swing_angle_y_rad"])


# ---- one state machine over both drives ---------------------------------------------------------------

def test_enabling_waits_for_both_drives_and_a_bridge_step_not_confirmed_faults_naming_the_bridge_drive():
    rig = _rig(with_overrides(TWO, canopen={"state_timeout_s": 0.1})).booted()
    bridge = rig.drive.drives["bridge"].device
    bridge.evaluate = lambda controlword: None              # the bridge drive takes no transition
    assert rig.request("enable")["ok"]
    rig.run(0.05)
    assert rig.drive.drives["trolley"].device.state == OE and bridge.state == SOD
    assert rig.state is GatewayState.ENABLING               # the trolley's confirmation alone is not enough
    assert _rpdo(rig, TROLLEY_RPDO) == (0x000F, 0) and _rpdo(rig, BRIDGE_RPDO)[1] == 0
    message = rig.fault_after(0.2)
    assert message.startswith(f"{BRIDGE_DRIVE}: controlword 0x0006 not confirmed by the statusword within 100 ms "
                              "(still SWITCH ON DISABLED"), message
    _both_at_zero_torque(rig)


def test_both_drives_enabled_the_crane_moves_to_the_target_in_the_plane():
    rig = _moving()
    assert rig.drive.drives["trolley"].device.state == OE and rig.drive.drives["bridge"].device.state == OE
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 15.0), rig.gw.fault
    assert rig.gw.inputs["encoder"].values["position_m"] == pytest.approx(0.6, abs=1e-3)
    assert rig.gw.inputs["bridge_encoder"].values["position_m"] == pytest.approx(0.4, abs=1e-3)
    assert rig.drive.model.positions == pytest.approx([0.6, 0.4], abs=1e-3)
    status = rig.request("status")
    assert set(status["canopen"]) == {"1", "2", "3", "4", "5"} and status["canopen"]["4"]["cia402"] == OE


# ---- every supervision row of a bridge node faults naming the node --------------------------------------

@pytest.mark.parametrize("role, node", [("bridge_drive_heartbeat", BRIDGE_DRIVE),
                                        ("bridge_encoder_heartbeat", BRIDGE_ENCODER)])
def test_heartbeat_loss_of_a_bridge_node_faults(role, node):
    rig = _moving()
    rig.inject("stop", role=role)
    message = rig.fault_after(0.2)
    assert message.startswith(f"{node} heartbeat: none for") and "(deadline 75.0 ms)" in message, message
    _both_at_zero_torque(rig)


@pytest.mark.parametrize("node, code, text", [(4, 0x2310, f"{BRIDGE_DRIVE}: EMCY 0x2310 continuous over-current"),
                                              (5, 0x7300, f"{BRIDGE_ENCODER}: EMCY 0x7300 sensor")])
def test_an_emcy_of_a_bridge_node_faults(node, code, text):
    rig = _moving()
    rig.inject("emcy", node=node, code=code)
    assert rig.fault_after(0.05).startswith(text)
    _both_at_zero_torque(rig)


@pytest.mark.parametrize("node, label", [(4, BRIDGE_DRIVE), (5, BRIDGE_ENCODER)])
def test_a_boot_up_message_of_a_bridge_node_mid_run_faults_and_it_is_booted_again(node, label):
    rig = _moving()
    rig.inject("reboot", node=node)
    assert rig.fault_after(0.05) == f"{label}: boot-up message mid-run (NMT state change: the node restarted)"
    _both_at_zero_torque(rig)
    assert rig.run_until(lambda: rig.gw.protocol.nodes[node].operational, 1.0)
    rig.run(0.3)
    assert rig.request("reset")["ok"] and rig.run_until(lambda: rig.state is GatewayState.DISABLED, 0.5)
    assert rig.request("enable")["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 0.5), rig.gw.fault


@pytest.mark.parametrize("node, label", [(4, BRIDGE_DRIVE), (5, BRIDGE_ENCODER)])
def test_an_nmt_state_change_of_a_bridge_node_faults(node, label):
    # its TPDOs stop at once, its heartbeat comes every 50 ms: let the heartbeat be what tells (the TPDO check
    # and the freshness of its inputs would fault first)
    rig = _moving(with_overrides(TWO, canopen={"tpdo_missing_fault_after": 100},
                                 daemon={"encoder_timeout_periods": 30}))
    rig.inject("preop", node=node)
    assert rig.fault_after(0.1) == f"{label}: NMT state change to PRE-OPERATIONAL (expected OPERATIONAL)"
    _both_at_zero_torque(rig)


@pytest.mark.parametrize("role, node, tpdo", [("bridge_status", BRIDGE_DRIVE, "TPDO1 (0x184)"),
                                              ("bridge_drive_position", BRIDGE_DRIVE, "TPDO2 (0x284)"),
                                              ("bridge_encoder", BRIDGE_ENCODER, "TPDO1 (0x185)")])
def test_a_tpdo_of_a_bridge_node_missing_after_sync_faults_within_one_tick(role, node, tpdo):
    rig = _moving()
    rig.inject("drop", role=role, count=1)
    tick = len(rig.records)
    assert rig.fault_after(0.05) == f"{node}: {tpdo} missing after SYNC (1 in a row; " \
                                    "canopen.tpdo_missing_fault_after = 1)"
    assert rig.records[tick]["state"] == "FAULT" and rig.records[tick]["bridge_force_n"] == 0.0
    _both_at_zero_torque(rig)


@pytest.mark.parametrize("fault, keys, expected", [
    ("sdo_abort", {"node": 4, "index": 0x6060}, f"{BRIDGE_DRIVE}: boot refused: SDO abort 0x06090030 (Value range "
                                                 "of parameter exceeded) on write 0x6060:00"),
    ("sdo_abort", {"node": 5, "index": 0x1000, "code": 0x06020000},
     f"{BRIDGE_ENCODER}: boot refused: SDO abort 0x06020000 (Object does not exist) on read 0x1000:00"),
    ("device_type", {"node": 4, "value": 0x00080196}, f"{BRIDGE_DRIVE}: boot refused: wrong device type 0x00080196 "
                                                      "(profile 406), expected 0x00020192 (profile 402"),
    ("device_type", {"node": 5, "value": 0x00020192}, f"{BRIDGE_ENCODER}: boot refused: wrong device type "
                                                      "0x00020192 (profile 402), expected 0x00080196 (profile 406"),
    ("pdo_map", {"node": 4}, f"{BRIDGE_DRIVE}: boot refused: TPDO1 (0x184) mapping 0x1A00:00 (number of objects) "
                             "is 1, expected 2"),
    ("pdo_map", {"node": 5}, f"{BRIDGE_ENCODER}: boot refused: TPDO1 (0x185) mapping 0x1A00:01 is 0x60040010, "
                             "expected 0x60040020"),
    ("pdo_map", {"node": 3}, "node 3 (swing sensor): boot refused: TPDO1 (0x183) mapping 0x1A00:00 (number of "
                             "objects) is 1, expected 2"),
])
def test_a_boot_failure_of_a_bridge_node_refuses_to_start_naming_it(fault, keys, expected):
    rig = _rig(faults=((fault, keys),))
    message = rig.fault_after(1.0)
    assert message.startswith(expected), message
    assert bytes((0x01, keys["node"])) not in rig.sent(co.NMT_ID)        # never started
    assert not rig.request("enable")["ok"]
    rig.run(0.3)
    assert not rig.request("reset")["ok"] and "boot refused" in rig.gw.protocol.not_ready()
    assert [struct.unpack("<Hh", d)[1] for d in rig.sent(TROLLEY_RPDO)] == [0] * len(rig.sent(TROLLEY_RPDO))


def test_a_silent_bridge_encoder_is_awaited_after_its_retries_and_enable_names_it():
    rig = _rig(with_overrides(TWO, canopen={"bridge_encoder.boot_timeout_s": 0.1, "bridge_encoder.boot_retries": 0}),
               faults=(("stop", {"role": "bridge_encoder_heartbeat"}),))
    rig.run(0.5)
    assert rig.state is GatewayState.DISABLED and rig.gw.fault is None
    reply = rig.request("enable")
    assert not reply["ok"] and f"{BRIDGE_ENCODER} is booting (not booted: no boot-up within 100 ms after 1 NMT " \
        "reset communication" in reply["error"], reply


def test_a_bridge_drive_fault_reports_its_603f_and_reset_sends_the_edge_to_it():
    rig = _moving()
    rig.inject("emcy", node=4, code=0x2310)
    rig.fault_after(0.1)
    rig.run(0.1)
    assert rig.gw.inputs["bridge_status"].values["fault"] == "0x603F = 0x2310 continuous over-current"
    assert rig.gw.status(rig.t)["canopen"]["4"]["error_code"] == 0x2310
    _both_at_zero_torque(rig)
    before = len(rig.sent(BRIDGE_RPDO))
    assert rig.request("reset")["ok"]
    rig.run(0.1)
    controlwords = [struct.unpack_from("<H", d)[0] for d in rig.sent(BRIDGE_RPDO)[before - 1:]]
    assert [c for i, c in enumerate(controlwords) if i == 0 or c != controlwords[i - 1]][:3] == [0x0000, 0x0080, 0]
    assert rig.state is GatewayState.DISABLED and rig.drive.drives["bridge"].device.state == SOD
    assert rig.request("enable")["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 0.5), rig.gw.fault


def test_the_bridge_drive_leaving_operation_enabled_by_itself_faults():
    rig = _moving()
    rig.drive.drives["bridge"].device.disable_voltage()
    assert rig.fault_after(0.1) == f"{BRIDGE_DRIVE} status: the drive left ENABLED (SWITCH ON DISABLED, statusword " \
                                   "0x0240)"
    _both_at_zero_torque(rig)


def test_commands_lost_at_the_bridge_drive_trip_its_rpdo_watchdog():
    rig = _moving()
    take = rig.drive.on_frame
    rig.drive.on_frame = lambda now, i, data, ext=False: False if i == BRIDGE_RPDO else take(now, i, data, ext)
    message = rig.fault_after(0.1)
    assert message.startswith(f"{BRIDGE_DRIVE}: EMCY 0x8250 RPDO timeout"), message
    _both_at_zero_torque(rig)


def test_the_gateway_heartbeat_lost_at_the_bridge_drive_quick_stops_it_too():
    rig = _moving()
    rig.block_heartbeat = True
    assert "EMCY 0x8130 heartbeat or life-guard error" in rig.fault_after(0.3)
    rig.run(0.05)
    assert [struct.unpack_from("<H", d)[0] for d in rig.got(co.EMCY_BASE + 4)] == [0x8130]   # its own EMCY
    assert rig.drive.drives["bridge"].device.state == SOD
    _both_at_zero_torque(rig)


def test_another_node_sending_the_bridge_rpdo_is_a_masquerade():
    rig = _moving()
    assert rig.gw.on_frame(rig.t, BRIDGE_RPDO, bytes(4)) == "masquerade"
    assert rig.gw.fault.startswith(f"masquerade: a frame with the ID 0x204 of the RPDO of {BRIDGE_DRIVE}")
    _both_at_zero_torque(rig)


# ---- the demo over the bus, its log, beside the DBC path ------------------------------------------------

@pytest.mark.slow
def test_the_two_axis_canopen_demo_settles_both_axes_within_1_mm_and_a_rerun_of_its_log_is_bit_for_bit(tmp_path):
    out = subprocess.run([sys.executable, "-m", "cranegw", "demo", "--config", str(SHIPPED), "--target", "0.6",
                          "0.4", "--json", "--log-dir", str(tmp_path)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    result = json.loads(out.stdout)
    assert result["target_m"] == [0.6, 0.4] and set(result["axes"]) == {"trolley", "bridge"}
    assert all(abs(axis["final_error_m"]) <= 1e-3 for axis in result["axes"].values())
    assert result["residual_swing_deg"] < 0.5
    files = log_files([tmp_path])
    assert replay.config_of(files).protocol == "canopen"
    rerun = replay.rerun(files, replay.config_of(files))
    assert rerun.ticks > 2000 and rerun.differing == 0, rerun.first_difference


@pytest.mark.slow
def test_the_two_axis_canopen_demo_reproduces_the_dbc_two_axis_demos_indices_within_5_percent():
    dbc = asyncio.run(run_demo(DBC_TWO, (0.6, 0.4))).metrics.as_dict()
    canopen = asyncio.run(run_demo(load_config(SHIPPED), (0.6, 0.4))).metrics.as_dict()
    for axis in ("trolley", "bridge"):
        for key in TABLE_I:                                       # Table I's columns, per axis
            assert canopen["axes"][axis][key] == pytest.approx(dbc["axes"][axis][key], rel=0.05), (axis, key)
    for key in ("theta_max_deg", "ts_s", "tsp_s", "tst_s"):       # the planar ones
        assert canopen[key] == pytest.approx(dbc[key], rel=0.05), key
    # the final errors, the residual swing and the path deviation are a few sensor steps (10 µm, 0.01°)
    assert canopen["path_deviation_max_m"] == pytest.approx(dbc["path_deviation_max_m"], abs=2e-5)
    assert abs(canopen["residual_swing_deg"] - dbc["residual_swing_deg"]) <= 0.02
