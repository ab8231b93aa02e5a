"""A leg over no-go zones in the gateway: its planned phases, issued once per tick at their times.

The plan (`cranegw.core.path.LegPlan`) gives the travel's start and the rope's second phase as times after
the leg's start. The gateway starts the rope's lift with the leg, then calls `due` once per tick after the
control law's update: a phase whose time has come is issued from that tick on, never earlier, and the rope's
second phase only once the planned trolley has passed the last zone it would lower the load into (the
planner's trolley runs behind the reference the times follow) and, beside a zone at the target, once the
load's swing leaves it room there. A later start than planned (the tick's granularity, a lagging trolley, a
swinging load) only keeps the load higher over a zone for longer.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

from cranegw.core.path import LegPlan

TRAVEL = "travel"
ROPE = "rope"


class LegPhases:
    """The phases of the leg started at `t0` (s, the control law's time) not issued yet."""

    def __init__(self, plan: LegPlan, t0: float):
        self.plan = plan
        self.t0 = t0
        self.travel_at: float | None = t0 + plan.travel_delay_s
        self.rope_at: float | None = None if plan.lower_start_s is None else t0 + plan.lower_start_s
        delta = [g - x for g, x in zip(plan.targets, plan.start, strict=True)]
        length = math.hypot(*delta)
        self._direction = [d / length for d in delta] if length > 0.0 else [0.0] * len(delta)

    @property
    def issued(self) -> bool:
        """Every phase is issued: the leg is an ordinary move from now on, for the settle rule too."""
        return self.travel_at is None and self.rope_at is None

    def due(self, t: float, positions: Sequence[float], tolerance_m: float, swing: Callable[[], float]) -> list[str]:
        """The phases to issue at the tick at time t (s) with the trolley planned at `positions` (m), travel
        first; each only once. The trolley is past the end of the line within `tolerance_m` (m); `swing()` is
        the load's horizontal swing amplitude (m) at the target's rope, asked only beside a zone."""
        out = []
        if self.travel_at is not None and t >= self.travel_at:
            self.travel_at = None
            out.append(TRAVEL)
        room = self.plan.lower_room_m
        if self.rope_at is not None and self.travel_at is None and t >= self.rope_at \
                and self._past(positions, tolerance_m) and (room is None or swing() <= room):
            self.rope_at = None
            out.append(ROPE)
        return out

    def _past(self, positions: Sequence[float], tolerance_m: float) -> bool:
        after = self.plan.lower_after_m
        if after is None:
            return True
        along = sum((x - x0) * u for x, x0, u in zip(positions, self.plan.start, self._direction, strict=True))
        length = math.hypot(*(g - x for g, x in zip(self.plan.targets, self.plan.start, strict=True)))
        return along >= min(after, length - tolerance_m)

    @property
    def phase(self) -> str:
        """What the leg is waiting for: lifting (the travel not started), travelling (the rope's second phase
        not started), or issued."""
        if self.travel_at is not None:
            return "lifting"
        return "travelling" if self.rope_at is not None else "issued"
