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
from typing import IO

from cranegw.log import rotation
from cranegw.log.encoding import encode_message, rounding_plan
from cranegw.log.mcapfile import CHUNK_BYTES, DEFAULT_ZSTD_LEVEL, McapFile
from cranegw.log.metadata import software_versions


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
                 clock_ns: Callable[[], int] = time.time_ns, decimals: dict[str, dict] | None = None):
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
                 if (parsed := rotation.parse_log_file_name(p.name)) and parsed[0] == self._prefix]
        return sorted(files, key=lambda p: rotation.log_sort_key(p.name))

    def _open(self) -> None:
        now = self._clock_ns()
        previous = self.path
        sequence = rotation.next_sequence((p.name for p in self.log_dir.iterdir()), self._prefix)
        self.path = self.log_dir / rotation.log_file_name(now, sequence, self._prefix)
        self._stream = open(self.path, "xb")  # noqa: SIM115 (closed in _close_file)
        self._file = McapFile(self._stream, zstd_level=self._zstd_level, indexed=self._indexed)
        self._file.start(f"cranegw/{software_versions()['cranegw']}")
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
        self._channel_ids[topic] = self._file.add_channel(topic, schema)

    def write(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        """Serialise one message into the current chunk (KeyError for an unregistered topic); a chunk that
        reaches `CHUNK_BYTES` is closed at once, so a producer faster than real time (lockstep) cannot grow
        it with its speed."""
        data = encode_message(self._plans[topic], message)
        group = message.get("id", 0)
        self._file.add_message(self._channel_ids[topic], log_time_ns, data, publish_time_ns, sequence,
                               group if isinstance(group, int) else 0)
        if self._file.pending_bytes >= CHUNK_BYTES:
            self._file.flush_chunk()

    def flush(self) -> None:
        """Close the current chunk (it is on disk, readable after a SIGKILL) and rotate if it is time."""
        self._file.flush_chunk()
        if rotation.should_rotate(self._file.bytes_written, self._opened_ns, self._clock_ns(),
                                     self._max_file_bytes, self._max_file_age_s):
            self._close_file()
            self._open()

    def close(self) -> None:
        """Finish the current file (summary and footer)."""
        if self._file is not None:
            self._close_file()
            self._enforce_cap()
