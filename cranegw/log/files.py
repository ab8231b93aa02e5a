"""A rotated set of MCAP files in one directory: new files by size and age, the oldest deleted over a cap.

The decisions (when to rotate, what to call a file, which to delete) are `cranegw.log.rotation`'s;
this class acts on them. Every file starts with the same metadata and channels, so each reads alone.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

from cranegw.log import outage, rotation
from cranegw.log.encoding import encode_message, rounding_plan
from cranegw.log.frameblock import FRAMES_SCHEMA, FrameRows, descriptor_set
from cranegw.log.mcapfile import CHUNK_BYTES, DEFAULT_ZSTD_LEVEL, McapFile
from cranegw.log.metadata import software_versions
from cranegw.log.scene import Scene


class RotatingMcapWriter:
    """Synchronous writer of a rotated set of MCAP files in `log_dir` (no threads: see `McapLogger`).

    `clock_ns` (wall clock, ns since the epoch) names the files and ages them; inject it in tests.
    `decimals`: topic → the decimals of its fields (`cranegw.log.encoding.rounding_plan`). `indexed`: a
    message index after every chunk, chunk indexes and statistics in the summary (`McapFile`).
    """

    def __init__(self, log_dir: str | os.PathLike, channels: dict[str, dict],
                 metadata: dict[str, dict[str, str]] | None = None, *,
                 max_file_bytes: int | None = 64_000_000, max_file_age_s: float | None = 3600.0,
                 max_total_bytes: int | None = 2_000_000_000, zstd_level: int = DEFAULT_ZSTD_LEVEL,
                 indexed: bool = True, prefix: str = rotation.LOG_PREFIX,
                 clock_ns: Callable[[], int] = time.time_ns, decimals: dict[str, dict] | None = None,
                 run_start_ns: int | None = None, previous_file: str = ""):
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self._schemas = dict(channels)
        decimals = decimals or {}
        self._plans = {topic: rounding_plan(decimals.get(topic, {}), schema, f"{topic}: ")
                       for topic, schema in self._schemas.items()}
        self._metadata = dict(metadata or {})
        self._max_file_bytes = max_file_bytes
        self._max_file_age_s = max_file_age_s
        self._max_total_bytes = max_total_bytes
        self._zstd_level = zstd_level
        self._indexed = indexed
        self._prefix = prefix
        self._clock_ns = clock_ns
        self._run_start_ns = clock_ns() if run_start_ns is None else run_start_ns
        self._file: McapFile | None = None
        self._stream: IO[bytes] | None = None
        self._channel_ids: dict[str, int] = {}
        self._blocked: set[str] = set()          # the topics written in blocks
        self._opened_ns = 0
        self._sequence = 0
        self._previous_name = previous_file
        self.path: Path | None = None
        self.paths: list[Path] = []
        self.unwritten = 0          # messages not yet in a closed chunk (a crash or a full disk loses them)
        self.messages_in_file = 0
        self._open()

    def _our_files(self) -> list[Path]:
        files = [p for p in self.log_dir.iterdir()
                 if (parsed := rotation.parse_log_file_name(p.name)) and parsed[0] == self._prefix]
        return sorted(files, key=lambda p: rotation.log_sort_key(p.name))

    def _open(self) -> None:
        now = self._clock_ns()
        previous = self.path.name if self.path else self._previous_name
        # after the directory was removed and made anew, the set goes on: never a sequence number again
        sequence = max(self._sequence + 1, rotation.next_sequence((p.name for p in self.log_dir.iterdir()),
                                                                   self._prefix))
        path = self.log_dir / rotation.log_file_name(now, sequence, self._prefix)
        self._stream = open(path, "xb")  # noqa: SIM115 (closed in _close_file)
        self.path, self._sequence = path, sequence
        self._file = McapFile(self._stream, zstd_level=self._zstd_level, indexed=self._indexed)
        self._file.start(f"cranegw/{software_versions()['cranegw']}")
        self._opened_ns = now
        self.paths.append(self.path)
        self.unwritten = self.messages_in_file = 0
        self._file.add_metadata("cranegw.log", {
            "run_start_ns": str(self._run_start_ns), "file_sequence": str(sequence),
            "previous_file": previous})
        for name, data in self._metadata.items():
            self._file.add_metadata(name, data)
        self._channel_ids = {topic: self._add_channel(topic, schema) for topic, schema in self._schemas.items()}
        self._enforce_cap()

    def _add_channel(self, topic: str, schema: dict) -> int:
        # the frames channel (with or without the protocol's reading) goes in blocks, every other as JSON
        if schema.get("title") == FRAMES_SCHEMA["title"]:
            self._blocked.add(topic)
            return self._file.add_block_channel(topic, descriptor_set())
        return self._file.add_channel(topic, schema)

    def _enforce_cap(self) -> None:
        files = [(p.name, p.stat().st_size) for p in self._our_files()]
        for name in rotation.files_to_delete(files, self._max_total_bytes, keep=self.path.name):
            with contextlib.suppress(FileNotFoundError):
                (self.log_dir / name).unlink()

    def _close_file(self) -> None:
        self._file.finish()
        self._stream.close()
        self._file = None

    def add_channel(self, topic: str, schema: dict, decimals: dict | None = None) -> None:
        """A channel registered after the start (it is registered in every later file too)."""
        self._schemas[topic] = schema
        self._plans[topic] = rounding_plan(decimals or {}, schema, f"{topic}: ")
        self._channel_ids[topic] = self._add_channel(topic, schema)

    def write(self, topic: str, log_time_ns: int, message: dict | FrameRows | Scene, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Serialise one message into the current chunk (KeyError for an unregistered topic); a chunk that
        reaches `CHUNK_BYTES` is closed at once, so a producer faster than real time (lockstep) cannot grow
        it with its speed. A frames message may come as `FrameRows`, a scene as `Scene` (the daemon's hooks): made
        the message here."""
        if type(message) is FrameRows or type(message) is Scene:
            message = message.message()
        if topic in self._blocked:
            self._file.add_to_block(self._channel_ids[topic], log_time_ns, message, publish_time_ns, sequence)
        else:
            data = encode_message(self._plans[topic], message)
            group = message.get("id", 0)
            self._file.add_message(self._channel_ids[topic], log_time_ns, data, publish_time_ns, sequence,
                                   group if isinstance(group, int) else 0)
        self.unwritten += 1
        self.messages_in_file += 1
        if self._file.pending_bytes >= CHUNK_BYTES:
            self._file.flush_chunk()
            self.unwritten = 0

    def flush(self) -> None:
        """Close the current chunk (it is on disk, readable after a SIGKILL) and rotate if it is time."""
        self._file.flush_chunk()
        self.unwritten = 0
        if rotation.should_rotate(self._file.bytes_written, self._opened_ns, self._clock_ns(),
                                     self._max_file_bytes, self._max_file_age_s):
            self._close_file()
            self.reopen()

    def close(self) -> None:
        """Finish the current file (summary and footer)."""
        if self._file is not None:
            self._close_file()
            self._enforce_cap()

    def file_gone(self) -> str | None:
        """"removed" when the file being written has no name any more (its directory removed), "moved" when
        it has one elsewhere, None while it is where it was opened. Writes to a removed file succeed: only
        this tells."""
        written = os.fstat(self._stream.fileno())
        try:
            named = os.stat(self.path)
        except FileNotFoundError:
            named = None
        if named is not None and (named.st_ino, named.st_dev) == (written.st_ino, written.st_dev):
            return None
        return "removed" if written.st_nlink == 0 else "moved"

    def abandon(self, finish: bool) -> None:
        """Stop writing the current file after a failure: finished if `finish` (the file itself is sound),
        else left as it is, cut short after its last whole chunk (`cranegw replay --recover` finishes it)."""
        if self._file is None:
            return
        if finish:
            with contextlib.suppress(Exception):
                self._file.finish()
        with contextlib.suppress(OSError):
            self._stream.close()
        if not self._stream.raw.closed:  # the buffer could not be written: the descriptor still goes
            self._stream.raw.close()
        self._file = None

    def reopen(self) -> None:
        """A new file of the set after `abandon` (the directory made anew if it was removed); raises, leaving
        no file behind, when it cannot be written yet."""
        previous, sequence = self.path, self._sequence
        self.log_dir.mkdir(parents=True, exist_ok=True)
        try:
            self._open()
            self.sync()
        except BaseException:
            if self.path != previous:
                self.discard(previous, sequence)
            raise

    def sync(self) -> None:
        """What is written so far to the OS (header, metadata, channels): a full disk says so here."""
        self._stream.flush()

    def discard(self, previous: Path | None = None, sequence: int = 0) -> None:
        """Remove the file just opened, none of it written (`sync` failed); `previous` is the current again."""
        self.abandon(finish=False)
        if self.path in self.paths:
            self.paths.remove(self.path)
        with contextlib.suppress(OSError):
            self.path.unlink()
        self.path, self._sequence = previous, sequence


