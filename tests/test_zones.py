"""No-go zones: the geometry, the config's `zones:` and `crane.suspension_height_m` checks (each error naming the
zone), the zone set (docs/ZONES.md)."""

import math
from pathlib import Path

import pytest

from cranegw.config import (
    Config,
    ConfigError,
    config_from_mapping,
    config_to_mapping,
    load_config,
    suspension_problem,
    with_overrides,
)
from cranegw.core.zones import (
    Zone,
    ZoneSet,
    clearance,
    config_zones,
    load_point,
    margin_violation,
    smallest_clearance,
    zone_from_dict,
)

ROOT = Path(__file__).resolve().parents[1]
BRIDGE = {"bridge": {"carriage_mass_kg": 20.0}}
BOX = Zone("box", (1.0, 2.0), (0.5, 1.5), 0.8, 0.05)
BAND = Zone("band", (3.0, 4.0), None, 1.0, 0.1)


# ---------------------------------------------------------------------------------------------- geometry

def test_the_load_hangs_below_the_suspension_point_displaced_by_its_swing():
    assert load_point((0.6,), 0.75, (0.0,), 2.0) == (0.6, 0.0, 1.25)
    x, y, z = load_point((0.6,), 1.0, (math.radians(30.0),), 2.0)
    assert (x, y, z) == pytest.approx((1.1, 0.0, 2.0 - math.sqrt(3) / 2))
    # two axes: (x + l·sin θx·cos θy, y + l·sin θy, H − l·cos θx·cos θy)
    tx, ty = 0.1, -0.2
    assert load_point((1.0, 2.0), 1.5, (tx, ty), 3.0) == pytest.approx(
        (1.0 + 1.5 * math.sin(tx) * math.cos(ty), 2.0 + 1.5 * math.sin(ty), 3.0 - 1.5 * math.cos(tx) * math.cos(ty)))
    # the rope length does not matter where it hangs plumb, only for its height
    assert load_point((0.3, 0.4), 0.5, (0.0, 0.0), 2.0) == (0.3, 0.4, 1.5)


def test_clearance_is_the_euclidean_distance_to_the_box_from_the_floor_to_its_top():
    assert clearance(BOX, (1.5, 1.0, 0.5)) == 0.0                          # inside
    assert clearance(BOX, (1.5, 1.0, 1.1)) == pytest.approx(0.3)           # above
    assert clearance(BOX, (0.7, 1.0, 0.2)) == pytest.approx(0.3)           # beside, below the top
    assert clearance(BOX, (0.7, 1.9, 1.2)) == pytest.approx(math.sqrt(0.09 + 0.16 + 0.16))   # off a corner
    assert clearance(BAND, (3.5, 123.0, 0.0)) == 0.0                       # no y_m: every y
    assert clearance(BAND, (4.5, -7.0, 1.0)) == pytest.approx(0.5)


def test_the_smallest_clearance_names_its_zone_and_a_margin_violation_its_zone():
    assert smallest_clearance([BOX, BAND], (2.6, 1.0, 0.0)) == (pytest.approx(0.4), "band")
    assert smallest_clearance([BOX, BAND], (2.2, 1.0, 0.0)) == (pytest.approx(0.2), "box")
    assert smallest_clearance([], (0.0, 0.0, 0.0)) == (math.inf, None)
    assert margin_violation([BOX, BAND], (2.96, 0.0, 0.5)) == (BAND, pytest.approx(0.04))
    assert margin_violation([BOX, BAND], (2.04, 1.0, 0.5)) == (BOX, pytest.approx(0.04))
    assert margin_violation([BOX, BAND], (2.06, 1.0, 0.5)) is None


# ---------------------------------------------------------------------------------------------- the zone set

def test_a_zone_from_its_dict_and_back():
    data = {"name": "press", "x_m": [0.2, 0.4], "y_m": [0.1, 0.3], "top_m": 0.9, "margin_m": 0.05}
    zone = zone_from_dict(data, False, ("trolley", "bridge"), 2.0)
    assert zone == Zone("press", (0.2, 0.4), (0.1, 0.3), 0.9, 0.05, fixed=False)
    assert zone.as_dict() == data
    one_axis = zone_from_dict({"name": "wall", "x_m": [1, 2], "top_m": 1, "margin_m": 0}, True, ("trolley",))
    assert one_axis.as_dict() == {"name": "wall", "x_m": [1.0, 2.0], "top_m": 1.0, "margin_m": 0.0}
    assert one_axis.y_m is None and one_axis.fixed


