"""The crane in Foxglove's 3D panel: one `foxglove.SceneUpdate` message, built from plain values.

`scene_update` draws, in the crane's coordinates (x: the trolley axis, y: the bridge axis, z: the height above
the floor, m; docs/ZONES.md) and in one frame, `FRAME_ID`:
- the girder the trolley runs on (at the bridge's y on a two-axis crane: it is the bridge), and on a two-axis
  crane the two runways the bridge runs on, at the suspension height;
- the trolley, the rope from its suspension point to the load, and the load at the swung position
  (`cranegw.core.zones.load_point`), from the tick record's measured positions, rope length and swing angles;
- each zone as a translucent red box from the floor to its top, with its margin as a lighter box around it;
- the leg's planned path of the hook (a line strip) and the cycle's targets (spheres with their numbers).

Every message is the whole scene (so that a viewer that seeks shows all of it from the last message), with
stable entity ids; an entity that is no longer drawn (a zone removed, a path or cycle ended, a crane whose
position is unknown) is deleted by id in the next message. Entities have no lifetime: each stays until it
is replaced or deleted. Positions are rounded to `DECIMALS` (0.1 mm): the picture needs no more.

The daemon hands the log a `Scene` (the inputs, a tuple) and the log's writer makes the message of it
(`Scene.message`), as it makes the frames' of their rows: the tick pays for a tuple, not for the dicts.

The message is plain JSON values (the log's encoding); `SCENE_SCHEMA` is the subset of @foxglove/schemas'
`foxglove.SceneUpdate` that the messages use (the primitives they leave empty are declared as always
empty). The tests validate every message of a demo log against the official schema (devtools/js).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

from cranegw.config import Config, axis_limits, axis_names
from cranegw.core.zones import Zone, load_point

SCENE_TOPIC = "/scene"
FRAME_ID = "crane"
DECIMALS = 4
MATCHING_ID = 0          # foxglove.SceneEntityDeletionType
LINE_STRIP = 0           # foxglove.LineType

Point = tuple[float, float, float]
Color = tuple[float, float, float, float]

STEEL: Color = (0.35, 0.40, 0.48, 1.0)
TROLLEY: Color = (0.95, 0.65, 0.10, 1.0)
ROPE: Color = (0.10, 0.10, 0.10, 1.0)
LOAD: Color = (0.15, 0.45, 0.85, 1.0)
ZONE: Color = (0.90, 0.10, 0.10, 0.45)
MARGIN: Color = (1.00, 0.45, 0.45, 0.15)
PATH: Color = (0.10, 0.70, 0.30, 1.0)
TARGET: Color = (0.55, 0.20, 0.80, 0.9)
LABEL: Color = (0.05, 0.05, 0.05, 1.0)


@dataclass(frozen=True)
class CraneGeometry:
    """What the scene draws of the crane itself: the travel ranges (m) and the suspension height (m)."""

    x_range_m: tuple[float, float]
    y_range_m: tuple[float, float] | None      # None: a one-axis crane (y = 0)
    suspension_height_m: float

    @property
    def beam_m(self) -> float:
        """The drawn girder's depth: a fraction of the span, so that a lab crane and a bay crane look alike."""
        return 0.03 * (self.x_range_m[1] - self.x_range_m[0])

    def zone_y_m(self, zone: Zone) -> tuple[float, float]:
        """The y extent drawn of a zone (a zone without one covers every y: the bridge's range, or a slab
        of a fifth of the span around y = 0 on a one-axis crane)."""
        if zone.y_m is not None:
            return zone.y_m
        if self.y_range_m is not None:
            return self.y_range_m
        half = 0.1 * (self.x_range_m[1] - self.x_range_m[0])
        return -half, half


def crane_geometry(cfg: Config) -> CraneGeometry:
    """The crane of `cfg`: its axes' soft travel limits and its suspension height."""
    axes = axis_names(cfg)

    def travel(axis: str) -> tuple[float, float]:
        limits = axis_limits(cfg, axis)
        return limits.travel_min_m, limits.travel_max_m

    return CraneGeometry(travel(axes[0]), travel(axes[1]) if len(axes) > 1 else None,
                         cfg.crane.suspension_height_m)


