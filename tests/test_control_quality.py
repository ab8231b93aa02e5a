"""Issue 18: no force chatter at standstill, λ scheduled by ζ, the minimum-time bound and its planner."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.bound import MoveLimits, discretise, feasible_jerk, minimum_time, move_limits, reference_peaks
from bench.tune import Candidate
from cranegw.analysis.simulation import simulate
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, ConfigError, config_from_mapping, load_config, with_overrides
from cranegw.core.estimator import RateEstimator, SwingAngleFusion, VelocityObserver
from cranegw.core.law import ControlLaw
from cranegw.core.metrics import force_reversals, standstill_force
from cranegw.core.planner import make_planner
from cranegw.core.sensors import Measurement
from cranegw.gateway import GatewayState
from devtools.harness import RecordingRig

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "config"


def _standstill(cfg: Config):
    result = simulate(cfg, 0.6, 20.0)
    tr = result.trace
    return result.metrics, standstill_force(tr.array("time_s"), tr.array("force_n"), result.metrics.ts_s)


# ---- the chatter goal -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", [None, "tuned-low-swing.yaml", "tuned-fast-settling.yaml", "min-time.yaml"])
def test_shipped_configs_do_not_chatter_at_standstill_and_still_position(name):
    """With 10 µm counts: Fa varies < 2 N per 6 s once settled, never reverses beyond ±0.05 N, and the
    trolley ends within 0.1 mm (the built-in defaults and every shipped config but the paper's exact law)."""
    cfg = load_config(CONFIGS / name if name else None)
    metrics, still = _standstill(cfg)
    assert still.variation_n_per_6s is not None and still.variation_n_per_6s < 2.0
    assert still.reversals == 0
    assert abs(metrics.final_error_m) <= 1e-4


def test_the_papers_law_chatters_and_the_planned_feedforward_does_not():
    paper = load_config(CONFIGS / "paper.yaml")
    assert paper.controller.friction_compensation == "measured"
    _, measured = _standstill(paper)
    _, planned = _standstill(with_overrides(paper, controller={"friction_compensation": "planned",
                                                               "velocity_estimator": "observer"}))
    assert measured.variation_n_per_6s > 20.0 and measured.reversals >= 5
    assert planned.variation_n_per_6s < measured.variation_n_per_6s / 20.0


def test_paper_yaml_reproduces_the_table_i_figures_of_the_papers_move():
    """docs/BENCHMARKS.md, "The paper's move", closed loop, sun-fang: the paper's exact law unchanged."""
    m = simulate(load_config(CONFIGS / "paper.yaml"), 0.6, 15.0).metrics
    assert round(m.final_error_m * 1000, 3) == -0.022
    assert round(m.theta_max_deg, 2) == 1.37
    assert round(m.ts_s, 2) == 8.10
    assert round(m.force_max_n, 2) == 5.85
    assert round(m.force_sq_integral_n2s, 1) == 112.0


def test_legacy_boolean_friction_compensation_keeps_its_meaning(tmp_path):
    path = tmp_path / "old.yaml"
    path.write_text("controller:\n  friction_compensation: true\n")
    assert load_config(path).controller.friction_compensation == "measured"
    path.write_text("controller:\n  friction_compensation: false\n")
    assert load_config(path).controller.friction_compensation == "off"
    path.write_text("controller:\n  friction_compensation: maybe\n")
    with pytest.raises(ConfigError, match="must be one of planned, measured, off"):
        load_config(path)


def _friction(v: float) -> float:
    return 4.4 * math.tanh(v / 0.01) - 0.5 * abs(v) * v


@pytest.mark.parametrize("mode", ["planned", "measured", "off"])
def test_friction_feedforward_acts_on_the_plan_the_measurement_or_not_at_all(mode):
    law = ControlLaw(with_overrides(Config(), controller={"friction_compensation": mode}))
    law.retarget((0.6,))
    (sp,) = law.planner.setpoints
    for k in range(400):                        # the trolley 1 mm behind the last plan, no swing
        (command,) = law.update(k * 0.005, (Measurement(sp.position - 0.001, 0.0, 0.0),))
    expected = {"planned": _friction(sp.velocity), "measured": _friction(law.velocities[0]), "off": 0.0}[mode]
    assert command.friction_term == pytest.approx(expected, abs=1e-12)
    assert sp.velocity != pytest.approx(law.velocities[0], rel=1e-6)


def test_reversals_count_swings_through_the_band_only():
    assert force_reversals([0.0, 0.04, -0.04, 0.049, -0.03]) == 0
    assert force_reversals([0.1, 0.0, -0.06, 0.02, 0.07, -0.2]) == 3
    t = np.arange(0, 20.0, 0.005)
    assert standstill_force(t, np.zeros_like(t), None).variation_n_per_6s is None
    assert standstill_force(t, np.zeros_like(t), 19.5).reversals is None          # under a second left
    still = standstill_force(t, np.where(t > 14, 1.0, 0.0), 8.0)
    assert still.variation_n_per_6s == pytest.approx(1.0 * 6.0 / (t[-1] - 8.0)) and still.reversals == 0


# ---- the estimators ----------------------------------------------------------------------------------

def test_velocity_observer_tracks_a_ramp_without_lag_and_smooths_a_count_step():
    obs = VelocityObserver(20.0)
    h, acc = 0.005, 0.3
    obs.reset(0.0, 0.0)
    for k in range(1, 401):
        t = k * h
        v = obs.update(t, 0.5 * acc * t * t, acc)
    assert v == pytest.approx(acc * 400 * h, rel=1e-9)       # the acceleration input carries the move
    obs, diff = VelocityObserver(20.0), RateEstimator(0.01)
    obs.reset(0.0, 0.0)
    diff.reset(0.0, 0.0)
    peaks = [0.0, 0.0]
    for k in range(1, 200):
        x = 1e-5 if k >= 10 else 0.0                            # one 10 µm count
        peaks[0] = max(peaks[0], abs(obs.update(k * h, x)))
        peaks[1] = max(peaks[1], abs(diff.update(k * h, x)))
    assert peaks[0] <= 0.4 * 20.0 * 1e-5
    assert peaks[1] > 10 * peaks[0]


def test_swing_angle_fusion_resolves_below_the_angle_quantum():
    fusion = SwingAngleFusion(1.0)
    quantum = math.radians(0.01)
    w, h = math.sqrt(9.8 / 0.75), 0.005
    errors = []
    for k in range(4000):
        t = k * h
        theta = math.radians(0.03) * math.sin(w * t)
        fused = fusion.update(t, round(theta / quantum) * quantum, math.radians(0.03) * w * math.cos(w * t))
        if t > 5.0:
            errors.append(abs(fused - theta))
    assert max(errors) < 0.25 * quantum
    assert SwingAngleFusion(0.0).update(1.0, 0.123, 5.0) == 0.123


# ---- λ from ζ ------------------------------------------------------------------------------------------

def test_swing_damping_schedules_lambda_with_the_rope_length():
    for rope in (0.75, 3.0):
        cfg = config_from_mapping({"crane": {"rope_length_m": rope}, "planner": {"swing_damping": 1.2}})
        assert make_planner(cfg).swing_gains == pytest.approx((2 * 1.2 * math.sqrt(9.8 * rope),))
    assert make_planner(Config()).swing_gains == (8.0,)


def test_swing_damping_gain_check_names_the_rope_and_the_smallest_zeta(tmp_path):
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"crane": {"rope_length_m": 0.2}, "planner": {"swing_damping": 0.3}})
    text = str(err.value)
    assert "planner.swing_damping = 0.3" in text and "shortest rope 0.2 m" in text and "ζ > 0.3627" in text
    path = tmp_path / "both.yaml"
    path.write_text("planner:\n  swing_gain: 8\n  swing_damping: 1.0\n")
    with pytest.raises(ConfigError, match="not both"):
        load_config(path)


