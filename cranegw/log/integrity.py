"""Reading an MCAP file past its damage, and saying what was lost.

A file is walked record by record from its start. Every check the format allows is made: each chunk's
CRC and size, each record's framing, the summary's CRC, the data section's CRC (`DataEnd`), and the data
section against the summary (a chunk's header against its chunk index, the channels, the metadata index).
Where a record does not parse, reading resumes at the next record the summary's chunk and metadata
indexes know; a file without a summary (cut short) is scanned forward for the next chunk whose CRC checks.
Every damaged stretch becomes a `Damage`: its byte offset, what it was, the log-time range lost.
"""

from __future__ import annotations

import bisect
import mmap
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Header, MessageIndex, Metadata, MetadataIndex, Schema, Statistics
from mcap.records import Message as McapMessage

from cranegw.log.mcapfile import MCAP_MAGIC, MSG_FIELDS, RECORD_HEADER

# what a damaged or cut record raises when parsed
PARSE_ERRORS = (McapError, zstandard.ZstdError, struct.error, ValueError, EOFError, UnicodeDecodeError,
                OverflowError, MemoryError)
_FOOTER = struct.Struct("<BQQQI")        # opcode, length (20), summary start, summary offset start, summary CRC
_DATA_END_SIZE = RECORD_HEADER.size + 4
_PARSED = {Opcode.HEADER: Header.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
           Opcode.METADATA: Metadata.read, Opcode.CHUNK: Chunk.read, Opcode.MESSAGE: McapMessage.read}
# the records a data section may hold besides those parsed (skipped unread: message indexes above all)
_SKIPPED = frozenset({Opcode.MESSAGE_INDEX, Opcode.ATTACHMENT})
_PRIVATE = 0x80                          # opcodes from here on are a writer's own records
_MAX_CHUNK_BYTES = 1 << 30
_IN_CHUNK = frozenset({Opcode.MESSAGE, Opcode.CHANNEL, Opcode.SCHEMA})
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8     # a chunk's fields around an empty compression name and no records
_START_TIME = struct.Struct("<Q")        # a chunk's first field


@dataclass
class Damage:
    """One damaged stretch of a log file."""

    file: str
    offset: int                    # byte offset of the damaged record, or where the file ends
    what: str
    resumed_at: int | None = None  # byte offset where reading went on (None: it did not)
    start_ns: int | None = None    # log-time range of the messages lost, where known
    end_ns: int | None = None
    lost: bool = True              # messages were lost (not only an index, a copy or a check value)

    def as_dict(self) -> dict[str, Any]:
        return {"file": self.file, "offset": self.offset, "what": self.what, "resumed_at": self.resumed_at,
                "start_ns": self.start_ns, "end_ns": self.end_ns, "messages_lost": self.lost}


@dataclass
class FileHealth:
    """What reading one file found: its summary, the messages per topic it counts, and the damage."""

    file: str
    summary: str = "intact"                        # "intact", "missing" (cut short) or "damaged"
    expected: dict[str, int] | None = None         # topic → messages, by the summary's statistics
    damage: list[Damage] = field(default_factory=list)


class LogHealth:
    """The health of the files of one read (a rotated set), filled in as they are read."""

    def __init__(self) -> None:
        self.files: dict[str, FileHealth] = {}

    def file(self, path: Path) -> FileHealth:
        """The health of `path`, anew: a file read twice reports once."""
        self.files[str(path)] = FileHealth(str(path))
        return self.files[str(path)]

    @property
    def damage(self) -> list[Damage]:
        return [d for f in self.files.values() for d in f.damage]

    @property
    def damaged(self) -> bool:
        return bool(self.damage) or any(f.summary != "intact" for f in self.files.values())

    def expected(self, topic: str) -> int | None:
        """Messages of `topic` by the summaries, or None if a file has no intact summary."""
        counts = [f.expected for f in self.files.values()]
        if not counts or any(c is None for c in counts):
            return None
        return sum(c.get(topic, 0) for c in counts)

    def as_dict(self) -> dict[str, Any]:
        return {"damaged": self.damaged, "files": [
            {"file": f.file, "summary": f.summary, "damage": [d.as_dict() for d in f.damage]}
            for f in self.files.values()]}


