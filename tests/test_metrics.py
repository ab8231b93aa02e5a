"""Table-I metrics on synthetic signals with known answers."""

import math

import numpy as np
import pytest

from cranegw.config import Config, PlannerConfig, with_overrides
from cranegw.core.metrics import SettleRule, SettleTimer, move_metrics, planar_metrics

RULE = SettleRule.from_config(Config())        # 1 mm, 0.5° (the paper's swing band); proof 0.87 s at 0.75 m


def test_known_answers():
    t = np.arange(0.0, 10.0001, 0.01)
    x = np.where(t < 4.0, 0.15 * t, 0.6)                      # arrives at 4 s, stays
    th = np.radians(np.where(t < 5.0, 2.0 * np.sin(3 * t), 0.1))  # within 0.5° from 5 s on
    f = np.where(t < 2.0, 3.0, 0.0)
    m = move_metrics(t, x, th, f, 0.6009, RULE)
    assert m.xf_m == pytest.approx(0.6)
    assert m.final_error_m == pytest.approx(-0.0009)
    assert m.theta_max_deg == pytest.approx(2.0, abs=1e-3)
    assert m.tsp_s == pytest.approx(5.0, abs=0.011)
    assert m.tst_s == pytest.approx(4.0 - 0.001 / 0.15, abs=0.011)
    assert m.ts_s == pytest.approx(max(m.tsp_s, m.tst_s))
    assert m.force_max_n == 3.0
    assert m.force_sq_integral_n2s == pytest.approx(9.0 * 2.0, abs=0.1)
    assert m.residual_swing_deg == pytest.approx(0.1)
    assert m.settled and m.as_dict()["settled"] is True


def test_never_settling_gives_none():
    t = np.linspace(0, 10, 1001)
    th = np.radians(3 * np.sin(4 * t))
    m = move_metrics(t, np.zeros_like(t), th, np.zeros_like(t), 0.0, RULE)
    assert m.tsp_s is None and m.ts_s is None
    assert m.residual_swing_deg == pytest.approx(3.0, abs=0.01)


def test_bad_signals_refused():
    with pytest.raises(ValueError):
        move_metrics([0, 1], [0, math.nan], [0, 0], [0, 0], 0.0, RULE)
    with pytest.raises(ValueError):
        move_metrics([0, 0], [0, 0], [0, 0], [0, 0], 0.0, RULE)
    with pytest.raises(ValueError):
        move_metrics([0, 1, 2], [0, 0], [0, 0], [0, 0], 0.0, RULE)


def test_the_settle_bands_are_the_configs():
    t = np.arange(0.0, 10.0001, 0.01)
    th = np.radians(np.where(t < 5.0, 0.8, 0.6))             # 0.6° from 5 s on
    loose = SettleRule.from_config(Config(planner=PlannerConfig(settle_swing_deg=1.0)))
    assert move_metrics(t, np.zeros_like(t), th, np.zeros_like(t), 0.0, RULE).tsp_s is None
    assert move_metrics(t, np.zeros_like(t), th, np.zeros_like(t), 0.0, loose).tsp_s == 0.0


def test_the_settle_rule_holds_its_criteria_for_its_hold_time():
    rule = SettleRule(position_tolerance_m=0.001, swing_deg=0.5, proof_s=0.0)
    assert rule.holds(0.6005, 0.6, 0.6, math.radians(0.4), 0.001)
    assert not rule.holds(0.6, 0.6015, 0.6, 0.0, 0.0)                 # the plan is not there yet
    assert not rule.holds(0.6, 0.6, 0.6, math.radians(0.6), 0.0)
    assert not rule.holds(0.6, 0.6, 0.6, 0.0, 0.01)                  # still rolling
    timer = SettleTimer(rule)
    assert [timer.update(t, True) for t in (0.0, 0.1, 0.29)] == [False, False, False]
    assert timer.update(0.3, True)
    assert not timer.update(0.31, False) and not timer.update(0.5, True)    # a lapse starts the hold again


def test_a_move_that_never_reached_its_target_has_no_settling_time():
    t = np.arange(0.0, 15.0001, 0.005)
    x = np.minimum(0.3 * t, 2.0)                              # stopped at a limit 2 m short of 4 m, at rest since
    m = move_metrics(t, x, np.zeros_like(t), np.zeros_like(t), 4.0, RULE)
    assert m.tsp_s == 0.0                                     # the swing did settle
    assert m.tst_s is None and m.ts_s is None and not m.settled
    assert m.final_error_m == pytest.approx(-2.0)


def test_a_record_cut_short_proves_no_settling():
    """A log cut mid-move, as the swing of 1.44° passes through zero: inside the band at the last samples."""
    omega = math.sqrt(9.81 / 0.75)
    t = np.arange(0.0, 5.5, 0.005)
    end = 5.5 - 0.1
    t = t[t <= end]
    th = np.radians(1.44 * np.sin(omega * (t - end)))          # zero at the record's end
    m = move_metrics(t, np.full_like(t, 0.6), th, np.zeros_like(t), 0.6, RULE)
    assert abs(math.degrees(th[-1])) < 0.5 and m.residual_swing_deg == pytest.approx(1.44, abs=0.01)
    assert m.tsp_s is None and m.ts_s is None and not m.settled


def test_the_proof_is_half_a_swing_period_at_the_longest_rope():
    g = Config().crane.gravity_m_s2
    assert RULE.proof_s == pytest.approx(math.pi * math.sqrt(0.75 / g))
    hoist = SettleRule.from_config(with_overrides(Config(), hoist={"drive": "velocity", "rope_length_max_m": 4.0},
                                                  crane={"suspension_height_m": 5.0}))
    assert hoist.proof_s == pytest.approx(math.pi * math.sqrt(4.0 / g))
    # a swing of 0.6° spends 0.63 s inside the 0.5° band around a zero crossing: less than half a period
    omega = math.sqrt(9.81 / 0.75)
    t = np.arange(0.0, 3.0, 0.005)
    end = 3.0 - 0.3
    t = t[t <= end]
    th = np.radians(0.6 * np.sin(omega * (t - end + 0.3)))
    m = move_metrics(t, np.full_like(t, 0.6), th, np.zeros_like(t), 0.6, RULE)
    assert m.tsp_s is None
    # settled at 5 s: a record to 5.8 s does not prove it, one to 6 s does
    t = np.arange(0.0, 6.0001, 0.005)
    th = np.radians(np.where(t < 5.0, 1.0, 0.0))
    short, whole = (move_metrics(t[t <= end], np.full(np.sum(t <= end), 0.6), th[t <= end],
                                 np.zeros(np.sum(t <= end)), 0.6, RULE) for end in (5.8, 6.0))
    assert short.ts_s is None and whole.ts_s == pytest.approx(5.0)


def test_planar_settled_needs_every_axis_at_its_target():
    t = np.arange(0.0, 10.0001, 0.01)
    zero = np.zeros_like(t)
    trolley = (np.minimum(0.2 * t, 0.6), zero, zero)
    bridge = (np.minimum(0.2 * t, 0.3), zero, zero)           # stuck 0.1 m short of 0.4 m
    m = planar_metrics(t, ("trolley", "bridge"), (trolley, bridge), (0.6, 0.4), RULE)
    assert m.axes["trolley"].settled and not m.axes["bridge"].settled
    assert m.tst_s is None and m.ts_s is None and not m.settled and m.as_dict()["settled"] is False
