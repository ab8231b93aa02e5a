"""Manual mode's soft approach to no-go zones (issue 26): the reference brakes so that the load stops at a
zone's margin, on the reference alone and on the simulated crane through the gateway."""

from __future__ import annotations

from pathlib import Path

import pytest

from cranegw.config import load_config, with_overrides
from cranegw.core.manual import SpeedProfile, SpeedReference, approach_holds
from cranegw.core.scurve import SCurve
from cranegw.core.zones import Zone, load_point, smallest_clearance
from devtools.harness import RecordingRig

ROOT = Path(__file__).resolve().parents[1]

CURVE = SCurve(1.2, 0.48, 3.5)
H = 0.005
HEIGHT_M = 2.0           # the rope's suspension point above the floor
ROOM_M = 0.03            # the load's room on either side of its axis position (swing allowance)
TRAVEL = SpeedProfile(0.3, 0.5, 2.0, -1.0, 5.0)
ROPE = SpeedProfile(0.2, 0.4, 2.0, 0.3, 1.9)


def _box(zone: Zone, axes: int) -> list[tuple[float, float]]:
    m = zone.margin_m
    box = [(zone.x_m[0] - m, zone.x_m[1] + m)]
    if axes > 1:
        box.append((zone.y_m[0] - m, zone.y_m[1] + m) if zone.y_m else (-1e9, 1e9))
    return [*box, (-1e9, zone.top_m + m)]


def _outside(zone: Zone, positions: tuple[float, ...], rope_m: float) -> bool:
    """The load's box (each axis ± the room, the hook at H − l) is outside the zone grown by its margin, in at
    least one direction (touching is outside)."""
    spans = [(x - ROOM_M, x + ROOM_M) for x in positions] + [(HEIGHT_M - rope_m,) * 2]
    return any(hi <= lo_z + 1e-12 or lo >= hi_z - 1e-12
               for (lo, hi), (lo_z, hi_z) in zip(spans, _box(zone, len(positions)), strict=True))


def _drive(zones, start, rope_m, demand_at, seconds):
    """The travel and rope references ticked every 5 ms under the soft approach: per tick (t, positions, rope,
    holds)."""
    n = len(start)
    ref = SpeedReference(CURVE, [TRAVEL] * n, H, 0.0, [(x, 0.0, 0.0) for x in start])
    rope = SpeedReference(CURVE, [ROPE], H, 0.0, [(rope_m, 0.0, 0.0)])
    out = []
    for k in range(round(seconds / H)):
        t = k * H
        speeds, rope_speed = demand_at(t)
        holds = approach_holds(zones, ref.reach(t, speeds), rope.reach(t, [rope_speed])[0], [ROOM_M] * n, HEIGHT_M)
        ref.follow(t, speeds, holds.axes)
        rope.follow(t, [rope_speed], (holds.rope,))
        out.append((t, tuple(x for x, _, _ in ref.sample(t)), rope.sample(t)[0][0], holds))
    return ref, rope, out


PRESS = Zone("press", (1.0, 1.5), None, 0.5, 0.05)


def test_a_zone_above_the_load_is_a_wall_the_reference_stops_at_with_the_room_and_margin():
    ref, _, run = _drive([PRESS], (0.0,), 1.8, lambda t: ([0.3], 0.0), 10.0)
    wall = PRESS.x_m[0] - PRESS.margin_m - ROOM_M
    assert all(_outside(PRESS, x, rope) for _, x, rope, _ in run)
    assert ref.at_rest() or ref.sample(10.0)[0][1] == 0.0
    assert run[-1][1][0] == pytest.approx(wall, abs=0.01)      # it got there, up to a small creep
    assert any(holds.zones[0] is PRESS for *_, holds in run)
    # away from the wall it follows at once
    ref.follow(10.0, [-0.3])
    assert ref.sample(10.5)[0][1] < 0.0


def test_a_zone_below_the_load_is_passed_over_and_lowering_onto_it_stops_at_its_top_and_margin():
    # the load at z = 2 − 1.2 = 0.8 m, above the press's 0.55 m: the trolley passes over it
    _, _, run = _drive([PRESS], (0.0,), 1.2, lambda t: ([0.3] if t < 6.0 else [0.0], 0.0), 8.0)
    assert max(x[0] for _, x, _, _ in run) > PRESS.x_m[1]
    # over the press, lowering stops the hook at its top + margin
    _, rope, run = _drive([PRESS], (1.25,), 1.2, lambda t: ([0.0], 0.2), 8.0)
    assert all(_outside(PRESS, x, r) for _, x, r, _ in run)
    assert HEIGHT_M - run[-1][2] == pytest.approx(PRESS.top_m + PRESS.margin_m, abs=0.01)
    assert rope.at_rest() and run[-1][3].zones[-1] is PRESS
    # lifting is always allowed
    rope.follow(8.0, [-0.2])
    assert rope.sample(8.5)[0][1] < 0.0


def test_lowering_while_travelling_towards_a_zone_never_brings_the_load_into_its_margin():
    # diagonal in x and z: the load starts above the zone's top + margin and goes down while it approaches
    # (slowly, it is over the press before it is low enough to hit it: the rope stops above it and it passes)
    for rope_speed, passes in ((0.05, True), (0.1, True), (0.2, False)):
        _, _, run = _drive([PRESS], (0.0,), 1.0, lambda t, s=rope_speed: ([0.3], s), 12.0)
        assert all(_outside(PRESS, x, rope) for _, x, rope, _ in run), rope_speed
        assert (run[-1][1][0] > PRESS.x_m[1]) is passes, rope_speed


