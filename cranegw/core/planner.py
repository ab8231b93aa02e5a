"""Online trajectory planners: the positioning reference plus a swing-elimination or shaping part.

Every planner plans one axis or two (the trolley along x, the bridge along y) and has the same calls, all
with time passed in (s) and no I/O: `reset(t, positions)`, `retarget(targets)` (effective from the last
tick), `stopping_positions()` and `step(t, swing_angles, swing_rates, velocities)`, the last returning the
planned setpoint (xc, ẋc, ẍc) of (13), (16), (17) of each axis in a `Setpoint` that is updated in place (no
per-tick allocation). The measured inputs of `step` (one value per axis) are used only by planners whose
`uses_measured_swing` is true (`sun-fang-measured`); the others ignore them. `refusal(targets)` says why a
planner cannot head for some targets (`min-time` plays one fixed move). `PLANNERS` maps each `planner.kind`
to its class.

With one axis the swing-elimination part is the paper's 2-D law, ẍe = λθ̇. With two axes it is Remark 3's
3-D one: ẍe = λx·(Cx·Cy·θ̇x − Sx·Sy·θ̇y) = λx·d(Sx·Cy)/dt and ÿe = λy·θ̇y, so with σx = Sx·Cy and σy = θy
both axes read xe = λ·∫σ, ẋe = λ·σ, ẍe = λ·σ̇ (with one axis σ = θ).

A crane with a hoist gives its planner a `RopeEstimate` (`rope`): the rope length l(t) with l̇ and l̈.
The planners' pendulum then has its 2·l̇·θ̇ term, λ follows l (`swing_gain_exponent`), and the
swing-elimination part keeps positioning exact with the correction of docs/HOISTING.md: linearised,
the payload p = x + l·σ obeys p̈ = (l̈ − g)·σ, so ∫λσ dt = R(t) − [λ·ṗ/g] with Ṙ = (λ·l̈·σ + λ̇·ṗ)/g. At
rest ṗ = 0, so xe = ∫λσ − R ends at zero; R changes only while the rope does, and without a hoist R ≡ 0
and the plan is the paper's, bit for bit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import ClassVar

from cranegw.config import Config, axis_names, axis_swing_gain, rope_range, swing_gain_exponent
from cranegw.core.hoist import RopeEstimate, move_time_s
from cranegw.core.physics import swing_accelerations_3d
from cranegw.core.scurve import PositioningReference, SCurve, reference_curve


class Setpoint:
    """The planned motion of one axis and the planner's view of the swing in its direction, at one tick."""

    __slots__ = ("acceleration", "position", "reference_acceleration", "reference_position",
                 "reference_velocity", "swing_angle", "swing_rate", "velocity")

    def __init__(self) -> None:
        self.position = 0.0               # xc, m
        self.velocity = 0.0               # ẋc, m/s
        self.acceleration = 0.0           # ẍc, m/s²
        self.reference_position = 0.0     # xr, m
        self.reference_velocity = 0.0     # ẋr, m/s
        self.reference_acceleration = 0.0  # ẍr, m/s²
        self.swing_angle = 0.0            # θ in this axis's direction that the swing-elimination part uses, rad
        self.swing_rate = 0.0             # θ̇, rad/s

    def as_dict(self) -> dict[str, float]:
        return {name: getattr(self, name) for name in self.__slots__}


