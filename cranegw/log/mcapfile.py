"""One MCAP file, written in mcap.Writer's start/add/finish manner, with our own chunking.

Channels are JSON-schema / JSON, but for a block channel (`add_block_channel`: the CAN frames), whose messages
are gathered while a chunk fills and go into it as one protobuf message (`cranegw.log.frameblock`). A chunk
holds the messages added since the last `flush_chunk`, grouped by channel (and by a group key such as the CAN
id) rather than in time order, which compresses better.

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
import ctypes
import json
import struct
import zlib
from array import array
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

from cranegw.log.frameblock import BLOCK_NAME, FrameBlock

# zstd 19 makes the files ~20 % smaller than 9 but costs the writer ~10× the CPU (bench/logging.py:
# 14 % of a core at 200 ticks/s against 1 %), which the daemon's CPU budget cannot spare
DEFAULT_ZSTD_LEVEL = 9
# uncompressed bytes at which a chunk is closed whatever its age (a real-time second is ~150 kB)
CHUNK_BYTES = 1_000_000
MCAP_MAGIC = b"\x89MCAP0\r\n"

# glibc's mallopt(M_MMAP_THRESHOLD): blocks of this size and more are mapped and, when freed, unmapped
M_MMAP_THRESHOLD = -3
LARGE_BLOCK_BYTES = 256 * 1024

MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
RECORD_HEADER = struct.Struct("<BQ")
MSG_FIELDS = struct.Struct("<HIQQ")
MSG_FIXED = MSG_FIELDS.size


def map_large_blocks() -> bool:
    """Have glibc map every block of `LARGE_BLOCK_BYTES` or more on its own (False: not glibc).

    zstd's workspace (~12 MB at level 9 for a 1 MB chunk, resized as the chunks' sizes vary) and the 1 MB
    chunk buffers come and go. By default glibc raises its mapping threshold to the largest block freed,
    so from the first such block on they are carved out of the heap, where the holes they leave stay
    resident: the RSS crept up by ~7 MB an hour (docs/BENCHMARKS.md, "Memory"). A fixed threshold keeps
    them mapped, and their pages go back to the system when freed.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except AttributeError:
        return False
    return mallopt(M_MMAP_THRESHOLD, LARGE_BLOCK_BYTES) == 1


class McapFile:
    """One MCAP file being written, in mcap.Writer's manner: `start`, then `add_metadata`, `add_channel`
    and `add_message`, then `finish`. Chunks are closed when the owner says so (`flush_chunk`).

    Our own chunking on mcap's record classes, because mcap.Writer neither lets the zstd level be chosen
    nor a chunk be closed on time.
    """

    def __init__(self, out: IO[bytes], *, zstd_level: int = DEFAULT_ZSTD_LEVEL, indexed: bool = True):
        map_large_blocks()
        self._out = out
        self._compressor = zstandard.ZstdCompressor(level=zstd_level)
        self._indexed = indexed
        self._pending: dict[tuple[int, int], bytearray] = {}  # (channel id, group) → message records
        # → log time, offset, log time, offset, …: no Python object per message (a chunk has thousands)
        self._pending_index: dict[tuple[int, int], array] = {}
        self._pending_bytes = self._chunk_messages = 0
        self._chunk_start = self._chunk_end = 0
        self._blocks: dict[int, FrameBlock] = {}  # channel id → the block being filled
        self._offset = 0
        self._data_crc = 0                 # of every byte before the data end, for `DataEnd`
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        # the summary's chunk indexes, as the records they will be (~140 bytes a chunk, not ~940 in 17 objects)
        self._chunk_index_records = bytearray()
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
        return self.add_channel_record(topic, schema.get("title", topic), "jsonschema", json.dumps(schema).encode(),
                                       "json")

    def add_block_channel(self, topic: str, descriptor_set: bytes) -> int:
        """Register a channel whose messages `add_to_block` gathers into one block per chunk."""
        channel_id = self.add_channel_record(topic, BLOCK_NAME, "protobuf", descriptor_set, "protobuf")
        self._blocks[channel_id] = FrameBlock(descriptor_set)
        return channel_id

    def add_channel_record(self, topic: str, schema_name: str, schema_encoding: str, schema_data: bytes,
                           message_encoding: str) -> int:
        """Register a channel with its schema as given; returns its channel id."""
        self.flush_chunk()
        schema_record = Schema(id=len(self._schemas) + 1, name=schema_name, encoding=schema_encoding,
                               data=schema_data)
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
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
            self._pending_index[key] = array("q")
        if self._indexed:
            self._pending_index[key].extend((log_time_ns, len(buffer)))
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

    def add_to_block(self, channel_id: int, log_time_ns: int, message: dict, publish_time_ns: int | None = None,
                     sequence: int = 0) -> None:
        """Add a message of a block channel to its block, which goes into the next chunk."""
        block = self._blocks[channel_id]
        before = block.pending_bytes
        block.add(log_time_ns, publish_time_ns, sequence, message)
        self._pending_bytes += block.pending_bytes - before

    def widen_chunk(self, start_ns: int, end_ns: int) -> None:
        """The pending chunk's messages (a block's) reach from `start_ns` to `end_ns` of log time."""
        self._chunk_start = min(self._chunk_start, start_ns)
        self._chunk_end = max(self._chunk_end, end_ns)

    def flush_chunk(self) -> None:
        """Compress and write the pending messages as one chunk (grouped by channel, then `group`)."""
        for channel_id, block in self._blocks.items():
            if block.count:
                start, end, publish, sequence = (block.first_log_ns, block.last_log_ns, block.first_publish_ns,
                                                 block.first_sequence)
                self._pending_bytes -= block.pending_bytes
                self.add_message(channel_id, start, block.take(), publish, sequence)
                self.widen_chunk(start, end)
        if not self._chunk_messages:
            return
        message_index: dict[int, list[tuple[int, int]]] = collections.defaultdict(list)
        parts = []
        size = 0
        for key in sorted(self._pending):
            if self._indexed:
                times_offsets = self._pending_index[key]
                message_index[key[0]] += zip(times_offsets[0::2], (size + o for o in times_offsets[1::2]),
                                             strict=True)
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
        builder = RecordBuilder()
        ChunkIndex(message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
                   chunk_length=len(chunk_record), message_index_offsets=offsets,
                   message_index_length=self._offset - index_start, compression="zstd",
                   compressed_size=len(compressed), uncompressed_size=len(raw)).write(builder)
        self._chunk_index_records += builder.end()
        self._out.flush()

    @property
    def summary_bytes(self) -> int:
        """Bytes of chunk indexes the summary holds so far: what the open file keeps in memory per chunk."""
        return len(self._chunk_index_records)

    def finish(self) -> None:
        """Write the last chunk, the summary (schemas, channels, statistics, indexes) and the footer."""
        self.flush_chunk()
        self._write_record(DataEnd(data_section_crc=self._data_crc))
        summary_start = self._offset
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list | bytes) -> None:
            if not records:
                return
            begin = builder.count
            if isinstance(records, (bytes, bytearray)):
                builder.write(records)
            else:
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
        group(Opcode.CHUNK_INDEX, self._chunk_index_records)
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
