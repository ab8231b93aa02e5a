"""Hoisting while travelling (issue 15): the crane with a varying rope length, the hoist drive, the planners
with l(t) and the correction that keeps positioning exact, the hoist config, `simulate --hoist`."""

import json
import math

import numpy as np
import pytest

from cranegw.analysis import simulation
from cranegw.analysis.simulation import simulate
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, ConfigError, CraneConfig, rope_range, with_overrides
from cranegw.core.hoist import rope_estimate, rope_target_problem
from cranegw.core.physics import CraneModel, CraneModel3D, HoistDrive, Pendulum, Pendulum3D, hoist_drive
from cranegw.core.planner import make_planner

PAPER = Config()
HOIST = with_overrides(PAPER, hoist={"drive": "velocity"})
PLANT = CraneConfig()
NO_FRICTION = CraneConfig(friction_coulomb_n=0.0, friction_kr_n_s2_m2=0.0)
LOOP, ACCEL_LIMIT, POSITION_GAIN = 50.0, 2.0, 10.0      # the simulated hoist drive's defaults


def _drive(mode: str = "velocity") -> HoistDrive:
    return HoistDrive(mode, LOOP, ACCEL_LIMIT, POSITION_GAIN, PLANT.rope_length_m)


def _kind(cfg: Config, kind: str) -> Config:
    return with_overrides(cfg, planner={"kind": kind})


# ---- the crane with a changing rope ---------------------------------------------------------------------------

def _tension(model: CraneModel) -> float:
    """T = m·(g·cos θ + l·θ̇² − l̈ − ẍ·sin θ) from the model's state, by (2) along the rope."""
    m, g = PLANT.payload_mass_kg, PLANT.gravity_m_s2
    th, om, l, lv = model.swing_angle, model.swing_rate, model.rope_length, model.rope_rate
    l_acc = model.hoist.acceleration(l, lv)
    x_acc, _ = model.accelerations(model.trolley_velocity, th, om, 0.0, l, lv, l_acc)
    return m * (g * math.cos(th) + l * om * om - l_acc - x_acc * math.sin(th))


def _horizontal_momentum(model: CraneModel) -> tuple[float, float]:
    """(M + m)·ẋ + m·d/dt(l·sin θ), and the size of its two parts (the scale of its rounding)."""
    M, m = PLANT.trolley_mass_kg, PLANT.payload_mass_kg
    trolley = (M + m) * model.trolley_velocity
    payload = m * (model.rope_rate * math.sin(model.swing_angle)
                   + model.rope_length * math.cos(model.swing_angle) * model.swing_rate)
    return trolley + payload, abs(trolley) + abs(payload)


def test_lifting_changes_the_energy_by_the_hoists_work_and_keeps_the_horizontal_momentum():
    hoist = _drive()
    hoist.command(0.0, -0.2)                                         # lift at 0.2 m/s
    model = CraneModel(PLANT, 0.001, swing_angle=math.radians(10.0), friction=False, hoist=hoist)
    model.trolley_velocity = 0.3
    e0, (p0, scale) = model.energy(), _horizontal_momentum(model)
    work, power = 0.0, -_tension(model) * model.rope_rate
    drift = 0.0
    for _ in range(2000):                                            # 2 s in 1 ms steps
        model.advance(0.0, 0.001)
        tension = _tension(model)
        assert model.rope_tension() == pytest.approx(tension, abs=1e-12)
        now = -tension * model.rope_rate
        work += 0.5 * (power + now) * 0.001
        power = now
        p, size = _horizontal_momentum(model)
        drift, scale = max(drift, abs(p - p0)), max(scale, size)
    lifted = PLANT.rope_length_m - model.rope_length
    assert lifted > 0.35                                             # it really lifted (to 0.36 m)
    gained = model.energy() - e0
    assert gained > 0.5 * PLANT.payload_mass_kg * PLANT.gravity_m_s2 * lifted
    assert gained == pytest.approx(work, rel=1e-4)
    assert drift < 1e-9 * scale


