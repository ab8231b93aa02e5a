"""The CANopen protocol on the pure cores: the gateway and the simulated CANopen nodes wired frame by frame.

Every supervision row of issue 13 has a test here that makes it fault, with the message naming the node;
the boot, the CiA 402 handshake, quick stop and fault reset are checked frame by frame. Deterministic: time
is passed in (`devtools.harness.CanopenRig`, lockstep semantics: the nodes step on the gateway's SYNC).
"""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest

from cranegw.config import Config, ConfigError, config_from_mapping, with_overrides
from cranegw.gateway import GatewayState
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.boot import SDO, BootFailure, NodeBoot, Step
from cranegw.protocol.canopen.nodes import DriveScaling, NodeError, interpolation_period
from cranegw.protocol.canopen.protocol import CanopenProtocol
from cranegw.protocol.canopen.sdo import SdoFailure, SdoRequest
from devtools.harness import CanopenRecordingRig as Rig
from sim_drive.canopen.cia402 import OE, QSA, SOD, Cia402

PERIOD = 0.005
CANOPEN = with_overrides(Config(), protocol="canopen")


def _controlwords(rig: Rig) -> list[int]:
    return [struct.unpack_from("<H", data)[0] for data in rig.sent(0x201)]


def _changes(values: list) -> list:
    return [v for i, v in enumerate(values) if i == 0 or v != values[i - 1]]


# ---- configuration, scaling, SDO ------------------------------------------------------------------------

def test_protocol_canopen_has_the_documented_node_ids_and_the_shipped_eds_files():
    cfg = config_from_mapping({"protocol": "canopen"})
    assert (cfg.canopen.trolley_drive.node_id, cfg.canopen.trolley_encoder.node_id,
            cfg.canopen.swing_sensor.node_id) == (1, 2, 3)
    assert CanopenProtocol.config_problems(cfg) == []
    protocol = CanopenProtocol(cfg)
    assert [(s.node_id, s.role) for s in protocol.specs] == [(1, "drive"), (2, "encoder"), (3, "inclinometer")]
    assert {spec.name for spec in protocol.inputs} == {"encoder", "swing", "status", "drive_heartbeat",
                                                       "encoder_heartbeat", "swing_heartbeat"}


def test_config_problems_name_the_key_and_what_is_wrong(tmp_path):
    assert any("no such file" in p for p in CanopenProtocol.config_problems(
        with_overrides(CANOPEN, canopen={"trolley_encoder.eds": str(tmp_path / "missing.eds")})))
    assert any("used twice" in p for p in CanopenProtocol.config_problems(
        with_overrides(CANOPEN, canopen={"swing_sensor.node_id": 1})))
    drive_eds = with_overrides(CANOPEN, canopen={"trolley_encoder.eds": CANOPEN.canopen.trolley_drive.eds})
    assert any("has no object 0x6004:00" in p for p in CanopenProtocol.config_problems(drive_eds))
    eds = tmp_path / "encoder.eds"
    eds.write_text(Path(CANOPEN.canopen.trolley_encoder.eds).read_text().replace("0x00080196", "0x00020192"))
    wrong_profile = with_overrides(CANOPEN, canopen={"trolley_encoder.eds": str(eds)})
    assert any("a CiA 406 encoder has profile 406" in p for p in CanopenProtocol.config_problems(wrong_profile))
    sync_on_virtual = with_overrides(CANOPEN, daemon={"tick_source": "sync"})
    assert any("broadcast manager" in p for p in CanopenProtocol.config_problems(sync_on_virtual))
    with pytest.raises(ConfigError, match="node_id"):
        with_overrides(CANOPEN, canopen={"trolley_drive.node_id": 128})
    with pytest.raises(NodeError, match="used twice"):
        CanopenProtocol(with_overrides(CANOPEN, canopen={"master_node_id": 2}))


def test_interpolation_period_is_the_period_in_the_coarsest_exact_unit():
    assert interpolation_period(0.005) == (5, -3)
    assert interpolation_period(0.0025) == (25, -4)
    with pytest.raises(NodeError, match="0x60C2"):
        interpolation_period(0.3)