@dataclass
class _Summary:
    start: int                                     # offset of the summary section
    schemas: list[Schema]
    channels: list[Channel]
    statistics: Statistics | None
    chunks: dict[int, ChunkIndex]                  # chunk start offset → its index
    metadata: dict[int, MetadataIndex]

    def resume_points(self) -> list[int]:
        """Offsets where a record is known to start: each chunk, each metadata record and the data end."""
        return sorted({*self.chunks, *self.metadata, self.start - _DATA_END_SIZE})


def chunk_body(chunk: Chunk) -> bytes | None:
    """The uncompressed records of a chunk, or None if it is damaged (does not decompress, its size or CRC is
    wrong, or its compression is one this reader does not know)."""
    if chunk.uncompressed_size > _MAX_CHUNK_BYTES:
        return None
    try:
        if chunk.compression == "zstd":
            body = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        elif chunk.compression == "":
            body = chunk.data
        else:
            return None
    except PARSE_ERRORS:
        return None
    if len(body) != chunk.uncompressed_size or (chunk.uncompressed_crc and zlib.crc32(body) != chunk.uncompressed_crc):
        return None
    if not chunk.uncompressed_crc and not _frames_exactly(body):
        return None
    return body


def _frames_exactly(body: bytes) -> bool:
    """Whether a chunk's body is whole records a chunk holds, to its last byte (the check of a chunk without a
    CRC)."""
    records = list(chunk_records(body))
    return all(opcode in _IN_CHUNK for opcode, _, _ in records) and (records[-1][2] if records else 0) == len(body)


def chunk_records(body: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, start, end) of each record in a chunk's body, up to the first one cut short."""
    pos, size = 0, len(body)
    while pos + RECORD_HEADER.size <= size:
        opcode, length = RECORD_HEADER.unpack_from(body, pos)
        begin, pos = pos + RECORD_HEADER.size, pos + RECORD_HEADER.size + length
        if pos > size:
            return
        yield opcode, begin, pos


def _parse(data: Any, start: int, end: int, reader: Any, length: int | None = None) -> Any:
    stream = ReadDataStream(BytesIO(data[start:end]))
    return reader(stream) if reader is not McapMessage.read else reader(stream, length)


def _read_summary(data: Any, size: int) -> tuple[_Summary | None, str | None]:
    """The summary of a finished file, or None and why not (None: no footer at all, the file is cut short)."""
    if size < 2 * len(MCAP_MAGIC) + _FOOTER.size or data[size - len(MCAP_MAGIC):size] != MCAP_MAGIC:
        footer_at = size - len(MCAP_MAGIC) - _FOOTER.size
        if footer_at > 0 and data[footer_at] == Opcode.FOOTER:
            return None, "the closing magic is damaged"
        return None, None
    footer_at = size - len(MCAP_MAGIC) - _FOOTER.size
    opcode, length, start, offsets_start, crc = _FOOTER.unpack_from(data, footer_at)
    if opcode != Opcode.FOOTER or length != _FOOTER.size - RECORD_HEADER.size:
        return None, "the footer is damaged"
    if not len(MCAP_MAGIC) < start <= footer_at:
        return None, "the footer's summary offset is damaged"
    if crc and zlib.crc32(data[start:footer_at + _FOOTER.size - 4]) != crc:
        return None, "the summary's CRC does not match (the summary or the footer is damaged)"
    summary = _Summary(start, [], [], None, {}, {})
    end = offsets_start if start <= offsets_start <= footer_at else footer_at
    pos = start
    try:
        while pos < end:
            opcode, length = RECORD_HEADER.unpack_from(data, pos)
            begin, pos = pos + RECORD_HEADER.size, pos + RECORD_HEADER.size + length
            if pos > end:
                return None, "a summary record runs past the summary"
            if opcode == Opcode.SCHEMA:
                summary.schemas.append(_parse(data, begin, pos, Schema.read))
            elif opcode == Opcode.CHANNEL:
                summary.channels.append(_parse(data, begin, pos, Channel.read))
            elif opcode == Opcode.STATISTICS:
                summary.statistics = _parse(data, begin, pos, Statistics.read)
            elif opcode == Opcode.CHUNK_INDEX:
                index = _parse(data, begin, pos, ChunkIndex.read)
                summary.chunks[index.chunk_start_offset] = index
            elif opcode == Opcode.METADATA_INDEX:
                index = _parse(data, begin, pos, MetadataIndex.read)
                summary.metadata[index.offset] = index
    except PARSE_ERRORS:
        return None, "a summary record does not parse"
    data_end = start - _DATA_END_SIZE
    if any(not len(MCAP_MAGIC) <= i.chunk_start_offset < i.chunk_start_offset + i.chunk_length <= data_end
           or i.chunk_length <= RECORD_HEADER.size + _CHUNK_FIXED for i in summary.chunks.values()) or any(
            not len(MCAP_MAGIC) <= i.offset < i.offset + i.length <= data_end for i in summary.metadata.values()):
        return None, "an index of the summary points outside the data section"
    return summary, None