@pytest.mark.parametrize("direction", [(1.0, 1.0), (1.0, 0.4), (0.3, 1.0)])
def test_two_axes_into_a_corner_stop_outside_and_can_slide_along_a_wall(direction):
    pillar = Zone("pillar", (1.0, 1.4), (1.0, 1.4), 1.9, 0.05)
    _, _, run = _drive([pillar], (0.0, 0.0), 1.5, lambda t: ([0.3 * d for d in direction], 0.0), 15.0)
    assert all(_outside(pillar, x, rope) for _, x, rope, _ in run)
    # along the wall: x stands at the wall, y runs past the pillar
    _, _, run = _drive([pillar], (1.0 - 0.05 - ROOM_M - 0.001, 0.0), 1.5, lambda t: ([0.3, 0.3], 0.0), 10.0)
    assert all(_outside(pillar, x, rope) for _, x, rope, _ in run)
    assert run[-1][1][1] > 2.0


def test_a_load_inside_the_margin_may_only_be_driven_out():
    # standing inside the press's margin (a zone added there): towards the middle and down are braked
    for demand, rope_speed, moves in (([0.3], 0.0, False), ([-0.3], 0.0, True), ([0.0], 0.2, False),
                                      ([0.0], -0.2, True)):
        _, _, run = _drive([PRESS], (0.97,), 1.8, lambda t, d=demand, r=rope_speed: (d, r), 1.0)
        moved = abs(run[-1][1][0] - 0.97) > 1e-3 or abs(run[-1][2] - 1.8) > 1e-3
        assert moved is moves, (demand, rope_speed)


def test_without_zones_the_holds_are_none():
    ref = SpeedReference(CURVE, [TRAVEL], H, 0.0, [(0.0, 0.0, 0.0)])
    rope = SpeedReference(CURVE, [ROPE], H, 0.0, [(1.0, 0.0, 0.0)])
    holds = approach_holds([], ref.reach(0.0, [0.3]), rope.reach(0.0, [0.0])[0], [ROOM_M], HEIGHT_M)
    assert holds.axes == (0,) and holds.rope == 0 and holds.zones == (None, None)


# ---- through the gateway, on the simulated crane -------------------------------------------------------------

def _load_clearances(rig: RecordingRig) -> list[tuple[float, float, str | None]]:
    """Per tick: the time, the simulated load's smallest distance to a zone (swing included) and its zone."""
    out = []
    height = rig.cfg.crane.suspension_height_m
    zones = rig.gw.zones.all()

    def measure(_record) -> None:
        model = rig.drive.model
        states = model.axis_states()
        point = load_point([s[0] for s in states], model.rope_length, [s[2] for s in states], height)
        out.append((rig.t, *smallest_clearance(zones, point)))
    rig.on_tick.append(measure)
    return out


def test_a_jog_towards_a_zone_stops_the_simulated_load_outside_its_margin_and_logs_the_approach():
    # config/hoist.yaml with the hook low (rope 1.4 m: 0.6 m above the floor), below the fixture's top + margin
    cfg = with_overrides(load_config(ROOT / "config/hoist.yaml"), crane={"rope_length_m": 1.4})
    fixture = next(z for z in cfg.zones if z.name == "fixture")
    rig = RecordingRig(cfg)
    clearances = _load_clearances(rig)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    for _ in range(60):                              # full deflection towards the fixture for 6 s
        assert rig.request("jog", 1.0)["ok"]
        rig.run(0.1)
    held = [e for e in rig.events if e.kind == "approach"]
    assert len(held) == 1 and held[0].data == {"axis": "trolley", "zone": "fixture", "held": True}
    assert rig.request("status")["manual"]["approach"] == {"trolley": "fixture"}
    assert rig.run_until(lambda: rig.gw.state.value == "HOLDING", 10.0)
    closest, zone = min(c[1:] for c in clearances)
    assert zone == "fixture" and closest >= fixture.margin_m
    # it stopped at the wall, not far short of it: the swing allowance and the soft limits' margin
    room = 2.0 * 1.4 * cfg.manual.accel_m_s2 / cfg.crane.gravity_m_s2 + cfg.manual.limit_margin_m
    final = rig.records[-1]["trolley_position_m"]
    assert fixture.x_m[0] - fixture.margin_m - room - 0.02 < final < fixture.x_m[0] - fixture.margin_m - room + 0.01
    ended = [e for e in rig.events if e.kind == "approach"][1:]
    assert len(ended) == 1 and ended[0].data["held"] is False
    # driving away is followed at once
    assert rig.request("jog", -1.0)["ok"]
    rig.run(0.25)
    assert rig.records[-1]["reference_velocity_m_s"] < -0.05


def test_lowering_onto_a_zone_stops_the_simulated_load_at_its_top_and_margin():
    cfg = load_config(ROOT / "config/hoist.yaml")
    rig = RecordingRig(cfg)
    clearances = _load_clearances(rig)
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    assert rig.request("move", {"trolley": 1.125})["ok"]           # over the rack, the hook at 1.25 m
    assert rig.run_until(lambda: rig.gw.state.value == "HOLDING", 20.0)
    for _ in range(60):                                            # lower at full speed for 6 s
        assert rig.request("jog", {"trolley": 0.0, "hoist": 1.0})["ok"]
        rig.run(0.1)
    assert rig.run_until(lambda: rig.gw.state.value == "HOLDING", 10.0)
    rack = next(z for z in cfg.zones if z.name == "rack")
    hook = cfg.crane.suspension_height_m - rig.records[-1]["rope_length_m"]
    assert rack.top_m + rack.margin_m - 1e-3 <= hook < rack.top_m + rack.margin_m + 0.01   # the encoder: 0.1 mm
    assert min(c[1] for c in clearances if c[2] == "rack") >= rack.margin_m
    assert next(e.data for e in rig.events if e.kind == "approach") == {"axis": "hoist", "zone": "rack", "held": True}
