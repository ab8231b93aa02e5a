"""Online trajectory planners: the positioning reference plus a swing-elimination or shaping part.

Every planner has the same three calls, all with time passed in (s) and no I/O:
`reset(t, position)`, `retarget(target)` (effective from the last tick) and
`step(t, swing_angle, swing_rate, trolley_velocity)`, the last returning the planned setpoint
(xc, ẋc, ẍc) of (13), (16), (17) in a `Setpoint` that is updated in place (no per-tick allocation).
The measured inputs of `step` are used only by planners whose `uses_measured_swing` is true
(`sun-fang-measured`); the others ignore them. `PLANNERS` maps each `planner.kind` to its class.
"""

from __future__ import annotations

import math
from typing import ClassVar

from cranegw.config import Config, swing_gain_for
from cranegw.core.scurve import PositioningReference, SCurve, reference_curve


class Setpoint:
    """The planned trolley motion and the planner's view of the swing, at one tick."""

    __slots__ = ("acceleration", "position", "reference_acceleration", "reference_position",
                 "reference_velocity", "swing_angle", "swing_rate", "velocity")

    def __init__(self) -> None:
        self.position = 0.0               # xc, m
        self.velocity = 0.0               # ẋc, m/s
        self.acceleration = 0.0           # ẍc, m/s²
        self.reference_position = 0.0     # xr, m
        self.reference_velocity = 0.0     # ẋr, m/s
        self.reference_acceleration = 0.0  # ẍr, m/s²
        self.swing_angle = 0.0            # θ the swing-elimination part uses, rad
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
        return cls(curve)

    def __init__(self, curve: SCurve):
        self.reference = PositioningReference(curve)
        self.setpoint = Setpoint()
        self._t = 0.0

    @property
    def target(self) -> float:
        return self.reference.target

    def reset(self, t: float, position: float) -> None:
        """Start at rest at `position` (m), with no swing, at time t."""
        self.reference = PositioningReference(self.reference.curve, position, t)
        self._t = t
        self._restart()
        self._fill(t)

    def retarget(self, target: float) -> None:
        """Head for `target` (m) from the last tick on: the swing-elimination state is not touched."""
        self.reference.retarget(self._t, target)

    def stopping_position(self) -> float:
        """The target of a controlled stop: the reference brakes from the last tick at its bound ka."""
        return self.reference.stopping_position(self._t)

    def refusal(self, target: float) -> str | None:
        """Why this planner cannot head for `target` (m) from the last tick, or None when it can."""
        return None

    def step(self, t: float, swing_angle: float = 0.0, swing_rate: float = 0.0,
             trolley_velocity: float = 0.0) -> Setpoint:
        if not t >= self._t:
            raise ValueError(f"planner time must not go back: {t} after {self._t}")
        self._advance(t, swing_angle, swing_rate, trolley_velocity)
        self._t = t
        self._fill(t)
        return self.setpoint

    def _restart(self) -> None:
        """Clear the swing-elimination state (subclasses)."""

    def _advance(self, t: float, swing_angle: float, swing_rate: float, trolley_velocity: float) -> None:
        """Integrate the planner's own state from self._t to t (subclasses)."""

    def _fill(self, t: float) -> None:
        sp = self.setpoint
        sp.reference_position, sp.reference_velocity, sp.reference_acceleration = self.reference.sample(t)
        sp.position, sp.velocity, sp.acceleration = (
            sp.reference_position, sp.reference_velocity, sp.reference_acceleration)


