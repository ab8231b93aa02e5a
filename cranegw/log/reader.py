"""Reading the daemon's logs: a rotated set (or a directory) as one run, every intact chunk of a damaged file.

`read_messages` yields in log-time order; `read_in_sequence` in the order the daemon logged (its
sequence numbers), which is what a rerun needs. The reader dispatches on each channel's encoding: a JSON
channel's messages are yielded as they are; a block of frames (`cranegw.log.frameblock`, protobuf) as the
JSON messages it holds, each with its own log time, publish time and sequence number. A damaged chunk is
skipped and reading goes on at the next intact one (`cranegw.log.integrity`); what was lost goes into a
`LogHealth` the caller passes. A file cut short by SIGKILL loses its last, unfinished chunk.
"""

from __future__ import annotations

import heapq
import logging
import os
from collections.abc import Iterable, Iterator
from io import BytesIO
from pathlib import Path
from typing import Any

import orjson
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Metadata, Schema
from mcap.records import Message as McapMessage

from cranegw.log import rotation
from cranegw.log.encoding import decode_message
from cranegw.log.frameblock import BLOCK_NAME, block_class, block_frame_count, block_messages
from cranegw.log.integrity import LogFile, LogHealth, chunk_records
from cranegw.log.mcapfile import MSG_FIELDS, MSG_FIXED, RECORD_HEADER

PathsOrDir = str | os.PathLike | Iterable[str | os.PathLike]
logger = logging.getLogger(__name__)


def log_files(paths_or_dir: PathsOrDir) -> list[Path]:
    """The MCAP files of a directory (or given as paths), in the order they were written."""
    items = [paths_or_dir] if isinstance(paths_or_dir, (str, os.PathLike)) else list(paths_or_dir)
    files: list[Path] = []
    for item in map(Path, items):
        if item.is_dir():
            files += sorted(item.glob("*.mcap"), key=lambda p: rotation.log_sort_key(p.name))
        else:
            files.append(item)
    return files


def _records(path: Path, health: LogHealth | None = None) -> Iterator[Any]:
    """The records of a file's data section (header, schemas, channels, metadata, chunks), damage skipped."""
    for _offset, record in LogFile(path, health).records():
        yield record


class Channels:
    """The channels of one file as read so far: channel id → topic, and the block class of a block channel.
    A channel in another encoding is only an error when its messages are asked for (`check`)."""

    def __init__(self) -> None:
        self.schemas: dict[int, Schema] = {}
        self.topics: dict[int, str] = {}
        self.blocks: dict[int, Any] = {}
        self.unreadable: dict[int, str] = {}

    def add(self, record: Channel | Schema) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
            return
        schema = self.schemas.get(record.schema_id)
        if record.message_encoding == "protobuf" and schema is not None and schema.name == BLOCK_NAME:
            self.blocks[record.id] = block_class(schema.data)
        elif record.message_encoding != "json":
            self.unreadable[record.id] = (f"channel {record.topic}: {record.message_encoding} messages of schema "
                                          f"{schema.name if schema else record.schema_id!r} are not a cranegw log's")
        self.topics[record.id] = record.topic

    def check(self, channel_id: int) -> None:
        """Raise for a channel whose messages this reader cannot give as JSON."""
        if channel_id in self.unreadable:
            raise ValueError(self.unreadable[channel_id])


def _parse_in_chunk(opcode: int, data: bytes) -> Channel | Schema:
    return (Channel if opcode == Opcode.CHANNEL else Schema).read(ReadDataStream(BytesIO(data)))


