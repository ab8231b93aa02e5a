"""Manual mode (issue 24): the speed reference, the swing elimination on it, and the gateway's MANUAL room."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest

from cranegw.config import Config, load_config, with_overrides
from cranegw.core.law import ControlLaw
from cranegw.core.manual import SpeedProfile, SpeedReference, speed_profiles, stopping_distance
from cranegw.core.physics import CraneModel
from cranegw.core.scurve import SCurve
from cranegw.core.sensors import Measurement
from cranegw.gateway import GatewayState
from cranegw.gateway.record import tick_schema
from devtools.harness import RecordingRig

ROOT = Path(__file__).resolve().parents[1]
TWO = load_config(ROOT / "config/two-axis.yaml")
TWO_AXES = ("trolley", "bridge")
CURVE = SCurve(1.2, 0.48, 3.5)
H = 0.005


def _drive(profile: SpeedProfile, demand_at, seconds: float, axes: int = 1):
    """The reference alone, ticked every 5 ms: (t, x, v, a) of each tick."""
    ref = SpeedReference(CURVE, [profile] * axes, H, 0.0, [(0.0, 0.0, 0.0)] * axes)
    out = []
    for k in range(round(seconds / H)):
        t = k * H
        out.append((t, ref.sample(t)))
        ref.follow(t, demand_at(t))
    return ref, out


# ---- the speed reference ------------------------------------------------------------------------------------

@pytest.mark.parametrize("accel, jerk", [(0.3, 0.6), (0.5, 2.0), (1.0, 50.0)])
def test_the_reference_follows_the_speed_within_its_jerk_and_acceleration_bounds_without_overshoot(accel, jerk):
    p = SpeedProfile(1.0, accel, jerk, -1e3, 1e3)
    _, run = _drive(p, lambda t: [0.8 if t < 10.0 else -0.4], 20.0)
    v = [s[0][1] for _, s in run]
    a = [s[0][2] for _, s in run]
    assert max(v) <= 0.8 + 1e-9 and min(v) >= -0.4 - 1e-9
    assert max(abs(x) for x in a) <= accel + 1e-12
    assert max(abs(a2 - a1) / H for a1, a2 in itertools.pairwise(a)) <= jerk * (1 + 1e-9)
    # reached: the time-optimal ramp takes v/A + A/J (jerk up, hold, jerk down; every case here reaches A)
    reach = next(t for (t, s) in run if abs(s[0][1] - 0.8) < 1e-4)
    assert reach <= 0.8 / accel + accel / jerk + 3 * H
    assert v[round(9.99 / H)] == pytest.approx(0.8, abs=1e-9) and v[-1] == pytest.approx(-0.4, abs=1e-9)
    # no chatter once there: the acceleration stays zero
    assert all(x == pytest.approx(0.0, abs=1e-9) for x in a[round(9.0 / H):round(10.0 / H)])


def test_the_demand_is_clamped_to_the_rated_speed():
    _, run = _drive(SpeedProfile(0.25, 0.5, 2.0, -1e3, 1e3), lambda t: [3.0], 3.0)
    assert run[-1][1][0][1] == pytest.approx(0.25, abs=1e-12)


def test_the_stopping_distance_is_the_time_optimal_stops():
    # from cruise: jerk down to −A, hold, jerk back: v²/(2A) + v·A/(2J)
    assert stopping_distance(1.0, 0.0, 0.3, 0.6) == pytest.approx(1 / 0.6 + 0.3 / 1.2)
    # the other cases (short of reaching A, accelerating, braking already) against the reference's own stop
    for v0, a0 in ((0.05, 0.0), (0.3, 0.2), (0.3, -0.25), (0.08, -0.3)):
        p = SpeedProfile(1.0, 0.3, 0.6, -1e3, 1e3)
        ref = SpeedReference(CURVE, [p], H, 0.0, [(0.0, v0, a0)])
        predicted = ref.stopping_positions(0.0)[0]
        for k in range(4000):
            ref.follow(k * H, [0.0])
        assert ref.at_rest()
        assert ref.sample(4000 * H)[0][0] == pytest.approx(predicted, abs=v0 * 2 * H + 1e-6)
    assert stopping_distance(-0.5, 0.0, 0.3, 0.6) == 0.0 and stopping_distance(0.0, 0.0, 0.3, 0.6) == 0.0


@pytest.mark.parametrize("demand", [1.0, -1.0, 0.37, -0.05])
def test_soft_limits_brake_before_the_end_and_never_plan_past_it(demand):
    p = SpeedProfile(1.0, 0.3, 0.6, -2.0, 3.0, 1e-5)
    ref, run = _drive(p, lambda t: [demand], 40.0)
    x = [s[0][0] for _, s in run]
    assert max(x) <= 3.0 and min(x) >= -2.0
    end = 3.0 if demand > 0 else -2.0
    if abs(demand) >= 0.3:
        assert x[-1] == pytest.approx(end, abs=1e-4)          # it got there, and stopped there
    assert ref.at_rest() or abs(run[-1][1][0][1]) == pytest.approx(abs(demand))
    # and away from the limit it follows again at once
    ref.follow(40.0, [-demand])
    assert abs(ref.sample(40.5)[0][1]) > 0.0


def test_a_crane_standing_beyond_a_soft_limit_is_driven_only_back_inside():
    p = SpeedProfile(1.0, 0.3, 0.6, -2.0, 3.0)
    ref = SpeedReference(CURVE, [p], H, 0.0, [(3.2, 0.0, 0.0)])
    for k in range(200):
        ref.follow(k * H, [1.0])
    assert ref.sample(200 * H)[0] == (3.2, 0.0, 0.0)
    for k in range(200, 400):
        ref.follow(k * H, [-1.0])
    assert ref.sample(400 * H)[0][1] < 0.0


def test_two_axes_follow_their_own_speeds():
    p = SpeedProfile(0.5, 0.5, 2.0, -10.0, 10.0)
    _, run = _drive(p, lambda t: [0.5, -0.2] if t < 3.0 else [0.0, 0.0], 6.0, axes=2)
    mid = run[round(2.5 / H)][1]
    assert mid[0][1] == pytest.approx(0.5) and mid[1][1] == pytest.approx(-0.2)
    assert all(v == 0.0 and a == 0.0 for _, v, a in run[-1][1])


# ---- the swing elimination on the operator's speed -------------------------------------------------------------

def _release(cfg: Config, seconds_on: float, planner: str = "sun-fang") -> tuple[list, float]:
    """The law on the crane model: full deflection for `seconds_on`, then let go. (t, x, θ, xc, xr) per tick and
    the time the reference came to rest."""
    cfg = with_overrides(cfg, planner={"kind": planner})
    law = ControlLaw(cfg)
    law.reset(0.0, [0.0])
    law.follow_speeds(speed_profiles(cfg))
    model = CraneModel(cfg.sim.plant(cfg.crane), cfg.sim.model_step_s)
    trace, stopped = [], None
    for k in range(round((seconds_on + 10.0) / H)):
        t = k * H
        m = Measurement(model.trolley_position, model.swing_angle, model.swing_rate)
        (command,) = law.update(t, [m])
        sp = law.planner.setpoints[0]
        trace.append((t, model.trolley_position, model.swing_angle, sp.position, sp.reference_position))
        law.manual.follow(t, [cfg.limits.rated_speed_m_s if t < seconds_on else 0.0])
        if stopped is None and t > seconds_on and law.manual.at_rest():
            stopped = t
        model.advance(command.force, H)
    return trace, stopped


def test_the_swing_elimination_stops_the_lab_crane_quiet_after_the_operator_lets_go():
    trace, stopped = _release(Config(), 4.0)
    after = [abs(math.degrees(th)) for t, _, th, _, _ in trace if t >= stopped + 2.0]
    assert stopped is not None and max(after) < 0.5
    raw, raw_stop = _release(Config(), 4.0, "reference")
    raw_after = [abs(math.degrees(th)) for t, _, th, _, _ in raw if t >= raw_stop + 2.0]
    assert max(raw_after) > 1.0             # the raw ramp leaves the load swinging
    # xc = xr + λ∫θ: the plan ends where the reference stopped (Theorem 1 from rest: ∫θ → 0), and so does the trolley
    assert trace[-1][3] == pytest.approx(trace[-1][4], abs=1e-4)
    assert trace[-1][1] == pytest.approx(trace[-1][4], abs=2e-3)


def test_with_the_swing_elimination_the_plan_stays_inside_the_soft_limit():
    cfg = with_overrides(Config(), limits={"travel_max_m": 1.0})
    trace, _ = _release(cfg, 30.0)
    margin = cfg.manual.limit_margin_m
    assert max(xc for _, _, _, xc, _ in trace) <= 1.0 - margin + 1e-5
    assert max(x for _, x, _, _, _ in trace) <= 1.0
    assert trace[-1][3] == pytest.approx(1.0 - margin, abs=1e-3)


# ---- the gateway's MANUAL room ------------------------------------------------------------------------------------

def _enabled(cfg: Config | None = None) -> RecordingRig:
    rig = RecordingRig(cfg)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    return rig


def _jog(rig: RecordingRig, target, seconds: float, every_s: float = 0.1) -> None:
    for _ in range(round(seconds / every_s)):
        reply = rig.request("jog", target)
        assert reply["ok"], reply
        rig.run(every_s)


def test_jog_drives_at_the_rated_speed_while_refreshed_and_the_deadman_stops_the_crane_quiet():
    rig = _enabled()
    _jog(rig, 1.0, 3.0)
    assert rig.gw.mode == "MANUAL" and rig.state is GatewayState.MOVING
    last = rig.records[-1]
    assert last["mode"] == "MANUAL" and last["deflection"] == 1.0 and last["manual_enable"] is True
    assert last["reference_velocity_m_s"] == pytest.approx(Config().limits.rated_speed_m_s)
    released = rig.t
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0)
    lapse = [e for e in rig.events if e.kind == "mode" and e.message.startswith("deadman")]
    assert len(lapse) == 1 and lapse[0].time - released <= Config().manual.command_timeout_s + 0.1 + 2 * H
    tail = [r for r in rig.records if r["time_s"] > lapse[0].time]
    assert all(r["deflection"] == 0.0 and r["manual_enable"] is False for r in tail)
    assert abs(math.degrees(rig.records[-1]["swing_angle_rad"])) < 0.5
    # the audit keeps the changes, not every refresh
    jogs = [e for e in rig.events if e.kind == "command" and e.data["command"] == "jog"]
    assert len(jogs) == 1


def test_a_deflection_during_an_automatic_move_hands_the_crane_over_bumpless():
    rig = _enabled()
    assert rig.request("move", 1.5)["ok"]
    rig.run(1.5)
    before = rig.records[-1]
    reply = rig.request("jog", -0.5)
    assert reply["ok"]
    rig.step()
    after = rig.records[-1]
    assert any(e.kind == "mode" and e.data.get("override") for e in rig.events)
    # position and velocity of the plan continuous over the hand-over (one tick apart)
    assert after["planned_position_m"] == pytest.approx(before["planned_position_m"] + before["planned_velocity_m_s"]
                                                        * H, abs=1e-4)
    assert after["planned_velocity_m_s"] == pytest.approx(before["planned_velocity_m_s"], abs=0.01)
    assert after["mode"] == "MANUAL" and rig.gw.targets == (None,)
    _jog(rig, 0.5, 3.0)
    assert rig.records[-1]["reference_velocity_m_s"] == pytest.approx(0.15)


def test_a_move_after_manual_driving_takes_over_bumpless_and_settles_on_target():
    rig = _enabled()
    _jog(rig, 0.8, 2.0)
    before = rig.records[-1]
    assert rig.request("move", 0.2)["ok"] and rig.gw.mode == "SEMIAUTOMATIC"
    rig.step()
    after = rig.records[-1]
    assert after["planned_velocity_m_s"] == pytest.approx(before["planned_velocity_m_s"], abs=0.01)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 20.0)
    assert rig.records[-1]["trolley_position_m"] == pytest.approx(0.2, abs=1.5e-3)


def test_stop_in_manual_mode_is_the_anti_sway_stop():
    rig = _enabled()
    _jog(rig, 1.0, 2.0)
    assert rig.request("stop")["ok"]
    rig.run(0.2)
    assert rig.records[-1]["manual_enable"] is False
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0)


@pytest.mark.parametrize("target, why", [
    (1.5, "outside −1 … 1"), ("fast", "finite fraction"), ({"bridge": 0.3}, "unknown: bridge")])
def test_bad_jogs_are_refused_with_the_reason(target, why):
    rig = _enabled()
    reply = rig.request("jog", target)
    assert not reply["ok"] and why in reply["error"]
    assert rig.gw.mode == "SEMIAUTOMATIC"


def test_jog_is_refused_while_disabled_and_a_fault_ends_manual_mode():
    rig = RecordingRig()
    rig.run(0.05)
    assert "enable first" in rig.request("jog", 0.5)["error"]
    rig = _enabled()
    _jog(rig, 0.5, 1.0)
    rig.request("estop")
    rig.step()
    assert rig.state is GatewayState.FAULT and rig.gw.mode == "SEMIAUTOMATIC"
    assert rig.records[-1]["force_n"] == 0.0


def test_two_axes_jog_each_axis_and_the_record_names_them():
    rig = _enabled(TWO)
    _jog(rig, {"trolley": 0.5, "bridge": 1.0}, 2.0)
    last = rig.records[-1]
    assert last["deflection"] == 0.5 and last["bridge_deflection"] == 1.0
    assert last["bridge_reference_velocity_m_s"] == pytest.approx(TWO.limits.rated_speed_m_s)
    assert last["reference_velocity_m_s"] == pytest.approx(0.5 * TWO.limits.rated_speed_m_s)
    schema = tick_schema(TWO_AXES)["properties"]
    assert {"deflection", "bridge_deflection", "bridge_speed_demand_m_s", "mode", "manual_enable"} <= set(schema)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 10.0)
    status = rig.request("status")
    assert status["mode"] == "MANUAL" and set(status["manual"]["deflections"]) == {"trolley", "bridge"}



def test_the_metrics_show_the_mode_and_the_deflections_in_force():
    from cranegw.daemon.metrics import _ReadAtScrape

    rig = _enabled(TWO)
    _jog(rig, {"trolley": -0.25, "bridge": 0.5}, 0.5)
    families = {f.name: f for f in _ReadAtScrape(rig.gw, "crane", None).collect()}
    modes = {s.labels["mode"]: s.value for s in families["cranegw_mode"].samples}
    assert modes == {"MANUAL": 1.0, "SEMIAUTOMATIC": 0.0, "BYPASS_ON": 0.0}
    deflections = {s.labels["axis"]: s.value for s in families["cranegw_deflection"].samples}
    assert deflections == {"trolley": -0.25, "bridge": 0.5}


HOIST = load_config(ROOT / "config/hoist.yaml")


def test_the_hoist_follows_its_deflection_and_stops_at_its_limit_and_when_released():
    rig = _enabled(HOIST)
    start = rig.records[-1]["rope_length_m"]
    _jog(rig, {"trolley": 0.5, "hoist": -1.0}, 2.0)
    last = rig.records[-1]
    assert last["hoist_deflection"] == -1.0 and last["mode"] == "MANUAL"
    assert last["planned_rope_rate_m_s"] == pytest.approx(-HOIST.hoist.rated_speed_m_s)
    assert last["rope_length_m"] < start - 0.2
    _jog(rig, {"hoist": -1.0}, 4.0)                      # on up to the upper hoist limit: it stops there
    shortest = min(r["planned_rope_length_m"] for r in rig.records)
    assert shortest >= HOIST.hoist.rope_length_min_m
    assert rig.records[-1]["planned_rope_length_m"] == pytest.approx(HOIST.hoist.rope_length_min_m, abs=1e-3)
    assert rig.run_until(lambda: rig.state is GatewayState.HOLDING, 15.0), rig.gw.fault
    assert rig.records[-1]["hoist_deflection"] == 0.0 and rig.gw.fault is None
    assert rig.request("status")["manual"]["hoist_deflection"] == 0.0


def test_a_hoist_deflection_on_a_crane_without_a_hoist_is_refused():
    rig = _enabled()
    reply = rig.request("jog", {"trolley": 0.2, "hoist": 0.5})
    assert not reply["ok"] and "no hoist drive" in reply["error"]
