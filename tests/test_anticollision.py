"""Anticollision (OPC 40020 ANTICOLLISION): the measured load's clearance to the no-go zones, supervised every tick.

The room driven directly with time passed in (a margin entered → one stop request, noise within the tolerance →
nothing, a box → a collision), and the gateway in lockstep with the simulated crane: a zone the plan did not know
under a load being lowered → the controlled stop, the cycle ended, the simulated load never in the box; the same
run without the margin trip → the load in the box, FAULT."""

from __future__ import annotations

import math
import random
from pathlib import Path

import pytest

from cranegw.config import load_config, with_overrides
from cranegw.core.zones import Zone, ZoneSet, clearance, load_point
from cranegw.gateway import GatewayState
from cranegw.gateway.anticollision import COLLISION, MARGIN, Anticollision
from cranegw.gateway.events import event_level
from devtools.harness import RecordingRig
from sim_drive.shell import simulated_drive

ROOT = Path(__file__).resolve().parents[1]
HOIST = load_config(ROOT / "config/hoist.yaml")
H = 2.0
WALL = Zone("wall", (1.0, 1.2), None, 1.0, 0.1)        # a band across the bay, top 1 m, margin 0.1 m
TOL = 0.01


def _room(*zones: Zone, tolerance: float = TOL) -> tuple[Anticollision, ZoneSet]:
    zone_set = ZoneSet(zones)
    return Anticollision(zone_set, tolerance, H), zone_set


def _at(room: Anticollision, t: float, x: float, rope: float = 1.5, swing: float = 0.0, at_rest: bool = False):
    """The load on `rope` below the trolley at x (the hook at 0.5 m, below the wall's top), the crane moving."""
    return room.update(t, (x,), rope, (swing,), at_rest)


# ---------------------------------------------------------------------------------------------- the room


def test_a_load_entering_a_margin_trips_once_and_the_room_rearms_once_it_is_clear():
    room, _ = _room(WALL)
    assert _at(room, 0.0, 0.85) is None                       # 0.15 m off: clear
    assert room.status()["clearance_less_margin_m"] == pytest.approx(0.05)
    assert _at(room, 0.1, 0.905) is None                      # 5 mm inside the margin: within the tolerance
    trip = _at(room, 0.2, 0.88 + 0.1 - 0.02)                  # 0.08 m off: 2 cm inside
    assert trip is not None and trip.kind == MARGIN and trip.zone == "wall"
    assert trip.clearance_m == pytest.approx(0.04) and trip.margin_m == 0.1
    assert "inside its margin 0.1 m by 0.060 m" in trip.message
    assert _at(room, 0.3, 0.95) is None and room.status()["tripped"]     # deeper: the stop brakes undisturbed
    assert _at(room, 0.4, 0.92) is None                       # driven out, still inside: nothing
    assert _at(room, 0.5, 0.85) is None and room.status()["tripped"]      # clear, still moving (a swing): held
    assert _at(room, 0.6, 0.95) is None                       # swung back in: not stopped again
    assert _at(room, 0.7, 0.85, at_rest=True) is None and not room.status()["tripped"]   # at rest, clear: armed
    assert _at(room, 0.8, 0.95).kind == MARGIN
    assert room.trips == {MARGIN: 2, COLLISION: 0}
    assert room.status()["last_trip"]["at_s"] == 0.8


def test_noise_within_the_tolerance_trips_nothing():
    room, _ = _room(WALL)
    rng = random.Random(7)
    edge = WALL.x_m[0] - WALL.margin_m                        # the trolley where the load touches the margin
    for k in range(2000):                                     # the load on the margin's edge, noisy by < TOL
        x = edge + rng.uniform(0.0, TOL * 0.99)
        assert _at(room, k * 0.005, x, swing=rng.uniform(-1e-4, 1e-4) / 1.5) is None, k
    assert room.trips[MARGIN] == 0
    assert _at(room, 10.0, edge + TOL * 1.01).kind == MARGIN     # just beyond it: tripped


