"""The combined trolley-and-hoist path over no-go zones: the plan (refusals naming the zone, the lift, the travel's
delay, the lowering's start, the planned hook path clear of every zone), and the gateway running it in lockstep
with the simulated load's clearance measured (docs/ZONES.md)."""

import math
import random
import subprocess
from pathlib import Path

import pytest

from cranegw.cli.exitcodes import ExitCode
from cranegw.config import load_config, with_overrides
from cranegw.core.hoist import move_time_s
from cranegw.core.path import SWING_FACTOR, UNDAMPED_SWING_FACTOR, PathRefused, PathSetup, peak_acceleration, plan_leg
from cranegw.core.scurve import reference_curve
from cranegw.core.zones import Zone, clearance, config_zones, load_point
from cranegw.gateway import GatewayState
from devtools.harness import CoreRig

ROOT = Path(__file__).resolve().parents[1]
CRANEGW = str(ROOT / ".venv/bin/cranegw")
HOIST = load_config(ROOT / "config/hoist.yaml")            # H = 2 m, rope 0.3–1.5 m, zones fixture and rack
BRIDGE_HOIST = load_config(ROOT / "config/bridge-hoist.yaml")
INDUSTRIAL = load_config(ROOT / "config/industrial.yaml")   # H = 24 m, rope 2–20 m, machine-row and coil-stack
PAPER = load_config(ROOT / "config/paper.yaml")            # a fixed 0.75 m rope
LAB = PathSetup.of(HOIST, reference_curve(HOIST.planner.reference))
ZONES = config_zones(HOIST)


def _clear_everywhere(plan, zones, step_s=0.01):
    """The smallest (clearance − margin) of the planned hook path over every zone, m."""
    return min(clearance(zone, point) - zone.margin_m for point in plan.points(step_s) for zone in zones)


# ---------------------------------------------------------------------------------------------- refusals

@pytest.mark.parametrize(("start", "targets", "rope0", "rope1", "zone", "words"), [
    ((0.0,), (0.4,), 0.75, 1.5, "fixture", "the target 0.4 m with the rope at 1.5 m puts the load inside zone "
                                           "'fixture'"),
    ((0.42,), (1.5,), 1.4, 1.0, "fixture", "the start 0.42 m with the rope at 1.4 m puts the load inside zone "
                                           "'fixture'"),
    ((0.0,), (0.53,), 0.75, 1.3, "fixture", "(clearance 0.030 m < margin 0.05 m)"),
])
def test_a_start_or_target_within_a_zones_margin_is_refused_naming_the_zone(start, targets, rope0, rope1, zone,
                                                                             words):
    with pytest.raises(PathRefused) as err:
        plan_leg(LAB, ZONES, start, targets, rope0, rope1)
    assert err.value.zone == zone and words in str(err.value)


def test_a_zone_no_lift_within_the_hoist_can_clear_is_refused_naming_it():
    tower = Zone("tower", (0.8, 0.9), None, 1.65, 0.05)      # needs the rope shorter than 0.3 m, the hoist's shortest
    with pytest.raises(PathRefused) as err:
        plan_leg(LAB, (*ZONES, tower), (0.0,), (1.5,), 0.75)
    assert err.value.zone == "tower"
    assert "zone 'tower' (top 1.65 m + margin 0.05 m) under the path: passing over it needs the rope shorter " \
           "than 0.3 m, and the hoist's shortest rope is 0.3 m" in str(err.value)
    # low enough: planned, lifting 5 mm above what it needs, or to the hoist's shortest rope
    lower = Zone("tower", (0.8, 0.9), None, 1.64, 0.05)
    plan = plan_leg(LAB, (*ZONES, lower), (0.0,), (1.5,), 0.75)
    assert plan.rope_travel_m == pytest.approx(0.305) and _clear_everywhere(plan, (*ZONES, lower)) >= 0.0
    lowest = Zone("tower", (0.8, 0.9), None, 1.6475, 0.05)   # 2.5 mm to spare above the hoist's shortest rope
    assert plan_leg(LAB, (lowest,), (0.0,), (1.5,), 0.75).rope_travel_m == pytest.approx(0.3)


