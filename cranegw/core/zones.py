"""No-go zones: boxes in the crane's coordinates that the load keeps a clearance from (docs/ZONES.md).

Coordinates: x the trolley axis position (m), y the bridge axis position (m; 0 on a one-axis crane), z the
height above the floor (m). A zone is a box from the floor up to its top; the load is a point (a zone's
margin covers the load's own size), and its clearance to a zone is the Euclidean distance from that point
to the box.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cranegw.config import Config, ZoneConfig, zone_entry

Point = tuple[float, float, float]     # x, y, z (m)


@dataclass(frozen=True)
class Zone:
    """A box from the floor up to `top_m` over x_m × y_m (y_m None: every y), kept `margin_m` away from."""

    name: str
    x_m: tuple[float, float]
    y_m: tuple[float, float] | None
    top_m: float
    margin_m: float
    fixed: bool = True          # from the config; False: added over the socket (a variable zone)

    def as_dict(self) -> dict[str, Any]:
        """The zone as a config entry (and the socket's `zone add`)."""
        out: dict[str, Any] = {"name": self.name, "x_m": list(self.x_m)}
        if self.y_m is not None:
            out["y_m"] = list(self.y_m)
        out.update(top_m=self.top_m, margin_m=self.margin_m)
        return out


def _zone(entry: ZoneConfig, fixed: bool) -> Zone:
    return Zone(entry.name, (entry.x_m[0], entry.x_m[1]), None if entry.y_m is None else (entry.y_m[0], entry.y_m[1]),
                entry.top_m, entry.margin_m, fixed)


def zone_from_dict(data: Mapping[str, Any], fixed: bool, axes: Sequence[str],
                   suspension_height_m: float | None = None) -> Zone:
    """A zone from its config entry's shape; ValueError naming the zone and every problem (the config's checks:
    `cranegw.config.zone_entry`). With `suspension_height_m` its top is checked against it too."""
    name = data.get("name") if isinstance(data, Mapping) else None
    where = f"zone {name!r}" if isinstance(name, str) and name else "zone"
    entry, problems = zone_entry(data, where, axes, suspension_height_m)
    if problems:
        raise ValueError("; ".join(problems))
    return _zone(entry, fixed)


def config_zones(cfg: Config) -> tuple[Zone, ...]:
    """The config's fixed zones (checked when the config was loaded)."""
    return tuple(_zone(entry, True) for entry in cfg.zones)


class ZoneSet:
    """The zones in force: the config's fixed ones, then the variable ones in the order they were added."""

    def __init__(self, fixed: Sequence[Zone]) -> None:
        self._zones: dict[str, Zone] = {}
        self.revision = 0           # counts the changes: whoever keeps a copy of the zones knows when to renew it
        for zone in fixed:
            self.add(zone)

    def all(self) -> tuple[Zone, ...]:
        return tuple(self._zones.values())

    def __len__(self) -> int:
        return len(self._zones)

    def __bool__(self) -> bool:
        return bool(self._zones)

    def get(self, name: str) -> Zone | None:
        return self._zones.get(name)

    def add(self, zone: Zone) -> None:
        """Add a zone; ValueError when its name is taken. Zones may overlap: the load keeps clear of each."""
        if zone.name in self._zones:
            kind = "fixed" if self._zones[zone.name].fixed else "variable"
            raise ValueError(f"zone {zone.name!r}: the name is taken by a {kind} zone")
        self._zones[zone.name] = zone
        self.revision += 1

    def remove(self, name: str) -> Zone:
        """Remove a variable zone; KeyError for an unknown name, ValueError for a fixed (config) zone."""
        zone = self._zones.get(name)
        if zone is None:
            known = ", ".join(self._zones) or "none"
            raise KeyError(f"no zone {name!r} (zones: {known})")
        if zone.fixed:
            raise ValueError(f"zone {name!r} is fixed (from the config): it cannot be removed over the socket")
        del self._zones[name]
        self.revision += 1
        return zone


def load_point(positions: Sequence[float], rope_length_m: float, swing_angles: Sequence[float],
               suspension_height_m: float) -> Point:
    """Where the load hangs (x, y, z in m) for the axes' positions (trolley, bridge), the rope length l and the
    swing angles (θx, θy in rad): (x + l·sin θx·cos θy, y + l·sin θy, H − l·cos θx·cos θy); one axis: θy = 0."""
    theta_x = swing_angles[0] if swing_angles else 0.0
    theta_y = swing_angles[1] if len(swing_angles) > 1 else 0.0
    cos_y = math.cos(theta_y)
    x = positions[0] + rope_length_m * math.sin(theta_x) * cos_y
    y = (positions[1] if len(positions) > 1 else 0.0) + rope_length_m * math.sin(theta_y)
    return x, y, suspension_height_m - rope_length_m * math.cos(theta_x) * cos_y


def _gap(value: float, span: tuple[float, float] | None) -> float:
    if span is None:
        return 0.0
    low, high = span
    return low - value if value < low else value - high if value > high else 0.0


def horizontal_clearance(zone: Zone, point: Sequence[float]) -> float:
    """The distance (m) from `point`'s (x, y) to the zone's footprint; 0 above or inside it."""
    return math.hypot(_gap(point[0], zone.x_m), _gap(point[1], zone.y_m))


def clearance(zone: Zone, point: Sequence[float]) -> float:
    """The Euclidean distance (m) from `point` (x, y, z) to the zone's box; 0 inside it."""
    x, y, z = point
    above = z - zone.top_m if z > zone.top_m else 0.0
    return math.sqrt(_gap(x, zone.x_m) ** 2 + _gap(y, zone.y_m) ** 2 + above * above)


def smallest_clearance(zones: Sequence[Zone], point: Sequence[float]) -> tuple[float, str | None]:
    """The smallest raw distance (m, not less the margin) from `point` to any of `zones`, and that zone's name;
    (inf, None) without zones."""
    best, name = math.inf, None
    for zone in zones:
        distance = clearance(zone, point)
        if distance < best:
            best, name = distance, zone.name
    return best, name


def margin_violation(zones: Sequence[Zone], point: Sequence[float]) -> tuple[Zone, float] | None:
    """The first zone whose margin `point` lies within, with the clearance (m); None when clear of all."""
    for zone in zones:
        distance = clearance(zone, point)
        if distance < zone.margin_m:
            return zone, distance
    return None