def test_without_hoisting_the_energy_is_conserved_as_before():
    for hoist in (None, _drive()):                    # no hoist; a hoist commanded to hold still
        model = CraneModel(PLANT, 0.001, swing_angle=math.radians(20.0), friction=False, hoist=hoist)
        model.trolley_velocity = 0.3
        e0 = model.energy()
        for _ in range(100):
            model.advance(0.0, 0.05)                  # 5 s
        assert model.rope_length == PLANT.rope_length_m and model.rope_rate == 0.0
        assert abs(model.energy() - e0) < 1e-7 * e0


def test_the_3d_crane_without_lateral_swing_hoisting_is_the_2d_crane():
    flat_hoist, spatial_hoist = _drive(), _drive()
    flat = CraneModel(PLANT, 0.001, 0.05, friction=False, hoist=flat_hoist)
    spatial = CraneModel3D(NO_FRICTION, 20.0, NO_FRICTION, NO_FRICTION, 0.001, 0.05, 0.0, hoist=spatial_hoist)
    for k in range(2000):                             # 10 s: lift, lower, hold
        t = k * 0.005
        speed = -0.15 if t < 3.0 else (0.2 if t < 6.0 else 0.0)
        flat_hoist.command(t, speed)
        spatial_hoist.command(t, speed)
        force = 5.0 * math.sin(0.01 * k)
        flat.advance(force, 0.005)
        spatial.advance((force, 0.0), 0.005)
        assert spatial.positions[0] == pytest.approx(flat.trolley_position, abs=1e-12)
        assert spatial.swing_angles[0] == pytest.approx(flat.swing_angle, abs=1e-12)
        assert spatial.rope_length == pytest.approx(flat.rope_length, abs=1e-12)
    assert spatial.velocities[0] == pytest.approx(flat.trolley_velocity, abs=1e-12)
    assert spatial.rope_tension() == pytest.approx(flat.rope_tension(), abs=1e-12)
    assert spatial.positions[1] == 0.0 and spatial.swing_angles[1] == 0.0
    assert abs(flat.rope_length - PLANT.rope_length_m) > 0.1          # the rope really moved (to 0.885 m)


def test_the_3d_crane_hoisting_changes_its_energy_by_the_hoists_work():
    hoist = _drive()
    hoist.command(0.0, -0.2)
    model = CraneModel3D(NO_FRICTION, 20.0, NO_FRICTION, NO_FRICTION, 0.001, 0.2, 0.15, hoist=hoist)
    model.velocities, model.swing_rates = [0.3, -0.2], [0.4, -0.3]
    e0, work, power = model.energy(), 0.0, 0.0                        # l̇ = 0 at the start
    for _ in range(2000):
        model.advance((0.0, 0.0), 0.001)
        now = -model.rope_tension() * model.rope_rate
        work += 0.5 * (power + now) * 0.001
        power = now
    assert model.rope_length < 0.4
    assert model.energy() - e0 == pytest.approx(work, rel=1e-4)


# ---- the hoist drive --------------------------------------------------------------------------------------------

def test_hoist_drive_in_velocity_mode_reaches_its_speed_within_the_acceleration_limit():
    hoist = _drive()
    hoist.command(0.0, 0.2)                                           # lower at 0.2 m/s
    model = CraneModel(PLANT, 0.001, hoist=hoist)
    rates = [0.0]
    for _ in range(1000):
        model.advance(0.0, 0.001)
        rates.append(model.rope_rate)
    steps = np.diff(rates) / 0.001
    assert np.max(np.abs(steps)) <= ACCEL_LIMIT * (1.0 + 1e-12)
    # the loop asks 50/s · 0.2 m/s = 10 m/s² at first: the limit holds l̈ = 2 m/s² until l̇ = 0.16 m/s (80 ms)
    assert rates[50] == pytest.approx(0.1, abs=1e-12)
    assert steps[60] == pytest.approx(ACCEL_LIMIT, rel=1e-12)
    assert rates[-1] == pytest.approx(0.2, abs=1e-9)
    assert model.trolley_position == 0.0 and model.swing_angle == 0.0