class ResilientWriter:
    """A `RotatingMcapWriter` that outlives its environment: a failure (a full disk, its file or directory
    removed, the writer raising) stops logging instead of raising, and `tend()` starts a new file of the set
    when `health` says a retry is due (`cranegw.log.outage`). While stopped, every message is counted lost
    (never queued): the caller's queue drains as fast as ever.

    `version` changes at every start and end of an outage; `settled` counts the messages whose fate is
    known: in a closed chunk, or lost.
    """

    def __init__(self, log_dir: str | os.PathLike, channels: dict[str, dict],
                 metadata: dict[str, dict[str, str]] | None = None, *, retry_first_s: float = outage.RETRY_FIRST_S,
                 retry_max_s: float = outage.RETRY_MAX_S, monotonic: Callable[[], float] = time.monotonic,
                 **writer_options: Any):
        self.writer = RotatingMcapWriter(log_dir, channels, metadata, **writer_options)
        self.health = outage.WriterHealth(retry_first_s, retry_max_s)
        self._monotonic = monotonic
        self.version = 0
        self._received = 0
        try:
            self.writer.sync()
        except OSError as exc:  # a full disk from the start: logging starts stopped
            self.writer.discard()
            self._stopped(outage.cause_of(exc), outage.describe(exc), 0)

    @property
    def settled(self) -> int:
        return self._received - (self.writer.unwritten if self.health.writing else 0)

    @property
    def file(self) -> str:
        """The name of the file being written (while stopped: the last one, if any)."""
        return self.writer.path.name if self.writer.path else ""

    def write(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        self._received += 1
        if not self.health.writing:
            self.health.lose()
            return
        try:
            self.writer.write(topic, log_time_ns, message, publish_time_ns, sequence)
        except Exception as exc:
            self._failed(exc)

    def flush(self) -> None:
        """Check that the file is still there, close the chunk, rotate when due; while stopped, `tend()`."""
        if not self.health.writing:
            self.tend()
            return
        try:
            gone = self.writer.file_gone()  # before a rotation could start a file in a directory made anew
            if gone is None:
                self.writer.flush()
        except Exception as exc:
            self._failed(exc)
            return
        if gone is not None:
            name = self.writer.path.name
            lost = self.writer.messages_in_file if gone == "removed" else 0
            self.writer.abandon(finish=gone == "moved")
            self._stopped(outage.FILE_REMOVED, f"the log file {name} was {gone} (its directory with it?)", lost)

    def tend(self) -> None:
        """While stopped: a new file when the retry is due (the directory made anew)."""
        now = self._monotonic()
        if not self.health.retry_due(now):
            return
        try:
            self.writer.reopen()
        except Exception as exc:
            self.health.retry_failed(now, outage.describe(exc))
            return
        self.health.resumed(self._monotonic(), self.writer.path.name)
        self.version += 1

    def close(self) -> None:
        """Finish the file (a failure to is one more outage, not an exception)."""
        if not self.health.writing:
            return
        try:
            self.writer.close()
        except Exception as exc:
            self._failed(exc)

    def crashed(self, reason: str) -> None:
        """The writer itself (its thread or process) died: an outage until a new one writes."""
        lost = self.writer.unwritten
        self.writer.abandon(finish=False)
        self._stopped(outage.WRITER_DIED, reason, lost)

    def _failed(self, exc: Exception) -> None:
        lost = self.writer.unwritten
        # an I/O error may have cut a record in two: finishing after it would index a damaged file
        self.writer.abandon(finish=not isinstance(exc, OSError))
        self._stopped(outage.cause_of(exc), outage.describe(exc), lost)

    def _stopped(self, cause: str, reason: str, lost: int) -> None:
        self.health.stopped(self._monotonic(), cause, reason, lost)
        self.version += 1