def test_force_to_torque_linear_and_rotary_and_the_clamps():
    linear = CANOPEN.canopen.trolley_drive
    s = DriveScaling.of(linear, 20000)                        # 20 N rated force, in mN
    assert s.permille(10.0) == pytest.approx(500.0) and s.force_n(500) == pytest.approx(10.0)
    assert s.max_torque_permille(linear, 60.0) == 3000        # the force limit, rounded up to a whole ‰
    rotary = with_overrides(CANOPEN, canopen={"trolley_drive.motor": "rotary", "trolley_drive.radius_m": 0.1,
                                              "trolley_drive.gear_ratio": 10.0, "trolley_drive.efficiency": 0.8})
    r = DriveScaling.of(rotary.canopen.trolley_drive, 2000)  # 2 Nm rated torque, in mNm
    # 40 N on a 0.1 m wheel behind a 10:1 gear of 80 %: T = 40 · 0.1 / (10 · 0.8) = 0.5 Nm = 250 ‰ of 2 Nm
    assert r.permille(40.0) == pytest.approx(250.0)
    capped = with_overrides(CANOPEN, canopen={"trolley_drive.max_torque_permille": 200})   # 4 N
    rig = Rig(capped).moving(after_s=4.0)
    commands = [struct.unpack("<Hh", d)[1] for d in rig.sent(0x201)]
    assert max(abs(c) for c in commands) == 200
    assert any(abs(r["force_n"]) > 4.5 for r in rig.records)   # the law asked for more than 0x6072 allows
    limited = Rig(with_overrides(CANOPEN, controller={"force_limit_n": 3.0})).moving(after_s=4.0)
    assert max(abs(struct.unpack("<Hh", d)[1]) for d in limited.sent(0x201)) == 150   # 3 N of 20 N


def test_position_and_velocity_increments_scale_to_metres():
    rig = Rig().moving(after_s=4.0)
    drive = rig.gw.protocol.drives[1]
    assert 0.05 < drive.position_m < 0.6 and drive.velocity_m_s > 0.05
    # sampled at the same SYNC: the drive's 0x6064 and the encoder's 0x6004, both in 10 µm increments
    assert drive.position_m == pytest.approx(rig.gw.inputs["encoder"].values["position_m"], abs=1.5e-5)
    assert drive.velocity_m_s == pytest.approx(rig.records[-1]["trolley_velocity_m_s"], abs=0.01)


def test_the_sdo_client_encodes_expedited_transfers_and_classifies_replies():
    od_var = CanopenProtocol(CANOPEN).specs[0].variable(co.MODES_OF_OPERATION)
    write = SdoRequest(od_var, 10)
    assert write.frame() == bytes([0x2F, 0x60, 0x60, 0x00, 10, 0, 0, 0])
    assert write.answer(bytes([0x60, 0x60, 0x60, 0, 0, 0, 0, 0])) is None
    read = SdoRequest(od_var)
    assert read.frame() == bytes([0x40, 0x60, 0x60, 0, 0, 0, 0, 0])
    assert read.answer(bytes([0x4F, 0x60, 0x60, 0, 0xF6, 0, 0, 0])) == -10    # I8 from the EDS's data type
    with pytest.raises(SdoFailure, match="0x06090030") as caught:
        write.answer(bytes([0x80, 0x60, 0x60, 0]) + (0x06090030).to_bytes(4, "little"))
    assert caught.value.abort_code == 0x06090030
    with pytest.raises(SdoFailure, match="not for the request"):
        read.answer(bytes([0x4F, 0x61, 0x60, 0, 1, 0, 0, 0]))


# ---- boot ---------------------------------------------------------------------------------------------

def test_boot_resets_checks_configures_sets_and_starts_every_node_then_the_pdos_flow():
    rig = Rig().booted()
    nmt = rig.sent(co.NMT_ID)
    assert [bytes((0x82, n)) for n in (1, 2, 3)] == nmt[:3]          # reset communication, each node
    assert all(bytes((0x01, n)) in nmt for n in (1, 2, 3))            # NMT start, each node
    writes = {(d[2] << 8 | d[1], d[3]): int.from_bytes(d[4:8], "little") for d in rig.sent(0x601)
              if d[0] & 0xE0 == 0x20}
    assert writes[(0x6060, 0)] == 10                                   # CST
    assert (writes[(0x60C2, 1)], writes[(0x60C2, 2)] & 0xFF) == (5, 0xFD)   # 5 × 10^-3 s
    assert writes[(0x1017, 0)] == 50
    assert writes[(0x1016, 1)] == 127 << 16 | 75                       # consumer of the gateway's heartbeat
    assert (writes[(0x6007, 0)], writes[(0x605A, 0)], writes[(0x6072, 0)]) == (3, 2, 3000)
    assert writes[(0x1600, 1)] == 0x60400010 and writes[(0x1A01, 2)] == 0x606C0020
    assert all(node.operational for node in rig.gw.protocol.nodes.values())
    syncs = [t for t, m in rig.tx if m.arbitration_id == co.SYNC_ID]
    assert syncs == [pytest.approx(k * PERIOD) for k in range(len(syncs))]   # SYNC every period, from the start
    assert [e.message for e in rig.events if e.kind == "protocol" and "operational" in e.message]


