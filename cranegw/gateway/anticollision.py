"""Anticollision (OPC 40020's protective function ANTICOLLISION): the measured load's clearance to the no-go zones.

The zones are kept by planning (`cranegw.core.path`, manual mode's soft approach); this room watches what the
planning cannot see: a gust, a wrong rope length the hoist encoder reveals, a crane outside its config. Once per
tick, while the gateway is active and zones exist, the gateway hands it the measured load point's ingredients
(the axes' positions, the rope, the swing angles: `cranegw.core.zones.load_point`) and it answers:

- nothing, while the load keeps every zone's margin (a shortfall of up to `limits.zone_tolerance_m` is sensor
  noise and quantisation, not a breach);
- a margin trip, when the load is further inside a zone's margin than the tolerance: the gateway makes the
  controlled anti-sway stop. Once: the room is armed again once the crane is at rest with the load clear of every
  margin, so that the stop brakes undisturbed, a load still swinging in and out of a margin is not stopped
  again and again, and the load can be driven out afterwards;
- a collision, when the load is inside a zone's box (clearance 0): the gateway latches FAULT. Once per entry
  into the box: after a reset the load may be moved out of it, which a fault at every tick would forbid.

Time is passed in (s). The zones' geometry is copied into flat tuples whenever the zone set changes (its
revision), so that a tick costs a load point and a few comparisons per zone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from cranegw.core.zones import ZoneSet, load_point

MARGIN, COLLISION = "margin", "collision"
TRIP_KINDS = (MARGIN, COLLISION)

_EVERY_Y = (-math.inf, math.inf)


@dataclass(frozen=True)
class Trip:
    """Why the room stops the crane (`kind` MARGIN) or faults it (COLLISION)."""

    kind: str
    zone: str
    clearance_m: float
    margin_m: float
    message: str

    @property
    def data(self) -> dict[str, Any]:
        return {"trip": self.kind, "zone_name": self.zone, "clearance_m": self.clearance_m, "margin_m": self.margin_m}


class Anticollision:
    """The clearance supervision over `zones` (the gateway's zone set, read as it changes), for a crane whose
    rope hangs from `suspension_height_m` (m above the floor)."""

    def __init__(self, zones: ZoneSet, tolerance_m: float, suspension_height_m: float):
        self.zones = zones
        self.tolerance_m = tolerance_m
        self.suspension_height_m = suspension_height_m
        self._revision = -1
        self._boxes: tuple[tuple[str, float, float, float, float, float, float], ...] = ()
        # the last tick's zone whose margin is nearest, the load's distance to it and its margin (m), the time (s):
        # one tuple, read whole by the metrics' thread
        self.nearest: tuple[str, float, float, float] | None = None
        self.tripped = False                      # a margin trip's stop holds until the load is clear again
        self._inside: str | None = None           # the zone whose box the load was found in (faulted once)
        self.trips = dict.fromkeys(TRIP_KINDS, 0)
        self.last_trip: Trip | None = None
        self.last_trip_s: float | None = None

    def _refresh(self) -> None:
        self._revision = self.zones.revision
        self._boxes = tuple((z.name, z.x_m[0], z.x_m[1], *(z.y_m or _EVERY_Y), z.top_m, z.margin_m)
                            for z in self.zones.all())

    def update(self, now: float, positions: Sequence[float], rope_length_m: float, swing_angles: Sequence[float],
               at_rest: bool) -> Trip | None:
        """One tick at time `now` (s) with the axes at `positions` (m), the rope `rope_length_m` (m) long and the
        swing angles (rad), the crane `at_rest` (HOLDING) or not: a trip, or None."""
        if self._revision != self.zones.revision:
            self._refresh()
        if not self._boxes:
            self.nearest = None
            return None
        x, y, z = load_point(positions, rope_length_m, swing_angles, self.suspension_height_m)
        best, best_zone, best_margin, best_clearance = math.inf, "", 0.0, 0.0
        for name, x0, x1, y0, y1, top, margin in self._boxes:
            dx = x0 - x if x < x0 else x - x1 if x > x1 else 0.0
            dy = y0 - y if y < y0 else y - y1 if y > y1 else 0.0
            dz = z - top if z > top else 0.0
            if dx == 0.0 and dy == 0.0 and dz == 0.0:
                return self._collision(now, name, margin)
            distance = math.sqrt(dx * dx + dy * dy + dz * dz)
            if distance - margin < best:
                best, best_zone, best_margin, best_clearance = distance - margin, name, margin, distance
        self.nearest = (best_zone, best_clearance, best_margin, now)
        self._inside = None
        if best >= 0.0:
            self.tripped = self.tripped and not at_rest
            return None
        if self.tripped or best >= -self.tolerance_m:
            return None
        self.tripped = True
        return self._trip(now, Trip(MARGIN, best_zone, best_clearance, best_margin,
                                    f"anticollision: the load {best_clearance:.3f} m from zone {best_zone!r}, inside "
                                    f"its margin {best_margin:g} m by {-best:.3f} m (limits.zone_tolerance_m = "
                                    f"{self.tolerance_m:g} m)"))

    def _collision(self, now: float, zone: str, margin_m: float) -> Trip | None:
        self.nearest = (zone, 0.0, margin_m, now)
        if self._inside == zone:
            return None
        self._inside, self.tripped = zone, True
        return self._trip(now, Trip(COLLISION, zone, 0.0, margin_m,
                                    f"anticollision: the load is inside zone {zone!r} (a collision)"))

    def _trip(self, now: float, trip: Trip) -> Trip:
        self.trips[trip.kind] += 1
        self.last_trip, self.last_trip_s = trip, now
        return trip

    def status(self) -> dict[str, Any]:
        """The `anticollision` section of the status: the last tick's nearest margin, the trips."""
        last, nearest = self.last_trip, self.nearest
        zone, clearance, margin, at = nearest if nearest is not None else (None, None, None, None)
        return {"clearance_m": clearance, "zone": zone, "margin_m": margin,
                "clearance_less_margin_m": None if nearest is None else clearance - margin,
                "at_s": at, "tolerance_m": self.tolerance_m, "tripped": self.tripped,
                "trips": dict(self.trips),
                "last_trip": None if last is None else {
                    "kind": last.kind, "zone": last.zone, "clearance_m": last.clearance_m, "margin_m": last.margin_m,
                    "at_s": self.last_trip_s, "reason": last.message}}