def test_hoist_drive_in_position_mode_ends_at_the_commanded_length():
    hoist = _drive("position")
    model = CraneModel(PLANT, 0.001, hoist=hoist)
    hoist.command(0.0, 0.5)                                           # a step of 0.25 m up
    rates = [0.0]
    for _ in range(3000):
        model.advance(0.0, 0.001)
        rates.append(model.rope_rate)
    assert np.max(np.abs(np.diff(rates))) / 0.001 <= ACCEL_LIMIT * (1.0 + 1e-12)
    assert model.rope_length == pytest.approx(0.5, abs=1e-6)
    assert abs(model.rope_rate) < 1e-6
    # a ramp of commands, one per period: the length's change per period feeds forward (no 10 mm lag of kp)
    worst = 0.0
    for k in range(800):
        t = 3.0 + k * 0.005
        hoist.command(t, 0.5 + 0.1 * (t - 3.0))
        model.advance(0.0, 0.005)
        if model.t > 4.0:
            worst = max(worst, abs(model.rope_length - (0.5 + 0.1 * (model.t - 3.0))))
    assert worst < 5e-4
    hoist.hold(model.rope_length)
    held = model.rope_length
    model.advance(0.0, 1.0)
    assert model.rope_length == pytest.approx(held, abs=1e-6)


def test_hoist_drive_refuses_a_non_finite_command_and_an_unknown_mode():
    for mode in ("velocity", "position"):
        hoist = _drive(mode)
        for bad in (math.nan, math.inf, -math.inf):
            with pytest.raises(ValueError, match="finite"):
                hoist.command(0.0, bad)
    with pytest.raises(ValueError, match="velocity or position"):
        HoistDrive("torque", LOOP, ACCEL_LIMIT, POSITION_GAIN, 0.75)
    assert hoist_drive(PAPER) is None
    drive = hoist_drive(with_overrides(PAPER, hoist={"drive": "position"}, sim={"hoist_accel_limit_m_s2": 1.5}))
    assert drive.mode == "position" and drive.accel_limit == 1.5 and drive.commanded_length == 0.75


# ---- the pendulum with a prescribed rope motion -----------------------------------------------------------------

def test_the_pendulum_with_a_still_rope_is_the_fixed_rope_pendulum():
    def still(t: float) -> tuple[float, float, float]:
        return 0.75, 0.0, 0.0

    fixed, roped = Pendulum(0.75, 9.8, 0.001, 0.1, 0.2), Pendulum(0.75, 9.8, 0.001, 0.1, 0.2)
    flat, spatial = Pendulum3D(0.75, 9.8, 0.001, 0.1, 0.05), Pendulum3D(0.75, 9.8, 0.001, 0.1, 0.05)
    for k in range(1000):
        acc = math.sin(0.02 * k)
        fixed.advance(acc, 0.005)
        roped.advance(acc, 0.005, still, k * 0.005)
        flat.advance(acc, -0.5 * acc, 0.005)
        spatial.advance(acc, -0.5 * acc, 0.005, still, k * 0.005)
    assert abs(roped.swing_angle - fixed.swing_angle) <= 1e-15
    assert abs(roped.swing_rate - fixed.swing_rate) <= 1e-15
    assert abs(fixed.swing_angle) > 0.01                              # it swung
    for a, b in ((spatial.swing_angle_x, flat.swing_angle_x), (spatial.swing_rate_x, flat.swing_rate_x),
                 (spatial.swing_angle_y, flat.swing_angle_y), (spatial.swing_rate_y, flat.swing_rate_y)):
        assert abs(a - b) <= 1e-15
    assert roped.rope_length == 0.75


# ---- the positioning proof: the planners with l(t) ----------------------------------------------------------------

def _without_correction(monkeypatch: pytest.MonkeyPatch) -> None:
    """The simulation's planners with R̄ ≡ 0: a correction filter of 10¹² s never lets R into the plan."""
    real = simulation.make_planner

    def make(*args, **kwargs):
        planner = real(*args, **kwargs)
        planner.correction_filter = 1e12
        return planner

    monkeypatch.setattr(simulation, "make_planner", make)