def test_enable_is_refused_while_booting_with_the_step_named():
    rig = Rig()
    rig.step(3)
    reply = rig.request("enable")
    assert not reply["ok"] and "booting" in reply["error"] and "node 1 (trolley drive)" in reply["error"]


def test_check_mode_reads_the_pdo_maps_without_writing_them():
    rig = Rig(with_overrides(CANOPEN, canopen={"pdo_setup": "check"})).booted()
    assert not [d for d in rig.sent(0x601) if d[0] & 0xE0 == 0x20 and d[2] in (0x14, 0x16, 0x18, 0x1A)]
    assert rig.request("enable")["ok"]


@pytest.mark.parametrize("fault, keys, expected", [
    ("sdo_abort", {"node": 1, "index": 0x6060}, "node 1 (trolley drive): boot refused: SDO abort 0x06090030 "
                                                 "(Value range of parameter exceeded) on write 0x6060:00"),
    ("sdo_abort", {"node": 2, "index": 0x1000, "code": 0x06020000},
     "node 2 (trolley encoder): boot refused: SDO abort 0x06020000 (Object does not exist) on read 0x1000:00"),
    ("device_type", {"node": 2, "value": 0x00020192}, "node 2 (trolley encoder): boot refused: wrong device type "
                                                      "0x00020192 (profile 402), expected 0x00080196 (profile 406"),
    ("pdo_map", {"node": 3}, "node 3 (swing sensor): boot refused: TPDO1 (0x183) mapping 0x1A00:01 is 0x60100008, "
                             "expected 0x60100010"),
])
def test_a_boot_failure_refuses_to_start_with_the_node_index_and_code(fault, keys, expected):
    rig = Rig(faults=((fault, keys),))
    message = rig.fault_after(1.0)
    assert message.startswith(expected), message
    failed = keys["node"]
    assert bytes((0x01, failed)) not in rig.sent(co.NMT_ID)          # never started
    reply = rig.request("enable")
    assert not reply["ok"]
    rig.run(0.5)
    reply = rig.request("reset")
    assert not reply["ok"] and "boot refused" in rig.gw.protocol.not_ready()


def test_a_pdo_mapping_that_does_not_match_refuses_to_start_in_check_mode_too():
    rig = Rig(with_overrides(CANOPEN, canopen={"pdo_setup": "check"}), faults=(("pdo_map", {"node": 2}),))
    assert "node 2 (trolley encoder): boot refused: TPDO1 (0x182) mapping 0x1A00:01 is 0x60040010, expected " \
           "0x60040020" in rig.fault_after()


def test_a_silent_node_is_reset_again_then_awaited_without_a_fault_and_enable_says_why():
    cfg = with_overrides(CANOPEN, canopen={"boot_timeout_s": 0.1, "boot_retries": 1})
    rig = Rig(cfg, faults=(("stop", {"role": "swing_heartbeat"}),))   # its boot-up is on the heartbeat ID
    rig.run(0.5)
    assert rig.state is GatewayState.DISABLED and rig.gw.fault is None
    assert rig.sent(co.NMT_ID).count(bytes((0x82, 3))) == 2           # reset communication, once more
    notes = [e.message for e in rig.events if e.kind == "protocol" and "node 3" in e.message]
    assert any("no boot-up within 100 ms: NMT reset communication again (try 2 of 2)" in n for n in notes), notes
    reply = rig.request("enable")
    assert not reply["ok"] and "node 3 (swing sensor) is booting (not booted: no boot-up within 100 ms after 2 " \
        "NMT reset communication; waiting for its boot-up message)" in reply["error"], reply


