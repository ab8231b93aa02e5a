"""MCAP logging: every tick, every CAN frame and every event, in files Foxglove opens and plots as they are.

Writing (`McapLogger`): `log(topic, log_time_ns, message)` appends to a bounded queue and returns at once;
a writer thread serialises (JSON, floats rounded to the `multipleOf` their schema declares), compresses
(zstd) and writes. A full queue drops the message and counts it; the count is itself logged on
`DROPS_TOPIC`. Chunks are closed at least every `flush_interval_s`, so a SIGKILL loses at most that much.
Files rotate by size and age into a directory with timestamped names; a total-size cap deletes the oldest.
`close()` (the daemon's SIGTERM path) drains the queue and finishes the file with its summary.
`McapProcessLogger` has the same interface with the writer in a child process behind a pipe (no GIL shared
with the control loop; it finishes the file even when the daemon is SIGKILLed).

File layout, chosen for size (see bench/logging.py): channels are JSON-schema / JSON; schemas, channels and
metadata (config, software version) are written at the start of every file; chunks hold one second of
messages grouped by channel (and by CAN id) rather than in time order, and carry no message indexes
(16 bytes per message, uncompressed: more than the whole compressed message). Without message indexes a
chunk index would make Foxglove's indexed reader refuse the file, so compact files have no chunk index
either: Foxglove then reads them as unindexed files (whole file into memory; fine for rotated files of
tens of MB). `indexed=True` writes both indexes for seekable, larger files.

Reading (`read_messages`): a rotated set (or a directory) reads as one run in log-time order, and a file
cut short by SIGKILL is read up to the damage.

python-can: `McapCanReader` / `McapCanWriter` make `.mcap` a python-can log format through the
`can.io.message_reader` / `can.io.message_writer` entry points (see pyproject.toml), so
`can.LogReader("x.mcap")`, `can.Logger("x.mcap")` and `python -m can.player x.mcap` work on our frames.
"""

from __future__ import annotations

import collections
import contextlib
import heapq
import json
import math
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib
from collections.abc import Callable, Iterable, Iterator
from importlib.metadata import PackageNotFoundError, version
from io import BytesIO
from pathlib import Path
from typing import IO, Any, TextIO

import can
import orjson
import zstandard
from can.io.generic import MessageReader, SizedMessageWriter
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader

from cranegw import logrotation

FRAMES_TOPIC = "/can/frames"
DROPS_TOPIC = "/log/drops"
DEFAULT_ZSTD_LEVEL = 19
GIL_HANDOVER_S = 1e-4
# about a second of the daemon's logging (5 ms ticks: ~1000 messages, ~250 KiB pickled)
BACKLOG_MESSAGES = 1000
BACKLOG_BYTES = 256 * 1024
# uncompressed bytes at which a chunk is closed whatever its age (a real-time second is ~150 kB)
CHUNK_BYTES = 1_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"
CAN_ERR_FLAG = 0x20000000

PathsOrDir = str | os.PathLike | Iterable[str | os.PathLike]

_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_RECORD_HEADER = struct.Struct("<BQ")
_MSG_FIELDS = struct.Struct("<HIQQ")
_MSG_FIXED = _MSG_FIELDS.size
# What a file cut short (SIGKILL, full disk) raises when read past its end.
_DAMAGE = (McapError, zstandard.ZstdError, struct.error, ValueError, EOFError, UnicodeDecodeError)

FRAME_SCHEMA: dict[str, Any] = {
    "title": "cranegw.CanFrame",
    "description": "A raw CAN frame, field for field ROS can_msgs/Frame, plus the direction seen from the gateway",
    "type": "object",
    "properties": {
        "header": {
            "type": "object",
            "properties": {
                "stamp": {
                    "type": "object",
                    "description": "bus timestamp (µs resolution)",
                    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                },
                "frame_id": {"type": "string", "description": "CAN channel (interface) name"},
            },
        },
        "id": {"type": "integer", "minimum": 0, "description": "arbitration id (11 or 29 bit)"},
        "is_rtr": {"type": "boolean"},
        "is_extended": {"type": "boolean"},
        "is_error": {"type": "boolean"},
        "dlc": {"type": "integer", "minimum": 0, "maximum": 8},
        "data": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 255},
                 "minItems": 8, "maxItems": 8, "description": "payload, zero-padded to 8 bytes"},
        "direction": {"type": "string", "enum": ["rx", "tx"]},
    },
}

DROPS_SCHEMA: dict[str, Any] = {
    "title": "cranegw.LogDrops",
    "description": "messages the log writer could not keep up with and dropped (running total)",
    "type": "object",
    "properties": {"dropped_total": {"type": "integer"}, "queue_capacity": {"type": "integer"}},
}


# ---------------------------------------------------------------------------------------------------- frames