def test_a_fixed_rope_passes_a_zone_only_above_it():
    setup = PathSetup.of(PAPER, reference_curve(PAPER.planner.reference))     # hook at 2 − 0.75 = 1.25 m
    low, high = Zone("low", (0.2, 0.3), None, 1.15, 0.05), Zone("high", (0.2, 0.3), None, 1.25, 0.05)
    plan = plan_leg(setup, (low,), (0.0,), (0.6,), 0.75)
    # crossed, but nothing waits for it: an ordinary move
    assert plan.zones_crossed == ("low",) and not plan.phased
    assert plan.travel_delay_s == 0.0 and plan.lower_start_s is None
    with pytest.raises(PathRefused) as err:
        plan_leg(setup, (high,), (0.0,), (0.6,), 0.75)
    assert err.value.zone == "high" and "the load on its fixed 0.75 m rope hangs at 1.25 m, below 1.3 m, and this " \
                                        "crane has no hoist to lift it" in str(err.value)


def test_a_forced_travel_rope_must_clear_the_zones_itself():
    with pytest.raises(PathRefused) as err:
        plan_leg(LAB, ZONES, (0.0,), (1.5,), 0.75, 1.2, rope_travel_m=1.1)     # rack needs ≤ 1.05 m
    assert err.value.zone == "rack" and "the rope at 1.1 m during the travel leaves the hook at 0.9 m, below 0.95 m " \
                                        "(the rope must be at most 1.05 m)" in str(err.value)
    plan = plan_leg(LAB, ZONES, (0.0,), (1.5,), 0.75, 1.2, rope_travel_m=0.9)
    assert plan.rope_travel_m == 0.9 and plan.lower_start_s is not None
    assert _clear_everywhere(plan, ZONES) >= 0.0


# ---------------------------------------------------------------------------------------------- the plan

def test_a_leg_under_no_zone_is_an_ordinary_move():
    plan = plan_leg(LAB, ZONES, (0.0,), (0.2,), 1.4, 1.0)         # stops short of the fixture
    assert not plan.phased and plan.zones_crossed == ()
    assert plan.travel_delay_s == 0.0 and plan.lower_start_s is None and plan.rope_travel_m == 1.0
    assert not plan_leg(LAB, (), (0.0,), (1.5,), 1.4).phased


def test_a_leg_over_the_zones_lifts_just_enough_and_lowers_after_the_last():
    plan = plan_leg(LAB, ZONES, (0.0,), (1.5,), 1.4, 1.4)
    assert plan.zones_crossed == ("fixture", "rack")
    # the rack needs the hook above 0.9 + 0.05 m: the rope at 2 − 0.95 = 1.05 m, less the 5 mm spare
    assert plan.rope_travel_m == pytest.approx(1.045)
    assert plan.lower_start_s is not None and plan.lower_start_s > plan.travel_delay_s
    assert plan.lower_after_m == pytest.approx(1.2 + 0.05 + plan.swing_allowance_m)
    assert _clear_everywhere(plan, ZONES) >= 0.0
    # the allowance: 2·l·a/g for the longest rope and the leg's peak planned acceleration
    a = peak_acceleration(LAB.travel_curve, 1.5)
    assert plan.swing_allowance_m == pytest.approx(SWING_FACTOR * 1.4 * a / HOIST.crane.gravity_m_s2)
    assert 0.7 < a < HOIST.planner.reference.k1_per_s ** 2 / (2 * HOIST.planner.reference.k2_per_m)
    assert plan.as_dict()["lift_height_m"] == pytest.approx(2.0 - 1.045)


def test_the_travel_waits_for_the_lift_where_the_load_starts_beside_a_zone():
    near = Zone("near", (0.1, 0.3), None, 0.8, 0.05)          # the hook at 0.6 m, 10 cm beside it
    plan = plan_leg(LAB, (near,), (0.0,), (0.6,), 1.4, 1.4)
    at = plan.sampler()
    assert plan.travel_delay_s > 0.5
    # the load is already within the inflated footprint: it leaves the start only once lifted above 0.85 m
    positions, rope = at(plan.travel_delay_s)
    assert positions == (0.0,) and 2.0 - rope >= 0.85 - 1e-9
    assert at(plan.travel_delay_s - 0.05)[0] == (0.0,)
    assert at(plan.travel_delay_s + 0.5)[0][0] > 0.0
    assert _clear_everywhere(plan, (near,)) >= 0.0


