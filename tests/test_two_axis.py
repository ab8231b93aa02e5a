"""Two axes (the paper's Remark 3): the 3-D crane, planar planners, the gateway over both axes, CLI and log."""

import asyncio
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cranegw.analysis import replay
from cranegw.analysis.simulation import simulate
from cranegw.cli.demo import run_demo
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, ConfigError, CraneConfig, config_from_mapping, load_config, with_overrides
from cranegw.core.physics import CraneModel, CraneModel3D
from cranegw.core.planner import SunFangPlanner, make_planner
from cranegw.core.scurve import SCurve
from cranegw.gateway import GatewayState
from cranegw.log.reader import log_files
from cranegw.protocol.dbc.codec import FrameCodec
from cranegw.protocol.dbc.roles import TWO_AXIS_ROLES
from devtools.harness import RecordingRig

ROOT = Path(__file__).resolve().parents[1]
TWO = load_config(ROOT / "config/two-axis.yaml")
PAPER = Config()
NO_FRICTION = CraneConfig(friction_coulomb_n=0.0, friction_kr_n_s2_m2=0.0)


def _kind(cfg: Config, kind: str) -> Config:
    return with_overrides(cfg, planner={"kind": kind})


# ---- the 3-D crane -------------------------------------------------------------------------------------------

def test_the_3d_crane_without_lateral_swing_is_the_2d_crane():
    crane = PAPER.crane
    flat, spatial = CraneModel(crane, 0.001, 0.05), CraneModel3D(crane, 20.0, crane, crane, 0.001, 0.05, 0.0)
    for k in range(1000):
        force = 5.0 * math.sin(0.01 * k)
        flat.advance(force, 0.005)
        spatial.advance((force, 0.0), 0.005)
    assert spatial.positions[0] == pytest.approx(flat.trolley_position, abs=1e-12)
    assert spatial.swing_angles[0] == pytest.approx(flat.swing_angle, abs=1e-12)
    assert spatial.positions[1] == 0.0 and spatial.swing_angles[1] == 0.0


def test_the_3d_crane_keeps_its_energy_without_forces_and_friction():
    model = CraneModel3D(NO_FRICTION, 20.0, NO_FRICTION, NO_FRICTION, 0.0005, 0.2, 0.15)
    model.velocities, model.swing_rates = [0.3, -0.2], [0.4, -0.3]
    start = model.energy()
    for _ in range(2000):
        model.advance((0.0, 0.0), 0.005)
    assert model.energy() == pytest.approx(start, rel=1e-9)
    assert max(abs(a) for a in model.swing_angles) > 0.05          # it really swung in both directions


def test_a_gust_along_y_swings_the_payload_only_in_y():
    model = CraneModel3D(PAPER.crane, 20.0, PAPER.crane, PAPER.crane)
    model.payload_impulse(0.0, 0.5)
    assert model.swing_rates[1] > 0.0 and model.swing_rates[0] == 0.0
    assert model.velocities[0] == 0.0


# ---- planners ------------------------------------------------------------------------------------------------

def test_remark_3_components_alone_never_increase_v3d():
    """V3d = ½·l·Cy²·θ̇x² + ½·l·θ̇y² + g·(1 − Cx·Cy) is non-increasing with ẍr = ÿr = 0."""
    p = SunFangPlanner(SCurve(1.2, 0.48, 3.5), (8.0, 8.0), 0.75, 9.8, 0.005)
    p.reset(0.0, (0.0, 0.0))
    p.theta, p.theta_rate = [math.radians(6.0), math.radians(-4.0)], [0.2, 0.3]
    energy = []
    for k in range(1, 2001):
        p.step(k * 0.005)
        (th, ph), (om, pr) = p.theta, p.theta_rate
        energy.append(0.5 * 0.75 * math.cos(ph) ** 2 * om ** 2 + 0.5 * 0.75 * pr ** 2
                      + 9.8 * (1 - math.cos(th) * math.cos(ph)))
    e = np.array(energy)
    assert np.all(np.diff(e) <= 1e-12) and e[-1] < 1e-6 * e[0]


@pytest.mark.parametrize("kind", ["reference", "sun-fang", "sun-fang-measured", "zv", "zvd"])
def test_every_planner_moves_both_axes_along_the_line_and_ends_at_the_target(kind):
    result = simulate(_kind(TWO, kind), (0.6, 0.4), 15.0, kinematic=True)
    m = result.metrics
    assert max(abs(a.final_error_m) for a in m.axes.values()) <= 1e-4          # ≤ 0.1 mm per axis
    assert m.path_deviation_max_m <= 0.006                                      # ≤ 1 % of the 0.72 m move
    trace = result.trace
    start = np.flatnonzero(np.hypot(trace.array("trolley_position_m"), trace.array("bridge_position_m")) > 1e-4)[0]
    ref = np.column_stack([trace.array("reference_position_m"), trace.array("bridge_reference_position_m")])
    assert np.abs(ref[start:, 0] * 0.4 - ref[start:, 1] * 0.6).max() < 1e-9      # the reference on the line
    curve = SCurve(1.2, 0.48, 3.5)
    velocity = np.gradient(ref, 0.005, axis=0)
    assert np.hypot(*velocity.T).max() <= curve.velocity_bound_m_s                 # the vector speed keeps kv
    assert np.hypot(*np.gradient(velocity, 0.005, axis=0).T).max() <= curve.acceleration_bound_m_s2 * 1.01
    if kind != "reference":
        assert m.residual_swing_deg < 0.5