def frame_message(msg: can.Message, direction: str) -> dict:
    """The frames-channel message (ROS can_msgs/Frame fields + direction "rx"/"tx") of a python-can frame.

    The bus timestamp is kept to the microsecond: a float epoch timestamp holds no finer time.
    """
    if direction not in ("rx", "tx"):
        raise ValueError(f"direction must be 'rx' or 'tx', not {direction!r}")
    if msg.is_fd or len(msg.data) > 8:
        raise ValueError("can_msgs/Frame holds classic CAN frames only (at most 8 data bytes)")
    stamp_ns = round(msg.timestamp * 1e6) * 1000
    payload = b"" if msg.is_remote_frame else bytes(msg.data)
    return {
        "header": {"stamp": {"sec": stamp_ns // 1_000_000_000, "nsec": stamp_ns % 1_000_000_000},
                   "frame_id": "" if msg.channel is None else str(msg.channel)},
        "id": msg.arbitration_id,
        "is_rtr": msg.is_remote_frame,
        "is_extended": msg.is_extended_id,
        "is_error": msg.is_error_frame,
        "dlc": msg.dlc,
        "data": list(payload.ljust(8, b"\0")),
        "direction": direction,
    }


def frame_stamp_ns(frame: dict) -> int:
    """The bus timestamp of a frames-channel message, ns since the epoch."""
    stamp = frame["header"]["stamp"]
    return stamp["sec"] * 1_000_000_000 + stamp["nsec"]


def can_message(frame: dict) -> can.Message:
    """The python-can frame of a frames-channel message (inverse of `frame_message`)."""
    dlc = frame["dlc"]
    return can.Message(
        timestamp=frame_stamp_ns(frame) / 1e9,
        arbitration_id=frame["id"],
        is_extended_id=frame["is_extended"],
        is_remote_frame=frame["is_rtr"],
        is_error_frame=frame["is_error"],
        dlc=dlc,
        data=b"" if frame["is_rtr"] else bytes(frame["data"][:dlc]),
        channel=frame["header"]["frame_id"] or None,
        is_rx=frame.get("direction", "rx") == "rx",
    )


def candump_line(frame: dict) -> str:
    """One line of can-utils `candump -l` format: `(1699999999.123456) can0 123#DEADBEEF`."""
    stamp = frame["header"]["stamp"]
    channel = frame["header"]["frame_id"] or "can0"
    if frame["is_error"]:
        ident = f"{CAN_ERR_FLAG | frame['id']:08X}"
    elif frame["is_extended"]:
        ident = f"{frame['id']:08X}"
    else:
        ident = f"{frame['id']:03X}"
    dlc = frame["dlc"]
    rtr = "R" + (f"{dlc:X}" if dlc else "")  # can-utils prints a remote frame's non-zero DLC after R
    payload = rtr if frame["is_rtr"] else bytes(frame["data"][:dlc]).hex().upper()
    return f"({stamp['sec']}.{stamp['nsec'] // 1000:06d}) {channel} {ident}#{payload}"


def export_candump(paths_or_dir: PathsOrDir, out: TextIO, start_ns: int | None = None,
                   end_ns: int | None = None) -> int:
    """Write the logged frames as `candump -l` lines to `out`; returns the number of frames written."""
    count = 0
    for _, _, frame in read_messages(paths_or_dir, topics=[FRAMES_TOPIC], start_ns=start_ns, end_ns=end_ns):
        out.write(candump_line(frame) + "\n")
        count += 1
    return count


# --------------------------------------------------------------------------------------------- serialising

def _decimals_of(step: float, where: str) -> int:
    decimals = round(-math.log10(step))
    if not math.isclose(10.0 ** -decimals, step, rel_tol=1e-9):
        raise ValueError(f"{where}: multipleOf {step} is not a power of ten")
    return decimals


def rounding_plan(schema: dict, where: str = "") -> dict:
    """Field → decimals (or a nested plan) for every number property declaring `multipleOf` (a power of ten).

    The schema states the meaningful precision of a value; rounding to it is most of what keeps the log
    small (a float's noise digits do not compress).
    """
    plan: dict = {}
    for name, prop in schema.get("properties", {}).items():
        if prop.get("type") == "number" and "multipleOf" in prop:
            plan[name] = _decimals_of(prop["multipleOf"], f"{where}{name}")
        elif prop.get("type") == "object":
            sub = rounding_plan(prop, f"{where}{name}.")
            if sub:
                plan[name] = sub
    return plan


def json_safe(value: Any) -> Any:
    """JSON has no NaN or infinity (Foxglove would reject the message): they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
_KEYS: dict[str, str] = {}


def _plain(value: Any) -> str:
    kind = type(value)
    if kind is int:
        return str(value)
    if kind is bool:
        return "true" if value else "false"
    try:
        return _dumps(value)
    except ValueError:
        return _dumps(json_safe(value))


def _json_with_plan(plan: dict, message: dict) -> str:
    parts = []
    for key, value in message.items():
        prefix = _KEYS.get(key)
        if prefix is None:
            prefix = _KEYS.setdefault(key, _dumps(key) + ":") if len(_KEYS) < 10_000 else _dumps(key) + ":"
        rule = plan.get(key)
        if type(rule) is int and type(value) is float and math.isfinite(value):
            # fixed decimals: the same width tick after tick, which zstd matches more cheaply
            parts.append(f"{prefix}{value:.{rule}f}")
        elif type(rule) is dict and type(value) is dict:
            parts.append(prefix + _json_with_plan(rule, value))
        else:
            parts.append(prefix + _plain(value))
    return "{" + ",".join(parts) + "}"


def encode_message(plan: dict, message: dict) -> bytes:
    """Compact JSON of a message; floats of fields in `plan` (see `rounding_plan`) written with exactly
    their declared decimals; NaN and infinities as null."""
    if plan:
        return _json_with_plan(plan, message).encode()
    return _plain(message).encode()


def _software_versions() -> dict[str, str]:
    out = {"python": sys.version.split()[0]}
    for dist in ("cranegw", "python-can", "mcap", "zstandard", "cantools", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "not installed"
    return out


def _flatten(mapping: dict, prefix: str = "") -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in mapping.items():
        if isinstance(value, dict) and value:
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = json.dumps(value)
    return out


def run_metadata(config: Any | None = None) -> dict[str, dict[str, str]]:
    """MCAP metadata for the start of every file: software versions and (if given) the whole config.

    The config is flattened to `section.key` → JSON value (readable as a table in Foxglove's metadata
    view; `config_from_metadata` turns it back into the mapping).
    """
    meta = {"cranegw.version": _software_versions()}
    if config is not None:
        from cranegw.config import config_to_mapping

        meta["cranegw.config"] = {"source": json.dumps(config.source), **_flatten(config_to_mapping(config))}
    return meta


def config_from_metadata(metadata: dict[str, dict[str, str]]) -> dict:
    """The config mapping stored by `run_metadata` (feed it to `cranegw.config.config_from_mapping`)."""
    out: dict = {}
    for key, value in metadata["cranegw.config"].items():
        if key == "source":
            continue
        *parents, leaf = key.split(".")
        node = out
        for parent in parents:
            node = node.setdefault(parent, {})
        node[leaf] = json.loads(value)
    return out


# ----------------------------------------------------------------------------------------------- one file

class McapFile:
    """One MCAP file being written; chunks are closed when the owner says so (`flush_chunk`).

    Our own chunking on mcap's record classes, because mcap.Writer neither lets the zstd level be chosen
    nor a chunk be closed on time.
    """

    def __init__(self, out: IO[bytes], *, zstd_level: int = DEFAULT_ZSTD_LEVEL, indexed: bool = False,
                 library: str = "cranegw"):
        self._out = out
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._indexed = indexed
        self._pending: dict[tuple[int, int], bytearray] = {}  # (channel id, group) → message records
        self._pending_index: dict[tuple[int, int], list[tuple[int, int]]] = {}  # → (log time, offset)
        self._pending_bytes = self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._offset = 0
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = collections.defaultdict(int)
        self._start_time = self._end_time = 0
        self._message_count = self._chunk_count = 0
        self._write(MCAP_MAGIC)
        self._write_record(Header(profile="", library=library))

    @property
    def bytes_written(self) -> int:
        return self._offset

    @property
    def pending_bytes(self) -> int:
        """Uncompressed bytes waiting for the next `flush_chunk`."""
        return self._pending_bytes

    def _write(self, data: bytes) -> None:
        self._out.write(data)
        self._offset += len(data)

    def _write_record(self, record: Any) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._write(builder.end())

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush_chunk()
        offset = self._offset
        builder = RecordBuilder()
        Metadata(name=name, metadata=data).write(builder)
        record = builder.end()
        self._write(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    def add_channel(self, topic: str, schema: dict) -> int:
        """Register a JSON-schema channel (written before any later chunk); returns its channel id."""
        self.flush_chunk()
        schema_record = Schema(id=len(self._schemas) + 1, name=schema.get("title", topic),
                               encoding="jsonschema", data=json.dumps(schema).encode())
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding="json",
                          schema_id=schema_record.id, metadata={})
        self._schemas.append(schema_record)
        self._channels.append(channel)
        self._write_record(schema_record)
        self._write_record(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, group: int = 0) -> None:
        """Add a message to the current chunk; `group` (e.g. the CAN id) orders it within its channel.

        The record is built now, into one buffer per (channel, group), so that closing a chunk costs
        a concatenation of a few buffers, not a loop over a second of messages holding the GIL.
        """
        key = (channel_id, group)
        buffer = self._pending.get(key)
        if buffer is None:
            buffer = self._pending[key] = bytearray()
            self._pending_index[key] = []
        if self._indexed:
            self._pending_index[key].append((log_time_ns, len(buffer)))
        buffer += _MSG_HEADER.pack(Opcode.MESSAGE, _MSG_FIXED + len(data), channel_id, 0, log_time_ns, log_time_ns)
        buffer += data
        self._pending_bytes += len(data) + _MSG_HEADER.size
        if self._chunk_messages == 0:
            self._chunk_start, self._chunk_end = log_time_ns, log_time_ns
        else:
            self._chunk_start = min(self._chunk_start, log_time_ns)
            self._chunk_end = max(self._chunk_end, log_time_ns)
        self._chunk_messages += 1
        self._counts[channel_id] += 1

    def flush_chunk(self) -> None:
        """Compress and write the pending messages as one chunk (grouped by channel, then `group`)."""
        if not self._chunk_messages:
            return
        message_index: dict[int, list[tuple[int, int]]] = collections.defaultdict(list)
        parts = []
        size = 0
        for key in sorted(self._pending):
            if self._indexed:
                message_index[key[0]] += [(t, size + offset) for t, offset in self._pending_index[key]]
            parts.append(self._pending[key])
            size += len(self._pending[key])
        raw = b"".join(parts)
        start, end = self._chunk_start, self._chunk_end
        self._start_time = start if self._message_count == 0 else min(self._start_time, start)
        self._end_time = max(self._end_time, end)
        self._message_count += self._chunk_messages
        self._chunk_count += 1
        self._pending, self._pending_index = {}, {}
        self._pending_bytes = self._chunk_messages = 0
        compressed = self._compressor.compress(raw)
        chunk_offset = self._offset
        builder = RecordBuilder()
        Chunk(compression="zstd", data=compressed, message_start_time=start, message_end_time=end,
              uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)).write(builder)
        chunk_record = builder.end()
        self._write(chunk_record)
        if not self._indexed:
            self._out.flush()
            return
        index_start = self._offset
        offsets = {}
        for channel_id, records in sorted(message_index.items()):
            offsets[channel_id] = self._offset
            records.sort()
            self._write_record(MessageIndex(channel_id=channel_id, records=records))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=len(chunk_record), message_index_offsets=offsets,
            message_index_length=self._offset - index_start, compression="zstd",
            compressed_size=len(compressed), uncompressed_size=len(raw)))
        self._out.flush()

    def finish(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the footer."""
        self.flush_chunk()
        self._write_record(DataEnd(data_section_crc=0))
        summary_start = self._offset
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list) -> None:
            if not records:
                return
            begin = builder.count
            for record in records:
                record.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=builder.count - begin))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._message_count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=self._chunk_count,
            message_start_time=self._start_time, message_end_time=self._end_time,
            channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                  summary_crc=crc))
        self._write(MCAP_MAGIC)
        self._out.flush()