# ---- the bound ------------------------------------------------------------------------------------------

def test_bisection_finds_the_shortest_feasible_horizon():
    limits = MoveLimits(0.36, 0.33, 1.0, 2.0)
    step = 0.02
    bound = minimum_time(limits, 0.75, 9.8, 0.6, step)
    steps = len(bound.jerk_m_s3)
    ad, bd = discretise(0.75, 9.8, step)
    assert feasible_jerk(steps - 1, limits, ad, bd, 0.6) is None
    s = np.zeros(5)
    for j in bound.jerk_m_s3:
        assert abs(j) <= limits.jerk_m_s3 + 1e-9
        s = ad @ s + bd * j
        assert abs(s[1]) <= limits.velocity_m_s + 1e-9 and abs(s[2]) <= limits.acceleration_m_s2 + 1e-9
        assert abs(s[3]) <= math.radians(limits.swing_deg) + 1e-9
    assert s == pytest.approx([0.6, 0, 0, 0, 0], abs=1e-7)


def test_the_shipped_min_time_trajectory_is_the_bound_and_meets_the_limits():
    cfg = load_config(CONFIGS / "min-time.yaml")
    limits = move_limits(Config())
    mt = cfg.planner.min_time
    ad, bd = discretise(0.75, 9.8, mt.step_s)
    s, swing = np.zeros(5), 0.0
    for j in mt.jerk_m_s3:
        assert abs(j) <= limits.jerk_m_s3 * (1 + 1e-6)
        s = ad @ s + bd * j
        assert abs(s[1]) <= limits.velocity_m_s * (1 + 1e-6) and abs(s[2]) <= limits.acceleration_m_s2 * (1 + 1e-6)
        swing = max(swing, abs(s[3]))
    assert s == pytest.approx([0.6, 0, 0, 0, 0], abs=1e-6)
    assert math.degrees(swing) <= limits.swing_deg
    kinematic = simulate(cfg, 0.6, 10.0, kinematic=True).metrics
    assert kinematic.ts_s <= len(mt.jerk_m_s3) * mt.step_s and kinematic.residual_swing_deg < 0.01


