"""MCAP logging: round trip, rotation, size cap, drops, SIGKILL/SIGTERM, python-can plugin, candump export."""

from __future__ import annotations

import base64
import gc
import io
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from cranegw.log import rotation
from cranegw.log.canframes import (
    FRAMES_TOPIC,
    McapCanReader,
    McapCanWriter,
    can_message,
    candump_line,
    export_candump,
    frame_message,
    frame_payload,
    frame_stamp_ns,
    frames_of,
)
from cranegw.log.encoding import encode_message, rounding_plan
from cranegw.log.files import RotatingMcapWriter
from cranegw.log.frameblock import (
    FRAME_SCHEMA,
    FRAMES_SCHEMA,
    FrameBlock,
    block_class,
    block_messages,
    descriptor_set,
    frames_schema,
)
from cranegw.log.mcapfile import MCAP_MAGIC, McapFile
from cranegw.log.metadata import config_from_metadata, run_metadata
from cranegw.log.reader import log_files, read_in_sequence, read_messages, read_metadata
from cranegw.log.sinks import DROPS_TOPIC, ProcessLogSink, ThreadLogSink

T0 = 1_765_616_400_000_000_000  # 2025-12-13T09:00:00Z
TICK_SCHEMA = {
    "title": "test.Tick",
    "type": "object",
    "properties": {
        "tick": {"type": "integer"},
        "trolley_position_m": {"type": "number"},
        "force_n": {"type": "number"},
        "planner": {"type": "object", "properties": {"xr_m": {"type": "number"}}},
    },
}
TICK_DECIMALS = {"trolley_position_m": 5, "force_n": 2, "planner": {"xr_m": 4}}
DECIMALS = {"/tick": TICK_DECIMALS}
EVENT_SCHEMA = {"title": "test.Event", "type": "object", "properties": {"kind": {"type": "string"}}}
CHANNELS = {"/tick": TICK_SCHEMA, "/events": EVENT_SCHEMA, FRAMES_TOPIC: FRAMES_SCHEMA}


def tick(k: int) -> dict:
    return {"tick": k, "trolley_position_m": k * 0.001234567, "force_n": -1.0 / (k + 3),
            "planner": {"xr_m": k * 0.1111111}}


def frames(*msgs: can.Message, direction: str = "rx") -> dict:
    """A frames-channel message holding these frames (gateway time: their bus stamps)."""
    return {"frames": [frame_message(m, direction) for m in msgs]}


def frame(k: int, stamp_ns: int, **kwargs) -> can.Message:
    return can.Message(timestamp=stamp_ns / 1e9, arbitration_id=kwargs.pop("arbitration_id", 0x181),
                       is_extended_id=kwargs.pop("is_extended_id", False), channel="can0",
                       data=kwargs.pop("data", bytes([k & 0xFF, 0xAB, 0xCD])), **kwargs)


class FakeClock:
    def __init__(self, now_ns: int = T0):
        self.now_ns = now_ns

    def __call__(self) -> int:
        return self.now_ns


# --------------------------------------------------------------------------------------- rotation policy

def test_log_file_names_are_timestamped_and_sort_in_writing_order():
    name = rotation.log_file_name(T0, 1)
    assert name == "cranegw-20251213T090000Z-0001.mcap"
    assert rotation.parse_log_file_name(name) == ("cranegw", "20251213T090000Z", 1)
    assert rotation.parse_log_file_name("notes.txt") is None
    names = [rotation.log_file_name(T0 + 5_000_000_000, 3), rotation.log_file_name(T0, 2),
             rotation.log_file_name(T0, 10), "other.mcap"]
    assert sorted(names, key=rotation.log_sort_key) == [
        "cranegw-20251213T090000Z-0002.mcap", "cranegw-20251213T090000Z-0010.mcap",
        "cranegw-20251213T090005Z-0003.mcap", "other.mcap"]
    assert rotation.next_sequence(names) == 11
    assert rotation.next_sequence([]) == 1


def test_rotation_policy_by_size_and_age():
    assert rotation.should_rotate(1000, T0, T0, 1000, None)
    assert not rotation.should_rotate(999, T0, T0 + 10**12, 1000, None)
    assert rotation.should_rotate(0, T0, T0 + 60_000_000_000, None, 60.0)
    assert not rotation.should_rotate(0, T0, T0 + 59_999_999_999, None, 60.0)


def test_size_cap_deletes_oldest_but_never_the_current_file():
    files = [("a", 40), ("b", 40), ("c", 40), ("d", 40)]
    assert rotation.files_to_delete(files, 100, keep="d") == ["a", "b"]
    assert rotation.files_to_delete(files, 1000, keep="d") == []
    assert rotation.files_to_delete(files, None, keep="d") == []
    assert rotation.files_to_delete([("a", 40), ("d", 500)], 100, keep="d") == ["a"]


