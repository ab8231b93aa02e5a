"""The positioning reference: the S-shaped trajectory (47) with exact end points and online retarget.

(47) is xr(t) = D/2 + 1/(2 k2) · ln[cosh(k1 t − ε) / cosh(k1 t − ε − k2 D)] for a move of length D.
Its velocity is a pair of logistic steps, kv/2 · [tanh(u) − tanh(u − k2 D)] with u = k1 t − ε, so the
closed form never starts exactly at rest: at t = 0 it is already xr(0) > 0 and ẋr(0) > 0 (for the paper's
numbers 0.42 mm and 0.99 mm/s). It does end exactly at D. Used as is, the start offset is a step of the
setpoint, and the velocity offset is worse: the swing-elimination part λ∫θ integrates the pendulum's
response to Δẋ = −ẋr(0), which leaves xc(∞) = pr + λ·ẋr(0)/g (0.81 mm for the paper's numbers).

The fix here keeps (47) as the shape and adds a carry term C(t) = c0 + Δv·T·(1 − e^(−(t−t1)/T)) that
cancels the closed form's start position and velocity, with the length D solved so that the sum still
ends exactly at the target. T = 1/(4 k1) decays faster than (47)'s own tail (∝ e^(−2 k1 t)), so the sum
stays monotone without overshoot, and the carry adds less than 0.5 % of ka to the acceleration.

The same mechanism gives the online retarget of Remark 2 in O(1): at a new target the current reference
position and velocity (x1, v1) are kept; a new (47) segment is started at the phase whose velocity
matches v1 (when moving towards the new target), and the carry absorbs whatever velocity mismatch is
left (reversal, or more speed than the new segment reaches), with T long enough that the carry never
needs more than ka. Position and velocity stay continuous, the acceleration stays within about 2·ka.
"""

from __future__ import annotations

import math

from cranegw.config import ReferenceConfig

_LN2 = math.log(2.0)
_SETTLED_U = 40.0  # tanh(40) == 1.0 and sech²(40) < 1e-34 in double precision


def gains_from_bounds(kv_m_s: float, ka_m_s2: float) -> tuple[float, float]:
    """(k1, k2) of (47) from the velocity bound kv and the acceleration bound ka: k1 = 2·ka/kv, k2 = 2·ka/kv²."""
    return 2.0 * ka_m_s2 / kv_m_s, 2.0 * ka_m_s2 / kv_m_s**2


def _sign(length: float) -> float:
    return -1.0 if length < 0.0 else 1.0


def _logcosh(z: float) -> float:
    a = abs(z)
    return a + math.log1p(math.exp(-2.0 * a)) - _LN2


