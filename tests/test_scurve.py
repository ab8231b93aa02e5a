"""The S-shaped positioning reference (47): properties (10)–(12), exact end point, online retarget."""

import math

import numpy as np
import pytest

from cranegw.core.scurve import PositioningReference, SCurve

PAPER = SCurve(1.2, 0.48, 3.5)


def sampled(ref: PositioningReference, t0: float, t1: float, dt: float = 0.001) -> np.ndarray:
    """(xr, ẋr, ẍr) of the first axis, one row per sample."""
    return np.array([ref.sample(t)[0] for t in np.arange(t0, t1, dt)])


def test_closed_form_does_not_start_at_rest_which_is_why_the_reference_corrects_it():
    assert PAPER.position(0.0, 0.6) == pytest.approx(4.156e-4, rel=1e-3)
    assert PAPER.velocity(0.0, 0.6) == pytest.approx(9.968e-4, rel=1e-3)
    assert PAPER.position(60.0, 0.6) == pytest.approx(0.6, abs=1e-12)


@pytest.mark.parametrize("target", [0.6, 0.05, 2.0, -0.6])
def test_reference_meets_10_to_12_and_ends_exactly(target):
    ref = PositioningReference(PAPER, (0.0,), 0.0)
    ref.retarget(0.0, (target,))
    s = sampled(ref, 0.0, 40.0)
    x, v, a = s[:, 0] * np.sign(target), s[:, 1] * np.sign(target), s[:, 2]
    assert ref.sample(0.0)[0][:2] == (0.0, 0.0)                  # (12) exactly
    assert np.all(v >= -1e-12)                                    # monotone
    assert np.all(x <= abs(target) + 1e-12)                       # no overshoot
    assert v.max() <= PAPER.velocity_bound_m_s                    # (10)
    assert np.abs(a).max() <= PAPER.acceleration_bound_m_s2
    jerk = np.diff(s[:, 2]) / 0.001
    assert np.abs(jerk).max() <= PAPER.k1**3 / PAPER.k2            # kj = k1³/k2 bounds (47)'s jerk
    assert ref.sample(40.0) == ((target, 0.0, 0.0),)               # (11): exactly at rest at the target
    assert abs(s[-1, 0] - target) < 1e-12


def test_derivatives_are_consistent():
    for tau in np.linspace(0, 10, 41):
        h = 1e-5
        dp = (PAPER.position(tau + h, 0.6) - PAPER.position(tau - h, 0.6)) / (2 * h)
        dv = (PAPER.velocity(tau + h, 0.6) - PAPER.velocity(tau - h, 0.6)) / (2 * h)
        da = (PAPER.acceleration(tau + h, 0.6) - PAPER.acceleration(tau - h, 0.6)) / (2 * h)
        assert dp == pytest.approx(PAPER.velocity(tau, 0.6), abs=1e-8)
        assert dv == pytest.approx(PAPER.acceleration(tau, 0.6), abs=1e-7)
        assert da == pytest.approx(PAPER.jerk(tau, 0.6), abs=1e-6)


def test_phase_for_speed_inverts_velocity():
    for v in (0.001, 0.1, 0.3, 0.35):
        tau = PAPER.phase_for_speed(v, 0.6)
        assert PAPER.velocity(tau, 0.6) == pytest.approx(v, rel=1e-9)
        assert PAPER.acceleration(tau, 0.6) > 0           # on the rising side
    assert PAPER.phase_for_speed(0.5, 0.6) is None         # faster than a 0.6 m move ever gets


@pytest.mark.parametrize("times_targets", [
    [(0.0, 0.6), (3.0, 1.0)],                  # extend mid-motion
    [(0.0, 0.6), (3.5, 0.1)],                  # reverse while moving
    [(0.0, 0.6), (3.0, 0.35)],                 # stop short: more speed than the new move needs
    [(0.0, 0.6), (2.0, 0.8), (2.005, 0.2), (2.01, 1.2), (5.0, -0.3)],  # repeated, every tick
])
def test_retarget_keeps_position_and_velocity_continuous_and_ends_at_newest(times_targets):
    ref = PositioningReference(PAPER, (0.0,), 0.0)
    ka = PAPER.acceleration_bound_m_s2
    for t, target in times_targets:
        (before,) = ref.sample(t)
        ref.retarget(t, (target,))
        (after,) = ref.sample(t)
        assert after[0] == pytest.approx(before[0], abs=1e-12)
        assert after[1] == pytest.approx(before[1], abs=1e-12)
        assert abs(after[2]) <= 2.0 * ka
    t_last, target = times_targets[-1]
    s = sampled(ref, t_last, t_last + 60.0, 0.005)
    assert np.abs(s[:, 2]).max() <= 2.0 * ka
    assert np.all(np.isfinite(s))
    assert ref.sample(t_last + 60.0) == ((target, 0.0, 0.0),)
    assert abs(s[-1, 0] - target) < 1e-9


def test_retarget_refuses_non_finite():
    ref = PositioningReference(PAPER)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            ref.retarget(0.0, (bad,))
    assert ref.targets == (0.0,)


def test_invalid_curve_parameters_refused():
    with pytest.raises(ValueError):
        SCurve(0.0, 0.48, 3.5)
    with pytest.raises(ValueError):
        SCurve(1.2, math.nan, 3.5)


def test_a_planar_move_is_one_s_curve_along_the_straight_line():
    ref = PositioningReference(PAPER, (0.1, -0.2), 0.0)
    ref.retarget(0.0, (0.7, 0.2))
    rows = [ref.sample(t) for t in np.arange(0.0, 40.0, 0.005)]
    x = np.array([[axis[0] for axis in row] for row in rows])
    v = np.array([[axis[1] for axis in row] for row in rows])
    a = np.array([[axis[2] for axis in row] for row in rows])
    d = np.array([0.6, 0.4])
    offsets = x - (0.1, -0.2)
    cross = offsets[:, 0] * d[1] - offsets[:, 1] * d[0]
    assert np.abs(cross).max() < 1e-12                                   # on the line, both axes together
    assert np.linalg.norm(v, axis=1).max() <= PAPER.velocity_bound_m_s     # the vector speed keeps kv
    assert np.linalg.norm(a, axis=1).max() <= PAPER.acceleration_bound_m_s2 + 1e-12
    assert ref.sample(40.0) == ((0.7, 0.0, 0.0), (0.2, 0.0, 0.0))
    one = PositioningReference(PAPER, (0.0,), 0.0)
    one.retarget(0.0, (float(np.linalg.norm(d)),))
    along = [one.sample(t)[0][0] for t in np.arange(0.0, 40.0, 0.005)]
    assert np.abs(np.linalg.norm(offsets, axis=1) - along).max() < 1e-12   # the 1-D S-curve of the path length


def test_a_planar_retarget_off_the_line_keeps_position_and_velocity_continuous():
    ref = PositioningReference(PAPER, (0.0, 0.0), 0.0)
    ref.retarget(0.0, (0.6, 0.4))
    before = ref.sample(3.0)
    ref.retarget(3.0, (0.2, 0.9))
    after = ref.sample(3.0)
    for (x0, v0, _), (x1, v1, _) in zip(before, after, strict=True):
        assert x1 == pytest.approx(x0, abs=1e-12) and v1 == pytest.approx(v0, abs=1e-12)
    assert ref.sample(80.0) == ((0.2, 0.0, 0.0), (0.9, 0.0, 0.0))
