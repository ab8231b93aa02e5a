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

from cranegw.config import Config, CraneConfig, axis_crane, axis_names, carriage_mass_kg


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

    def axis_states(self) -> tuple[tuple[float, float, float, float], ...]:
        """(position m, velocity m/s, swing angle rad, swing rate rad/s) of each axis: the one."""
        return ((self.trolley_position, self.trolley_velocity, self.swing_angle, self.swing_rate),)

    def apply(self, forces: tuple[float, ...], duration: float) -> None:
        """Hold one drive force per axis (N) for `duration` s."""
        self.advance(forces[0], duration)

    def impulse(self, impulse_x_n_s: float, impulse_y_n_s: float = 0.0) -> None:
        """A horizontal impulse on the payload; a 2-D crane has no y."""
        self.payload_impulse(impulse_x_n_s)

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


def swing_accelerations_3d(theta_x: float, rate_x: float, theta_y: float, rate_y: float, x_acc: float,
                           y_acc: float, rope_length_m: float, gravity_m_s2: float) -> tuple[float, float]:
    """(θ̈x, θ̈y) of Remark 3's kinematics for trolley accelerations (ẍ, ÿ) (m/s²):

        Cx·Cy·ẍ + l·Cy²·θ̈x − 2·l·Sy·Cy·θ̇x·θ̇y + g·Sx·Cy = 0
        Sx·Sy·ẍ − Cy·ÿ − l·θ̈y − l·Sy·Cy·θ̇x² − g·Cx·Sy = 0

    the payload hanging at (x + l·Sx·Cy, y + l·Sy, −l·Cx·Cy) below the trolley at (x, y).
    """
    sx, cx, sy, cy = math.sin(theta_x), math.cos(theta_x), math.sin(theta_y), math.cos(theta_y)
    l, g = rope_length_m, gravity_m_s2
    ax = -(cx * x_acc + g * sx - 2.0 * l * sy * rate_x * rate_y) / (l * cy)
    ay = (sx * sy * x_acc - cy * y_acc - sy * (l * cy * rate_x * rate_x + g * cx)) / l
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

    def advance(self, x_acc: float, y_acc: float, duration: float) -> None:
        """Hold the trolley accelerations (m/s²) for `duration` s."""
        n, h = _substeps(duration, self.step_s)
        l, g = self.rope_length, self.gravity
        th, om, ph, pr = self.swing_angle_x, self.swing_rate_x, self.swing_angle_y, self.swing_rate_y

        def f(th: float, om: float, ph: float, pr: float) -> tuple[float, float]:
            return swing_accelerations_3d(th, om, ph, pr, x_acc, y_acc, l, g)

        for _ in range(n):
            a1, b1 = f(th, om, ph, pr)
            a2, b2 = f(th + 0.5 * h * om, om + 0.5 * h * a1, ph + 0.5 * h * pr, pr + 0.5 * h * b1)
            a3, b3 = f(th + 0.5 * h * (om + 0.5 * h * a1), om + 0.5 * h * a2,
                       ph + 0.5 * h * (pr + 0.5 * h * b1), pr + 0.5 * h * b2)
            a4, b4 = f(th + h * (om + 0.5 * h * a2), om + h * a3, ph + h * (pr + 0.5 * h * b2), pr + h * b3)
            th += h / 6.0 * (om + 2.0 * (om + 0.5 * h * a1) + 2.0 * (om + 0.5 * h * a2) + (om + h * a3))
            ph += h / 6.0 * (pr + 2.0 * (pr + 0.5 * h * b1) + 2.0 * (pr + 0.5 * h * b2) + (pr + h * b3))
            om += h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
            pr += h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        self.swing_angle_x, self.swing_rate_x, self.swing_angle_y, self.swing_rate_y = th, om, ph, pr


