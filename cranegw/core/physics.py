"""Crane physics: girder friction, the payload pendulum, the hoist drive and the nonlinear overhead crane.

The 2-D crane (1)–(3), with the rope length l(t) that a hoist changes (the paper's future work):

    (M + m)·ẍ + m·l̈·sin θ + m·l·θ̈·cos θ + 2·m·l̇·θ̇·cos θ − m·l·θ̇²·sin θ = Fa − fr
    m·l̈ + m·ẍ·sin θ − m·l·θ̇² − m·g·cos θ = Fl        (along the rope: Fl = −T, T the rope tension)
    l·θ̈ + 2·l̇·θ̇ + ẍ·cos θ + g·sin θ = 0
    fr = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ

which with l̇ = l̈ = 0 are the paper's. The rope length is not driven by a force here: the hoist drive runs
in velocity or position mode (`HoistDrive`), so l̈ is what its loop makes it, and the tension T it must
hold follows from the second equation (`rope_tension`).

The gateway uses the pendulum (a stand-in for a lost swing sensor) and the friction model (the
controller's feed-forward); the simulated drive and `cranegw simulate` use the whole crane. All of it is
integrated by RK4 at a fixed step (1 ms or finer), with the input held between control periods.

The model's range: its fastest motion is the payload swinging against a free carriage, at
ω = √((1 + m/M)·g/l) (the trolley's mass M, the payload's m). The step h resolves it while ω·h ≤ 1, a third
of RK4's stability bound 2√2 on the imaginary axis: beyond, the integration damps and shifts that swing, far
beyond (ω·h > 2√2) the state diverges. With the paper's 0.75 m rope and h = 1 ms that is m/M ≤ 7.7·10⁴;
the paper's crane has m/M = 0.146, `config/industrial.yaml` 2.5. `model_range_problems` checks a config
(`cranegw config check` warns), and a state that is no longer finite raises `ModelDiverged`, naming it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from cranegw.config import Config, CraneConfig, axis_crane, axis_names, carriage_mass_kg, rope_range


def girder_friction(trolley_velocity: float, crane: CraneConfig) -> float:
    """fr = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ (N): the friction model of the paper's testbed."""
    v = trolley_velocity
    return crane.friction_coulomb_n * math.tanh(v / crane.friction_xi_m_s) - crane.friction_kr_n_s2_m2 * abs(v) * v


def _rk4(derivative: Callable[[list[float]], Sequence[float]], state: list[float], n: int, h: float
         ) -> list[float]:
    """`n` classical Runge–Kutta steps of `h` s of ṡ = derivative(s) from `state`."""
    for _ in range(n):
        k1 = derivative(state)
        k2 = derivative([v + 0.5 * h * d for v, d in zip(state, k1, strict=True)])
        k3 = derivative([v + 0.5 * h * d for v, d in zip(state, k2, strict=True)])
        k4 = derivative([v + h * d for v, d in zip(state, k3, strict=True)])
        state = [v + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for v, a, b, c, d in zip(state, k1, k2, k3, k4, strict=True)]
    return state


def _substeps(duration: float, max_step: float) -> tuple[int, float]:
    n = max(1, math.ceil(duration / max_step - 1e-9))
    return n, duration / n


RopeMotion = Callable[[float], tuple[float, float, float]]   # t (s) → (l m, l̇ m/s, l̈ m/s²)

STEP_RESOLUTION = 1.0     # ω·h at most (the module's docstring)


class ModelDiverged(RuntimeError):
    """The crane model's state is no longer finite."""


def mass_ratio_limit(rope_length_m: float, gravity_m_s2: float, step_s: float) -> float:
    """The largest payload/trolley mass ratio m/M whose coupled swing √((1 + m/M)·g/l) the step h (s) resolves
    on a rope of l (m)."""
    return rope_length_m / gravity_m_s2 * (STEP_RESOLUTION / step_s) ** 2 - 1.0


def model_range_problems(cfg: Config) -> list[str]:
    """Why the simulated crane (`sim.*` over `crane.*`) is outside the model's range: per axis, a mass ratio
    whose coupled swing at the shortest rope the model step `sim.model_step_s` does not resolve."""
    plant = cfg.sim.plant(cfg.crane)
    shortest = min(rope_range(cfg)[0], plant.rope_length_m)
    limit = mass_ratio_limit(shortest, plant.gravity_m_s2, cfg.sim.model_step_s)
    problems = []
    for name in axis_names(cfg):
        carriage = axis_crane(cfg, name, plant).trolley_mass_kg
        ratio = plant.payload_mass_kg / carriage
        if ratio > limit:
            problems.append(f"payload/{'trolley' if name == 'trolley' else 'carriage'} mass ratio m/M = "
                            f"{plant.payload_mass_kg:g} kg / {carriage:g} kg = {ratio:.3g} is outside the crane "
                            f"model's range, m/M ≤ {limit:.3g} at the rope {shortest:g} m and sim.model_step_s = "
                            f"{cfg.sim.model_step_s:g} s (docs/CONTROL.md)")
    return problems


