"""The combined trolley-and-hoist path of one leg over no-go zones, as plain code (docs/ZONES.md).

A leg goes from the axes' start positions and rope length l0 to their targets and the rope length l1. The
rope lifts from the leg's start (t = 0) to l_lift, the length that puts the hook above every zone the travel
line crosses, by that zone's margin; the travel (the positioning S-curve along the line) starts as soon as
the load reaches each crossed zone only after the rope has lifted it high enough; the rope heads for l1 as
early as it can, ideally arriving with the travel, but not before the load has left every crossed zone
that l1 would lower it into. Every one of these times is the inverse of a monotone S-curve, found by
bisection: planning a leg costs some hundred samples of the S-curve, no simulation.

A zone is crossed when the straight travel line passes through its footprint inflated by its margin and
by the swing allowance: the load hangs up to l·sin θ ahead of or behind the trolley, and the plan bounds θ
by 2·a/g for the leg's peak planned acceleration a under a planner that damps or shapes the swing, and by
5·a/g under the bare reference, whose pendulum nothing damps (docs/ZONES.md says why). Times are in s after
the leg's start, lengths in m.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from cranegw.config import Config, rope_range
from cranegw.core.hoist import hoist_curve, move_time_s
from cranegw.core.scurve import PositioningReference, SCurve
from cranegw.core.zones import Point, Zone, horizontal_clearance, load_point, margin_violation

SWING_FACTOR = 2.0          # θ ≤ SWING_FACTOR·a_peak/g with the swing damped or shaped (docs/ZONES.md)
UNDAMPED_SWING_FACTOR = 5.0  # … with the bare reference: |a|/g plus the total variation 4·a_peak/g
LIFT_SPARE_M = 0.005        # the lift goes this much above the height needed, reached in finite time
_TIME_RESOLUTION_S = 1e-4  # a bisection stops within this: far below a tick
_SPARE_MIN_M = 1e-4         # a lift that ends closer than this to the height needed does not count as clearing it


class PathRefused(ValueError):
    """No path for this leg; the message names the zone (`zone`, None when no zone is to blame)."""

    def __init__(self, message: str, zone: str | None = None):
        super().__init__(message)
        self.zone = zone


@dataclass(frozen=True)
class PathSetup:
    """What a leg's planning needs from the crane: the S-curves, the rope's range, the geometry."""

    travel_curve: SCurve
    hoist_curve: SCurve | None           # None: a fixed rope (hoist.drive none)
    rope_min_m: float
    rope_max_m: float
    suspension_height_m: float
    gravity_m_s2: float
    swing_factor: float = SWING_FACTOR    # the swing allowance's bound θ ≤ this·a_peak/g
    settle_swing_rad: float = 0.0         # the settle rule's swing band: a settled load may still swing this much

    @classmethod
    def of(cls, cfg: Config, travel_curve: SCurve, planner_kind: str | None = None) -> PathSetup:
        """From the config, for the travel's S-curve and the planner in use (default: the configured one)."""
        shortest, longest = rope_range(cfg)
        curve = hoist_curve(cfg.hoist) if cfg.hoist.drive != "none" else None
        kind = cfg.planner.kind if planner_kind is None else planner_kind
        factor = UNDAMPED_SWING_FACTOR if kind == "reference" else SWING_FACTOR
        return cls(travel_curve, curve, shortest, longest, cfg.crane.suspension_height_m, cfg.crane.gravity_m_s2,
                   factor, math.radians(cfg.planner.settle_swing_deg))


