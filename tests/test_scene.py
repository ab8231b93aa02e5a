"""The crane in Foxglove's 3D panel: the scene builder, the `/scene` channel in a demo log and in the live view,
every message against @foxglove/schemas' official JSON schema, and the shipped layout."""

from __future__ import annotations

import asyncio
import copy
import itertools
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest

from cranegw.cli.demo import run_demo
from cranegw.config import Config, axis_names, load_config, with_overrides
from cranegw.config.cycle import load_cycle
from cranegw.core.zones import Zone
from cranegw.daemon.liveview import LiveView
from cranegw.gateway.record import tick_schema
from cranegw.io.hub import running_hub
from cranegw.log.daemonlog import EVENT_TOPIC, LOG_TOPIC, TICK_TOPIC, DaemonLog, channels
from cranegw.log.reader import log_files, read_messages
from cranegw.log.scene import (
    FRAME_ID,
    MATCHING_ID,
    SCENE_SCHEMA,
    SCENE_TOPIC,
    CraneGeometry,
    CranePose,
    Scene,
    crane_geometry,
    drawn_ids,
    scene_update,
)
from devtools.harness import RecordingRig
from devtools.scene_picture import DEMO_CONFIG, DEMO_CYCLE, picture, scene_at
from devtools.viewers import channel_schemas, node_check, official_schema, schema_problems
from tests.test_liveview import FoxgloveClient, _free_port

ROOT = Path(__file__).resolve().parents[1]
CRANEGW = str(Path(sys.executable).with_name("cranegw"))
HOIST = load_config(ROOT / "config/hoist.yaml")
BRIDGE_HOIST = load_config(ROOT / "config/bridge-hoist.yaml")
ONE_AXIS = CraneGeometry((-0.1, 2.0), None, 2.0)
TWO_AXES = CraneGeometry((-0.1, 2.0), (0.0, 1.5), 2.0)
WALL = Zone("wall", (0.4, 0.6), None, 0.8, 0.05)
BIN = Zone("bin", (1.0, 1.2), (0.2, 0.5), 0.5, 0.1, fixed=False)


def _entities(message: dict) -> dict[str, dict]:
    return {entity["id"]: entity for entity in message["entities"]}


def _xyz(vector: dict) -> tuple[float, float, float]:
    return vector["x"], vector["y"], vector["z"]


# ----------------------------------------------------------------------------------------------- the builder

def test_the_crane_is_drawn_at_its_measured_pose_with_the_load_swung():
    theta_x, theta_y, rope = 0.1, -0.05, 1.2
    message = scene_update(2_500_000_000, TWO_AXES, CranePose((0.8, 0.6), rope, (theta_x, theta_y)))
    entities = _entities(message)
    assert set(entities) == {"girder", "runways", "trolley", "rope", "load"} and message["deletions"] == []
    assert {e["frame_id"] for e in entities.values()} == {FRAME_ID}
    assert all(e["timestamp"] == {"sec": 2, "nsec": 500_000_000} for e in entities.values())
    # the load hangs from the suspension point (0.8, 0.6, 2.0) on a rope of 1.2 m swung by θx, θy
    expected = (0.8 + rope * math.sin(theta_x) * math.cos(theta_y), 0.6 + rope * math.sin(theta_y),
                2.0 - rope * math.cos(theta_x) * math.cos(theta_y))
    [load] = entities["load"]["cubes"]
    assert _xyz(load["pose"]["position"]) == pytest.approx(expected, abs=1e-4)
    [line] = entities["rope"]["lines"]
    top, bottom = (_xyz(p) for p in line["points"])
    assert top == (0.8, 0.6, 2.0) and bottom == _xyz(load["pose"]["position"])
    assert math.dist(top, bottom) == pytest.approx(rope, abs=2e-4)
    [trolley] = entities["trolley"]["cubes"]
    assert _xyz(trolley["pose"]["position"])[:2] == (0.8, 0.6)
    # the girder spans the trolley's travel at the bridge's y; the runways the bridge's travel at both ends
    [girder] = entities["girder"]["cubes"]
    assert girder["pose"]["position"]["y"] == 0.6 and girder["size"]["x"] > 2.1
    runways = entities["runways"]["cubes"]
    assert len(runways) == 2 and all(r["size"]["y"] > 1.5 for r in runways)
    assert sorted(r["pose"]["position"]["x"] for r in runways)[0] < -0.1 < 2.0 < runways[1]["pose"]["position"]["x"]


