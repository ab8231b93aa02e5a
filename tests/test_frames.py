"""The frame layer: DBC, codec, CRC, mapping validation, markdown reference."""

from __future__ import annotations

import dataclasses
import itertools
import math
import random
from pathlib import Path

import cantools
import pytest

from cranegw.config import DEFAULT_DBC, Config, ConfigError, FramesConfig, load_config, with_overrides
from cranegw.io.bus import id_filters
from cranegw.protocol.crc import crc8
from cranegw.protocol.dbc.check import mapping_problems
from cranegw.protocol.dbc.codec import FrameCodec, FrameError
from cranegw.protocol.dbc.roles import DEFAULT_ROLES
from devtools.reference_docs import dbc_markdown, mapping_markdown

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).resolve().parent / "data"

SAMPLES = {
    "command": {"force_n": -12.345, "enable": True, "quick_stop": False},
    "encoder": {"trolley_position_m": 0.61234},
    "swing": {"swing_angle_rad": -0.0321, "swing_rate_rad_s": 0.123},
    "status": {"drive_state": 3, "fault_code": 1, "actual_force_n": 7.5},
    "gateway_heartbeat": {"gateway_state": 2},
    "drive_heartbeat": {"drive_state": 1},
    "sync": {},
    "master_switch": {"trolley_deflection": -0.5, "enable": True},
}
PROTECTED = ("command", "encoder", "swing", "status", "master_switch")


@pytest.fixture(scope="module")
def codec() -> FrameCodec:
    return FrameCodec()


@pytest.fixture(scope="module")
def alt_codec() -> FrameCodec:
    return FrameCodec(load_config(DATA / "alt_crane.yaml").frames)


def _flip(data: bytes, *bits: int) -> bytes:
    out = bytearray(data)
    for bit in bits:
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


# --- the DBC ---------------------------------------------------------------------------------------------

def test_config_dbc_is_a_relative_link_to_the_package_dbc():
    link = ROOT / "config" / "cranegw.dbc"
    assert link.is_symlink() and not Path(link.readlink()).is_absolute()
    assert link.resolve() == DEFAULT_DBC.resolve()


def test_dbc_is_classical_can_11_bit_500_kbit_with_the_command_first():
    db = cantools.database.load_file(str(DEFAULT_DBC), strict=True)
    assert db.dbc.attributes["Baudrate"].value == 500000
    assert all(not m.is_extended_frame and m.frame_id <= 0x7FF and m.length <= 8 for m in db.messages)
    lowest = min(db.messages, key=lambda m: m.frame_id)
    assert lowest.name == "DriveCommand"
    assert all(m.comment for m in db.messages)
    assert all(s.comment for m in db.messages for s in m.signals)


def test_default_identifiers_and_periods(codec):
    ids = {role: codec.arbitration_id(role) for role in codec.roles}
    assert ids == {"command": 0x010, "sync": 0x080, "encoder": 0x100, "swing": 0x110, "status": 0x180,
                   "gateway_heartbeat": 0x701, "drive_heartbeat": 0x702, "master_switch": 0x140}
    assert codec.period_s("command") == pytest.approx(0.005)
    assert codec.period_s("gateway_heartbeat") == pytest.approx(0.05)
    assert codec.period_s("master_switch") == pytest.approx(0.02)
    assert all(codec.is_protected(r) for r in PROTECTED)
    assert not codec.is_protected("gateway_heartbeat") and codec.has_counter("gateway_heartbeat")


def test_force_resolution_is_at_least_0_01_n_and_encoder_count_is_10_um(codec):
    db = cantools.database.load_file(str(DEFAULT_DBC))
    assert db.get_message_by_name("DriveCommand").get_signal_by_name("ForceSetpoint").scale <= 0.01
    encoder = db.get_message_by_name("TrolleyEncoder").get_signal_by_name("TrolleyPosition")
    assert encoder.scale == pytest.approx(1e-5) and encoder.length == 32 and encoder.is_signed


# --- round trips and quantisation -------------------------------------------------------------------------