@dataclass(frozen=True)
class LegPlan:
    """One leg: the rope heads for `rope_travel_m` at t = 0, the travel starts at `travel_delay_s`, the rope
    heads for `rope_target_m` at `lower_start_s` (None: no second rope phase), and not before the trolley is
    `lower_after_m` along the travel line (None: wherever it is) and, where it lowers the load beside a zone at
    the target, not before the load's swing is within `lower_room_m` horizontally (None: no zone beside the
    target); all over by about `duration_s`.

    The times follow the positioning reference. A planner that damps or shapes the swing puts the trolley
    behind its reference (sun-fang's λ∫θ, a shaper's delayed impulses), never ahead of it: the load then
    reaches a zone later than planned, which only gives the lift more time, and leaves it later, which is why
    the lowering also waits for the trolley's own position (`lower_after_m`)."""

    start: tuple[float, ...]
    targets: tuple[float, ...]
    rope_start_m: float
    rope_target_m: float
    rope_travel_m: float
    travel_delay_s: float
    lower_start_s: float | None
    lower_after_m: float | None
    lower_room_m: float | None
    duration_s: float
    zones_crossed: tuple[str, ...]
    swing_allowance_m: float
    suspension_height_m: float
    travel_curve: SCurve = field(repr=False)
    hoist_curve: SCurve | None = field(repr=False)

    @property
    def phased(self) -> bool:
        """The leg's travel or its rope's second phase waits for a zone: they are issued at their planned times.
        Otherwise it is an ordinary move (the travel at once, the rope with it)."""
        return bool(self.zones_crossed) and (self.travel_delay_s > 0.0 or self.lower_start_s is not None)

    def travel_reference(self) -> PositioningReference:
        """The travel as the planner runs it: at rest at the start, heading for the targets from t = delay."""
        reference = PositioningReference(self.travel_curve, self.start, 0.0)
        reference.retarget(self.travel_delay_s, self.targets)
        return reference

    def rope_references(self) -> tuple[PositioningReference, PositioningReference | None] | None:
        """The rope's plan before the lowering and from it on (None without a hoist)."""
        if self.hoist_curve is None:
            return None
        lift = _rope_reference(self.hoist_curve, self.rope_start_m, self.rope_travel_m)
        if self.lower_start_s is None:
            return lift, None
        lower = _rope_reference(self.hoist_curve, self.rope_start_m, self.rope_travel_m)
        lower.retarget(self.lower_start_s, (self.rope_target_m,))
        return lift, lower

    def sampler(self) -> Callable[[float], tuple[tuple[float, ...], float]]:
        """t (s after the leg's start) → (the planned axis positions, the planned rope length)."""
        travel = self.travel_reference()
        ropes = self.rope_references()
        delay, lower_at = self.travel_delay_s, self.lower_start_s

        def at(t: float) -> tuple[tuple[float, ...], float]:
            positions = self.start if t < delay else tuple(x for x, _, _ in travel.sample(t))
            if ropes is None:
                return positions, self.rope_start_m
            lift, lower = ropes
            rope = lower if lower is not None and lower_at is not None and t >= lower_at else lift
            return positions, rope.sample(t)[0][0]
        return at

    def points(self, step_s: float) -> tuple[Point, ...]:
        """The hook's planned path (x, y, z in m) every `step_s` from the leg's start to its end."""
        if not step_s > 0.0:
            raise ValueError(f"step_s must be positive, got {step_s!r}")
        at = self.sampler()
        count = math.ceil(self.duration_s / step_s)
        out = []
        for i in range(count + 1):
            positions, rope = at(min(i * step_s, self.duration_s))
            out.append(load_point(positions, rope, (), self.suspension_height_m))
        return tuple(out)

    def as_dict(self) -> dict[str, Any]:
        """The plan for the log and the status."""
        return {"start_m": list(self.start), "targets_m": list(self.targets), "rope_start_m": self.rope_start_m,
                "rope_travel_m": self.rope_travel_m, "rope_target_m": self.rope_target_m,
                "lift_height_m": self.suspension_height_m - self.rope_travel_m,
                "travel_delay_s": self.travel_delay_s, "lower_start_s": self.lower_start_s,
                "lower_after_m": self.lower_after_m, "lower_room_m": self.lower_room_m,
                "duration_s": self.duration_s, "zones_crossed": list(self.zones_crossed),
                "swing_allowance_m": self.swing_allowance_m}


def _rope_reference(curve: SCurve, rope_start_m: float, rope_travel_m: float) -> PositioningReference:
    reference = PositioningReference(curve, (rope_start_m,), 0.0)
    if rope_travel_m != rope_start_m:
        reference.retarget(0.0, (rope_travel_m,))
    return reference


def peak_acceleration(curve: SCurve, length: float) -> float:
    """The largest |acceleration| (m/s²) of a rest-to-rest move of (47) over `length` (m) as the positioning
    reference plans it: the closed form's peak (where its jerk vanishes, before the half-way point) plus the
    start carry's share, under 0.5 % of ka."""
    if length == 0.0:
        return 0.0
    low, high = 0.0, (curve.epsilon + 0.5 * curve.k2 * abs(length)) / curve.k1
    if curve.jerk(low, length) <= 0.0:
        high = low
    while high - low > _TIME_RESOLUTION_S:
        middle = 0.5 * (low + high)
        if curve.jerk(middle, length) > 0.0:
            low = middle
        else:
            high = middle
    return abs(curve.acceleration(0.5 * (low + high), length)) + 0.005 * curve.acceleration_bound_m_s2