# ------------------------------------------------------------------------------------------ rotating set

class RotatingMcapWriter:
    """Synchronous writer of a rotated set of MCAP files in `log_dir` (no threads: see `McapLogger`).

    `clock_ns` (wall clock, ns since the epoch) names the files and ages them; inject it in tests.
    """

    def __init__(self, log_dir: str | os.PathLike, channels: dict[str, dict],
                 metadata: dict[str, dict[str, str]] | None = None, *,
                 max_file_bytes: int | None = 64_000_000, max_file_age_s: float | None = 3600.0,
                 max_total_bytes: int | None = 2_000_000_000, zstd_level: int = DEFAULT_ZSTD_LEVEL,
                 indexed: bool = False, prefix: str = logrotation.LOG_PREFIX,
                 clock_ns: Callable[[], int] = time.time_ns):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._schemas = dict(channels)
        self._plans = {topic: rounding_plan(schema, f"{topic}: ") for topic, schema in self._schemas.items()}
        self._metadata = dict(metadata or {})
        self._max_file_bytes = max_file_bytes
        self._max_file_age_s = max_file_age_s
        self._max_total_bytes = max_total_bytes
        self._zstd_level = zstd_level
        self._indexed = indexed
        self._prefix = prefix
        self._clock_ns = clock_ns
        self._run_start_ns = clock_ns()
        self._file: McapFile | None = None
        self._stream: IO[bytes] | None = None
        self._channel_ids: dict[str, int] = {}
        self._opened_ns = 0
        self.path: Path | None = None
        self.paths: list[Path] = []
        self._open()

    def _our_files(self) -> list[Path]:
        files = [p for p in self.log_dir.iterdir()
                 if (parsed := logrotation.parse_log_file_name(p.name)) and parsed[0] == self._prefix]
        return sorted(files, key=lambda p: logrotation.log_sort_key(p.name))

    def _open(self) -> None:
        now = self._clock_ns()
        previous = self.path
        sequence = logrotation.next_sequence((p.name for p in self.log_dir.iterdir()), self._prefix)
        self.path = self.log_dir / logrotation.log_file_name(now, sequence, self._prefix)
        self._stream = open(self.path, "xb")  # noqa: SIM115 (closed in _close_file)
        self._file = McapFile(self._stream, zstd_level=self._zstd_level, indexed=self._indexed,
                              library=f"cranegw/{_software_versions()['cranegw']}")
        self._opened_ns = now
        self.paths.append(self.path)
        self._file.add_metadata("cranegw.log", {
            "run_start_ns": str(self._run_start_ns), "file_sequence": str(sequence),
            "previous_file": previous.name if previous else ""})
        for name, data in self._metadata.items():
            self._file.add_metadata(name, data)
        self._channel_ids = {topic: self._file.add_channel(topic, schema) for topic, schema in self._schemas.items()}
        self._enforce_cap()

    def _enforce_cap(self) -> None:
        files = [(p.name, p.stat().st_size) for p in self._our_files()]
        for name in logrotation.files_to_delete(files, self._max_total_bytes, keep=self.path.name):
            with contextlib.suppress(FileNotFoundError):
                (self.log_dir / name).unlink()

    def _close_file(self) -> None:
        self._file.finish()
        self._stream.close()
        self._file = None

    def add_channel(self, topic: str, schema: dict) -> None:
        """A channel registered after the start (it is registered in every later file too)."""
        self._schemas[topic] = schema
        self._plans[topic] = rounding_plan(schema, f"{topic}: ")
        self._channel_ids[topic] = self._file.add_channel(topic, schema)

    def write(self, topic: str, log_time_ns: int, message: dict) -> None:
        """Serialise one message into the current chunk (KeyError for an unregistered topic); a chunk that
        reaches `CHUNK_BYTES` is closed at once, so a producer faster than real time (lockstep) cannot grow
        it with its speed."""
        data = encode_message(self._plans[topic], message)
        group = message.get("id", 0)
        self._file.add_message(self._channel_ids[topic], log_time_ns, data,
                               group if isinstance(group, int) else 0)
        if self._file.pending_bytes >= CHUNK_BYTES:
            self._file.flush_chunk()

    def flush(self) -> None:
        """Close the current chunk (it is on disk, readable after a SIGKILL) and rotate if it is time."""
        self._file.flush_chunk()
        if logrotation.should_rotate(self._file.bytes_written, self._opened_ns, self._clock_ns(),
                                     self._max_file_bytes, self._max_file_age_s):
            self._close_file()
            self._open()

    def close(self) -> None:
        """Finish the current file (summary and footer)."""
        if self._file is not None:
            self._close_file()
            self._enforce_cap()


