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
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cranegw.config import Config, field_name
from cranegw.core.law import ControlLaw
from cranegw.core.manual import rope_speed_profile, speed_demands, speed_profiles

# OPC 40020 (Cranes and Hoists) operational modes the gateway runs in
MANUAL = "MANUAL"
SEMIAUTOMATIC = "SEMIAUTOMATIC"   # the operator names a target, the crane moves there by itself
BYPASS_ON = "BYPASS_ON"           # the anti-sway assist bypassed (after a fault of its sensor), speed-limited
MODES = (MANUAL, SEMIAUTOMATIC, BYPASS_ON)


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

    def update(self, now: float, law: ControlLaw) -> str | None:
        """After the control law's update of the tick at `now`: fix the manual reference's coming period from
        the speed demands. Returns the deadman's message on the tick a moving command lapses, else None."""
        reference = law.manual
        valid = self.deflections(now)
        reference.follow(now, speed_demands(self.profiles, valid))
        rope = law.manual_rope
        hoist = self.hoist_deflection(now)
        if rope is not None:
            rope.follow(now, [hoist * self.rope.rated_speed_m_s])
        lapsed = None
        if self._moving and valid is None and self.last is not None:
            last = self.last
            why = "its enable bit is off" if not last.enable else \
                f"not refreshed for {now - last.received_at:.3f} s (manual.command_timeout_s = {self.timeout:g})"
            lapsed = f"deadman: the {last.source} speed command {why}: controlled anti-sway stop"
        self._moving = valid is not None and (any(valid) or bool(hoist))
        return lapsed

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
