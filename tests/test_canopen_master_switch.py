"""The master switch on CANopen (issue 24): a CiA 401 generic I/O node, its levers on the analog inputs 0x6401
and its enable bit in the digital inputs 0x6000, booted, supervised and played by the simulated node, in
lockstep; `cranegw demo --manual --protocol canopen` as installed."""

from __future__ import annotations

import json
import math
import struct
import subprocess
import sys
from pathlib import Path

import canopen
import pytest

from cranegw.config import CanopenLeverConfig, Config, ConfigError, load_config, with_overrides
from cranegw.config.profile import profile_from_mapping
from cranegw.gateway import GatewayState
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.check import canopen_problems
from cranegw.protocol.canopen.nodes import lever_deflection, master_switch_node
from devtools.harness import CanopenRecordingRig
from sim_drive.canopen.crane import CanopenCrane, SimMasterSwitch401

ROOT = Path(__file__).resolve().parents[1]
CRANEGW = str(Path(sys.executable).parent / "cranegw")
SAMPLE = ROOT / "config" / "manual-release.yaml"
NODE = 10


def _cfg(base: Config | None = None, **master_switch) -> Config:
    cfg = with_overrides(base or Config(), protocol="canopen", manual={"master_switch": True})
    return with_overrides(cfg, canopen={"master_switch": master_switch}) if master_switch else cfg


def _rig(steps: list[dict], cfg: Config | None = None, end_s: float = 30.0) -> CanopenRecordingRig:
    rig = CanopenRecordingRig(cfg or _cfg())
    switch = rig.drive.nodes[rig.cfg.canopen.master_switch.node_id]
    assert isinstance(switch, SimMasterSwitch401)
    switch.profile = profile_from_mapping({"end_s": end_s, "steps": steps})
    rig.enabled()
    return rig


def _deadman(rig: CanopenRecordingRig) -> list[str]:
    return [e.message for e in rig.events if e.kind == "mode" and e.message.startswith("deadman")]


def test_a_lever_reads_its_counts_as_a_deflection_with_its_deadband_and_end_stop():
    lever = CanopenLeverConfig(full_scale_counts=32767, deadband=0.02)
    assert lever_deflection(32767, lever) == 1.0 and lever_deflection(-32768, lever) == -1.0
    assert lever_deflection(0, lever) == 0.0 and lever_deflection(round(0.019 * 32767), lever) == 0.0
    assert lever_deflection(round(0.51 * 32767), lever) == pytest.approx(0.5, abs=1e-4)
    assert lever_deflection(-round(0.51 * 32767), lever) == pytest.approx(-0.5, abs=1e-4)
    assert lever_deflection(1000, CanopenLeverConfig(full_scale_counts=1000, deadband=0.0)) == 1.0


def test_the_node_maps_each_lever_and_the_enable_byte_in_the_configured_tpdo():
    cfg = _cfg(load_config(ROOT / "config" / "canopen-hoist.yaml"), tpdo=2, enable_subindex=1,
               hoist={"subindex": 2}, trolley={"subindex": 3})
    node = master_switch_node(cfg)
    pdo = node.tpdos[0]
    assert pdo.cob_id == 0x280 + NODE and pdo.number == 2 and not pdo.fixed
    assert [e.mapping for e in pdo.entries] == [0x64010310, 0x64010210, 0x60000108]
    twin = canopen_problems(_cfg(load_config(ROOT / "config" / "canopen-hoist.yaml"), hoist={"subindex": 1}))
    assert twin == [f"node {NODE} (master switch): canopen.master_switch.hoist.subindex = 1 "
                    "is also trolley's: each lever needs its own analog input"]
    assert canopen_problems(_cfg()) == []
    with pytest.raises(ConfigError, match="enable_bit"):
        _cfg(enable_bit=8)