class KinematicPendulum3D(Pendulum3D):
    """The paper's kinematic simulation in two axes; `implied_forces` are the (Fx, Fy) the 3-D crane needs."""

    def __init__(self, plant: CraneConfig, bridge_mass_kg: float, x_friction: CraneConfig, y_friction: CraneConfig,
                 step_s: float = 0.001, swing_angle_x: float = 0.0, swing_angle_y: float = 0.0):
        super().__init__(plant.rope_length_m, plant.gravity_m_s2, step_s, swing_angle_x, swing_angle_y)
        self.plant = plant
        self.bridge_mass = bridge_mass_kg
        self.friction = (x_friction, y_friction)

    def implied_forces(self, velocities: tuple[float, float], accelerations: tuple[float, float]
                       ) -> tuple[float, float]:
        p = self.plant
        m, l, mt = p.payload_mass_kg, p.rope_length_m, p.trolley_mass_kg
        state = (self.swing_angle_x, self.swing_rate_x, self.swing_angle_y, self.swing_rate_y)
        tx_acc, ty_acc = swing_accelerations_3d(*state, *accelerations, l, p.gravity_m_s2)
        fx, fy = crane_3d_drive_terms(state, (tx_acc, ty_acc), accelerations, mt, self.bridge_mass, m, l)
        return (fx + girder_friction(velocities[0], self.friction[0]),
                fy + girder_friction(velocities[1], self.friction[1]))


def crane_3d_drive_terms(state: tuple[float, float, float, float], swing_acc: tuple[float, float],
                         acc: tuple[float, float], trolley_kg: float, bridge_kg: float, payload_kg: float,
                         rope_m: float) -> tuple[float, float]:
    """The first two rows of the 3-D crane's Lagrange equations: the net drive forces (Fx − frx, Fy − fry)
    that make the motion (ẍ, ÿ, θ̈x, θ̈y) at the state (θx, θ̇x, θy, θ̇y)."""
    th, om, ph, pr = state
    sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
    m, l = payload_kg, rope_m
    fx = ((trolley_kg + m) * acc[0] + m * l * (cx * cy * swing_acc[0] - sx * sy * swing_acc[1])
          - m * l * (sx * cy * (om * om + pr * pr) + 2.0 * cx * sy * om * pr))
    fy = (trolley_kg + bridge_kg + m) * acc[1] + m * l * (cy * swing_acc[1] - sy * pr * pr)
    return fx, fy


