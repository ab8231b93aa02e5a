"""The hoist over CANopen (issue 15, "hoisting while travelling ... works with both protocols"): the hoist's
CiA 402 drive (node 6) in cyclic synchronous velocity (CSV) or position (CSP), its position actual 0x6064 the
rope length and its torque actual 0x6077 the rope tension, under the gateway's one CiA 402 state machine.

Deterministic: the gateway and the simulated nodes frame by frame (`devtools.harness.CanopenRecordingRig`, the
nodes stepping on the gateway's SYNC), except the demo test at the end, which runs the command line over a
virtual bus and the log (tests/test_hoist_can.py holds the DBC twins of these tests).
"""

from __future__ import annotations

import asyncio
import struct
from pathlib import Path

import pytest

from cranegw.cli.demo import run_demo
from cranegw.config import Config, config_from_mapping, config_to_mapping, load_config, with_overrides
from cranegw.gateway import GatewayState
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.nodes import DriveScaling
from cranegw.protocol.canopen.protocol import CanopenProtocol
from devtools.harness import CanopenRecordingRig as Rig
from sim_drive.canopen.cia402 import OE, SOD

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "config/canopen-hoist.yaml"
VELOCITY = config_from_mapping({"protocol": "canopen", "hoist": {"drive": "velocity"}})
POSITION = with_overrides(VELOCITY, hoist={"drive": "position"})
MODES = pytest.mark.parametrize("cfg", [VELOCITY, POSITION], ids=["CSV", "CSP"])
HOIST_DRIVE = "node 6 (hoist drive)"
TROLLEY_RPDO, HOIST_RPDO, HOIST_TPDO1, HOIST_TPDO2 = 0x201, 0x206, 0x186, 0x286
PER_M = 100000                         # increments per m of rope (canopen.hoist_drive.increments_per_m)
TARGET = {"trolley": 0.6, "hoist": [0.4]}


def _writes(rig: Rig, node_id: int) -> dict[tuple[int, int], int]:
    """The SDO downloads to a node: (index, subindex) → value (unsigned, as its bytes)."""
    return {(d[2] << 8 | d[1], d[3]): int.from_bytes(d[4:8], "little") for d in rig.sent(0x600 + node_id)
            if d[0] & 0xE0 == 0x20}


def _reads(rig: Rig, node_id: int) -> set[tuple[int, int]]:
    return {(d[2] << 8 | d[1], d[3]) for d in rig.sent(0x600 + node_id) if d[0] & 0xE0 == 0x40}


def _hoist_rpdos(rig: Rig, since: float = 0.0) -> list[tuple[int, int]]:
    """(controlword, target velocity or position) of every hoist RPDO1 sent since `since`."""
    return [struct.unpack("<Hi", bytes(m.data)) for t, m in rig.tx if m.arbitration_id == HOIST_RPDO and t >= since]


def _moving(cfg: Config = VELOCITY) -> Rig:
    return Rig(cfg).moving(TARGET)


def _every_drive_zero_or_held(rig: Rig) -> None:
    """One state machine: whichever node faulted, the trolley gets zero torque and the hoist zero speed (CSV)
    or its rope length held (CSP), with quick stop or disable voltage; the rope stops."""
    since = rig.t
    rig.run(0.3)
    assert rig.state is GatewayState.FAULT
    trolley = [struct.unpack("<Hh", bytes(m.data)) for t, m in rig.tx
               if m.arbitration_id == TROLLEY_RPDO and t >= since]
    assert trolley and all(torque == 0 and controlword in (0x0002, 0x0000) for controlword, torque in trolley)
    hoist = _hoist_rpdos(rig, since)
    assert hoist and all(controlword in (0x0002, 0x0000) for controlword, _ in hoist), hoist
    if rig.gw.cfg.hoist.drive == "velocity":
        assert all(target == 0 for _, target in hoist), hoist
    else:
        assert len({target for _, target in hoist[-10:]}) == 1, hoist      # held where the rope is
    assert rig.drive.forces == (0.0,) and abs(rig.drive.model.rope_rate) < 1e-6
    assert rig.drive.hoist.device.state != OE
    assert rig.records[-1]["force_n"] == 0.0


# ---- the nodes, the config ------------------------------------------------------------------------------