def _first_time(value: Callable[[float], float], start: float, end: float, late: bool) -> float:
    """The first t in [start, end] where the monotone non-decreasing `value(t)` is ≥ 0 (end if never), to within
    _TIME_RESOLUTION_S: no earlier than it with `late`, no later without (whichever side is the safe one)."""
    if value(start) >= 0.0:
        return start
    low, high = start, end
    while high - low > _TIME_RESOLUTION_S:
        middle = 0.5 * (low + high)
        if value(middle) >= 0.0:
            high = middle
        else:
            low = middle
    return high if late else low


def _crossing(zone: Zone, inflate: float, start: Sequence[float], direction: Sequence[float], length: float
              ) -> tuple[float, float] | None:
    """The arc lengths (s_in, s_out) (m) along the travel line where it is within the zone's footprint inflated
    by `inflate` (m), or None if it never is (slab method over x and, with y_m, y)."""
    s_in, s_out = 0.0, length
    spans = [(zone.x_m, 0)] + ([(zone.y_m, 1)] if zone.y_m is not None else [])
    for (low, high), axis in spans:
        low, high = low - inflate, high + inflate
        origin = start[axis] if axis < len(start) else 0.0
        rate = direction[axis] if axis < len(direction) else 0.0
        if rate == 0.0:
            if not low <= origin <= high:
                return None
            continue
        a, b = (low - origin) / rate, (high - origin) / rate
        s_in, s_out = max(s_in, min(a, b)), min(s_out, max(a, b))
        if s_in > s_out:
            return None
    return s_in, s_out


def _fmt(values: Sequence[float]) -> str:
    return ", ".join(f"{v:g}" for v in values) + " m"


def plan_leg(setup: PathSetup, zones: Sequence[Zone], start: Sequence[float], targets: Sequence[float],
             rope_start_m: float, rope_target_m: float | None = None, rope_travel_m: float | None = None,
             extra_allowance_m: float = 0.0) -> LegPlan:
    """Plan a leg from rest at `start` (m, one per axis) with the rope at `rope_start_m` to rest at `targets`
    with the rope at `rope_target_m` (None: where it starts). `rope_travel_m` forces the rope length during
    the travel (a move's `hoist: [L1, L2]`), which must then clear the zones itself. `extra_allowance_m`
    widens every footprint further (a start that is not at rest bends the path off the line). PathRefused
    names the zone when the start or the target lies within a zone's margin, or no lift within the hoist's
    range clears a zone under the path."""
    start, targets = tuple(float(x) for x in start), tuple(float(x) for x in targets)
    height = setup.suspension_height_m
    l0 = float(rope_start_m)
    l1 = l0 if rope_target_m is None else float(rope_target_m)
    if setup.hoist_curve is None and l1 != l0:
        raise PathRefused(f"this crane has no hoist drive: the rope stays {l0:g} m")
    for what, positions, rope in (("the start", start, l0), ("the target", targets, l1)):
        hit = margin_violation(zones, load_point(positions, rope, (), height))
        if hit is not None:
            zone, distance = hit
            raise PathRefused(f"{what} {_fmt(positions)} with the rope at {rope:g} m puts the load inside zone "
                              f"{zone.name!r} or within its margin (clearance {distance:.3f} m < margin "
                              f"{zone.margin_m:g} m)", zone.name)
    delta = tuple(g - x for g, x in zip(targets, start, strict=True))
    length = math.hypot(*delta)
    direction = tuple(d / length for d in delta) if length > 0.0 else (0.0,) * len(delta)
    curve = setup.travel_curve
    allowance = setup.swing_factor * max(l0, l1, rope_travel_m or 0.0) * peak_acceleration(curve, length) \
        / setup.gravity_m_s2 + extra_allowance_m
    crossed: list[tuple[Zone, float, float, float]] = []     # zone, s_in, s_out, the longest rope over it
    if length > 0.0:
        for zone in zones:
            span = _crossing(zone, zone.margin_m + allowance, start, direction, length)
            if span is not None:
                crossed.append((zone, *span, height - zone.top_m - zone.margin_m))
    l_travel = _travel_rope(setup, crossed, l0, l1, rope_travel_m)
    travel_time = move_time_s(curve, length)
    if not crossed:
        rope_time = move_time_s(setup.hoist_curve, l1 - l0) if setup.hoist_curve is not None else 0.0
        return LegPlan(start, targets, l0, l1, l1 if rope_travel_m is None else rope_travel_m, 0.0, None, None, None,
                       max(travel_time, rope_time), (), allowance, height, curve, setup.hoist_curve)
    travel = PositioningReference(curve, start, 0.0)
    travel.retarget(0.0, targets)

    def arc(s: float) -> Callable[[float], float]:
        return lambda tau: sum((x - x0) * u for (x, _, _), x0, u
                               in zip(travel.sample(tau), start, direction, strict=True)) - s

    delay = 0.0
    lift_time = 0.0
    if setup.hoist_curve is not None and l_travel != l0:
        lift = _rope_reference(setup.hoist_curve, l0, l_travel)
        lift_time = move_time_s(setup.hoist_curve, l_travel - l0)
        horizon = 4.0 * lift_time + 1.0
        for _, s_in, _, l_zone in crossed:
            if l0 > l_zone:
                lifted = _first_time(lambda t, l_zone=l_zone: l_zone - lift.sample(t)[0][0], 0.0, horizon, True)
                reach = _first_time(arc(s_in), 0.0, travel_time, False) if s_in > 0.0 else 0.0
                delay = max(delay, lifted - reach)
    lower_start = lower_after = room = None
    rope_time = 0.0
    if l1 != l_travel:
        rope_time = move_time_s(setup.hoist_curve, l1 - l_travel)
        lower_start = max(0.0, delay + travel_time - rope_time)
        for zone, _, s_out, l_zone in crossed:
            if l1 > l_zone:
                left = travel_time if s_out >= length else _first_time(arc(s_out), 0.0, travel_time, True)
                lower_start = max(lower_start, delay + left)
                lower_after = min(length, max(lower_after or 0.0, s_out))
                if s_out >= length:
                    room = _room_beside(setup, zone, targets, l1, room)
    duration = max(delay + travel_time, lift_time, (lower_start or 0.0) + rope_time)
    return LegPlan(start, targets, l0, l1, l_travel, delay, lower_start, lower_after, room, duration,
                   tuple(zone.name for zone, *_ in crossed), allowance, height, curve, setup.hoist_curve)