class HoistDrive:
    """The hoist drive's own dynamics: a velocity loop of bandwidth `velocity_loop_per_s` within an
    acceleration limit, l̈ = clip(k·(l̇* − l̇), ±a_max). In velocity mode l̇* is the commanded rope speed; in
    position mode the drive closes the rope-length loop itself, l̇* = l̇ff + kp·(l_c − l), with l̇ff the
    commanded length's change per command period (as a CiA 402 drive in cyclic synchronous position mode
    interpolates its targets)."""

    def __init__(self, mode: str, velocity_loop_per_s: float, accel_limit_m_s2: float, position_gain_per_s: float,
                 rope_length_m: float):
        if mode not in ("velocity", "position"):
            raise ValueError(f"hoist drive mode must be velocity or position, got {mode!r}")
        self.mode = mode
        self.velocity_loop = velocity_loop_per_s
        self.accel_limit = accel_limit_m_s2
        self.position_gain = position_gain_per_s
        self.commanded_length = rope_length_m    # m (position mode)
        self.commanded_speed = 0.0               # m/s (velocity mode: the command; position mode: l̇ff)
        self._commanded_at: float | None = None

    def command(self, t: float, value: float, enabled: bool = True) -> None:
        """The command received at time t: a rope speed (m/s) or a rope length (m); disabled: hold still."""
        if not math.isfinite(value):
            raise ValueError(f"hoist command must be finite, got {value!r}")
        if self.mode == "velocity":
            self.commanded_speed = value if enabled else 0.0
            return
        if enabled and self._commanded_at is not None and t > self._commanded_at:
            self.commanded_speed = (value - self.commanded_length) / (t - self._commanded_at)
        else:
            self.commanded_speed = 0.0
        self.commanded_length = value
        self._commanded_at = t if enabled else None

    def hold(self, rope_length_m: float) -> None:
        """Disabled (the brake holds): the rope stays at `rope_length_m`."""
        self.commanded_speed = 0.0
        self.commanded_length = rope_length_m
        self._commanded_at = None

    def acceleration(self, rope_length: float, rope_rate: float) -> float:
        """l̈ (m/s²) at rope length l (m) and rate l̇ (m/s)."""
        target = self.commanded_speed
        if self.mode == "position":
            target += self.position_gain * (self.commanded_length - rope_length)
        a = self.velocity_loop * (target - rope_rate)
        return max(-self.accel_limit, min(self.accel_limit, a))


def hoist_drive(cfg: Config) -> HoistDrive | None:
    """The simulated hoist drive of the configured crane; None for a fixed rope."""
    if cfg.hoist.drive == "none":
        return None
    return HoistDrive(cfg.hoist.drive, cfg.sim.hoist_velocity_loop_per_s, cfg.sim.hoist_accel_limit_m_s2,
                      cfg.hoist.position_gain_per_s, cfg.sim.plant(cfg.crane).rope_length_m)


class Pendulum:
    """The payload on its rope driven by a prescribed trolley acceleration, (4): l·θ̈ + cos θ·ẍ + g·sin θ = 0,
    or with a prescribed rope motion l(t): l·θ̈ + 2·l̇·θ̇ + cos θ·ẍ + g·sin θ = 0.

    State: swing_angle (rad), swing_rate (rad/s). The kinematics do not depend on the masses (Remark 4).
    """

    def __init__(self, rope_length_m: float, gravity_m_s2: float, step_s: float = 0.001,
                 swing_angle: float = 0.0, swing_rate: float = 0.0):
        self.rope_length = rope_length_m
        self.gravity = gravity_m_s2
        self.step_s = step_s
        self.swing_angle = swing_angle
        self.swing_rate = swing_rate

    def angular_acceleration(self, theta: float, trolley_acceleration: float) -> float:
        """θ̈ (rad/s²) at swing angle θ (rad) under the trolley acceleration ẍ (m/s²)."""
        return -(math.cos(theta) * trolley_acceleration + self.gravity * math.sin(theta)) / self.rope_length

    def advance(self, trolley_acceleration: float, duration: float, rope: RopeMotion | None = None,
                t: float = 0.0) -> None:
        """Hold the trolley acceleration (m/s²) for `duration` s; `rope`: the rope's motion, from time t (s)."""
        if rope is not None:
            self._advance_hoisting(trolley_acceleration, duration, rope, t)
            return
        n, h = _substeps(duration, self.step_s)
        th, om, f, a = self.swing_angle, self.swing_rate, self.angular_acceleration, trolley_acceleration
        for _ in range(n):
            b1 = f(th, a)
            b2 = f(th + 0.5 * h * om, a)
            b3 = f(th + 0.5 * h * (om + 0.5 * h * b1), a)
            b4 = f(th + h * (om + 0.5 * h * b2), a)
            th += h / 6.0 * (om + 2.0 * (om + 0.5 * h * b1) + 2.0 * (om + 0.5 * h * b2) + (om + h * b3))
            om += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.swing_angle, self.swing_rate = th, om

    def _advance_hoisting(self, a: float, duration: float, rope: RopeMotion, t: float) -> None:
        n, h = _substeps(duration, self.step_s)
        g = self.gravity

        def f(s: float, th: float, om: float) -> float:
            length, rate, _ = rope(s)
            return -(math.cos(th) * a + g * math.sin(th) + 2.0 * rate * om) / length

        th, om = self.swing_angle, self.swing_rate
        for i in range(n):
            s0 = t + i * h
            b1 = f(s0, th, om)
            b2 = f(s0 + 0.5 * h, th + 0.5 * h * om, om + 0.5 * h * b1)
            b3 = f(s0 + 0.5 * h, th + 0.5 * h * (om + 0.5 * h * b1), om + 0.5 * h * b2)
            b4 = f(s0 + h, th + h * (om + 0.5 * h * b2), om + h * b3)
            th += h / 6.0 * (om + 2.0 * (om + 0.5 * h * b1) + 2.0 * (om + 0.5 * h * b2) + (om + h * b3))
            om += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.swing_angle, self.swing_rate = th, om
        self.rope_length = rope(t + duration)[0]


class KinematicPendulum(Pendulum):
    """The paper's kinematic simulation: the payload of the physical crane driven by the planned acceleration.

    `implied_force` is the Fa that (1) and (3) would need for that motion, for the Table-I force indices. Its
    length is the pendulum's: the rope's and the hook offset (`crane.hook_offset_m`) below its end.
    """

    def __init__(self, plant: CraneConfig, step_s: float = 0.001, swing_angle: float = 0.0):
        super().__init__(plant.rope_length_m + plant.hook_offset_m, plant.gravity_m_s2, step_s, swing_angle)
        self.plant = plant

    def implied_force(self, trolley_velocity: float, trolley_acceleration: float,
                      rope: tuple[float, float, float] | None = None) -> float:
        """Fa (N) for the motion; `rope`: the pendulum's (l, l̇, l̈) now, when the rope length changes."""
        p = self.plant
        m, l = p.payload_mass_kg, self.rope_length
        th, om = self.swing_angle, self.swing_rate
        if rope is None:
            th_acc = self.angular_acceleration(th, trolley_acceleration)
            swing_term = m * l * (th_acc * math.cos(th) - om * om * math.sin(th))
        else:
            l, rate, rope_acc = rope
            s, c = math.sin(th), math.cos(th)
            th_acc = -(c * trolley_acceleration + self.gravity * s + 2.0 * rate * om) / l
            swing_term = m * (rope_acc * s + l * th_acc * c + 2.0 * rate * om * c - l * om * om * s)
        return (p.trolley_mass_kg + m) * trolley_acceleration + swing_term + girder_friction(trolley_velocity, p)