class Planner:
    """The `reference` planner (the paper's Fig. 2 baseline): the S-curve alone. Base of the others."""

    kind: ClassVar[str] = "reference"
    uses_measured_swing: ClassVar[bool] = False     # the swing-elimination part runs on the swing sensor
    feedforward_by_default: ClassVar[bool] = False  # what controller.acceleration_feedforward: auto means

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        return cls(curve, len(axis_names(cfg)))

    def __init__(self, curve: SCurve, axes: int = 1):
        self.axes = axes
        self.reference = PositioningReference(curve, (0.0,) * axes)
        self.setpoints = tuple(Setpoint() for _ in range(axes))
        self._t = 0.0
        self.rope: RopeEstimate | None = None    # the rope length l(t) of a crane with a hoist
        self.gain_exponents = (0.0,) * axes      # λ ∝ l^e while the rope length changes

    @property
    def targets(self) -> tuple[float, ...]:
        return self.reference.targets

    @property
    def last_time(self) -> float:
        """The time of the last tick (s): retargets take effect from it."""
        return self._t

    def travel_time_s(self) -> float:
        """How long the reference takes from the last tick to its targets, from rest (s): a combined move's
        hoist times its second rope target by it."""
        here = tuple(x for x, _, _ in self.reference.sample(self._t))
        distance = math.hypot(*(g - x for g, x in zip(self.targets, here, strict=True)))
        return move_time_s(self.reference.curve, distance)

    def reset(self, t: float, positions: Sequence[float]) -> None:
        """Start at rest at `positions` (m, one per axis), with no swing, at time t."""
        self._start(t, PositioningReference(self.reference.curve, tuple(positions), t))

    def take_over(self, t: float, reference: PositioningReference) -> None:
        """From time t on, follow `reference` (already in motion, the load maybe swinging) with the swing
        elimination's state cleared: a law taking over another's motion, bumpless in position."""
        self._start(t, reference)

    def _start(self, t: float, reference: PositioningReference) -> None:
        self.reference = reference
        self._t = t
        self._restart()
        self._fill(t)

    def retarget(self, targets: Sequence[float]) -> None:
        """Head for `targets` (m) from the last tick on: the swing-elimination state is not touched."""
        self.reference.retarget(self._t, tuple(targets))

    def limit_speed(self, curve: SCurve) -> None:
        """From the last tick on, the reference under `curve`'s bounds, to the same targets: a move faster than
        its kv decelerates at most at its ka (the swing-elimination state is not touched)."""
        self.reference.retarget(self._t, self.reference.targets, curve)

    def stopping_positions(self) -> tuple[float, ...]:
        """The targets of a controlled stop: the reference brakes from the last tick at its bound ka."""
        return self.reference.stopping_positions(self._t)

    def refusal(self, targets: Sequence[float]) -> str | None:
        """Why this planner cannot head for `targets` (m) from the last tick, or None when it can."""
        return None

    def step(self, t: float, swing_angles: Sequence[float] = (), swing_rates: Sequence[float] = (),
             velocities: Sequence[float] = ()) -> tuple[Setpoint, ...]:
        if not t >= self._t:
            raise ValueError(f"planner time must not go back: {t} after {self._t}")
        self._advance(t, swing_angles, swing_rates, velocities)
        self._t = t
        self._fill(t)
        return self.setpoints

    def _restart(self) -> None:
        """Clear the swing-elimination state (subclasses)."""

    def _advance(self, t: float, swing_angles: Sequence[float], swing_rates: Sequence[float],
                 velocities: Sequence[float]) -> None:
        """Integrate the planner's own state from self._t to t (subclasses)."""

    def _fill(self, t: float) -> None:
        for sp, (x, v, a) in zip(self.setpoints, self.reference.sample(t), strict=True):
            sp.reference_position, sp.reference_velocity, sp.reference_acceleration = x, v, a
            sp.position, sp.velocity, sp.acceleration = x, v, a


