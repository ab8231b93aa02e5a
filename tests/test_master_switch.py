"""The master switch on the bus (issue 24): the DBC MasterSwitch frame, its supervision, the simulated master
switch playing a profile, and `cranegw demo --manual`."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from cranegw.config import Config, ConfigError, load_config, with_overrides
from cranegw.config.profile import load_profile, profile_from_mapping
from cranegw.gateway import GatewayState
from cranegw.protocol.dbc.codec import codec_for
from devtools.harness import RecordingRig
from sim_drive.node import SimMasterSwitch

ROOT = Path(__file__).resolve().parents[1]
CRANEGW = str(Path(sys.executable).parent / "cranegw")
SAMPLE = ROOT / "config" / "manual-release.yaml"


def _rig(steps: list[dict], end_s: float = 30.0, cfg=None) -> RecordingRig:
    rig = RecordingRig(with_overrides(cfg or Config(), manual={"master_switch": True}))
    profile = profile_from_mapping({"end_s": end_s, "steps": steps})
    rig.drive.master_switch = SimMasterSwitch(rig.drive.codec, profile, rig.drive.axes)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    return rig


def test_the_master_switch_drives_the_crane_and_its_enable_bit_is_the_deadman():
    rig = _rig([{"t_s": 0.0, "enable": True}, {"t_s": 0.5, "enable": True, "trolley": 0.5},
                {"t_s": 3.0, "enable": False, "trolley": 0.5}])
    rig.run(2.9)
    last = rig.records[-1]
    assert rig.gw.mode == "MANUAL" and last["deflection"] == 0.5 and last["manual_enable"] is True
    assert last["reference_velocity_m_s"] == pytest.approx(0.15)
    assert any(e.kind == "mode" and e.data.get("source") == "master switch" for e in rig.events)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0)
    lapse = [e.message for e in rig.events if e.kind == "mode" and e.message.startswith("deadman")]
    assert lapse == ["deadman: the master switch speed command its enable bit is off: controlled anti-sway stop"]
    assert abs(math.degrees(rig.records[-1]["swing_angle_rad"])) < 0.5


def test_a_master_switch_gone_silent_stops_the_crane_like_a_released_one():
    rig = _rig([{"t_s": 0.0, "enable": True, "trolley": 1.0}])
    rig.run(2.0)
    assert rig.records[-1]["reference_velocity_m_s"] > 0.2
    rig.inject("stop", role="master_switch")
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0)
    lapse = [e.message for e in rig.events if e.kind == "mode" and e.message.startswith("deadman")]
    assert len(lapse) == 1 and "not refreshed" in lapse[0]
    assert rig.gw.fault is None


def test_corrupted_master_switch_frames_are_rejected_and_fault_in_a_row():
    rig = _rig([{"t_s": 0.0, "enable": True}, {"t_s": 0.2, "enable": True, "trolley": 1.0}])
    rig.run(1.0)
    rig.inject("flip", role="master_switch", count=3)
    assert rig.run_until(lambda: rig.state is GatewayState.FAULT, 2.0)
    assert "master_switch" in rig.gw.fault and "bad frames in a row" in rig.gw.fault
    assert rig.records[-1]["force_n"] == 0.0


def test_enable_needs_no_master_switch_and_an_idle_one_leaves_automatic_moves_alone():
    rig = _rig([{"t_s": 0.0, "enable": False, "trolley": 0.7}])   # deflected, not enabled: no command
    assert rig.request("move", 0.3)["ok"]
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert rig.gw.mode == "SEMIAUTOMATIC"
    assert rig.records[-1]["trolley_position_m"] == pytest.approx(0.3, abs=1.5e-3)
    plain = RecordingRig(with_overrides(Config(), manual={"master_switch": True}))
    plain.run(0.05)
    assert plain.request("enable")["ok"]       # no master switch on the bus at all
    assert "master_switch" not in RecordingRig().gw.inputs     # not configured: no input


def test_the_two_axis_master_switch_carries_the_bridge():
    cfg = load_config(ROOT / "config" / "two-axis.yaml")
    rig = _rig([{"t_s": 0.0, "enable": True, "bridge": 1.0, "trolley": -0.0}], cfg=cfg)
    rig.run(2.0)
    assert rig.records[-1]["bridge_deflection"] == 1.0
    assert rig.records[-1]["bridge_reference_velocity_m_s"] == pytest.approx(cfg.limits.rated_speed_m_s)


def test_the_master_switch_of_a_crane_with_a_hoist_carries_the_hoist():
    cfg = load_config(ROOT / "config" / "hoist.yaml")
    rig = _rig([{"t_s": 0.0, "enable": True, "hoist": 0.5}], cfg=cfg)
    rig.run(2.0)
    last = rig.records[-1]
    assert last["hoist_deflection"] == 0.5
    assert last["planned_rope_rate_m_s"] == pytest.approx(0.5 * cfg.hoist.rated_speed_m_s)
    assert last["rope_length_m"] > cfg.crane.rope_length_m + 0.05
    with pytest.raises(ValueError, match="no axis hoist"):
        SimMasterSwitch(codec_for(load_config(None)), profile_from_mapping(
            {"end_s": 1, "steps": [{"t_s": 0.0, "hoist": 0.5}]}), ("trolley",))


@pytest.mark.parametrize("data, why", [
    ({"steps": [{"t_s": 0.0}]}, "end_s must be"),
    ({"end_s": 5, "steps": [{"t_s": 1.0}, {"t_s": 0.5}]}, "not after the step before"),
    ({"end_s": 5, "steps": [{"t_s": 0.0, "trolley": 1.5}]}, "fraction −1 … 1"),
    ({"end_s": 5, "steps": [{"t_s": 0.0, "winch": 0.5}]}, "unknown key 'winch'"),
    ({"end_s": 5, "steps": [{"t_s": 0.0, "enable": "yes"}]}, "enable must be true or false"),
])
def test_bad_profiles_are_refused_naming_the_problem(data, why):
    with pytest.raises(ConfigError, match=why):
        profile_from_mapping(data)


def test_the_sample_profile_loads_and_a_profile_must_fit_the_crane():
    profile = load_profile(SAMPLE)
    assert profile.release_time() == 5.0 and profile.at(2.0, ("trolley",)) == ((1.0,), True)
    bridge = profile_from_mapping({"end_s": 1, "steps": [{"t_s": 0.0, "bridge": 0.5}]})
    with pytest.raises(ValueError, match="no axis bridge"):
        SimMasterSwitch(codec_for(load_config(None)), bridge, ("trolley",))


@pytest.mark.slow
def test_demo_manual_reports_the_release_figures_of_the_sample_profile(tmp_path):
    result = subprocess.run([CRANEGW, "demo", "--manual", str(SAMPLE), "--json", "--log-dir", str(tmp_path)],
                            capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stderr
    out = json.loads(result.stdout)
    release = out["release"]
    assert out["mode"] == "MANUAL" and out["protocol"] == "dbc"
    assert release["release_s"] == pytest.approx(5.0, abs=0.1)
    assert release["stopping_distance_m"] > 0.1 and release["limit_overshoot_m"] == 0.0
    assert release["swing_after_stop_deg"] < 0.5
    assert Path(out["log"][0]).exists()


def test_demo_manual_refuses_canopen_and_a_bad_profile(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("end_s: -1\nsteps: []\n")
    result = subprocess.run([CRANEGW, "demo", "--manual", str(bad)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "end_s must be" in result.stderr
    result = subprocess.run([CRANEGW, "demo", "--manual", str(SAMPLE), "--protocol", "canopen",
                             "--log-dir", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "dbc protocol only" in result.stderr
