"""A log file cut short (SIGKILL, power loss) rewritten as a finished, indexed file.

A file cut short has every chunk but the one being filled, each followed by its message indexes, but no
summary: `cranegw replay` reads it as it is, while an indexed reader (Foxglove, Lichtblick, `@mcap/core`)
needs the summary's chunk indexes. `recover` copies what is readable (metadata, channels, every intact
chunk with its messages' log times, publish times and sequence numbers, in their chunks) into a new file
and finishes it, so that `replay --rerun` and the viewers both read the copy.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Header, Metadata, Schema

from cranegw.log.integrity import LogFile, LogHealth, chunk_records
from cranegw.log.mcapfile import MSG_FIELDS, MSG_FIXED, McapFile


def recover(source: str | os.PathLike, target: str | os.PathLike, health: LogHealth | None = None) -> int:
    """Write the readable part of `source` to `target` (a new file) as a finished, indexed MCAP file; returns
    the number of messages copied. `source` may be finished already: the copy then holds all of it. What was
    not copied (a damaged chunk, the cut) goes into `health`: the copy itself is whole and no longer shows it."""
    log = LogFile(Path(source), health)
    records = log.records()
    early = []     # a finished file's summary gives its schemas and channels before the header
    header = None
    for offset, record in records:
        if isinstance(record, Header):
            header = record
            break
        if not isinstance(record, (Schema, Channel)):
            break
        early.append((offset, record))
    if header is None:
        raise ValueError(f"{source}: not an MCAP file (no header)")
    schemas: dict[int, Schema] = {}
    channels: dict[int, int] = {}           # channel id in the source → in the copy
    copied = 0
    with open(target, "xb") as out:
        mcap = McapFile(out)
        mcap.start(header.library)
        for offset, record in itertools.chain(early, records):
            if isinstance(record, Metadata):
                mcap.add_metadata(record.name, dict(record.metadata))
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel) and record.id not in channels:
                schema = schemas[record.schema_id]
                channels[record.id] = mcap.add_channel_record(record.topic, schema.name, schema.encoding, schema.data,
                                                              record.message_encoding)
            elif isinstance(record, Chunk):
                body = log.body(offset, record)
                if body is None:
                    continue
                for opcode, begin, end in chunk_records(body):
                    if opcode == Opcode.MESSAGE:
                        channel_id, sequence, log_time, publish = MSG_FIELDS.unpack_from(body, begin)
                        mcap.add_message(channels[channel_id], log_time, body[begin + MSG_FIXED:end], publish,
                                         sequence)
                        copied += 1
                mcap.widen_chunk(record.message_start_time, record.message_end_time)   # a block's span
                mcap.flush_chunk()
        mcap.finish()
    return copied