def test_a_pure_x_move_on_the_two_axis_crane_matches_the_one_axis_crane():
    one = simulate(PAPER, 0.6, 15.0).metrics
    two = simulate(TWO, (0.6, 0.0), 15.0).metrics
    for key in ("theta_max_deg", "ts_s", "force_max_n"):
        assert getattr(two, key) == pytest.approx(getattr(one, key), rel=0.01), key
    assert two.axes["bridge"].theta_max_deg == 0.0


def test_a_planar_retarget_mid_move_keeps_the_plan_continuous():
    p = make_planner(_kind(TWO, "sun-fang"))
    p.retarget((0.6, 0.4))
    previous = None
    for k in range(6001):
        if k == 500:
            p.retarget((0.2, 0.9))
        sps = p.step(k * 0.005)
        now = [(sp.position, sp.velocity) for sp in sps]
        if previous is not None:
            for (x0, v0), (x1, v1) in zip(previous, now, strict=True):
                assert abs(x1 - x0) < 0.005 and abs(v1 - v0) < 0.05
        previous = now
    assert [sp.position for sp in sps] == pytest.approx([0.2, 0.9], abs=1e-4)


# ---- config --------------------------------------------------------------------------------------------------

def test_the_3d_gain_condition_is_checked_at_load():
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"axes": {"bridge": {"carriage_mass_kg": 20.0, "swing_gain": 1.01}}})
    assert "axes.bridge.swing_gain" in str(err.value) and "1.0154" in str(err.value)
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"axes": {"trolley": {"swing_gain": 1.02}, "bridge": {"carriage_mass_kg": 20.0}}})
    assert "1/cos²(θ_limit) = 1.0311" in str(err.value)
    with pytest.raises(ConfigError, match="carriage_mass_kg: a value is required"):
        config_from_mapping({"axes": {"bridge": {}}})
    with pytest.raises(ConfigError, match=r"axes\.hoist: unknown"):
        config_from_mapping({"axes": {"hoist": {}}})


def test_a_two_axis_mapping_must_carry_the_bridge():
    roles = {k: v for k, v in TWO_AXIS_ROLES.items() if k != "bridge_command"}
    with pytest.raises(ConfigError, match="role bridge_command is missing"):
        FrameCodec(with_overrides(TWO, frames={"roles": roles}).frames, two_axes=True)


# ---- the gateway over both axes ------------------------------------------------------------------------------

def _moving_rig() -> RecordingRig:
    rig = RecordingRig(TWO)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    assert rig.request("move", {"trolley": 0.6, "bridge": 0.4})["ok"]
    return rig


def test_both_axes_settle_together_and_status_shows_both():
    rig = _moving_rig()
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    status = rig.request("status")
    assert status["settled"] and set(status["axes"]) == {"trolley", "bridge"}
    assert status["axes"]["bridge"]["position_m"] == pytest.approx(0.4, abs=1e-3)
    assert status["axes"]["trolley"]["position_m"] == pytest.approx(0.6, abs=1e-3)
    record = rig.records[-1]
    assert record["bridge_position_m"] == pytest.approx(0.4, abs=1e-3) and "bridge_encoder_age_s" in record


def test_a_fault_on_the_bridge_faults_both_axes_with_zero_force_on_both():
    rig = _moving_rig()
    rig.run(1.0)
    rig.inject("stop", role="bridge_encoder")
    rig.run(0.1)
    assert rig.state is GatewayState.FAULT and "bridge encoder" in rig.gw.fault
    rig.run(0.05)
    assert all(drive.force == 0.0 for drive in rig.drive.drives)
    assert rig.records[-1]["force_n"] == 0.0 and rig.records[-1]["bridge_force_n"] == 0.0


@pytest.mark.parametrize(("kind", "role", "keys", "reason"), [
    ("stop", "bridge_status", {}, "bridge drive status: no valid frame for 20.0 ms"),
    ("stop", "bridge_drive_heartbeat", {}, "bridge drive heartbeat: none for"),
    ("flip", "bridge_encoder", {"count": 3}, "bridge_encoder: 3 bad frames in a row (crc_error)"),
])
def test_every_supervised_bridge_input_faults_both_axes(kind, role, keys, reason):
    rig = _moving_rig()
    rig.run(1.0)
    rig.inject(kind, role=role, **keys)
    rig.run(0.3)
    assert rig.state is GatewayState.FAULT and reason in rig.gw.fault
    assert all(drive.force == 0.0 for drive in rig.drive.drives)