@pytest.mark.parametrize("role", list(SAMPLES))
def test_round_trip_every_role(codec, role):
    arb_id, data = codec.encode(role, SAMPLES[role], counter=9)
    frame = codec.decode(arb_id, data)
    assert frame is not None and frame.role == role and frame.crc_ok
    assert frame.counter == 9
    assert frame.values.keys() == SAMPLES[role].keys()
    for quantity, value in SAMPLES[role].items():
        assert frame.values[quantity] == pytest.approx(value, abs=1e-3)
        assert type(frame.values[quantity]) is type(value)


def test_quantisation_rounds_to_the_nearest_count(codec):
    rng = random.Random(3)
    for _ in range(500):
        x = rng.uniform(-0.1, 2.0)
        frame = codec.decode(*codec.encode("encoder", {"trolley_position_m": x}, 0))
        assert frame.values["trolley_position_m"] == pytest.approx(round(x / 1e-5) * 1e-5, abs=1e-12)
        assert abs(frame.values["trolley_position_m"] - x) <= 0.5e-5 + 1e-12
    frame = codec.decode(*codec.encode("command", {"force_n": 1.23456, "enable": 1, "quick_stop": 0}, 0))
    assert frame.values["force_n"] == pytest.approx(1.235, abs=1e-12)
    assert frame.values["enable"] is True and frame.values["quick_stop"] is False


def test_extreme_values_at_the_range_ends_survive(codec):
    for x in (-10000.0, 10000.0):
        frame = codec.decode(*codec.encode("encoder", {"trolley_position_m": x}, 0))
        assert frame.values["trolley_position_m"] == pytest.approx(x)
    lo, hi = codec.value_range("swing", "swing_angle_rad")
    assert lo == pytest.approx(-math.pi / 2, abs=1e-6) and hi == pytest.approx(math.pi / 2, abs=1e-6)


@pytest.mark.parametrize("role", ["command", "encoder", "swing", "status"])
def test_payload_equals_cantools_encoding_and_decoding(codec, role):
    """The codec is the DBC: its bytes are cantools' for the same signal values plus the CRC."""
    db = cantools.database.load_file(str(DEFAULT_DBC))
    message = db.get_message_by_name(DEFAULT_ROLES[role]["message"])
    mapping = DEFAULT_ROLES[role]["signals"]
    rng = random.Random(role)
    for _ in range(200):
        values = {}
        for quantity in SAMPLES[role]:
            lo, hi = codec.value_range(role, quantity)
            kind = type(SAMPLES[role][quantity])
            values[quantity] = kind(rng.uniform(lo, hi)) if kind is float else kind(rng.randint(0, 1))
        counter = rng.randrange(16)
        arb_id, data = codec.encode(role, values, counter)
        reference = message.encode({**{mapping[q]: v for q, v in values.items()},
                                    mapping["counter"]: counter, mapping["crc"]: data[0]})
        assert arb_id == message.frame_id and data == reference
        decoded = message.decode(data, decode_choices=False)
        frame = codec.decode(arb_id, data)
        assert all(frame.values[q] == decoded[mapping[q]] for q in values)


# --- CRC and data ID ----------------------------------------------------------------------------------------

def test_crc8_is_the_sae_j1850_polynomial_with_start_and_xor_zero():
    assert crc8(b"123456789") == 0x37                  # CRC-8 poly 0x1D, init 0, xorout 0 (CRC-8/GSM-A)
    assert crc8(b"123456789", 0xFF) ^ 0xFF == 0x4B     # the same polynomial as CRC-8/SAE-J1850


def test_crc_covers_the_data_id_then_the_payload_without_the_crc_byte(codec):
    _, data = codec.encode("encoder", SAMPLES["encoder"], 4)
    data_id = codec.data_id("encoder")
    assert data[0] == crc8(bytes([data_id & 0xFF, data_id >> 8]) + data[1:])


@pytest.mark.parametrize("role", PROTECTED)
def test_crc_detects_every_single_and_double_bit_flip(codec, role):
    arb_id, data = codec.encode(role, SAMPLES[role], 11)
    bits = range(8 * len(data))
    assert not any(codec.decode(arb_id, _flip(data, b)).crc_ok for b in bits)
    assert not any(codec.decode(arb_id, _flip(data, a, b)).crc_ok for a, b in itertools.combinations(bits, 2))