def _file_messages(path: Path, topics: frozenset[str] | None, start_ns: int | None, end_ns: int | None,
                   counts: dict[str, int] | None = None, count_marker: bytes | None = None,
                   health: LogHealth | None = None) -> Iterator[tuple[int, int, str, bytes]]:
    """(log time, order, topic, data) of one file in log-time order; topics in `counts` are counted there
    (the occurrences of `count_marker` in each message, or one per message). Damaged chunks are skipped
    (reported into `health`).

    Messages are held back until a chunk starting later is read, so the order is exact as long as no
    message is older than the start of a chunk written before it (the writer closes chunks in time).
    """
    wanted: dict[int, str] = {}            # channel id → topic, for the channels asked for
    counting = frozenset(counts or ())
    lo = -1 if start_ns is None else start_ns
    hi = 1 << 64 if end_ns is None else end_ns
    whole = start_ns is None and end_ns is None
    pending: list[tuple[int, int, str, bytes]] = []
    order = 0
    known = Channels()

    def channel(record: Channel | Schema) -> None:
        known.add(record)
        if isinstance(record, Channel) and (topics is None or record.topic in topics):
            known.check(record.id)
            wanted[record.id] = record.topic

    def block(cls: Any, topic: str, data: bytes) -> None:
        nonlocal order
        if topic in counting:
            counts[topic] += block_frame_count(cls, data) if whole else sum(
                len(message["frames"]) for _, log_time, _, message in block_messages(cls, data)
                if lo <= log_time < hi)
            return
        for _, log_time, _, message in block_messages(cls, data):
            if lo <= log_time < hi:
                heapq.heappush(pending, (log_time, order, topic, orjson.dumps(message)))
                order += 1

    log = LogFile(path, health)
    for offset, record in log.records():
        if isinstance(record, (Channel, Schema)):
            channel(record)
        elif isinstance(record, Chunk):
            while pending and pending[0][0] < record.message_start_time:
                yield heapq.heappop(pending)
            if record.message_start_time >= hi or record.message_end_time < lo:
                continue
            body = log.body(offset, record)
            if body is None:
                continue
            # the records walked inline, not by `chunk_records`: a generator step per record costs a tenth
            # of replaying an hour
            pos, size = 0, len(body)
            while pos + 9 <= size:
                opcode, length = RECORD_HEADER.unpack_from(body, pos)
                begin, end = pos + 9, pos + 9 + length
                if end > size:
                    break
                pos = end
                if opcode == Opcode.MESSAGE:
                    channel_id, _seq, log_time, _pub = MSG_FIELDS.unpack_from(body, begin)
                    topic = wanted.get(channel_id)
                    if topic is None:
                        continue
                    if channel_id in known.blocks:
                        block(known.blocks[channel_id], topic, body[begin + MSG_FIXED:end])
                        continue
                    if not lo <= log_time < hi:
                        continue
                    if topic in counting:
                        counts[topic] += body.count(count_marker, begin + MSG_FIXED, end) if count_marker else 1
                        continue
                    heapq.heappush(pending, (log_time, order, topic, body[begin + MSG_FIXED:end]))
                    order += 1
                elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                    channel(_parse_in_chunk(opcode, body[begin:end]))
        elif isinstance(record, McapMessage):
            topic = wanted.get(record.channel_id)
            if topic is not None and record.channel_id in known.blocks:
                block(known.blocks[record.channel_id], topic, record.data)
                continue
            if topic is None or not lo <= record.log_time < hi:
                continue
            if topic in counting:
                counts[topic] += record.data.count(count_marker) if count_marker else 1
                continue
            heapq.heappush(pending, (record.log_time, order, topic, record.data))
            order += 1
    while pending:
        yield heapq.heappop(pending)