def test_tuning_candidates_use_the_cranes_limits_to_the_full():
    limits = move_limits(Config())
    cand = Candidate({"k2_per_m": 3.0, "epsilon": 2.0, "swing_damping": 0.8, "invariant_filter_s": 1.5}, "on")
    cand.fit(limits)
    peaks = reference_peaks(cand.config(), 0.6)
    used = [p / lim for p, lim in zip(peaks, (limits.velocity_m_s, limits.acceleration_m_s2, limits.jerk_m_s3),
                                       strict=True)]
    assert max(used) == pytest.approx(1.0, abs=1e-5) and all(u <= 1.0 for u in used)


# ---- the min-time planner -------------------------------------------------------------------------------

def _min_time_planner():
    planner = make_planner(load_config(CONFIGS / "min-time.yaml"))
    return planner, planner.duration_s


def test_min_time_planner_plays_its_move_in_either_direction_and_refuses_others():
    planner, duration = _min_time_planner()
    assert planner.refusal((0.3,)) is not None and "exactly 0.6 m" in planner.refusal((0.3,))
    assert planner.refusal((-0.6,)) is None and planner.refusal((0.0,)) is None
    with pytest.raises(ValueError):
        planner.retarget((0.3,))
    planner.retarget((-0.6,))
    prev = None
    for k in range(round(duration / 0.005) + 100):
        (sp,) = planner.step(k * 0.005)
        if prev is not None:
            assert abs(sp.position - prev) < 0.36 * 0.005 + 1e-9
        prev = sp.position
        if 0.1 < k * 0.005 < duration - 0.1:
            assert planner.refusal((0.0,)) is not None             # no retarget during the move
    assert sp.position == -0.6 and sp.velocity == 0.0 and sp.acceleration == 0.0
    assert planner.refusal((0.0,)) is None                         # back: a move of +0.6 m


def test_min_time_stop_hands_the_motion_to_the_s_curve_continuously():
    planner, _ = _min_time_planner()
    planner.retarget((0.6,))
    for k in range(200):
        (sp,) = planner.step(k * 0.005)
    x, v = sp.position, sp.velocity
    (stop_at,) = planner.stopping_positions()
    planner.retarget((stop_at,))
    (sp,) = planner.step(200 * 0.005)
    assert abs(sp.position - x) < 0.4 * 0.005 and abs(sp.velocity - v) < 0.4 * 0.005 * 5
    for k in range(201, 4000):
        (sp,) = planner.step(k * 0.005)
    assert sp.position == pytest.approx(stop_at, abs=1e-6) and abs(sp.velocity) < 1e-6


def test_gateway_refuses_a_move_the_min_time_planner_cannot_make():
    rig = RecordingRig(load_config(CONFIGS / "min-time.yaml"))
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    reply = rig.request("move", 0.3)
    assert not reply["ok"] and "exactly 0.6 m" in reply["error"]
    assert rig.request("move", 0.6)["ok"]
    rig.run(1.0)
    reply = rig.request("move", 0.0)
    assert not reply["ok"] and "during a move" in reply["error"]
    assert rig.request("stop")["ok"]
    rig.run(8.0)
    axis = rig.gw.axes[0]
    (sp,) = rig.gw.law.planner.setpoints
    # the plan has come to rest at the stop target (the payload's swing is not damped after a stop: the
    # S-curve alone carries on, as the `reference` planner would)
    assert sp.position == pytest.approx(axis.target, abs=1e-9) and abs(sp.velocity) < 1e-9
    assert 0.0 < axis.target < 0.6 and rig.state in (GatewayState.MOVING, GatewayState.HOLDING)


def test_config_check_refuses_a_min_time_profile_that_does_not_end_at_rest(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("planner:\n  kind: min-time\n  min_time:\n    move_m: 0.6\n    jerk_m_s3: [1.0, -1.0]\n")
    assert cli_main(["config", "check", str(path)]) == 2
    assert "not at rest at move_m = 0.6 m" in capsys.readouterr().out
