"""Semi-automatic cycles (issue 26): the cycle file's schema, and the cycle room driven directly with time passed
in (a host that stands for the gateway's legs), entry by entry: pending, active, reached, skipped with the
reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from cranegw.config import field_name, load_config
from cranegw.config.cycle import Cycle, CycleEntry, CycleError, cycle_from_mapping, load_cycle
from cranegw.core.zones import Zone
from cranegw.gateway.cycle import (
    ACTIVE,
    CONFIRMING,
    DWELLING,
    PAUSED,
    PENDING,
    REACHED,
    SKIPPED,
    SKIPPED_BY_OPERATOR,
    STOPPED_BY_OPERATOR,
    TRAVELLING,
    CycleMode,
)
from cranegw.gateway.events import Reply
from devtools.harness import RecordingRig

ROOT = Path(__file__).resolve().parents[1]
ONE = ("trolley",)
TWO = ("trolley", "bridge")


# ---- the file -----------------------------------------------------------------------------------------------

def test_a_cycle_file_parses_to_its_entries_in_axis_order_and_back_to_the_same_request():
    data = {"name": "pp", "repeat": 2, "entries": [
        {"name": "pick", "position_m": {"bridge": 0.5, "trolley": 0.2}, "hook_height_m": 0.4, "dwell_s": 1.5},
        {"name": "drop", "position_m": {"trolley": 0.8, "bridge": 0.1}, "rope_length_m": 1.2, "confirm": True}]}
    cycle = cycle_from_mapping(data, TWO, hoist=True)
    assert cycle == Cycle("pp", (CycleEntry("pick", (0.2, 0.5), 0.4, None, 1.5, False),
                                 CycleEntry("drop", (0.8, 0.1), None, 1.2, 0.0, True)), 2)
    assert cycle.entries[0].rope_at(2.0) == pytest.approx(1.6) and cycle.entries[1].rope_at(2.0) == 1.2
    assert cycle_from_mapping(cycle.as_request(TWO), TWO, hoist=True) == cycle
    assert cycle_from_mapping(data, TWO, hoist=True, repeat=5).repeat == 5


@pytest.mark.parametrize("entry, hoist, expected", [
    ({"position_m": {"trolley": 0.2}}, False, "entry 1 (?): name must be one line"),
    ({"name": "a", "position_m": {"trolley": "x"}}, False, "entry 1 (a): position_m.trolley must be a finite number"),
    ({"name": "a", "position_m": {"trolley": 0.2, "bridge": 1}}, False, "position_m: unknown axis 'bridge'"),
    ({"name": "a", "position_m": {"trolley": 1e999}}, False, "position_m.trolley must be a finite number"),
    ({"name": "a", "position_m": {"trolley": 10 ** 400}}, False, "position_m.trolley must be a finite number"),
    ({"name": "a", "position_m": {"trolley": 0.2}, "hook_height_m": 0.5}, False,
     "entry 1 (a): hook_height_m: this crane has no hoist"),
    ({"name": "a", "position_m": {"trolley": 0.2}}, True, "give hook_height_m or rope_length_m (one of them), got "
                                                          "neither"),
    ({"name": "a", "position_m": {"trolley": 0.2}, "hook_height_m": 0.5, "rope_length_m": 1.0}, True,
     "got hook_height_m, rope_length_m"),
    ({"name": "a", "position_m": {"trolley": 0.2}, "dwell_s": -1}, False, "entry 1 (a): dwell_s must be a number"),
    ({"name": "a", "position_m": {"trolley": 0.2}, "confirm": "yes"}, False, "confirm must be true or false"),
    ({"name": "a", "position_m": {"trolley": 0.2}, "speed": 1}, False, "entry 1 (a): unknown key 'speed'"),
])
def test_a_bad_entry_is_named_by_its_number_name_and_key(entry, hoist, expected):
    with pytest.raises(CycleError) as caught:
        cycle_from_mapping({"name": "c", "entries": [entry]}, ONE, hoist)
    assert expected in str(caught.value)
    assert str(caught.value).startswith("invalid cycle: ")


def test_every_problem_of_a_cycle_is_reported_at_once():
    with pytest.raises(CycleError) as caught:
        cycle_from_mapping({"name": "", "repeat": 0, "entries": [{"name": "a", "position_m": {}},
                                                                 {"name": "b", "position_m": {"trolley": 0.1},
                                                                  "dwell_s": "long"}], "what": 1}, ONE, False)
    problems = caught.value.problems
    assert any("unknown key 'what'" in p for p in problems) and any("name must be" in p for p in problems)
    assert any("repeat must be a whole number 1" in p for p in problems)
    assert any("entry 1 (a): position_m.trolley" in p for p in problems)
    assert any("entry 2 (b): dwell_s" in p for p in problems)
    for bad in ({"name": "c", "entries": []}, {"name": "c"}, ["not", "a", "mapping"]):
        with pytest.raises(CycleError):
            cycle_from_mapping(bad, ONE, False)


def test_load_cycle_names_the_file_and_never_tracebacks(tmp_path):
    with pytest.raises(CycleError, match="No such file"):
        load_cycle(tmp_path / "none.yaml", ONE, False)
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    with pytest.raises(CycleError, match="not YAML"):
        load_cycle(bad, ONE, False)


@pytest.mark.parametrize("cycle, axes", [("config/cycle-hoist.yaml", ONE), ("config/cycle-bridge-hoist.yaml", TWO),
                                         ("config/cycle-industrial.yaml", TWO)])
def test_the_sample_cycles_parse(cycle, axes):
    parsed = load_cycle(ROOT / cycle, axes, hoist=True)
    assert len(parsed.entries) == 4 and all(e.hook_height_m is not None for e in parsed.entries)


# ---- the room -----------------------------------------------------------------------------------------------

class Host:
    """Stands for the gateway: records the legs started; a leg is done when the test says so."""

    def __init__(self, refuse: dict[tuple[float, ...], str] | None = None):
        self.legs: list[tuple[tuple[float, ...], float | None, str]] = []
        self.done = False
        self.stops: list[str] = []
        self.refuse_plan = refuse or {}
        self.refuse_start: str | None = None
        self.checked: list[tuple] = []

    def start_leg(self, now, targets, rope_length_m, why):
        if self.refuse_start:
            return Reply(False, self.refuse_start)
        self.legs.append((targets, rope_length_m, why))
        self.done = False
        return Reply(True, "leg")

    def leg_done(self, now):
        return self.done

    def leg_problem(self, start, start_rope_m, targets, rope_length_m):
        self.checked.append((start, start_rope_m, targets, rope_length_m))
        return self.refuse_plan.get(targets)

    def anti_sway_stop(self, now, why):
        self.stops.append(why)
        return "stopping"


def _room():
    events = []
    room = CycleMode(ONE, 2.0, 0.75, lambda now, message, data: events.append((now, message, data)))
    return room, events


def _cycle(*entries: CycleEntry, repeat: int = 1) -> Cycle:
    return Cycle("c", entries, repeat)


A = CycleEntry("a", (0.2,), 1.2, None, 1.0)
B = CycleEntry("b", (0.8,), None, 1.0, 0.0, confirm=True)
C = CycleEntry("c", (1.4,), 1.0, None, 0.5)


def _states(room):
    return [e["state"] for e in room.status()["entries"]]


def test_entries_run_in_order_with_their_dwell_and_confirmation():
    room, events = _room()
    host = Host()
    assert room.start(0.0, _cycle(A, B, C), host, (0.0,), 1.4).ok
    assert host.checked == [((0.0,), 1.4, (0.2,), pytest.approx(0.8)), ((0.2,), pytest.approx(0.8), (0.8,), 1.0),
                            ((0.8,), 1.0, (1.4,), 1.0)]
    assert host.legs[-1][0] == (0.2,) and host.legs[-1][1] == pytest.approx(0.8) and "entry 1 (a)" in host.legs[-1][2]
    assert _states(room) == [ACTIVE, PENDING, PENDING] and room.phase == TRAVELLING
    room.update(1.0, host, False, None)
    assert room.phase == TRAVELLING
    host.done = True
    room.update(2.0, host, True, 0.1)
    assert _states(room) == [REACHED, PENDING, PENDING] and room.phase == DWELLING
    assert room.status()["entries"][0]["swing_at_arrival_deg"] == 0.1
    room.update(2.5, host, True, None)
    assert room.phase == DWELLING and len(host.legs) == 1
    room.update(3.0, host, True, None)                   # the 1 s dwell over: the leg to b
    assert _states(room) == [REACHED, ACTIVE, PENDING] and host.legs[-1][0] == (0.8,)
    assert room.status()["entries"][0]["left_at_s"] == 3.0
    assert not room.confirm(3.5, host).ok                # b is travelling: nothing waits for it
    host.done = True
    room.update(4.0, host, True, 0.0)
    assert room.phase == CONFIRMING                      # no dwell: it waits at once
    room.update(60.0, host, True, 0.0)
    assert room.phase == CONFIRMING and len(host.legs) == 2
    assert room.confirm(61.0, host).ok and host.legs[-1][0] == (1.4,)
    host.done = True
    room.update(62.0, host, True, 0.0)
    room.update(62.5, host, True, 0.0)
    assert _states(room) == [REACHED] * 3 and room.status()["state"] == "done" and not room.running
    assert room.reached_total == 3 and room.skipped_total == 0
    kinds = [data.get("state") for _, _, data in events]
    assert kinds[0] == "running" and kinds[-1] == "done" and kinds.count("reached") >= 3


def test_a_bad_leg_refuses_the_whole_cycle_naming_the_entry_and_nothing_starts():
    room, _ = _room()
    host = Host(refuse={(0.8,): "zone 'fixture' under the path cannot be cleared"})
    reply = room.start(0.0, _cycle(A, B, C), host, (0.0,), 1.4)
    assert not reply.ok and "entry 2 (b): zone 'fixture'" in reply.message
    assert host.legs == [] and not room.running and room.status() == {"state": None}


def test_a_repeated_cycle_checks_the_leg_back_and_counts_its_rounds():
    room, events = _room()
    host = Host()
    assert room.start(0.0, _cycle(A, C, repeat=2), host, (0.0,), 1.4).ok
    assert host.checked[-1][0] == (1.4,) and host.checked[-1][2] == (0.2,)     # C → A, the next round's first leg
    t = 0.0
    for _ in range(4):
        host.done = True
        t += 1.0
        room.update(t, host, True, 0.0)
        t += 1.0
        room.update(t, host, True, 0.0)
    assert room.status()["state"] == "done" and room.round == 2 and room.reached_total == 4
    assert [leg[0] for leg in host.legs] == [(0.2,), (1.4,), (0.2,), (1.4,)]
    assert any("round 2 of 2" in message for _, message, _ in events)


def test_pause_stops_and_holds_the_entry_active_resume_replans_from_where_it_stopped():
    room, _ = _room()
    host = Host()
    room.start(0.0, _cycle(A, B), host, (0.0,), 1.4)
    assert room.pause(0.5, host).ok and host.stops == ["cycle paused"]
    assert room.phase == PAUSED and _states(room) == [ACTIVE, PENDING]
    host.done = True                                     # the stop settles: not an arrival while paused
    room.update(1.0, host, True, 0.0)
    assert _states(room) == [ACTIVE, PENDING]
    reply = room.resume(1.1, host, holding=False)
    assert not reply.ok and "still under way" in reply.message
    assert room.resume(1.2, host, holding=True).ok and room.phase == TRAVELLING
    assert host.legs[-1][0] == (0.2,) and len(host.legs) == 2      # the same entry, planned anew
    host.refuse_start = "zone 'x': the start lies within its margin"
    room.pause(1.3, host)
    reply = room.resume(1.4, host, holding=True)
    assert not reply.ok and "cannot be re-planned" in reply.message and room.phase == PAUSED


def test_a_pause_in_the_dwell_keeps_what_is_left_of_it():
    room, _ = _room()
    host = Host()
    room.start(0.0, _cycle(A, C), host, (0.0,), 1.4)
    host.done = True
    room.update(1.0, host, True, 0.0)                    # reached; dwell 1 s, until 2.0
    room.pause(1.25, host)
    assert host.stops == []                              # at rest already: no stop
    room.update(5.0, host, True, 0.0)
    assert room.phase == PAUSED
    room.resume(10.0, host, holding=True)
    room.update(10.7, host, True, 0.0)
    assert room.phase == DWELLING
    room.update(10.75, host, True, 0.0)
    assert _states(room) == [REACHED, ACTIVE]


def test_skip_stops_and_moves_on_once_at_rest_and_stop_skips_the_rest():
    room, _ = _room()
    host = Host()
    room.start(0.0, _cycle(A, B, C), host, (0.0,), 1.4)
    assert room.skip(0.5, host).ok and host.stops == ["entry skipped"]
    status = room.status()["entries"][0]
    assert status["state"] == SKIPPED and status["reason"] == SKIPPED_BY_OPERATOR
    room.update(0.6, host, False, None)
    assert len(host.legs) == 1                           # still stopping
    room.update(0.7, host, True, None)
    assert _states(room) == [SKIPPED, ACTIVE, PENDING] and host.legs[-1][0] == (0.8,)
    room.stop(1.0)
    entries = room.status()["entries"]
    assert [e["state"] for e in entries] == [SKIPPED] * 3
    assert [e["reason"] for e in entries[1:]] == [STOPPED_BY_OPERATOR] * 2
    assert room.status()["state"] == "stopped" and room.skipped_total == 3


def test_skip_in_the_wait_for_confirmation_goes_on_and_keeps_the_entry_reached():
    room, _ = _room()
    host = Host()
    room.start(0.0, _cycle(B, C), host, (0.0,), 1.4)
    host.done = True
    room.update(1.0, host, True, 0.0)
    assert room.phase == CONFIRMING
    assert room.skip(2.0, host).ok
    assert _states(room) == [REACHED, ACTIVE] and host.stops == []


def test_a_fault_ends_the_cycle_the_rest_skipped_with_it_as_the_reason():
    room, events = _room()
    host = Host()
    room.start(0.0, _cycle(A, B, C), host, (0.0,), 1.4)
    host.done = True
    room.update(1.0, host, True, 0.0)
    room.end(1.5, "fault: emergency stop requested by the operator")
    entries = room.status()["entries"]
    assert [e["state"] for e in entries] == [REACHED, SKIPPED, SKIPPED]
    assert entries[1]["reason"] == "fault: emergency stop requested by the operator"
    assert room.status()["state"] == "ended" and room.status()["active"] is None
    assert not room.pause(2.0, host).ok and not room.confirm(2.0, host).ok
    assert events[-1][2]["state"] == "ended"


def test_a_leg_refused_on_the_way_ends_the_cycle_naming_the_entry():
    room, _ = _room()
    host = Host()
    room.start(0.0, _cycle(A, C), host, (0.0,), 1.4)
    host.refuse_start = "moves refused until reset"
    host.done = True
    room.update(1.0, host, True, 0.0)
    room.update(2.0, host, True, 0.0)
    entries = room.status()["entries"]
    assert entries[1]["state"] == SKIPPED and "entry 2 (c): the leg was refused: moves refused" in entries[1]["reason"]
    assert room.status()["state"] == "ended"


def test_the_targets_are_the_hook_points_for_the_scene():
    room, _ = _room()
    room.start(0.0, _cycle(A, B), Host(), (0.0,), 1.4)
    assert room.targets() == ((0.2, 0.0, 1.2), (0.8, 0.0, pytest.approx(1.0)))
    assert room.remaining_legs() == [(1, (0.2,), pytest.approx(0.8))]


# ---- through the gateway (the core rig: gateway and simulated drive frame by frame) --------------------------

HOIST = ROOT / "config" / "hoist.yaml"


def _rig() -> RecordingRig:
    rig = RecordingRig(load_config(HOIST))
    rig.run(0.1)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    return rig


def _request(entries: list[dict], repeat: int = 1) -> dict:
    return {"name": "t", "repeat": repeat, "entries": entries}


def _entry(name: str, x: float, hook: float, **more) -> dict:
    return {"name": name, "position_m": {"trolley": x}, "hook_height_m": hook, **more}


def _entries(rig: RecordingRig) -> list[dict]:
    return rig.request("status")["cycle"]["entries"]


@pytest.mark.parametrize("config, cycle_file, axes", [("hoist.yaml", "cycle-hoist.yaml", ONE),
                                                       ("bridge-hoist.yaml", "cycle-bridge-hoist.yaml", TWO)])
def test_the_sample_cycle_runs_over_the_zones_every_entry_reached_and_logged(config, cycle_file, axes):
    rig = RecordingRig(load_config(ROOT / "config" / config))
    rig.run(0.1)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    cycle = load_cycle(ROOT / "config" / cycle_file, axes, hoist=True)
    reply = rig.request("cycle", cycle.as_request(axes))
    assert reply["ok"], reply
    assert rig.gw.mode == "SEMIAUTOMATIC" and rig.request("status")["cycle"]["state"] == "running"
    assert rig.run_until(lambda: not rig.gw.cycle.running, 120.0)
    status = rig.request("status")["cycle"]
    assert status["state"] == "done" and [e["state"] for e in status["entries"]] == [REACHED] * 4
    for entry, wanted in zip(status["entries"], cycle.entries, strict=True):
        at = next(r for r in rig.records if r["time_s"] >= entry["reached_at_s"] - 1e-9)
        for axis, x in zip(axes, wanted.position_m, strict=True):
            assert at[field_name(axis, "trolley_position_m")] == pytest.approx(x, abs=2e-3)
        assert at["rope_length_m"] == pytest.approx(2.0 - wanted.hook_height_m, abs=2e-3)
        assert entry["swing_at_arrival_deg"] < 0.5
    cycle_events = [e for e in rig.events if e.kind == "cycle"]
    assert [e.data["state"] for e in cycle_events if "index" in e.data and e.data["state"] in (ACTIVE, REACHED)] \
        == [ACTIVE, REACHED] * 4
    assert any(e.kind == "path" and "over fixture" in e.message for e in rig.events)
    first = cycle.entries[0]
    assert rig.gw.cycle.targets()[0] == (first.position_m[0], first.position_m[1] if len(axes) > 1 else 0.0,
                                         pytest.approx(first.hook_height_m))


@pytest.mark.parametrize("bad, expected", [
    (_entry("inside", 0.42, 0.5), "entry 2 (inside): the target 0.42 m with the rope at 1.5 m puts the load inside "
                                  "zone 'fixture'"),
    (_entry("far", 2.5, 0.6), "entry 2 (far): target 2.5 m outside the travel limits"),
    (_entry("deep", 0.1, 0.2), "entry 2 (deep): rope length 1.8 m outside the hoist limits"),
])
def test_a_bad_cycle_is_refused_whole_naming_the_entry_and_nothing_moves(bad, expected):
    rig = _rig()
    reply = rig.request("cycle", _request([_entry("ok", 0.1, 0.6), bad, _entry("last", 0.2, 0.6)]))
    assert not reply["ok"] and expected in reply["error"], reply
    assert rig.gw.state.value == "HOLDING" and not any(e.kind == "target" for e in rig.events)
    assert rig.request("status")["cycle"] == {"state": None}


def test_a_cycle_over_a_zone_no_lift_can_clear_is_refused_naming_it():
    rig = _rig()
    rig.gw.zones.add(Zone("wall", (0.6, 0.7), None, 1.8, 0.05, fixed=False))
    reply = rig.request("cycle", _request([_entry("a", 0.1, 0.6), _entry("b", 1.0, 0.6)]))
    assert not reply["ok"] and "entry 2 (b)" in reply["error"] and "'wall'" in reply["error"]


def test_requests_while_a_cycle_runs_pause_resume_skip_stop_and_a_move_refused():
    rig = _rig()
    entries = [_entry("a", 0.3, 1.2), _entry("b", 0.1, 1.2, confirm=True), _entry("c", 0.25, 1.2),
               _entry("d", 0.0, 1.2)]
    assert rig.request("cycle", _request(entries))["ok"]
    assert not rig.request("move", 0.5)["ok"]
    assert not rig.request("cycle", _request(entries))["ok"]
    rig.run(0.5)
    assert rig.request("pause")["ok"] and rig.gw.state.value == "MOVING"     # the anti-sway stop
    assert not rig.request("resume")["ok"]                                    # still stopping
    assert rig.run_until(lambda: rig.gw.state.value == "HOLDING", 20.0)
    assert _entries(rig)[0]["state"] == ACTIVE
    assert rig.request("resume")["ok"]
    assert rig.run_until(lambda: rig.gw.cycle.phase == CONFIRMING, 40.0)
    assert [e["state"] for e in _entries(rig)] == [REACHED, REACHED, PENDING, PENDING]
    assert rig.request("confirm")["ok"] and not rig.request("confirm")["ok"]
    rig.run(0.3)
    assert rig.request("skip")["ok"]
    assert _entries(rig)[2]["reason"] == SKIPPED_BY_OPERATOR
    assert rig.run_until(lambda: _entries(rig)[3]["state"] == ACTIVE, 20.0)
    assert rig.request("stop")["ok"]
    status = rig.request("status")["cycle"]
    assert status["state"] == "stopped" and status["entries"][3]["reason"] == STOPPED_BY_OPERATOR
    assert rig.run_until(lambda: rig.gw.state.value == "HOLDING", 20.0)
    assert rig.request("move", 0.1)["ok"]                                    # the cycle is over


@pytest.mark.parametrize("how, reason", [
    (lambda rig: rig.request("estop"), "fault: emergency stop requested by the operator"),
    (lambda rig: rig.request("jog", 0.3), "manual takeover (socket): MANUAL"),
])
def test_a_fault_or_a_manual_takeover_ends_the_cycle(how, reason):
    rig = _rig()
    assert rig.request("cycle", _request([_entry("a", 0.3, 1.2), _entry("b", 0.0, 1.2)]))["ok"]
    rig.run(0.5)
    assert how(rig)["ok"]
    status = rig.request("status")["cycle"]
    assert status["state"] == "ended" and status["reason"] == reason
    assert [e["reason"] for e in status["entries"]] == [reason, reason]


def test_no_zone_is_added_over_the_socket_to_a_crane_whose_suspension_point_hangs_below_its_rope():
    from cranegw.config import with_overrides

    rig = RecordingRig(with_overrides(load_config(HOIST), zones=[], crane={"suspension_height_m": 1.2}))
    rig.run(0.1)
    zone = {"name": "pallet", "x_m": [0.9, 1.0], "top_m": 0.3, "margin_m": 0.05}
    reply = rig.request("zone", {"action": "add", "zone": zone})
    assert not reply["ok"] and "crane.suspension_height_m = 1.2: must exceed the longest rope" in reply["error"]
    assert rig.request("zone", {"action": "list"})["zones"] == []


def test_variable_zones_added_listed_refused_and_removed_over_the_socket():
    rig = _rig()
    zone = {"name": "pallet", "x_m": [0.9, 1.0], "top_m": 0.3, "margin_m": 0.05}
    assert rig.request("zone", {"action": "add", "zone": zone})["ok"]
    listed = rig.request("zone", {"action": "list"})["zones"]
    assert [(z["name"], z["fixed"]) for z in listed] == [("fixture", True), ("rack", True), ("pallet", False)]
    assert "taken" in rig.request("zone", {"action": "add", "zone": zone})["error"]
    here = {"name": "here", "x_m": [-0.05, 0.05], "top_m": 1.5, "margin_m": 0.05}    # the load hangs at 0, 1.25 m
    assert "the load would lie within its margin" in rig.request("zone", {"action": "add", "zone": here})["error"]
    bad = rig.request("zone", {"action": "add", "zone": {"name": "x", "x_m": [1, 0], "top_m": 0.3, "margin_m": 0}})
    assert not bad["ok"] and "x_m" in bad["error"]
    assert "fixed" in rig.request("zone", {"action": "remove", "name": "fixture"})["error"]
    assert "no zone 'nope'" in rig.request("zone", {"action": "remove", "name": "nope"})["error"]
    assert not rig.request("zone", {"action": "rename"})["ok"]
    assert rig.request("cycle", _request([_entry("a", 0.3, 1.2), _entry("b", 1.5, 0.6)]))["ok"]
    block = {"name": "block", "x_m": [1.25, 1.35], "top_m": 1.8, "margin_m": 0.05}
    reply = rig.request("zone", {"action": "add", "zone": block})
    assert not reply["ok"] and "the running cycle's leg to entry 2 (b) would have no path" in reply["error"]
    target = {"name": "target", "x_m": [0.25, 0.35], "top_m": 1.3, "margin_m": 0.05}   # the hook to 1.2 m there
    assert "the target would lie within its margin" in rig.request("zone", {"action": "add", "zone": target})["error"]
    assert rig.request("zone", {"action": "remove", "name": "pallet"})["ok"]
    zone_events = [e for e in rig.events if e.kind == "zone"]
    assert [(e.data["action"], e.data["zone"]["name"]) for e in zone_events] == [("add", "pallet"),
                                                                                 ("remove", "pallet")]


def test_the_metrics_give_each_entry_its_state_and_count_the_reached_and_skipped():
    from prometheus_client import generate_latest

    from cranegw.daemon.metrics import PlantMetrics

    rig = _rig()
    assert rig.request("cycle", _request([_entry("a", 0.2, 1.2, dwell_s=5.0), _entry("b", 0.0, 1.2)]))["ok"]
    assert rig.run_until(lambda: rig.gw.cycle.entries[0].state == REACHED, 30.0)
    assert rig.request("skip")["ok"]                  # the dwell cut short: on to b
    text = generate_latest(PlantMetrics(rig.gw, "lab").registry).decode()
    assert 'cranegw_cycle_entry_state{entry="1",instance="lab",name="a",state="reached"} 1.0' in text
    assert 'cranegw_cycle_entry_state{entry="2",instance="lab",name="b",state="active"} 1.0' in text
    assert 'cranegw_cycle_running{instance="lab"} 1.0' in text
    assert 'cranegw_cycle_entries_reached_total{instance="lab"} 1.0' in text
    rig.request("stop")
    text = generate_latest(PlantMetrics(rig.gw, "lab").registry).decode()
    assert 'cranegw_cycle_entries_skipped_total{instance="lab"} 1.0' in text
    assert 'cranegw_cycle_running{instance="lab"} 0.0' in text


def test_disabling_in_a_dwell_ends_the_cycle_and_a_zone_needs_the_load_known():
    rig = _rig()
    assert rig.request("cycle", _request([_entry("a", 0.1, 1.2, dwell_s=5.0), _entry("b", 0.0, 1.2)]))["ok"]
    assert rig.run_until(lambda: rig.gw.cycle.phase == DWELLING, 30.0)
    assert rig.request("disable")["ok"]
    status = rig.request("status")["cycle"]
    assert status["state"] == "ended" and status["entries"][1]["reason"] == "the drive was disabled"
    fresh = RecordingRig(load_config(HOIST))            # no sensor frame yet
    zone = {"name": "z", "x_m": [0.9, 1.0], "top_m": 0.3, "margin_m": 0.05}
    assert "not known yet" in fresh.request("zone", {"action": "add", "zone": zone})["error"]
    assert "takes the zone's name" in rig.request("zone", {"action": "remove", "name": 3})["error"]


def test_the_service_status_line_names_the_cycle_that_runs():
    from cranegw.daemon.daemon import service_status

    rig = _rig()
    assert rig.request("cycle", _request([_entry("a", 0.2, 1.2), _entry("b", 0.0, 1.2)]))["ok"]
    assert service_status(rig.gw).endswith("; cycle t round 1/1, entry 1/2 (a) travelling")
    rig.request("stop")
    assert "cycle" not in service_status(rig.gw)


def test_a_zone_across_the_leg_under_way_is_refused_until_the_leg_is_over():
    rig = _rig()
    assert rig.request("move", {"trolley": 0.8, "hoist": [1.4]})["ok"]      # over the fixture, the hook to 0.6 m
    rig.run(1.0)
    wall = {"name": "wall", "x_m": [0.6, 0.65], "top_m": 1.2, "margin_m": 0.05}
    reply = rig.request("zone", {"action": "add", "zone": wall})
    assert not reply["ok"] and "the leg under way passes" in reply["error"], reply
    assert rig.run_until(lambda: rig.gw.state.value == "HOLDING", 30.0)
    assert rig.request("zone", {"action": "add", "zone": wall})["ok"]