class _SwingEliminationPlanner(Planner):
    """What both Sun & Fang planners share: the gain λ, the believed pendulum, the swing state (θ, θ̇, ∫θ).

    λ is `planner.swing_gain`, or 2ζ·√(g·l) for the rope length l when `planner.swing_damping` ζ is given
    (`cranegw.config.swing_gain_for`)."""

    def __init__(self, curve: SCurve, swing_gain: float, rope_length_m: float, gravity_m_s2: float):
        super().__init__(curve)
        self.swing_gain = swing_gain
        self.rope_length = rope_length_m
        self.gravity = gravity_m_s2
        self.theta = 0.0
        self.theta_rate = 0.0
        self.theta_integral = 0.0

    def _restart(self) -> None:
        self.theta = self.theta_rate = self.theta_integral = 0.0

    def _fill(self, t: float) -> None:
        super()._fill(t)
        self.setpoint.swing_angle, self.setpoint.swing_rate = self.theta, self.theta_rate


class SunFangPlanner(_SwingEliminationPlanner):
    """The paper: ẍc = ẍr + λθ̇ with θ from integrating (6) online by RK4 (`substeps` per period).

    The state (θ, θ̇, ∫θ) is integrated together, so xc = xr + λ∫θ (17) is as accurate as θ itself.
    """

    kind = "sun-fang"

    def __init__(self, curve: SCurve, swing_gain: float, rope_length_m: float, gravity_m_s2: float,
                 max_step_s: float):
        super().__init__(curve, swing_gain, rope_length_m, gravity_m_s2)
        self.max_step = max_step_s

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        p, crane = cfg.planner, cfg.crane
        return cls(curve, swing_gain_for(p, crane.rope_length_m, crane.gravity_m_s2), crane.rope_length_m,
                   crane.gravity_m_s2, cfg.daemon.period_s / p.substeps)

    def _rate(self, theta: float, omega: float, xr_acc: float) -> float:
        # (6): l θ̈ + λ cos θ θ̇ + g sin θ = −cos θ ẍr
        cos_t = math.cos(theta)
        return -(cos_t * (xr_acc + self.swing_gain * omega) + self.gravity * math.sin(theta)) / self.rope_length

    def _advance(self, t: float, swing_angle: float, swing_rate: float, trolley_velocity: float) -> None:
        span = t - self._t
        if span <= 0.0:
            return
        n = max(1, math.ceil(span / self.max_step - 1e-9))
        h = span / n
        ref = self.reference
        th, om, z = self.theta, self.theta_rate, self.theta_integral
        t0 = self._t
        a0 = ref.sample(t0)[2]
        for i in range(n):
            ta = t0 + i * h
            am = ref.sample(ta + 0.5 * h)[2]
            a1 = ref.sample(ta + h)[2]
            k1t, k1o = om, self._rate(th, om, a0)
            k2t, k2o = om + 0.5 * h * k1o, self._rate(th + 0.5 * h * k1t, om + 0.5 * h * k1o, am)
            k3t, k3o = om + 0.5 * h * k2o, self._rate(th + 0.5 * h * k2t, om + 0.5 * h * k2o, am)
            k4t, k4o = om + h * k3o, self._rate(th + h * k3t, om + h * k3o, a1)
            z += h / 6.0 * (th + 2.0 * (th + 0.5 * h * k1t) + 2.0 * (th + 0.5 * h * k2t) + (th + h * k3t))
            th += h / 6.0 * (k1t + 2.0 * k2t + 2.0 * k3t + k4t)
            om += h / 6.0 * (k1o + 2.0 * k2o + 2.0 * k3o + k4o)
            a0 = a1
        self.theta, self.theta_rate, self.theta_integral = th, om, z

    def _fill(self, t: float) -> None:
        super()._fill(t)
        sp, lam = self.setpoint, self.swing_gain
        sp.position += lam * self.theta_integral
        sp.velocity += lam * self.theta
        sp.acceleration += lam * self.theta_rate