def test_a_one_axis_crane_has_no_runways_and_hangs_at_y_0():
    entities = _entities(scene_update(0, ONE_AXIS, CranePose((0.3,), 0.75, (0.0,))))
    assert set(entities) == {"girder", "trolley", "rope", "load"}
    assert _xyz(entities["load"]["cubes"][0]["pose"]["position"]) == (0.3, 0.0, 1.25)


def test_zones_path_and_targets():
    path = [(0.0, 0.0, 1.0), (0.5, 0.0, 1.2), (1.0, 0.0, 1.0)]
    targets = [(0.0, 0.0, 1.0), (1.5, 0.3, 0.6)]
    entities = _entities(scene_update(0, TWO_AXES, None, [WALL, BIN], path, targets))
    assert set(entities) == {"zone/wall", "zone/bin", "path", "targets"}      # no pose: no crane
    zone, margin = entities["zone/bin"]["cubes"]
    # the box from the floor to its top, and its margin around it, lighter
    assert _xyz(zone["pose"]["position"]) == pytest.approx((1.1, 0.35, 0.25))
    assert _xyz(zone["size"]) == pytest.approx((0.2, 0.3, 0.5))
    assert _xyz(margin["size"]) == pytest.approx((0.4, 0.5, 0.6)) and margin["pose"]["position"]["z"] == 0.3
    assert 0 < margin["color"]["a"] < zone["color"]["a"] < 1 and zone["color"]["r"] > 0.8 > zone["color"]["g"]
    assert {(kv["key"], kv["value"]) for kv in entities["zone/bin"]["metadata"]} == {
        ("top_m", "0.5"), ("margin_m", "0.1"), ("kind", "variable")}
    assert entities["zone/bin"]["texts"][0]["text"] == "bin (variable)"
    # a zone without y covers every y: on a two-axis crane the bridge's travel
    wall = entities["zone/wall"]["cubes"][0]
    assert wall["size"]["y"] == pytest.approx(1.5) and wall["pose"]["position"]["y"] == pytest.approx(0.75)
    [strip] = entities["path"]["lines"]
    assert [_xyz(p) for p in strip["points"]] == path and strip["type"] == 0
    assert [_xyz(s["pose"]["position"]) for s in entities["targets"]["spheres"]] == targets
    assert [t["text"] for t in entities["targets"]["texts"]] == ["1", "2"]


def test_what_is_no_longer_drawn_is_deleted_by_id():
    first = scene_update(0, ONE_AXIS, CranePose((0.3,), 0.75, (0.0,)), [WALL, BIN], [(0, 0, 1), (1, 0, 1)],
                         [(1.0, 0.0, 1.0)])
    assert first["deletions"] == []
    # a zone removed, the leg and the cycle ended, the encoder lost (no pose)
    second = scene_update(1_000, ONE_AXIS, None, [WALL], shown=frozenset(_entities(first)))
    assert {d["id"] for d in second["deletions"]} == {"zone/bin", "path", "targets", "girder", "trolley", "rope",
                                                      "load"}
    assert all(d["type"] == MATCHING_ID and d["timestamp"] == {"sec": 0, "nsec": 1_000} for d in second["deletions"])
    assert set(_entities(second)) == {"zone/wall"}
    third = scene_update(2_000, ONE_AXIS, None, [WALL], shown=frozenset(_entities(second)))
    assert third["deletions"] == []


@pytest.mark.parametrize("crane", [ONE_AXIS, TWO_AXES])
def test_the_ids_a_scene_draws_are_those_of_its_message(crane):
    pose = CranePose((0.3, 0.2)[:1 if crane.y_range_m is None else 2], 0.75, (0.01, 0.0)[:1 if crane.y_range_m is
                                                                                         None else 2])
    for values in ((pose, (WALL, BIN), ((0, 0, 1), (1, 0, 1)), ((1.0, 0.0, 1.0),)), (None, (BIN,), (), ()),
                   (pose, (), ((0, 0, 1),), ())):
        scene = Scene(7, crane, *values, frozenset({"zone/gone", "path"}))
        message = scene.message()
        assert scene.ids() == drawn_ids(crane, *values) == frozenset(_entities(message))
        assert message == scene_update(*scene)
        assert {d["id"] for d in message["deletions"]} == {"zone/gone", "path"} - scene.ids()