def test_a_frame_with_the_bridge_command_id_from_another_node_is_a_masquerade():
    rig = _moving_rig()
    bridge_command = FrameCodec(TWO.frames, two_axes=True).arbitration_id("bridge_command")
    assert rig.gw.on_frame(rig.t, bridge_command, bytes(6), False) == "masquerade"
    rig.run(0.05)
    assert rig.state is GatewayState.FAULT and f"0x{bridge_command:03X}" in rig.gw.fault


def test_the_bridge_drive_reporting_a_fault_names_the_bridge():
    rig = _moving_rig()
    rig.run(0.5)
    bridge_command = FrameCodec(TWO.frames, two_axes=True).arbitration_id("bridge_command")
    for _ in range(3):                           # corrupted commands reach the bridge drive alone
        rig.drive.on_frame(rig.drive.t, bridge_command, bytes(6))
    rig.run(0.05)
    assert rig.state is GatewayState.FAULT
    assert rig.gw.fault == "bridge drive reports FAULT (COMMAND_INVALID)"
    assert [drive.force for drive in rig.drive.drives] == [0.0, 0.0]


def test_the_bridge_position_is_checked_against_the_bridge_travel_limits_and_y_swing_against_the_swing_limit():
    narrow = with_overrides(TWO, axes={**{k: dataclasses.asdict(v) for k, v in TWO.axes.items()},
                                       "bridge": {**dataclasses.asdict(TWO.axes["bridge"]), "travel_max_m": 0.3}})
    rig = RecordingRig(narrow)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    assert rig.request("move", {"trolley": 0.6, "bridge": 0.4})["error"].startswith(
        "bridge target 0.4 m outside the travel limits")
    rig.drive.model.positions[1] = 0.35          # pushed past its limit from outside
    rig.run(0.05)
    assert rig.state is GatewayState.FAULT and "bridge position 0.35" in rig.gw.fault
    swung = RecordingRig(with_overrides(TWO, sim={"initial_swing_y_deg": 31.0}))
    swung.run(0.05)
    assert swung.state is GatewayState.FAULT and "swing angle in y 31.00° beyond the physical limit 30°" in \
        swung.gw.fault


def test_a_two_axis_crane_refuses_a_target_for_one_axis():
    rig = _moving_rig()
    reply = rig.request("move", 0.3)
    assert not reply["ok"] and "trolley, bridge" in reply["error"]
    reply = rig.request("move", {"trolley": 0.3, "bridge": 2.5})
    assert not reply["ok"] and "bridge target 2.5 m outside the travel limits" in reply["error"]


# ---- over CAN, the log and the command line ------------------------------------------------------------------

def test_the_two_axis_demo_settles_both_axes_within_1_mm_and_reruns_bit_for_bit(tmp_path):
    result = asyncio.run(run_demo(TWO, (0.6, 0.4), 12.0, log_dir=str(tmp_path)))
    m = result.metrics
    assert all(abs(a.final_error_m) <= 1e-3 for a in m.axes.values()) and m.residual_swing_deg < 0.5
    files = log_files([str(tmp_path)])
    rerun = replay.rerun(files, replay.config_of(files))
    assert rerun.ticks > 2000 and rerun.differing == 0
    summary = replay.analyse(replay.load_run(files), replay.SettleRule.from_config(TWO),
                             ("trolley", "bridge"))
    (move,) = summary["moves"]
    assert move["target_m"] == [0.6, 0.4] and "path_deviation_max_m" in move and set(move["axes"]) == {
        "trolley", "bridge"}


def test_the_command_line_takes_one_target_per_axis(capsys, tmp_path):
    config = str(ROOT / "config/two-axis.yaml")
    assert cli_main(["simulate", "--config", config, "--target", "0.6", "0.4", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["target_m"] == [0.6, 0.4] and out["final_error_m"] < 1e-3 and "bridge" in out["axes"]
    assert cli_main(["simulate", "--config", config, "--target", "0.6"]) == 2
    assert "one per axis (trolley, bridge)" in capsys.readouterr().err
    assert cli_main(["simulate", "--target", "0.6", "--json"]) == 0        # one axis: as it always was
    assert json.loads(capsys.readouterr().out)["target_m"] == 0.6
    assert cli_main(["simulate", "--config", config, "--target", "0.6", "0.4", "--plot", str(tmp_path / "p.png")]) == 0
    assert (tmp_path / "p.png").stat().st_size > 10_000