class _SwingEliminationPlanner(Planner):
    """What both Sun & Fang planners share: the gains λ, the believed pendulum, the swing state of each axis
    (θ, θ̇ in its direction, and ∫σ).

    Each axis's λ is its `swing_gain`, or 2ζ·√(g·l) for the rope length l when `planner.swing_damping` ζ is
    given (`cranegw.config.axis_swing_gain`)."""

    def __init__(self, curve: SCurve, swing_gains: Sequence[float], rope_length_m: float, gravity_m_s2: float):
        super().__init__(curve, len(swing_gains))
        self.swing_gains = tuple(swing_gains)
        self.rope_length = rope_length_m
        self.gravity = gravity_m_s2
        self.theta = [0.0] * self.axes
        self.theta_rate = [0.0] * self.axes
        self.integral = [0.0] * self.axes        # ∫σ dt per axis

    def _restart(self) -> None:
        self.theta = [0.0] * self.axes
        self.theta_rate = [0.0] * self.axes
        self.integral = [0.0] * self.axes

    def _gains(self, rope_length: float, rope_rate: float) -> tuple[list[float], list[float]]:
        """(λ, λ̇) of each axis for the rope at length l (m) and rate l̇ (m/s): λ = λ0·(l/l0)^e."""
        gains, rates = [], []
        for lam, e in zip(self.swing_gains, self.gain_exponents, strict=True):
            if e:
                lam *= (rope_length / self.rope_length) ** e
            gains.append(lam)
            rates.append(e * lam * rope_rate / rope_length)
        return gains, rates

    def _sigma_of(self, theta: Sequence[float], rate: Sequence[float]) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(σ, σ̇) of each axis for swing angles and rates: θ, θ̇ with one axis; Remark 3's with two."""
        if self.axes == 1:
            return (theta[0],), (rate[0],)
        (th, ph), (om, pr) = theta, rate
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        return (sx * cy, ph), (cx * cy * om - sx * sy * pr, pr)

    def _sigma(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(σ, σ̇) of each axis from the swing state."""
        return self._sigma_of(self.theta, self.theta_rate)

    def _fill(self, t: float) -> None:
        super()._fill(t)
        for sp, theta, rate in zip(self.setpoints, self.theta, self.theta_rate, strict=True):
            sp.swing_angle, sp.swing_rate = theta, rate


class SunFangPlanner(_SwingEliminationPlanner):
    """The paper: ẍc = ẍr + ẍe with the swing from integrating the pendulum online by RK4 (`substeps` per
    period), driven by the planned acceleration itself: (6) with one axis, Remark 3's kinematics with two.

    The swing state and ∫σ are integrated together, so xc = xr + λ∫σ (17) is as accurate as θ itself.
    """

    kind = "sun-fang"

    def __init__(self, curve: SCurve, swing_gains: Sequence[float], rope_length_m: float, gravity_m_s2: float,
                 max_step_s: float, correction_filter_s: float = 0.3):
        super().__init__(curve, swing_gains, rope_length_m, gravity_m_s2)
        self.max_step = max_step_s
        self.correction_filter = correction_filter_s     # τ of R̄, s
        self.correction = [0.0] * self.axes
        self.correction_filtered = [0.0] * self.axes

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        p, crane = cfg.planner, cfg.crane
        gains = [axis_swing_gain(cfg, name) for name in axis_names(cfg)]
        return cls(curve, gains, crane.rope_length_m, crane.gravity_m_s2, cfg.daemon.period_s / p.substeps,
                   p.hoist_correction_filter_s)

    def _rate(self, theta: float, omega: float, xr_acc: float) -> float:
        # (6): l θ̈ + λ cos θ θ̇ + g sin θ = −cos θ ẍr
        cos_t = math.cos(theta)
        return -(cos_t * (xr_acc + self.swing_gains[0] * omega) + self.gravity * math.sin(theta)) / self.rope_length

    def _restart(self) -> None:
        super()._restart()
        self.correction = [0.0] * self.axes            # R of each axis, m
        self.correction_filtered = [0.0] * self.axes   # R̄: R through a first-order low-pass, m

    def _advance(self, t: float, swing_angles: Sequence[float], swing_rates: Sequence[float],
                 velocities: Sequence[float]) -> None:
        span = t - self._t
        if span <= 0.0:
            return
        n = max(1, math.ceil(span / self.max_step - 1e-9))
        h = span / n
        if self.rope is not None:
            self._advance_hoisting(n, h)
        elif self.axes == 1:
            self._advance_2d(n, h)
        else:
            self._advance_3d(n, h)

    def _hoisting_rates(self, t: float, state: Sequence[float]) -> tuple[list[float], list[float], list[float]]:
        """For the state (θ…, θ̇…, ∫λσ…, R…, R̄…) at time t: its time derivative, and each axis's ẋe and ẍe.

        ẋe = λσ − (R − R̄)/τ and ẍe = its derivative, λσ̇ + λ̇σ − (Ṙ − (R − R̄)/τ)/τ: the low-pass R̄ takes R
        out of the plan smoothly (its own derivative is known, so no derivative of the rope's jerk is needed).
        """
        k = self.axes
        theta, rate = state[:k], state[k:2 * k]
        big_r, big_rf = state[3 * k:4 * k], state[4 * k:5 * k]
        length, rope_rate, rope_acc = self.rope.at(t)
        gains, gain_rates = self._gains(length, rope_rate)
        sigma, sigma_rate = self._sigma_of(theta, rate)
        g, tau = self.gravity, self.correction_filter
        planned = self.reference.sample(t)
        ve, ae, r_rates, rf_rates = [], [], [], []
        for i in range(k):
            lam, lam_rate = gains[i], gain_rates[i]
            rf_rate = (big_r[i] - big_rf[i]) / tau
            v = lam * sigma[i] - rf_rate
            payload_rate = planned[i][1] + v + rope_rate * sigma[i] + length * sigma_rate[i]
            r_rate = (lam * rope_acc * sigma[i] + lam_rate * payload_rate) / g
            ve.append(v)
            ae.append(lam * sigma_rate[i] + lam_rate * sigma[i] - (r_rate - rf_rate) / tau)
            r_rates.append(r_rate)
            rf_rates.append(rf_rate)
        acc = [planned[i][2] + ae[i] for i in range(k)]
        if k == 1:
            swing_acc = [-(math.cos(theta[0]) * acc[0] + g * math.sin(theta[0]) + 2.0 * rope_rate * rate[0]) / length]
        else:
            swing_acc = list(swing_accelerations_3d(theta[0], rate[0], theta[1], rate[1], acc[0], acc[1], length, g,
                                                    rope_rate))
        integral_rates = [gains[i] * sigma[i] for i in range(k)]
        return [*rate, *swing_acc, *integral_rates, *r_rates, *rf_rates], ve, ae

    def _hoisting_state(self) -> list[float]:
        return [*self.theta, *self.theta_rate, *self.integral, *self.correction, *self.correction_filtered]

    def _advance_hoisting(self, n: int, h: float) -> None:
        f = self._hoisting_rates
        s = self._hoisting_state()
        t0 = self._t
        for i in range(n):
            ta = t0 + i * h
            k1 = f(ta, s)[0]
            k2 = f(ta + 0.5 * h, [v + 0.5 * h * d for v, d in zip(s, k1, strict=True)])[0]
            k3 = f(ta + 0.5 * h, [v + 0.5 * h * d for v, d in zip(s, k2, strict=True)])[0]
            k4 = f(ta + h, [v + h * d for v, d in zip(s, k3, strict=True)])[0]
            s = [v + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for v, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)]
        k = self.axes
        self.theta, self.theta_rate, self.integral = s[:k], s[k:2 * k], s[2 * k:3 * k]
        self.correction, self.correction_filtered = s[3 * k:4 * k], s[4 * k:]

    def _advance_2d(self, n: int, h: float) -> None:
        ref = self.reference
        th, om, z = self.theta[0], self.theta_rate[0], self.integral[0]
        t0 = self._t
        a0 = ref.accelerations(t0)[0]
        for i in range(n):
            ta = t0 + i * h
            am = ref.accelerations(ta + 0.5 * h)[0]
            a1 = ref.accelerations(ta + h)[0]
            k1t, k1o = om, self._rate(th, om, a0)
            k2t, k2o = om + 0.5 * h * k1o, self._rate(th + 0.5 * h * k1t, om + 0.5 * h * k1o, am)
            k3t, k3o = om + 0.5 * h * k2o, self._rate(th + 0.5 * h * k2t, om + 0.5 * h * k2o, am)
            k4t, k4o = om + h * k3o, self._rate(th + h * k3t, om + h * k3o, a1)
            z += h / 6.0 * (th + 2.0 * (th + 0.5 * h * k1t) + 2.0 * (th + 0.5 * h * k2t) + (th + h * k3t))
            th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
            om += h / 6.0 * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
            a0 = a1
        self.theta[0], self.theta_rate[0], self.integral[0] = th, om, z

    def _derivative_3d(self, s: Sequence[float], reference: tuple[float, ...]) -> tuple[float, ...]:
        """d/dt of (θx, θ̇x, θy, θ̇y, ∫σx, ∫σy) under ẍc = ẍr + λx·σ̇x, ÿc = ÿr + λy·θ̇y."""
        th, om, ph, pr = s[0], s[1], s[2], s[3]
        sx, cx, sy, cy = math.sin(th), math.cos(th), math.sin(ph), math.cos(ph)
        lx, ly = self.swing_gains
        x_acc = reference[0] + lx * (cx * cy * om - sx * sy * pr)
        y_acc = reference[1] + ly * pr
        ax, ay = swing_accelerations_3d(th, om, ph, pr, x_acc, y_acc, self.rope_length, self.gravity)
        return om, ax, pr, ay, sx * cy, ph

    def _advance_3d(self, n: int, h: float) -> None:
        ref, f = self.reference, self._derivative_3d
        (th, ph), (om, pr), (zx, zy) = self.theta, self.theta_rate, self.integral
        s = (th, om, ph, pr, zx, zy)
        t0 = self._t
        a0 = ref.accelerations(t0)
        for i in range(n):
            ta = t0 + i * h
            am = ref.accelerations(ta + 0.5 * h)
            a1 = ref.accelerations(ta + h)
            k1 = f(s, a0)
            k2 = f([v + 0.5 * h * d for v, d in zip(s, k1, strict=True)], am)
            k3 = f([v + 0.5 * h * d for v, d in zip(s, k2, strict=True)], am)
            k4 = f([v + h * d for v, d in zip(s, k3, strict=True)], a1)
            s = [v + h / 6.0 * (a + 2.0 * b + 2.0 * c + d) for v, a, b, c, d in zip(s, k1, k2, k3, k4, strict=True)]
            a0 = a1
        self.theta, self.theta_rate, self.integral = [s[0], s[2]], [s[1], s[3]], [s[4], s[5]]

    def _fill(self, t: float) -> None:
        super()._fill(t)
        if self.rope is not None:
            _, ve, ae = self._hoisting_rates(t, self._hoisting_state())
            for i, sp in enumerate(self.setpoints):
                sp.position += self.integral[i] - self.correction_filtered[i]
                sp.velocity += ve[i]
                sp.acceleration += ae[i]
            return
        sigma, sigma_rate = self._sigma()
        for sp, lam, z, sg, sr in zip(self.setpoints, self.swing_gains, self.integral, sigma, sigma_rate, strict=True):
            sp.position += lam * z
            sp.velocity += lam * sg
            sp.acceleration += lam * sr


class MeasuredSwingPlanner(_SwingEliminationPlanner):
    """`sun-fang-measured`: the swing-elimination part driven by the measured swing (θm, θ̇m).

    It damps swing the model cannot know (an initial swing, a gust, a wrong rope length). Used naively,
    xe = λ∫σm would leave the trolley off target: the integral of the real swing over a move is set by
    physics, not by the planner (linearised (4): g·∫θ dt = −Δ(l·θ̇ + ẋ)), so an initial swing rate, a gust
    or a sensor bias leaves λ∫σm ≠ 0 for good. Positioning stays exact by subtracting, per axis, the
    filtered invariant Π = ∫σm + (l·θ̇m + ẋ)/g, whose final value equals ∫σm once swing and trolley are at
    rest:

        xe = λ·(∫σm − Π̄),   Π̄ = first-order low-pass of Π with time constant `invariant_filter_s`.

    In the undisturbed linear case Π is constant, Π̄ = Π and xe is the paper's λ∫θ exactly; after a
    disturbance Π̄ follows Π within a few time constants, so xe → 0 and xc → xr → target. Its rate
    ẋe = λσm − λ·(Π − Π̄)/τ is the paper's λθm plus the slow return term. With two axes the linearised
    kinematics of Remark 3 are one such equation per axis, with σx = Sx·Cy and σy = θy.
    """

    kind = "sun-fang-measured"
    uses_measured_swing = True
    # its swing feedback through the trolley is unstable at the paper's λ = 8 without it
    feedforward_by_default = True

    def __init__(self, curve: SCurve, swing_gains: Sequence[float], rope_length_m: float, gravity_m_s2: float,
                 invariant_filter_s: float, correction_filter_s: float = 0.3):
        super().__init__(curve, swing_gains, rope_length_m, gravity_m_s2)
        self.filter_time = invariant_filter_s
        self.correction_filter = correction_filter_s
        self._restart()

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        p, crane = cfg.planner, cfg.crane
        gains = [axis_swing_gain(cfg, name) for name in axis_names(cfg)]
        return cls(curve, gains, crane.rope_length_m, crane.gravity_m_s2, p.invariant_filter_s,
                   p.hoist_correction_filter_s)

    def take_over(self, t: float, reference: PositioningReference) -> None:
        super().take_over(t, reference)
        # under way, Π = ∫σ + (l·θ̇ + ẋ)/g is far from ∫σ: Π̄ starts at ∫σ (no position step) and follows Π from there
        self._from_motion = True

    def _restart(self) -> None:
        super()._restart()
        self._from_motion = False
        self.invariant = [0.0] * self.axes
        self.invariant_filtered = [0.0] * self.axes
        self._started = False
        # with a hoist: R (its rate too) and R̄ of each axis, and λ, λ̇, σ, σ̇ at the last tick
        self.correction = [0.0] * self.axes
        self.correction_rate = [0.0] * self.axes
        self.correction_filtered = [0.0] * self.axes
        self._last = ([0.0] * self.axes, [0.0] * self.axes, [0.0] * self.axes, [0.0] * self.axes)

    def _advance(self, t: float, swing_angles: Sequence[float], swing_rates: Sequence[float],
                 velocities: Sequence[float]) -> None:
        if self.rope is not None:
            self._advance_hoisting(t, swing_angles, swing_rates, velocities)
            return
        span = t - self._t
        before, _ = self._sigma()
        self.theta, self.theta_rate = list(swing_angles), list(swing_rates)
        now, _ = self._sigma()
        blend = 1.0 - math.exp(-span / self.filter_time) if span > 0.0 else 0.0
        for i in range(self.axes):
            if span > 0.0:
                self.integral[i] += 0.5 * (before[i] + now[i]) * span
            self.invariant[i] = self.integral[i] + (self.rope_length * swing_rates[i] + velocities[i]) / self.gravity
            if not self._started:
                self.invariant_filtered[i] = self.integral[i] if self._from_motion else self.invariant[i]
            elif span > 0.0:
                self.invariant_filtered[i] += (self.invariant[i] - self.invariant_filtered[i]) * blend
        self._started = True

    def _advance_hoisting(self, t: float, swing_angles: Sequence[float], swing_rates: Sequence[float],
                          velocities: Sequence[float]) -> None:
        """The invariant with a changing rope, split in two: the rope's part R (Ṙ = (λ·l̈·σ + λ̇·ṗ)/g, from the
        measured σ and ṗ = ẋ + l̇·σ + l·σ̇), returned through its own fast low-pass, and the rest,
        Π = ∫λσ + λ·ṗ/g − R, constant in the linear model like the fixed-rope invariant and returned as slowly."""
        span = t - self._t
        length, rope_rate, rope_acc = self.rope.at(t)
        gains, gain_rates = self._gains(length, rope_rate)
        sigma, sigma_rate = self._sigma_of(swing_angles, swing_rates)
        before_gains, _, before_sigma, _ = self._last
        self.theta, self.theta_rate = list(swing_angles), list(swing_rates)
        slow = 1.0 - math.exp(-span / self.filter_time) if span > 0.0 else 0.0
        fast = 1.0 - math.exp(-span / self.correction_filter) if span > 0.0 else 0.0
        for i in range(self.axes):
            payload_rate = velocities[i] + rope_rate * sigma[i] + length * sigma_rate[i]
            r_rate = (gains[i] * rope_acc * sigma[i] + gain_rates[i] * payload_rate) / self.gravity
            if span > 0.0 and self._started:
                self.integral[i] += 0.5 * (before_gains[i] * before_sigma[i] + gains[i] * sigma[i]) * span
                self.correction[i] += 0.5 * (self.correction_rate[i] + r_rate) * span
            self.correction_rate[i] = r_rate
            self.invariant[i] = self.integral[i] + gains[i] * payload_rate / self.gravity - self.correction[i]
            if not self._started:
                self.invariant_filtered[i] = self.integral[i] if self._from_motion else self.invariant[i]
                self.correction_filtered[i] = self.correction[i]
            else:
                self.invariant_filtered[i] += (self.invariant[i] - self.invariant_filtered[i]) * slow
                self.correction_filtered[i] += (self.correction[i] - self.correction_filtered[i]) * fast
        self._last = (gains, gain_rates, list(sigma), list(sigma_rate))
        self._started = True

    def _fill(self, t: float) -> None:
        super()._fill(t)
        if self.rope is not None:
            self._fill_hoisting()
            return
        sigma, sigma_rate = self._sigma()
        tau = self.filter_time
        for i, sp in enumerate(self.setpoints):
            lam = self.swing_gains[i]
            sp.position += lam * (self.integral[i] - self.invariant_filtered[i])
            returning = (self.invariant[i] - self.invariant_filtered[i]) / tau
            sp.velocity += lam * (sigma[i] - returning)
            # d/dt of the return term, with Π̇ = 0 (the invariant's value in the linear model)
            sp.acceleration += lam * (sigma_rate[i] + returning / tau)

    def _fill_hoisting(self) -> None:
        gains, gain_rates, sigma, sigma_rate = self._last
        tau, tau_r = self.filter_time, self.correction_filter
        for i, sp in enumerate(self.setpoints):
            returning = (self.invariant[i] - self.invariant_filtered[i]) / tau
            rope_part = (self.correction[i] - self.correction_filtered[i]) / tau_r
            sp.position += self.integral[i] - self.invariant_filtered[i] - self.correction_filtered[i]
            sp.velocity += gains[i] * sigma[i] - returning - rope_part
            sp.acceleration += (gains[i] * sigma_rate[i] + gain_rates[i] * sigma[i] + returning / tau
                                + (rope_part - self.correction_rate[i]) / tau_r)


class ShaperPlanner(Planner):
    """`zv` / `zvd`: the industry's input shaper on the same reference, for side-by-side comparison.

    The shaped setpoint is Σ Aᵢ·xr(t − tᵢ), with impulses tuned to the undamped pendulum ω = √(g/l):
    ZV: A = (½, ½), t = (0, π/ω); ZVD: A = (¼, ½, ¼), t = (0, π/ω, 2π/ω). The reference is kept in a
    preallocated delay line on the control-period grid and read with linear interpolation. Shaping is
    linear, so a planar move stays on its line.

    While a hoist changes the rope, ω(t) changes too, and the impulses sit at equal phase instead of equal
    time: xr is read at τᵢ(t) with ∫ω ds from τᵢ to t = nᵢ·π (the pendulum's own phase, kept on the same grid).
    Then dτᵢ/dt = ω(t)/ω(τᵢ), and the velocity and acceleration carry that factor and its rate.
    """

    # (amplitude, delay in half periods π/ω) of each impulse
    shape: ClassVar[tuple[tuple[float, float], ...]] = ()

    def __init__(self, curve: SCurve, rope_length_m: float, gravity_m_s2: float, period_s: float, axes: int = 1,
                 longest_rope_m: float | None = None):
        super().__init__(curve, axes)
        self.gravity = gravity_m_s2
        self.impulses = self._impulses(rope_length_m)
        self.period = period_s
        longest = self._impulses(max(rope_length_m, longest_rope_m or rope_length_m))
        self._size = math.ceil(longest[-1][1] / period_s) + 3
        self._line: list[tuple[tuple[float, float, float], ...]] = []
        self._phases: list[tuple[float, float, float]] = []   # with a rope: (∫ω dt, ω, ω̇) on the grid
        self._back = [0] * len(self.shape)                    # grid steps back to each impulse, last tick
        self._grid_t = 0.0
        self._grid_k = 0

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        return cls(curve, cfg.crane.rope_length_m, cfg.crane.gravity_m_s2, cfg.daemon.period_s, len(axis_names(cfg)),
                   rope_range(cfg)[1])

    def _impulses(self, rope_length_m: float) -> tuple[tuple[float, float], ...]:
        """(amplitude, delay s) of each impulse for the pendulum of a rope length (m)."""
        half = math.pi * math.sqrt(rope_length_m / self.gravity)
        return tuple((amplitude, halves * half) for amplitude, halves in self.shape)

    def _restart(self) -> None:
        initial = self.reference.sample(self._t)
        self._line = [initial] * self._size
        self._grid_t = self._t
        self._grid_k = 0
        if self.rope is not None:
            self._phases = [(0.0, *self._omega(self._t))] * self._size
            self._back = [0] * len(self.shape)

    def _omega(self, t: float) -> tuple[float, float]:
        """(ω, ω̇) of the pendulum on the rope at time t (rad/s, rad/s²): ω = √(g/l), ω̇ = −ω·l̇/(2l)."""
        length, rate, _ = self.rope.at(t)
        omega = math.sqrt(self.gravity / length)
        return omega, -0.5 * omega * rate / length

    def _advance(self, t: float, swing_angles: Sequence[float], swing_rates: Sequence[float],
                 velocities: Sequence[float]) -> None:
        while self._grid_t + self.period <= t + 1e-12:
            self._grid_k += 1
            self._grid_t += self.period
            self._line[self._grid_k % self._size] = self.reference.sample(self._grid_t)
            if self.rope is not None:
                phase, omega_before, _ = self._phases[(self._grid_k - 1) % self._size]
                omega, omega_rate = self._omega(self._grid_t)
                self._phases[self._grid_k % self._size] = (phase + 0.5 * (omega_before + omega) * self.period,
                                                           omega, omega_rate)

    def _delayed(self, t: float) -> tuple[tuple[float, float, float], ...]:
        back = (self._grid_t - t) / self.period
        if back <= 0.0:
            return self.reference.sample(t)
        i = min(int(back), self._size - 2)
        frac = min(1.0, back - i)
        his = self._line[(self._grid_k - i) % self._size]
        los = self._line[(self._grid_k - i - 1) % self._size]
        return tuple((hi[0] + (lo[0] - hi[0]) * frac, hi[1] + (lo[1] - hi[1]) * frac, hi[2] + (lo[2] - hi[2]) * frac)
                     for hi, lo in zip(his, los, strict=True))

    def _at_phase(self, index: int, halves: float) -> tuple[float, float, float]:
        """(τ, ω(τ), ω̇(τ)) of the grid time τ whose phase lies `halves`·π before the grid's newest, impulse
        `index` (searched from where it was at the last tick: the delay changes slowly)."""
        size, k = self._size, self._grid_k
        newest = self._phases[k % size][0]
        wanted = newest - halves * math.pi
        back = self._back[index]
        # the phase P(j) of the grid point j steps back falls with j: find P(back) ≤ wanted < P(back − 1)
        while back > 1 and self._phases[(k - back + 1) % size][0] <= wanted:
            back -= 1
        while back < size - 2 and self._phases[(k - back) % size][0] > wanted:
            back += 1
        self._back[index] = back
        hi, lo = self._phases[(k - back + 1) % size], self._phases[(k - back) % size]
        frac = 0.0 if hi[0] == lo[0] else min(1.0, max(0.0, (hi[0] - wanted) / (hi[0] - lo[0])))
        return (self._grid_t - (back - 1 + frac) * self.period, hi[1] + (lo[1] - hi[1]) * frac,
                hi[2] + (lo[2] - hi[2]) * frac)

    def _phase_delayed(self, t: float) -> list[tuple[float, tuple[tuple[float, float, float], ...]]]:
        """Each impulse's amplitude and the reference read at equal phase, with the chain rule of τ(t)."""
        omega, omega_rate = self._omega(t)
        out = []
        for index, (amplitude, halves) in enumerate(self.shape):
            if halves == 0.0:
                out.append((amplitude, self.reference.sample(t)))
                continue
            tau, omega_then, omega_rate_then = self._at_phase(index, halves)
            rate = omega / omega_then                                   # dτ/dt
            rate_change = (omega_rate - omega_rate_then * rate * rate) / omega_then
            out.append((amplitude, tuple((x, v * rate, a * rate * rate + v * rate_change)
                                         for x, v, a in self._delayed(tau))))
        return out

    def _fill(self, t: float) -> None:
        super()._fill(t)
        if self.rope is not None:
            delayed = self._phase_delayed(t)
        else:
            delayed = [(amplitude, self._delayed(t - delay)) for amplitude, delay in self.impulses]
        for k, sp in enumerate(self.setpoints):
            x = v = a = 0.0
            for amplitude, samples in delayed:
                dx, dv, da = samples[k]
                x += amplitude * dx
                v += amplitude * dv
                a += amplitude * da
            sp.position, sp.velocity, sp.acceleration = x, v, a


class ZvPlanner(ShaperPlanner):
    kind = "zv"
    shape = ((0.5, 0.0), (0.5, 1.0))


class ZvdPlanner(ShaperPlanner):
    kind = "zvd"
    shape = ((0.25, 0.0), (0.5, 1.0), (0.25, 2.0))


class MinimumTimePlanner(Planner):
    """`min-time`: a precomputed minimum-time trajectory (`planner.min_time`, written offline by
    `python -m bench.bound --write`), for moves of exactly ±`move_m` from rest only, on one axis.

    The jerk is held over each step, so position, velocity and acceleration are exact polynomials at any
    tick time; no solver runs here. It is the limit the online planners are compared with, not a
    replacement: it cannot be retargeted during a move. A controlled stop during a move hands the motion
    over to the S-curve reference, which brakes from the planned position and velocity.
    """

    kind = "min-time"
    # an open-loop trajectory whose zero residual swing needs the trolley to follow its acceleration too
    feedforward_by_default = True
    _TOLERANCE_M = 1e-6

    def __init__(self, curve: SCurve, move_m: float, step_s: float, jerk_m_s3: tuple[float, ...]):
        self.move_m, self.step_s = move_m, step_s
        self._jerk = jerk_m_s3
        # (x, ẋ, ẍ) at the start of each step of the unit-direction move
        knots = [(0.0, 0.0, 0.0)]
        for j in jerk_m_s3:
            knots.append(self._advance_knot(*knots[-1], j, step_s))
        end = knots[-1]
        if abs(end[0] - move_m) > self._TOLERANCE_M or abs(end[1]) > 1e-6 or abs(end[2]) > 1e-6:
            raise ValueError(f"planner.min_time: the jerk profile ends at x = {end[0]:.6f} m, ẋ = {end[1]:.2e} m/s, "
                             f"ẍ = {end[2]:.2e} m/s², not at rest at move_m = {move_m:g} m")
        self._knots = knots
        self._start_t: float | None = None
        self._origin = 0.0
        self._direction = 0.0
        super().__init__(curve)

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        mt = cfg.planner.min_time
        return cls(curve, mt.move_m, mt.step_s, mt.jerk_m_s3)

    @staticmethod
    def _advance_knot(x: float, v: float, a: float, j: float, h: float) -> tuple[float, float, float]:
        return x + h * (v + h * (a / 2.0 + h * j / 6.0)), v + h * (a + h * j / 2.0), a + h * j

    @property
    def duration_s(self) -> float:
        return len(self._jerk) * self.step_s

    @property
    def moving(self) -> bool:
        return self._start_t is not None and self._t < self._start_t + self.duration_s

    def refusal(self, targets: Sequence[float]) -> str | None:
        (target,) = targets
        if self.moving:
            return "min-time: a fixed-target trajectory cannot be retargeted during a move (stop it, or let it end)"
        here = self.setpoints[0].position
        if abs(target - here) > self._TOLERANCE_M and abs(abs(target - here) - self.move_m) > self._TOLERANCE_M:
            return (f"min-time: its trajectory moves exactly {self.move_m:g} m from rest; {target:g} m is "
                    f"{target - here:+.6f} m from {here:.6f} m")
        return None

    def retarget(self, targets: Sequence[float]) -> None:
        (target,) = targets
        if not math.isfinite(target):
            raise ValueError(f"target must be finite, got {target!r}")
        sp = self.setpoints[0]
        if self.moving:
            # a controlled stop: the S-curve takes over from the planned motion
            self.reference = PositioningReference.moving(self.reference.curve, self._t, (sp.position,),
                                                         (sp.velocity,))
            self._start_t = None
            self.reference.retarget(self._t, (target,))
            return
        problem = self.refusal(targets)
        if problem is not None:
            raise ValueError(problem)
        here = sp.position
        self.reference = PositioningReference(self.reference.curve, (target,), self._t)
        if abs(target - here) > self._TOLERANCE_M:
            self._start_t, self._origin = self._t, here
            self._direction = (target - here) / self.move_m

    def stopping_positions(self) -> tuple[float, ...]:
        if not self.moving:
            return super().stopping_positions()
        sp, c = self.setpoints[0], self.reference.curve
        return (sp.position + sp.velocity * max(0.25 / c.k1, abs(sp.velocity) / c.acceleration_bound_m_s2),)

    def _restart(self) -> None:
        self._start_t = None

    def _fill(self, t: float) -> None:
        super()._fill(t)
        if self._start_t is None:
            return
        s = t - self._start_t
        if s >= self.duration_s:
            self._start_t = None
            return
        k = min(int(s / self.step_s), len(self._jerk) - 1)
        x, v, a = self._advance_knot(*self._knots[k], self._jerk[k], s - k * self.step_s)
        sp, d = self.setpoints[0], self._direction
        sp.position, sp.velocity, sp.acceleration = self._origin + d * x, d * v, d * a


PLANNERS: dict[str, type[Planner]] = {cls.kind: cls for cls in (
    Planner, SunFangPlanner, MeasuredSwingPlanner, ZvPlanner, ZvdPlanner, MinimumTimePlanner)}


def make_planner(cfg: Config, curve: SCurve | None = None, rope: RopeEstimate | None = None) -> Planner:
    """The configured planner for the configured axes, with the crane as the planner believes it, at rest at
    0 m; `curve` replaces the configured S-curve (a speed-limited re-plan); `rope`: the rope length of a
    crane with a hoist (None: the rope stays crane.rope_length_m)."""
    planner = PLANNERS[cfg.planner.kind].from_config(cfg, curve or reference_curve(cfg.planner.reference))
    if rope is not None:
        planner.rope = rope
        planner.gain_exponents = tuple(swing_gain_exponent(cfg, name) for name in axis_names(cfg))
    planner.reset(0.0, (0.0,) * planner.axes)
    return planner