def _differences(ours: dict, theirs: dict, where: str) -> list[str]:
    """Where our schema declares what the official one does not (a property, a type, a title, required keys)."""
    problems = []
    if "oneOf" in ours:
        theirs_consts = {(a["title"], a["const"]) for a in theirs.get("oneOf", [])}
        return [f"{where}: enumeration"] if not {(a["title"], a["const"]) for a in ours["oneOf"]} <= \
            theirs_consts else []
    if ours.get("type") != theirs.get("type"):
        return [f"{where}: type {ours.get('type')} against {theirs.get('type')}"]
    if ours.get("title") != theirs.get("title"):
        problems.append(f"{where}: title {ours.get('title')} against {theirs.get('title')}")
    if ours.get("type") == "object":
        if set(ours.get("required", [])) != set(theirs.get("required", [])):
            problems.append(f"{where}: required {ours.get('required')} against {theirs.get('required')}")
        for name, prop in ours["properties"].items():
            if name not in theirs["properties"]:
                problems.append(f"{where}.{name}: not in the official schema")
            elif prop.get("maxItems") != 0:      # a primitive never drawn: any item schema would do
                problems += _differences(prop, theirs["properties"][name], f"{where}.{name}")
    if ours.get("type") == "array" and ours.get("maxItems") != 0:
        problems += _differences(ours["items"], theirs["items"], f"{where}[]")
    return problems


def test_our_schema_follows_the_viewers_rules_and_is_a_subset_of_the_official_one():
    assert schema_problems(SCENE_SCHEMA) == []
    official = official_schema("foxglove.SceneUpdate")
    assert official["title"] == SCENE_SCHEMA["title"] == "foxglove.SceneUpdate"
    assert _differences(SCENE_SCHEMA, official, "") == []
    mutated = copy.deepcopy(SCENE_SCHEMA)
    cube = mutated["properties"]["entities"]["items"]["properties"]["cubes"]["items"]
    cube["properties"] = {**cube["properties"], "size": {**cube["properties"]["size"], "title": "foxglove.Point3"},
                          "radius": {"type": "number"}}
    assert _differences(mutated, official, "") == [
        ".entities[].cubes[].size: title foxglove.Point3 against foxglove.Vector3",
        ".entities[].cubes[].radius: not in the official schema"]
    # every message of the builder meets both schemas (python-jsonschema here; Ajv on the demo log below)
    message = scene_update(5, TWO_AXES, CranePose((0.8, 0.6), 1.2, (0.1, 0.0)), [WALL, BIN], [(0, 0, 1), (1, 0, 1)],
                           [(1.0, 0.0, 1.0)], frozenset({"gone"}))
    jsonschema.Draft202012Validator(SCENE_SCHEMA).validate(message)
    jsonschema.Draft202012Validator(official).validate(message)
    broken = json.loads(json.dumps(message))
    del broken["entities"][0]["models"]
    assert not jsonschema.Draft202012Validator(official).is_valid(broken)


def test_crane_geometry_of_the_configs():
    bridge = crane_geometry(BRIDGE_HOIST)
    assert bridge.y_range_m is not None and bridge.suspension_height_m == BRIDGE_HOIST.crane.suspension_height_m
    assert crane_geometry(HOIST).y_range_m is None
    assert crane_geometry(HOIST).x_range_m == (HOIST.limits.travel_min_m, HOIST.limits.travel_max_m)


def test_the_channel_is_configured():
    assert SCENE_TOPIC in channels(Config()) and channels(Config())[SCENE_TOPIC] is SCENE_SCHEMA
    assert SCENE_TOPIC not in channels(with_overrides(Config(), daemon={"scene_interval_s": 0.0}))