@pytest.mark.parametrize(("data", "axes", "expected"), [
    ({"name": "a", "x_m": [2, 1], "top_m": 1, "margin_m": 0.1}, ("trolley",), "zone 'a': x_m = [2.0, 1.0]: min 2 must "
                                                                               "be below max 1"),
    ({"name": "a", "x_m": [1, 2], "y_m": [0, 1], "top_m": 1, "margin_m": 0.1}, ("trolley",),
     "zone 'a': y_m: only on a two-axis crane"),
    ({"name": "a", "x_m": [1, 2], "y_m": [1, 1], "top_m": 1, "margin_m": 0.1}, ("trolley", "bridge"),
     "zone 'a': y_m = [1.0, 1.0]: min 1 must be below max 1"),
    ({"name": "a", "x_m": [1, 2], "top_m": 1, "margin_m": -0.1}, ("trolley",), "zone 'a'.margin_m = -0.1: must be ≥ 0"),
    ({"name": "a", "x_m": [1, 2], "top_m": 2.5, "margin_m": 0.1}, ("trolley",),
     "zone 'a': top_m = 2.5: above the rope's suspension point, crane.suspension_height_m = 2 m"),
    ({"name": "a", "x_m": [1, 2, 3], "top_m": 1, "margin_m": 0.1}, ("trolley",), "zone 'a': x_m = [1.0, 2.0, 3.0]: "
                                                                                  "must be [min, max]"),
    ({"name": "a", "x_m": [1, 2], "margin_m": 0.1}, ("trolley",), "zone 'a': top_m: a value is required"),
    ({"x_m": [1, 2], "top_m": 1, "margin_m": 0.1}, ("trolley",), "zone: name: a name is required"),
    ({"name": "a", "x_m": [1, 2], "top_m": 1, "margin_m": 0.1, "height": 3}, ("trolley",),
     "zone 'a'.height: unknown key"),
])
def test_a_bad_zone_is_refused_naming_it_and_the_problem(data, axes, expected):
    with pytest.raises(ValueError) as err:
        zone_from_dict(data, False, axes, 2.0)
    assert expected in str(err.value)


def test_the_zone_set_keeps_names_unique_and_fixed_zones_in_place():
    zones = ZoneSet([BOX])
    variable = Zone("pallet", (0.0, 0.5), None, 0.3, 0.05, fixed=False)
    zones.add(variable)
    assert zones.all() == (BOX, variable) and len(zones) == 2 and zones.get("pallet") is variable
    with pytest.raises(ValueError, match="zone 'box': the name is taken by a fixed zone"):
        zones.add(Zone("box", (5.0, 6.0), None, 0.3, 0.05, fixed=False))
    with pytest.raises(ValueError, match="zone 'box' is fixed"):
        zones.remove("box")
    with pytest.raises(KeyError, match="no zone 'nothing'"):
        zones.remove("nothing")
    assert zones.remove("pallet") is variable
    assert zones.all() == (BOX,)
    assert not ZoneSet([])


# ---------------------------------------------------------------------------------------------- the config

def _with_zones(zones, **sections):
    return config_from_mapping({"zones": zones, **sections})


def test_the_configs_zones_load_as_fixed_zones():
    cfg = _with_zones([{"name": "a", "x_m": [0.3, 0.5], "top_m": 0.7, "margin_m": 0.05},
                       {"name": "b", "x_m": [1.0, 1.2], "top_m": 0.9, "margin_m": 0.0}])
    assert config_zones(cfg) == (Zone("a", (0.3, 0.5), None, 0.7, 0.05), Zone("b", (1.0, 1.2), None, 0.9, 0.0))
    # the config round-trips through its mapping (the log's metadata, with_overrides)
    assert config_from_mapping(config_to_mapping(cfg)) == cfg
    assert with_overrides(cfg, planner={"kind": "zv"}).zones == cfg.zones
    assert Config().zones == () and Config().crane.suspension_height_m == 2.0


