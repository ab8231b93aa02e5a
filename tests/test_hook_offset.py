"""The hook-and-rigging offset (issue 27): the planners' pendulum is the rope plus `crane.hook_offset_m`, the
simulated plant's payload swings that far below the rope's end, and the plant split takes it as the plant's."""

import math

import pytest

from cranegw.analysis import simulation
from cranegw.config import Config, ConfigError, CraneConfig, with_overrides
from cranegw.config.plant import plant_config
from cranegw.core.hoist import RopeEstimate, hoist_plan, rope_estimate
from cranegw.core.physics import CraneModel, HoistDrive

HOIST = with_overrides(Config(), hoist={"drive": "velocity"})
OFFSET_M = 0.3


def test_the_planners_rope_is_the_hoists_rope_plus_the_hook_offset():
    cfg = with_overrides(HOIST, crane={"hook_offset_m": OFFSET_M})
    rope = rope_estimate(cfg)
    rope.reset(0.0, 1.0)
    rope.measure(1.0, 1.02)                     # the drive 2 cm off its plan, 20 filter times on
    assert rope.at(1.0)[0] == pytest.approx(1.02 + OFFSET_M)
    assert rope_estimate(HOIST).at(0.0)[0] == pytest.approx(HOIST.crane.rope_length_m)


def _swing_period_s(plant: CraneConfig, rope_length_m: float) -> float:
    """The free swing's period (s) of the plant with its hoist holding the rope at `rope_length_m` (m)."""
    hoist = HoistDrive("position", 50.0, 2.0, 10.0, rope_length_m)
    model = CraneModel(plant, swing_angle=math.radians(2.0), friction=False, hoist=hoist)
    model.rope_length = rope_length_m
    crossings: list[float] = []
    previous = model.swing_angle
    for _ in range(20000):
        model.advance(0.0, 0.001)
        if previous < 0.0 <= model.swing_angle:
            crossings.append(model.t)
        previous = model.swing_angle
    return (crossings[-1] - crossings[0]) / (len(crossings) - 1)


@pytest.mark.parametrize("offset", [0.0, OFFSET_M])
def test_the_plants_payload_swings_the_hook_offset_below_the_ropes_end(offset):
    plant = CraneConfig(hook_offset_m=offset, trolley_mass_kg=1e5)      # the trolley hardly moves
    period = _swing_period_s(plant, 1.0)
    small_angle = 2.0 * math.pi * math.sqrt((1.0 + offset) / plant.gravity_m_s2)
    assert period == pytest.approx(small_angle * (1.0 + math.radians(2.0) ** 2 / 16.0), rel=1e-3)


def test_a_hook_offset_without_a_hoist_or_on_two_axes_is_refused():
    with pytest.raises(ConfigError, match="hook_offset_m"):
        with_overrides(Config(), crane={"hook_offset_m": 0.1})
    assert with_overrides(HOIST, crane={"hook_offset_m": 0.1}).crane.hook_offset_m == 0.1


def test_the_plant_split_takes_the_hook_offset_from_the_plant():
    gateway = HOIST
    plant = with_overrides(HOIST, crane={"hook_offset_m": 0.1})
    assert plant_config(gateway, plant).crane.hook_offset_m == 0.1
    assert plant_config(plant, gateway).crane.hook_offset_m == 0.0


def test_a_zv_move_under_the_hook_offset_swings_less_when_the_planner_knows_it(monkeypatch):
    cfg = with_overrides(HOIST, crane={"hook_offset_m": OFFSET_M}, planner={"kind": "zv"})
    known = simulation.simulate_kinematic(cfg, (0.6,), 12.0)

    def unaware(cfg: Config) -> RopeEstimate:
        return RopeEstimate(hoist_plan(cfg), cfg.hoist.rope_filter_s)
    monkeypatch.setattr(simulation, "rope_estimate", unaware)
    ignored = simulation.simulate_kinematic(cfg, (0.6,), 12.0)
    assert known.metrics.residual_swing_deg < 0.2 * ignored.metrics.residual_swing_deg


def test_the_return_terms_filter_check_takes_the_longest_pendulum_with_the_hook_offset():
    cfg = with_overrides(HOIST, planner={"kind": "sun-fang-measured", "swing_damping": 1.0})
    longest = cfg.hoist.rope_length_max_m
    at_rope = 2.0 * math.sqrt(cfg.crane.gravity_m_s2 * longest) / cfg.crane.gravity_m_s2      # λ/g, s
    at_pendulum = 2.0 * math.sqrt(cfg.crane.gravity_m_s2 * (longest + OFFSET_M)) / cfg.crane.gravity_m_s2
    between = 0.5 * (at_rope + at_pendulum)
    with_overrides(cfg, planner={"invariant_filter_s": between})
    with pytest.raises(ConfigError, match="hook offset included"):
        with_overrides(cfg, planner={"invariant_filter_s": between}, crane={"hook_offset_m": OFFSET_M})