def test_stuck_at_zero_and_all_ones_frames_fail(codec):
    for role in PROTECTED:
        arb_id, data = codec.encode(role, SAMPLES[role], 0)
        assert not codec.decode(arb_id, bytes(len(data))).crc_ok
        assert not codec.decode(arb_id, b"\xff" * len(data)).crc_ok


def test_another_data_id_fails_the_crc(codec):
    roles = {**DEFAULT_ROLES, "encoder": {**DEFAULT_ROLES["encoder"], "data_id": 0x1234}}
    other = FrameCodec(FramesConfig(roles=roles))
    arb_id, data = codec.encode("encoder", SAMPLES["encoder"], 1)
    assert not other.decode(arb_id, data).crc_ok
    assert codec.decode(arb_id, data).crc_ok


def test_data_ids_differ_between_roles(codec):
    ids = [codec.data_id(r) for r in PROTECTED]
    assert len(set(ids)) == len(ids) and all(0 < i <= 0xFFFF for i in ids)


def test_wrong_length_unknown_and_extended_ids(codec):
    arb_id, data = codec.encode("command", SAMPLES["command"], 1)
    short = codec.decode(arb_id, data[:-1])
    assert short.role == "command" and not short.crc_ok and short.values == {} and short.counter is None
    assert codec.decode(0x555, data) is None
    assert codec.decode(arb_id, data, is_extended_id=True) is None


# --- errors on encode --------------------------------------------------------------------------------------

@pytest.mark.parametrize(("values", "message"), [
    ({"force_n": math.nan}, "finite"),
    ({"force_n": math.inf}, "finite"),
    ({"force_n": float("1e999")}, "finite"),
    ({"force_n": -math.inf}, "finite"),
    ({"force_n": 1e6 + 1}, "outside ForceSetpoint's range"),
    ({"force_n": True}, "truth value"),
    ({"force_n": "12"}, "must be a number"),
    ({"force_n": None}, "must be a number"),
    ({"enable": 2}, "outside DriveEnable's range"),
    ({"enable": 0.5}, "whole number"),
])
def test_bad_values_raise_a_clear_error_and_never_wrap(codec, values, message):
    with pytest.raises(FrameError, match=message):
        codec.encode("command", {**SAMPLES["command"], **values}, 1)


def test_missing_unknown_quantities_bad_counter_and_role(codec):
    with pytest.raises(FrameError, match="quick_stop is missing"):
        codec.encode("command", {"force_n": 1.0, "enable": True}, 1)
    with pytest.raises(FrameError, match="unknown quantities speed"):
        codec.encode("command", {**SAMPLES["command"], "speed": 1.0}, 1)
    for counter in (16, -1, 1.0, True):
        with pytest.raises(FrameError, match="counter"):
            codec.encode("command", SAMPLES["command"], counter)
    with pytest.raises(FrameError, match="not mapped"):
        codec.encode("hoist", {}, 0)
    with pytest.raises(FrameError, match="outside DriveState's range"):
        codec.encode("status", {**SAMPLES["status"], "drive_state": 16}, 0)


def test_receive_filters_are_python_can_can_filters(codec):
    assert id_filters([codec.arbitration_id("encoder"), codec.arbitration_id("swing")]) == [
        {"can_id": 0x100, "can_mask": 0x7FF, "extended": False},
        {"can_id": 0x110, "can_mask": 0x7FF, "extended": False}]


def test_choices_come_from_the_dbc_value_tables(codec, alt_codec):
    assert codec.choices("status", "drive_state") == {"DISABLED": 0, "ENABLED": 1, "QUICK_STOP": 2, "FAULT": 3}
    assert alt_codec.choices("status", "drive_state")["FAULT"] == 9
    assert codec.choices("gateway_heartbeat", "gateway_state")["MOVING"] == 2


# --- a swapped DBC and mapping --------------------------------------------------------------------------------