@pytest.mark.parametrize("delay_s", [0.11, 0.13, 0.15, 0.17, 0.19])
def test_boot_ups_late_and_answered_twice_boot_every_node_though_a_reply_of_the_first_boot_comes_late(delay_s):
    """Every node answers late (CI's loaded hub), so the reset goes out again; the second boot-up begins the
    boot again while the first boot's read of 0x1000 is in flight, and its reply reaches the next request."""
    cfg = with_overrides(CANOPEN, canopen={"boot_timeout_s": 0.1, "boot_retries": 1, "sdo_timeout_s": 0.5})
    rig = Rig(cfg, faults=(("delay", {"delay": delay_s, "duration": 0.3}),))
    rig.booted()
    for node in (1, 2, 3):
        assert rig.sent(co.NMT_ID).count(bytes((0x82, node))) == 2
        assert [d for d in rig.sent(0x600 + node) if d[:4] == bytes((0x40, 0x00, 0x10, 0x00))][1:], node
    assert rig.gw.fault is None and rig.request("enable")["ok"]


def test_a_reply_for_another_object_is_no_answer_and_is_named_when_the_answer_never_comes():
    node = CanopenProtocol(CANOPEN).specs[0]
    read = SdoRequest(node.variable(co.MODES_OF_OPERATION))
    assert read.answers(bytes([0x4F, 0x60, 0x60, 0, 1, 0, 0, 0]))
    assert read.answers(bytes([0x80, 0x60, 0x60, 0]) + (0x06090030).to_bytes(4, "little"))
    assert not read.answers(bytes([0x43, 0x00, 0x10, 0, 0x92, 0x01, 0x02, 0x00]))
    boot = NodeBoot([Step(SDO, "mode", request=lambda: read)], sdo_timeout_s=0.1, wait_timeout_s=0.1)
    assert boot.next_request(0.0) == (SDO, read.frame())
    boot.answer(bytes([0x43, 0x00, 0x10, 0, 0x92, 0x01, 0x02, 0x00]), 0.01)
    assert boot.waiting and boot.failure is None
    with pytest.raises(BootFailure, match=r"no answer within 100 ms to read 0x6060:00 .* \(only a reply for "
                                          r"0x1000:00, to an earlier request\)"):
        boot.overdue(0.2)


# ---- the CiA 402 state machine -------------------------------------------------------------------------

def test_enabling_runs_shutdown_switch_on_enable_operation_each_confirmed_by_the_statusword():
    rig = Rig().booted()
    before = len(rig.sent(0x201))
    assert rig.request("enable")["message"].startswith("enabling")
    assert rig.state is GatewayState.ENABLING
    assert not rig.request("move", 0.3)["ok"]
    rig.run_until(lambda: rig.state is GatewayState.HOLDING, 0.5)
    sent = _changes(_controlwords(rig)[before - 1:])
    assert sent == [0x0000, 0x0006, 0x0007, 0x000F]
    states = [r["state"] for r in rig.records]
    assert states.count("ENABLING") == 3          # one tick per step: each waits for the statusword
    assert rig.drive.drive.device.state == OE
    enabling = [r for r in rig.records if r["state"] == "ENABLING"]
    assert all(r["force_n"] == 0.0 for r in enabling)


def test_an_enable_step_not_confirmed_within_its_timeout_faults():
    rig = Rig(with_overrides(CANOPEN, canopen={"state_timeout_s": 0.05})).booted()
    rig.inject("mute", duration=1.0)              # the drive takes no RPDO: no transition
    assert rig.request("enable")["ok"]
    message = rig.fault_after(0.5)
    assert message.startswith("node 1 (trolley drive): controlword 0x0006 not confirmed by the statusword within "
                              "50 ms (still SWITCH ON DISABLED")


def test_disable_sends_disable_voltage_and_the_drive_is_switch_on_disabled():
    rig = Rig().enabled()
    assert rig.request("disable")["ok"]
    rig.run(0.05)
    assert _controlwords(rig)[-1] == 0x0000 and rig.drive.drive.device.state == SOD
    assert rig.state is GatewayState.DISABLED