# --------------------------------------------------------------------------------------------- encoding

def test_frame_message_has_the_can_msgs_frame_fields_and_direction():
    msg = frame(7, T0 + 123_456_789, is_rx=False)
    out = frame_message(msg, "tx", 250_000)
    assert out == {"header": {"stamp": {"sec": T0 // 10**9, "nsec": 123_457_000}, "frame_id": "can0"},
                   "id": 0x181, "is_rtr": False, "is_extended": False, "is_error": False, "dlc": 3,
                   "data": "B6vNAAAAAAA=", "direction": "tx", "offset_ns": 250_000}
    assert base64.b64decode(out["data"]) == bytes([7, 0xAB, 0xCD, 0, 0, 0, 0, 0])
    assert set(out) == set(FRAME_SCHEMA["properties"])
    back = can_message(out)
    assert back.equals(msg, timestamp_delta=1e-6) and not back.is_rx
    # the interface and the stamp can be given (the daemon names its bus; lockstep stamps crane time)
    named = frame_message(msg, "tx", frame_id="vcan0", stamp_s=12.5)
    assert named["header"] == {"stamp": {"sec": 12, "nsec": 500_000_000}, "frame_id": "vcan0"}
    # the gateway time of a frame: the message's publish time plus its offset
    assert frames_of({"frames": [out]}, 2_000_000_000) == [(2_000_250_000, out)]
    # a frame logged before base64 (a list of bytes, one frame per message) still reads
    old = {**out, "data": [7, 0xAB, 0xCD, 0, 0, 0, 0, 0]}
    del old["offset_ns"]
    [(at_ns, again)] = frames_of(old, 2_000_000_000)
    assert frame_payload(again) == bytes([7, 0xAB, 0xCD]) and at_ns == 2_000_000_000
    with pytest.raises(ValueError):
        frame_message(msg, "sideways", 0.0)
    with pytest.raises(ValueError):
        frame_message(can.Message(is_fd=True, data=bytes(12)), "rx", 0.0)


def test_encoding_writes_declared_decimals_and_leaves_out_what_does_not_exist():
    plan = rounding_plan(TICK_DECIMALS, TICK_SCHEMA)
    assert plan == {"trolley_position_m": 5, "force_n": 2, "planner": {"xr_m": 4}}
    data = encode_message(plan, {"tick": 3, "trolley_position_m": 1.5, "force_n": float("nan"),
                                 "planner": {"xr_m": 0.123456}, "note": "a\"b", "target_m": None})
    assert data == b'{"tick":3,"trolley_position_m":1.50000,"planner":{"xr_m":0.1235},"note":"a\\"b"}'
    assert json.loads(data)["trolley_position_m"] == 1.5
    # deeper down (free-form event data) a non-finite number is null
    assert encode_message({}, {"x": float("inf"), "y": [1.0, float("-inf")], "z": {"old": None}}) == \
        b'{"y":[1.0,null],"z":{"old":null}}'
    with pytest.raises(ValueError, match="integer 0"):
        rounding_plan({"tick": 3}, TICK_SCHEMA)         # decimals of an integer property
    with pytest.raises(ValueError, match="x: decimals"):
        rounding_plan({"x": 2}, TICK_SCHEMA)            # a field the schema does not have


def test_a_block_of_frames_gives_back_every_message_as_logged(tmp_path):
    """The frames block (protobuf columns per chunk) of odd frames: remote frames with a DLC, an error frame,
    extended identifiers, one identifier with payloads of several lengths, the protocol's reading with a
    COB-ID above int32, messages of several frames, log times stepping back (the wall clock)."""
    decoded_schema = frames_schema(decoded=True)
    sdo = {"service": "SDO response", "node": 2, "object": "1800:01", "command": "upload", "data": 0x80000182}
    pdo = {"service": "TPDO1", "node": 2, "objects": [{"object": "6041:00", "name": "Statusword", "value": 0x1237},
                                                      {"object": "6077:00", "name": "Torque", "value": -120}]}
    logged = []
    for k in range(40):
        msgs = [frame(k, T0 + k * 5_000_000 + 10, data=bytes(range(k % 9)), arbitration_id=0x181),
                frame(k, T0 + k * 5_000_000 + 20, is_remote_frame=True, dlc=k % 9, data=b"", arbitration_id=0x602),
                frame(k, T0 + k * 5_000_000 + 30, is_extended_id=True, arbitration_id=0x18FF50E5, data=b"\xff" * 8)]
        if k % 7 == 0:
            msgs.append(frame(k, T0 + k * 5_000_000 + 40, is_error_frame=True, arbitration_id=0x4, data=b"\x00\x08"))
        message = {"frames": [frame_message(m, "rx" if i % 2 else "tx", 1000 * i) for i, m in enumerate(msgs)]}
        message["frames"][0]["decoded"] = sdo if k % 2 else pdo
        log_time = T0 + k * 5_000_000 - (3_000_000 if k == 20 else 0)
        logged.append((FRAMES_TOPIC, log_time, message, T0 + k * 5_000_000 + 7, 2 * k + 1))
        logged.append(("/tick", T0 + k * 5_000_000, tick(k), T0 + k * 5_000_000, 2 * k + 2))
    writer = RotatingMcapWriter(tmp_path, {**CHANNELS, FRAMES_TOPIC: decoded_schema}, clock_ns=FakeClock())
    for topic, log_time, message, publish, sequence in logged:
        writer.write(topic, log_time, message, publish, sequence)
        if sequence % 30 == 0:
            writer.flush()
    writer.close()
    frames_logged = [(t, m) for topic, t, m, _, _ in logged if topic == FRAMES_TOPIC]
    assert sorted((t, json.dumps(m, sort_keys=True)) for topic, t, m in read_messages(tmp_path, [FRAMES_TOPIC])) == \
        sorted((t, json.dumps(m, sort_keys=True)) for t, m in frames_logged)
    assert [(sequence, publish, topic, json.loads(data)) for sequence, publish, topic, data
            in read_in_sequence(tmp_path, [FRAMES_TOPIC])] == \
        [(sequence, publish, topic, message) for topic, _, message, publish, sequence in logged
         if topic == FRAMES_TOPIC]
    with open(writer.path, "rb") as f:
        summary = make_reader(f).get_summary()
    [frames_id] = [c.id for c in summary.channels.values() if c.topic == FRAMES_TOPIC]
    assert summary.statistics.channel_message_counts[frames_id] == summary.statistics.chunk_count == 3  # a block each


def test_a_frame_the_block_cannot_hold_is_refused_whole_and_the_block_stays_readable():
    block = FrameBlock(descriptor_set())
    good = frames(frame(1, T0))
    block.add(T0, T0, 1, good)
    unpadded = frames(frame(2, T0 + 1000), frame(3, T0 + 2000))
    unpadded["frames"][1]["data"] = base64.b64encode(b"\x03\xab\xcd\x01\0\0\0\0").decode()  # a byte past its DLC
    with pytest.raises(ValueError, match="not its dlc bytes"):
        block.add(T0 + 1000, T0 + 1000, 2, unpadded)
    extra = frames(frame(5, T0 + 2500))
    extra["frames"][0]["colour"] = "red"                                      # not a field of FRAME_SCHEMA
    with pytest.raises(ValueError, match="colour not a field"):
        block.add(T0 + 2500, T0 + 2500, 3, extra)
    unknown = frames(frame(4, T0 + 3000))
    unknown["frames"][0]["decoded"] = {"service": "SYNC", "colour": "red"}       # not a key of DECODED_SCHEMA
    with pytest.raises(AttributeError, match="colour"):
        block.add(T0 + 3000, T0 + 3000, 3, unknown)
    assert list(block_messages(block_class(descriptor_set()), block.take())) == [(1, T0, T0, good)]


# ------------------------------------------------------------------------------------------- round trip

def test_round_trip_through_the_background_logger(tmp_path):
    meta = run_metadata()
    with ThreadLogSink(tmp_path, CHANNELS, meta, clock_ns=FakeClock(), decimals=DECIMALS) as logger:
        for k in range(300):
            t = T0 + k * 5_000_000
            assert logger.log("/tick", t, tick(k))
            logger.log(FRAMES_TOPIC, t, frames(frame(k, t - 100_000)))
        logger.log("/events", T0 + 7, {"kind": "target_change"})
        with pytest.raises(KeyError):
            logger.log("/nope", T0, {})
    assert logger.dropped == 0
    [path] = logger.paths
    assert path.name == "cranegw-20251213T090000Z-0001.mcap"
    got = list(read_messages(tmp_path))
    assert len(got) == 601
    assert [t for _, t, _ in got] == sorted(t for _, t, _ in got)
    ticks = [m for topic, _, m in got if topic == "/tick"]
    assert ticks[10] == {"tick": 10, "trolley_position_m": round(10 * 0.001234567, 5),
                         "force_n": round(-1 / 13, 2), "planner": {"xr_m": round(1.111111, 4)}}
    logged = [f for topic, _, m in got if topic == FRAMES_TOPIC for f in m["frames"]]
    assert [frame_payload(f)[0] for f in logged] == [k & 0xFF for k in range(300)]
    assert got[2] == ("/events", T0 + 7, {"kind": "target_change"})  # after both messages at T0
    assert read_metadata(path)["cranegw.version"] == meta["cranegw.version"]
    # the mcap library itself reads the finished file: summary, statistics, JSON-schema channels, and the
    # frames of the one chunk as one protobuf block
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == 300 + 1 + 1
        assert {(c.topic, c.message_encoding, summary.schemas[c.schema_id].encoding)
                for c in summary.channels.values()} == {
            ("/tick", "json", "jsonschema"), ("/events", "json", "jsonschema"), (DROPS_TOPIC, "json", "jsonschema"),
            (FRAMES_TOPIC, "protobuf", "protobuf")}
        assert sum(1 for _ in reader.iter_messages(topics=["/tick"])) == 300


def test_config_goes_in_as_metadata_and_comes_back(tmp_path):
    from cranegw.config import Config, config_from_mapping, config_to_mapping

    cfg = Config()
    writer = RotatingMcapWriter(tmp_path, CHANNELS, run_metadata(cfg), clock_ns=FakeClock())
    writer.close()
    meta = read_metadata(writer.path)
    assert json.loads(meta["cranegw.config"]["controller.kp_n_m"]) == cfg.controller.kp_n_m
    assert config_to_mapping(config_from_mapping(config_from_metadata(meta))) == config_to_mapping(cfg)


@pytest.mark.parametrize("indexed", [False, True])
def test_files_are_read_the_same_by_the_mcap_library(tmp_path, indexed):
    writer = RotatingMcapWriter(tmp_path, CHANNELS, indexed=indexed, clock_ns=FakeClock())
    for k in range(50):
        writer.write("/tick", T0 + k, tick(k))
        writer.write(FRAMES_TOPIC, T0 + k, frames(frame(k, T0 + k)))
        if k % 10 == 9:
            writer.flush()
    writer.close()
    ours = [(topic, t, json.dumps(m)) for topic, t, m in read_messages(writer.path)]
    with open(writer.path, "rb") as f:
        reader = make_reader(f)
        assert (len(reader.get_summary().chunk_indexes) == 5) is indexed
        theirs = [(c.topic, m.log_time, json.dumps(json.loads(m.data))) for _, c, m in reader.iter_messages()
                  if c.message_encoding == "json"]
        # the frames, one block per chunk, decoded from the descriptor the file carries
        theirs += [(c.topic, log_time, json.dumps(message)) for s, c, m in reader.iter_messages()
                   if c.message_encoding == "protobuf" for _, log_time, _, message in block_messages(
                       block_class(s.data), m.data)]
    assert sorted(ours) == sorted(theirs) and len(ours) == 100


def test_an_open_file_keeps_about_100_bytes_and_no_python_object_per_chunk_for_its_summary():
    """A file open for an hour in real time closes ~3600 chunks: their chunk indexes wait for the summary
    as the records they will be, and the pending message index holds no object per message."""
    out = io.BytesIO()
    file = McapFile(out)
    file.start("test")
    channel = file.add_channel("/tick", TICK_SCHEMA)

    def chunks(n: int, first: int) -> None:
        for k in range(first, first + n):
            for m in range(20):
                file.add_message(channel, T0 + 1000 * k + m, json.dumps(tick(k)).encode(), group=m % 3)
            file.flush_chunk()

    chunks(10, 0)
    gc.collect()
    blocks, summary = sys.getallocatedblocks(), file.summary_bytes
    chunks(300, 10)
    gc.collect()
    assert sys.getallocatedblocks() - blocks < 30               # not one per chunk
    assert (file.summary_bytes - summary) / 300 < 128
    file.finish()
    reader = make_reader(io.BytesIO(out.getvalue()))
    indexes = reader.get_summary().chunk_indexes
    assert len(indexes) == 310 and [c.message_start_time for c in indexes] == [T0 + 1000 * k for k in range(310)]
    assert [m.log_time for _, _, m in reader.iter_messages()] == [T0 + 1000 * k + m for k in range(310)
                                                                   for m in range(20)]


def test_time_window_and_topics(tmp_path):
    writer = RotatingMcapWriter(tmp_path, CHANNELS, clock_ns=FakeClock())
    for k in range(100):
        writer.write("/tick", T0 + k * 1000, tick(k))
        writer.write("/events", T0 + k * 1000, {"kind": str(k)})
        if k % 20 == 19:
            writer.flush()
    writer.close()
    got = list(read_messages(tmp_path, topics=["/events"], start_ns=T0 + 30_000, end_ns=T0 + 45_000))
    assert [m["kind"] for _, _, m in got] == [str(k) for k in range(30, 45)]


# ---------------------------------------------------------------------------------------------- rotation

def test_rotation_by_size_reads_back_as_one_run(tmp_path):
    clock = FakeClock()
    writer = RotatingMcapWriter(tmp_path, CHANNELS, max_file_bytes=3000, max_file_age_s=None,
                                        max_total_bytes=None, zstd_level=1, clock_ns=clock)
    for k in range(2000):
        clock.now_ns = T0 + k * 5_000_000
        writer.write("/tick", clock.now_ns, tick(k))
        if k % 100 == 99:
            writer.flush()
    writer.close()
    files = log_files(tmp_path)
    assert len(files) >= 3 and files == writer.paths
    assert all(rotation.parse_log_file_name(p.name) for p in files)
    assert [rotation.parse_log_file_name(p.name)[2] for p in files] == list(range(1, len(files) + 1))
    for path in files:  # every file finished: footer and summary
        with open(path, "rb") as f:
            assert make_reader(f).get_summary() is not None
        assert read_metadata(path)["cranegw.log"]["run_start_ns"] == str(T0)
    assert [m["tick"] for _, _, m in read_messages(tmp_path)] == list(range(2000))
    assert [m["tick"] for _, _, m in read_messages(reversed(files))] == list(range(2000))


def test_rotation_by_age_uses_the_injected_clock_for_names(tmp_path):
    clock = FakeClock()
    writer = RotatingMcapWriter(tmp_path, CHANNELS, max_file_bytes=None, max_file_age_s=60.0,
                                        clock_ns=clock)
    for second in range(0, 150, 10):
        clock.now_ns = T0 + second * 1_000_000_000
        writer.write("/tick", clock.now_ns, tick(second))
        writer.flush()
    writer.close()
    assert [p.name for p in writer.paths] == ["cranegw-20251213T090000Z-0001.mcap",
                                              "cranegw-20251213T090100Z-0002.mcap",
                                              "cranegw-20251213T090200Z-0003.mcap"]
    assert read_metadata(writer.paths[1])["cranegw.log"]["previous_file"] == writer.paths[0].name
    first = [m["tick"] for _, _, m in read_messages(writer.paths[0])]
    assert first == [0, 10, 20, 30, 40, 50, 60]


def test_size_cap_deletes_the_oldest_files(tmp_path):
    foreign = tmp_path / "notes.mcap"
    foreign.write_bytes(b"x" * 100_000)
    clock = FakeClock()
    writer = RotatingMcapWriter(tmp_path, CHANNELS, max_file_bytes=2000, max_file_age_s=None,
                                max_total_bytes=25000, zstd_level=1, clock_ns=clock)
    for k in range(3000):
        clock.now_ns = T0 + k * 5_000_000
        writer.write("/tick", clock.now_ns, tick(k))
        if k % 50 == 49:
            writer.flush()
    writer.close()
    left = [p for p in log_files(tmp_path) if p != foreign]
    assert len(writer.paths) > len(left) >= 2
    assert left == writer.paths[-len(left):]  # the newest survive
    assert sum(p.stat().st_size for p in left) <= 25000
    assert foreign.exists()  # not ours: never deleted
    ticks = [m["tick"] for topic, _, m in read_messages(left) if topic == "/tick"]
    assert ticks[-1] == 2999 and ticks == list(range(ticks[0], 3000))


# ------------------------------------------------------------------------------------------------- drops

def test_a_stalled_writer_drops_and_counts_and_logs_the_count(tmp_path, monkeypatch):
    release = threading.Event()
    real_write_batch = ThreadLogSink._write_batch

    def stalled(self):
        release.wait(10)
        real_write_batch(self)

    monkeypatch.setattr(ThreadLogSink, "_write_batch", stalled)
    logger = ThreadLogSink(tmp_path, CHANNELS, queue_size=10, clock_ns=FakeClock())
    t_start = time.perf_counter()
    accepted = [logger.log("/tick", T0 + k, tick(k)) for k in range(50)]
    assert time.perf_counter() - t_start < 0.05  # never blocked on the stalled writer
    assert accepted == [True] * 10 + [False] * 40
    assert logger.dropped == 40
    release.set()
    logger.close()
    got = list(read_messages(tmp_path))
    assert [m["tick"] for topic, _, m in got if topic == "/tick"] == list(range(10))
    assert [m for topic, _, m in got if topic == DROPS_TOPIC] == [{"dropped_total": 40, "queue_capacity": 10}]


# -------------------------------------------------------------------------------------- SIGKILL, SIGTERM

WRITER_SCRIPT = textwrap.dedent("""
    import signal, sys, time
    from cranegw.log.sinks import ProcessLogSink, ThreadLogSink
    schema = {"title": "t", "type": "object", "properties": {"tick": {"type": "integer"}}}
    kind = ProcessLogSink if sys.argv[2] == "process" else ThreadLogSink
    logger = kind(sys.argv[1], {"/tick": schema})
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    print("ready", flush=True)
    k = 0
    start = time.monotonic()
    while not stop:
        logger.log("/tick", time.time_ns(), {"tick": k})
        k += 1
        if k % 100 == 0:
            print("logged", k, flush=True)
        time.sleep(max(0.0, start + k * 0.005 - time.monotonic()))
    logger.close()
    print("closed", k, flush=True)
""")


def start_writer(log_dir: Path, kind: str = "thread") -> subprocess.Popen:
    proc = subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(log_dir), kind], stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1])})
    assert proc.stdout.readline().strip() == "ready"
    return proc