def test_a_swapped_dbc_and_mapping_decode_with_the_same_code(alt_codec):
    """Another crane: IDs 0x200/0x280/0x501/0x710, Motorola position in 0.1 mm with −100 m offset, the
    checksum in the last byte, 24-bit force in 0.01 N, other names — frames built from its DBC alone."""
    db = cantools.database.load_file(str(DATA / "alt_crane.dbc"))
    message = db.get_message_by_name("EncPos")
    raw = bytearray(message.encode({"EncAlive": 6, "EncPosition": 1.2345, "EncChecksum": 0}))
    raw[7] = crc8(bytes([0x01, 0x05]) + raw[:7])  # data ID 0x0501, then the bytes before the CRC
    frame = alt_codec.decode(0x501, bytes(raw))
    assert frame.role == "encoder" and frame.crc_ok and frame.counter == 6
    assert frame.values["trolley_position_m"] == pytest.approx(1.2345, abs=0.5e-4)
    assert not alt_codec.decode(0x501, _flip(bytes(raw), 20)).crc_ok
    assert alt_codec.decode(0x100, bytes(raw)) is None  # the default encoder ID means nothing here


def test_a_swapped_mapping_encodes_with_its_own_scale_ids_and_constants(codec, alt_codec):
    arb_id, data = alt_codec.encode("command", {"force_n": -12.3456, "enable": True, "quick_stop": False}, 3)
    assert arb_id == 0x200 and len(data) == 8
    signals = cantools.database.load_file(str(DATA / "alt_crane.dbc")).decode_message(arb_id, data)
    assert signals["CmdForce"] == pytest.approx(-12.35) and signals["CmdMode"] == 5  # GenSigStartValue
    assert alt_codec.decode(arb_id, data).values["force_n"] == pytest.approx(-12.35)
    assert not alt_codec.has_role("swing") and codec.has_role("swing")
    assert alt_codec.period_s("encoder") == pytest.approx(0.01)


# --- mapping validation ---------------------------------------------------------------------------------------

def _problems(roles: dict, dbc: str | Path = DEFAULT_DBC) -> list[str]:
    with pytest.raises(ConfigError) as info:
        FrameCodec(FramesConfig(dbc=str(dbc), roles=roles))
    return info.value.problems


def test_bad_mapping_reports_every_problem_at_once():
    roles = {
        **DEFAULT_ROLES,
        "hoist": {"message": "DriveCommand", "signals": {}},
        "encoder": {"message": "NoSuchMessage", "signals": {}},
        "swing": {"message": "SwingAngle", "signals": {"swing_angle_rad": "Nope", "colour": "SwingRate",
                                                       "counter": "SwingAngleCounter", "crc": "SwingAngleCrc"}},
        "command": {"message": "DriveCommand", "data_id": 0x10000, "signals": {
            "force_n": "ForceSetpoint", "enable": "DriveEnable", "counter": "ForceSetpoint",
            "crc": "DriveCommandCounter"}},
        "status": {"message": "DriveStatus", "speed": 1, "data_id": 0xC110, "signals": {
            "drive_state": "DriveFaultCode", "fault_code": "DriveState", "actual_force_n": "ActualForce",
            "counter": "DriveStatusCounter", "crc": "DriveStatusCrc"}},
    }
    del roles["gateway_heartbeat"]
    problems = _problems(roles)
    text = "\n".join(problems)
    expected = [
        "frames.roles.hoist: unknown role",
        "frames.roles: role gateway_heartbeat is missing",
        "frames.roles.encoder.message = 'NoSuchMessage': no such message",
        "frames.roles.swing.signals.colour: unknown quantity",
        "frames.roles.swing.signals.swing_angle_rad = 'Nope': no such signal in SwingAngle",
        "frames.roles.command.signals: quantity quick_stop is missing",
        "frames.roles.command.signals.counter = 'ForceSetpoint': must be an unsigned 4-bit",
        "frames.roles.command.signals.crc = 'DriveCommandCounter': must be an unsigned 8-bit",
        "frames.roles.command.signals: one DBC signal is mapped to two quantities",
        "frames.roles.command.data_id = 65536: must be an integer 0 … 0xFFFF",
        "frames.roles.status.speed: unknown key",
        "frames.roles.status.signals.drive_state = 'DriveFaultCode': its DBC value table (VAL_) must name "
        "DISABLED, ENABLED, QUICK_STOP, FAULT",
        "frames.roles.status.signals.fault_code = 'DriveState': its DBC value table (VAL_) must name NONE",
    ]
    for line in expected:
        assert line in text, f"missing: {line}\nin:\n{text}"