@pytest.mark.parametrize("schedule", ["fixed", "sqrt"])
@pytest.mark.parametrize("rope", [0.4, 1.2])
def test_kinematic_sun_fang_positions_exactly_while_hoisting(schedule, rope):
    cfg = with_overrides(HOIST, planner={"swing_gain_schedule": schedule})
    m = simulate(cfg, 0.6, 15.0, kinematic=True, hoist=(rope,)).metrics
    assert abs(m.final_error_m) < 5e-5
    assert m.residual_swing_deg < 0.05
    assert m.rope_length_min_m == pytest.approx(min(rope, 0.75), abs=1e-9)
    assert m.rope_length_max_m == pytest.approx(max(rope, 0.75), abs=1e-9)


@pytest.mark.parametrize(("schedule", "least_error_m"), [("fixed", 1e-3), ("sqrt", 5e-3)])
@pytest.mark.parametrize("rope", [0.4, 1.2])
def test_without_the_correction_hoisting_leaves_the_trolley_off_target(monkeypatch, schedule, least_error_m, rope):
    _without_correction(monkeypatch)
    cfg = with_overrides(HOIST, planner={"swing_gain_schedule": schedule})
    m = simulate(cfg, 0.6, 15.0, kinematic=True, hoist=(rope,)).metrics
    # measured: lift −3.0 mm (fixed λ), −12.0 mm (λ ∝ √l); lower +2.8 mm, +14.6 mm
    assert abs(m.final_error_m) >= least_error_m
    assert m.residual_swing_deg < 0.05                                # the swing is damped all the same


@pytest.mark.parametrize("rope", [0.4, 1.2])
def test_kinematic_sun_fang_measured_positions_exactly_while_hoisting(rope):
    m = simulate(_kind(HOIST, "sun-fang-measured"), 0.6, 15.0, kinematic=True, hoist=(rope,)).metrics
    assert abs(m.final_error_m) < 5e-5
    assert m.residual_swing_deg < 0.05


# ---- without a hoist nothing changed --------------------------------------------------------------------------------

def _setpoints(planner, ticks: int = 3000) -> list[tuple[float, float, float]]:
    planner.retarget((0.6,))
    out = []
    for k in range(1, ticks + 1):
        t = k * 0.005
        angle = 0.02 * math.sin(2.0 * t) * math.exp(-0.1 * t)
        (sp,) = planner.step(t, (angle,), (0.04 * math.cos(2.0 * t),), (0.1 * math.sin(t),))
        out.append((sp.position, sp.velocity, sp.acceleration))
    return out


@pytest.mark.parametrize("kind", ["reference", "sun-fang", "sun-fang-measured", "zv", "zvd"])
def test_planners_without_a_rope_are_bit_identical_with_or_without_a_hoist_configured(kind):
    plain = _setpoints(make_planner(_kind(PAPER, kind)))
    assert plain == _setpoints(make_planner(_kind(HOIST, kind), rope=None))
    # with the rope estimate but the rope held still: the hoisting code path, the same plan
    hoisting = make_planner(_kind(HOIST, kind), rope=rope_estimate(HOIST))
    assert hoisting.rope is not None
    held = _setpoints(hoisting)
    assert np.max(np.abs(np.asarray(held) - np.asarray(plain))) <= 1e-12


def test_a_hoist_drive_with_the_rope_held_still_gives_the_same_kinematic_move():
    plain = simulate(PAPER, 0.6, 15.0, kinematic=True)
    held = simulate(HOIST, 0.6, 15.0, kinematic=True)
    assert held.trace.hoist and not plain.trace.hoist
    for column in ("trolley_position_m", "planned_position_m", "swing_angle_rad", "planner_swing_angle_rad"):
        assert np.max(np.abs(held.trace.array(column) - plain.trace.array(column))) <= 1e-12
    assert np.all(held.trace.array("rope_length_m") == 0.75)
    assert "rope_length_min_m" not in plain.metrics.as_dict()
    assert held.metrics.as_dict()["rope_length_min_m"] == 0.75