def test_the_master_switch_boots_as_a_401_node_and_drives_the_crane_its_enable_bit_the_deadman():
    rig = _rig([{"t_s": 0.0, "enable": True}, {"t_s": 0.5, "enable": True, "trolley": 0.51},
                {"t_s": 3.0, "enable": False, "trolley": 0.51}])
    downloads = {(d[2] << 8 | d[1], d[3]): int.from_bytes(d[4:8], "little") for d in rig.sent(0x600 + NODE)
                 if d[0] & 0xE0 == 0x20}
    uploads = {(d[2] << 8 | d[1], d[3]) for d in rig.sent(0x600 + NODE) if d[0] & 0xE0 == 0x40}
    assert (co.DEVICE_TYPE, 0) in uploads
    assert downloads[(co.PRODUCER_HEARTBEAT, 0)] == rig.cfg.canopen.heartbeat_ms
    assert downloads[(co.TPDO_MAP, 1)] == 0x64010110 and downloads[(co.TPDO_MAP, 2)] == 0x60000108
    assert any(e.message.startswith(f"node {NODE} (master switch): operational") for e in rig.events)
    rig.run(2.5)
    last = rig.records[-1]
    assert rig.gw.mode == "MANUAL" and last["deflection"] == pytest.approx(0.5, abs=1e-4)
    assert last["manual_enable"] is True
    assert last["reference_velocity_m_s"] == pytest.approx(0.5 * rig.cfg.limits.rated_speed_m_s, rel=1e-3)
    assert any(e.kind == "mode" and e.data.get("source") == "master switch" for e in rig.events)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0)
    assert _deadman(rig) == ["deadman: the master switch speed command its enable bit is off: controlled "
                             "anti-sway stop"]
    assert abs(math.degrees(rig.records[-1]["swing_angle_rad"])) < 0.5 and rig.gw.fault is None
    assert not [e.message for e in rig.events if "heartbeat lost" in e.message]


def test_a_deflection_without_the_enable_bit_moves_nothing():
    rig = _rig([{"t_s": 0.0, "enable": False, "trolley": 1.0}])
    rig.run(2.0)
    assert rig.gw.mode != "MANUAL" and rig.state is GatewayState.HOLDING
    assert abs(rig.records[-1]["trolley_position_m"]) < 1e-3
    assert max(abs(r["force_n"]) for r in rig.records[-150:]) < 1.0


def test_its_heartbeat_lost_voids_the_levers_a_controlled_anti_sway_stop_not_a_fault():
    rig = _rig([{"t_s": 0.0, "enable": True, "trolley": 1.0}])
    rig.run(2.0)
    assert rig.records[-1]["reference_velocity_m_s"] > 0.2
    rig.inject("stop", role="master_switch_heartbeat")      # its TPDO still comes, its heartbeat does not
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0), rig.gw.fault
    lost = [e.message for e in rig.events if "heartbeat lost" in e.message]
    assert len(lost) == 1 and lost[0].startswith(f"node {NODE} (master switch): heartbeat lost")
    assert len(_deadman(rig)) == 1 and "enable bit is off" in _deadman(rig)[0]
    assert rig.gw.fault is None and abs(math.degrees(rig.records[-1]["swing_angle_rad"])) < 0.5


def test_its_tpdo_missing_is_the_deadman_not_a_fault():
    rig = _rig([{"t_s": 0.0, "enable": True, "trolley": 1.0}])
    rig.run(2.0)
    rig.inject("stop", role="master_switch")
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0), rig.gw.fault
    assert len(_deadman(rig)) == 1 and "not refreshed" in _deadman(rig)[0]
    assert rig.gw.fault is None


def test_a_node_of_another_profile_is_refused_at_boot():
    rig = CanopenRecordingRig(_cfg())
    rig.inject("device_type", node=NODE, value=0x0000019A)
    assert not rig.run_until(lambda: rig.gw.ready() and not rig.gw.protocol.not_ready(), 1.0)
    assert "profile 410" in rig.gw.protocol.not_ready() and "expected 0x00050191" in rig.gw.protocol.not_ready()


class _ClientNetwork(canopen.Network):
    """python canopen's own SDO client wired straight to the simulated nodes (a client of its own, not the
    gateway's SDO code)."""

    def __init__(self, crane: CanopenCrane):
        super().__init__(None)
        self.crane = crane

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self.crane.on_frame(0.0, can_id, bytes(data))
        for answer_id, answer in self.crane.network.take():
            self.notify(answer_id, bytearray(answer), 0.0)


