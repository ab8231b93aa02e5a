"""The logs as the robotics viewers' users check them: Foxglove's and Lichtblick's schema rules, every message
valid against its schema (python-jsonschema; Ajv through node), @mcap/core's indexed reader, a crash-cut file."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import pytest

from cranegw.cli.demo import run_demo
from cranegw.cli.main import main as cli_main
from cranegw.config import Config, load_config, with_overrides
from cranegw.gateway import GatewayState
from cranegw.log.canframes import FRAMES_TOPIC
from cranegw.log.daemonlog import (
    EVENT_DATA,
    EVENT_DATA_UNTYPED,
    EVENT_TOPIC,
    FOXGLOVE_LOG_SCHEMA,
    LOG_TOPIC,
    TICK_TOPIC,
    DaemonLog,
    channels,
)
from cranegw.log.frameblock import BLOCK_NAME
from cranegw.log.reader import log_files, read_messages, read_raw_messages
from cranegw.log.sinks import DROPS_SCHEMA, DROPS_TOPIC
from devtools.harness import CoreRig
from devtools.viewers import channel_schemas, node_check, protobuf_channels, schema_problems, violations

ROOT = Path(__file__).resolve().parents[1]
TWO_AXIS = load_config(ROOT / "config/two-axis.yaml")
CANOPEN = with_overrides(Config(), protocol="canopen")
HOIST = load_config(ROOT / "config/hoist.yaml")


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    log_dir = tmp_path_factory.mktemp("viewer-demo")
    asyncio.run(run_demo(Config(), 0.6, 6.0, log_dir=str(log_dir)))
    return log_dir


@pytest.fixture(scope="module")
def two_axis_dir(tmp_path_factory) -> Path:
    log_dir = tmp_path_factory.mktemp("viewer-two-axis")
    asyncio.run(run_demo(TWO_AXIS, (0.6, 0.4), 6.0, log_dir=str(log_dir)))
    return log_dir


@pytest.fixture(scope="module")
def canopen_dir(tmp_path_factory) -> Path:
    """A CANopen demo: boot by SDO, the CiA 402 handshake, every frame with the protocol's reading."""
    log_dir = tmp_path_factory.mktemp("viewer-canopen")
    asyncio.run(run_demo(CANOPEN, 0.6, 6.0, log_dir=str(log_dir)))
    return log_dir


@pytest.fixture(scope="module")
def hoist_dir(tmp_path_factory) -> Path:
    """A hoisting demo: the rope's fields in every tick record, the rope target among the events."""
    log_dir = tmp_path_factory.mktemp("viewer-hoist")
    asyncio.run(run_demo(HOIST, 0.6, 6.0, log_dir=str(log_dir), hoist=(0.4,)))
    return log_dir


@pytest.fixture(scope="module")
def fault_dir(tmp_path_factory) -> Path:
    """A log of the fault suite's faults on the measured-swing planner: E2E rejections, a lost swing sensor
    (the fallback), a masquerading node that latches FAULT, a refused command, a reset, a new move."""
    log_dir = tmp_path_factory.mktemp("viewer-faults")
    cfg = with_overrides(Config(), planner={"kind": "sun-fang-measured"}, daemon={"swing_loss_reaction": "fallback"})
    rig = CoreRig(cfg)
    log = DaemonLog(rig.cfg, str(log_dir))
    log.attach(rig)
    rig.inject("stop", role="swing", duration=0.02)      # the first ticks have no swing sample yet
    rig.run(0.05)
    assert rig.request("enable")["ok"] and rig.request("move", 0.5)["ok"]
    rig.run(0.3)
    for kind, keys in (("repeat", {"role": "encoder"}), ("flip", {"role": "encoder", "count": 1}),
                       ("drop", {"role": "status", "count": 1}), ("stop", {"role": "swing", "duration": 0.1})):
        rig.inject(kind, **keys)
        rig.run(0.3)
    assert not rig.request("move", 99.0)["ok"]          # refused: beyond the travel limit
    rig.inject("masquerade", duration=0.05)
    rig.run(0.2)
    assert rig.gw.state is GatewayState.FAULT
    assert rig.request("reset")["ok"]
    rig.run(0.2)
    assert rig.request("enable")["ok"] and rig.request("move", 0.2)["ok"]
    rig.run(1.0)
    log.close()
    return log_dir


# ---------------------------------------------------------------------------------------------- the rules