def test_estop_quick_stops_and_a_drive_under_605a_2_passes_straight_to_switch_on_disabled():
    rig = Rig().moving()
    rig.request("estop")
    rig.run(0.05)
    assert 0x0002 in _controlwords(rig)[-10:]
    assert rig.drive.drive.device.state == SOD and rig.drive.force == 0.0
    states = _changes([co.drive_state(struct.unpack_from("<H", d)[0]) for d in rig.got(0x181)])
    assert states[-2:] == [OE, SOD]               # never Quick stop active
    assert rig.gw.inputs["status"].values["detail"].startswith("SWITCH ON DISABLED")
    assert rig.state is GatewayState.FAULT


def test_estop_with_605a_6_stays_in_quick_stop_active_at_zero_torque():
    rig = Rig(with_overrides(CANOPEN, canopen={"trolley_drive.quick_stop_option": 6})).moving()
    rig.request("estop")
    rig.run(0.1)
    assert rig.drive.drive.device.state == QSA and rig.drive.force == 0.0
    assert rig.gw.inputs["status"].values["condition"] == "QUICK_STOP"


def test_a_drive_fault_faults_with_the_emcy_code_and_the_603f_text_and_reset_sends_the_edge():
    rig = Rig().moving()
    rig.inject("emcy", node=1, code=0x2310)
    message = rig.fault_after(0.1)
    assert message == "node 1 (trolley drive): EMCY 0x2310 continuous over-current (error register 0x01)"
    rig.run(0.1)
    assert rig.drive.force == 0.0
    notes = [e.message for e in rig.events if e.kind == "protocol"]
    assert "node 1 (trolley drive): 0x603F = 0x2310 continuous over-current" in notes
    assert rig.gw.inputs["status"].values["fault"] == "0x603F = 0x2310 continuous over-current"
    assert rig.gw.status(rig.t)["canopen"]["1"]["error_code"] == 0x2310
    before = len(rig.sent(0x201))
    assert rig.request("reset")["ok"]
    rig.run(0.1)
    after = _changes(_controlwords(rig)[before - 1:])
    assert after[:3] == [0x0000, 0x0080, 0x0000]    # the rising edge of bit 7, then disable voltage
    assert rig.drive.drive.device.state == SOD and rig.state is GatewayState.DISABLED
    assert "fault reset confirmed" in " ".join(e.message for e in rig.events if e.kind == "protocol")
    rig.run(1.0)
    assert rig.state is GatewayState.DISABLED and rig.drive.drive.device.state == SOD   # no enable by itself
    assert rig.request("enable")["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 0.5)


def test_a_fault_reset_the_drive_does_not_confirm_faults_again():
    rig = Rig(with_overrides(CANOPEN, canopen={"state_timeout_s": 0.05})).moving()
    rig.inject("emcy", node=1, code=0x4210)
    rig.fault_after(0.1)
    rig.run(0.05)
    rig.inject("mute", duration=10.0)             # the reset edge never reaches the drive
    assert rig.request("reset")["ok"]
    message = rig.fault_after(0.5)
    assert message.startswith("node 1 (trolley drive): fault reset not confirmed by the statusword within 50 ms "
                              "(still FAULT: 0x603F = 0x4210 excess temperature of the device)")


def test_a_drive_that_leaves_operation_enabled_by_itself_faults():
    rig = Rig().moving()
    rig.drive.drive.device.disable_voltage()        # e.g. safe torque off, or the drive's own quick stop
    message = rig.fault_after(0.1)
    assert message == ("node 1 (trolley drive) status: the drive left ENABLED (SWITCH ON DISABLED, "
                       "statusword 0x0240)")


# ---- supervision rows: each faults, naming the node ----------------------------------------------------

@pytest.mark.parametrize("role, node", [("drive_heartbeat", "node 1 (trolley drive)"),
                                        ("encoder_heartbeat", "node 2 (trolley encoder)"),
                                        ("swing_heartbeat", "node 3 (swing sensor)")])
def test_heartbeat_loss_of_any_node_faults_after_1_5_heartbeat_times(role, node):
    rig = Rig().moving()
    rig.inject("stop", role=role)
    message = rig.fault_after(0.2)
    assert message.startswith(f"{node} heartbeat: none for"), message
    assert "(deadline 75.0 ms)" in message


@pytest.mark.parametrize("node, code, text", [(2, 0x7300, "node 2 (trolley encoder): EMCY 0x7300 sensor"),
                                              (3, 0x5000, "node 3 (swing sensor): EMCY 0x5000 device hardware")])
def test_an_emcy_of_any_node_faults(node, code, text):
    rig = Rig().moving()
    rig.inject("emcy", node=node, code=code)
    assert rig.fault_after(0.05).startswith(text)


def test_a_boot_up_message_mid_run_faults_and_the_node_is_booted_again_but_nothing_moves_until_enable():
    rig = Rig().moving()
    rig.inject("reboot", node=3)
    assert rig.fault_after(0.05) == ("node 3 (swing sensor): boot-up message mid-run (NMT state change: the node "
                                     "restarted)")
    assert rig.run_until(lambda: rig.gw.protocol.nodes[3].operational, 1.0)   # configured and started again
    rig.run(0.5)
    assert rig.request("reset")["ok"]
    rig.run(0.5)
    assert rig.state is GatewayState.DISABLED
    assert rig.request("enable")["ok"]


def test_an_nmt_state_change_in_a_heartbeat_faults():
    # its TPDO stops at once, its heartbeat comes every 50 ms: let the heartbeat be what tells
    rig = Rig(with_overrides(CANOPEN, canopen={"tpdo_missing_fault_after": 100})).moving()
    rig.inject("preop", node=3)
    assert rig.fault_after(0.1) == "node 3 (swing sensor): NMT state change to PRE-OPERATIONAL (expected OPERATIONAL)"


@pytest.mark.parametrize("role, node, tpdo", [("status", "node 1 (trolley drive)", "TPDO1 (0x181)"),
                                              ("drive_position", "node 1 (trolley drive)", "TPDO2 (0x281)"),
                                              ("encoder", "node 2 (trolley encoder)", "TPDO1 (0x182)"),
                                              ("swing", "node 3 (swing sensor)", "TPDO1 (0x183)")])
def test_a_tpdo_missing_after_sync_faults_within_one_tick(role, node, tpdo):
    rig = Rig().moving()
    rig.inject("drop", role=role, count=1)
    tick = len(rig.records)
    message = rig.fault_after(0.05)
    assert message == f"{node}: {tpdo} missing after SYNC (1 in a row; canopen.tpdo_missing_fault_after = 1)"
    # the tick the TPDO was due for: its SYNC's answer did not come before it
    assert rig.records[tick]["state"] == "FAULT" and rig.records[tick]["force_n"] == 0.0


def test_tpdo_missing_fault_after_tolerates_that_many_minus_one():
    rig = Rig(with_overrides(CANOPEN, canopen={"tpdo_missing_fault_after": 3})).moving()
    rig.inject("drop", role="encoder", count=2)
    rig.run(0.2)
    assert rig.state is GatewayState.MOVING
    rig.inject("drop", role="encoder", count=3)
    assert "3 in a row" in rig.fault_after(0.1)


def test_the_gateway_heartbeat_lost_at_the_drive_quick_stops_it_with_emcy_8130():
    rig = Rig().moving()
    rig.block_heartbeat = True
    message = rig.fault_after(0.3)
    assert message.startswith("node 1 (trolley drive): EMCY 0x8130 heartbeat or life-guard error")
    assert rig.drive.drive.device.state == SOD and rig.drive.force == 0.0


def test_commands_lost_at_the_drive_trip_its_rpdo_watchdog():
    rig = Rig().moving()
    rig.inject("mute", duration=1.0)
    message = rig.fault_after(0.1)
    assert message.startswith("node 1 (trolley drive): EMCY 0x8250 RPDO timeout")
    assert rig.drive.force == 0.0


def test_another_node_sending_our_rpdo_is_a_masquerade():
    rig = Rig().moving()
    rig.inject("masquerade")
    assert rig.fault_after(0.05).startswith("masquerade: a frame with the ID 0x201 of the RPDO of node 1")


# ---- the simulated drive on its own --------------------------------------------------------------------

def test_the_simulated_cia402_device_follows_the_state_table():
    device = Cia402()
    for controlword, state in ((0x06, "READY TO SWITCH ON"), (0x07, "SWITCHED ON"), (0x0F, OE), (0x07, "SWITCHED ON"),
                               (0x0F, OE), (0x06, "READY TO SWITCH ON"), (0x00, SOD)):
        device.evaluate(controlword)
        assert device.state == state and co.drive_state(device.statusword) == state
    device.trip()
    device.evaluate(0x80)
    assert device.state == SOD                      # rising edge of bit 7
    device.trip()
    device.evaluate(0x80)
    assert device.state == "FAULT"                  # no edge: bit 7 was already high


def test_frames_are_described_per_node_and_object_for_the_log():
    protocol = CanopenProtocol(CANOPEN)
    tpdo = protocol.describe(0x181, struct.pack("<Hh", 0x0237, -12))
    assert tpdo == {"service": "TPDO1", "node": 1, "objects": [
        {"object": "6041:00", "name": "Statusword", "value": 0x0237},
        {"object": "6077:00", "name": "Torque actual value", "value": -12}]}
    assert protocol.describe(0x000, bytes((0x82, 2))) == {"service": "NMT", "command": "RESET COMMUNICATION",
                                                          "node": 2}
    assert protocol.describe(0x703, b"\x05")["state"] == "OPERATIONAL"
    assert protocol.describe(0x081, bytes((0x10, 0x23, 0x01, 0, 0, 0, 0, 0)))["text"] == "continuous over-current"
    assert protocol.describe(0x601, bytes((0x2F, 0x60, 0x60, 0, 10, 0, 0, 0)))["data"] == 10


def test_swing_angle_in_hundredths_of_a_degree():
    rig = Rig(with_overrides(CANOPEN, sim={"initial_swing_deg": 2.0})).booted()
    assert rig.gw.inputs["swing"].values["swing_angle_rad"] == pytest.approx(math.radians(
        round(math.degrees(rig.drive.nodes[3].angles_rad[0]) * 100) / 100), abs=1e-12)


def test_without_an_encoder_the_axis_position_is_the_drives_position_actual():
    cfg = with_overrides(CANOPEN, canopen={"trolley_encoder.node_id": None})
    rig = Rig(cfg)
    assert [s.node_id for s in rig.gw.protocol.specs] == [1, 3]
    assert rig.gw.inputs["encoder"].spec.label == "node 1 (trolley drive) position actual"
    rig.moving(after_s=1.0)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 15.0), rig.gw.fault
    assert rig.gw.inputs["encoder"].values["position_m"] == pytest.approx(0.6, abs=1e-3)
    assert rig.drive.model.trolley_position == pytest.approx(0.6, abs=1e-3)