def _diverged(t: float, out_of_range: str | None) -> ModelDiverged:
    cause = out_of_range or "the config is within the model's range; the forces or the gains drove it there"
    return ModelDiverged(f"the simulated crane diverged at t = {t:.3f} s (the crane model's state is no longer "
                         f"finite): {cause}")


def _check_finite(t: float, state: Sequence[float], out_of_range: str | None) -> None:
    if not all(math.isfinite(value) for value in state):
        raise _diverged(t, out_of_range)


class CraneModel:
    """The crane (1)–(3) under a drive force, with the rope length that an optional hoist drive changes.

    State: trolley_position (m), trolley_velocity (m/s), swing_angle (rad), swing_rate (rad/s),
    rope_length (m), rope_rate (m/s); time t (s). Without a hoist the rope stays at the plant's length. The
    payload swings `crane.hook_offset_m` below the rope's end (the hook and rigging), on the rope's line.
    `out_of_range`: why the config is outside the model's range, for the message of `ModelDiverged`."""

    def __init__(self, plant: CraneConfig, step_s: float = 0.001, swing_angle: float = 0.0,
                 friction: bool = True, hoist: HoistDrive | None = None, out_of_range: str | None = None):
        if not 0.0 < step_s <= 0.001:
            raise ValueError(f"model step must be in (0, 1 ms], got {step_s} s")
        self.plant = plant
        self.out_of_range = out_of_range
        self.step_s = step_s
        self.friction = friction
        self.hoist = hoist
        self.t = 0.0
        self.trolley_position = 0.0
        self.trolley_velocity = 0.0
        self.swing_angle = swing_angle
        self.swing_rate = 0.0
        self.trolley_acceleration = 0.0
        self.rope_length = plant.rope_length_m
        self.rope_rate = 0.0
        self.rope_acceleration = 0.0

    def _rope_acceleration(self, length: float, rate: float) -> float:
        return 0.0 if self.hoist is None else self.hoist.acceleration(length, rate)

    def accelerations(self, v: float, theta: float, omega: float, force: float, rope_length: float | None = None,
                      rope_rate: float = 0.0, rope_acceleration: float = 0.0) -> tuple[float, float]:
        """(ẍ, θ̈) at the given state and drive force Fa (N), with the rope at (l, l̇, l̈) (default: at rest at
        the plant's length). Eliminating θ̈ leaves (M + m·sin²θ)·ẍ = Fx + m·sin θ·(l·θ̇² + g·cos θ − l̈)."""
        p = self.plant
        m, g = p.payload_mass_kg, p.gravity_m_s2
        l = (p.rope_length_m if rope_length is None else rope_length) + p.hook_offset_m
        s, c = math.sin(theta), math.cos(theta)
        fx = force - (girder_friction(v, p) if self.friction else 0.0)
        x_acc = (fx + m * l * omega * omega * s + m * g * s * c - m * rope_acceleration * s) / (p.trolley_mass_kg
                                                                                               + m * s * s)
        return x_acc, -(c * x_acc + g * s + 2.0 * rope_rate * omega) / l

    def advance(self, force: float, duration: float) -> None:
        """Hold the drive force Fa (N) and the hoist's command for `duration` s."""
        if not math.isfinite(force):
            raise ValueError(f"force must be finite, got {force!r}")
        n, h = _substeps(duration, self.step_s)
        x, v, th, om = self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate
        rl, rv = self.rope_length, self.rope_rate
        acc, racc = self.accelerations, self._rope_acceleration
        hoisting = self.hoist is not None      # without a hoist the rope's acceleration is 0.0: not asked for
        r1 = r2 = r3 = r4 = 0.0
        try:
            for _ in range(n):
                if hoisting:
                    r1 = racc(rl, rv)
                a1, b1 = acc(v, th, om, force, rl, rv, r1)
                l2, w2 = rl + 0.5 * h * rv, rv + 0.5 * h * r1
                if hoisting:
                    r2 = racc(l2, w2)
                a2, b2 = acc(v + 0.5 * h * a1, th + 0.5 * h * om, om + 0.5 * h * b1, force, l2, w2, r2)
                l3, w3 = rl + 0.5 * h * w2, rv + 0.5 * h * r2
                if hoisting:
                    r3 = racc(l3, w3)
                a3, b3 = acc(v + 0.5 * h * a2, th + 0.5 * h * (om + 0.5 * h * b1), om + 0.5 * h * b2, force, l3, w3, r3)
                l4, w4 = rl + h * w3, rv + h * r3
                if hoisting:
                    r4 = racc(l4, w4)
                a4, b4 = acc(v + h * a3, th + h * (om + 0.5 * h * b2), om + h * b3, force, l4, w4, r4)
                x += h / 6.0 * (v + 2.0 * (v + 0.5 * h * a1) + 2.0 * (v + 0.5 * h * a2) + (v + h * a3))
                th += h / 6.0 * (om + 2.0 * (om + 0.5 * h * b1) + 2.0 * (om + 0.5 * h * b2) + (om + h * b3))
                v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                om += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                rl += h / 6.0 * (rv + 2.0 * w2 + 2.0 * w3 + w4)
                rv += h / 6.0 * (r1 + 2.0 * r2 + 2.0 * r3 + r4)
        except (ValueError, OverflowError):      # the sine of an infinite angle: already diverged
            raise _diverged(self.t + duration, self.out_of_range) from None
        _check_finite(self.t + duration, (x, v, th, om, rl, rv), self.out_of_range)
        self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate = x, v, th, om
        self.rope_length, self.rope_rate = rl, rv
        self.rope_acceleration = racc(rl, rv)
        self.trolley_acceleration = acc(v, th, om, force, rl, rv, self.rope_acceleration)[0]
        self.t += duration

    def axis_states(self) -> tuple[tuple[float, float, float, float], ...]:
        """(position m, velocity m/s, swing angle rad, swing rate rad/s) of each axis: the one."""
        return ((self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate),)

    def apply(self, forces: tuple[float, ...], duration: float) -> None:
        """Hold one drive force per axis (N) for `duration` s."""
        self.advance(forces[0], duration)

    def rope_tension(self) -> float:
        """The rope tension T (N) now: m·(g·cos θ + l·θ̇² − l̈ − ẍ·sin θ); below zero the rope would go slack."""
        p = self.plant
        m, g = p.payload_mass_kg, p.gravity_m_s2
        th, om = self.swing_angle, self.swing_rate
        return m * (g * math.cos(th) + (self.rope_length + p.hook_offset_m) * om * om - self.rope_acceleration
                    - self.trolley_acceleration * math.sin(th))

    def impulse(self, impulse_x_n_s: float, impulse_y_n_s: float = 0.0) -> None:
        """A horizontal impulse on the payload; a 2-D crane has no y."""
        self.payload_impulse(impulse_x_n_s)

    def payload_impulse(self, impulse_n_s: float) -> None:
        """A horizontal impulse J on the payload (a gust or a knock): Δq̇ = M(q)⁻¹·(J, J·l·cos θ)."""
        p = self.plant
        m, M, l = p.payload_mass_kg, p.trolley_mass_kg, self.rope_length + p.hook_offset_m
        s, c = math.sin(self.swing_angle), math.cos(self.swing_angle)
        d = M + m * s * s
        self.trolley_velocity += impulse_n_s * s * s / d
        self.swing_rate += impulse_n_s * M * c / (m * l * d)

    def energy(self) -> float:
        """Kinetic plus potential energy (J), with the payload's radial speed l̇; conserved without force,
        friction and hoisting, and changed by −∫T·l̇ dt when the hoist moves the rope."""
        p = self.plant
        m, M, l, g = p.payload_mass_kg, p.trolley_mass_kg, self.rope_length + p.hook_offset_m, p.gravity_m_s2
        v, th, om, lv = self.trolley_velocity, self.swing_angle, self.swing_rate, self.rope_rate
        s, c = math.sin(th), math.cos(th)
        px, pz = v + lv * s + l * om * c, l * om * s - lv * c
        lowered = self.rope_length - p.rope_length_m
        return 0.5 * M * v * v + 0.5 * m * (px * px + pz * pz) + m * g * l * (1.0 - c) - m * g * lowered


