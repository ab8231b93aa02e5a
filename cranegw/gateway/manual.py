"""Manual mode (OPC 40020 MANUAL): the operator drives every axis by a speed demand, the planner damps the swing.

The room of its own beside the automatic moves: `ManualMode` keeps the operator's last command (a deflection
−1…1 per axis, the enable bit, when it came and from where), judges it by the deadman rule, and each tick
hands the speed demands to the control law's `SpeedReference` (`cranegw.core.manual`). The gateway calls it
at three points only: a `jog` request (`command`), after the control law's update of each tick (`update`),
and for the tick record (`record`). The control law follows speeds exactly while its planner's reference is
a `SpeedReference`: an automatic move or a restart of the law (enable, fault, reset) ends manual mode.

The deadman: a command is valid only while it is refreshed within `manual.command_timeout_s` and carries its
enable bit; without one the demand is zero, so the reference brakes to rest within the jerk and acceleration
bounds and the swing-elimination part takes out the swing that braking excites (a controlled anti-sway stop).

The soft approach: given the zones in force, each tick's speed demands are braked short of them
(`cranegw.core.manual.approach_holds`), and an axis held back while the operator drives towards a zone is
logged as the hold starts and as it ends.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cranegw.config import Config, field_name
from cranegw.core.law import ControlLaw
from cranegw.core.manual import Approach, Reach, approach_holds, rope_speed_profile, speed_demands, speed_profiles
from cranegw.core.path import PathSetup
from cranegw.core.zones import Zone

# OPC 40020 (Cranes and Hoists) operational modes the gateway runs in
MANUAL = "MANUAL"
SEMIAUTOMATIC = "SEMIAUTOMATIC"   # the operator names a target, the crane moves there by itself
BYPASS_ON = "BYPASS_ON"           # the anti-sway assist bypassed (after a fault of its sensor), speed-limited
MODES = (MANUAL, SEMIAUTOMATIC, BYPASS_ON)
# the soft approach no longer holds an axis back once its speed is within this of the operator's demand (m/s)
RELEASED_M_S = 1e-4


@dataclass(frozen=True)
class OperatorCommand:
    """One speed command: a deflection per axis (−1…1 of its rated speed) and the hoist's (of its rated rope
    speed, positive paying out), the enable bit, its source and the time it came (s)."""

    deflections: tuple[float, ...]
    enable: bool
    source: str
    received_at: float
    hoist: float = 0.0


class ManualMode:
    """The operator's speed commands and their deadman, for the axes `axes`."""

    def __init__(self, cfg: Config, axes: Sequence[str]):
        self.axes = tuple(axes)
        self.configured = speed_profiles(cfg)
        self.profiles = self.configured
        self.timeout = cfg.manual.command_timeout_s
        self.hoisting = cfg.hoist.drive != "none"
        self.rope = rope_speed_profile(cfg)
        self.last: OperatorCommand | None = None
        self._moving = False         # at the last tick a valid command asked to move: for the deadman's event
        self._cfg = cfg
        # the soft approach: per axis (then "hoist") the zone that holds the operator back, and which way; of the
        # manual reference `_session` (a restart of the control law starts afresh)
        self.approaching: dict[str, tuple[Zone, int]] = {}
        self._session: object | None = None
        self._swing_factors: dict[str, float] = {}     # the swing allowance's factor per planner kind

    def command(self, now: float, deflections: tuple[float, ...], enable: bool, source: str, hoist: float = 0.0
                ) -> str | None:
        """Take a speed command; returns why it is refused, or None."""
        for name, value in (*zip(self.axes, deflections, strict=True), ("hoist", hoist)):
            if not -1.0 <= value <= 1.0:
                return f"deflection of {name} {value:g} outside −1 … 1 (a fraction of its rated speed)"
        if hoist and not self.hoisting:
            return "this crane has no hoist drive (hoist.drive: none): no hoist deflection"
        self.last = OperatorCommand(deflections, enable, source, now, hoist)
        return None

    def deflections(self, now: float) -> tuple[float, ...] | None:
        """The deflections in force at `now`: the last command's if it is fresh and enabled, else None."""
        last = self.last
        if last is None or not last.enable or now - last.received_at > self.timeout:
            return None
        return last.deflections

    def hoist_deflection(self, now: float) -> float:
        """The hoist's deflection in force at `now` (0 without a valid command)."""
        return self.last.hoist if self.deflections(now) is not None else 0.0

    def update(self, now: float, law: ControlLaw, zones: Sequence[Zone] = ()) -> list[tuple[str, str, dict[str, Any]]]:
        """After the control law's update of the tick at `now`: fix the manual reference's coming period from
        the speed demands, braking short of the `zones` (the soft approach). Returns the events (kind, message,
        data): the deadman's on the tick a moving command lapses, the soft approach's as it starts and ends
        holding the operator back."""
        reference = law.manual
        valid = self.deflections(now)
        demands = speed_demands(self.profiles, valid)
        rope = law.manual_rope
        hoist = self.hoist_deflection(now)
        rope_demand = [hoist * self.rope.rated_speed_m_s]
        notes: list[tuple[str, str, dict[str, Any]]] = []
        if zones:
            approach = self._approach(now, law, demands, rope_demand, zones)
            reference.follow(now, demands, approach.axes)
            if rope is not None:
                rope.follow(now, rope_demand, (approach.rope,))
            notes += self._approach_notes(now, law, approach, [*demands, *rope_demand])
        else:
            reference.follow(now, demands)
            if rope is not None:
                rope.follow(now, rope_demand)
            if self.approaching:
                notes += self._approach_notes(now, law, None, [*demands, *rope_demand])
        if self._moving and valid is None and self.last is not None:
            last = self.last
            why = "its enable bit is off" if not last.enable else \
                f"not refreshed for {now - last.received_at:.3f} s (manual.command_timeout_s = {self.timeout:g})"
            lapsed = f"deadman: the {last.source} speed command {why}: controlled anti-sway stop"
            notes.append(("mode", lapsed, {"reason": lapsed, "mode": MANUAL}))
        self._moving = valid is not None and (any(valid) or bool(hoist))
        return notes

    def _approach(self, now: float, law: ControlLaw, demands: Sequence[float], rope_demand: Sequence[float],
                  zones: Sequence[Zone]) -> Approach:
        """The soft approach's holds for this tick: the load's reach over a stop against the zones."""
        rope = law.manual_rope
        if rope is not None:
            (rope_reach,) = rope.reach(now, rope_demand)
        else:
            length = self._cfg.crane.rope_length_m
            rope_reach = Reach(length, length, length)
        # the path planner's swing allowance (θ ≤ factor·a/g for the planner in use, docs/ZONES.md) for the
        # reference's acceleration bound at the longest rope of the stop, and the soft limits' room for the
        # following error
        kind = law.planner.kind
        factor = self._swing_factors.get(kind)
        if factor is None:
            factor = self._swing_factors[kind] = PathSetup.of(self._cfg, law.manual.curve, kind).swing_factor
        swing = factor * max(rope_reach.position_m, rope_reach.stop_now_m, rope_reach.stop_ahead_m) \
            / self._cfg.crane.gravity_m_s2
        room = [swing * p.acceleration_m_s2 + p.limit_margin_m for p in self.profiles]
        return approach_holds(zones, law.manual.reach(now, demands), rope_reach, room,
                              self._cfg.crane.suspension_height_m, self._cfg.manual.limit_margin_m)

    def _approach_notes(self, now: float, law: ControlLaw, approach: Approach | None, demands: Sequence[float]
                        ) -> list[tuple[str, str, dict[str, Any]]]:
        """The soft approach's events: an axis (or the hoist) starts being held back from a zone while the
        operator drives towards it, and ends when the operator no longer asks for that way or gets the speed he
        asks for again."""
        if self._session is not law.manual:
            self._session = law.manual
            self.approaching.clear()
        names = (*self.axes, "hoist")
        speeds = [v for _, v, _ in law.manual.sample(now)]
        rope = law.manual_rope
        speeds.append(rope.sample(now)[0][1] if rope is not None else 0.0)
        holds = (*approach.axes, approach.rope) if approach is not None else (0,) * len(names)
        notes = []
        for i, name in enumerate(names):
            demand, hold = demands[i], holds[i]
            if name not in self.approaching:
                if hold and hold * demand > 0.0:
                    zone = approach.zones[i]
                    self.approaching[name] = (zone, hold)
                    notes.append(("approach", f"soft approach: {name} held back from zone {zone.name} (margin "
                                          f"{zone.margin_m:g} m)", {"axis": name, "zone": zone.name, "held": True}))
                continue
            zone, way = self.approaching[name]
            if way * demand <= 0.0 or (not hold and abs(speeds[i] - demand) <= RELEASED_M_S):
                del self.approaching[name]
                why = "the operator's demand turned" if way * demand <= 0.0 else "it gets the speed asked for again"
                notes.append(("approach", f"soft approach: {name} no longer held back from zone {zone.name} ({why})",
                              {"axis": name, "zone": zone.name, "held": False}))
        return notes

    def limit(self, fraction: float | None) -> None:
        """Rated speeds at `fraction` of the configured ones (the bypass), or as configured (None)."""
        self.profiles = self.configured if fraction is None else tuple(
            dataclasses.replace(p, rated_speed_m_s=p.rated_speed_m_s * fraction) for p in self.configured)

    def release(self) -> None:
        """The operator lets go (a stop request, the end of manual mode): no command in force any more."""
        self.last = None
        self._moving = False

    def record(self, now: float, law: ControlLaw, mode: str) -> dict[str, Any]:
        """The tick record's manual fields: the mode, each axis's deflection in force and the speed demanded of
        the reference (after the soft limits)."""
        reference = law.manual
        rec: dict[str, Any] = {"mode": mode}
        if reference is None:
            return rec
        valid = self.deflections(now)
        for i, name in enumerate(self.axes):
            rec[field_name(name, "deflection")] = valid[i] if valid is not None else 0.0
            rec[field_name(name, "speed_demand_m_s")] = reference.speed_demands[i]
        rope = law.manual_rope
        if rope is not None:
            rec["hoist_deflection"] = self.hoist_deflection(now)
            rec["hoist_speed_demand_m_s"] = rope.speed_demands[0]
        rec["manual_enable"] = valid is not None
        return rec
