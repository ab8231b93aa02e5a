"""The hoist's plan and the rope length the planners believe, as plain code with time passed in (s).

A combined move is one command: the trolley (and bridge) head for their targets while the rope heads for
its first rope target at once; with a second rope target, the rope is lowered (or lifted) to it late
enough to arrive when the travel does, for example lift 0.3 m, travel 0.6 m, lower 0.3 m. The rope's
own motion is the positioning reference (47) of `cranegw.core.scurve` with the hoist's bounds
(`hoist.speed_m_s`, `hoist.accel_m_s2`), so it starts and ends at rest, exactly at its target.

The planners read the rope as `RopeEstimate.at(t)`: the plan's (l, l̇, l̈) with the filtered difference
between the hoist encoder and the plan added to l, so that a hoist drive that lags its plan is seen as
it is, while l̇ and l̈ stay as smooth as the plan; and with the hook-and-rigging offset
(`crane.hook_offset_m`) added to l: the pendulum swings about the payload below the rope's end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from cranegw.config import Config, HoistConfig, rope_range
from cranegw.core.scurve import PositioningReference, SCurve

RopeState = tuple[float, float, float]     # rope length l (m), its rate l̇ (m/s), its acceleration l̈ (m/s²)


def hoist_curve(hoist: HoistConfig) -> SCurve:
    """The rope's S-curve (47) from the hoist's speed and acceleration bounds."""
    return SCurve.from_bounds(hoist.speed_m_s, hoist.accel_m_s2, hoist.epsilon)


def move_time_s(curve: SCurve, length: float) -> float:
    """How long a rest-to-rest move of (47) over `length` (m) takes in practice: from its start to as long
    after its deceleration peak as its acceleration peak lies after the start, (2ε + k2·|D|)/k1."""
    return (2.0 * curve.epsilon + curve.k2 * abs(length)) / curve.k1


def rope_target_problem(cfg: Config, lengths: Sequence[float]) -> str | None:
    """Why the rope cannot head for `lengths` (m), or None when it can."""
    if cfg.hoist.drive == "none":
        return "this crane has no hoist drive (hoist.drive: none): the rope length stays " \
               f"{cfg.crane.rope_length_m:g} m"
    if not 1 <= len(lengths) <= 2:
        return f"a hoist target is one rope length or two (lift, then lower), got {len(lengths)}"
    shortest, longest = rope_range(cfg)
    for value in lengths:
        if not (isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)):
            return f"rope length {value!r} is not a finite number"
        if not shortest <= value <= longest:
            return f"rope length {value:g} m outside the hoist limits {shortest:g} … {longest:g} m"
    return None


class HoistPlan:
    """The planned rope length: now one rope target, later possibly a second one (a pending lower)."""

    def __init__(self, curve: SCurve, rope_length_m: float, t: float = 0.0):
        self.curve = curve
        self.reference = PositioningReference(curve, (rope_length_m,), t)
        self.pending: tuple[float, float] | None = None    # (time s, rope length m) of a later second target

    def reset(self, t: float, rope_length_m: float) -> None:
        """At rest at `rope_length_m` (m) from time t."""
        self.reference = PositioningReference(self.curve, (rope_length_m,), t)
        self.pending = None

    @property
    def targets(self) -> tuple[float, ...]:
        """The rope lengths still to reach: the current one and a pending one."""
        return self.reference.targets + ((self.pending[1],) if self.pending else ())

    def retarget(self, t: float, lengths: Sequence[float], travel_time_s: float = 0.0) -> None:
        """Head for lengths[0] from time t; with a second length, start for it in time to arrive when the
        travel does (`travel_time_s` from t), and not before the first is reached."""
        self.reference.retarget(t, (float(lengths[0]),))
        self.pending = None
        if len(lengths) > 1:
            first = move_time_s(self.curve, lengths[0] - self.sample(t)[0])
            second = move_time_s(self.curve, lengths[1] - lengths[0])
            self.pending = (t + max(first, travel_time_s - second), float(lengths[1]))

    def stop(self, t: float) -> None:
        """A controlled stop: the rope brakes from time t at its bound and stays where it comes to rest."""
        self.pending = None
        self.reference.retarget(t, self.reference.stopping_positions(t))

    def update(self, t: float) -> None:
        """Start a pending second target once its time has come (call once per tick, before `sample`)."""
        if self.pending is not None and t >= self.pending[0]:
            start, length = self.pending
            self.pending = None
            self.reference.retarget(start, (length,))

    def sample(self, t: float) -> RopeState:
        """The planned (l, l̇, l̈) at time t (no earlier than the last retarget)."""
        ((length, rate, acceleration),) = self.reference.sample(t)
        return length, rate, acceleration


class RopeEstimate:
    """The rope as the planners see it: the plan, with l corrected by the filtered measured tracking error and
    lengthened by the hook-and-rigging offset `hook_offset_m` (m)."""

    def __init__(self, plan: HoistPlan, filter_s: float, hook_offset_m: float = 0.0):
        self.plan = plan
        self.filter_s = filter_s
        self.hook_offset_m = hook_offset_m
        self.offset = 0.0        # filtered (measured − planned) rope length, m
        self._t: float | None = None

    def reset(self, t: float, rope_length_m: float) -> None:
        self.plan.reset(t, rope_length_m)
        self.offset = 0.0
        self._t = t

    def measure(self, t: float, rope_length_m: float) -> None:
        """Take the hoist encoder's rope length (m) at time t."""
        error = rope_length_m - self.plan.sample(t)[0]
        if self._t is None or self.filter_s == 0.0:
            self.offset = error
        elif t > self._t:
            self.offset += (error - self.offset) * (1.0 - math.exp(-(t - self._t) / self.filter_s))
        self._t = t

    def at(self, t: float) -> RopeState:
        """(l, l̇, l̈) of the pendulum at time t (m, m/s, m/s²)."""
        length, rate, acceleration = self.plan.sample(t)
        return length + self.offset + self.hook_offset_m, rate, acceleration


def hoist_plan(cfg: Config, t: float = 0.0) -> HoistPlan:
    """The configured hoist's plan, at rest at crane.rope_length_m."""
    return HoistPlan(hoist_curve(cfg.hoist), cfg.crane.rope_length_m, t)


def rope_estimate(cfg: Config) -> RopeEstimate | None:
    """The planners' rope of a crane with a hoist drive; None for a fixed rope."""
    if cfg.hoist.drive == "none":
        return None
    return RopeEstimate(hoist_plan(cfg), cfg.hoist.rope_filter_s, cfg.crane.hook_offset_m)