class LogFile:
    """One MCAP file read past its damage: `records()` yields (offset, record) of its data section, `body()`
    the verified records of a chunk; the damage found goes into `health` (a `FileHealth`)."""

    def __init__(self, path: Path, health: LogHealth | None = None):
        self.path = path
        self.health = health.file(path) if health is not None else FileHealth(str(path))
        self._summary: _Summary | None = None
        self._read_chunks: set[int] = set()
        self._unchecked_chunks: list[int] = []    # chunks without a CRC (their framing checked only)
        self._last_end_ns: int | None = None      # log time of the end of the last intact chunk
        self._open_gap: Damage | None = None      # a loss whose end is the start of the next intact chunk

    def _damage(self, offset: int, what: str, **kwargs: Any) -> Damage:
        damage = Damage(self.path.name, offset, what, **kwargs)
        self.health.damage.append(damage)
        if damage.lost and damage.end_ns is None:
            self._open_gap = damage
        return damage

    def body(self, offset: int, chunk: Chunk) -> bytes | None:
        """The records of the chunk at `offset`, or None (the loss recorded) if it is damaged."""
        body = chunk_body(chunk)
        if body is None:
            index = self._summary.chunks.get(offset) if self._summary else None
            where = self._chunk_name(offset)
            self._damage(offset, f"{where}: does not decompress or its CRC does not match",
                         resumed_at=offset + RECORD_HEADER.size + self._record_length(chunk, index),
                         start_ns=index.message_start_time if index else self._last_end_ns,
                         end_ns=index.message_end_time if index else None)
        else:
            if self._open_gap is not None:
                self._open_gap.end_ns, self._open_gap = chunk.message_start_time, None
            self._last_end_ns = chunk.message_end_time
        return body

    @staticmethod
    def _record_length(chunk: Chunk, index: ChunkIndex | None) -> int:
        if index is not None:
            return index.chunk_length - RECORD_HEADER.size
        return _CHUNK_FIXED + len(chunk.compression) + len(chunk.data)

    def _chunk_name(self, offset: int) -> str:
        if self._summary and offset in self._summary.chunks:
            number = sorted(self._summary.chunks).index(offset) + 1
            return f"chunk {number} of {len(self._summary.chunks)}"
        return "a chunk"

    def records(self) -> Iterator[tuple[int, Any]]:
        """(offset, record) of the header, schemas, channels, metadata and chunks, damage skipped."""
        with open(self.path, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            if size < len(MCAP_MAGIC) + RECORD_HEADER.size:
                if not MCAP_MAGIC.startswith(stream.read(len(MCAP_MAGIC))[:size]):
                    raise NotMcapError(f"{self.path}: not an MCAP file")
                self.health.summary = "missing"
                self._damage(0, f"{size} bytes: not even an MCAP header (cut short at its start)")
                return
            with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as data:
                yield from self._walk(data, size)

    def _walk(self, data: Any, size: int) -> Iterator[tuple[int, Any]]:
        summary, problem = _read_summary(data, size)
        self._summary = summary
        if data[:len(MCAP_MAGIC)] != MCAP_MAGIC:
            if summary is None and data[len(MCAP_MAGIC)] != Opcode.HEADER:
                raise NotMcapError(f"{self.path}: not an MCAP file")
            self._damage(0, "the opening magic is damaged", resumed_at=len(MCAP_MAGIC), lost=False)
        if summary is not None:
            self.health.expected = self._expected(summary)
            yield from ((summary.start, record) for record in (*summary.schemas, *summary.channels))
        limit = summary.start if summary else size
        resume = summary.resume_points() if summary else []
        visited: set[int] = set()
        pos = previous = len(MCAP_MAGIC)
        finished = False
        while pos + RECORD_HEADER.size <= limit:
            opcode, length = RECORD_HEADER.unpack_from(data, pos)
            index = summary.chunks.get(pos) if summary else None
            if index is not None and (opcode, length) != (Opcode.CHUNK, index.chunk_length - RECORD_HEADER.size):
                # a chunk whose opcode or length is damaged: its index says where it ends
                self._damage(pos, f"{self._chunk_name(pos)}: its record header is damaged (read by its chunk index)",
                             resumed_at=pos + RECORD_HEADER.size, lost=False)
                opcode, length = Opcode.CHUNK, index.chunk_length - RECORD_HEADER.size
            end = pos + RECORD_HEADER.size + length
            visited.add(pos)
            problem_here = None
            record = None
            if opcode not in _PARSED and opcode not in _SKIPPED and opcode != Opcode.DATA_END and opcode < _PRIVATE:
                problem_here = f"no record starts here (opcode 0x{opcode:02x})"
            elif end > limit:
                problem_here = f"a record (opcode 0x{opcode:02x}) of {length} bytes runs past the data section"
            elif (over := _known_within(resume, pos, end)) is not None and over not in visited:
                problem_here = f"a record (opcode 0x{opcode:02x}) of {length} bytes runs over the record at byte {over}"
            elif opcode == Opcode.DATA_END:
                self._check_data_crc(data, pos, end)
                finished = True
                break
            elif opcode in _PARSED:
                try:
                    record = _parse(data, pos + RECORD_HEADER.size, end, _PARSED[opcode], length)
                except PARSE_ERRORS:
                    problem_here = f"a {Opcode(opcode).name.lower()} record that does not parse"
            if problem_here is not None and index is not None:
                # an indexed chunk that cannot be read: its messages are lost here, not found missing at the end
                self._read_chunks.add(pos)
                self._damage(pos, f"{self._chunk_name(pos)}: {problem_here}", resumed_at=pos + index.chunk_length,
                             start_ns=index.message_start_time, end_ns=index.message_end_time)
                previous, pos = pos, pos + index.chunk_length
                continue
            if problem_here is not None:
                target = self._resume(data, pos, previous, limit, resume, visited, problem_here, end > limit)
                if target is None:
                    break
                pos = previous = target
                continue
            if record is not None:
                record = self._checked(pos, end, record)
                if record is not None:
                    if isinstance(record, Chunk):
                        self._read_chunks.add(pos)
                        if not record.uncompressed_crc:
                            self._unchecked_chunks.append(pos)
                    yield pos, record
            previous, pos = pos, end
        self._after_walk(size, pos, finished, problem)

    def _checked(self, pos: int, end: int, record: Any) -> Any:
        """The record, checked against the summary: None for a copy of a summary record (already yielded)."""
        summary = self._summary
        if summary is None:
            return record
        if isinstance(record, (Schema, Channel)):
            if record not in (summary.schemas if isinstance(record, Schema) else summary.channels):
                self._damage(pos, f"a {type(record).__name__.lower()} record differs from the summary's (the "
                                  "summary's is used)", resumed_at=end, lost=False)
            return None
        if isinstance(record, Metadata):
            index = summary.metadata.get(pos)
            if index is None or index.name != record.name or index.length != end - pos:
                self._damage(pos, f"metadata record {record.name!r} differs from the metadata index", resumed_at=end,
                             lost=False)
        if isinstance(record, Chunk):
            index = summary.chunks.get(pos)
            if index is None:
                if summary.chunks:              # a file written without chunk indexes has none to check against
                    self._damage(pos, "a chunk the chunk index does not know", resumed_at=end, lost=False)
            elif (record.message_start_time, record.message_end_time, record.uncompressed_size, len(record.data),
                  record.compression, end - pos) != (
                    index.message_start_time, index.message_end_time, index.uncompressed_size,
                    index.compressed_size, index.compression, index.chunk_length):
                self._damage(pos, f"{self._chunk_name(pos)}: its header differs from its chunk index (the index's "
                                  "times, compression and size are used)", resumed_at=end, lost=False)
                record.message_start_time, record.message_end_time = index.message_start_time, index.message_end_time
                record.compression, record.uncompressed_size = index.compression, index.uncompressed_size
        return record

    def _resume(self, data: Any, pos: int, previous: int, limit: int, resume: list[int], visited: set[int],
                problem: str, overrun: bool) -> int | None:
        """Where reading goes on after damage at `pos` (the record before it, at `previous`, may have had a
        damaged length): the next indexed record not read yet, or, without a summary, the next chunk that checks."""
        if self._summary is not None and self._summary.chunks:
            target = next((p for p in resume if p > previous and p not in visited), None)
            at, problem = self._where(pos, previous, target, problem)
            self._damage(at, f"{problem}; skipped to the next record the summary's indexes know", resumed_at=target,
                         lost=False)
            return target
        target = _scan_for_chunk(data, previous + 1, limit)
        if target is None and overrun and self._summary is None:
            return None                          # the record the file was cut in: `_after_walk` says so
        at, problem = self._where(pos, previous, target, problem)
        self._damage(at, f"{problem}; no chunk index to resume by, scanned forward for the next intact chunk"
                          + ("" if target is not None else ": none found"),
                     resumed_at=target, start_ns=self._last_end_ns,
                     end_ns=None if target is None else _START_TIME.unpack_from(data, target + RECORD_HEADER.size)[0])
        return target

    @staticmethod
    def _where(pos: int, previous: int, target: int | None, problem: str) -> tuple[int, str]:
        """The damaged record: the one before `pos` if its length overshot an intact record (resumed before `pos`)."""
        if target is not None and previous < target < pos:
            return previous, f"the record at byte {previous} has a damaged length (it ends at byte {pos}: {problem})"
        return pos, problem

    def _check_data_crc(self, data: Any, pos: int, end: int) -> None:
        (expected,) = struct.unpack_from("<I", data, pos + RECORD_HEADER.size)
        if not expected:
            return
        with memoryview(data) as view:
            actual = zlib.crc32(view[:pos])
        if actual != expected and not self.health.damage and not self._check_message_indexes(data):
            last = max((m.offset + m.length for m in self._summary.metadata.values()), default=pos) if self._summary \
                else pos
            unchecked = ", ".join(self._chunk_name(offset) for offset in self._unchecked_chunks)
            self._damage(len(MCAP_MAGIC), "the data section's CRC does not match, while every chunk, channel and "
                         f"index checks: the header or a metadata record (bytes {len(MCAP_MAGIC)}–{last}, the run's "
                         "config among them) is damaged, which have no copy to check against"
                         + (f", or {unchecked}, whose CRC field is 0" if unchecked else ""), resumed_at=end,
                         lost=False)

    def _check_message_indexes(self, data: Any) -> bool:
        """Whether a message index differs from its chunk's messages (each recorded as damage)."""
        found = False
        for offset, index in sorted(self._summary.chunks.items()) if self._summary else ():
            try:
                body = chunk_body(_parse(data, offset + RECORD_HEADER.size, offset + index.chunk_length, Chunk.read))
            except PARSE_ERRORS:
                body = None
            if body is None:
                continue
            messages = message_index_of(body)
            for channel_id, at in index.message_index_offsets.items():
                try:
                    opcode, length = RECORD_HEADER.unpack_from(data, at)
                    record = _parse(data, at + RECORD_HEADER.size, at + RECORD_HEADER.size + length, MessageIndex.read)
                    intact = opcode == Opcode.MESSAGE_INDEX and sorted(record.records) == messages.get(channel_id)
                except PARSE_ERRORS:
                    intact = False
                if not intact:
                    found = True
                    self._damage(at, f"the message index of channel {channel_id} after {self._chunk_name(offset)} "
                                     "differs from the chunk's messages (the messages are intact)", lost=False)
        return found

    def _after_walk(self, size: int, pos: int, finished: bool, problem: str | None) -> None:
        summary = self._summary
        if summary is not None:
            for number, offset in enumerate(sorted(summary.chunks), 1):
                if offset not in self._read_chunks:
                    index = summary.chunks[offset]
                    self._damage(offset, f"chunk {number} of {len(summary.chunks)}: not readable at its indexed offset",
                                 start_ns=index.message_start_time, end_ns=index.message_end_time)
            return
        if finished:
            self.health.summary = "damaged"
            self._damage(size - len(MCAP_MAGIC) - _FOOTER.size, f"{problem or 'the footer is missing'}: the "
                         "summary is not used (its chunk index, its message counts)", lost=False)
            return
        self.health.summary = "missing"
        self._damage(min(pos, size), f"no summary: the file ends at byte {size} without one, in the record at byte "
                     f"{min(pos, size)} (cut short: the "
                     "daemon was killed, the power or the disk failed, or it is still being written); what its last, "
                     "unfinished chunk held is lost (`cranegw replay --recover` rewrites the file for the viewers)",
                     start_ns=self._last_end_ns)

    @staticmethod
    def _expected(summary: _Summary) -> dict[str, int] | None:
        if summary.statistics is None:
            return None
        topics = {channel.id: channel.topic for channel in summary.channels}
        return {topics.get(channel_id, f"channel {channel_id}"): count
                for channel_id, count in summary.statistics.channel_message_counts.items()}


class NotMcapError(ValueError):
    """The file is not an MCAP file at all (no magic at either end, no header)."""


def _known_within(known: list[int], start: int, end: int) -> int | None:
    """The first of the sorted offsets `known` after `start` and before `end`, or None."""
    k = bisect.bisect_right(known, start)
    return known[k] if k < len(known) and known[k] < end else None


def _scan_for_chunk(data: Any, start: int, limit: int) -> int | None:
    """The offset of the next chunk record from `start` whose CRC checks, or None."""
    pos = data.find(bytes([Opcode.CHUNK]), start, limit)
    while pos != -1:
        if pos + RECORD_HEADER.size + _CHUNK_FIXED <= limit:
            _, length = RECORD_HEADER.unpack_from(data, pos)
            end = pos + RECORD_HEADER.size + length
            if length >= _CHUNK_FIXED and end <= limit:
                try:
                    chunk = _parse(data, pos + RECORD_HEADER.size, end, Chunk.read)
                except PARSE_ERRORS:
                    chunk = None
                if chunk is not None and chunk.uncompressed_crc and chunk_body(chunk) is not None:
                    return pos
        pos = data.find(bytes([Opcode.CHUNK]), pos + 1, limit)
    return None


def message_index_of(body: bytes) -> dict[int, list[tuple[int, int]]]:
    """channel id → sorted (log time, offset) of the messages of a chunk's records: its message indexes."""
    index: dict[int, list[tuple[int, int]]] = {}
    for opcode, begin, _end in chunk_records(body):
        if opcode == Opcode.MESSAGE:
            channel_id, _sequence, log_time, _publish = MSG_FIELDS.unpack_from(body, begin)
            index.setdefault(channel_id, []).append((log_time, begin - RECORD_HEADER.size))
    return {channel_id: sorted(records) for channel_id, records in index.items()}