def double_pendulum_frequencies(rope_m: float, rigging_m: float, hook_kg: float, payload_kg: float,
                                gravity_m_s2: float) -> tuple[float, float]:
    """The two natural frequencies (rad/s, lower first) of a hook on its rope with the payload on its rigging below,
    hanging from a fixed point, linearised: det(K − ω²·M) = 0 with M = [[(m1+m2)·l1², m2·l1·l2], [m2·l1·l2,
    m2·l2²]] and K = diag((m1+m2)·g·l1, m2·g·l2)."""
    l1, l2, m1, m2, g = rope_m, rigging_m, hook_kg, payload_kg, gravity_m_s2
    mt = m1 + m2
    a = mt * m2 * l1 * l1 * l2 * l2 - (m2 * l1 * l2) ** 2
    b = -(mt * l1 * l1 * m2 * g * l2 + m2 * l2 * l2 * mt * g * l1)
    c = mt * g * l1 * m2 * g * l2
    root = math.sqrt(b * b - 4.0 * a * c)
    return math.sqrt((-b - root) / (2.0 * a)), math.sqrt((-b + root) / (2.0 * a))


class DoublePendulumCrane:
    """The one-axis crane whose payload hangs on a rigging below a hook (the simulated plant only, `crane.
    hook_mass_kg` and `crane.rigging_length_m`): the trolley x, the rope's angle θ1 (what the swing sensor at the
    trolley measures) and the rigging's θ2. Lagrange's equations M(q)·q̈ = Q with, for m_t = m1 + m2,

        M = [[M + m_t, m_t·l1·C1, m2·l2·C2], [m_t·l1·C1, m_t·l1², m2·l1·l2·C12], [m2·l2·C2, m2·l1·l2·C12, m2·l2²]]
        Q = (F − fr + m_t·l1·S1·θ̇1² + m2·l2·S2·θ̇2², −m2·l1·l2·S12·θ̇2² − m_t·g·l1·S1, m2·l1·l2·S12·θ̇1² − m2·g·l2·S2)

    with C12 = cos(θ1 − θ2), S12 = sin(θ1 − θ2). The interface is `CraneModel`'s, without a hoist."""

    hoist = None

    def __init__(self, plant: CraneConfig, step_s: float = 0.001, swing_angle: float = 0.0,
                 out_of_range: str | None = None):
        if not 0.0 < step_s <= 0.001:
            raise ValueError(f"model step must be in (0, 1 ms], got {step_s} s")
        if plant.hook_mass_kg <= 0.0 or plant.rigging_length_m <= 0.0:
            raise ValueError("a double pendulum needs crane.hook_mass_kg > 0 and crane.rigging_length_m > 0")
        self.plant = plant
        self.step_s = step_s
        self.out_of_range = out_of_range
        self.t = 0.0
        self.trolley_position = self.trolley_velocity = 0.0
        self.swing_angle, self.swing_rate = swing_angle, 0.0
        self.rigging_angle, self.rigging_rate = swing_angle, 0.0
        self.rope_length = plant.rope_length_m
        self.rope_rate = 0.0

    def accelerations(self, v: float, th1: float, om1: float, th2: float, om2: float, force: float
                      ) -> tuple[float, float, float]:
        """(ẍ, θ̈1, θ̈2) at the state and the drive force Fa (N)."""
        p = self.plant
        big, m2, g = p.trolley_mass_kg, p.payload_mass_kg, p.gravity_m_s2
        l1, l2, mt = p.rope_length_m, p.rigging_length_m, p.hook_mass_kg + p.payload_mass_kg
        s1, c1, s2, c2 = math.sin(th1), math.cos(th1), math.sin(th2), math.cos(th2)
        s12, c12 = math.sin(th1 - th2), math.cos(th1 - th2)
        a = ((big + mt, mt * l1 * c1, m2 * l2 * c2), (mt * l1 * c1, mt * l1 * l1, m2 * l1 * l2 * c12),
             (m2 * l2 * c2, m2 * l1 * l2 * c12, m2 * l2 * l2))
        q = (force - girder_friction(v, p) + mt * l1 * s1 * om1 * om1 + m2 * l2 * s2 * om2 * om2,
             -m2 * l1 * l2 * s12 * om2 * om2 - mt * g * l1 * s1, m2 * l1 * l2 * s12 * om1 * om1 - m2 * g * l2 * s2)
        x_acc, th1_acc, th2_acc = _solve([list(row) for row in a], list(q))
        return x_acc, th1_acc, th2_acc

    def advance(self, force: float, duration: float) -> None:
        """Hold the drive force Fa (N) for `duration` s."""
        if not math.isfinite(force):
            raise ValueError(f"force must be finite, got {force!r}")
        n, h = _substeps(duration, self.step_s)
        acc = self.accelerations

        def derivative(s: list[float]) -> tuple[float, ...]:
            x_acc, a1, a2 = acc(s[1], s[2], s[3], s[4], s[5], force)
            return (s[1], x_acc, s[3], a1, s[5], a2)

        state = [self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate, self.rigging_angle,
                 self.rigging_rate]
        try:
            state = _rk4(derivative, state, n, h)
        except (ValueError, OverflowError):
            raise _diverged(self.t + duration, self.out_of_range) from None
        _check_finite(self.t + duration, state, self.out_of_range)
        (self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate, self.rigging_angle,
         self.rigging_rate) = state
        self.t += duration

    def axis_states(self) -> tuple[tuple[float, float, float, float], ...]:
        """(position m, velocity m/s, the rope's swing angle rad, its rate rad/s): what the sensors see."""
        return ((self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate),)

    def apply(self, forces: tuple[float, ...], duration: float) -> None:
        self.advance(forces[0], duration)

    def impulse(self, impulse_x_n_s: float, impulse_y_n_s: float = 0.0) -> None:
        """A horizontal impulse J on the payload: M(q)·Δq̇ = Jᵀ·J, J the payload's Jacobian (1, l1·C1, l2·C2)."""
        p = self.plant
        l1, l2 = p.rope_length_m, p.rigging_length_m
        big, mt, m2 = p.trolley_mass_kg, p.hook_mass_kg + p.payload_mass_kg, p.payload_mass_kg
        c1, c2, c12 = math.cos(self.swing_angle), math.cos(self.rigging_angle), math.cos(self.swing_angle
                                                                                          - self.rigging_angle)
        mass = [[big + mt, mt * l1 * c1, m2 * l2 * c2], [mt * l1 * c1, mt * l1 * l1, m2 * l1 * l2 * c12],
                [m2 * l2 * c2, m2 * l1 * l2 * c12, m2 * l2 * l2]]
        dv, d1, d2 = _solve(mass, [impulse_x_n_s, impulse_x_n_s * l1 * c1, impulse_x_n_s * l2 * c2])
        self.trolley_velocity += dv
        self.swing_rate += d1
        self.rigging_rate += d2

    def energy(self) -> float:
        """Kinetic plus potential energy (J); conserved without force and friction."""
        p = self.plant
        l1, l2, g = p.rope_length_m, p.rigging_length_m, p.gravity_m_s2
        v, th1, om1, th2, om2 = (self.trolley_velocity, self.swing_angle, self.swing_rate, self.rigging_angle,
                                 self.rigging_rate)
        hook = (v + l1 * math.cos(th1) * om1, l1 * math.sin(th1) * om1)
        load = (hook[0] + l2 * math.cos(th2) * om2, hook[1] + l2 * math.sin(th2) * om2)
        kinetic = 0.5 * (p.trolley_mass_kg * v * v + p.hook_mass_kg * (hook[0] ** 2 + hook[1] ** 2)
                         + p.payload_mass_kg * (load[0] ** 2 + load[1] ** 2))
        potential = (p.hook_mass_kg * g * l1 * (1.0 - math.cos(th1))
                     + p.payload_mass_kg * g * (l1 * (1.0 - math.cos(th1)) + l2 * (1.0 - math.cos(th2))))
        return kinetic + potential