# ---- closed loop ---------------------------------------------------------------------------------------------------

@pytest.mark.parametrize(("kind", "drive"), [("sun-fang", "velocity"), ("sun-fang-measured", "velocity"),
                                             ("sun-fang", "position")])
def test_closed_loop_lift_while_travelling(kind, drive):
    cfg = with_overrides(PAPER, planner={"kind": kind}, hoist={"drive": drive})
    result = simulate(cfg, 0.6, 20.0, hoist=(0.4,))
    m = result.metrics
    assert abs(m.final_error_m) < 1e-3
    assert m.residual_swing_deg < 0.5
    assert m.rope_length_min_m == pytest.approx(0.4, abs=1e-3)
    assert m.rope_length_max_m == pytest.approx(0.75, abs=1e-6)
    assert result.trace.array("rope_length_m")[-1] == pytest.approx(0.4, abs=1e-3)
    assert result.trace.array("planned_rope_length_m")[-1] == pytest.approx(0.4, abs=1e-12)


def test_closed_loop_lift_travel_lower():
    result = simulate(HOIST, 0.6, 20.0, hoist=(0.45, 0.75))
    m, trace = result.metrics, result.trace
    t, rope, x = trace.array("time_s"), trace.array("rope_length_m"), trace.array("trolley_position_m")
    lowest = int(np.argmin(rope))
    assert m.rope_length_min_m == pytest.approx(0.45, abs=1e-3)
    assert 0.05 < x[lowest] < 0.55                    # up at the top while the trolley travels
    assert rope[-1] == pytest.approx(0.75, abs=1e-3)
    back = t[np.nonzero(np.abs(rope - 0.75) >= 1e-3)[0][-1] + 1]
    assert t[lowest] < back <= m.ts_s                 # lowered again by the time the travel settles
    assert abs(m.final_error_m) < 1e-3
    assert m.residual_swing_deg < 0.5


def test_two_axes_kinematic_sun_fang_positions_exactly_while_hoisting():
    cfg = with_overrides(HOIST, axes={"bridge": {"carriage_mass_kg": 20}})
    m = simulate(cfg, (0.6, 0.4), 15.0, kinematic=True, hoist=(0.4,)).metrics
    assert m.final_error_m < 5e-5                     # planar: the distance to the target
    assert m.residual_swing_deg < 0.05
    assert m.rope_length_min_m == pytest.approx(0.4, abs=1e-9)
    assert m.as_dict()["rope_length_max_m"] == pytest.approx(0.75, abs=1e-9)


# ---- config ----------------------------------------------------------------------------------------------------

def test_the_rope_range_is_the_hoists_range_or_the_one_rope():
    assert rope_range(PAPER) == (0.75, 0.75)
    assert rope_range(HOIST) == (0.3, 1.5)
    assert rope_range(with_overrides(PAPER, hoist={"drive": "position", "rope_length_min_m": 0.5,
                                                   "rope_length_max_m": 1.0})) == (0.5, 1.0)


@pytest.mark.parametrize("length", [0.2, 2.0])
def test_a_start_rope_outside_the_hoist_range_is_refused(length):
    with pytest.raises(ConfigError) as err:
        with_overrides(HOIST, crane={"rope_length_m": length})
    message = str(err.value)
    assert f"crane.rope_length_m = {length:g}" in message
    assert "hoist.rope_length_min_m" in message and "rope_length_max_m" in message
    with pytest.raises(ConfigError, match=r"sim\.rope_length_m = 1\.6"):
        with_overrides(HOIST, sim={"rope_length_m": 1.6})
    # no hoist: fine, below the rope's suspension point
    assert with_overrides(PAPER, crane={"rope_length_m": length, "suspension_height_m": 3.0}).crane.rope_length_m \
        == length


@pytest.mark.parametrize(("shortest", "longest"), [(1.0, 1.0), (1.2, 0.5)])
def test_an_empty_hoist_range_is_refused(shortest, longest):
    with pytest.raises(ConfigError, match=r"rope_length_min_m = .* must be below rope_length_max_m"):
        with_overrides(HOIST, hoist={"rope_length_min_m": shortest, "rope_length_max_m": longest})