# ------------------------------------------------------------------------------------------- in a demo log

@pytest.fixture(scope="module")
def hoist_log(tmp_path_factory) -> Path:
    """A hoisting demo over the hoist crane's two fixed zones."""
    log_dir = tmp_path_factory.mktemp("scene-hoist")
    asyncio.run(run_demo(HOIST, 1.5, 8.0, log_dir=str(log_dir), hoist=(0.9,)))
    return log_dir


def test_a_demo_log_draws_the_crane_at_its_logged_ticks(hoist_log):
    [path] = log_files(hoist_log)
    assert channel_schemas(path)[SCENE_TOPIC] == SCENE_SCHEMA
    scenes = [(t, m) for _, t, m in read_messages(hoist_log, topics=[SCENE_TOPIC])]
    records = [m for _, _, m in read_messages(hoist_log, topics=[TICK_TOPIC])]
    duration = records[-1]["time_s"] - records[0]["time_s"]
    # one message per interval (0.1 s), within a tick
    assert len(scenes) == pytest.approx(duration / HOIST.daemon.scene_interval_s, abs=2)
    times = [t for t, _ in scenes]
    assert all(0.095e9 <= b - a <= 0.105e9 for a, b in itertools.pairwise(times))
    by_time = {round(r["time_s"] * 1e9): r for r in records}
    geometry = crane_geometry(HOIST)
    zones = {f"zone/{z.name}" for z in HOIST.zones}
    assert len(zones) == 2
    moved = 0
    for log_ns, message in scenes:
        entities = _entities(message)
        assert zones <= set(entities)
        record = by_time[log_ns]             # lockstep: the log time is the tick's time
        expected = scene_update(log_ns, geometry, CranePose((record["trolley_position_m"],), record["rope_length_m"],
                                                            (record["swing_angle_rad"],)))
        assert entities["load"] == _entities(expected)["load"]
        moved += record["state"] == "MOVING"
    assert moved > 10
    lowest = min(_entities(m)["load"]["cubes"][0]["pose"]["position"]["z"] for _, m in scenes)
    assert lowest == pytest.approx(HOIST.crane.suspension_height_m - max(r["rope_length_m"] for r in records),
                                   abs=0.02)


def test_every_scene_message_validates_against_the_official_schema_in_ajv(hoist_log):
    [path] = log_files(hoist_log)
    report = node_check(path)
    scenes = sum(1 for _ in read_messages(path, topics=[SCENE_TOPIC]))
    scene = report["topics"][SCENE_TOPIC]
    assert scene["read"] == scene["official"]["read"] == scenes > 50
    assert scene["invalid"] == scene["official"]["invalid"] == 0, report["errors"]
    # the Log panel's channel meets the official foxglove.Log too
    log = report["topics"][LOG_TOPIC]
    assert log["official"]["read"] == log["read"] > 0 and log["official"]["invalid"] == 0, report["errors"]


@pytest.fixture(scope="module")
def plain_log(tmp_path_factory) -> Path:
    """A demo of the built-in crane (the scene on by default)."""
    log_dir = tmp_path_factory.mktemp("scene-plain")
    asyncio.run(run_demo(Config(), 0.6, 6.0, log_dir=str(log_dir)))
    return log_dir


def test_replay_and_rerun_read_a_log_with_the_scene(plain_log, hoist_log):
    assert sum(1 for _ in read_messages(plain_log, topics=[SCENE_TOPIC])) > 50
    summary = subprocess.run([CRANEGW, "replay", str(plain_log)], capture_output=True, text=True, timeout=120)
    assert summary.returncode == 0 and "move 1 to 0.6 m" in summary.stdout, summary.stderr
    for log_dir in (plain_log, hoist_log):       # the rerun skips the scene, as it skips the log lines
        rerun = subprocess.run([CRANEGW, "replay", str(log_dir), "--rerun"], capture_output=True, text=True,
                               timeout=120)
        assert rerun.returncode == 0, rerun.stdout + rerun.stderr
        assert re.search(r"rerun: [1-9]\d+ commands compared, 0 differ", rerun.stdout), rerun.stdout


