"""The identification fits (cranegw.core.identify) on data from the crane model with the sensors' noise and
quantisation: each recovers the model's values within the goals of issue 27 (l_eff 1 %, M + m 3 %, m 5 %,
fr0 10 %, the swing sensor's offset 0.02°)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cranegw.config import Config, ConfigError, CraneConfig, SensorConfig, SimConfig, config_from_mapping, load_config
from cranegw.core import identify
from cranegw.core.physics import CraneModel, DoublePendulumCrane, double_pendulum_frequencies
from cranegw.core.sensors import Sensors

ROOT = Path(__file__).resolve().parents[1]
PERIOD = 0.005
PLANTS = {
    "lab-heavy": load_config(ROOT / "config" / "plants" / "lab-heavy.yaml"),
    # the lighter side of the range: masses −40 %, fr0 −50 %, a short rope, a negative offset
    "lab-light": Config(
        crane=CraneConfig(trolley_mass_kg=4.2, payload_mass_kg=0.6, rope_length_m=0.5, friction_coulomb_n=2.2,
                          friction_kr_n_s2_m2=0.3),
        sim=SimConfig(sensors=SensorConfig(angle_offset_deg=-0.3, angle_noise_deg=0.02, position_noise_m=1e-5,
                                           noise_seed=7))),
}


class Experiment:
    """The crane model under a PD loop on a speed profile, sampled every period by the simulated sensors."""

    def __init__(self, crane: CraneConfig, sensors: SensorConfig, kp_n_m: float = 250.0, kd_n_s_m: float = 30.0):
        self.crane = crane
        self.gains = kp_n_m, kd_n_s_m
        self.model = CraneModel(crane)
        self.sensors = Sensors(sensors, with_rate=False)
        self.reference = 0.0

    def run(self, speed, duration_s: float) -> tuple[list[float], list[float], list[float], list[float]]:
        """Follow `speed(t)` (m/s) for `duration_s`: the times, positions, forces and swing angles."""
        times, positions, forces, angles = [], [], [], []
        model = self.model
        for k in range(round(duration_s / PERIOD)):
            self.sensors.sample(model.t, model.trolley_position, model.swing_angle, model.swing_rate)
            reading = self.sensors.read(model.t)
            v = speed(k * PERIOD)
            self.reference += v * PERIOD
            # the gateway's defaults, not the plant's: the fits must not depend on them
            kp, kd = self.gains
            force = kp * (self.reference - reading.position_m) + kd * (v - model.trolley_velocity) \
                + 4.4 * math.tanh(v / 0.01)
            times.append(model.t)
            positions.append(reading.position_m)
            forces.append(force)
            angles.append(reading.swing_angle_rad)
            model.advance(force, PERIOD)
        return times, positions, forces, angles


def trapezoid(speed: float, accel: float = 0.4, cruise_s: float = 1.5):
    ramp = abs(speed) / accel

    def profile(t: float) -> float:
        if t < ramp:
            return math.copysign(accel * t, speed)
        if t < ramp + cruise_s:
            return speed
        return math.copysign(max(0.0, abs(speed) - accel * (t - ramp - cruise_s)), speed)

    return profile, 2 * ramp + cruise_s + 0.5


@pytest.fixture(scope="module", params=sorted(PLANTS))
def commissioned(request):
    cfg = PLANTS[request.param]
    crane = cfg.sim.plant(cfg.crane)
    run = Experiment(crane, cfg.sim.sensors)
    rest = identify.at_rest(*(run.run(lambda t: 0.0, 2.0)[i] for i in (3, 1)))
    zero = rest.swing_offset_rad.value
    segments = []
    for speed in (0.08, -0.08, 0.16, -0.16, 0.24, -0.24):
        _, x, f, th = run.run(*trapezoid(speed))
        segments.append((x, f, [a - zero for a in th]))
    drive = identify.fit_drive(PERIOD, segments, crane.gravity_m_s2, crane.friction_xi_m_s)
    t, x, _, th = run.run(lambda t: 0.0, 8.0)
    swing = identify.fit_swing(t, [a - zero for a in th], crane.gravity_m_s2)
    length = identify.fit_pendulum_length(PERIOD, x, [a - zero for a in th], crane.gravity_m_s2)
    return cfg, crane, rest, drive, (swing, length)


def test_the_swing_offset_and_the_noise_at_rest(commissioned):
    cfg, _, rest, _, _ = commissioned
    assert math.degrees(rest.swing_offset_rad.value) == pytest.approx(cfg.sim.sensors.angle_offset_deg, abs=0.02)
    assert math.degrees(rest.swing_offset_rad.ci95) < 0.02
    assert math.degrees(rest.swing_noise_rad) == pytest.approx(cfg.sim.sensors.angle_noise_deg, rel=0.3)
    assert rest.position_noise_m == pytest.approx(cfg.sim.sensors.position_noise_m, rel=0.3)


def test_the_masses_and_the_friction(commissioned):
    _, crane, _, drive, _ = commissioned
    total = crane.trolley_mass_kg + crane.payload_mass_kg
    assert drive.total_mass_kg.value == pytest.approx(total, rel=0.03)
    assert drive.payload_mass_kg.value == pytest.approx(crane.payload_mass_kg, rel=0.05)
    assert drive.friction_coulomb_n.value == pytest.approx(crane.friction_coulomb_n, rel=0.10)
    # the intervals are honest: the truth lies within them (with a margin for the model's own approximations)
    for estimate, truth in ((drive.total_mass_kg, total), (drive.friction_coulomb_n, crane.friction_coulomb_n)):
        assert abs(estimate.value - truth) < 3 * estimate.ci95 + 0.005 * truth
        assert estimate.relative_ci < 0.05


def test_the_pendulum_from_a_free_swing(commissioned):
    _, crane, _, _, (swing, length) = commissioned
    assert swing.rope_length_m.value == pytest.approx(crane.rope_length_m, rel=0.01)
    assert length.value == pytest.approx(crane.rope_length_m, rel=0.01)
    assert swing.omega_n_rad_s.value == pytest.approx(math.sqrt(crane.gravity_m_s2 / crane.rope_length_m), rel=0.005)
    assert 0.0 <= swing.damping_ratio.value < 0.05
    assert swing.amplitude_rad > math.radians(0.5)


def test_the_length_from_the_pendulum_equation_whatever_the_trolley_does():
    # a heavy load on a trolley held by a soft loop: the trolley moves with the swing, and the free oscillation's
    # g/ω² is far from the rope, while the pendulum's own equation, with the trolley's motion in it, is not
    crane = CraneConfig(trolley_mass_kg=2600.0, payload_mass_kg=3500.0, rope_length_m=8.1, friction_coulomb_n=70.0)
    run = Experiment(crane, SensorConfig(angle_noise_deg=0.01, position_noise_m=5e-5), kp_n_m=3000.0, kd_n_s_m=4000.0)
    run.model.swing_angle = math.radians(2.0)
    t, x, _, th = run.run(lambda t: 0.0, 40.0)
    free = identify.fit_swing(t, th, crane.gravity_m_s2).rope_length_m.value
    assert abs(free / crane.rope_length_m - 1.0) > 0.02
    length = identify.fit_pendulum_length(PERIOD, x, th, crane.gravity_m_s2, smoothing_s=0.2)
    assert length.value == pytest.approx(crane.rope_length_m, rel=0.005)
    assert abs(length.value - crane.rope_length_m) < 3 * length.ci95 + 0.002 * crane.rope_length_m


def test_a_damped_sinusoid_is_recovered_exactly():
    omega_d, sigma = 3.7, 0.05
    t = [k * PERIOD for k in range(3000)]
    theta = [0.001 + 0.03 * math.exp(-sigma * s) * math.cos(omega_d * s + 0.4) for s in t]
    fit = identify.fit_swing(t, theta, 9.8)
    omega_n = math.hypot(sigma, omega_d)
    assert fit.damping_ratio.value == pytest.approx(sigma / omega_n, rel=1e-3)
    # the fit corrects to small amplitude; the data here are a linear oscillation at 0.03 rad
    amplitude = 0.03 * sum(math.exp(-sigma * s) for s in t) / len(t)
    assert fit.omega_n_rad_s.value == pytest.approx(omega_n * (1 + amplitude ** 2 / 16), rel=1e-6)


def test_the_hook_offset_from_three_hoist_positions():
    lengths, effective = [0.4, 0.8, 1.2], []
    for rope in lengths:
        crane = CraneConfig(rope_length_m=rope + 0.1)
        run = Experiment(crane, SensorConfig(angle_noise_deg=0.01))
        run.model.swing_angle = math.radians(2.0)
        t, _, _, th = run.run(lambda t: 0.0, 8.0)
        effective.append(identify.fit_swing(t, th, 9.8).rope_length_m.value)
    offset = identify.fit_rope_offset(lengths, effective)
    assert offset.value == pytest.approx(0.1, abs=0.005)


def test_what_the_data_cannot_give_is_refused():
    run = Experiment(CraneConfig(), SensorConfig())
    _, x, f, th = run.run(*trapezoid(0.1))
    with pytest.raises(identify.IdentificationError, match="both directions"):
        identify.fit_drive(PERIOD, [(x, f, th)], 9.8, 0.01)
    t, _, _, th = run.run(lambda t: 0.0, 1.0)
    with pytest.raises(identify.IdentificationError, match="fewer than two periods"):
        identify.fit_swing(t, th, 9.8)
    with pytest.raises(identify.IdentificationError, match="at least 3"):
        identify.fit_rope_offset([0.5, 1.0], [0.6, 1.1])


def test_the_double_pendulum_plant_and_its_second_frequency():
    crane = CraneConfig(trolley_mass_kg=1e6, payload_mass_kg=1.45, rope_length_m=0.75, hook_mass_kg=0.4,
                        rigging_length_m=0.25, friction_coulomb_n=0.0, friction_kr_n_s2_m2=0.0)
    model = DoublePendulumCrane(crane)
    model.swing_angle, model.rigging_angle = 0.01, 0.03
    energy = model.energy()
    times, angles = [], []
    for _ in range(4000):
        model.advance(0.0, PERIOD)
        times.append(model.t)
        angles.append(model.swing_angle)
    assert model.energy() == pytest.approx(energy, rel=1e-8)
    low, high = double_pendulum_frequencies(0.75, 0.25, 0.4, 1.45, 9.8)
    fit = identify.fit_swing(times, angles, 9.8)
    assert fit.omega_n_rad_s.value == pytest.approx(low, rel=1e-3)
    second = identify.second_mode(times, angles, fit)
    assert second is not None and second[0] == pytest.approx(high, rel=2e-3)
    # a single pendulum shows none
    single = Experiment(CraneConfig(), SensorConfig(angle_noise_deg=0.01))
    single.model.swing_angle = math.radians(2.0)
    t, _, _, th = single.run(lambda t: 0.0, 10.0)
    assert identify.second_mode(t, th, identify.fit_swing(t, th, 9.8)) is None


def test_a_rigging_needs_a_hook():
    with pytest.raises(ConfigError, match=r"needs crane\.hook_mass_kg > 0"):
        config_from_mapping({"crane": {"rigging_length_m": 0.2}})