def test_a_crane_with_a_hoist_on_canopen_has_the_hoist_drive_at_node_6_with_the_dbc_protocols_input_names():
    protocol = CanopenProtocol(VELOCITY)
    assert [(s.node_id, s.role, s.axis) for s in protocol.specs] == [
        (1, "drive", "trolley"), (2, "encoder", "trolley"), (6, "drive", "hoist"), (3, "inclinometer", None)]
    hoist = {spec.name: (spec.kind, spec.label, spec.quantities) for spec in protocol.inputs if spec.axis == "hoist"}
    assert hoist == {
        "hoist_status": ("drive_status", f"{HOIST_DRIVE} status", ("condition", "fault", "actual_force_n", "detail")),
        "hoist_drive_heartbeat": ("heartbeat", f"{HOIST_DRIVE} heartbeat", ("condition",)),
        "hoist_encoder": ("rope", f"{HOIST_DRIVE} rope length", ("rope_length_m",))}
    spec = protocol.specs[2]
    assert [(p.name, [e.mapping for e in p.entries]) for p in (*spec.rpdos, *spec.tpdos)] == [
        ("RPDO1 (0x206)", [0x60400010, 0x60FF0020]), ("TPDO1 (0x186)", [0x60410010, 0x60770010]),
        ("TPDO2 (0x286)", [0x60640020, 0x606C0020])]
    assert [e.mapping for e in CanopenProtocol(POSITION).specs[2].rpdos[0].entries] == [0x60400010, 0x607A0020]
    # without a hoist: no node 6
    assert [s.node_id for s in CanopenProtocol(with_overrides(Config(), protocol="canopen")).specs] == [1, 2, 3]


def test_config_canopen_hoist_is_config_canopen_with_the_hoist_in_velocity_mode():
    shipped = load_config(SHIPPED)
    assert CanopenProtocol.config_problems(shipped) == []
    assert (shipped.protocol, shipped.hoist.drive, shipped.bus.interface, shipped.daemon.tick_source) == \
        ("canopen", "velocity", "socketcan", "sync")
    assert shipped.hoist == with_overrides(Config(), hoist={"drive": "velocity"}).hoist   # the defaults, stated
    plain = load_config(ROOT / "config/canopen.yaml")
    ours, theirs = config_to_mapping(shipped), config_to_mapping(plain)
    assert {k: v for k, v in ours.items() if k != "hoist"} == {k: v for k, v in theirs.items() if k != "hoist"}
    node, built_in = shipped.canopen.hoist_drive, Config().canopen.hoist_drive
    assert Path(node.eds).read_bytes() == Path(built_in.eds).read_bytes()
    assert {k: v for k, v in vars(node).items() if k != "eds"} == \
        {k: v for k, v in vars(built_in).items() if k != "eds"}


def test_a_hoist_node_id_that_clashes_is_refused():
    clash = with_overrides(VELOCITY, canopen={"hoist_drive.node_id": 2})
    assert any("node ID 2 is used twice" in p for p in CanopenProtocol.config_problems(clash))


def test_the_rope_tension_is_the_torque_actual_of_the_rated_force_or_of_the_rated_torque_on_the_drum():
    linear = VELOCITY.canopen.hoist_drive
    assert DriveScaling.of(linear, 50000).force_n(201) == pytest.approx(10.05)      # 50 N rated force, in mN
    rotary = with_overrides(VELOCITY, canopen={"hoist_drive.motor": "rotary", "hoist_drive.radius_m": 0.1,
                                               "hoist_drive.gear_ratio": 20.0, "hoist_drive.efficiency": 0.9})
    # 1 ‰ of 2000 mNm is 2 mNm at the motor: 2 mNm · 20 · 0.9 / 0.1 m = 0.36 N on the rope
    assert DriveScaling.of(rotary.canopen.hoist_drive, 2000).force_n(1000) == pytest.approx(360.0)


# ---- boot -----------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("cfg", "mode", "target"), [(VELOCITY, 9, 0x60FF0020), (POSITION, 8, 0x607A0020)],
                         ids=["CSV", "CSP"])
def test_the_hoist_drive_is_booted_in_its_mode_with_its_setpoint_mapped_and_no_torque_limit_of_an_axis(
        cfg, mode, target):
    rig = Rig(cfg).booted()
    nmt = rig.sent(co.NMT_ID)
    assert bytes((0x82, 6)) in nmt and bytes((0x01, 6)) in nmt
    writes = _writes(rig, 6)
    assert writes[(0x6060, 0)] == mode and writes[(0x1600, 2)] == target and writes[(0x1600, 0)] == 2
    assert writes[(0x1016, 1)] == 127 << 16 | 75 and writes[(0x1017, 0)] == 50
    assert (writes[(0x6007, 0)], writes[(0x605A, 0)], writes[(0x60C2, 1)], writes[(0x60C2, 2)]) == (3, 2, 5, 0xFD)
    assert (0x6072, 0) not in writes                       # the hoist's own max torque: not written by default
    assert {(0x6502, 0), (0x6076, 0), (0x6061, 0)} <= _reads(rig, 6)
    assert _writes(rig, 1)[(0x6060, 0)] == 10               # the trolley stays in CST
    assert rig.drive.hoist.mode == mode and rig.gw.protocol.nodes[6].operational
    assert rig.gw.inputs["hoist_encoder"].values["rope_length_m"] == 0.75
    assert rig.gw.inputs["hoist_status"].values["actual_force_n"] == pytest.approx(10.05)     # m·g, in 0.05 N
    assert any("node 6 (hoist drive): operational (PDOs configured; cyclic synchronous" in e.message
               for e in rig.events)