@pytest.fixture(scope="module")
def cycle_log(tmp_path_factory) -> Path:
    """The picture's sample cycle (the lab crane with a bridge and a hoist over its two zones), on the lockstep rig,
    logged on for half a second after the cycle is over."""
    log_dir = tmp_path_factory.mktemp("scene-cycle")
    cfg = load_config(DEMO_CONFIG)
    rig = RecordingRig(cfg)
    log = DaemonLog(cfg, str(log_dir))
    log.attach(rig)
    rig.run(0.1)
    assert rig.request("enable")["ok"]
    rig.run(0.1)
    assert rig.request("cycle", load_cycle(DEMO_CYCLE, axis_names(cfg), True).as_request(axis_names(cfg)))["ok"]
    assert rig.run_until(lambda: not rig.gw.cycle.running, 120.0), rig.gw.cycle.status()
    rig.run(0.5)
    log.close()
    assert [e["state"] for e in rig.gw.cycle.status()["entries"]] == ["reached"] * 4
    return log_dir


@pytest.mark.slow
def test_a_cycle_draws_its_targets_and_paths_until_it_ends_and_the_picture_draws_the_messages(cycle_log, tmp_path):
    cfg = load_config(DEMO_CONFIG)
    cycle = load_cycle(DEMO_CYCLE, axis_names(cfg), True)
    messages = [(t, m) for _, t, m in read_messages(cycle_log, topics=[SCENE_TOPIC])]
    expected = [c for e in cycle.entries for c in (*e.position_m, e.hook_height_m)]
    assert len(expected) == 3 * len(cycle.entries)         # two axes: x, y, z
    with_targets = [t for t, m in messages if "targets" in _entities(m)]
    assert with_targets and all(
        [c for s in _entities(m)["targets"]["spheres"] for c in _xyz(s["pose"]["position"])] == pytest.approx(expected)
        for t, m in messages if t in with_targets)
    # the cycle ends: its targets are deleted once, by id, and not drawn again
    [(ended, last)] = [(t, m) for t, m in messages if any(d["id"] == "targets" for d in m["deletions"])]
    assert ended > max(with_targets) and "targets" not in _entities(last)
    # a path while a leg is under way (one per leg: lifts over the zones), deleted between the legs' dwells
    paths = [t for t, m in messages if "path" in _entities(m)]
    path_deleted = [t for t, m in messages if any(d["id"] == "path" for d in m["deletions"])]
    assert len(path_deleted) >= len(cycle.entries) - 1 and paths
    highest = max(p["z"] for _, m in messages if "path" in _entities(m) for p in _entities(m)["path"]["lines"][0]
                  ["points"])
    rack = next(z for z in cfg.zones if z.name == "rack")
    assert highest >= rack.top_m + rack.margin_m
    # the picture is what the messages say at a moment: the entities a viewer shows then (the load over the rack)
    over_rack = next(t for t, m in messages if "path" in _entities(m) and
                     rack.x_m[0] <= _entities(m)["load"]["cubes"][0]["pose"]["position"]["x"] <= rack.x_m[1])
    shown, trail = scene_at(messages, over_rack)
    assert {"targets", "path", "load", "zone/rack"} <= set(shown) and len(trail) > 100
    assert shown == _entities(dict(messages)[over_rack])       # every message is the whole scene
    out = tmp_path / "scene.png"
    assert picture(cycle_log, out, (over_rack - messages[0][0]) / 1e9) == shown
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and out.stat().st_size > 20_000


# --------------------------------------------------------------------------------------------- the live view

def test_the_live_view_carries_the_scene():
    rig = RecordingRig(load_config(ROOT / "config/hoist.yaml"))
    live = LiveView("127.0.0.1:0", rig.cfg)
    live.hooks(rig.cfg).attach(rig)
    client = FoxgloveClient(live.port)
    try:
        channel = client.channels[SCENE_TOPIC]
        assert (channel["schemaName"], channel["encoding"], channel["schemaEncoding"]) == \
            ("foxglove.SceneUpdate", "json", "jsonschema")
        assert json.loads(channel["schema"]) == SCENE_SCHEMA
        client.subscribe(SCENE_TOPIC)
        time.sleep(0.3)                                 # the subscription reaches the server's threads
        rig.run(0.6)
        got = client.messages(4)
    finally:
        client.close()
        live.close()
    official = jsonschema.Draft202012Validator(official_schema("foxglove.SceneUpdate"))
    for topic, _, message in got:
        assert topic == SCENE_TOPIC
        official.validate(message)
        assert {"girder", "trolley", "rope", "load", "zone/fixture", "zone/rack"} <= set(_entities(message))


