"""Table-I metrics on synthetic signals with known answers."""

import math

import numpy as np
import pytest

from cranegw.config import PlannerConfig
from cranegw.core.metrics import SettleRule, SettleTimer, move_metrics

RULE = SettleRule.from_config(PlannerConfig())        # 1 mm, 0.5° (the paper's swing band)


def test_known_answers():
    t = np.arange(0.0, 10.0001, 0.01)
    x = np.where(t < 4.0, 0.15 * t, 0.6)                      # arrives at 4 s, stays
    th = np.radians(np.where(t < 5.0, 2.0 * np.sin(3 * t), 0.1))  # within 0.5° from 5 s on
    f = np.where(t < 2.0, 3.0, 0.0)
    m = move_metrics(t, x, th, f, 0.601, RULE)
    assert m.xf_m == pytest.approx(0.6)
    assert m.final_error_m == pytest.approx(-0.001)
    assert m.theta_max_deg == pytest.approx(2.0, abs=1e-3)
    assert m.tsp_s == pytest.approx(5.0, abs=0.011)
    assert m.tst_s == pytest.approx(4.0 - 0.001 / 0.15, abs=0.011)
    assert m.ts_s == pytest.approx(max(m.tsp_s, m.tst_s))
    assert m.force_max_n == 3.0
    assert m.force_sq_integral_n2s == pytest.approx(9.0 * 2.0, abs=0.1)
    assert m.residual_swing_deg == pytest.approx(0.1)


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
    loose = SettleRule.from_config(PlannerConfig(settle_swing_deg=1.0))
    assert move_metrics(t, np.zeros_like(t), th, np.zeros_like(t), 0.0, RULE).tsp_s is None
    assert move_metrics(t, np.zeros_like(t), th, np.zeros_like(t), 0.0, loose).tsp_s == 0.0


def test_the_settle_rule_holds_its_criteria_for_its_hold_time():
    rule = SettleRule(position_tolerance_m=0.001, swing_deg=0.5)
    assert rule.holds(0.6005, 0.6, 0.6, math.radians(0.4), 0.001)
    assert not rule.holds(0.6, 0.6015, 0.6, 0.0, 0.0)                 # the plan is not there yet
    assert not rule.holds(0.6, 0.6, 0.6, math.radians(0.6), 0.0)
    assert not rule.holds(0.6, 0.6, 0.6, 0.0, 0.01)                  # still rolling
    timer = SettleTimer(rule)
    assert [timer.update(t, True) for t in (0.0, 0.1, 0.29)] == [False, False, False]
    assert timer.update(0.3, True)
    assert not timer.update(0.31, False) and not timer.update(0.5, True)    # a lapse starts the hold again