def test_the_lowering_arrives_with_the_travel_where_no_zone_holds_it_back():
    plan = plan_leg(LAB, ZONES, (0.0,), (1.9,), 0.75, 1.45)   # the hook starts high (1.25 m), ends low (0.55 m)
    assert plan.rope_travel_m == 0.75                          # no lift: the hook passes above both already
    travel_end = plan.travel_delay_s + move_time_s(LAB.travel_curve, 1.9)
    lowering = move_time_s(LAB.hoist_curve, 1.45 - 0.75)
    # the rope's move ends with the travel unless the rack's footprint holds it back
    held = plan.lower_start_s > travel_end - lowering + 1e-9
    at = plan.sampler()
    along = at(plan.lower_start_s)[0][0]
    assert along >= plan.lower_after_m - 1e-9
    if not held:
        assert plan.duration_s == pytest.approx(travel_end)
    assert _clear_everywhere(plan, ZONES) >= 0.0


def test_lowering_beside_a_zone_at_the_target_leaves_the_swing_room_or_is_refused():
    wall = Zone("wall", (1.6, 1.7), None, 1.0, 0.05)
    plan = plan_leg(LAB, (wall,), (0.0,), (1.45,), 0.75, 1.4)    # the hook ends at 0.6 m, 0.15 m beside the wall
    assert plan.lower_room_m == pytest.approx(0.15 - 0.05)
    assert plan.lower_after_m == pytest.approx(1.45)              # the lowering waits for the travel's end
    with pytest.raises(PathRefused) as err:                       # 1 cm of room: less than 1.4·sin(0.5°) = 1.2 cm
        plan_leg(LAB, (wall,), (0.0,), (1.54,), 0.75, 1.4)
    assert err.value.zone == "wall" and "the target 1.54 m lies 0.060 m beside zone 'wall': too close to lower the " \
                                        "load there (margin 0.05 m, and a settled load on 1.4 m of rope may still " \
                                        "swing 0.012 m)" in str(err.value)
    assert plan_leg(LAB, (wall,), (0.0,), (1.54,), 0.75, 0.9).lower_room_m is None   # not lowered below its top


def test_two_axes_cross_a_zone_only_where_their_line_passes_it():
    setup = PathSetup.of(BRIDGE_HOIST, reference_curve(BRIDGE_HOIST.planner.reference))
    zones = config_zones(BRIDGE_HOIST)      # fixture: y 0.2–0.6, rack: y 0.5–1.2
    beside = plan_leg(setup, zones, (0.0, 1.6), (1.8, 1.6), 1.4, 1.4)   # along y = 1.6, beyond both in y
    assert not beside.phased
    over = plan_leg(setup, zones, (0.0, 0.0), (1.6, 1.0), 1.4, 1.4)
    assert set(over.zones_crossed) == {"fixture", "rack"}
    assert _clear_everywhere(over, zones) >= 0.0
    assert over.points(0.5)[0] == pytest.approx((0.0, 0.0, 0.6))
    assert over.points(0.5)[-1] == pytest.approx((1.6, 1.0, 0.6), abs=1e-4)


def test_the_bare_reference_has_the_larger_swing_allowance():
    bare = PathSetup.of(HOIST, LAB.travel_curve, "reference")
    assert bare.swing_factor == UNDAMPED_SWING_FACTOR and LAB.swing_factor == SWING_FACTOR
    plan = plan_leg(bare, ZONES, (0.0,), (1.5,), 1.4, 1.4)
    assert plan.swing_allowance_m == pytest.approx(plan_leg(LAB, ZONES, (0.0,), (1.5,), 1.4, 1.4).swing_allowance_m
                                                   * UNDAMPED_SWING_FACTOR / SWING_FACTOR)


def test_random_legs_are_planned_clear_of_every_zone_or_refused():
    rng = random.Random(26)
    planned = refused = 0
    for _ in range(150):
        zones = [Zone(f"z{i}", (x, x + rng.uniform(0.05, 0.3)), None, rng.uniform(0.2, 1.5), rng.uniform(0.0, 0.1))
                 for i, x in enumerate(rng.uniform(0.1, 1.6) for _ in range(rng.randint(1, 3)))]
        start, target = rng.uniform(-0.1, 2.0), rng.uniform(-0.1, 2.0)
        rope0, rope1 = rng.uniform(0.3, 1.5), rng.uniform(0.3, 1.5)
        try:
            plan = plan_leg(LAB, zones, (start,), (target,), rope0, rope1)
        except PathRefused as exc:
            assert exc.zone in {z.name for z in zones}
            refused += 1
            continue
        planned += 1
        assert _clear_everywhere(plan, zones, 0.02) >= -1e-9
    assert planned > 30 and refused > 10


# ---------------------------------------------------------------------------------------------- the gateway

