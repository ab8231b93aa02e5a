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
    """The online, retargetable positioning reference xr(t): (47) segments joined by a decaying carry.

    `retarget(t, target)` costs O(1) and may be called at any time; `sample(t)` then gives (xr, ẋr, ẍr) for
    any t after the last retarget. Times in s, positions in m.
    """

    __slots__ = (
        "_carry_offset",
        "_carry_tau",
        "_carry_velocity",
        "_curve",
        "_end_time",
        "_length",
        "_phase0",
        "_start",
        "_t1",
        "target",
    )

    def __init__(self, curve: SCurve, position: float = 0.0, t: float = 0.0):
        self._curve = curve
        self.target = position
        self._t1 = t
        self._phase0 = 0.0
        self._length = 0.0
        self._start = position
        self._carry_offset = 0.0
        self._carry_velocity = 0.0
        self._carry_tau = 1.0
        self._end_time = t

    @classmethod
    def moving(cls, curve: SCurve, t: float, position: float, velocity: float) -> PositioningReference:
        """A reference at `position` (m) with `velocity` (m/s) at time t, braking on its carry term alone: it
        takes over a motion planned by something else, and `retarget` then continues from it."""
        ref = cls(curve, position, t)
        ref._carry_velocity = velocity
        ref._carry_tau = max(0.25 / curve.k1, abs(velocity) / curve.acceleration_bound_m_s2)
        ref.target = position + velocity * ref._carry_tau
        ref._end_time = t + 80.0 * ref._carry_tau if velocity else t
        return ref

    @property
    def curve(self) -> SCurve:
        return self._curve

    def sample(self, t: float) -> tuple[float, float, float]:
        """(xr, ẋr, ẍr) at time t (m, m/s, m/s²)."""
        if t >= self._end_time:
            return self.target, 0.0, 0.0
        c, d = self._curve, self._length
        s = t - self._t1
        tau = self._phase0 + s
        decay = math.exp(-s / self._carry_tau)
        dv, T = self._carry_velocity, self._carry_tau
        return (self._start + self._carry_offset + c.position(tau, d) + dv * T * (1.0 - decay),
                c.velocity(tau, d) + dv * decay,
                c.acceleration(tau, d) - dv / T * decay)

    def stopping_position(self, t: float) -> float:
        """Where the reference comes to rest if it brakes from time t as hard as the bound ka allows."""
        x1, v1, _ = self.sample(t)
        c = self._curve
        return x1 + v1 * max(0.25 / c.k1, abs(v1) / c.acceleration_bound_m_s2)

    def retarget(self, t: float, target: float) -> None:
        """Head for `target` from time t on, keeping position and velocity continuous."""
        if not math.isfinite(target):
            raise ValueError(f"target must be finite, got {target!r}")
        x1, v1, _ = self.sample(t)
        c = self._curve
        gap = target - x1
        plan = None
        if v1 != 0.0 and gap * v1 > 0.0:
            plan = self._solve(x1, v1, target, match_speed=True)
        if plan is None:
            plan = self._solve(x1, v1, target, match_speed=False)
        length, phase0, dv, tau_c = plan
        self.target = target
        self._t1 = t
        self._start = x1
        self._length = length
        self._phase0 = phase0
        self._carry_offset = -c.position(phase0, length)
        self._carry_velocity = dv
        self._carry_tau = tau_c
        settle_carry = tau_c * 80.0  # e^-80 · |Δv|·T is far below a nanometre
        self._end_time = t + max(c.duration_s(length) - phase0, settle_carry if dv else 0.0)

    def _solve(self, x1: float, v1: float, target: float, match_speed: bool
               ) -> tuple[float, float, float, float] | None:
        """Segment length D, start phase τ0, carry Δv and carry time constant T that end exactly at target."""
        c = self._curve
        tau_min = 0.25 / c.k1
        ka = c.acceleration_bound_m_s2
        length = target - x1
        phase0, dv, tau_c = 0.0, 0.0, tau_min
        for _ in range(60):
            phase0 = 0.0
            if match_speed:
                found = c.phase_for_speed(abs(v1), length)
                if found is None:
                    return None
                phase0 = found
            dv = v1 - c.velocity(phase0, length)
            tau_c = max(tau_min, abs(dv) / ka)
            # end = x1 − pos(τ0) + D + Δv·T must equal the target
            new_length = target - x1 - dv * tau_c + c.position(phase0, length)
            if match_speed and new_length * v1 <= 0.0:
                return None
            converged = abs(new_length - length) <= 1e-13 * max(1.0, abs(length))
            length = new_length
            if converged:
                break
        return length, phase0, dv, tau_c