class MeasuredSwingPlanner(_SwingEliminationPlanner):
    """`sun-fang-measured`: the swing-elimination part driven by the measured swing (θm, θ̇m).

    It damps swing the model cannot know (an initial swing, a gust, a wrong rope length). Used naively,
    xe = λ∫θm would leave the trolley off target: the integral of the real swing over a move is set by
    physics, not by the planner (linearised (4): g·∫θ dt = −Δ(l·θ̇ + ẋ)), so an initial swing rate, a gust
    or a sensor bias leaves λ∫θm ≠ 0 for good. Positioning stays exact by subtracting the filtered
    invariant Π = ∫θm + (l·θ̇m + ẋ)/g, whose final value equals ∫θm once swing and trolley are at rest:

        xe = λ·(∫θm − Π̄),   Π̄ = first-order low-pass of Π with time constant `invariant_filter_s`.

    In the undisturbed linear case Π is constant, Π̄ = Π and xe is the paper's λ∫θ exactly; after a
    disturbance Π̄ follows Π within a few time constants, so xe → 0 and xc → xr → target. Its rate
    ẋe = λθm − λ·(Π − Π̄)/τ is the paper's λθm plus the slow return term.
    """

    kind = "sun-fang-measured"
    uses_measured_swing = True
    # its swing feedback through the trolley is unstable at the paper's λ = 8 without it
    feedforward_by_default = True

    def __init__(self, curve: SCurve, swing_gain: float, rope_length_m: float, gravity_m_s2: float,
                 invariant_filter_s: float):
        super().__init__(curve, swing_gain, rope_length_m, gravity_m_s2)
        self.filter_time = invariant_filter_s
        self.invariant = 0.0
        self.invariant_filtered = 0.0
        self._started = False

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        p, crane = cfg.planner, cfg.crane
        return cls(curve, swing_gain_for(p, crane.rope_length_m, crane.gravity_m_s2), crane.rope_length_m,
                   crane.gravity_m_s2, p.invariant_filter_s)

    def _restart(self) -> None:
        super()._restart()
        self.invariant = self.invariant_filtered = 0.0
        self._started = False

    def _advance(self, t: float, swing_angle: float, swing_rate: float, trolley_velocity: float) -> None:
        span = t - self._t
        if span > 0.0:
            self.theta_integral += 0.5 * (self.theta + swing_angle) * span
        self.theta, self.theta_rate = swing_angle, swing_rate
        self.invariant = self.theta_integral + (self.rope_length * swing_rate + trolley_velocity) / self.gravity
        if not self._started:
            self.invariant_filtered = self.invariant
            self._started = True
        elif span > 0.0:
            self.invariant_filtered += (self.invariant - self.invariant_filtered) * (
                1.0 - math.exp(-span / self.filter_time))

    def _fill(self, t: float) -> None:
        super()._fill(t)
        sp, lam = self.setpoint, self.swing_gain
        sp.position += lam * (self.theta_integral - self.invariant_filtered)
        returning = (self.invariant - self.invariant_filtered) / self.filter_time
        sp.velocity += lam * (self.theta - returning)
        # d/dt of the return term, with Π̇ = 0 (the invariant's value in the linear model)
        sp.acceleration += lam * (self.theta_rate + returning / self.filter_time)