def _rig(cfg, rope_m):
    rig = CoreRig(with_overrides(cfg, crane={"rope_length_m": rope_m}))
    rig.run(0.05)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    return rig


def _load(rig):
    model = rig.drive.model
    if hasattr(model, "positions"):
        return load_point(model.positions, model.rope_length, model.swing_angles, rig.cfg.crane.suspension_height_m)
    return load_point((model.trolley_position,), model.rope_length, (model.swing_angle,),
                      rig.cfg.crane.suspension_height_m)


def _run_leg(rig, target, max_s=90.0):
    """Run the leg to its end; the smallest (clearance − margin) of the simulated load, the ropes seen."""
    events = []
    rig.on_event.append(events.append)
    reply = rig.request("move", target)
    assert reply["ok"], reply
    zones = rig.gw.zones.all()
    worst, ropes = math.inf, []
    for _ in range(round(max_s / rig.period)):
        rig.step()
        point = _load(rig)
        worst = min(worst, *(clearance(z, point) - z.margin_m for z in zones))
        ropes.append(rig.drive.model.rope_length)
        if rig.gw.leg_done(rig.t):
            break
    return reply, worst, ropes, events


@pytest.mark.parametrize(("cfg", "rope", "target"), [
    (HOIST, 1.4, {"trolley": 1.5, "hoist": 1.4}),
    (HOIST, 0.75, {"trolley": 1.9, "hoist": 1.45}),
    (BRIDGE_HOIST, 1.4, {"trolley": 1.6, "bridge": 1.0, "hoist": 1.3}),
    (with_overrides(HOIST, zones=[{"name": "wall", "x_m": [1.6, 1.7], "top_m": 1.0, "margin_m": 0.05}]), 0.75,
     {"trolley": 1.45, "hoist": 1.4}),        # lowered 0.15 m beside the wall, once the swing leaves room
    pytest.param(INDUSTRIAL, 18.0, {"trolley": 20.0, "bridge": 10.0, "hoist": 17.0}, marks=pytest.mark.slow),
])
def test_a_move_over_zones_lifts_travels_and_lowers_with_the_load_clear_of_them(cfg, rope, target):
    rig = _rig(cfg, rope)
    reply, worst, ropes, events = _run_leg(rig, target)
    assert rig.gw.leg_done(rig.t) and rig.gw.state is GatewayState.HOLDING
    assert worst >= 0.0, f"the simulated load came {-worst * 1000:.1f} mm within a zone's margin"
    leg = reply["leg"]
    assert leg["zones_crossed"] and reply["message"].endswith("over " + ", ".join(leg["zones_crossed"]))
    assert min(ropes) <= leg["rope_travel_m"] + 0.005
    assert ropes[-1] == pytest.approx(target["hoist"], abs=rig.cfg.planner.settle_tolerance_m + 1e-4)
    phases = [e.data.get("phase") for e in events if e.kind == "path"]
    assert phases[-1] == "rope" and "travel" in phases
    assert rig.gw.status(rig.t)["leg"]["phase"] == "settled"
    axes = [rig.gw.status(rig.t)["axes"][name] for name in rig.gw.axis_names] if "bridge" in target \
        else [rig.gw.status(rig.t)]
    assert axes[0]["target_m"] == target["trolley"]
    assert all(axis["settled"] for axis in axes)


def test_the_bare_reference_holds_the_load_up_beside_a_zone_while_it_swings():
    # nothing damps the bare reference's swing: lowered beside the post at once, the load swung into its margin
    cfg = with_overrides(HOIST, planner={"kind": "reference"},
                         zones=[{"name": "post", "x_m": [1.58, 1.63], "top_m": 1.33, "margin_m": 0.01}])
    rig = _rig(cfg, 1.27)
    reply, worst, ropes, events = _run_leg(rig, {"trolley": 1.49, "hoist": 1.35}, max_s=20.0)
    assert reply["leg"]["lower_room_m"] == pytest.approx(0.09 - 0.01)
    assert worst >= 0.0, f"the simulated load came {-worst * 1000:.1f} mm within the post's margin"
    assert rig.gw._swing_amplitude_m(1.35) > 0.08                 # still swinging more than the room
    assert rig.gw.status(rig.t)["leg"]["phase"] == "travelling" and max(ropes) < 1.27 + 1e-3
    assert not [e for e in events if e.kind == "path" and e.data.get("phase") == "rope"]
    assert rig.request("stop")["ok"] and rig.gw.leg is None