def swing_accelerations_3d(theta_x: float, rate_x: float, theta_y: float, rate_y: float, x_acc: float,
                           y_acc: float, rope_length_m: float, gravity_m_s2: float, rope_rate_m_s: float = 0.0
                           ) -> tuple[float, float]:
    """(θ̈x, θ̈y) of Remark 3's kinematics for trolley accelerations (ẍ, ÿ) (m/s²), with the rope's rate l̇:

        Cx·Cy·ẍ + l·Cy²·θ̈x − 2·l·Sy·Cy·θ̇x·θ̇y + 2·l̇·Cy²·θ̇x + g·Sx·Cy = 0
        Sx·Sy·ẍ − Cy·ÿ − l·θ̈y − 2·l̇·θ̇y − l·Sy·Cy·θ̇x² − g·Cx·Sy = 0

    the payload hanging at (x + l·Sx·Cy, y + l·Sy, −l·Cx·Cy) below the trolley at (x, y). The l̇ terms are
    2·l̇·u̇·∂u/∂θ of the rope's unit vector u; at θy = 0 this is l·θ̈ + 2·l̇·θ̇ + cos θ·ẍ + g·sin θ = 0.
    """
    sx, cx, sy, cy = math.sin(theta_x), math.cos(theta_x), math.sin(theta_y), math.cos(theta_y)
    l, g = rope_length_m, gravity_m_s2
    ax = -(cx * x_acc + g * sx - 2.0 * l * sy * rate_x * rate_y + 2.0 * rope_rate_m_s * cy * rate_x) / (l * cy)
    ay = (sx * sy * x_acc - cy * y_acc - sy * (l * cy * rate_x * rate_x + g * cx) - 2.0 * rope_rate_m_s * rate_y) / l
    return ax, ay


