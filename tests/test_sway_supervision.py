"""Sway supervision (issue 24): no automatic start while the load swings too much, and the growing-oscillation
monitor's controlled stop."""

from __future__ import annotations

import math

import pytest

from cranegw.config import Config, ConfigError, with_overrides
from cranegw.gateway import GatewayState
from cranegw.gateway.swingmonitor import GrowingSwing
from devtools.harness import RecordingRig

SWINGING = with_overrides(Config(), planner={"start_swing_limit_deg": 1.0}, sim={"initial_swing_deg": 3.0})


def _enabled(cfg: Config, planner: str | None = None) -> RecordingRig:
    rig = RecordingRig(cfg, planner)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    return rig


def test_a_move_is_refused_while_the_load_swings_beyond_the_start_limit_and_accepted_once_quiet():
    rig = _enabled(SWINGING)
    reply = rig.request("move", 0.6)
    assert not reply["ok"] and "planner.start_swing_limit_deg = 1°" in reply["error"]
    assert rig.state is GatewayState.HOLDING
    quiet = _enabled(with_overrides(SWINGING, sim={"initial_swing_deg": 0.5}))
    assert quiet.request("move", 0.6)["ok"]
    # a retarget during a move is no start
    quiet.run(1.0)
    assert quiet.request("move", 0.4)["ok"]


def test_a_planner_that_damps_the_measured_swing_may_be_configured_to_start_anyway():
    assert not _enabled(SWINGING, "sun-fang-measured").request("move", 0.6)["ok"]
    anyway = with_overrides(SWINGING, planner={"start_with_swing": True, "kind": "sun-fang-measured"})
    assert _enabled(anyway, "sun-fang-measured").request("move", 0.6)["ok"]
    with pytest.raises(ConfigError, match="only sun-fang-measured damps the measured swing"):
        with_overrides(anyway, planner={"kind": "sun-fang"})        # its swing is the model's: no


def test_the_monitor_counts_growing_peaks_per_period_above_its_floor():
    cfg = with_overrides(Config(), planner={"growing_swing_periods": 3, "growing_swing_floor_deg": 0.2})
    monitor = GrowingSwing(cfg)
    period = 2 * math.pi * math.sqrt(0.75 / 9.8)
    t, reason = 0.0, None
    while reason is None and t < 60.0:
        amplitude = math.radians(0.1) * math.exp(0.15 * t)
        reason = monitor.update(t, [amplitude * math.sin(2 * math.pi * t / period)], [0.0], 0.75)
        t += 0.005
    assert reason is not None and "grew for 3 pendulum periods" in reason
    assert math.radians(0.2) < math.radians(0.1) * math.exp(0.15 * t) < math.radians(3.0)
    steady = GrowingSwing(cfg)
    assert all(steady.update(k * 0.005, [0.02 * math.sin(k * 0.005 * 2 * math.pi / period)], [0.0], 0.75) is None
               for k in range(6000))


def test_a_swing_pumped_by_the_plant_grows_and_the_gateway_makes_a_controlled_stop():
    slow = {"reference.k1_per_s": 0.06, "reference.k2_per_m": 0.024}
    cfg = with_overrides(Config(), planner={"growing_swing_periods": 3, "growing_swing_floor_deg": 0.3, **slow})
    rig = _enabled(cfg)
    assert rig.request("move", 1.5)["ok"]
    for _ in range(round(30.0 / rig.period)):
        if any(e.kind == "sway" for e in rig.events):
            break
        _, _, _, rate = rig.drive.model.axis_states()[0]
        rig.drive.model.impulse(0.0002 * math.copysign(1.0, rate))   # in phase with the swing: it grows
        rig.step()
    sway = [e for e in rig.events if e.kind == "sway"]
    assert len(sway) == 1 and "growing oscillation" in sway[0].message
    assert any(e.kind == "target" and e.message.startswith("growing oscillation: target") for e in rig.events)
    assert rig.gw.targets[0] < 1.5 and rig.gw.fault is None


def test_without_a_configured_monitor_nothing_watches():
    assert not GrowingSwing(Config()).enabled
    assert Config().planner.start_swing_limit_deg is None


@pytest.mark.parametrize("periods", [0, 101])
def test_the_monitor_periods_are_bounded(periods):
    from cranegw.config import config_from_mapping
    with pytest.raises(ConfigError):
        config_from_mapping({"planner": {"growing_swing_periods": periods}})


# ---- the anti-sway bypass (BYPASS_ON) ---------------------------------------------------------------------

def test_the_bypass_is_selected_with_its_reason_speed_limited_and_logged():
    cfg = with_overrides(Config(), planner={"kind": "sun-fang-measured"})
    rig = _enabled(cfg)
    refused = rig.request("bypass", "")
    assert not refused["ok"] and "needs its reason" in refused["error"]
    assert rig.request("bypass", "swing sensor failed")["ok"]
    assert rig.gw.mode == "BYPASS_ON" and rig.gw.law.planner.kind == "reference"
    events = [e for e in rig.events if e.kind == "mode"]
    assert events[-1].data["reason"] == "swing sensor failed" and events[-1].data["new"] == "BYPASS_ON"
    for _ in range(30):                                   # manual driving at a quarter of the rated speed
        assert rig.request("jog", 1.0)["ok"]
        rig.run(0.1)
    fraction = cfg.manual.bypass_speed_fraction
    assert rig.records[-1]["reference_velocity_m_s"] == pytest.approx(fraction * cfg.limits.rated_speed_m_s)
    assert rig.records[-1]["mode"] == "BYPASS_ON" and rig.request("status")["bypass"] == "swing sensor failed"
    assert not rig.request("bypass", None)["ok"]          # not while moving

    def plan_at_rest() -> bool:
        return rig.records[-1]["planned_velocity_m_s"] == 0.0 and rig.records[-1]["planned_acceleration_m_s2"] == 0.0

    assert rig.run_until(plan_at_rest, 20.0)              # the load swings on: nothing damps it
    assert abs(math.degrees(rig.records[-1]["swing_angle_rad"])) > 0.5 or rig.state is GatewayState.HOLDING
    start = len(rig.records)
    assert rig.request("move", 0.1)["ok"] and rig.gw.mode == "BYPASS_ON"
    rig.step()
    assert rig.run_until(plan_at_rest, 30.0)
    top = max(abs(r["reference_velocity_m_s"]) for r in rig.records[start:])
    assert 0.0 < top <= fraction * cfg.limits.rated_speed_m_s + 1e-9
    assert rig.request("bypass", None)["ok"]
    assert rig.gw.mode == "SEMIAUTOMATIC" and rig.gw.law.planner.kind == "sun-fang-measured"


def test_manual_driving_after_the_swing_sensor_failed_needs_the_bypass():
    cfg = with_overrides(Config(), planner={"kind": "sun-fang-measured"})
    rig = _enabled(cfg)
    rig.inject("stop", role="swing")
    rig.run(0.2)
    assert rig.gw.swing_loss.active
    assert "bypass the anti-sway" in rig.request("jog", 0.5)["error"]
    assert rig.request("bypass", "swing sensor failed")["ok"]
    assert rig.request("jog", 0.5)["ok"] and rig.state is GatewayState.MOVING