def test_the_rule_check_refuses_what_the_viewers_refuse():
    def problems(prop: dict) -> list[str]:
        return schema_problems({"type": "object", "properties": {"x": prop}})

    assert problems({"type": ["number", "null"]}) == ['x: unsupported type ["number", "null"] (one of boolean, '
                                                       'string, number, integer, object, array)']
    assert problems({"type": "null"})
    assert problems({"type": "number", "multipleOf": 1e-7}) == ["x: keyword 'multipleOf' is not supported"]
    assert problems({"type": "object"}) == ["x: an object needs 'properties' (an empty {} at least)"]
    assert problems({"type": "string", "contentEncoding": "base32"})
    assert problems({"type": "array", "items": {"type": "array", "items": {"type": "number"}}})
    assert problems({"oneOf": [{"title": "A", "const": "a"}]})
    assert problems({"type": "object", "properties": {"y": {"type": ["integer", "null"]}}}) == [
        'x.y: unsupported type ["integer", "null"] (one of boolean, string, number, integer, object, array)']
    assert schema_problems({"type": "array", "items": {"type": "number"}})   # a root must be an object
    assert problems({"type": "number", "description": "s", "minimum": 0}) == []
    assert problems({"type": "string", "contentEncoding": "base64"}) == []
    assert problems({"oneOf": [{"title": "A", "const": 0}, {"title": "B", "const": 1}]}) == []


@pytest.mark.parametrize("crane", ["one axis", "two axes", "CANopen", "hoist"])
def test_every_channel_schema_follows_the_viewers_rules(crane, demo_dir, two_axis_dir, canopen_dir, hoist_dir):
    cfg, log_dir = {"one axis": (Config(), demo_dir), "two axes": (TWO_AXIS, two_axis_dir),
                    "CANopen": (CANOPEN, canopen_dir), "hoist": (HOIST, hoist_dir)}[crane]
    assert schema_problems(DROPS_SCHEMA) == []
    for topic, schema in channels(cfg).items():
        assert schema_problems(schema) == [], topic
    [path] = log_files(log_dir)
    in_file = channel_schemas(path)
    # the frames go in protobuf blocks (their JSON schema is what the live view sends and the reader gives back)
    assert set(in_file) == {*channels(cfg), DROPS_TOPIC} - {FRAMES_TOPIC}
    assert {topic: schema.name for topic, schema in protobuf_channels(path).items()} == {FRAMES_TOPIC: BLOCK_NAME}
    for topic, schema in in_file.items():
        assert schema_problems(schema) == [], topic
    assert in_file[LOG_TOPIC] == FOXGLOVE_LOG_SCHEMA and FOXGLOVE_LOG_SCHEMA["title"] == "foxglove.Log"


@pytest.mark.parametrize("which", ["demo", "two-axis demo", "CANopen demo", "hoisting demo", "faults"])
def test_every_message_validates_against_its_schema(which, demo_dir, two_axis_dir, canopen_dir, hoist_dir,
                                                    fault_dir):
    log_dir = {"demo": demo_dir, "two-axis demo": two_axis_dir, "CANopen demo": canopen_dir,
               "hoisting demo": hoist_dir, "faults": fault_dir}[which]
    seen, failed, examples = violations(log_dir)
    assert failed == Counter() and examples == []
    assert seen[TICK_TOPIC] > 500 and seen[EVENT_TOPIC] == seen[LOG_TOPIC] > 3
    # every key of an event's data is declared (with its type, which the validation above checked), for the
    # viewers' path completion, but for the three whose type depends on the kind
    keys = {key for _, _, m in read_messages(log_dir, topics=[EVENT_TOPIC]) for key in m["data"]}
    assert keys - set(EVENT_DATA) <= set(EVENT_DATA_UNTYPED) and len(keys & set(EVENT_DATA)) >= 3
    if which == "hoisting demo":
        ticks = [m for _, _, m in read_messages(log_dir, topics=[TICK_TOPIC])]
        assert all({"rope_length_m", "planned_rope_length_m", "hoist_setpoint"} <= set(m) for m in ticks)
        assert min(m["rope_length_m"] for m in ticks) < 0.41
    if which == "CANopen demo":
        # the frames carry the protocol's reading: a PDO's objects as a list, one type per field
        decoded = [f["decoded"] for _, _, m in read_messages(log_dir, topics=[FRAMES_TOPIC]) for f in m["frames"]
                   if "decoded" in f]
        assert {"NMT", "SDO request", "SDO response", "SYNC", "TPDO1", "TPDO2", "RPDO1", "heartbeat"} <= \
            {d["service"] for d in decoded}
        assert all(isinstance(o["value"], int) for d in decoded for o in d.get("objects", []))
    if which == "faults":
        events = [m for topic, _, m in read_messages(log_dir, topics=[EVENT_TOPIC])]
        assert {"fault", "sensor", "command"} <= {e["kind"] for e in events}
        # a value that did not exist (the age of a sample not received yet) was left out, not null
        ticks = [m for topic, _, m in read_messages(log_dir, topics=[TICK_TOPIC])]
        absent = [m for m in ticks if "swing_age_s" not in m]
        assert 0 < len(absent) < len(ticks)