# ------------------------------------------------------------------------------------- background logger

class McapLogger:
    """The non-blocking logger of the daemon: `log()` queues, a writer thread writes a `RotatingMcapWriter`.

    Ownership: a message dict passed to `log()` is serialised later, in the writer thread; the caller must
    not change it afterwards (build a fresh dict per tick).

    The writer thread works in batches every `batch_interval_s` and sleeps `GIL_HANDOVER_S` after every 8
    messages, so a control loop waking up waits for the GIL at most the time of 8 messages (~0.1 ms), not
    the interpreter's switch interval (5 ms by default); compression and file writes release the GIL.
    The writer thread runs at `writer_nice` so that it yields the CPU to the control loop.
    """

    def __init__(self, log_dir: str | os.PathLike, channels: dict[str, dict],
                 metadata: dict[str, dict[str, str]] | None = None, *, queue_size: int = 20_000,
                 flush_interval_s: float = 1.0, batch_interval_s: float = 0.02, writer_nice: int = 10,
                 clock_ns: Callable[[], int] = time.time_ns, **writer_options: Any):
        channels = {DROPS_TOPIC: DROPS_SCHEMA, **channels}
        self._topics = frozenset(channels)
        self._queue: collections.deque = collections.deque()
        self._queue_size = queue_size
        self._flush_interval_s = flush_interval_s
        self._batch_interval_s = batch_interval_s
        self._clock_ns = clock_ns
        self._writer_nice = writer_nice
        self.dropped = 0
        self._dropped_logged = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self.writer = RotatingMcapWriter(log_dir, channels, metadata, clock_ns=clock_ns, **writer_options)
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def log(self, topic: str, log_time_ns: int, message: dict) -> bool:
        """Queue a message; False (and counted in `dropped`) when the queue is full. Never blocks."""
        if topic not in self._topics:
            raise KeyError(f"topic {topic!r} is not registered with the logger")
        if len(self._queue) >= self._queue_size:
            self.dropped += 1
            return False
        self._queue.append((topic, log_time_ns, message))
        return True

    @property
    def queued(self) -> int:
        """Messages waiting for the writer thread."""
        return len(self._queue)

    def backlogged(self) -> bool:
        """More than `BACKLOG_MESSAGES` wait (a producer that can wait, lockstep, should); never once the
        writer thread has died (nothing would drain the queue: `close()` reports the failure)."""
        return len(self._queue) > BACKLOG_MESSAGES and self._thread.is_alive()

    @property
    def paths(self) -> list[Path]:
        """The files written so far (the last is the one being written)."""
        return list(self.writer.paths)

    def _write_batch(self) -> None:
        # only what is queued now: a producer that keeps the queue from emptying (lockstep) must not keep
        # the writer from closing its chunks (the chunk buffer grew without bound)
        queue, write = self._queue, self.writer.write
        for n in range(1, len(queue) + 1):
            topic, log_time, message = queue.popleft()
            write(topic, log_time, message)
            if n % 8 == 0:
                # Hand the GIL to a control loop that is waiting for it. sleep(0) would not: the writer
                # usually takes the GIL back before the waiting thread runs, which then waits out the
                # switch interval (5 ms). 0.1 ms is long enough for the hand-over.
                time.sleep(GIL_HANDOVER_S)

    def _log_drops(self) -> None:
        dropped = self.dropped
        if dropped != self._dropped_logged:
            self.writer.write(DROPS_TOPIC, self._clock_ns(),
                              {"dropped_total": dropped, "queue_capacity": self._queue_size})
            self._dropped_logged = dropped

    def _run(self) -> None:
        # A nicer writer thread: when the CPUs are busy the control loop gets them first (zstd at level 19
        # costs ~15 % of a core). Raising one's own niceness needs no privilege; Linux applies it per thread.
        with contextlib.suppress(OSError, AttributeError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self._writer_nice)
        try:
            next_flush = time.monotonic() + self._flush_interval_s
            while not self._stop.is_set():
                self._stop.wait(self._batch_interval_s)
                self._write_batch()
                if time.monotonic() >= next_flush:
                    self._log_drops()
                    self.writer.flush()
                    next_flush = time.monotonic() + self._flush_interval_s
            self._write_batch()
            self._log_drops()
        except BaseException as exc:  # the control loop must keep running; close() reports it
            self.error = exc
        finally:
            try:
                self.writer.close()
            except Exception as exc:
                self.error = self.error or exc

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, finish the file (summary, index) and stop; re-raises a writer failure and
        says so when the writer could not finish in time (never a silently unfinished file)."""
        self._stop.set()
        self._thread.join(timeout_s)
        if self.error is not None:
            raise RuntimeError("MCAP log writer failed") from self.error
        if self._thread.is_alive():
            raise RuntimeError(f"MCAP log writer did not finish within {timeout_s:g} s "
                               f"({len(self._queue)} messages still queued); {self.writer.path} is unfinished")

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class McapProcessLogger:
    """`McapLogger`'s interface with the writer in a child process, fed through a non-blocking pipe.

    `log()` pickles the message and writes it to the pipe (a few µs); a full pipe drops and counts. The
    control loop then shares neither the GIL nor a lock with the writer: a writer thread that holds the
    GIL when the OS preempts it (a loaded machine) makes the control loop wait for it; a process cannot.
    If this process dies (even by SIGKILL), the child reads the pipe to its end and finishes the file.

    Messages pickled to more than PIPE_BUF (4 KiB) cannot be written atomically: when the pipe cannot take
    one whole, `log()` waits for room (large messages are events, not ticks).
    """

    _PIPE_BUF = 4096

    def __init__(self, log_dir: str | os.PathLike, channels: dict[str, dict],
                 metadata: dict[str, dict[str, str]] | None = None, *, pipe_bytes: int = 1 << 20,
                 flush_interval_s: float = 1.0, writer_nice: int = 10, **writer_options: Any):
        channels = {DROPS_TOPIC: DROPS_SCHEMA, **channels}
        self._topics = frozenset(channels)
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._prefix = writer_options.get("prefix", logrotation.LOG_PREFIX)
        self._first_sequence = logrotation.next_sequence((p.name for p in self.log_dir.iterdir()), self._prefix)
        self.dropped = 0
        self._dropped_logged = 0
        self._next_drop_report = 0.0
        self.error: BaseException | None = None
        # A plain child interpreter reading its stdin (not multiprocessing: no fork of a threaded daemon,
        # no re-import of the parent's __main__).
        read_fd, self._fd = os.pipe()
        import fcntl

        with contextlib.suppress(OSError):
            fcntl.fcntl(self._fd, 1031, pipe_bytes)  # F_SETPIPE_SZ: the pipe is the bounded queue
        self._pipe_bytes = fcntl.fcntl(self._fd, 1032)  # F_GETPIPE_SZ: what it got (the limit may refuse more)
        package_root = str(Path(__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        self._process = subprocess.Popen(
            [sys.executable, "-c", "from cranegw.mcaplog import _writer_process; _writer_process()"],
            stdin=read_fd, env=env, close_fds=True)
        os.close(read_fd)
        self._write_fully(_frame_record((str(self.log_dir), channels, metadata, flush_interval_s, writer_nice,
                                         writer_options)))
        os.set_blocking(self._fd, False)

    def log(self, topic: str, log_time_ns: int, message: dict) -> bool:
        """Queue a message; False (and counted in `dropped`) when the pipe is full. Never blocks for ticks."""
        if topic not in self._topics:
            raise KeyError(f"topic {topic!r} is not registered with the logger")
        if self.dropped != self._dropped_logged and time.monotonic() >= self._next_drop_report:
            self._next_drop_report = time.monotonic() + 1.0
            self._send(DROPS_TOPIC, time.time_ns(), {"dropped_total": self.dropped, "queue_capacity": -1})
        return self._send(topic, log_time_ns, message)

    def _send(self, topic: str, log_time_ns: int, message: dict) -> bool:
        record = _frame_record((topic, log_time_ns, message))
        try:
            if len(record) <= self._PIPE_BUF:
                os.write(self._fd, record)  # atomic: all or EAGAIN
            else:
                self._write_fully(record)
        except OSError as exc:
            if not isinstance(exc, BlockingIOError):  # the writer died: all from now on is lost, and counted
                self.error = self.error or exc
            if topic != DROPS_TOPIC:  # a drop report that did not fit is retried later, not counted
                self.dropped += 1
            return False
        if topic == DROPS_TOPIC:
            self._dropped_logged = message["dropped_total"]
        return True

    def _write_fully(self, record: bytes) -> None:
        view = memoryview(record)
        while view:
            try:
                view = view[os.write(self._fd, view):]
            except BlockingIOError:
                if len(view) == len(record):
                    raise
                select.select([], [self._fd], [], 1.0)

    @property
    def queued(self) -> int:
        """Bytes in the pipe not yet read by the writer (0: it has caught up), like `McapLogger.queued`."""
        import fcntl
        import termios

        return struct.unpack("i", fcntl.ioctl(self._fd, termios.FIONREAD, b"\0\0\0\0"))[0]

    def backlogged(self) -> bool:
        """More than half the pipe (at most `BACKLOG_BYTES`) waits (a producer that can wait, lockstep,
        should); never once the writer has died (nothing would drain the pipe: `close()` reports it)."""
        return (self.queued > min(BACKLOG_BYTES, self._pipe_bytes // 2)
                and self.error is None and self._process.poll() is None)

    @property
    def paths(self) -> list[Path]:
        """The files this logger's writer has created so far."""
        return [p for p in log_files(self.log_dir)
                if (parsed := logrotation.parse_log_file_name(p.name)) and parsed[0] == self._prefix
                and parsed[2] >= self._first_sequence]

    def close(self, timeout_s: float = 30.0) -> None:
        """Close the pipe: the writer writes what is queued, finishes the file and exits."""
        if self.dropped != self._dropped_logged:
            os.set_blocking(self._fd, True)
            with contextlib.suppress(OSError):
                self._send(DROPS_TOPIC, time.time_ns(), {"dropped_total": self.dropped, "queue_capacity": -1})
        os.close(self._fd)
        exitcode = self._process.wait(timeout_s)
        if exitcode != 0:
            raise RuntimeError(f"MCAP writer process failed (exit code {exitcode})") from self.error

    def __enter__(self) -> McapProcessLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_exactly(fd: int, size: int) -> bytes:
    data = b""
    while len(data) < size:
        more = os.read(fd, size - len(data))
        if not more:
            raise EOFError("MCAP writer: the pipe closed before the configuration arrived")
        data += more
    return data