def test_the_load_inside_a_box_is_a_collision_once_per_entry():
    room, _ = _room(WALL)
    assert _at(room, 0.0, 0.95).kind == MARGIN
    trip = _at(room, 0.1, 1.05)
    assert trip.kind == COLLISION and trip.clearance_m == 0.0 and "inside zone 'wall'" in trip.message
    assert _at(room, 0.2, 1.1) is None                        # still inside: faulted once
    assert _at(room, 0.3, 0.95) is None                       # out of the box, in the margin
    assert _at(room, 0.4, 1.05).kind == COLLISION             # in again
    assert room.update(0.5, (1.1,), 0.85, (0.0,), False) is None     # over it, the hook 0.15 m above its top: clear
    assert room.update(0.6, (1.1,), 1.05, (0.0,), False).kind == COLLISION     # lowered into it
    assert room.trips == {MARGIN: 1, COLLISION: 3}


def test_the_swing_and_the_bridge_count_and_a_zone_added_later_is_watched_at_once():
    box = Zone("box", (1.0, 1.2), (0.5, 0.7), 1.0, 0.1)
    room, zones = _room(box)
    assert room.update(0.0, (1.1, 0.3), 1.5, (0.0, 0.0), True) is None                        # 0.2 m beside it in y
    theta_y = math.asin(0.15 / 1.5)                                                     # swung 0.15 m towards it
    assert room.update(0.1, (1.1, 0.3), 1.5, (0.0, theta_y), True).kind == MARGIN
    none, zones = _room()
    assert none.update(0.0, (0.6,), 1.5, (0.0,), True) is None and none.status()["zone"] is None
    zones.add(Zone("pallet", (0.55, 0.7), None, 0.6, 0.1, fixed=False))
    assert none.update(0.1, (0.6,), 1.5, (0.0,), True).kind == COLLISION
    zones.remove("pallet")
    assert none.update(0.2, (0.6,), 1.5, (0.0,), True) is None and none.nearest is None


# ---------------------------------------------------------------------------------------------- the gateway


def _true_load(rig: RecordingRig) -> tuple[float, float, float]:
    model = rig.drive.model
    return load_point((model.trolley_position,), model.rope_length, (model.swing_angle,), H)


def _lowered_into_an_unplanned_zone(tolerance_m: float) -> tuple[RecordingRig, float]:
    """A cycle lowers the load at x 0.25 m to a hook height of 0.55 m; 0.5 s in, a pallet 0.6 m high appears under
    it, which the leg's plan never saw (put in the zone set directly, past the socket's refusal): the load would be
    lowered 5 cm into it. The smallest clearance of the simulated load to the pallet's box."""
    rig = RecordingRig(with_overrides(HOIST, limits={"zone_tolerance_m": tolerance_m}))
    rig.run(0.1)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    cycle = {"name": "t", "entries": [{"name": "put", "position_m": {"trolley": 0.25}, "hook_height_m": 0.55},
                                      {"name": "home", "position_m": {"trolley": 0.0}, "hook_height_m": 1.2}]}
    assert rig.request("cycle", cycle)["ok"]
    rig.run(0.5)
    pallet = Zone("pallet", (0.15, 0.35), None, 0.6, 0.2, fixed=False)
    rig.gw.zones.add(pallet)
    worst = math.inf
    for _ in range(round(15.0 / rig.period)):
        rig.step()
        worst = min(worst, clearance(pallet, _true_load(rig)))
    return rig, worst