@dataclass(frozen=True)
class CranePose:
    """The crane's measured state at one tick: positions (x, and y on two axes), rope length, swing angles."""

    positions_m: tuple[float, ...]
    rope_length_m: float
    swing_angles_rad: tuple[float, ...]


def _r(value: float) -> float:
    return round(value, DECIMALS)


def _vector(x: float, y: float, z: float) -> dict[str, float]:
    return {"x": _r(x), "y": _r(y), "z": _r(z)}


def _color(color: Color) -> dict[str, float]:
    return dict(zip("rgba", color, strict=True))


def _pose(point: Point) -> dict[str, Any]:
    return {"position": _vector(*point), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}


def _cube(center: Point, size: Point, color: Color) -> dict[str, Any]:
    return {"pose": _pose(center), "size": _vector(*size), "color": _color(color)}


def _box(lo: Point, hi: Point, color: Color) -> dict[str, Any]:
    return _cube(tuple((a + b) / 2 for a, b in zip(lo, hi, strict=True)),
                 tuple(b - a for a, b in zip(lo, hi, strict=True)), color)


def _line(points: Sequence[Point], thickness_m: float, color: Color) -> dict[str, Any]:
    return {"type": LINE_STRIP, "pose": _pose((0.0, 0.0, 0.0)), "thickness": _r(thickness_m),
            "scale_invariant": False, "points": [_vector(*p) for p in points], "color": _color(color),
            "colors": [], "indices": []}


def _text(at: Point, text: str) -> dict[str, Any]:
    return {"pose": _pose(at), "billboard": True, "font_size": 14.0, "scale_invariant": True,
            "color": _color(LABEL), "text": text}


def _time(ns: int) -> dict[str, int]:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _entity(time_ns: int, entity_id: str, *, cubes: Sequence[dict] = (), spheres: Sequence[dict] = (),
            lines: Sequence[dict] = (), texts: Sequence[dict] = (),
            metadata: Sequence[tuple[str, str]] = ()) -> dict[str, Any]:
    return {"timestamp": _time(time_ns), "frame_id": FRAME_ID, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": True, "metadata": [{"key": k, "value": v} for k, v in metadata],
            "arrows": [], "cubes": list(cubes), "spheres": list(spheres), "cylinders": [], "lines": list(lines),
            "triangles": [], "texts": list(texts), "models": []}


def _crane(time_ns: int, crane: CraneGeometry, pose: CranePose) -> list[dict[str, Any]]:
    b, h = crane.beam_m, crane.suspension_height_m
    (x0, x1), x = crane.x_range_m, pose.positions_m[0]
    y = pose.positions_m[1] if crane.y_range_m is not None else 0.0
    entities = [_entity(time_ns, "girder", cubes=[_box((x0 - b, y - b / 2, h), (x1 + b, y + b / 2, h + b), STEEL)])]
    if crane.y_range_m is not None:
        y0, y1 = crane.y_range_m
        entities.append(_entity(time_ns, "runways", cubes=[
            _box((end - b / 2, y0 - b, h - b), (end + b / 2, y1 + b, h), STEEL) for end in (x0 - b / 2, x1 + b / 2)]))
    suspension = (x, y, h)
    load = load_point(pose.positions_m, pose.rope_length_m, pose.swing_angles_rad, h)
    entities += [
        _entity(time_ns, "trolley", cubes=[_cube((x, y, h + b / 2), (1.6 * b, 1.6 * b, 1.4 * b), TROLLEY)]),
        _entity(time_ns, "rope", lines=[_line([suspension, load], b / 6, ROPE)]),
        _entity(time_ns, "load", cubes=[_cube(load, (1.2 * b, 1.2 * b, 1.2 * b), LOAD)]),
    ]
    return entities


