"""Hoisting over CAN (issue 15): the hoist's frames, the gateway's rope supervision, the simulated hoist drive,
the combined move on the control wire and the command line, and a hoisting log that reruns bit for bit.

The gateway and the simulated drive run frame by frame (`devtools.harness.RecordingRig`) except for the demo
and the command line, which run the daemon as users do.
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from cranegw.analysis import replay
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, ConfigError, config_from_mapping, with_overrides
from cranegw.control.wire import RequestError, parse_request
from cranegw.gateway import GatewayState
from cranegw.log.reader import log_files
from cranegw.protocol import create
from cranegw.protocol.dbc.codec import FrameCodec
from cranegw.protocol.dbc.roles import builtin_roles
from devtools.harness import RecordingRig

HOIST = config_from_mapping({"hoist": {"drive": "velocity"}})
POSITION_MODE = config_from_mapping({"hoist": {"drive": "position"}})


def _rig(cfg: Config = HOIST) -> RecordingRig:
    """A rig that also keeps the hoist commands it sent (`rig.hoist_commands`, decoded)."""
    rig = RecordingRig(cfg)
    codec = rig.drive.codec
    command = codec.arbitration_id("hoist_command")
    rig.hoist_commands = []

    def sent(now: float, msg: object, direction: str) -> None:
        if direction == "tx" and msg.arbitration_id == command:
            rig.hoist_commands.append(codec.decode(command, bytes(msg.data)).values)

    rig.on_frame.append(sent)
    return rig


def _moving(cfg: Config = HOIST, target: object = None) -> RecordingRig:
    rig = _rig(cfg)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    reply = rig.request("move", target if target is not None else {"trolley": 0.6, "hoist": [0.4]})
    assert reply["ok"], reply
    return rig


@pytest.mark.parametrize("cfg", [HOIST, POSITION_MODE], ids=["velocity mode", "position mode"])
def test_a_combined_move_lifts_while_travelling_and_settles_rope_and_trolley(cfg):
    rig = _moving(cfg)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    status = rig.request("status")
    assert status["settled"] and status["trolley_position_m"] == pytest.approx(0.6, abs=1e-3)
    assert status["hoist"]["rope_length_m"] == pytest.approx(0.4, abs=1e-3)
    assert status["hoist"]["drive"] == cfg.hoist.drive and status["hoist"]["tension_n"] > 9.0
    ropes = [r["rope_length_m"] for r in rig.records]
    assert min(ropes) == pytest.approx(0.4, abs=1e-3) and max(ropes) == pytest.approx(0.75, abs=1e-6)
    swing = [abs(r["swing_angle_rad"]) for r in rig.records[-200:]]
    assert max(swing) < 0.0087     # 0.5°
    target_events = [e for e in rig.events if e.kind == "target" and e.data.get("axis") == "hoist"]
    assert [e.data["new"] for e in target_events] == [[0.4]]


def test_lift_travel_lower_reaches_its_second_rope_target_as_the_travel_ends():
    rig = _moving(target={"trolley": 0.6, "hoist": [0.45, 0.75]})
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 25.0)
    ropes = [r["rope_length_m"] for r in rig.records]
    assert min(ropes) < 0.46 and ropes[-1] == pytest.approx(0.75, abs=1e-3)
    assert rig.records[-1]["trolley_position_m"] == pytest.approx(0.6, abs=1e-3)


def test_the_hoist_is_held_while_disabled_and_its_command_frames_say_so():
    rig = _rig()
    rig.run(0.1)
    held = rig.hoist_commands[-1]
    assert held["enable"] is False and held["hoist_setpoint"] == 0.0 and len(rig.hoist_commands) >= 15
    assert rig.request("enable")["ok"]
    rig.run(0.05)
    enabled = rig.hoist_commands[-1]
    assert enabled["enable"] is True and enabled["quick_stop"] is False


def test_a_move_on_a_crane_without_a_hoist_and_rope_targets_out_of_range_are_refused():
    plain = RecordingRig(Config())
    plain.run(0.05)
    assert plain.request("enable")["ok"]
    reply = plain.request("move", {"trolley": 0.6, "hoist": [0.4]})
    assert not reply["ok"] and "no hoist drive" in reply["error"]
    rig = RecordingRig(HOIST)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    for bad, why in (([0.2], "outside the hoist limits 0.3 … 1.5 m"), ([0.4, 0.5, 0.6], "one rope length or two"),
                     (["x"], "must be a finite number")):
        reply = rig.request("move", {"trolley": 0.6, "hoist": bad})
        assert not reply["ok"] and why in reply["error"], reply
    assert rig.state is GatewayState.HOLDING


def _faulted(rig: RecordingRig, seconds: float = 0.5) -> str:
    assert rig.run_until(lambda: rig.state is GatewayState.FAULT, seconds), "no fault"
    return rig.gw.fault


@pytest.mark.parametrize(("kind", "role", "keys", "reason"), [
    ("stop", "hoist_encoder", {}, "hoist encoder: no valid frame for 20.0 ms"),
    ("stop", "hoist_status", {}, "hoist drive status: no valid frame for 20.0 ms"),
    ("flip", "hoist_encoder", {"count": 3}, "hoist_encoder: 3 bad frames in a row (crc_error)"),
])
def test_every_supervised_hoist_input_faults_the_crane_and_the_hoist_holds(kind, role, keys, reason):
    rig = _moving()
    rig.run(1.0)
    assert abs(rig.drive.model.rope_rate) > 0.05       # lifting
    rig.inject(kind, role=role, **keys)
    assert reason in _faulted(rig)
    rig.run(0.3)
    assert rig.drive.hoist.state in ("QUICK_STOP", "DISABLED") and abs(rig.drive.model.rope_rate) < 1e-6
    assert all(drive.force == 0.0 for drive in rig.drive.drives)
    command = rig.hoist_commands[-1]
    assert command["enable"] is False and command["quick_stop"] is True


def test_a_hoist_that_cannot_follow_its_plan_is_a_following_error():
    rig = _moving(with_overrides(HOIST, sim={"hoist_accel_limit_m_s2": 0.01}))
    assert "hoist: following error" in _faulted(rig, 5.0)


def test_a_slack_rope_faults():
    # the load sits on something: the hoist holds a tenth of the payload's weight
    rig = RecordingRig(with_overrides(HOIST, sim={"payload_mass_kg": 0.1}))
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    assert "hoist: slack rope: tension" in _faulted(rig, 0.1)


def test_a_rope_beyond_the_hoist_limits_or_jumping_is_implausible():
    rig = _moving()
    rig.run(0.5)
    rig.drive.model.rope_length = 1.6
    assert "rope length 1.6000 m beyond the hoist limits 0.3 … 1.5 m" in _faulted(rig, 0.1)
    rig = _moving()
    rig.run(0.5)
    rig.drive.model.rope_length += 0.05
    assert re.search(r"hoist encoder jumped (49|50)\.\d\d mm in 1 period\(s\): more than the hoist's top speed",
                     _faulted(rig, 0.1))


def test_the_hoist_drive_reporting_a_fault_names_the_hoist():
    rig = _moving()
    rig.run(0.5)
    command = rig.drive.codec.arbitration_id("hoist_command")
    for _ in range(3):
        rig.drive.on_frame(rig.drive.t, command, bytes(6))
    assert _faulted(rig, 0.1) == "hoist drive reports FAULT (COMMAND_INVALID)"


def test_the_control_wire_carries_rope_targets_and_refuses_bad_ones():
    line = json.dumps({"command": "move", "target": {"trolley": 0.6, "hoist": [0.4, 0.75]}}).encode()
    assert parse_request(line) == ("move", {"trolley": 0.6, "hoist": [0.4, 0.75]})
    for bad in ("0.4", [], [0.4, 0.5, 0.6], [0.4, True]):
        with pytest.raises(RequestError):
            parse_request(json.dumps({"command": "move", "target": {"trolley": 0.6, "hoist": bad}}).encode())


def test_the_hoist_roles_are_required_and_canopen_accepts_a_hoist():
    roles = {k: v for k, v in builtin_roles(False, True).items() if k != "hoist_encoder"}
    with pytest.raises(ConfigError, match=r"role hoist_encoder is missing \(a crane with a hoist\)"):
        FrameCodec(dataclasses.replace(HOIST.frames, roles=roles), hoist=True)
    canopen = with_overrides(HOIST, protocol="canopen")
    assert create(canopen).config_problems(canopen) == []
    hoist_inputs = {spec.name: spec.kind for spec in create(canopen).inputs if spec.axis == "hoist"}
    assert hoist_inputs == {"hoist_encoder": "rope", "hoist_status": "drive_status",
                            "hoist_drive_heartbeat": "heartbeat"}      # the DBC protocol's names, and a heartbeat


@pytest.mark.parametrize("protocol", ["dbc", "canopen"])
def test_the_demo_of_the_issue_settles_within_1_mm_and_its_log_reruns_bit_for_bit(capsys, tmp_path, protocol):
    assert cli_main(["demo", "--protocol", protocol, "--hoist", "0.4", "--target", "0.6", "--json", "--log-dir",
                     str(tmp_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["final_error_m"]) <= 1e-3 and out["residual_swing_deg"] < 0.5
    assert out["rope_length_min_m"] == pytest.approx(0.4, abs=1e-3) and out["rope_length_max_m"] == 0.75
    assert out["hoist_m"] == [0.4] and out["hoist_drive"] == "velocity"
    files = log_files([str(tmp_path)])
    cfg = replay.config_of(files)
    assert (cfg.protocol, cfg.hoist.drive) == (protocol, "velocity")
    rerun = replay.rerun(files, cfg)
    assert rerun.ticks > 2000 and rerun.differing == 0, rerun.first_difference
    changed = replay.rerun(files, with_overrides(cfg, hoist={"position_gain_per_s": 11.0}))
    assert changed.differing > 0
    assert cli_main(["replay", str(tmp_path), "--json"]) == 0
    (move,) = json.loads(capsys.readouterr().out)["moves"]
    assert move["hoist_m"] == [0.4] and move["rope_length_min_m"] == pytest.approx(0.4, abs=1e-3)
    assert cli_main(["replay", str(tmp_path), "--plot", str(tmp_path / "replay.png")]) == 0
    assert Path(tmp_path / "replay.png").stat().st_size > 10_000


def test_move_with_a_hoist_target_over_the_control_socket_waits_for_rope_and_trolley(tmp_path):
    from devtools.harness import RunningDaemon
    from tests.test_cli_client import run_cli

    sock = tmp_path / "cranegw.sock"
    with RunningDaemon(sock, HOIST, tick_source="lockstep") as d:
        d.wait_until(lambda: all(slot.received_at is not None for slot in d.daemon.gateway.inputs.values()), 20.0,
                     "sensor and drive status frames")
        assert run_cli("enable", "--socket", str(sock))[0] == 0
        code, _, err = run_cli("move", "0.5", "--hoist", "0.5", "--wait", "--timeout", "60", "--socket", str(sock))
        assert code == 0, err
        status = d.call(lambda: d.daemon.request("status"))
        assert status["state"] == "HOLDING" and status["settled"]
        assert status["hoist"]["rope_length_m"] == pytest.approx(0.5, abs=1e-3)
        assert status["trolley_position_m"] == pytest.approx(0.5, abs=1e-3)
        code, _, err = run_cli("move", "0.5", "--hoist", "2.0", "--socket", str(sock))
        assert code == 3 and "outside the hoist limits" in err


def test_a_lost_swing_sensor_while_hoisting_continues_on_the_model_swing_on_the_moving_rope():
    cfg = with_overrides(HOIST, planner={"kind": "sun-fang-measured"}, daemon={"swing_loss_reaction": "fallback"})
    rig = _moving(cfg)
    rig.run(0.5)
    rig.inject("stop", role="swing")
    lost_at = len(rig.records)
    rig.run(3.0)
    # the model swing follows the true one on the shortening rope (on the start length it is off by 7 mrad)
    error = [abs(r["swing_angle_rad"] - angle) for r, (_, _, angle) in zip(rig.records[lost_at + 5:],
                                                                           rig.drive_trace[lost_at + 5:], strict=True)]
    assert max(error) < 1e-3
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert rig.gw.swing_loss.active and rig.gw.fault is None
    assert rig.records[-1]["trolley_position_m"] == pytest.approx(0.6, abs=1e-3)
    assert rig.records[-1]["rope_length_m"] == pytest.approx(0.4, abs=1e-3)
    true_swing = max(abs(angle) for _, _, angle in rig.drive_trace[-200:])
    assert true_swing < 0.0087     # 0.5°: the model swing on the moving rope was good enough to damp it


def test_a_hoisting_move_naming_an_axis_the_crane_does_not_have_is_refused():
    rig = RecordingRig(HOIST)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    reply = rig.request("move", {"trolley": 0.6, "bridge": 0.3, "hoist": [0.4]})
    assert not reply["ok"] and "unknown: bridge" in reply["error"]
    assert rig.state is GatewayState.HOLDING