def test_a_configured_hoist_max_torque_is_written_and_a_drive_without_csv_is_refused():
    rig = Rig(with_overrides(VELOCITY, canopen={"hoist_drive.max_torque_permille": 400})).booted()
    assert _writes(rig, 6)[(0x6072, 0)] == 400
    rig = Rig(VELOCITY, faults=(("sdo_abort", {"node": 6, "index": 0x6060}),))
    message = rig.fault_after(1.0)
    assert message.startswith(f"{HOIST_DRIVE}: boot refused: SDO abort 0x06090030 (Value range of parameter "
                              "exceeded) on write 0x6060:00"), message
    assert bytes((0x01, 6)) not in rig.sent(co.NMT_ID) and not rig.request("enable")["ok"]


def test_with_pdo_setup_check_the_hoist_drives_rpdo1_must_already_map_its_modes_setpoint():
    check = {"canopen": {"pdo_setup": "check"}}
    assert not Rig(with_overrides(VELOCITY, **check)).booted().gw.fault     # the EDS's map: 0x60FF
    rig = Rig(with_overrides(POSITION, **check))
    assert rig.fault_after(1.0).startswith(f"{HOIST_DRIVE}: boot refused: RPDO1 (0x206) mapping 0x1600:02 is "
                                           "0x60FF0020, expected 0x607A0020")


# ---- the move -------------------------------------------------------------------------------------------

def test_enabling_waits_for_the_hoist_drive_and_holds_the_rope_meanwhile():
    rig = Rig(with_overrides(VELOCITY, canopen={"state_timeout_s": 0.1})).booted()
    hoist = rig.drive.hoist.device
    hoist.evaluate = lambda controlword: None               # the hoist drive takes no transition
    assert rig.request("enable")["ok"]
    rig.run(0.05)
    assert rig.drive.drives["trolley"].device.state == OE and hoist.state == SOD
    assert rig.state is GatewayState.ENABLING and _hoist_rpdos(rig)[-1] == (0x0006, 0)
    assert rig.fault_after(0.2).startswith(f"{HOIST_DRIVE}: controlword 0x0006 not confirmed by the statusword "
                                           "within 100 ms (still SWITCH ON DISABLED")
    _every_drive_zero_or_held(rig)


@MODES
def test_a_combined_move_lifts_while_travelling_and_settles_trolley_and_rope_within_1_mm(cfg):
    rig = _moving(cfg)
    assert rig.drive.hoist.device.state == OE and abs(rig.drive.model.rope_rate) > 0.05     # lifting
    lifting = _hoist_rpdos(rig)[-1]
    assert lifting[0] == 0x000F
    if cfg.hoist.drive == "velocity":       # a rope speed, increments/s: shortening
        assert lifting[1] < -0.05 * PER_M
    else:                                   # a rope length, increments: on its way from 0.75 m to 0.4 m
        assert 0.4 * PER_M < lifting[1] < 0.75 * PER_M
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0), rig.gw.fault
    status = rig.request("status")
    assert status["settled"] and status["trolley_position_m"] == pytest.approx(0.6, abs=1e-3)
    assert status["hoist"]["rope_length_m"] == pytest.approx(0.4, abs=1e-3)
    assert rig.drive.model.rope_length == pytest.approx(0.4, abs=1e-3)
    assert status["hoist"]["drive"] == cfg.hoist.drive and status["hoist"]["tension_n"] > 9.0
    assert status["canopen"]["6"]["cia402"] == OE
    ropes = [r["rope_length_m"] for r in rig.records]
    assert min(ropes) == pytest.approx(0.4, abs=1e-3) and max(ropes) == pytest.approx(0.75, abs=1e-6)
    swing = [abs(r["swing_angle_rad"]) for r in rig.records[-200:]]
    assert max(swing) < 0.0087     # 0.5°