def _frame_record(obj: Any) -> bytes:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return len(data).to_bytes(4, "little") + data


def _writer_process() -> None:
    """The child of `McapProcessLogger`: stdin (the pipe) → `RotatingMcapWriter` until the pipe closes."""
    # Ctrl-C and systemd's SIGTERM reach the whole group: the parent decides when logging ends (pipe EOF).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    fd = sys.stdin.fileno()
    size = int.from_bytes(_read_exactly(fd, 4), "little")
    log_dir, channels, metadata, flush_interval_s, nice, writer_options = pickle.loads(_read_exactly(fd, size))
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, nice)
    writer = RotatingMcapWriter(log_dir, channels, metadata, **writer_options)
    buffer = bytearray()
    next_flush = time.monotonic() + flush_interval_s
    try:
        while True:
            ready, _, _ = select.select([fd], [], [], max(0.0, next_flush - time.monotonic()))
            if ready:
                data = os.read(fd, 1 << 20)
                if not data:
                    break
                buffer += data
                pos = 0
                while len(buffer) - pos >= 4:
                    size = int.from_bytes(buffer[pos:pos + 4], "little")
                    if len(buffer) - pos - 4 < size:
                        break
                    writer.write(*pickle.loads(buffer[pos + 4:pos + 4 + size]))
                    pos += 4 + size
                del buffer[:pos]
            if time.monotonic() >= next_flush:
                writer.flush()
                next_flush = time.monotonic() + flush_interval_s
    finally:
        writer.close()