def test_a_rotary_drive_gets_the_torque_of_the_force_through_radius_gear_and_efficiency(tmp_path):
    eds = tmp_path / "rotary.eds"     # a small rotary motor: 0.2 Nm rated
    eds.write_text(Path(CANOPEN.canopen.trolley_drive.eds).read_text().replace(
        "ParameterName=Motor rated torque\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=20000",
        "ParameterName=Motor rated torque\nObjectType=0x7\nDataType=0x0007\nAccessType=rw\nDefaultValue=200"))
    cfg = with_overrides(CANOPEN, canopen={"trolley_drive.eds": str(eds), "trolley_drive.motor": "rotary",
                                           "trolley_drive.radius_m": 0.05, "trolley_drive.gear_ratio": 10.0,
                                           "trolley_drive.efficiency": 0.9, "trolley_drive.max_torque_permille": 3000})
    rig = Rig(cfg).moving(after_s=3.0)
    per_n = 1e6 * (0.05 / (10.0 * 0.9)) / 200      # ‰ of 0.2 Nm per N at the trolley
    commanded = rig.records[-1]["force_n"]
    permille = struct.unpack("<Hh", rig.sent(0x201)[-1])[1]
    assert permille == round(commanded * per_n)
    assert rig.drive.force == pytest.approx(permille / per_n)          # the simulated drive turns it back
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 15.0)
    assert rig.drive.model.trolley_position == pytest.approx(0.6, abs=1e-3)


def test_the_shipped_canopen_config_is_the_defaults_on_can0_with_the_broadcast_manager():
    from cranegw.config import load_config

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "canopen.yaml")
    assert CanopenProtocol.config_problems(cfg) == []
    assert (cfg.protocol, cfg.bus.interface, cfg.daemon.tick_source) == ("canopen", "socketcan", "sync")
    for section in ("trolley_drive", "trolley_encoder", "swing_sensor"):
        shipped, built_in = getattr(cfg.canopen, section), getattr(Config().canopen, section)
        assert Path(shipped.eds).read_bytes() == Path(built_in.eds).read_bytes()   # config/canopen → package data
        assert {k: v for k, v in vars(shipped).items() if k != "eds"} == \
               {k: v for k, v in vars(built_in).items() if k != "eds"}
