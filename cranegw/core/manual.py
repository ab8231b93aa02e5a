"""The positioning reference of manual mode: the operator's speed, through a jerk- and acceleration-limited
profile, within the soft travel limits.

`SpeedReference` stands where the automatic mode's `PositioningReference` stands (the planner's
`reference`): it gives (xr, ẋr, ẍr) of every axis at any time since its last tick, and the planner adds its
swing-elimination part to it as it does to the S-curve, ẍc = ẍr + λθ̇ (docs/CONTROL.md, "Manual mode").
Each tick `follow(t, speeds)` takes the speed demand of every axis (m/s) and fixes the jerk of the coming
period: the jerk is constant over a period, so xr is a cubic in t there and the planner's RK4 reads ẍr
exactly at any sub-step.

The jerk is chosen so that after the period the velocity reached by ramping the acceleration down to zero
at the jerk bound J (one period later) equals the demand: with a₁ the acceleration after the period,

    v + h·(a + a₁)/2 + h·a₁ + a₁·|a₁|/(2J) = v_d,

a quadratic in a₁, clamped to |a₁| ≤ A and |a₁ − a| ≤ J·h. Far from the demand this is the time-optimal
ramp (jerk J up to A, hold, jerk J down on the switching curve v_d − v = a²/(2J)); near it a₁ ≈ (v_d − v)/h
− a/2, which settles without chatter or overshoot.

Soft travel limits: before fixing the jerk, the reference looks one period ahead; if the jerk-limited stop
from there (`stopping_distance`) would end beyond a limit, it brakes now instead (the demand towards that
limit becomes zero) and keeps braking until it stands or the operator drives away from the limit. It never
plans past a limit; a demand away from it is always followed.

No-go zones (the soft approach, `approach_holds`): the same braking, as holds passed to `follow`, for the
motions that would bring the load's box over a stop (`reach`) into a zone's margin.

Times in s, positions in m; no clock, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from cranegw.config import Config, axis_limits, axis_names, axis_swing_gain
from cranegw.core.scurve import SCurve
from cranegw.core.zones import Zone

# below this speed (m/s), and an acceleration that would change it by less in a period, a stopping axis is at rest
REST_M_S = 1e-9


@dataclass(frozen=True)
class Reach:
    """Where one axis of a `SpeedReference` is (m) and where its stop would end: braking from now (`stop_now_m`),
    and braking only after one more period of following the demand (`stop_ahead_m`, the soft limits' look-ahead)."""

    position_m: float
    stop_now_m: float
    stop_ahead_m: float


@dataclass(frozen=True)
class SpeedProfile:
    """The limits of one axis's manual motion: rated speed (the demand ±1), acceleration and jerk bounds, the
    soft travel limits, and how far inside them the reference stops (room for the trolley's following error
    and the swing elimination's return to the reference)."""

    rated_speed_m_s: float
    acceleration_m_s2: float
    jerk_m_s3: float
    travel_min_m: float
    travel_max_m: float
    limit_margin_m: float = 0.0
    plan_overshoot_s: float = 0.0     # the plan's overshoot past the reference's stop per m/s of speed before it


def speed_profiles(cfg: Config) -> tuple[SpeedProfile, ...]:
    """Each axis's manual-mode limits: its rated speed and soft travel limits, the `manual` section's bounds."""
    out = []
    for name in axis_names(cfg):
        lim = axis_limits(cfg, name)
        out.append(SpeedProfile(lim.rated_speed_m_s, cfg.manual.accel_m_s2, cfg.manual.jerk_m_s3, lim.travel_min_m,
                                lim.travel_max_m, cfg.manual.limit_margin_m, plan_overshoot_s(cfg, name)))
    return tuple(out)


def plan_overshoot_s(cfg: Config, axis: str) -> float:
    """How far (m per m/s) the swing elimination's plan runs past where the reference stops.

    Linearised, z = ∫σ obeys l·z̈ + λ·ż + g·z = −ẋr (docs/CONTROL.md, "Manual mode"): at a steady speed v the plan
    lags the reference by λ·v/g, and when the reference stops that lag closes as the step response of a
    second-order loop with ζ = λ/(2·√(g·l)). Overdamped (ζ ≥ 1) it closes from behind; underdamped it overshoots
    by the fraction e^(−πζ/√(1−ζ²)) of the lag. Zero for the planners without a swing-elimination part."""
    if cfg.planner.kind not in ("sun-fang", "sun-fang-measured"):
        return 0.0
    gain, g = axis_swing_gain(cfg, axis), cfg.crane.gravity_m_s2
    zeta = gain / (2.0 * math.sqrt(g * cfg.crane.rope_length_m))
    if zeta >= 1.0:
        return 0.0
    return gain / g * math.exp(-math.pi * zeta / math.sqrt(1.0 - zeta * zeta))


def rope_speed_profile(cfg: Config) -> SpeedProfile:
    """The hoist's manual-mode limits: its rated speed and acceleration bound, the manual jerk bound, and the
    hoist limits (the shortest and longest rope) as its soft limits."""
    h = cfg.hoist
    return SpeedProfile(h.rated_speed_m_s, h.accel_m_s2, cfg.manual.jerk_m_s3, h.rope_length_min_m,
                        h.rope_length_max_m)


def speed_demands(profiles: Sequence[SpeedProfile], deflections: Sequence[float] | None) -> list[float]:
    """The speed (m/s) each axis is asked for by deflections −1…1 of its rated speed; None (no valid command):
    zero, the controlled stop."""
    if deflections is None:
        return [0.0] * len(profiles)
    return [value * p.rated_speed_m_s for value, p in zip(deflections, profiles, strict=True)]


def _advance(x: float, v: float, a: float, j: float, s: float) -> tuple[float, float, float]:
    """(x, ẋ, ẍ) after s seconds of constant jerk j."""
    return x + s * (v + s * (a / 2.0 + s * j / 6.0)), v + s * (a + s * j / 2.0), a + s * j


def stopping_distance(velocity: float, acceleration: float, acceleration_bound: float, jerk_bound: float) -> float:
    """How far ahead (m, in the direction of `velocity`, ≥ 0) the time-optimal stop from (ẋ, ẍ) to rest
    reaches, with |ẍ| ≤ A and |x⃛| ≤ J: jerk −J to the peak deceleration −aₚ, hold it, jerk +J back to zero.
    Braking so hard already that the speed would reverse before the deceleration is gone, it is the point
    where the speed passes zero (the furthest ahead, which is what a soft limit needs)."""
    if velocity < 0.0 or (velocity == 0.0 and acceleration <= 0.0):
        return 0.0
    v, a, peak, jerk = velocity, acceleration, acceleration_bound, jerk_bound
    hold = (v + a * a / (2.0 * jerk) - peak * peak / jerk) / peak
    if hold < 0.0:
        hold, peak = 0.0, math.sqrt(jerk * v + a * a / 2.0)
    if peak < -a:
        # braking harder than needed already: ease off at once, at rest before the deceleration is gone
        root = (-a - math.sqrt(max(0.0, a * a - 2.0 * jerk * v))) / jerk
        return _advance(0.0, v, a, jerk, root)[0]
    x, v, a = _advance(0.0, v, a, -jerk, (a + peak) / jerk)
    x, v, a = _advance(x, v, a, 0.0, hold)
    return max(0.0, _advance(x, v, a, jerk, peak / jerk)[0])


def _stop_offset(v: float, a: float, p: SpeedProfile) -> float:
    """Where the time-optimal stop from (ẋ, ẍ) ends, relative to here (m, signed)."""
    direction = 1.0 if v > 0.0 or (v == 0.0 and a > 0.0) else -1.0
    return direction * stopping_distance(abs(v), direction * a, p.acceleration_m_s2, p.jerk_m_s3)


def _next_acceleration(v: float, a: float, demand: float, p: SpeedProfile, h: float) -> float:
    """a₁ of the module's quadratic, within the bounds."""
    rest = demand - v - h * a / 2.0
    root = math.sqrt(h * h + 2.0 * abs(rest) / p.jerk_m_s3)
    wanted = math.copysign(p.jerk_m_s3 * (root - h), rest)
    step = p.jerk_m_s3 * h
    return max(-p.acceleration_m_s2, a - step, min(p.acceleration_m_s2, a + step, wanted))


class SpeedReference:
    """Manual mode's positioning reference of every axis: a cubic per period, following the speed demands
    (`follow`), within each axis's `SpeedProfile`.

    It has what the planners read of a reference: `sample(t)`, `accelerations(t)`, `targets` (where each axis
    would come to rest if the demand went to zero now) and `curve` (the automatic mode's S-curve, for the
    planner's own re-plans)."""

    __slots__ = ("_braking", "_jerk", "_profiles", "_start", "_state", "curve", "period", "speed_demands")

    def __init__(self, curve: SCurve, profiles: Sequence[SpeedProfile], period_s: float, t: float,
                 states: Sequence[tuple[float, float, float]]):
        """At time t with each axis at (xr, ẋr, ẍr) of `states`: the motion the previous reference had, so the
        hand-over is bumpless in position, velocity and acceleration."""
        if len(profiles) != len(states):
            raise ValueError(f"{len(states)} axis states for {len(profiles)} profiles")
        self.curve = curve
        self.period = period_s
        self._profiles = tuple(profiles)
        self._start = t
        self._state = tuple(states)
        self._jerk = (0.0,) * len(states)
        self._braking = [0] * len(states)   # per axis: +1 (−1) while braking for the upper (lower) soft limit
        self.speed_demands = (0.0,) * len(states)    # m/s, after the soft limits, of the last `follow`

    @property
    def targets(self) -> tuple[float, ...]:
        return self.stopping_positions(self._start)

    def sample(self, t: float) -> tuple[tuple[float, float, float], ...]:
        """(xr, ẋr, ẍr) of each axis at time t ≥ the last tick: the period's jerk, then constant acceleration (a
        tick that comes late)."""
        s = t - self._start
        inside = min(s, self.period)
        out = []
        for (x, v, a), j in zip(self._state, self._jerk, strict=True):
            x, v, a = _advance(x, v, a, j, inside)
            out.append(_advance(x, v, a, 0.0, s - inside) if s > inside else (x, v, a))
        return tuple(out)

    def accelerations(self, t: float) -> tuple[float, ...]:
        return tuple(a for _, _, a in self.sample(t))

    def at_rest(self) -> bool:
        """Every axis stands still and nothing asks it to move."""
        return all(v == 0.0 and a == 0.0 and j == 0.0 for (_, v, a), j in zip(self._state, self._jerk, strict=True))

    def stopping_positions(self, t: float) -> tuple[float, ...]:
        """Where each axis comes to rest if its demand goes to zero at time t."""
        return tuple(x + _stop_offset(v, a, p) for (x, v, a), p in zip(self.sample(t), self._profiles, strict=True))

    def reach(self, t: float, speeds: Sequence[float]) -> tuple[Reach, ...]:
        """Where each axis is at time t (the tick just planned) and where its stop would end: braking from now, and
        after one more period of following `speeds` within the soft limits (what `follow` would do without a
        hold). Nothing changes."""
        out = []
        for i, ((x, v, a), wanted) in enumerate(zip(self.sample(t), speeds, strict=True)):
            p = self._profiles[i]
            _, a1, _ = self._demand(i, x, v, a, wanted, 0)
            out.append(Reach(x, x + _stop_offset(v, a, p) + v * (self.period + p.plan_overshoot_s),
                             self._stop_end(x, v, a, a1, p)))
        return tuple(out)

    def follow(self, t: float, speeds: Sequence[float], holds: Sequence[int] | None = None) -> None:
        """From time t (the tick just planned) on, head for the speed demands (m/s, one per axis, clamped to
        the rated speeds) within the soft limits; `holds` (per axis +1, −1 or 0) brakes an axis's motion towards
        higher (lower) positions as a soft limit does, until it stands or the demand turns away."""
        if len(speeds) != len(self._profiles):
            raise ValueError(f"{len(speeds)} speed demands for {len(self._profiles)} axes")
        states = self.sample(t)
        jerks, demands, rested = [], [], []
        h = self.period
        for i, ((x, v, a), wanted) in enumerate(zip(states, speeds, strict=True)):
            demand, a1, self._braking[i] = self._demand(i, x, v, a, wanted, holds[i] if holds is not None else 0)
            if demand == 0.0 and abs(v) < REST_M_S and abs(a) < REST_M_S / h:
                v = a = a1 = 0.0      # at rest: the deadbeat tail ends here instead of in denormals
            demands.append(demand)
            jerks.append((a1 - a) / h)
            rested.append((x, v, a))
        self._start, self._state, self._jerk = t, tuple(rested), tuple(jerks)
        self.speed_demands = tuple(demands)

    def _demand(self, i: int, x: float, v: float, a: float, wanted: float, hold: int) -> tuple[float, float, int]:
        """(demand, a₁, braking) of axis i at (x, ẋ, ẍ) for the coming period: the wanted speed clamped to the
        rated one, zero towards a soft limit the stop would pass or a hold (kept until the axis stands or the
        demand turns away)."""
        p, h = self._profiles[i], self.period
        demand = max(-p.rated_speed_m_s, min(p.rated_speed_m_s, wanted))
        a1 = _next_acceleration(v, a, demand, p, h)
        braking = self._braking[i]
        if braking and (braking * v <= 0.0 or braking * demand < 0.0):
            braking = 0       # stopped at the limit, or the operator drives away from it
        braking = braking or hold or self._past_limit(x, v, a, a1, p)
        if braking:
            demand = min(demand, 0.0) if braking > 0 else max(demand, 0.0)
            a1 = _next_acceleration(v, a, demand, p, h)
        return demand, a1, braking

    def _stop_end(self, x: float, v: float, a: float, a1: float, p: SpeedProfile) -> float:
        """Where the stop ends (m) after a period heading for a₁: the time-optimal stop from there, the tracker's
        one-period lag behind it and the plan's overshoot past it."""
        x1, v1, _ = _advance(x, v, a, (a1 - a) / self.period, self.period)
        return x1 + _stop_offset(v1, a1, p) + v1 * (self.period + p.plan_overshoot_s)

    def _past_limit(self, x: float, v: float, a: float, a1: float, p: SpeedProfile) -> int:
        """+1 (−1) when, after a period heading for a₁, the stop would end beyond the upper (lower) soft limit;
        0 when it stays within them."""
        end = self._stop_end(x, v, a, a1, p)
        margin = p.limit_margin_m
        return 1 if end > p.travel_max_m - margin else -1 if end < p.travel_min_m + margin else 0


# ---- the soft approach to no-go zones (issue 26) ----------------------------------------------------------------

@dataclass(frozen=True)
class Approach:
    """The holds of one tick (`SpeedReference.follow`'s): per axis +1, −1 or 0, the rope's (+1: no paying out), and
    the zone each is held for (None: not held)."""

    axes: tuple[int, ...]
    rope: int
    zones: tuple[Zone | None, ...]     # per axis, then the rope


def approach_holds(zones: Sequence[Zone], axes: Sequence[Reach], rope: Reach, room_m: Sequence[float],
                   suspension_height_m: float, rope_room_m: float = 0.0) -> Approach:
    """Which motions to brake so that the load stops outside every zone's margin (docs/CONTROL.md, "Manual mode").

    The load's extent over a stop is a box: along each axis from where its reference is to where its stop ends,
    widened by `room_m` on both sides (the swing allowance and the soft limits' margin for the following error);
    in height from the hook's z = H − l over the rope's stop (the lowest the load can hang), widened by
    `rope_room_m` (the hoist's following error). A zone is its box
    grown by its margin, from the floor up. When the box after one more period of following the operator would
    meet a zone's, the axes whose stop from now still stays clear of it (along that axis) brake towards it: the
    load's box then stays outside in at least one direction, so its distance to the zone stays at least the
    margin. A load already inside that grown box may only be driven out: towards the zone's middle, and down,
    are braked. A zone is therefore a wall for the travel while its top plus margin is above the load, and a
    floor for the hoist while the load is over it. Moving away is always allowed."""
    n = len(axes)
    height = suspension_height_m
    here = [r.position_m for r in axes] + [height - rope.position_m]
    now = [_span(r.position_m, r.stop_now_m, pad) for r, pad in zip(axes, room_m, strict=True)]
    now.append(_span(height - rope.position_m, height - rope.stop_now_m, rope_room_m))
    ahead = [_span(r.position_m, r.stop_ahead_m, pad) for r, pad in zip(axes, room_m, strict=True)]
    ahead.append(_span(height - rope.position_m, height - rope.stop_ahead_m, rope_room_m))
    holds = [0] * (n + 1)
    held: list[Zone | None] = [None] * (n + 1)
    for zone in zones:
        margin = zone.margin_m
        box = [(zone.x_m[0] - margin, zone.x_m[1] + margin)]
        if n > 1:
            box.append((-math.inf, math.inf) if zone.y_m is None else (zone.y_m[0] - margin, zone.y_m[1] + margin))
        box.append((-math.inf, zone.top_m + margin))
        if not all(_overlap(span, side) for span, side in zip(ahead, box, strict=True)):
            continue
        clear = [d for d in range(n + 1) if not _overlap(now[d], box[d])]
        for d in clear or range(n + 1):
            lo, hi = box[d]
            if clear:
                towards = 1 if lo >= now[d][1] else -1
            elif lo == -math.inf:
                towards = 0 if hi == math.inf else -1
            else:
                towards = 1 if hi == math.inf or here[d] < (lo + hi) / 2.0 else -1
            if towards and not holds[d]:
                holds[d], held[d] = towards, zone
    # the rope pays out as the load goes down
    return Approach(tuple(holds[:n]), -holds[n], tuple(held))


def _span(a: float, b: float, pad: float) -> tuple[float, float]:
    return min(a, b) - pad, max(a, b) + pad


def _overlap(span: tuple[float, float], side: tuple[float, float]) -> bool:
    return span[0] < side[1] and span[1] > side[0]