# ------------------------------------------------------------------------------------------------ reading

def log_files(paths_or_dir: PathsOrDir) -> list[Path]:
    """The MCAP files of a directory (or given as paths), in the order they were written."""
    items = [paths_or_dir] if isinstance(paths_or_dir, (str, os.PathLike)) else list(paths_or_dir)
    files: list[Path] = []
    for item in map(Path, items):
        if item.is_dir():
            files += sorted(item.glob("*.mcap"), key=lambda p: logrotation.log_sort_key(p.name))
        else:
            files.append(item)
    return files


def _records(path: Path) -> Iterator[Any]:
    """The top-level records of a file, up to its end or to the first damage (a file cut short)."""
    with open(path, "rb") as stream:
        records = StreamReader(stream, emit_chunks=True, record_size_limit=1 << 30).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except _DAMAGE:
                return
            yield record


def _chunk_body(chunk: Chunk) -> bytes | None:
    """The uncompressed records of a chunk, or None if the chunk is damaged."""
    try:
        if chunk.compression == "zstd":
            body = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "":
            body = chunk.data
        else:
            raise McapError(f"unsupported chunk compression {chunk.compression!r}")
    except zstandard.ZstdError:
        return None
    if len(body) != chunk.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(body) != chunk.uncompressed_crc):
        return None
    return body