def test_python_canopens_remote_node_reads_the_simulated_401_node_over_sdo():
    cfg = _cfg()
    crane = CanopenCrane(cfg, profile_from_mapping({"end_s": 1, "steps": [{"t_s": 0.0, "enable": True,
                                                                              "trolley": -0.5}]}))
    crane.network.take()
    crane.nodes[NODE].sample([])
    client = _ClientNetwork(crane)
    node = canopen.RemoteNode(NODE, cfg.canopen.master_switch.eds)
    client.add_node(node)
    assert node.sdo[co.DEVICE_TYPE].raw & 0xFFFF == 401
    assert struct.unpack("<h", node.sdo.upload(co.ANALOG_INPUT_16, 1))[0] == round(-0.5 * 32767)
    assert node.sdo[co.DIGITAL_INPUT_8][1].raw == 1


@pytest.mark.slow
def test_demo_manual_over_canopen_reports_the_release_figures_of_the_dbc_run(tmp_path):
    runs = {}
    for protocol in ("dbc", "canopen"):
        result = subprocess.run([CRANEGW, "demo", "--manual", str(SAMPLE), "--protocol", protocol, "--json",
                                 "--log-dir", str(tmp_path / protocol)], capture_output=True, text=True, timeout=600)
        assert result.returncode == 0, result.stderr
        runs[protocol] = json.loads(result.stdout)
    dbc, canopen_run = runs["dbc"]["release"], runs["canopen"]["release"]
    assert runs["canopen"]["protocol"] == "canopen" and runs["canopen"]["mode"] == "MANUAL"
    assert canopen_run["release_s"] == pytest.approx(dbc["release_s"], abs=0.05)
    for key in ("stop_after_release_s", "stopping_distance_m", "release_to_band_s"):
        assert canopen_run[key] == pytest.approx(dbc[key], rel=0.05), key
    assert canopen_run["swing_after_stop_deg"] < 0.5 and canopen_run["limit_overshoot_m"] == 0.0
    rerun = subprocess.run([CRANEGW, "replay", "--rerun", *runs["canopen"]["log"]], capture_output=True, text=True,
                           timeout=600)
    assert rerun.returncode == 0 and " 0 differ" in rerun.stdout, rerun.stdout + rerun.stderr


@pytest.mark.parametrize("config, lever, key", [("canopen-two-axis.yaml", "bridge", "bridge_deflection"),
                                                ("canopen-hoist.yaml", "hoist", "hoist_deflection")])
def test_the_bridge_and_the_hoist_have_levers_of_their_own(config, lever, key):
    shipped = with_overrides(load_config(ROOT / "config" / config), daemon={"tick_source": "timer"})
    rig = _rig([{"t_s": 0.0, "enable": True, lever: 0.51}], cfg=_cfg(shipped))
    rig.run(1.5)
    last = rig.records[-1]
    assert last[key] == pytest.approx(0.5, abs=1e-4) and last["deflection"] == 0.0
    if lever == "hoist":
        assert last["planned_rope_rate_m_s"] == pytest.approx(0.5 * rig.cfg.hoist.rated_speed_m_s, rel=1e-3)
    else:
        assert last["bridge_reference_velocity_m_s"] == pytest.approx(0.5 * rig.cfg.limits.rated_speed_m_s, rel=1e-3)


def test_sim_drive_as_installed_refuses_a_profile_the_canopen_master_switch_cannot_play(tmp_path):
    bridge = tmp_path / "bridge.yaml"
    bridge.write_text("end_s: 1\nsteps:\n  - {t_s: 0.0, enable: true, bridge: 0.5}\n")
    sim_drive = str(Path(sys.executable).parent / "sim-drive")
    result = subprocess.run([sim_drive, "--protocol", "canopen", "--master-switch", str(bridge), "--bus",
                             "virtual:coms"], capture_output=True, text=True, timeout=120)
    assert result.returncode == 2 and "the crane has no axis bridge" in result.stderr, result.stderr