def test_lift_travel_lower_reaches_its_second_rope_target_as_the_travel_ends():
    rig = Rig(VELOCITY).moving({"trolley": 0.6, "hoist": [0.45, 0.75]})
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 25.0), rig.gw.fault
    ropes = [r["rope_length_m"] for r in rig.records]
    assert min(ropes) < 0.46 and ropes[-1] == pytest.approx(0.75, abs=1e-3)
    assert rig.records[-1]["trolley_position_m"] == pytest.approx(0.6, abs=1e-3)


def test_the_hoist_rpdo_is_described_per_object_for_the_log():
    rig = _moving()
    data = rig.sent(HOIST_RPDO)[-1]
    described = rig.gw.protocol.describe(HOIST_RPDO, data)
    assert described["service"] == "RPDO1" and described["node"] == 6
    assert [(o["object"], o["name"]) for o in described["objects"]] == [("6040:00", "Controlword"),
                                                                       ("60FF:00", "Target velocity")]


# ---- supervision: every fault holds the rope ------------------------------------------------------------

@pytest.mark.parametrize(("role", "tpdo"), [("hoist_status", f"TPDO1 (0x{HOIST_TPDO1:03X})"),
                                            ("hoist_encoder", f"TPDO2 (0x{HOIST_TPDO2:03X})")])
@MODES
def test_a_stopped_hoist_tpdo_faults_within_one_tick_and_the_hoist_holds(cfg, role, tpdo):
    rig = _moving(cfg)
    rig.inject("stop", role=role)
    assert rig.fault_after(0.05) == f"{HOIST_DRIVE}: {tpdo} missing after SYNC (1 in a row; " \
                                    "canopen.tpdo_missing_fault_after = 1)"
    _every_drive_zero_or_held(rig)


def test_the_hoist_drives_heartbeat_lost_faults():
    rig = _moving()
    rig.inject("stop", role="hoist_drive_heartbeat")
    message = rig.fault_after(0.2)
    assert message.startswith(f"{HOIST_DRIVE} heartbeat: none for") and "(deadline 75.0 ms)" in message, message
    _every_drive_zero_or_held(rig)


@MODES
def test_the_hoist_drives_fault_in_its_statusword_faults_the_crane_and_every_drive_is_stopped(cfg):
    rig = _moving(cfg)
    rig.drive.hoist.device.trip()                           # no EMCY: only the statusword tells
    assert rig.fault_after(0.05) == f"{HOIST_DRIVE} reports FAULT (statusword 0x0208)"
    _every_drive_zero_or_held(rig)
    assert rig.gw.inputs["hoist_status"].values["condition"] == "FAULT"