@pytest.mark.slow
def test_cranegw_run_streams_the_scene_to_a_live_viewer(tmp_path):
    """`cranegw run --foxglove` (lockstep, on a hub with the simulated drive, the hoist crane and its zones): a
    viewer subscribed to /scene gets scenes that meet the official schema; a move draws its path."""
    config = str(ROOT / "config/hoist.yaml")
    port = _free_port()
    procs = []
    with running_hub() as channel:
        bus = f"remote:{channel}"
        try:
            procs.append(subprocess.Popen([str(Path(CRANEGW).with_name("sim-drive")), "--config", config, "--bus", bus,
                                           "--lockstep"], stderr=subprocess.DEVNULL))
            procs.append(subprocess.Popen([CRANEGW, "run", "--config", config, "--bus", bus, "--tick-source",
                                           "lockstep", "--socket", str(tmp_path / "gw.sock"), "--log-dir",
                                           str(tmp_path / "logs"), "--foxglove", str(port)],
                                          stderr=subprocess.DEVNULL))
            deadline = time.monotonic() + 30
            while True:
                try:
                    client = FoxgloveClient(port)
                    break
                except OSError:
                    assert time.monotonic() < deadline, "no live view"
                    time.sleep(0.2)
            client.subscribe(SCENE_TOPIC)
            time.sleep(0.3)
            env = {**os.environ, "CRANEGW_SOCKET": str(tmp_path / "gw.sock")}
            for command in (["enable"], ["move", "1.5"]):
                deadline = time.monotonic() + 30
                while subprocess.run([CRANEGW, *command], env=env, capture_output=True, timeout=30).returncode:
                    assert time.monotonic() < deadline, command
                    time.sleep(0.3)
            got = client.messages(10)
            while not any("path" in _entities(m) for _, _, m in got) and len(got) < 300:
                got += client.messages(10)          # the scenes queued since the subscription, then the move's
            client.close()
        finally:
            for proc in procs:
                proc.terminate()
                proc.wait(20)
    official = jsonschema.Draft202012Validator(official_schema("foxglove.SceneUpdate"))
    for topic, _, message in got:
        assert topic == SCENE_TOPIC
        official.validate(message)
        assert {"girder", "trolley", "rope", "load", "zone/fixture", "zone/rack"} <= set(_entities(message))
    assert any("path" in _entities(message) for _, _, message in got)


# ------------------------------------------------------------------------------------------------ the layout

def test_the_layout_is_json_and_names_only_what_the_log_has():
    layout = json.loads((ROOT / "docs/foxglove-layout.json").read_text())
    panels = layout["configById"]
    assert {key.split("!")[0] for key in panels} == {"3D", "Plot", "StateTransitions", "RawMessages", "RosOut"}

    def leaves(node: object) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(panels)
    three_d = panels["3D!crane"]
    assert three_d["followTf"] == FRAME_ID and set(three_d["topics"]) == {SCENE_TOPIC}
    cfg = BRIDGE_HOIST
    schemas = channels(cfg)
    tick_fields = set(tick_schema(("trolley", "bridge"), hoist=True)["properties"])
    named = [SCENE_TOPIC, panels["RawMessages!event"]["topicPath"], panels["RosOut!log"]["topicToRender"]]
    for key, panel in panels.items():
        for entry in panel.get("paths", []):
            topic, field = entry["value"].split(".", 1)
            assert topic == TICK_TOPIC and field in tick_fields, (key, entry["value"])
            named.append(topic)
    assert set(named) <= set(schemas) and {EVENT_TOPIC, LOG_TOPIC, TICK_TOPIC, SCENE_TOPIC} <= set(named)
    assert schemas[panels["RosOut!log"]["topicToRender"]]["title"] == "foxglove.Log"