def _file_messages(path: Path, topics: frozenset[str] | None, start_ns: int | None, end_ns: int | None,
                   counts: dict[str, int] | None = None) -> Iterator[tuple[int, int, str, bytes]]:
    """(log time, order, topic, data) of one file in log-time order; topics in `counts` are counted there.

    Messages are held back until a chunk starting later is read, so the order is exact as long as no
    message is older than the start of a chunk written before it (the writer closes chunks in time).
    """
    channels: dict[int, str] = {}
    pending: list[tuple[int, int, str, bytes]] = []
    order = 0

    def wanted(channel_id: int, log_time: int) -> str | None:
        topic = channels.get(channel_id)
        if topic is None or (topics is not None and topic not in topics):
            return None
        if (start_ns is not None and log_time < start_ns) or (end_ns is not None and log_time >= end_ns):
            return None
        return topic

    for record in _records(path):
        if isinstance(record, Channel):
            channels[record.id] = record.topic
        elif isinstance(record, Chunk):
            while pending and pending[0][0] < record.message_start_time:
                yield heapq.heappop(pending)
            if (end_ns is not None and record.message_start_time >= end_ns) or (
                    start_ns is not None and record.message_end_time < start_ns):
                continue
            body = _chunk_body(record)
            if body is None:
                break
            pos, size = 0, len(body)
            while pos + 9 <= size:
                opcode, length = _RECORD_HEADER.unpack_from(body, pos)
                begin, pos = pos + 9, pos + 9 + length
                if pos > size:
                    break
                if opcode == Opcode.MESSAGE:
                    channel_id, _seq, log_time, _pub = _MSG_FIELDS.unpack_from(body, begin)
                    if topic := wanted(channel_id, log_time):
                        if counts is not None and topic in counts:
                            counts[topic] += 1
                            continue
                        heapq.heappush(pending, (log_time, order, topic, body[begin + _MSG_FIXED:pos]))
                        order += 1
                elif opcode == Opcode.CHANNEL:
                    channel = Channel.read(ReadDataStream(BytesIO(body[begin:pos])))
                    channels[channel.id] = channel.topic
        elif isinstance(record, McapMessage) and (topic := wanted(record.channel_id, record.log_time)):
            if counts is not None and topic in counts:
                counts[topic] += 1
                continue
            heapq.heappush(pending, (record.log_time, order, topic, record.data))
            order += 1
    while pending:
        yield heapq.heappop(pending)


