"""One MCAP file, written in mcap.Writer's start/add/finish manner, with our own chunking.

Channels are JSON-schema / JSON. A chunk holds the messages added since the last `flush_chunk`, grouped
by channel (and by a group key such as the CAN id) rather than in time order, which compresses better.

Indexed (the default): every chunk is followed at once by its message indexes (per channel: log time and
offset of each message), and the summary holds a chunk index per chunk and the statistics, so that an
indexed reader (`@mcap/core`'s `McapIndexedReader`, Foxglove, Lichtblick) seeks without reading the file
whole. Crash safety does not depend on the summary: each chunk and its message indexes are on disk when
`flush_chunk` returns, so a file cut short (SIGKILL, power loss) loses only the chunk being filled; it has
no summary, so indexed readers refuse it until `cranegw replay --recover` (or `mcap recover`) rewrites it.
`indexed=False` leaves out message and chunk indexes (a file a viewer must read whole). The data end
carries the CRC of the data section and the footer that of the summary, so that a byte damaged anywhere in a
finished file is found (`cranegw.log.integrity`).
"""

from __future__ import annotations

import collections
import json
import struct
import zlib
from typing import IO, Any

import zstandard
from mcap.data_stream import RecordBuilder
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

# zstd 19 makes the files ~20 % smaller than 9 but costs the writer ~10× the CPU (bench/logging.py:
# 14 % of a core at 200 ticks/s against 1 %), which the daemon's CPU budget cannot spare
DEFAULT_ZSTD_LEVEL = 9
# uncompressed bytes at which a chunk is closed whatever its age (a real-time second is ~150 kB)
CHUNK_BYTES = 1_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"

MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
RECORD_HEADER = struct.Struct("<BQ")
MSG_FIELDS = struct.Struct("<HIQQ")
MSG_FIXED = MSG_FIELDS.size


class McapFile:
    """One MCAP file being written, in mcap.Writer's manner: `start`, then `add_metadata`, `add_channel`
    and `add_message`, then `finish`. Chunks are closed when the owner says so (`flush_chunk`).

    Our own chunking on mcap's record classes, because mcap.Writer neither lets the zstd level be chosen
    nor a chunk be closed on time.
    """

    def __init__(self, out: IO[bytes], *, zstd_level: int = DEFAULT_ZSTD_LEVEL, indexed: bool = True):
        self._out = out
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._indexed = indexed
        self._pending: dict[tuple[int, int], bytearray] = {}  # (channel id, group) → message records
        self._pending_index: dict[tuple[int, int], list[tuple[int, int]]] = {}  # → (log time, offset)
        self._pending_bytes = self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._offset = 0
        self._data_crc = 0                 # of every byte before the data end, for `DataEnd`
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: dict[int, int] = collections.defaultdict(int)
        self._start_time = self._end_time = 0
        self._message_count = self._chunk_count = 0

    def start(self, library: str) -> None:
        """The magic and the header: the first thing in the file."""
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
        self._data_crc = zlib.crc32(data, self._data_crc)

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

    def add_message(self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None,
                    sequence: int = 0, group: int = 0) -> None:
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
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        buffer += MSG_HEADER.pack(Opcode.MESSAGE, MSG_FIXED + len(data), channel_id, sequence, log_time_ns, publish)
        buffer += data
        self._pending_bytes += len(data) + MSG_HEADER.size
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
        self._write_record(DataEnd(data_section_crc=self._data_crc))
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