class SCurve:
    """The closed form (47) and its derivatives for a move of signed length D starting at τ = 0.

    k1 = 2·ka/kv (1/s), k2 = 2·ka/kv² (1/m), ε the dimensionless time shift; kv = k1/k2, ka = k1²/(2·k2).
    """

    __slots__ = ("epsilon", "k1", "k2")

    def __init__(self, k1: float, k2: float, epsilon: float):
        if not (k1 > 0 and k2 > 0 and epsilon > 0) or not all(map(math.isfinite, (k1, k2, epsilon))):
            raise ValueError(f"S-curve parameters must be positive and finite: k1={k1}, k2={k2}, ε={epsilon}")
        self.k1, self.k2, self.epsilon = k1, k2, epsilon

    @classmethod
    def from_bounds(cls, kv_m_s: float, ka_m_s2: float, epsilon: float) -> SCurve:
        return cls(*gains_from_bounds(kv_m_s, ka_m_s2), epsilon)

    @property
    def velocity_bound_m_s(self) -> float:
        return self.k1 / self.k2

    @property
    def acceleration_bound_m_s2(self) -> float:
        return self.k1 * self.k1 / (2.0 * self.k2)

    def position(self, tau: float, length: float) -> float:
        a = self.k2 * abs(length)
        u = self.k1 * tau - self.epsilon
        return _sign(length) * (0.5 * abs(length) + (_logcosh(u) - _logcosh(u - a)) / (2.0 * self.k2))

    def velocity(self, tau: float, length: float) -> float:
        a = self.k2 * abs(length)
        u = self.k1 * tau - self.epsilon
        return _sign(length) * self.k1 / (2.0 * self.k2) * (math.tanh(u) - math.tanh(u - a))

    def acceleration(self, tau: float, length: float) -> float:
        a = self.k2 * abs(length)
        u = self.k1 * tau - self.epsilon
        t0, t1 = math.tanh(u), math.tanh(u - a)
        return _sign(length) * self.k1 * self.k1 / (2.0 * self.k2) * (t1 * t1 - t0 * t0)

    def jerk(self, tau: float, length: float) -> float:
        a = self.k2 * abs(length)
        u = self.k1 * tau - self.epsilon
        t0, t1 = math.tanh(u), math.tanh(u - a)
        return _sign(length) * self.k1**3 / self.k2 * ((1 - t1 * t1) * t1 - (1 - t0 * t0) * t0)

    def phase_for_speed(self, speed: float, length: float) -> float | None:
        """The τ ≥ 0 in the acceleration half where |ẋ| equals `speed`, or None if the move never gets there."""
        a = self.k2 * abs(length)
        q = 2.0 * speed * self.k2 / self.k1
        if a == 0.0 or q >= 2.0 * math.tanh(0.5 * a):
            return None
        if a > 2.0 * _SETTLED_U:
            # a long move of a steep curve (a slow kv): tanh(u − a) is −1 on the rising side, and sinh(a)
            # would overflow
            u = math.atanh(q - 1.0)
        else:
            # tanh(u) − tanh(u − a) = sinh(a) / (cosh(u)·cosh(u − a)) = q, solved on the rising side u < a/2.
            u = 0.5 * (a - math.acosh(2.0 * math.sinh(a) / q - math.cosh(a)))
        return max(0.0, (u + self.epsilon) / self.k1)

    def duration_s(self, length: float) -> float:
        """Time after which (47) equals its end value to double precision."""
        return (self.epsilon + self.k2 * abs(length) + _SETTLED_U) / self.k1


def reference_curve(ref: ReferenceConfig) -> SCurve:
    """The configured S-curve: from the bounds (kv, ka) when both are given, else from (k1, k2)."""
    if ref.kv_m_s is not None and ref.ka_m_s2 is not None:
        return SCurve.from_bounds(ref.kv_m_s, ref.ka_m_s2, ref.epsilon)
    return SCurve(ref.k1_per_s, ref.k2_per_m, ref.epsilon)