def test_events_are_log_lines_with_levels(fault_dir):
    events = [m for _, _, m in read_messages(fault_dir, topics=[EVENT_TOPIC])]
    lines = [m for _, _, m in read_messages(fault_dir, topics=[LOG_TOPIC])]
    assert [(line["message"], line["name"]) for line in lines] == [(e["message"], f"cranegw.{e['kind']}")
                                                                 for e in events]
    levels = {(e["kind"], line["level"]) for e, line in zip(events, lines, strict=True)}
    error, warning, info = 4, 3, 2
    fault_levels = {level for e, line in zip(events, lines, strict=True) if e["kind"] == "fault"
                    for level in [line["level"]] if "cleared" not in e["data"]}
    assert fault_levels == {error}                      # a fault is ERROR
    assert ("sensor", warning) in levels and ("command", info) in levels and ("command", warning) in levels


# ------------------------------------------------------------------------------------- TypeScript readers

@pytest.mark.parametrize("which", ["demo", "hoisting demo"])
def test_the_mcap_core_indexed_reader_reads_every_message_of_a_demo_log(which, demo_dir, hoist_dir):
    [path] = log_files({"demo": demo_dir, "hoisting demo": hoist_dir}[which])
    ours = Counter(topic for topic, _, _ in read_raw_messages(path))
    report = node_check(path)
    frames = report["topics"].pop(FRAMES_TOPIC)
    # one block of frames per chunk, decoded by protobufjs from the file's descriptor: every message in it
    assert frames["messages"] == ours.pop(FRAMES_TOPIC) and frames["read"] == report["chunks"]
    assert frames["frames"] == sum(len(m["frames"]) for _, _, m in read_messages(path, topics=[FRAMES_TOPIC]))
    # the declared types a viewer plots with: an identifier (a COB-ID such as 0x80000182) uint32, times int64
    assert frames["fields"]["id"] == "uint32" and frames["fields"]["stamp_step_ns"] == "sint64"
    assert {topic: counts["read"] for topic, counts in report["topics"].items()} == dict(ours)
    assert all(counts["invalid"] == 0 for counts in [frames, *report["topics"].values()]), report["errors"]
    assert report["statistics"]["messageCount"] == sum(ours.values()) + frames["read"] and report["outOfOrder"] == 0
    assert report["chunks"] == report["statistics"]["chunkCount"] > 1


def test_the_fault_log_reads_and_validates_in_ajv_too(fault_dir):
    for path in log_files(fault_dir):
        report = node_check(path)
        assert all(counts["invalid"] == 0 for counts in report["topics"].values()), report["errors"]


# ------------------------------------------------------------------------------------------ a crash's file

CRASH_SCRIPT = textwrap.dedent("""
    import sys, time
    from cranegw.log.daemonlog import DaemonLog
    from devtools.harness import CoreRig
    rig = CoreRig()
    log = DaemonLog(rig.cfg, sys.argv[1])
    log.attach(rig)
    rig.run(0.05)
    rig.request("enable"); rig.request("move", 0.6)
    start = time.monotonic()
    for k in range(100_000):
        rig.step()
        if k == 100:
            print("logging", flush=True)
        time.sleep(max(0.0, start + k * 0.005 - time.monotonic()))
""")


@pytest.mark.slow
def test_a_file_cut_by_kill_9_is_read_and_recovered_for_the_viewers(tmp_path):
    log_dir, out_dir = tmp_path / "logs", tmp_path / "recovered"
    proc = subprocess.Popen([sys.executable, "-c", CRASH_SCRIPT, str(log_dir)], stdout=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    try:
        assert proc.stdout.readline().strip() == "logging"
        time.sleep(2.5)
        killed_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    [cut] = log_files(log_dir)
    readable = list(read_raw_messages(cut))
    assert killed_ns - readable[-1][1] < 1.3e9          # at most the last second (plus scheduling) lost
    with pytest.raises(RuntimeError, match=r"not indexed|Unable to read footer|too small|magic"):
        node_check(cut)                                  # an indexed reader needs the summary …
    assert cli_main(["replay", str(log_dir), "--recover", str(out_dir)]) == 0
    [copy] = log_files(out_dir)
    report = node_check(copy)                            # … which the copy has: every readable message
    counts = Counter(t for t, _, _ in readable)
    assert report["topics"].pop(FRAMES_TOPIC)["messages"] == counts.pop(FRAMES_TOPIC)
    assert {t: c["read"] for t, c in report["topics"].items()} == dict(counts)
    assert list(read_raw_messages(copy)) == readable
    assert cli_main(["replay", str(out_dir), "--rerun"]) == 0


def test_a_finished_file_is_recovered_whole(demo_dir, tmp_path):
    # a finished file gives its summary's schemas and channels before its header: the copy holds all of it
    [log] = log_files(demo_dir)
    assert cli_main(["replay", str(log), "--recover", str(tmp_path)]) == 0
    [copy] = log_files(tmp_path)
    assert list(read_raw_messages(copy)) == list(read_raw_messages(log))