class Pendulum3D:
    """The payload driven by prescribed accelerations of the trolley in x and y (Remark 3's kinematics).

    State: swing_angle_x, swing_rate_x, swing_angle_y, swing_rate_y (rad, rad/s); θy = 0 is the 2-D pendulum.
    """

    def __init__(self, rope_length_m: float, gravity_m_s2: float, step_s: float = 0.001,
                 swing_angle_x: float = 0.0, swing_angle_y: float = 0.0):
        self.rope_length = rope_length_m
        self.gravity = gravity_m_s2
        self.step_s = step_s
        self.swing_angle_x, self.swing_rate_x = swing_angle_x, 0.0
        self.swing_angle_y, self.swing_rate_y = swing_angle_y, 0.0

    def advance(self, x_acc: float, y_acc: float, duration: float, rope: RopeMotion | None = None,
                t: float = 0.0) -> None:
        """Hold the trolley accelerations (m/s²) for `duration` s; `rope`: the rope's motion, from time t (s)."""
        n, h = _substeps(duration, self.step_s)
        l, g = self.rope_length, self.gravity
        th, om, ph, pr = self.swing_angle_x, self.swing_rate_x, self.swing_angle_y, self.swing_rate_y

        def f(s: float, th: float, om: float, ph: float, pr: float) -> tuple[float, float]:
            if rope is None:
                return swing_accelerations_3d(th, om, ph, pr, x_acc, y_acc, l, g)
            length, rate, _ = rope(s)
            return swing_accelerations_3d(th, om, ph, pr, x_acc, y_acc, length, g, rate)

        for i in range(n):
            s0, s1, s2 = t + i * h, t + (i + 0.5) * h, t + (i + 1) * h
            a1, b1 = f(s0, th, om, ph, pr)
            a2, b2 = f(s1, th + 0.5 * h * om, om + 0.5 * h * a1, ph + 0.5 * h * pr, pr + 0.5 * h * b1)
            a3, b3 = f(s1, th + 0.5 * h * (om + 0.5 * h * a1), om + 0.5 * h * a2,
                       ph + 0.5 * h * (pr + 0.5 * h * b1), pr + 0.5 * h * b2)
            a4, b4 = f(s2, th + h * (om + 0.5 * h * a2), om + h * a3, ph + h * (pr + 0.5 * h * b2), pr + h * b3)
            th += h / 6.0 * (om + 2.0 * (om + 0.5 * h * a1) + 2.0 * (om + 0.5 * h * a2) + (om + h * a3))
            ph += h / 6.0 * (pr + 2.0 * (pr + 0.5 * h * b1) + 2.0 * (pr + 0.5 * h * b2) + (pr + h * b3))
            om += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            pr += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.swing_angle_x, self.swing_rate_x, self.swing_angle_y, self.swing_rate_y = th, om, ph, pr
        if rope is not None:
            self.rope_length = rope(t + duration)[0]


class KinematicPendulum3D(Pendulum3D):
    """The paper's kinematic simulation in two axes; `implied_forces` are the (Fx, Fy) the 3-D crane needs."""

    def __init__(self, plant: CraneConfig, bridge_mass_kg: float, x_friction: CraneConfig, y_friction: CraneConfig,
                 step_s: float = 0.001, swing_angle_x: float = 0.0, swing_angle_y: float = 0.0):
        super().__init__(plant.rope_length_m, plant.gravity_m_s2, step_s, swing_angle_x, swing_angle_y)
        self.plant = plant
        self.bridge_mass = bridge_mass_kg
        self.friction = (x_friction, y_friction)

    def implied_forces(self, velocities: tuple[float, float], accelerations: tuple[float, float],
                       rope: tuple[float, float, float] | None = None) -> tuple[float, float]:
        """(Fx, Fy) (N) for the motion; `rope`: (l, l̇, l̈) now, when the rope length changes."""
        p = self.plant
        m, mt = p.payload_mass_kg, p.trolley_mass_kg
        l, rate, rope_acc = rope if rope is not None else (p.rope_length_m, 0.0, 0.0)
        state = (self.swing_angle_x, self.swing_rate_x, self.swing_angle_y, self.swing_rate_y)
        tx_acc, ty_acc = swing_accelerations_3d(*state, *accelerations, l, p.gravity_m_s2, rate)
        fx, fy = crane_3d_drive_terms(state, (tx_acc, ty_acc), accelerations, mt, self.bridge_mass, m, l, rate,
                                      rope_acc)
        return (fx + girder_friction(velocities[0], self.friction[0]),
                fy + girder_friction(velocities[1], self.friction[1]))