@pytest.mark.parametrize(("zones", "sections", "expected"), [
    ([{"name": "a", "x_m": [0, 1], "top_m": 1, "margin_m": 0}, {"name": "a", "x_m": [2, 3], "top_m": 1,
                                                                "margin_m": 0}],
     {}, "zones[1] 'a': the name 'a' is taken by an earlier zone"),
    ([{"name": "a", "x_m": [1, 0], "top_m": 1, "margin_m": 0}], {}, "zones[0] 'a': x_m = [1.0, 0.0]: min 1 must be "
                                                                   "below max 0"),
    ([{"name": "a", "x_m": [0, 1], "y_m": [0, 1], "top_m": 1, "margin_m": 0}], {},
     "zones[0] 'a': y_m: only on a two-axis crane"),
    ([{"name": "a", "x_m": [0, 1], "top_m": 2.1, "margin_m": 0}], {},
     "zones[0] 'a': top_m = 2.1: above the rope's suspension point, crane.suspension_height_m = 2 m"),
    ([{"name": "a", "x_m": [0, 1], "top_m": 1, "margin_m": -1}], {}, "zones[0] 'a'.margin_m = -1: must be ≥ 0"),
    ([{"name": "a", "x_m": [0, 1], "top_m": "high", "margin_m": 0}], {}, "zones[0] 'a'.top_m = 'high': must be a "
                                                                         "number"),
    ({"name": "a"}, {}, "zones: must be a list of entries"),
    (["a"], {}, "zones[0]: must be a mapping of keys"),
])
def test_a_bad_zones_entry_is_a_config_error_naming_the_zone(zones, sections, expected):
    with pytest.raises(ConfigError) as err:
        _with_zones(zones, **sections)
    assert expected in str(err.value)


def test_a_two_axis_crane_takes_zones_with_y_and_a_one_axis_crane_without():
    cfg = _with_zones([{"name": "a", "x_m": [0, 1], "y_m": [0.2, 0.4], "top_m": 1, "margin_m": 0}], axes=BRIDGE)
    assert config_zones(cfg)[0].y_m == (0.2, 0.4)


@pytest.mark.parametrize(("sections", "expected"), [
    ({"crane": {"rope_length_m": 2.0}}, "crane.suspension_height_m = 2: must exceed the longest rope "
                                        "(crane.rope_length_m, sim.rope_length_m) 2 m"),
    ({"hoist": {"drive": "velocity", "rope_length_max_m": 2.5}}, "crane.suspension_height_m = 2: must exceed the "
                                                                  "longest rope (hoist.rope_length_max_m"),
    ({"sim": {"rope_length_m": 2.2}}, "the longest rope (crane.rope_length_m, sim.rope_length_m) 2.2 m"),
])
def test_the_suspension_point_must_lie_above_the_longest_rope_of_a_crane_with_zones(sections, expected):
    assert not config_from_mapping(sections).zones          # no zones: no hook height is ever worked out
    zoned = {**sections, "zones": [{"name": "a", "x_m": [0.5, 0.6], "top_m": 0.1, "margin_m": 0.0}]}
    with pytest.raises(ConfigError) as err:
        config_from_mapping(zoned)
    assert expected in str(err.value)
    raised = {**zoned, "crane": {**sections.get("crane", {}), "suspension_height_m": 3.0}}
    assert config_from_mapping(raised).crane.suspension_height_m == 3.0
    assert suspension_problem(config_from_mapping(sections)) is not None   # what refuses a zone over the socket


@pytest.mark.parametrize("name", ["hoist.yaml", "industrial.yaml", "bridge-hoist.yaml"])
def test_the_shipped_cranes_with_a_hoist_have_two_zones_below_their_suspension_point(name):
    cfg = load_config(ROOT / "config" / name)
    zones = config_zones(cfg)
    assert len(zones) == 2 and len({z.name for z in zones}) == 2
    assert cfg.crane.suspension_height_m > cfg.hoist.rope_length_max_m
    # each zone can be passed over: its top plus margin below the hook at the shortest rope
    assert all(z.top_m + z.margin_m < cfg.crane.suspension_height_m - cfg.hoist.rope_length_min_m for z in zones)
    # and the load at the start (0 m, the configured rope) is clear of each
    start = load_point((0.0, 0.0), cfg.crane.rope_length_m, (), cfg.crane.suspension_height_m)
    assert margin_violation(zones, start) is None