@pytest.mark.slow
def test_after_sigkill_everything_but_the_last_second_is_read(tmp_path):
    proc = start_writer(tmp_path)
    time.sleep(2.9)  # just before the third flush: a flush interval over 1.3 s would lose > 1.3 s
    killed_ns = time.time_ns()
    proc.send_signal(signal.SIGKILL)
    proc.wait(10)
    [path] = log_files(tmp_path)
    with open(path, "rb") as f:
        tail = f.read()[-8:]
    assert tail != MCAP_MAGIC  # cut short: no footer
    got = list(read_messages(path))
    ticks = [m["tick"] for _, _, m in got]
    assert ticks == list(range(len(ticks)))  # nothing before the damage is missing
    last_ns = got[-1][1]
    # at most the last second (plus the writer's 20 ms batching and scheduling slack) is lost
    assert killed_ns - last_ns < 1.3e9, (killed_ns - last_ns) / 1e9
    assert len(ticks) > 300


@pytest.mark.slow
def test_sigterm_finishes_the_file_with_summary(tmp_path):
    proc = start_writer(tmp_path)
    time.sleep(1.0)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0
    assert out.split()[-2] == "closed"
    written = int(out.split()[-1])
    [path] = log_files(tmp_path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == written
    assert [m["tick"] for _, _, m in read_messages(path)] == list(range(written))


@pytest.mark.slow
def test_process_writer_finishes_the_file_even_when_its_parent_is_killed(tmp_path):
    proc = start_writer(tmp_path, "process")
    time.sleep(1.5)
    proc.send_signal(signal.SIGKILL)
    out, _ = proc.communicate(timeout=10)
    logged = max(int(line.split()[1]) for line in out.splitlines() if line.startswith("logged"))
    deadline = time.monotonic() + 10
    while True:  # the orphaned writer reads the pipe to its end, then writes summary and footer
        [path] = log_files(tmp_path)
        if path.read_bytes().endswith(MCAP_MAGIC) or time.monotonic() > deadline:
            break
        time.sleep(0.05)
    with open(path, "rb") as f:
        assert make_reader(f).get_summary() is not None
    ticks = [m["tick"] for _, _, m in read_messages(path)]
    assert ticks == list(range(len(ticks))) and len(ticks) >= logged


def test_process_writer_round_trip_and_drops_when_stalled(tmp_path):
    logger = ProcessLogSink(tmp_path, CHANNELS, run_metadata(), pipe_bytes=65536)
    for k in range(100):
        assert logger.log("/tick", T0 + k * 5_000_000, tick(k))
    time.sleep(1.0)  # the writer has started and drained the pipe
    os.kill(logger._process.pid, signal.SIGSTOP)  # a deliberately stalled writer
    try:
        accepted = [logger.log("/tick", T0 + (100 + k) * 5_000_000, tick(100 + k)) for k in range(2000)]
        assert logger.queued > 60_000  # the pipe is (nearly) full
    finally:
        os.kill(logger._process.pid, signal.SIGCONT)
    assert not all(accepted) and logger.dropped == accepted.count(False) > 0
    deadline = time.monotonic() + 10
    while logger.queued and time.monotonic() < deadline:
        time.sleep(0.01)
    assert logger.queued == 0
    logger.close()
    got = list(read_messages(tmp_path))
    ticks = [m["tick"] for topic, _, m in got if topic == "/tick"]
    assert ticks[:100] == list(range(100)) and len(ticks) == 100 + accepted.count(True)
    assert ticks == [k for k, ok in enumerate([True] * 100 + accepted) if ok]
    drops = [m["dropped_total"] for topic, _, m in got if topic == DROPS_TOPIC]
    assert drops[-1] == logger.dropped
    assert logger.paths == log_files(tmp_path)


def test_a_dead_process_writer_is_not_backlogged_for_ever(tmp_path):
    # lockstep waits while the writer is backlogged: a writer that died must not hold it up for ever
    logger = ProcessLogSink(tmp_path, CHANNELS, run_metadata(), pipe_bytes=65536)
    time.sleep(1.0)                                   # started and reading
    os.kill(logger._process.pid, signal.SIGSTOP)
    try:
        for k in range(2000):
            logger.log("/tick", T0 + k * 5_000_000, tick(k))
        assert logger.backlogged()                    # stalled with a full pipe: the producer waits
    finally:
        os.kill(logger._process.pid, signal.SIGKILL)
    logger._process.wait(10)
    assert not logger.backlogged()
    logger.close()          # a dead writer is an outage, not an exception: the health says so
    health = logger.health()
    assert not health["writing"] and health["cause"] == "writer_died" and "SIGKILL" in health["reason"]
    assert health["lost"] > 0


def test_damaged_tail_is_tolerated_at_every_cut(tmp_path):
    writer = RotatingMcapWriter(tmp_path, CHANNELS, clock_ns=FakeClock())
    for k in range(40):
        writer.write("/tick", T0 + k, tick(k))
        if k % 10 == 9:
            writer.flush()
    writer.close()
    data = writer.path.read_bytes()
    counts = set()
    for cut in range(0, len(data), max(1, len(data) // 200)):
        damaged = tmp_path / "cut" / "x.mcap"
        damaged.parent.mkdir(exist_ok=True)
        damaged.write_bytes(data[:cut])
        ticks = [m["tick"] for _, _, m in read_messages(damaged)]
        assert ticks == list(range(len(ticks)))
        counts.add(len(ticks))
    assert counts == {0, 10, 20, 30, 40}


# -------------------------------------------------------------------------------------------- python-can

def test_python_can_logger_and_logreader_use_our_entry_points(tmp_path):
    path = tmp_path / "bus.mcap"
    sent = [
        frame(1, T0 + 1_000_000),
        frame(2, T0 + 2_000_000, arbitration_id=0x1ABCDEF0, is_extended_id=True, data=bytes(range(8))),
        frame(3, T0 + 3_000_000, is_remote_frame=True, data=b"", dlc=4, is_rx=False),
        can.Message(timestamp=(T0 + 4_000_000) / 1e9, is_error_frame=True, arbitration_id=0x4, channel="can0",
                    data=bytes(8), is_extended_id=False),
    ]
    with can.Logger(path) as logger:
        assert isinstance(logger, McapCanWriter)
        for msg in sent:
            logger.on_message_received(msg)
    with can.LogReader(path) as reader:
        assert isinstance(reader, McapCanReader)
        got = list(reader)
    assert len(got) == len(sent)
    for a, b in zip(got, sent, strict=True):
        assert a.equals(b, timestamp_delta=1e-6), (a, b)
        assert a.is_rx == b.is_rx


@pytest.mark.slow
def test_python_can_player_replays_our_file(tmp_path):
    path = tmp_path / "bus.mcap"
    with can.Logger(path) as logger:
        for k in range(5):
            logger.on_message_received(frame(k, T0 + k * 1_000_000))
    proc = subprocess.run([sys.executable, "-m", "can.player", "-i", "virtual", "-c", "test-player", "-v", str(path)],
                          capture_output=True, text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count("ID:      181") == 5


# ------------------------------------------------------------------------------------------------ candump

def test_candump_export_format(tmp_path):
    listed = [
        frame_message(frame(0, 1_699_999_999_123_456_000, data=bytes.fromhex("DEADBEEF")), "rx"),
        frame_message(frame(0, 1_699_999_999_200_000_000, arbitration_id=0x1ABCDEF0, is_extended_id=True,
                            data=b"\x01"), "tx"),
        frame_message(frame(0, 1_699_999_999_300_000_000, is_remote_frame=True, data=b"", dlc=2), "rx"),
        frame_message(frame(0, 1_699_999_999_400_000_000, data=b""), "rx"),
        frame_message(can.Message(timestamp=1_699_999_999.5, is_error_frame=True, arbitration_id=0x80,
                                  is_extended_id=False, channel="can1", data=bytes(8)), "rx"),
    ]
    lines = [candump_line(f) for f in listed]
    assert lines == [
        "(1699999999.123456) can0 181#DEADBEEF R",
        "(1699999999.200000) can0 1ABCDEF0#01 T",
        "(1699999999.300000) can0 181#R2 R",
        "(1699999999.400000) can0 181# R",
        "(1699999999.500000) can1 20000080#0000000000000000",
    ]
    writer = RotatingMcapWriter(tmp_path / "logs", CHANNELS, clock_ns=FakeClock())
    # logged out of bus-time order (a frame that arrived while a tick computed comes after its sent frame)
    writer.write(FRAMES_TOPIC, frame_stamp_ns(listed[0]), {"frames": [listed[1], listed[0]]})
    writer.write("/tick", T0, tick(0))
    writer.close()
    out = io.StringIO()
    assert export_candump(tmp_path / "logs", out) == 2
    assert out.getvalue() == lines[0] + "\n" + lines[1] + "\n"
    # python-can's own candump reader understands the export, direction marks included
    exported = tmp_path / "out.log"
    exported.write_text(out.getvalue())
    back = list(can.LogReader(exported))
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id, m.is_rx) for m in back] == [
        (0x181, bytes.fromhex("DEADBEEF"), False, True), (0x1ABCDEF0, b"\x01", True, False)]
    assert math.isclose(back[0].timestamp, 1699999999.123456, abs_tol=1e-6)


def test_a_channel_in_a_foreign_encoding_is_an_error_only_when_its_messages_are_asked_for(tmp_path):
    path = tmp_path / "foreign.mcap"
    with open(path, "wb") as out:
        mcap = McapFile(out)
        mcap.start("test")
        ticks = mcap.add_channel("/tick", TICK_SCHEMA)
        foreign = mcap.add_channel_record("/camera", "foxglove.CompressedImage", "protobuf", b"", "protobuf")
        mcap.add_message(ticks, T0, json.dumps(tick(1)).encode())
        mcap.add_message(foreign, T0, b"\x0a\x00")
        mcap.finish()
    assert [m for _, _, m in read_messages(path, ["/tick"])] == [json.loads(json.dumps(tick(1)))]
    with pytest.raises(ValueError, match=r"/camera: protobuf messages of schema 'foxglove\.CompressedImage'"):
        list(read_messages(path))
    with pytest.raises(ValueError, match="not a cranegw log's"):
        list(read_in_sequence(path, ["/camera"]))


class _RecordingSink:
    """A sink that keeps every message as handed over (what the live view gets)."""

    dropped = 0

    def __init__(self):
        self.messages: list[tuple[str, int, dict, int]] = []

    def log(self, topic, log_time_ns, message, publish_time_ns=None):
        self.messages.append((topic, log_time_ns, message, publish_time_ns))
        return True

    def close(self):
        pass


@pytest.mark.parametrize("writer", ["process", "thread"])
def test_the_daemon_logs_hooks_give_the_same_messages_as_the_live_views_in_the_same_order(tmp_path, writer):
    # the writers take the frames as rows and a lockstep run's ticks several at a time: the file must still
    # hold every message as the hooks' dicts, numbered in the order of the hooks (an event between ticks,
    # frames pending at the close)
    from cranegw.config import load_config, with_overrides
    from cranegw.gateway.events import Event
    from cranegw.log.daemonlog import LOCKSTEP_HOLD_TICKS, DaemonLog

    cfg = with_overrides(load_config(None), daemon={"tick_source": "lockstep"})
    log, live = DaemonLog(cfg, str(tmp_path), writer), _RecordingSink()
    view = DaemonLog.over(live, cfg)
    ticks = 2 * LOCKSTEP_HOLD_TICKS + 3
    for tick in range(ticks):
        t = tick * 0.005
        for hook in (log, view):
            hook.frame(t, can.Message(arbitration_id=0x100, data=bytes([tick % 256, 1, 2]), is_extended_id=False),
                       "rx")
            hook.frame(t + 0.001, can.Message(arbitration_id=0x10, data=bytes(6)), "tx:command")
            hook.tick({"tick": tick, "time_s": t})
            if tick == 3:
                hook.event(Event(t, "command", "move to 0.6 m", {"command": "move", "accepted": True}))
    for hook in (log, view):
        hook.frame(ticks * 0.005, can.Message(arbitration_id=0x180, data=bytes(7)), "rx")
        hook.close()
    logged = [(topic, json.loads(data)) for _, _, topic, data in read_in_sequence(str(tmp_path))]
    handed = [(topic, json.loads(json.dumps(message))) for topic, _, message, _ in live.messages]
    assert len(handed) == 2 * ticks + 2 + 1
    assert logged == handed