def test_min_time_with_a_hoist_is_refused():
    with pytest.raises(ConfigError, match=r"min-time.*hoist"):
        with_overrides(HOIST, planner={"kind": "min-time"})


def test_sun_fang_measured_invariant_filter_must_exceed_lambda_over_g_at_the_longest_rope():
    # λ ∝ √l: λ(1.5 m) = 8·√2 = 11.31, λ/g = 1.154 s > 0.9 s
    with pytest.raises(ConfigError, match=r"invariant_filter_s = 0.9 s must exceed λ/g = 1.154 s"):
        with_overrides(HOIST, planner={"kind": "sun-fang-measured", "invariant_filter_s": 0.9})
    # a fixed λ = 8: λ/g = 0.816 s; without a hoist the bound holds at the one rope length
    with_overrides(HOIST, planner={"kind": "sun-fang-measured", "invariant_filter_s": 0.9,
                                   "swing_gain_schedule": "fixed"})
    with_overrides(PAPER, planner={"kind": "sun-fang-measured", "invariant_filter_s": 0.9})
    with pytest.raises(ConfigError, match=r"invariant_filter_s = 1.5 s must exceed λ/g = 1.633 s"):
        with_overrides(PAPER, planner={"kind": "sun-fang-measured", "swing_gain": 16.0})


def test_the_gain_check_holds_at_the_shortest_rope_of_a_scheduled_lambda():
    # λ(0.3 m) = 1.2·√(0.3/0.75) = 0.759 < 1/cos 10° = 1.0154
    with pytest.raises(ConfigError, match=r"0\.7589 at the shortest rope 0\.3 m.*1\.0154"):
        with_overrides(HOIST, planner={"swing_gain": 1.2})
    with_overrides(HOIST, planner={"swing_gain": 1.2, "swing_gain_schedule": "fixed"})
    with_overrides(PAPER, planner={"swing_gain": 1.2})


def test_rope_target_problems():
    assert "no hoist drive" in rope_target_problem(PAPER, (0.4,))
    assert rope_target_problem(HOIST, (0.4,)) is None
    assert rope_target_problem(HOIST, (0.3, 1.5)) is None
    assert "outside the hoist limits 0.3 … 1.5 m" in rope_target_problem(HOIST, (0.2,))
    assert "outside the hoist limits" in rope_target_problem(HOIST, (0.4, 1.6))
    assert "one rope length or two" in rope_target_problem(HOIST, (0.4, 0.5, 0.6))
    assert "one rope length or two" in rope_target_problem(HOIST, ())
    for bad in (math.nan, math.inf):
        assert "not a finite number" in rope_target_problem(HOIST, (bad,))
    with pytest.raises(ValueError, match="outside the hoist limits"):
        simulate(HOIST, 0.6, 1.0, hoist=(0.2,))
    with pytest.raises(ValueError, match="no hoist drive"):
        simulate(PAPER, 0.6, 1.0, kinematic=True, hoist=(0.4,))


# ---- the command line ----------------------------------------------------------------------------------------------

def test_simulate_hoist_on_the_command_line(capsys):
    assert cli_main(["simulate", "--hoist", "0.4", "--target", "0.6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["hoist_drive"] == "velocity" and out["hoist_m"] == [0.4]
    assert out["rope_length_min_m"] == pytest.approx(0.4, abs=1e-3)
    assert out["rope_length_max_m"] == pytest.approx(0.75, abs=1e-9)
    assert abs(out["final_error_m"]) < 1e-3

    assert cli_main(["simulate", "--hoist", "0.2", "--target", "0.6", "--json"]) == 3     # refused, as by `move`
    captured = capsys.readouterr()
    assert "outside the hoist limits" in captured.err and captured.out == ""

    assert cli_main(["simulate", "--target", "0.6", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert not any(key.startswith(("rope_", "hoist_")) for key in out)
