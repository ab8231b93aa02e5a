"""Planners, controller and the paper's results (Figs. 2 and 3, Table I) reproduced offline."""

import math

import numpy as np
import pytest

from cranegw.analysis.simulation import simulate
from cranegw.config import Config, ConfigError, config_from_mapping, with_overrides
from cranegw.core.law import ControlLaw
from cranegw.core.planner import SunFangPlanner, make_planner
from cranegw.core.scurve import SCurve
from cranegw.core.sensors import Measurement

CFG = Config()


def _planner(cfg: Config, kind: str) -> Config:
    return with_overrides(cfg, planner={"kind": kind})


def test_swing_elimination_alone_never_increases_V():
    """(7)–(9): with ẍr = 0, V = ½·l·θ̇² + g·(1 − cos θ) is non-increasing from an initial swing."""
    p = SunFangPlanner(SCurve(1.2, 0.48, 3.5), (8.0,), 0.75, 9.8, 0.005)
    p.reset(0.0, (0.0,))
    p.theta, p.theta_rate = [math.radians(8.0)], [0.3]
    energy = []
    for k in range(1, 2001):
        p.step(k * 0.005)
        energy.append(0.5 * 0.75 * p.theta_rate[0]**2 + 9.8 * (1 - math.cos(p.theta[0])))
    e = np.array(energy)
    assert np.all(np.diff(e) <= 1e-12)
    assert e[-1] < 1e-6 * e[0]


def test_kinematic_sun_fang_reproduces_fig3():
    m = simulate(_planner(CFG, "sun-fang"), 0.6, 15.0, kinematic=True).metrics
    assert m.theta_max_deg < 2.0
    assert m.residual_swing_deg < 0.05
    assert abs(m.final_error_m) < 1e-4


def test_kinematic_reference_alone_keeps_swinging_like_fig2():
    m = simulate(_planner(CFG, "reference"), 0.6, 15.0, kinematic=True).metrics
    assert m.residual_swing_deg > 2.0
    assert m.tsp_s is None                      # never settles within 0.5°
    assert abs(m.final_error_m) < 1e-9


def test_closed_loop_with_paper_gains_matches_table_one_order():
    m = simulate(_planner(CFG, "sun-fang"), 0.6, 15.0).metrics
    assert abs(m.final_error_m) < 1e-4
    assert m.theta_max_deg < 2.0
    assert 3.0 < m.force_max_n < 2 * 11.56
    assert 50.0 < m.force_sq_integral_n2s < 2 * 118.6


@pytest.mark.parametrize("kind", ["zv", "zvd"])
def test_input_shapers_cancel_the_residual_swing_and_position_exactly(kind):
    m = simulate(_planner(CFG, kind), 0.6, 15.0, kinematic=True).metrics
    assert m.residual_swing_deg < 0.01
    assert abs(m.final_error_m) < 1e-9


@pytest.mark.parametrize("sim", [
    {"initial_swing_deg": 3.0},
    {"gust_time_s": 3.0, "gust_impulse_n_s": 0.4},
    {"rope_length_m": 0.75 * 1.3},
])
def test_measured_swing_damps_what_the_model_cannot_know_and_still_positions(sim):
    cfg = with_overrides(CFG, sim=sim)
    measured = simulate(_planner(cfg, "sun-fang-measured"), 0.6, 20.0).metrics
    model_only = simulate(_planner(cfg, "sun-fang"), 0.6, 20.0).metrics
    assert measured.residual_swing_deg < 0.5
    assert measured.residual_swing_deg < model_only.residual_swing_deg
    assert abs(measured.final_error_m) < 1e-3


@pytest.mark.parametrize("kind", ["reference", "sun-fang", "sun-fang-measured", "zv", "zvd"])
def test_retarget_mid_motion_is_continuous_and_ends_at_the_newest_target(kind):
    p = make_planner(_planner(CFG, kind))
    p.retarget((0.6,))
    prev = None
    for k in range(6001):
        t = k * 0.005
        if k == 600:
            p.retarget((0.2,))       # reverse mid-move
        if k == 601:
            p.retarget((0.9,))       # and again, the next tick
        (sp,) = p.step(t, (0.0,), (0.0,), (0.0,))
        if prev is not None:
            assert abs(sp.position - prev[0]) < 0.005
            assert abs(sp.velocity - prev[1]) < 0.05
            assert abs(sp.acceleration) < 5.0
        prev = (sp.position, sp.velocity)
    assert sp.position == pytest.approx(0.9, abs=1e-4)
    assert abs(sp.velocity) < 1e-4


def test_retarget_leaves_swing_elimination_state_untouched():
    p = make_planner(_planner(CFG, "sun-fang"))
    p.retarget((0.6,))
    for k in range(1, 400):
        p.step(k * 0.005)
    state = (list(p.theta), list(p.theta_rate), list(p.integral))
    p.retarget((1.0,))
    assert (p.theta, p.theta_rate, p.integral) == state


def test_gain_check_names_key_value_and_bound():
    with pytest.raises(ConfigError) as err:
        config_from_mapping({"planner": {"swing_gain": 1.05, "swing_limit_deg": 20.0}})
    text = str(err.value)
    assert "planner.swing_gain = 1.05" in text and "1.0642" in text and "swing_limit_deg = 20" in text
    config_from_mapping({"planner": {"swing_gain": 1.07, "swing_limit_deg": 20.0}})


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_inputs_are_errors_not_forces(bad):
    law = ControlLaw(CFG)
    with pytest.raises(ValueError):
        law.update(0.0, [Measurement(bad, 0.0, None)])
    with pytest.raises(ValueError):
        law.retarget((bad,))


def test_controller_saturates_and_flags():
    cfg = with_overrides(CFG, controller={"force_limit_n": 5.0})
    law = ControlLaw(cfg)
    law.retarget((0.6,))
    (command,) = law.update(0.0, [Measurement(-0.5, 0.0, None)])      # 0.5 m behind the plan: kp·e = 125 N
    assert command.saturated and command.force == 5.0 and command.unsaturated_force > 100


def test_time_must_not_go_back():
    p = make_planner(_planner(CFG, "sun-fang"))
    p.step(1.0)
    with pytest.raises(ValueError):
        p.step(0.5)