def _zone(time_ns: int, crane: CraneGeometry, zone: Zone) -> dict[str, Any]:
    (x0, x1), (y0, y1), m = zone.x_m, crane.zone_y_m(zone), zone.margin_m
    kind = "fixed" if zone.fixed else "variable"
    return _entity(time_ns, f"zone/{zone.name}",
                   cubes=[_box((x0, y0, 0.0), (x1, y1, zone.top_m), ZONE),
                          _box((x0 - m, y0 - m, 0.0), (x1 + m, y1 + m, zone.top_m + m), MARGIN)],
                   texts=[_text(((x0 + x1) / 2, (y0 + y1) / 2, zone.top_m + m), f"{zone.name} ({kind})")],
                   metadata=[("top_m", f"{zone.top_m:g}"), ("margin_m", f"{zone.margin_m:g}"), ("kind", kind)])


def scene_update(time_ns: int, crane: CraneGeometry, pose: CranePose | None, zones: Sequence[Zone] = (),
                 path: Sequence[Point] = (), targets: Sequence[Point] = (),
                 shown: frozenset[str] = frozenset()) -> dict[str, Any]:
    """The `foxglove.SceneUpdate` of the scene at `time_ns` (the message's log time): the crane at `pose`
    (none of it while its pose is unknown), the `zones`, the planned `path` of the hook and
    the cycle's `targets` (x, y, z, m). `shown`: the ids the last message drew; those not drawn now are
    deleted."""
    b = crane.beam_m
    entities = _crane(time_ns, crane, pose) if pose is not None else []
    entities += [_zone(time_ns, crane, zone) for zone in zones]
    if len(path) > 1:
        entities.append(_entity(time_ns, "path", lines=[_line(path, b / 4, PATH)]))
    if targets:
        entities.append(_entity(time_ns, "targets",
                                spheres=[_cube(p, (1.5 * b, 1.5 * b, 1.5 * b), TARGET) for p in targets],
                                texts=[_text((p[0], p[1], p[2] + 1.5 * b), str(n)) for n, p in
                                       enumerate(targets, 1)]))
    drawn = drawn_ids(crane, pose, zones, path, targets)
    return {"deletions": [{"timestamp": _time(time_ns), "type": MATCHING_ID, "id": entity_id}
                          for entity_id in sorted(shown - drawn)],
            "entities": entities}


def drawn_ids(crane: CraneGeometry, pose: CranePose | None, zones: Sequence[Zone], path: Sequence[Point],
              targets: Sequence[Point]) -> frozenset[str]:
    """The ids of the entities `scene_update` draws of these values (the next message's `shown`)."""
    ids = {f"zone/{zone.name}" for zone in zones}
    if pose is not None:
        ids |= {"girder", "trolley", "rope", "load", *(("runways",) if crane.y_range_m is not None else ())}
    if len(path) > 1:
        ids.add("path")
    if targets:
        ids.add("targets")
    return frozenset(ids)


class Scene(NamedTuple):
    """The values of one scene message (`scene_update`'s arguments), made the message by the log's writer."""

    time_ns: int
    crane: CraneGeometry
    pose: CranePose | None
    zones: tuple[Zone, ...]
    path: tuple[Point, ...]
    targets: tuple[Point, ...]
    shown: frozenset[str]

    def message(self) -> dict[str, Any]:
        return scene_update(*self)

    def ids(self) -> frozenset[str]:
        """The ids its message draws."""
        return drawn_ids(self.crane, self.pose, self.zones, self.path, self.targets)


# ------------------------------------------------------------------------------------------------ the schema

def _object(title: str, doc: str, properties: dict[str, Any]) -> dict[str, Any]:
    return {"title": title, "description": doc, "type": "object", "properties": properties,
            "required": list(properties)}


def _numbers(title: str, doc: str, names: str) -> dict[str, Any]:
    return _object(title, doc, {name: {"type": "number"} for name in names})


def _array(items: dict[str, Any], doc: str) -> dict[str, Any]:
    return {"type": "array", "items": items, "description": doc}