class PositioningReference:
    """The online, retargetable positioning reference of one axis or more: (47) segments along the straight
    line to the target, joined by a decaying carry.

    A move of several axes is one S-curve s(τ) along the path, of length D = |target − start|, projected on
    the axes by the unit vector u: every axis starts and arrives together, on the line, and the vector speed
    and acceleration keep the bounds kv and ka. The carry (a vector: each axis's velocity mismatch at a
    retarget) decays with one time constant for all axes. With one axis u = ±1 and this is the 1-D
    reference exactly.

    `retarget(t, targets)` costs O(1) and may be called at any time; `sample(t)` then gives (xr, ẋr, ẍr) of
    every axis for any t after the last retarget. Times in s, positions in m.
    """

    __slots__ = (
        "_carry_offset",
        "_carry_tau",
        "_carry_velocity",
        "_curve",
        "_direction",
        "_end_time",
        "_length",
        "_phase0",
        "_start",
        "_t1",
        "targets",
    )

    def __init__(self, curve: SCurve, positions: tuple[float, ...] = (0.0,), t: float = 0.0):
        self._curve = curve
        self.targets = tuple(positions)
        self._t1 = t
        self._phase0 = 0.0
        self._length = 0.0
        self._direction = (1.0,) + (0.0,) * (len(positions) - 1)
        self._start = self.targets
        self._carry_offset = (0.0,) * len(positions)
        self._carry_velocity = (0.0,) * len(positions)
        self._carry_tau = 1.0
        self._end_time = t

    @classmethod
    def moving(cls, curve: SCurve, t: float, positions: tuple[float, ...], velocities: tuple[float, ...]
               ) -> PositioningReference:
        """A reference at `positions` (m) with `velocities` (m/s) at time t, braking on its carry term alone: it
        takes over a motion planned by something else, and `retarget` then continues from it."""
        ref = cls(curve, positions, t)
        speed = math.hypot(*velocities)
        ref._carry_velocity = tuple(velocities)
        ref._carry_tau = max(0.25 / curve.k1, speed / curve.acceleration_bound_m_s2)
        ref.targets = tuple(x + v * ref._carry_tau for x, v in zip(positions, velocities, strict=True))
        ref._end_time = t + 80.0 * ref._carry_tau if speed else t
        return ref

    @property
    def curve(self) -> SCurve:
        return self._curve

    def sample(self, t: float) -> tuple[tuple[float, float, float], ...]:
        """(xr, ẋr, ẍr) of each axis at time t (m, m/s, m/s²)."""
        if t >= self._end_time:
            return tuple([(x, 0.0, 0.0) for x in self.targets])
        c, d = self._curve, self._length
        s = t - self._t1
        tau = self._phase0 + s
        decay = math.exp(-s / self._carry_tau)
        T = self._carry_tau
        x, v, a = c.position(tau, d), c.velocity(tau, d), c.acceleration(tau, d)
        if len(self.targets) == 1:
            # one axis, the same arithmetic without a generator's cost (sampled several times every tick)
            (x0,), (c0,), (u,), (dv,) = self._start, self._carry_offset, self._direction, self._carry_velocity
            return ((x0 + c0 + u * x + dv * T * (1.0 - decay), u * v + dv * decay, u * a - dv / T * decay),)
        return tuple((x0 + c0 + u * x + dv * T * (1.0 - decay), u * v + dv * decay, u * a - dv / T * decay)
                     for x0, c0, u, dv in zip(self._start, self._carry_offset, self._direction,
                                              self._carry_velocity, strict=True))

    def accelerations(self, t: float) -> tuple[float, ...]:
        """ẍr of each axis at time t (m/s²)."""
        if t >= self._end_time:
            return (0.0,) * len(self.targets)
        c = self._curve
        s = t - self._t1
        decay = math.exp(-s / self._carry_tau)
        a = c.acceleration(self._phase0 + s, self._length)
        T = self._carry_tau
        if len(self.targets) == 1:
            return (self._direction[0] * a - self._carry_velocity[0] / T * decay,)
        return tuple(u * a - dv / T * decay for u, dv in zip(self._direction, self._carry_velocity, strict=True))

    def stopping_positions(self, t: float) -> tuple[float, ...]:
        """Where the reference comes to rest if it brakes from time t as hard as the bound ka allows."""
        sample = self.sample(t)
        c = self._curve
        speed = math.hypot(*(v for _, v, _ in sample))
        brake = max(0.25 / c.k1, speed / c.acceleration_bound_m_s2)
        return tuple(x + v * brake for x, v, _ in sample)

    def retarget(self, t: float, targets: tuple[float, ...], curve: SCurve | None = None) -> None:
        """Head for `targets` (one per axis) from time t on, keeping position and velocity continuous; with
        `curve`, under its bounds from t on (a speed limit: more speed than its kv is shed on the carry, at the
        pace of the curve the motion was planned on, and at most at ka)."""
        if len(targets) != len(self.targets):
            raise ValueError(f"{len(targets)} targets for {len(self.targets)} axes")
        if not all(math.isfinite(x) for x in targets):
            raise ValueError(f"targets must be finite, got {targets!r}")
        sample = self.sample(t)
        x1 = tuple(x for x, _, _ in sample)
        v1 = tuple(v for _, v, _ in sample)
        carry_floor = 0.0
        if curve is not None:
            carry_floor, self._curve = 0.25 / self._curve.k1, curve
        c = self._curve
        plan = None
        if any(v1) and sum((g - x) * v for g, x, v in zip(targets, x1, v1, strict=True)) > 0.0:
            # under a new curve a speed beyond its reach joins it at its top speed, the rest shed on the carry
            plan = self._solve(x1, v1, targets, match_speed=True, carry_floor=carry_floor, cap=curve is not None)
        if plan is None:
            plan = self._solve(x1, v1, targets, match_speed=False, carry_floor=carry_floor)
        length, direction, phase0, dv, tau_c = plan
        self.targets = tuple(targets)
        self._t1 = t
        self._start = x1
        self._length = length
        self._direction = direction
        self._phase0 = phase0
        start = c.position(phase0, length)
        self._carry_offset = tuple(-u * start for u in direction)
        self._carry_velocity = dv
        self._carry_tau = tau_c
        settle_carry = tau_c * 80.0  # e^-80 · |Δv|·T is far below a nanometre
        self._end_time = t + max(c.duration_s(length) - phase0, settle_carry if any(dv) else 0.0)

    def _solve(self, x1: tuple[float, ...], v1: tuple[float, ...], targets: tuple[float, ...], match_speed: bool,
               carry_floor: float = 0.0, cap: bool = False
               ) -> tuple[float, tuple[float, ...], float, tuple[float, ...], float] | None:
        """Path length D, direction u, start phase τ0, carry Δv and its time constant T (at least `carry_floor`)
        that end exactly at the targets: x1 − u·s(τ0) + u·D + Δv·T = targets, with Δv = v1 − u·ṡ(τ0). `cap`:
        a speed the segment never reaches is matched at its top speed instead."""
        c = self._curve
        tau_min = max(0.25 / c.k1, carry_floor)
        ka = c.acceleration_bound_m_s2
        length, direction = _polar(tuple(g - x for g, x in zip(targets, x1, strict=True)))
        phase0, dv, tau_c = 0.0, (0.0,) * len(x1), tau_min
        for _ in range(60):
            phase0 = 0.0
            if match_speed:
                along = sum(u * v for u, v in zip(direction, v1, strict=True))
                if cap:
                    along = min(along, (1.0 - 1e-9) * c.velocity_bound_m_s * math.tanh(0.5 * c.k2 * length))
                found = c.phase_for_speed(along, length)
                if found is None:
                    return None
                phase0 = found
            speed = c.velocity(phase0, length)
            dv = tuple(v - u * speed for u, v in zip(direction, v1, strict=True))
            tau_c = max(tau_min, math.hypot(*dv) / ka)
            start = c.position(phase0, length)
            rest = tuple(g - x - d * tau_c + u * start
                         for g, x, d, u in zip(targets, x1, dv, direction, strict=True))
            if match_speed and sum(r * v for r, v in zip(rest, v1, strict=True)) <= 0.0:
                return None
            change = math.hypot(*(r - u * length for r, u in zip(rest, direction, strict=True)))
            converged = change <= 1e-13 * max(1.0, length)
            length, direction = _polar(rest)
            if converged:
                break
        return length, direction, phase0, dv, tau_c


def _polar(vector: tuple[float, ...]) -> tuple[float, tuple[float, ...]]:
    """(length, unit vector) of `vector`; a zero vector points along the first axis."""
    length = math.hypot(*vector)
    if length == 0.0:
        return 0.0, (1.0,) + (0.0,) * (len(vector) - 1)
    return length, tuple(x / length for x in vector)