def crane_3d_drive_terms(state: tuple[float, float, float, float], swing_acc: tuple[float, float],
                         acc: tuple[float, float], trolley_kg: float, bridge_kg: float, payload_kg: float,
                         rope_m: float, rope_rate_m_s: float = 0.0, rope_acceleration_m_s2: float = 0.0
                         ) -> tuple[float, float]:
    """The first two rows of the 3-D crane's Lagrange equations: the net drive forces (Fx − frx, Fy − fry)
    that make the motion (ẍ, ÿ, θ̈x, θ̈y) at the state (θx, θ̇x, θy, θ̇y), with the rope at (l, l̇, l̈): the
    payload's share is m·d²(l·u)/dt² = m·(l̈·u + 2·l̇·u̇ + l·ü) of the rope's unit vector u."""
    th, om, ph, pr = state
    sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
    m, l, lv, la = payload_kg, rope_m, rope_rate_m_s, rope_acceleration_m_s2
    fx = ((trolley_kg + m) * acc[0] + m * l * (cx * cy * swing_acc[0] - sx * sy * swing_acc[1])
          - m * l * (sx * cy * (om * om + pr * pr) + 2.0 * cx * sy * om * pr)
          + m * (la * sx * cy + 2.0 * lv * (cx * cy * om - sx * sy * pr)))
    fy = (trolley_kg + bridge_kg + m) * acc[1] + m * l * (cy * swing_acc[1] - sy * pr * pr) \
        + m * (la * sy + 2.0 * lv * cy * pr)
    return fx, fy


class CraneModel3D:
    """The two-axis crane under two drive forces: the trolley (x) on the bridge, the bridge (y) on its rails,
    the payload on a rope of constant length. Lagrange's equations of

        T = ½·Mt·(ẋ² + ẏ²) + ½·Mb·ẏ² + ½·m·|ṗ|²,  V = −m·g·l·Cx·Cy,  p = (x + l·Sx·Cy, y + l·Sy, −l·Cx·Cy)

    with Fx − frx and Fy − fry on x and y. Eliminating θ̈x, θ̈y with Remark 3's kinematics leaves

        (Mt + m·Sx²·Cy²)·ẍ + m·Sx·Sy·Cy·ÿ = Fx − frx + m·Sx·Cy·K
        m·Sx·Sy·Cy·ẍ + (Mb + Mt + m·Sy²)·ÿ = Fy − fry + m·Sy·K,    K = l·(Cy²·θ̇x² + θ̇y²) + g·Cx·Cy

    which at θy = 0 is the 2-D crane (1)–(3). `x_friction` and `y_friction` carry each axis's friction. With a
    hoist the rope length l(t) is a state too: K becomes K − l̈ (the rope tension is T = m·(K − l̈ − a·u)), and
    the swing kinematics gain their 2·l̇ terms (`swing_accelerations_3d`). `out_of_range` as `CraneModel`'s.
    """

    def __init__(self, plant: CraneConfig, bridge_mass_kg: float, x_friction: CraneConfig, y_friction: CraneConfig,
                 step_s: float = 0.001, swing_angle_x: float = 0.0, swing_angle_y: float = 0.0,
                 hoist: HoistDrive | None = None, out_of_range: str | None = None):
        if not 0.0 < step_s <= 0.001:
            raise ValueError(f"model step must be in (0, 1 ms], got {step_s} s")
        self.plant = plant
        self.out_of_range = out_of_range
        self.bridge_mass = bridge_mass_kg
        self.friction = (x_friction, y_friction)
        self.step_s = step_s
        self.t = 0.0
        self.positions = [0.0, 0.0]
        self.velocities = [0.0, 0.0]
        self.swing_angles = [swing_angle_x, swing_angle_y]
        self.swing_rates = [0.0, 0.0]
        self.hoist = hoist
        self.rope_length = plant.rope_length_m
        self.rope_rate = 0.0
        self.rope_acceleration = 0.0
        self.trolley_accelerations = (0.0, 0.0)

    def accelerations(self, vx: float, vy: float, th: float, om: float, ph: float, pr: float, fx: float, fy: float,
                      rope: tuple[float, float, float] | None = None) -> tuple[float, float, float, float]:
        """(ẍ, ÿ, θ̈x, θ̈y) at the given velocities, swing state and drive forces (N), with the rope at
        (l, l̇, l̈) (default: at rest at the plant's length)."""
        p = self.plant
        m, g, mt = p.payload_mass_kg, p.gravity_m_s2, p.trolley_mass_kg
        l, rate, rope_acc = rope if rope is not None else (p.rope_length_m, 0.0, 0.0)
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        k = l * (cy * cy * om * om + pr * pr) + g * cx * cy - rope_acc
        b1 = fx - girder_friction(vx, self.friction[0]) + m * sx * cy * k
        b2 = fy - girder_friction(vy, self.friction[1]) + m * sy * k
        a11 = mt + m * sx * sx * cy * cy
        a12 = m * sx * sy * cy
        a22 = self.bridge_mass + mt + m * sy * sy
        det = a11 * a22 - a12 * a12
        x_acc = (a22 * b1 - a12 * b2) / det
        y_acc = (a11 * b2 - a12 * b1) / det
        return (x_acc, y_acc, *swing_accelerations_3d(th, om, ph, pr, x_acc, y_acc, l, g, rate))

    def _rope_acceleration(self, length: float, rate: float) -> float:
        return 0.0 if self.hoist is None else self.hoist.acceleration(length, rate)

    def advance(self, forces: tuple[float, float], duration: float) -> None:
        """Hold the drive forces (Fx, Fy) (N) and the hoist's command for `duration` s."""
        fx, fy = forces
        if not (math.isfinite(fx) and math.isfinite(fy)):
            raise ValueError(f"forces must be finite, got {forces!r}")
        n, h = _substeps(duration, self.step_s)
        (x, y), (vx, vy) = self.positions, self.velocities
        (th, ph), (om, pr) = self.swing_angles, self.swing_rates
        rl, rv = self.rope_length, self.rope_rate
        acc, racc = self.accelerations, self._rope_acceleration

        def derivative(s: list[float] | tuple[float, ...]) -> tuple[float, ...]:
            ra = racc(s[8], s[9])
            return (s[4], s[5], s[6], s[7], *acc(s[4], s[5], s[2], s[6], s[3], s[7], fx, fy, (s[8], s[9], ra)),
                    s[9], ra)

        state: list[float] = [x, y, th, ph, vx, vy, om, pr, rl, rv]
        try:
            state = _rk4(derivative, state, n, h)
        except (ValueError, OverflowError):      # the sine of an infinite angle: already diverged
            raise _diverged(self.t + duration, self.out_of_range) from None
        _check_finite(self.t + duration, state, self.out_of_range)
        x, y, th, ph, vx, vy, om, pr, rl, rv = state
        self.positions, self.velocities = [x, y], [vx, vy]
        self.swing_angles, self.swing_rates = [th, ph], [om, pr]
        self.rope_length, self.rope_rate = rl, rv
        self.rope_acceleration = racc(rl, rv)
        self.trolley_accelerations = acc(vx, vy, th, om, ph, pr, fx, fy, (rl, rv, self.rope_acceleration))[:2]
        self.t += duration

    def rope_tension(self) -> float:
        """The rope tension T = m·(K − l̈ − ẍ·Sx·Cy − ÿ·Sy) (N) now; below zero the rope would go slack."""
        p = self.plant
        m, g = p.payload_mass_kg, p.gravity_m_s2
        (th, ph), (om, pr) = self.swing_angles, self.swing_rates
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        k = self.rope_length * (cy * cy * om * om + pr * pr) + g * cx * cy
        ax, ay = self.trolley_accelerations
        return m * (k - self.rope_acceleration - ax * sx * cy - ay * sy)

    def axis_states(self) -> tuple[tuple[float, float, float, float], ...]:
        """(position m, velocity m/s, swing angle rad, swing rate rad/s) of each axis: x with θx, y with θy."""
        return tuple(zip(self.positions, self.velocities, self.swing_angles, self.swing_rates, strict=True))

    def apply(self, forces: tuple[float, ...], duration: float) -> None:
        self.advance((forces[0], forces[1]), duration)

    def impulse(self, impulse_x_n_s: float, impulse_y_n_s: float = 0.0) -> None:
        self.payload_impulse(impulse_x_n_s, impulse_y_n_s)

    def payload_impulse(self, impulse_x_n_s: float, impulse_y_n_s: float) -> None:
        """A horizontal impulse (Jx, Jy) on the payload: M(q)·Δq̇ = Jᵀ·(Jx, Jy, 0), J the payload's Jacobian."""
        p = self.plant
        m, l, mt = p.payload_mass_kg, self.rope_length, p.trolley_mass_kg
        (th, ph) = self.swing_angles
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        mass = [[mt + m, 0.0, m * l * cx * cy, -m * l * sx * sy],
                [0.0, self.bridge_mass + mt + m, 0.0, m * l * cy],
                [m * l * cx * cy, 0.0, m * l * l * cy * cy, 0.0],
                [-m * l * sx * sy, m * l * cy, 0.0, m * l * l]]
        impulse = [impulse_x_n_s, impulse_y_n_s, impulse_x_n_s * l * cx * cy,
                   impulse_y_n_s * l * cy - impulse_x_n_s * l * sx * sy]
        dvx, dvy, dom, dpr = _solve(mass, impulse)
        self.velocities = [self.velocities[0] + dvx, self.velocities[1] + dvy]
        self.swing_rates = [self.swing_rates[0] + dom, self.swing_rates[1] + dpr]

    def energy(self) -> float:
        """Kinetic plus potential energy (J), with the payload's radial speed l̇; conserved without forces,
        friction and hoisting, and changed by −∫T·l̇ dt when the hoist moves the rope."""
        p = self.plant
        m, l, g, mt = p.payload_mass_kg, self.rope_length, p.gravity_m_s2, p.trolley_mass_kg
        (vx, vy), (th, ph), (om, pr), lv = self.velocities, self.swing_angles, self.swing_rates, self.rope_rate
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        px = vx + l * (cx * cy * om - sx * sy * pr) + lv * sx * cy
        py = vy + l * cy * pr + lv * sy
        pz = l * (sx * cy * om + cx * sy * pr) - lv * cx * cy
        return (0.5 * mt * (vx * vx + vy * vy) + 0.5 * self.bridge_mass * vy * vy
                + 0.5 * m * (px * px + py * py + pz * pz) + m * g * (p.rope_length_m - l * cx * cy))