class CraneModel3D:
    """The two-axis crane under two drive forces: the trolley (x) on the bridge, the bridge (y) on its rails,
    the payload on a rope of constant length. Lagrange's equations of

        T = ½·Mt·(ẋ² + ẏ²) + ½·Mb·ẏ² + ½·m·|ṗ|²,  V = −m·g·l·Cx·Cy,  p = (x + l·Sx·Cy, y + l·Sy, −l·Cx·Cy)

    with Fx − frx and Fy − fry on x and y. Eliminating θ̈x, θ̈y with Remark 3's kinematics leaves

        (Mt + m·Sx²·Cy²)·ẍ + m·Sx·Sy·Cy·ÿ = Fx − frx + m·Sx·Cy·K
        m·Sx·Sy·Cy·ẍ + (Mb + Mt + m·Sy²)·ÿ = Fy − fry + m·Sy·K,    K = l·(Cy²·θ̇x² + θ̇y²) + g·Cx·Cy

    which at θy = 0 is the 2-D crane (1)–(3). `x_friction` and `y_friction` carry each axis's friction.
    """

    def __init__(self, plant: CraneConfig, bridge_mass_kg: float, x_friction: CraneConfig, y_friction: CraneConfig,
                 step_s: float = 0.001, swing_angle_x: float = 0.0, swing_angle_y: float = 0.0):
        if not 0.0 < step_s <= 0.001:
            raise ValueError(f"model step must be in (0, 1 ms], got {step_s} s")
        self.plant = plant
        self.bridge_mass = bridge_mass_kg
        self.friction = (x_friction, y_friction)
        self.step_s = step_s
        self.t = 0.0
        self.positions = [0.0, 0.0]
        self.velocities = [0.0, 0.0]
        self.swing_angles = [swing_angle_x, swing_angle_y]
        self.swing_rates = [0.0, 0.0]

    def accelerations(self, vx: float, vy: float, th: float, om: float, ph: float, pr: float, fx: float, fy: float
                      ) -> tuple[float, float, float, float]:
        """(ẍ, ÿ, θ̈x, θ̈y) at the given velocities, swing state and drive forces (N)."""
        p = self.plant
        m, l, g, mt = p.payload_mass_kg, p.rope_length_m, p.gravity_m_s2, p.trolley_mass_kg
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        k = l * (cy * cy * om * om + pr * pr) + g * cx * cy
        b1 = fx - girder_friction(vx, self.friction[0]) + m * sx * cy * k
        b2 = fy - girder_friction(vy, self.friction[1]) + m * sy * k
        a11 = mt + m * sx * sx * cy * cy
        a12 = m * sx * sy * cy
        a22 = self.bridge_mass + mt + m * sy * sy
        det = a11 * a22 - a12 * a12
        x_acc = (a22 * b1 - a12 * b2) / det
        y_acc = (a11 * b2 - a12 * b1) / det
        return (x_acc, y_acc, *swing_accelerations_3d(th, om, ph, pr, x_acc, y_acc, l, g))

    def advance(self, forces: tuple[float, float], duration: float) -> None:
        """Hold the drive forces (Fx, Fy) (N) for `duration` s."""
        fx, fy = forces
        if not (math.isfinite(fx) and math.isfinite(fy)):
            raise ValueError(f"forces must be finite, got {forces!r}")
        n, h = _substeps(duration, self.step_s)
        (x, y), (vx, vy) = self.positions, self.velocities
        (th, ph), (om, pr) = self.swing_angles, self.swing_rates
        acc = self.accelerations
        for _ in range(n):
            k1 = (vx, vy, om, pr, *acc(vx, vy, th, om, ph, pr, fx, fy))
            s2 = [v + 0.5 * h * d for v, d in zip((x, y, th, ph, vx, vy, om, pr), k1, strict=True)]
            k2 = (s2[4], s2[5], s2[6], s2[7], *acc(s2[4], s2[5], s2[2], s2[6], s2[3], s2[7], fx, fy))
            s3 = [v + 0.5 * h * d for v, d in zip((x, y, th, ph, vx, vy, om, pr), k2, strict=True)]
            k3 = (s3[4], s3[5], s3[6], s3[7], *acc(s3[4], s3[5], s3[2], s3[6], s3[3], s3[7], fx, fy))
            s4 = [v + h * d for v, d in zip((x, y, th, ph, vx, vy, om, pr), k3, strict=True)]
            k4 = (s4[4], s4[5], s4[6], s4[7], *acc(s4[4], s4[5], s4[2], s4[6], s4[3], s4[7], fx, fy))
            x, y, th, ph, vx, vy, om, pr = (
                v + h / 6.0 * (a + 2.0 * b + 2.0 * c + d)
                for v, a, b, c, d in zip((x, y, th, ph, vx, vy, om, pr), k1, k2, k3, k4, strict=True))
        self.positions, self.velocities = [x, y], [vx, vy]
        self.swing_angles, self.swing_rates = [th, ph], [om, pr]
        self.t += duration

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
        m, l, mt = p.payload_mass_kg, p.rope_length_m, p.trolley_mass_kg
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
        """Kinetic plus potential energy (J), conserved without forces and friction."""
        p = self.plant
        m, l, g, mt = p.payload_mass_kg, p.rope_length_m, p.gravity_m_s2, p.trolley_mass_kg
        (vx, vy), (th, ph), (om, pr) = self.velocities, self.swing_angles, self.swing_rates
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        px = vx + l * (cx * cy * om - sx * sy * pr)
        py = vy + l * cy * pr
        pz = l * (sx * cy * om + cx * sy * pr)
        return (0.5 * mt * (vx * vx + vy * vy) + 0.5 * self.bridge_mass * vy * vy
                + 0.5 * m * (px * px + py * py + pz * pz) + m * g * l * (1.0 - cx * cy))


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


def crane_model(cfg: Config) -> CraneModel | CraneModel3D:
    """The simulated plant of the configured crane: the 2-D crane for one axis, the 3-D crane for two."""
    plant = cfg.sim.plant(cfg.crane)
    swing_x = math.radians(cfg.sim.initial_swing_deg)
    if len(axis_names(cfg)) == 1:
        return CraneModel(axis_crane(cfg, "trolley", plant), cfg.sim.model_step_s, swing_x)
    trolley = axis_crane(cfg, "trolley", plant)
    return CraneModel3D(trolley, carriage_mass_kg(cfg, "bridge"), trolley, axis_crane(cfg, "bridge", plant),
                        cfg.sim.model_step_s, swing_x, math.radians(cfg.sim.initial_swing_y_deg))