def test_a_zone_the_plan_did_not_know_stops_the_lowering_ends_the_cycle_and_the_load_never_touches_it():
    from prometheus_client import generate_latest

    from cranegw.daemon.metrics import PlantMetrics

    rig, worst = _lowered_into_an_unplanned_zone(TOL)
    assert worst > 0.03, f"the simulated load came within {worst:.3f} m of the pallet"
    assert rig.gw.state is GatewayState.HOLDING and rig.gw.fault is None
    (event,) = [e for e in rig.events if e.kind == "anticollision"]
    assert event_level(event) == "WARNING" and event.data["zone_name"] == "pallet" and event.data["trip"] == MARGIN
    assert "controlled stop (stopping at" in event.message
    status = rig.request("status")
    cycle = status["cycle"]
    assert cycle["state"] == "ended" and cycle["reason"].startswith("anticollision: the load")
    assert [(e["state"], e["reason"]) for e in cycle["entries"]] == [("skipped", cycle["reason"])] * 2
    guard = status["anticollision"]
    assert guard["tripped"] and guard["trips"] == {MARGIN: 1, COLLISION: 0} and guard["zone"] == "pallet"
    assert guard["clearance_m"] == pytest.approx(worst, abs=0.01)           # the measured load, as simulated
    assert guard["last_trip"]["reason"] == cycle["reason"]
    text = generate_latest(PlantMetrics(rig.gw, "lab").registry).decode()
    assert f'cranegw_zone_clearance_m{{instance="lab",zone="pallet"}} {guard["clearance_less_margin_m"]!r}' in text
    assert 'cranegw_anticollision_trips_total{instance="lab",kind="margin"} 1.0' in text
    assert 'cranegw_anticollision_trips_total{instance="lab",kind="collision"} 0.0' in text


def test_without_the_margin_trip_the_load_enters_the_box_and_that_is_a_fault():
    rig, worst = _lowered_into_an_unplanned_zone(10.0)       # a tolerance beyond the margin: no margin trip
    assert worst == 0.0
    assert rig.gw.state is GatewayState.FAULT and rig.gw.fault == "anticollision: the load is inside zone 'pallet' " \
                                                                  "(a collision)"
    at = next(e.time for e in rig.events if e.kind == "fault")
    after = [r for r in rig.records if r["time_s"] >= at]       # from the tick that found it in the box on
    assert after and all(r["state"] == "FAULT" and r["force_n"] == 0.0 and not r["hoist_enable"] for r in after)
    cycle = rig.request("status")["cycle"]
    assert cycle["state"] == "ended" and cycle["reason"] == f"fault: {rig.gw.fault}"
    assert rig.request("status")["anticollision"]["trips"] == {MARGIN: 0, COLLISION: 1}


class _GustRig(RecordingRig):
    """The simulated crane hit by a gust on its payload at `GUST_S`, which the gateway's config knows nothing of."""

    def simulated(self):
        return simulated_drive(with_overrides(self.cfg, sim={"gust_time_s": GUST_S, "gust_impulse_n_s": 0.3}))


GUST_S = 12.0


def test_a_gust_swinging_the_load_into_a_margin_ends_the_cycle_once():
    rig = _GustRig(HOIST)
    rig.run(0.1)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    fixture = rig.gw.zones.get("fixture")                    # x 0.35 … 0.5 m, top 0.7 m, margin 5 cm
    cycle = {"name": "t", "entries": [{"name": "beside", "position_m": {"trolley": 0.22}, "hook_height_m": 0.6,
                                       "dwell_s": 20.0},       # the load 8 cm from the fixture's margin
                                      {"name": "home", "position_m": {"trolley": 0.0}, "hook_height_m": 1.2}]}
    assert rig.request("cycle", cycle)["ok"]
    worst = math.inf
    for _ in range(round(25.0 / rig.period)):
        rig.step()
        worst = min(worst, clearance(fixture, _true_load(rig)) - fixture.margin_m)
    assert -fixture.margin_m < worst < -TOL                  # the gust swung it into the margin, not the box
    (event,) = [e for e in rig.events if e.kind == "anticollision"]     # once, though it swings in and out
    assert GUST_S < event.time < GUST_S + 1.0 and event.data["zone_name"] == "fixture"
    cycle = rig.request("status")["cycle"]
    assert cycle["state"] == "ended" and cycle["entries"][0]["state"] == "reached"
    assert cycle["entries"][1] == {**cycle["entries"][1], "state": "skipped", "reason": cycle["reason"]}
    assert rig.gw.fault is None and rig.gw.targets == (pytest.approx(0.22, abs=2e-3),)   # it never left for home


def test_a_crane_without_zones_never_asks_the_room():
    rig = RecordingRig(with_overrides(HOIST, zones=[]))
    rig.start_move(0.5)
    assert rig.run_until(lambda: rig.gw.state is GatewayState.HOLDING, 20.0)
    assert rig.gw.anticollision.nearest is None
    assert rig.request("status")["anticollision"]["zones"] == 0