def test_an_emcy_of_the_hoist_drive_faults_and_reset_brings_it_back():
    rig = _moving()
    rig.inject("emcy", node=6, code=0x2310)
    assert rig.fault_after(0.05).startswith(f"{HOIST_DRIVE}: EMCY 0x2310 continuous over-current")
    _every_drive_zero_or_held(rig)
    assert rig.gw.inputs["hoist_status"].values["fault"] == "0x603F = 0x2310 continuous over-current"
    assert rig.request("reset")["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.DISABLED and rig.drive.hoist.device.state == SOD, 0.5)
    assert rig.request("enable")["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 0.5), rig.gw.fault


def test_commands_lost_at_the_hoist_drive_trip_its_rpdo_watchdog_and_its_brake_holds():
    rig = _moving()
    take = rig.drive.on_frame
    rig.drive.on_frame = lambda now, i, data, ext=False: False if i == HOIST_RPDO else take(now, i, data, ext)
    assert rig.fault_after(0.1).startswith(f"{HOIST_DRIVE}: EMCY 0x8250 RPDO timeout")
    _every_drive_zero_or_held(rig)


def test_a_boot_up_message_of_the_hoist_drive_mid_run_faults_and_it_is_booted_again():
    rig = _moving()
    rig.inject("reboot", node=6)
    assert rig.fault_after(0.05) == f"{HOIST_DRIVE}: boot-up message mid-run (NMT state change: the node restarted)"
    rig.run(0.3)
    assert rig.state is GatewayState.FAULT and abs(rig.drive.model.rope_rate) < 1e-6
    assert rig.run_until(lambda: rig.gw.protocol.nodes[6].operational, 1.0)
    rig.run(0.3)
    assert rig.request("reset")["ok"] and rig.run_until(lambda: rig.state is GatewayState.DISABLED, 0.5)
    assert rig.request("enable")["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 0.5), rig.gw.fault


def test_an_nmt_state_change_of_the_hoist_drive_faults():
    # its TPDOs stop at once, its heartbeat comes every 50 ms: let the heartbeat be what tells
    rig = _moving(with_overrides(VELOCITY, canopen={"tpdo_missing_fault_after": 100},
                                 daemon={"encoder_timeout_periods": 30}))
    rig.inject("preop", node=6)
    assert rig.fault_after(0.1) == f"{HOIST_DRIVE}: NMT state change to PRE-OPERATIONAL (expected OPERATIONAL)"


def test_the_gateway_heartbeat_lost_at_the_hoist_drive_quick_stops_it_and_its_brake_holds():
    rig = _moving()
    rig.block_heartbeat = True
    assert "EMCY 0x8130 heartbeat or life-guard error" in rig.fault_after(0.3)
    rig.run(0.05)
    assert [struct.unpack_from("<H", d)[0] for d in rig.got(co.EMCY_BASE + 6)] == [0x8130]   # its own EMCY
    assert rig.drive.hoist.device.state == SOD
    _every_drive_zero_or_held(rig)


def test_another_node_sending_the_hoist_rpdo_is_a_masquerade():
    rig = _moving()
    assert rig.gw.on_frame(rig.t, HOIST_RPDO, bytes(6)) == "masquerade"
    assert rig.gw.fault.startswith(f"masquerade: a frame with the ID 0x206 of the RPDO of {HOIST_DRIVE}")
    _every_drive_zero_or_held(rig)


@pytest.mark.parametrize("fault, keys, expected", [
    ("device_type", {"node": 6, "value": 0x00080196}, f"{HOIST_DRIVE}: boot refused: wrong device type 0x00080196 "
                                                      "(profile 406), expected 0x00020192 (profile 402"),
    ("pdo_map", {"node": 6}, f"{HOIST_DRIVE}: boot refused: TPDO1 (0x186) mapping 0x1A00:00 (number of objects) "
                             "is 1, expected 2"),
])
def test_a_boot_failure_of_the_hoist_drive_refuses_to_start_naming_it(fault, keys, expected):
    rig = Rig(VELOCITY, faults=((fault, keys),))
    message = rig.fault_after(1.0)
    assert message.startswith(expected), message
    assert bytes((0x01, 6)) not in rig.sent(co.NMT_ID) and not rig.request("enable")["ok"]


def test_a_slack_rope_reported_by_the_hoist_drives_torque_actual_faults():
    rig = Rig(with_overrides(VELOCITY, sim={"payload_mass_kg": 0.1})).booted()
    assert rig.gw.inputs["hoist_status"].values["actual_force_n"] == pytest.approx(0.1 * 9.8, abs=0.05)
    assert rig.request("enable")["ok"]
    assert "hoist: slack rope: tension" in rig.fault_after(0.1)


# ---- the demo over the bus beside the DBC path (its log reruns: tests/test_hoist_can.py) ----------------

@pytest.mark.slow
@MODES
def test_the_canopen_hoist_demo_reproduces_the_dbc_hoist_demos_indices_within_5_percent(cfg):
    dbc = with_overrides(cfg, protocol="dbc")
    ours = asyncio.run(run_demo(cfg, (0.6,), hoist=(0.4,))).metrics.as_dict()
    theirs = asyncio.run(run_demo(dbc, (0.6,), hoist=(0.4,))).metrics.as_dict()
    for key in ("xf_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s"):     # Table I's columns
        assert ours[key] == pytest.approx(theirs[key], rel=0.05), key
    assert ours["rope_length_min_m"] == pytest.approx(theirs["rope_length_min_m"], abs=1e-3)
    assert abs(ours["residual_swing_deg"] - theirs["residual_swing_deg"]) <= 0.02


def test_the_industrial_cranes_forces_fit_its_drives_torque_objects():
    # 0x6071 target torque and 0x6077 torque actual are INTEGER16 ‰ of the rated torque 0x6076 of the EDS
    import configparser

    cfg = load_config(Path(__file__).parents[1] / "config" / "industrial.yaml")
    canopen = cfg.canopen

    def rated(drive) -> int:
        eds = configparser.ConfigParser()
        eds.read(drive.eds)
        return int(eds["6076"]["DefaultValue"], 0)

    payload_weight = cfg.crane.payload_mass_kg * cfg.crane.gravity_m_s2
    for drive, force_n in ((canopen.trolley_drive, cfg.controller.force_limit_n),
                           (canopen.bridge_drive, cfg.axes["bridge"].force_limit_n),
                           (canopen.hoist_drive, 1.2 * payload_weight)):
        permille = DriveScaling.of(drive, rated(drive)).permille(force_n)
        assert permille < 32767, (drive, force_n, permille)