def test_protected_roles_need_counter_and_crc_and_distinct_data_ids():
    roles = {**DEFAULT_ROLES,
             "encoder": {"message": "TrolleyEncoder", "signals": {"trolley_position_m": "TrolleyPosition"}},
             "status": {**DEFAULT_ROLES["status"], "data_id": 0xC010}}
    text = "\n".join(_problems(roles))
    assert "frames.roles.encoder.signals: counter is missing" in text
    assert "frames.roles.encoder.signals: crc is missing" in text
    assert "frames.roles.status.data_id = 0xC010: the same as command's" in text or \
        "frames.roles.command.data_id = 0xC010: the same as status's" in text


def test_two_roles_on_one_identifier_and_crc_not_a_whole_byte(tmp_path):
    sync = {"message": "GatewayHeartbeat", "signals": {"counter": "GatewayHeartbeatCounter"}}
    roles = {**DEFAULT_ROLES, "sync": sync}
    assert "frames.roles.sync: identifier 0x701 is gateway_heartbeat's too" in _problems(roles)
    dbc = tmp_path / "odd.dbc"
    dbc.write_text(DEFAULT_DBC.read_text().replace("SG_ TrolleyEncoderCrc : 0|8@1+", "SG_ TrolleyEncoderCrc : 4|8@1+")
                   .replace("SG_ TrolleyEncoderCounter : 8|4@1+", "SG_ TrolleyEncoderCounter : 0|4@1+"))
    assert any("the CRC must fill one whole byte" in p for p in _problems(DEFAULT_ROLES, dbc))


def test_unreadable_and_broken_dbc(tmp_path):
    assert "cannot read" in _problems({}, tmp_path / "missing.dbc")[0]
    broken = tmp_path / "broken.dbc"
    broken.write_text("BO_ 16 DriveCommand: 6 Gateway ::: !!\n")
    assert "not a valid DBC: DBC: \"Invalid syntax at line 1" in _problems({}, broken)[0]


def test_mapping_problems_checks_the_ranges_the_crane_needs(tmp_path):
    assert mapping_problems(Config()) == []
    assert mapping_problems(load_config(DATA / "alt_crane.yaml")) == []
    big = with_overrides(Config(), controller={"force_limit_n": 5e5}, limits={"travel_max_m": 150.0})
    alt = dataclasses.replace(big, frames=load_config(DATA / "alt_crane.yaml").frames)
    text = "\n".join(mapping_problems(alt))
    assert "frames.roles.encoder.signals.trolley_position_m = 'EncPosition': carries -100 … 100 m" in text
    assert "frames.roles.command.signals.force_n = 'CmdForce': carries -80000 … 80000 N" in text
    assert "frames.roles.status.signals.actual_force_n" in text
    bad = dataclasses.replace(Config(), frames=FramesConfig(dbc=str(tmp_path / "missing.dbc")))
    assert "cannot read" in mapping_problems(bad)[0]


# --- markdown reference ---------------------------------------------------------------------------------------

def test_markdown_reference_lists_every_message_and_signal_from_the_dbc():
    text = dbc_markdown(DEFAULT_DBC)
    db = cantools.database.load_file(str(DEFAULT_DBC))
    for m in db.messages:
        assert f"### {m.name} — 0x{m.frame_id:03X}, {m.length} byte" in text
        for s in m.signals:
            assert f"| {s.name} | {s.start}, {s.length} |" in text
    assert "| TrolleyPosition | 16, 32 | signed | 1e-05 | 0 | m | -10000 … 10000 |" in text
    assert "500 kbit/s" in text and "every 5 ms" in text


def test_markdown_role_mapping_of_the_built_in_and_of_a_swapped_dbc():
    assert "| encoder | TrolleyEncoder | 0x100 | 0xC100 | trolley_position_m → TrolleyPosition" in \
        mapping_markdown(FrameCodec())
    alt = load_config(DATA / "alt_crane.yaml").frames
    assert "| encoder | EncPos | 0x501 |" in mapping_markdown(FrameCodec(alt))
    assert "### EncPos — 0x501" in dbc_markdown(alt.dbc)