def _solve(matrix: list[list[float]], rhs: list[float]) -> list[float]:
    """x with matrix·x = rhs, by Gaussian elimination with partial pivoting (a small, well-conditioned system)."""
    n = len(rhs)
    a = [[*row[:], b] for row, b in zip(matrix, rhs, strict=True)]
    for col in range(n):
        pivot = max(range(col, n), key=lambda r: abs(a[r][col]))
        a[col], a[pivot] = a[pivot], a[col]
        for r in range(col + 1, n):
            factor = a[r][col] / a[col][col]
            for c in range(col, n + 1):
                a[r][c] -= factor * a[col][c]
    x = [0.0] * n
    for r in range(n - 1, -1, -1):
        x[r] = (a[r][n] - sum(a[r][c] * x[c] for c in range(r + 1, n))) / a[r][r]
    return x


def crane_model(cfg: Config) -> CraneModel | CraneModel3D | DoublePendulumCrane:
    """The simulated plant of the configured crane: the 2-D crane for one axis, the 3-D crane for two; the double
    pendulum for one axis with a rigging below the hook (`crane.rigging_length_m` > 0)."""
    plant = cfg.sim.plant(cfg.crane)
    swing_x = math.radians(cfg.sim.initial_swing_deg)
    out_of_range = "; ".join(model_range_problems(cfg)) or None
    if plant.rigging_length_m > 0.0:
        return DoublePendulumCrane(axis_crane(cfg, "trolley", plant), cfg.sim.model_step_s, swing_x,
                                   out_of_range=out_of_range)
    if len(axis_names(cfg)) == 1:
        return CraneModel(axis_crane(cfg, "trolley", plant), cfg.sim.model_step_s, swing_x, hoist=hoist_drive(cfg),
                          out_of_range=out_of_range)
    trolley = axis_crane(cfg, "trolley", plant)
    return CraneModel3D(trolley, carriage_mass_kg(cfg, "bridge"), trolley, axis_crane(cfg, "bridge", plant),
                        cfg.sim.model_step_s, swing_x, math.radians(cfg.sim.initial_swing_y_deg), hoist_drive(cfg),
                        out_of_range)