def decode_message(data: bytes) -> Any:
    """One message body (JSON) as Python values; orjson: an hour of ticks decodes in ~3 s, not ~12 s."""
    return orjson.loads(data)


def read_raw_messages(paths_or_dir: PathsOrDir, topics: Iterable[str] | None = None,
                      start_ns: int | None = None, end_ns: int | None = None,
                      counts: dict[str, int] | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, JSON bytes) of a rotated set as one run, in log-time order; [start_ns, end_ns).

    Messages of the topics that are keys of `counts` are only counted into it (nothing decoded nor
    ordered: counting the frames of an hour costs a fraction of yielding them).
    """
    wanted = frozenset(topics) if topics is not None else None
    iterators = [
        ((log_time, index, order, topic, data) for log_time, order, topic, data
         in _file_messages(path, wanted, start_ns, end_ns, counts))
        for index, path in enumerate(log_files(paths_or_dir))
    ]
    for log_time, _index, _order, topic, data in heapq.merge(*iterators):
        yield topic, log_time, data


def read_messages(paths_or_dir: PathsOrDir, topics: Iterable[str] | None = None,
                  start_ns: int | None = None, end_ns: int | None = None) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time_ns, message) of a rotated set (or a directory) as one run, in log-time order.

    Only messages with start_ns ≤ log_time < end_ns are read. A file cut short by SIGKILL is read up to
    the damage (its last, unfinished chunk is lost).
    """
    for topic, log_time, data in read_raw_messages(paths_or_dir, topics, start_ns, end_ns):
        yield topic, log_time, decode_message(data)


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """The metadata records of one file (name → key/value), e.g. `cranegw.config` and `cranegw.version`."""
    return {r.name: dict(r.metadata) for r in _records(Path(path)) if isinstance(r, Metadata)}


# ---------------------------------------------------------------------------------------------- python-can

class McapCanReader(MessageReader):
    """`can.LogReader("x.mcap")`: the frames channel of a cranegw MCAP file (or log directory)."""

    def __init__(self, file: str | os.PathLike, **kwargs: Any) -> None:
        self._paths = file

    def __iter__(self) -> Iterator[can.Message]:
        for _, _, frame in read_messages(self._paths, topics=[FRAMES_TOPIC]):
            yield can_message(frame)

    def stop(self) -> None:
        """Nothing to release: files are opened per iteration."""


class McapCanWriter(SizedMessageWriter):
    """`can.Logger("x.mcap")`: writes received frames to our frames channel (one file, no rotation).

    A frame's log time is its bus timestamp; chunks are closed every second of log time or 1 MB.
    """

    def __init__(self, file: str | os.PathLike, channel: str = "can0", **kwargs: Any) -> None:
        self._stream = open(file, "wb")  # noqa: SIM115 (closed in stop)
        self._file = McapFile(self._stream, library=f"cranegw/{_software_versions()['cranegw']}")
        self._file.add_metadata("cranegw.version", _software_versions())
        self._channel_id = self._file.add_channel(FRAMES_TOPIC, FRAME_SCHEMA)
        self._default_channel = channel
        self._chunk_start_ns: int | None = None

    def on_message_received(self, msg: can.Message) -> None:
        if msg.channel is None:
            msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                              is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                              is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=msg.data,
                              channel=self._default_channel, is_rx=msg.is_rx, check=False)
        frame = frame_message(msg, "rx" if msg.is_rx else "tx")
        log_time = frame_stamp_ns(frame)
        if self._chunk_start_ns is None:
            self._chunk_start_ns = log_time
        self._file.add_message(self._channel_id, log_time, encode_message({}, frame), msg.arbitration_id)
        if log_time - self._chunk_start_ns >= 1_000_000_000 or self._file.pending_bytes >= CHUNK_BYTES:
            self._file.flush_chunk()
            self._chunk_start_ns = None

    def file_size(self) -> int:
        return self._file.bytes_written + self._file.pending_bytes

    def stop(self) -> None:
        if not self._stream.closed:
            self._file.finish()
            self._stream.close()
