"""The nonlinear crane model (1)–(3) of the simulated drive."""

import math

import pytest

from cranegw.config import CraneConfig, SensorConfig
from cranegw.core.physics import CraneModel, KinematicPendulum
from cranegw.core.sensors import Sensors


def test_energy_is_conserved_without_force_and_friction():
    model = CraneModel(CraneConfig(), 0.001, swing_angle=math.radians(20.0), friction=False)
    model.trolley_velocity = 0.3
    e0 = model.energy()
    for _ in range(200):
        model.advance(0.0, 0.05)          # 10 s
    assert abs(model.energy() - e0) < 1e-7 * e0


def test_momentum_is_conserved_without_force_and_friction():
    p = CraneConfig()
    model = CraneModel(p, 0.001, swing_angle=math.radians(10.0), friction=False)

    def momentum():
        return ((p.trolley_mass_kg + p.payload_mass_kg) * model.trolley_velocity
                + p.payload_mass_kg * p.rope_length_m * model.swing_rate * math.cos(model.swing_angle))

    m0 = momentum()
    model.advance(0.0, 5.0)
    assert momentum() == pytest.approx(m0, abs=1e-9)


def test_small_swing_period_matches_the_pendulum_with_a_moving_trolley():
    p = CraneConfig()
    model = CraneModel(p, 0.001, swing_angle=math.radians(1.0), friction=False)
    crossings, prev, t = [], model.swing_angle, 0.0
    while len(crossings) < 3:
        model.advance(0.0, 0.001)
        t += 0.001
        if prev > 0 >= model.swing_angle:
            crossings.append(t)
        prev = model.swing_angle
    period = crossings[2] - crossings[1]
    # free trolley: ω² = g·(M + m)/(M·l)
    expected = 2 * math.pi / math.sqrt(p.gravity_m_s2 * (p.trolley_mass_kg + p.payload_mass_kg)
                                       / (p.trolley_mass_kg * p.rope_length_m))
    assert period == pytest.approx(expected, rel=2e-3)


def test_force_accelerates_trolley_and_friction_resists():
    model = CraneModel(CraneConfig(), 0.001)
    model.advance(20.0, 1.0)
    assert model.trolley_velocity > 0 and model.trolley_position > 0
    moving = model.trolley_velocity
    model.advance(0.0, 0.5)
    assert 0 <= model.trolley_velocity < moving


def test_model_step_above_one_millisecond_refused_and_nan_force_refused():
    with pytest.raises(ValueError):
        CraneModel(CraneConfig(), 0.002)
    with pytest.raises(ValueError):
        CraneModel(CraneConfig()).advance(math.nan, 0.005)


def test_payload_impulse_sets_swing_rate():
    p = CraneConfig()
    model = CraneModel(p)
    model.payload_impulse(0.5)
    assert model.swing_rate == pytest.approx(0.5 / (p.payload_mass_kg * p.rope_length_m))
    assert model.trolley_velocity == 0.0


def test_kinematic_pendulum_lags_an_accelerating_trolley():
    pend = KinematicPendulum(CraneConfig())
    pend.advance(1.0, 0.3)
    assert pend.swing_angle < 0


def test_sensors_quantise_and_delay():
    s = Sensors(SensorConfig(encoder_resolution_m=1e-5, angle_resolution_deg=0.01, latency_s=0.01))
    s.sample(0.0, 0.123456789, math.radians(1.23456), 0.123456)
    assert s.read(0.005) is None
    x, th, rate = s.read(0.01)
    assert rate == pytest.approx(0.1235, abs=1e-12)
    assert x == pytest.approx(0.12346, abs=1e-12)
    assert math.degrees(th) == pytest.approx(1.23, abs=1e-9)