class ShaperPlanner(Planner):
    """`zv` / `zvd`: the industry's input shaper on the same reference, for side-by-side comparison.

    The shaped setpoint is Σ Aᵢ·xr(t − tᵢ), with impulses tuned to the undamped pendulum ω = √(g/l):
    ZV: A = (½, ½), t = (0, π/ω); ZVD: A = (¼, ½, ¼), t = (0, π/ω, 2π/ω). The reference is kept in a
    preallocated delay line on the control-period grid and read with linear interpolation.
    """

    # (amplitude, delay in half periods π/ω) of each impulse
    shape: ClassVar[tuple[tuple[float, float], ...]] = ()

    def __init__(self, curve: SCurve, rope_length_m: float, gravity_m_s2: float, period_s: float):
        super().__init__(curve)
        half = math.pi * math.sqrt(rope_length_m / gravity_m_s2)
        self.impulses = tuple((amplitude, halves * half) for amplitude, halves in self.shape)
        self.period = period_s
        self._size = math.ceil(self.impulses[-1][1] / period_s) + 3
        self._line: list[tuple[float, float, float]] = []
        self._grid_t = 0.0
        self._grid_k = 0

    @classmethod
    def from_config(cls, cfg: Config, curve: SCurve) -> Planner:
        return cls(curve, cfg.crane.rope_length_m, cfg.crane.gravity_m_s2, cfg.daemon.period_s)

    def _restart(self) -> None:
        initial = self.reference.sample(self._t)
        self._line = [initial] * self._size
        self._grid_t = self._t
        self._grid_k = 0

    def _advance(self, t: float, swing_angle: float, swing_rate: float, trolley_velocity: float) -> None:
        while self._grid_t + self.period <= t + 1e-12:
            self._grid_k += 1
            self._grid_t += self.period
            self._line[self._grid_k % self._size] = self.reference.sample(self._grid_t)

    def _delayed(self, t: float) -> tuple[float, float, float]:
        back = (self._grid_t - t) / self.period
        if back <= 0.0:
            return self.reference.sample(t)
        i = min(int(back), self._size - 2)
        frac = min(1.0, back - i)
        hi = self._line[(self._grid_k - i) % self._size]
        lo = self._line[(self._grid_k - i - 1) % self._size]
        return (hi[0] + (lo[0] - hi[0]) * frac, hi[1] + (lo[1] - hi[1]) * frac, hi[2] + (lo[2] - hi[2]) * frac)

    def _fill(self, t: float) -> None:
        super()._fill(t)
        sp = self.setpoint
        x = v = a = 0.0
        for amplitude, delay in self.impulses:
            dx, dv, da = self._delayed(t - delay)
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
    `python -m bench.bound --write`), for moves of exactly ±`move_m` from rest only.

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

    def refusal(self, target: float) -> str | None:
        if self.moving:
            return "min-time: a fixed-target trajectory cannot be retargeted during a move (stop it, or let it end)"
        here = self.setpoint.position
        if abs(target - here) > self._TOLERANCE_M and abs(abs(target - here) - self.move_m) > self._TOLERANCE_M:
            return (f"min-time: its trajectory moves exactly {self.move_m:g} m from rest; {target:g} m is "
                    f"{target - here:+.6f} m from {here:.6f} m")
        return None

    def retarget(self, target: float) -> None:
        if not math.isfinite(target):
            raise ValueError(f"target must be finite, got {target!r}")
        if self.moving:
            # a controlled stop: the S-curve takes over from the planned motion
            sp = self.setpoint
            self.reference = PositioningReference.moving(self.reference.curve, self._t, sp.position, sp.velocity)
            self._start_t = None
            self.reference.retarget(self._t, target)
            return
        problem = self.refusal(target)
        if problem is not None:
            raise ValueError(problem)
        here = self.setpoint.position
        self.reference = PositioningReference(self.reference.curve, target, self._t)
        if abs(target - here) > self._TOLERANCE_M:
            self._start_t, self._origin = self._t, here
            self._direction = (target - here) / self.move_m

    def stopping_position(self) -> float:
        if not self.moving:
            return super().stopping_position()
        sp, c = self.setpoint, self.reference.curve
        return sp.position + sp.velocity * max(0.25 / c.k1, abs(sp.velocity) / c.acceleration_bound_m_s2)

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
        sp, d = self.setpoint, self._direction
        sp.position, sp.velocity, sp.acceleration = self._origin + d * x, d * v, d * a


PLANNERS: dict[str, type[Planner]] = {cls.kind: cls for cls in (
    Planner, SunFangPlanner, MeasuredSwingPlanner, ZvPlanner, ZvdPlanner, MinimumTimePlanner)}


def make_planner(cfg: Config, curve: SCurve | None = None) -> Planner:
    """The configured planner with the crane as the planner believes it, at rest at 0 m; `curve` replaces
    the configured S-curve (a speed-limited re-plan)."""
    planner = PLANNERS[cfg.planner.kind].from_config(cfg, curve or reference_curve(cfg.planner.reference))
    planner.reset(0.0, 0.0)
    return planner