def read_raw_messages(paths_or_dir: PathsOrDir, topics: Iterable[str] | None = None,
                      start_ns: int | None = None, end_ns: int | None = None,
                      counts: dict[str, int] | None = None, count_marker: bytes | None = None,
                      health: LogHealth | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(topic, log_time_ns, JSON bytes) of a rotated set as one run, in log-time order; [start_ns, end_ns).
    A block of frames yields the messages it holds, each at its own log time.

    Messages of the topics that are keys of `counts` are only counted into it (nothing decoded nor
    ordered: counting the frames of an hour costs a fraction of yielding them): each adds the number of
    times `count_marker` occurs in it (e.g. a key every item of a batch has), or 1 without one. A damaged
    chunk is skipped and every intact one read; what was lost goes into `health`, or is logged as a warning.
    """
    wanted = frozenset(topics) if topics is not None else None
    report = LogHealth() if health is None else health
    iterators = [
        ((log_time, index, order, topic, data) for log_time, order, topic, data
         in _file_messages(path, wanted, start_ns, end_ns, counts, count_marker, report))
        for index, path in enumerate(log_files(paths_or_dir))
    ]
    for log_time, _index, _order, topic, data in heapq.merge(*iterators):
        yield topic, log_time, data
    if health is None:
        warn_damage(report)


def warn_damage(health: LogHealth) -> None:
    """A damage report for a caller that asked for none (python-can's LogReader, a script): a warning each."""
    for damage in health.damage:
        logger.warning("%s: byte %d: %s", damage.file, damage.offset, damage.what)


def read_messages(paths_or_dir: PathsOrDir, topics: Iterable[str] | None = None,
                  start_ns: int | None = None, end_ns: int | None = None,
                  health: LogHealth | None = None) -> Iterator[tuple[str, int, dict]]:
    """(topic, log_time_ns, message) of a rotated set (or a directory) as one run, in log-time order.

    Only messages with start_ns ≤ log_time < end_ns are read. A damaged chunk is skipped, every intact one
    read (what was lost goes into `health`); a file cut short by SIGKILL loses its last, unfinished chunk.
    """
    for topic, log_time, data in read_raw_messages(paths_or_dir, topics, start_ns, end_ns, health=health):
        yield topic, log_time, decode_message(data)


def read_metadata(path: str | os.PathLike, health: LogHealth | None = None) -> dict[str, dict[str, str]]:
    """The metadata records of one file (name → key/value), e.g. `cranegw.config` and `cranegw.version`;
    read up to its first chunk (they are written before it)."""
    metadata = {}
    for record in _records(Path(path), health):
        if isinstance(record, Chunk):
            break
        if isinstance(record, Metadata):
            metadata[record.name] = dict(record.metadata)
    return metadata


class LogOrderError(ValueError):
    """The messages of a log are not in the order of their sequence numbers (not a cranegw daemon log)."""


def read_in_sequence(paths_or_dir: PathsOrDir, topics: Iterable[str] | None = None,
                     health: LogHealth | None = None) -> Iterator[tuple[int, int, str, bytes]]:
    """(sequence, publish time ns, topic, JSON bytes) of a rotated set in the order the daemon logged them.

    The daemon's sinks number every message; a chunk holds a run of consecutive numbers, grouped by
    channel, so each chunk is put back in order on its own. Messages without a number (0: a drop report)
    are skipped. Raises `LogOrderError` if a chunk reaches back before the one written before it. A damaged
    chunk is skipped (reported into `health` before the next message is yielded).
    """
    wanted = frozenset(topics) if topics is not None else None
    last = 0
    for path in log_files(paths_or_dir):
        known = Channels()
        channels = known.topics
        log = LogFile(path, health)
        for offset, record in log.records():
            if isinstance(record, (Channel, Schema)):
                known.add(record)
                continue
            if not isinstance(record, Chunk):
                continue
            body = log.body(offset, record)
            if body is None:
                continue
            messages = []
            for opcode, begin, pos in chunk_records(body):
                if opcode == Opcode.MESSAGE:
                    channel_id, sequence, _log_time, publish = MSG_FIELDS.unpack_from(body, begin)
                    topic = channels.get(channel_id)
                    if topic is None or (wanted is not None and topic not in wanted):
                        continue
                    known.check(channel_id)
                    if channel_id in known.blocks:
                        messages += [(number, published, topic, orjson.dumps(message)) for number, _, published, message
                                     in block_messages(known.blocks[channel_id], body[begin + MSG_FIXED:pos]) if number]
                    elif sequence:
                        messages.append((sequence, publish, topic, body[begin + MSG_FIXED:pos]))
                elif opcode in (Opcode.CHANNEL, Opcode.SCHEMA):
                    known.add(_parse_in_chunk(opcode, body[begin:pos]))
            messages.sort()
            if messages and messages[0][0] <= last:
                raise LogOrderError(f"{path.name}: message {messages[0][0]} after message {last}")
            if messages:
                last = messages[-1][0]
            yield from messages
