"""Crane physics: girder friction, the payload pendulum, and the nonlinear 2-D overhead crane (1)–(3).

    (M + m)·ẍ + m·l·θ̈·cos θ − m·l·θ̇²·sin θ = Fa − fr
    m·l²·θ̈ + m·l·cos θ·ẍ + m·g·l·sin θ = 0
    fr = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ

The gateway uses the pendulum (a stand-in for a lost swing sensor) and the friction model (the
controller's feed-forward); the simulated drive and `cranegw simulate` use the whole crane. All of it is
integrated by RK4 at a fixed step (1 ms or finer), with the input held between control periods.
"""

from __future__ import annotations

import math

from cranegw.config import CraneConfig


def girder_friction(trolley_velocity: float, crane: CraneConfig) -> float:
    """fr = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ (N): the friction model of the paper's testbed."""
    v = trolley_velocity
    return crane.friction_coulomb_n * math.tanh(v / crane.friction_xi_m_s) - crane.friction_kr_n_s2_m2 * abs(v) * v


def _substeps(duration: float, max_step: float) -> tuple[int, float]:
    n = max(1, math.ceil(duration / max_step - 1e-9))
    return n, duration / n


class Pendulum:
    """The payload on its rope driven by a prescribed trolley acceleration, (4): l·θ̈ + cos θ·ẍ + g·sin θ = 0.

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

    def advance(self, trolley_acceleration: float, duration: float) -> None:
        """Hold the trolley acceleration (m/s²) for `duration` s."""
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


class KinematicPendulum(Pendulum):
    """The paper's kinematic simulation: the payload of the physical crane driven by the planned acceleration.

    `implied_force` is the Fa that (1) and (3) would need for that motion, for the Table-I force indices.
    """

    def __init__(self, plant: CraneConfig, step_s: float = 0.001, swing_angle: float = 0.0):
        super().__init__(plant.rope_length_m, plant.gravity_m_s2, step_s, swing_angle)
        self.plant = plant

    def implied_force(self, trolley_velocity: float, trolley_acceleration: float) -> float:
        p = self.plant
        m, l = p.payload_mass_kg, p.rope_length_m
        th, om = self.swing_angle, self.swing_rate
        th_acc = self.angular_acceleration(th, trolley_acceleration)
        swing_term = m * l * (th_acc * math.cos(th) - om * om * math.sin(th))
        return (p.trolley_mass_kg + m) * trolley_acceleration + swing_term + girder_friction(trolley_velocity, p)


class CraneModel:
    """The crane (1)–(3) under a drive force. State: trolley_position (m), trolley_velocity (m/s),
    swing_angle (rad), swing_rate (rad/s); time t (s)."""

    def __init__(self, plant: CraneConfig, step_s: float = 0.001, swing_angle: float = 0.0,
                 friction: bool = True):
        if not 0.0 < step_s <= 0.001:
            raise ValueError(f"model step must be in (0, 1 ms], got {step_s} s")
        self.plant = plant
        self.step_s = step_s
        self.friction = friction
        self.t = 0.0
        self.trolley_position = 0.0
        self.trolley_velocity = 0.0
        self.swing_angle = swing_angle
        self.swing_rate = 0.0
        self.trolley_acceleration = 0.0

    def accelerations(self, v: float, theta: float, omega: float, force: float) -> tuple[float, float]:
        """(ẍ, θ̈) from (1)–(3) at the given state and drive force Fa (N)."""
        p = self.plant
        m, l, g = p.payload_mass_kg, p.rope_length_m, p.gravity_m_s2
        s, c = math.sin(theta), math.cos(theta)
        fx = force - (girder_friction(v, p) if self.friction else 0.0)
        x_acc = (fx + m * l * omega * omega * s + m * g * s * c) / (p.trolley_mass_kg + m * s * s)
        return x_acc, -(c * x_acc + g * s) / l

    def advance(self, force: float, duration: float) -> None:
        """Hold the drive force Fa (N) for `duration` s."""
        if not math.isfinite(force):
            raise ValueError(f"force must be finite, got {force!r}")
        n, h = _substeps(duration, self.step_s)
        x, v, th, om = self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate
        acc = self.accelerations
        for _ in range(n):
            a1, b1 = acc(v, th, om, force)
            a2, b2 = acc(v + 0.5 * h * a1, th + 0.5 * h * om, om + 0.5 * h * b1, force)
            a3, b3 = acc(v + 0.5 * h * a2, th + 0.5 * h * (om + 0.5 * h * b1), om + 0.5 * h * b2, force)
            a4, b4 = acc(v + h * a3, th + h * (om + 0.5 * h * b2), om + h * b3, force)
            x += h / 6.0 * (v + 2.0 * (v + 0.5 * h * a1) + 2.0 * (v + 0.5 * h * a2) + (v + h * a3))
            th += h / 6.0 * (om + 2.0 * (om + 0.5 * h * b1) + 2.0 * (om + 0.5 * h * b2) + (om + h * b3))
            v += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            om += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate = x, v, th, om
        self.trolley_acceleration = acc(v, th, om, force)[0]
        self.t += duration

    def payload_impulse(self, impulse_n_s: float) -> None:
        """A horizontal impulse J on the payload (a gust or a knock): Δq̇ = M(q)⁻¹·(J, J·l·cos θ)."""
        p = self.plant
        m, M, l = p.payload_mass_kg, p.trolley_mass_kg, p.rope_length_m
        s, c = math.sin(self.swing_angle), math.cos(self.swing_angle)
        d = M + m * s * s
        self.trolley_velocity += impulse_n_s * s * s / d
        self.swing_rate += impulse_n_s * M * c / (m * l * d)

    def energy(self) -> float:
        """Kinetic plus potential energy (J), conserved without force and friction."""
        p = self.plant
        m, M, l, g = p.payload_mass_kg, p.trolley_mass_kg, p.rope_length_m, p.gravity_m_s2
        v, th, om = self.trolley_velocity, self.swing_angle, self.swing_rate
        return (0.5 * (M + m) * v * v + m * l * v * om * math.cos(th) + 0.5 * m * l * l * om * om
                + m * g * l * (1.0 - math.cos(th)))