_TIME = {"type": "object", "title": "time", "properties": {"sec": {"type": "integer", "minimum": 0},
                                                           "nsec": {"type": "integer", "minimum": 0,
                                                                    "maximum": 999_999_999}}}
_DURATION = {"type": "object", "title": "duration", "properties": {"sec": {"type": "integer"},
                                                                   "nsec": {"type": "integer", "minimum": 0,
                                                                            "maximum": 999_999_999}}}
_VECTOR = _numbers("foxglove.Vector3", "x, y, z, m", "xyz")
_POINT = _numbers("foxglove.Point3", "a point, m", "xyz")
_COLOR = _numbers("foxglove.Color", "r, g, b, a in 0 … 1", "rgba")
_POSE = _object("foxglove.Pose", "position, and orientation (identity: every box is axis-aligned)",
                {"position": _VECTOR, "orientation": _numbers("foxglove.Quaternion", "x, y, z, w", "xyzw")})


def _solid(title: str, doc: str) -> dict[str, Any]:
    return _object(title, doc, {"pose": _POSE, "size": _VECTOR, "color": _COLOR})


_UNUSED = {"type": "array", "items": {"type": "object", "properties": {}}, "maxItems": 0,
           "description": "not drawn (always empty)"}
SCENE_SCHEMA: dict[str, Any] = _object("foxglove.SceneUpdate", "the crane, its zones, the planned path and the "
                                       "cycle's targets (the part of foxglove.SceneUpdate cranegw draws)", {
    "deletions": _array(_object("foxglove.SceneEntityDeletion", "an entity no longer drawn", {
        "timestamp": _TIME,
        "type": {"title": "foxglove.SceneEntityDeletionType", "description": "MATCHING_ID: the entity of `id`",
                 "oneOf": [{"title": "MATCHING_ID", "const": MATCHING_ID}, {"title": "ALL", "const": 1}]},
        "id": {"type": "string"}}), "entities the last message drew and this one does not"),
    "entities": _array(_object("foxglove.SceneEntity", "one part of the scene, in the frame `crane`", {
        "timestamp": _TIME,
        "frame_id": {"type": "string", "description": f"always {FRAME_ID!r}"},
        "id": {"type": "string", "description": "girder, runways, trolley, rope, load, zone/NAME, path, targets"},
        "lifetime": {**_DURATION, "description": "0: until replaced or deleted"},
        "frame_locked": {"type": "boolean"},
        "metadata": _array(_object("foxglove.KeyValuePair", "a zone's top, margin and kind",
                                   {"key": {"type": "string"}, "value": {"type": "string"}}), "details"),
        "arrows": _UNUSED,
        "cubes": _array(_solid("foxglove.CubePrimitive", "a box"), "girders, trolley, load, zones and margins"),
        "spheres": _array(_solid("foxglove.SpherePrimitive", "a ball"), "the cycle's targets"),
        "cylinders": _UNUSED,
        "lines": _array(_object("foxglove.LinePrimitive", "a line strip", {
            "type": {"title": "foxglove.LineType", "description": "LINE_STRIP",
                     "oneOf": [{"title": "LINE_STRIP", "const": LINE_STRIP}, {"title": "LINE_LOOP", "const": 1},
                               {"title": "LINE_LIST", "const": 2}]},
            "pose": _POSE, "thickness": {"type": "number", "minimum": 0, "description": "m"},
            "scale_invariant": {"type": "boolean"}, "points": _array(_POINT, "the strip's points"),
            "color": _COLOR, "colors": _array(_COLOR, "unused (empty)"),
            "indices": _array({"type": "integer", "minimum": 0}, "unused (empty)")}), "the rope, the planned path"),
        "triangles": _UNUSED,
        "texts": _array(_object("foxglove.TextPrimitive", "a label", {
            "pose": _POSE, "billboard": {"type": "boolean"}, "font_size": {"type": "number", "description": "px"},
            "scale_invariant": {"type": "boolean"}, "color": _COLOR, "text": {"type": "string"}}),
            "the zones' names, the targets' numbers"),
        "models": _UNUSED}), "the scene's entities, each replacing the one of its id"),
})