def _room_beside(setup: PathSetup, zone: Zone, targets: tuple[float, ...], l1: float, room: float | None) -> float:
    """How far (m) the load may still swing horizontally when it is lowered beside `zone` at the target: its
    horizontal clearance less the margin (the smaller of it and `room`). PathRefused naming the zone when that
    is no more than a settled load still swings (the settle rule's band at the rope l1)."""
    point = (targets[0], targets[1] if len(targets) > 1 else 0.0)
    beside = horizontal_clearance(zone, point) - zone.margin_m
    settled = l1 * math.sin(setup.settle_swing_rad)
    if beside <= settled:
        raise PathRefused(f"the target {_fmt(targets)} lies {beside + zone.margin_m:.3f} m beside zone {zone.name!r}: "
                          f"too close to lower the load there (margin {zone.margin_m:g} m, and a settled load on "
                          f"{l1:g} m of rope may still swing {settled:.3f} m)", zone.name)
    return beside if room is None else min(room, beside)


def _travel_rope(setup: PathSetup, crossed: Sequence[tuple[Zone, float, float, float]], l0: float, l1: float,
                 forced: float | None) -> float:
    """The rope length during the travel: short enough for every crossed zone (PathRefused naming the one that
    cannot be cleared), else the start's, or the target's when that is shorter still."""
    if not crossed:
        return l0 if forced is None else forced
    zone, _, _, needed = min(crossed, key=lambda c: c[3])
    over = f"zone {zone.name!r} (top {zone.top_m:g} m + margin {zone.margin_m:g} m) under the path"
    if setup.hoist_curve is None:
        if l0 > needed:
            raise PathRefused(f"{over}: the load on its fixed {l0:g} m rope hangs at "
                              f"{setup.suspension_height_m - l0:g} m, below {zone.top_m + zone.margin_m:g} m, and "
                              "this crane has no hoist to lift it", zone.name)
        return l0
    if forced is not None:
        if forced > needed:
            raise PathRefused(f"{over}: the rope at {forced:g} m during the travel leaves the hook at "
                              f"{setup.suspension_height_m - forced:g} m, below {zone.top_m + zone.margin_m:g} m "
                              f"(the rope must be at most {needed:g} m)", zone.name)
        return forced
    if l0 <= needed:
        return min(l0, l1)
    lifted = needed - min(LIFT_SPARE_M, needed - setup.rope_min_m)
    if not lifted < needed - _SPARE_MIN_M:
        raise PathRefused(f"{over}: passing over it needs the rope shorter than {needed:g} m, and the hoist's "
                          f"shortest rope is {setup.rope_min_m:g} m (hoist.rope_length_min_m)", zone.name)
    return min(lifted, l1)
