"""Where the daemon's log messages go: the `LogSink` interface and its two writers.

`log(topic, log_time_ns, message, publish_time_ns)` never blocks the control loop: a sink queues the
message and returns; its writer serialises (JSON, floats rounded to the `multipleOf` their schema
declare), compresses (zstd) and writes a `RotatingMcapWriter`. A full queue drops the message and
counts it; the count is itself logged on `DROPS_TOPIC`, at the log time of the last message queued (the
log's own clock: crane time in lockstep). Every message gets the next sequence number
(a dropped one leaves a gap), so the log keeps the order of the hooks even where log times tie. Chunks
are closed at least every `flush_interval_s`, so a SIGKILL loses at most that much. `close()` (the
daemon's SIGTERM path) drains the queue and finishes the file with its summary.

- `ThreadLogSink`: a writer thread in this process.
- `ProcessLogSink`: the writer in a child process behind a pipe (no GIL shared with the control loop;
  it finishes the file even when the daemon is SIGKILLed).
"""

from __future__ import annotations

import collections
import contextlib
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from cranegw.log import rotation
from cranegw.log.files import RotatingMcapWriter
from cranegw.log.reader import log_files

DROPS_TOPIC = "/log/drops"
GIL_HANDOVER_S = 1e-4
# about a second of the daemon's logging (5 ms ticks: ~1000 messages, ~250 KiB pickled)
BACKLOG_MESSAGES = 1000
BACKLOG_BYTES = 256 * 1024

DROPS_SCHEMA: dict[str, Any] = {
    "title": "cranegw.LogDrops",
    "description": "messages the log writer could not keep up with and dropped (running total)",
    "type": "object",
    "properties": {"dropped_total": {"type": "integer"}, "queue_capacity": {"type": "integer"}},
}



class LogSink(Protocol):
    """What the daemon's log hooks write to."""

    dropped: int

    def log(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None) -> bool:
        """Queue one message (the caller must not change it afterwards); False when it was dropped."""

    def backlogged(self) -> bool:
        """About a second of messages waits: a producer that can wait (lockstep) should."""

    @property
    def paths(self) -> list[Path]:
        """The files written so far."""

    def close(self) -> None:
        """Write what is queued, finish the file; raises when the writer failed."""


class ThreadLogSink:
    """A `LogSink` with a writer thread: `log()` queues, a writer thread writes a `RotatingMcapWriter`.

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
        self._writer_nice = writer_nice
        self.dropped = 0
        self._dropped_logged = 0
        self._sequence = 0
        self._last_log_ns = 0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self.writer = RotatingMcapWriter(log_dir, channels, metadata, clock_ns=clock_ns, **writer_options)
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()

    def log(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None) -> bool:
        """Queue a message; False (and counted in `dropped`) when the queue is full. Never blocks."""
        if topic not in self._topics:
            raise KeyError(f"topic {topic!r} is not registered with the logger")
        self._sequence += 1
        self._last_log_ns = log_time_ns
        if len(self._queue) >= self._queue_size:
            self.dropped += 1
            return False
        self._queue.append((topic, log_time_ns, message, publish_time_ns, self._sequence))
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
            write(*queue.popleft())
            if n % 8 == 0:
                # Hand the GIL to a control loop that is waiting for it. sleep(0) would not: the writer
                # usually takes the GIL back before the waiting thread runs, which then waits out the
                # switch interval (5 ms). 0.1 ms is long enough for the hand-over.
                time.sleep(GIL_HANDOVER_S)

    def _log_drops(self) -> None:
        dropped = self.dropped
        if dropped != self._dropped_logged:
            self.writer.write(DROPS_TOPIC, self._last_log_ns,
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

    def __enter__(self) -> ThreadLogSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class ProcessLogSink:
    """A `LogSink` with the writer in a child process, fed through a non-blocking pipe.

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
        self._prefix = writer_options.get("prefix", rotation.LOG_PREFIX)
        self._first_sequence = rotation.next_sequence((p.name for p in self.log_dir.iterdir()), self._prefix)
        self.dropped = 0
        self._dropped_logged = 0
        self._sequence = 0
        self._last_log_ns = 0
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
            [sys.executable, "-c", "from cranegw.log.sinks import _writer_process; _writer_process()"],
            stdin=read_fd, env=env, close_fds=True)
        os.close(read_fd)
        self._write_fully(_frame_record((str(self.log_dir), channels, metadata, flush_interval_s, writer_nice,
                                         writer_options)))
        os.set_blocking(self._fd, False)

    def log(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None) -> bool:
        """Queue a message; False (and counted in `dropped`) when the pipe is full. Never blocks for ticks."""
        if topic not in self._topics:
            raise KeyError(f"topic {topic!r} is not registered with the logger")
        if self.dropped != self._dropped_logged and time.monotonic() >= self._next_drop_report:
            self._next_drop_report = time.monotonic() + 1.0
            self._send(DROPS_TOPIC, self._last_log_ns, {"dropped_total": self.dropped, "queue_capacity": -1})
        self._sequence += 1
        self._last_log_ns = log_time_ns
        return self._send(topic, log_time_ns, message, publish_time_ns, self._sequence)

    def _send(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None,
              sequence: int = 0) -> bool:
        record = _frame_record((topic, log_time_ns, message, publish_time_ns, sequence))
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
        """Bytes in the pipe not yet read by the writer (0: it has caught up), like `ThreadLogSink.queued`."""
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
                if (parsed := rotation.parse_log_file_name(p.name)) and parsed[0] == self._prefix
                and parsed[2] >= self._first_sequence]

    def close(self, timeout_s: float = 30.0) -> None:
        """Close the pipe: the writer writes what is queued, finishes the file and exits."""
        if self.dropped != self._dropped_logged:
            os.set_blocking(self._fd, True)
            with contextlib.suppress(OSError):
                self._send(DROPS_TOPIC, self._last_log_ns, {"dropped_total": self.dropped, "queue_capacity": -1})
        os.close(self._fd)
        exitcode = self._process.wait(timeout_s)
        if exitcode != 0:
            raise RuntimeError(f"MCAP writer process failed (exit code {exitcode})") from self.error

    def __enter__(self) -> ProcessLogSink:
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
    """The child of `ProcessLogSink`: stdin (the pipe) → `RotatingMcapWriter` until the pipe closes."""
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