def test_the_travel_waits_and_the_settle_rule_waits_for_the_last_phase():
    cfg = with_overrides(HOIST, zones=[{"name": "near", "x_m": [0.1, 0.3], "top_m": 0.8, "margin_m": 0.05}])
    rig = _rig(cfg, 1.4)
    rig.request("move", {"trolley": 0.6, "hoist": 1.4})
    delay = rig.gw.leg.travel_delay_s
    assert delay > 0.5
    rig.run(delay - 0.1)
    assert rig.gw.state is GatewayState.MOVING and rig.gw.targets == (pytest.approx(0.0, abs=1e-3),)
    assert rig.gw.status(rig.t)["leg"]["phase"] == "lifting"
    assert abs(rig.gw.law.planner.setpoints[0].position) < 1e-9        # held while lifting
    rig.run(0.2)
    assert rig.gw.targets == (0.6,)
    assert rig.run_until(lambda: rig.gw.leg_done(rig.t), 30.0)


def test_a_stop_mid_leg_cancels_the_pending_phases():
    rig = _rig(with_overrides(HOIST, zones=[{"name": "near", "x_m": [0.1, 0.3], "top_m": 0.8, "margin_m": 0.05}]),
               1.4)
    events = []
    rig.on_event.append(events.append)
    rig.request("move", {"trolley": 0.6, "hoist": 1.4})
    rig.run(0.3)
    assert rig.request("stop")["ok"]
    assert rig.gw.leg is None and not rig.gw.leg_done(rig.t)
    assert [e.data.get("phase") for e in events if e.kind == "path"][-1] == "cancelled"
    rig.run(8.0)
    assert rig.gw.state is GatewayState.HOLDING
    assert abs(rig.drive.model.trolley_position) < 0.002           # the travel was never issued
    assert "leg" not in rig.gw.status(rig.t)


def test_the_two_rope_form_is_checked_against_the_zones():
    rig = _rig(HOIST, 0.75)
    reply = rig.request("move", {"trolley": 1.5, "hoist": [1.1, 1.2]})
    assert not reply["ok"] and reply["zone"] == "rack" and "zone 'rack'" in reply["error"]
    reply = rig.request("move", {"trolley": 1.5, "hoist": [0.9, 1.2]})
    assert reply["ok"] and reply["leg"]["rope_travel_m"] == 0.9
    reply = rig.request("move", {"trolley": 0.4, "hoist": 1.5})
    assert not reply["ok"] and reply["zone"] == "fixture"


def test_a_move_over_zones_is_refused_while_the_plan_still_moves():
    rig = _rig(HOIST, 0.75)
    assert rig.request("move", {"trolley": 0.2})["ok"]
    rig.run(1.5)
    reply = rig.request("move", {"trolley": 1.5, "hoist": 1.2})
    assert not reply["ok"] and reply["zone"] == "fixture"
    assert "a leg over zones starts from rest; stop first, or let the move end" in reply["error"]
    assert rig.request("move", {"trolley": 0.1})["ok"]           # a retarget under no zone goes on as before
    assert rig.run_until(lambda: rig.gw.state is GatewayState.HOLDING, 15.0)
    assert rig.request("move", {"trolley": 1.5, "hoist": 1.2})["ok"]


def test_a_move_under_no_zone_is_todays_move_bit_for_bit():
    far = with_overrides(HOIST, zones=[{"name": "far", "x_m": [1.8, 1.9], "top_m": 1.0, "margin_m": 0.05}])
    runs = []
    for cfg in (with_overrides(HOIST, zones=[]), far):
        rig = _rig(cfg, 0.75)
        records = []
        rig.on_tick.append(records.append)
        assert rig.request("move", {"trolley": 0.6, "hoist": 0.5})["ok"]
        assert not rig.gw.leg.phased
        rig.run(4.0)
        assert rig.request("move", {"trolley": 0.2})["ok"]
        rig.run(4.0)
        runs.append([{k: v for k, v in r.items()} for r in records])
    assert runs[0] == runs[1] and len(runs[0]) > 1500


def test_the_installed_demo_refuses_a_target_inside_a_zone():
    out = subprocess.run([CRANEGW, "demo", "--config", str(ROOT / "config/hoist.yaml"), "--target", "0.4", "--hoist",
                          "1.5", "--json", "--log-dir", "/tmp/cranegw-test-path-demo"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == ExitCode.REFUSED, out.stderr
    assert "the target 0.4 m with the rope at 1.5 m puts the load inside zone 'fixture'" in out.stderr
    assert out.stdout == ""
