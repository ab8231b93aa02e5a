"""Where the daemon's log messages go: the `LogSink` interface and its two writers.

`log(topic, log_time_ns, message, publish_time_ns)` never blocks the control loop: a sink queues the
message and returns (`log_all` queues several: the process sink pickles and writes them as one record); its
writer serialises (JSON, floats written with the decimals declared for them; the CAN frames into a protobuf
block per chunk, `cranegw.log.frameblock`), compresses (zstd) and writes a
`RotatingMcapWriter`. A full queue drops the message and
counts it; the count is itself logged on `DROPS_TOPIC`, at the log time of the last message queued (the
log's own clock: crane time in lockstep). Every message gets the next sequence number
(a dropped one leaves a gap), so the log keeps the order of the hooks even where log times tie. Chunks
are closed at least every `flush_interval_s`, so a SIGKILL loses at most that much. `close()` (the
daemon's SIGTERM path) drains the queue and finishes the file with its summary.

When the file cannot be written (a full disk, its directory removed, the writer raising or killed),
logging stops and never the caller: every message from then on is dropped and counted (`health()`), the
queue drains as ever, and a new file of the rotated set is started when the retry is due
(`cranegw.log.outage`); the file cut short stays as it is, readable, `cranegw replay --recover` finishes it.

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

from cranegw.log import outage, rotation
from cranegw.log.files import ResilientWriter
from cranegw.log.outage import describe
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
        """Queue one message (the caller must not change it afterwards): a dict, or the daemon's `FrameRows` or
        `Scene` (`cranegw.log.scene`), whose message the writer makes; False when it was dropped."""

    def backlogged(self) -> bool:
        """About a second of messages waits: a producer that can wait (lockstep) should."""

    def watch(self) -> int:
        """Changes whenever logging stops or resumes; called every tick, from the control loop."""

    def health(self) -> dict[str, Any]:
        """Whether the log is being written, and its outages (`cranegw.log.outage.WriterHealth.as_dict`)."""

    @property
    def paths(self) -> list[Path]:
        """The files written so far."""

    def close(self) -> None:
        """Write what is queued, finish the file; raises when the writer failed."""


class ThreadLogSink:
    """A `LogSink` with a writer thread: `log()` queues, a writer thread writes a `ResilientWriter`.

    Ownership: a message dict passed to `log()` is serialised later, in the writer thread; the caller must
    not change it afterwards (build a fresh dict per tick).

    The writer thread works in batches every `batch_interval_s` and sleeps `GIL_HANDOVER_S` after every 8
    messages, so a control loop waking up waits for the GIL at most the time of 8 messages (~0.1 ms), not
    the interpreter's switch interval (5 ms by default); compression and file writes release the GIL.
    The writer thread runs at `writer_nice` so that it yields the CPU to the control loop. When the file
    cannot be written (`cranegw.log.outage`), the thread goes on draining the queue, counting what it drops.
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
        self.writer = ResilientWriter(log_dir, channels, metadata, clock_ns=clock_ns, **writer_options)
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

    def log_all(self, entries: list[tuple[str, int, Any, int | None]]) -> int:
        """`log()` each (topic, log time, message, publish time) in turn; how many were queued."""
        return sum(self.log(*entry) for entry in entries)

    @property
    def queued(self) -> int:
        """Messages waiting for the writer thread."""
        return len(self._queue)

    def backlogged(self) -> bool:
        """More than `BACKLOG_MESSAGES` wait (a producer that can wait, lockstep, should); never once the
        writer thread has died (nothing would drain the queue: `close()` reports the failure)."""
        return len(self._queue) > BACKLOG_MESSAGES and self._thread.is_alive()

    def watch(self) -> int:
        """Changes at every start and end of an outage (`health()` then says more). A writer thread that
        died is an outage: a new thread drains the queue and writes a new file when the retry is due."""
        if not self._thread.is_alive() and not self._stop.is_set():
            self.writer.crashed(f"the writer thread died: {describe(self.error) if self.error else 'it ended'}")
            self.error = None
            self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
            self._thread.start()
        return self.writer.version

    def health(self) -> dict[str, Any]:
        """Whether the log is being written and its outages (`WriterHealth.as_dict`), and the file."""
        return {**self.writer.health.as_dict(time.monotonic()), "file": self.writer.file}

    @property
    def paths(self) -> list[Path]:
        """The files written so far (the last is the one being written)."""
        return list(self.writer.writer.paths)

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
                elif not self.writer.health.writing:
                    self.writer.tend()
            self._write_batch()
            self._log_drops()
        except BaseException as exc:  # not a file's failure (the writer takes those): watch() reports it
            self.error = exc
        finally:
            self.writer.close()

    def close(self, timeout_s: float = 30.0) -> None:
        """Write what is queued, finish the file (summary, index) and stop; says so when the writer could
        not finish in time (never a silently unfinished file). A file that could not be written, or a writer
        thread that died, is no failure here: `health()` tells."""
        self._stop.set()
        self._thread.join(timeout_s)
        if self.error is not None:  # died after the last watch(): an outage like any other
            self.writer.crashed(f"the writer thread died: {describe(self.error)}")
            self.error = None
        if self._thread.is_alive():
            raise RuntimeError(f"MCAP log writer did not finish within {timeout_s:g} s "
                               f"({len(self._queue)} messages still queued); {self.writer.file} is unfinished")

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

    The child reports its health back through a second pipe (what it has settled, its outages); `watch()`
    reads it. A writer process that dies is an outage: what it had not settled and every message offered
    until a new one runs are counted lost, and a new writer process (started from a helper thread, never
    the control loop) writes a new file of the set when the retry is due.

    Messages pickled to more than PIPE_BUF (4 KiB) cannot be written atomically: when the pipe cannot take
    one whole, `log()` waits for room (large messages are events, not ticks).
    """

    _PIPE_BUF = 4096
    _WATCH_INTERVAL_S = 0.05
    _EXIT_STATUS_WAIT_S = 1.0   # a broken pipe with no exit status after this long: the death is reported without it

    def __init__(self, log_dir: str | os.PathLike, channels: dict[str, dict],
                 metadata: dict[str, dict[str, str]] | None = None, *, pipe_bytes: int = 1 << 20,
                 flush_interval_s: float = 1.0, writer_nice: int = 10, retry_first_s: float = outage.RETRY_FIRST_S,
                 retry_max_s: float = outage.RETRY_MAX_S, **writer_options: Any):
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
        # every writer process writes the same run: one run start, the files one chain
        writer_options.setdefault("run_start_ns", time.time_ns())
        self._config = [str(self.log_dir), channels, metadata, flush_interval_s, writer_nice,
                        {**writer_options, "retry_first_s": retry_first_s, "retry_max_s": retry_max_s}]
        self._pipe_bytes_wanted = pipe_bytes
        self._health = outage.WriterHealth(retry_first_s, retry_max_s)
        self._version = 0
        self._file = ""
        self._next_watch = 0.0
        self._replacement: tuple[subprocess.Popen, int, int] | BaseException | None = None
        self._spawner: threading.Thread | None = None
        self._exited: list[subprocess.Popen] = []
        self._attach(*self._spawn(""))

    def _spawn(self, previous_file: str) -> tuple[subprocess.Popen, int, int]:
        """A writer process: (the process, the write end of its pipe, the read end of its reports)."""
        read_fd, fd = os.pipe()
        report_fd, report_w = os.pipe()
        import fcntl

        with contextlib.suppress(OSError):
            fcntl.fcntl(fd, 1031, self._pipe_bytes_wanted)  # F_SETPIPE_SZ: the pipe is the bounded queue
        package_root = str(Path(__file__).resolve().parents[1])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        # A plain child interpreter reading its stdin (not multiprocessing: no fork of a threaded daemon,
        # no re-import of the parent's __main__).
        process = subprocess.Popen(
            [sys.executable, "-c", "from cranegw.log.sinks import _writer_process; _writer_process()"],
            stdin=read_fd, stdout=report_w, env=env, close_fds=True)
        os.close(read_fd)
        os.close(report_w)
        os.set_blocking(report_fd, False)
        config = list(self._config)
        config[5] = {**config[5], "previous_file": previous_file}
        _write_fully(fd, _frame_record(tuple(config)))
        os.set_blocking(fd, False)
        return process, fd, report_fd

    def _attach(self, process: subprocess.Popen, fd: int, report_fd: int) -> None:
        import fcntl

        self._process, self._fd, self._report_fd = process, fd, report_fd
        self._pipe_broken_at: float | None = None   # its pipe broke before its exit status was there
        self._pipe_bytes = fcntl.fcntl(fd, 1032)  # F_GETPIPE_SZ: what it got (the limit may refuse more)
        self._sent = 0
        self._settled = 0
        self._child_lost = 0
        self._child_reason = ""   # the writer's own outage, as it last reported it
        self._reports = bytearray()

    @property
    def writer_pid(self) -> int | None:
        """The writer process's id (None while none runs)."""
        return self._process.pid if self._fd is not None else None

    def log(self, topic: str, log_time_ns: int, message: dict, publish_time_ns: int | None = None) -> bool:
        """Queue a message; False (and counted in `dropped`) when the pipe is full, or counted lost while no
        writer process runs. Never blocks for ticks."""
        return self.log_all([(topic, log_time_ns, message, publish_time_ns)]) == 1

    def log_all(self, entries: list[tuple[str, int, Any, int | None]]) -> int:
        """Queue several messages (topic, log time, message, publish time) in one pickle and one write (a
        tick's frames and record): all or none, as `log()` one; how many were queued."""
        for topic, *_ in entries:
            if topic not in self._topics:
                raise KeyError(f"topic {topic!r} is not registered with the logger")
        self._report_drops()
        batch = []
        for topic, log_time_ns, message, publish_time_ns in entries:
            self._sequence += 1
            batch.append((topic, log_time_ns, message, publish_time_ns, self._sequence))
        self._last_log_ns = batch[-1][1]
        if self._fd is None:
            self._health.lose(len(batch))
            return 0
        return len(batch) if self._write_record(_frame_record(batch), len(batch)) else 0

    def _report_drops(self) -> None:
        if self._fd is not None and self.dropped != self._dropped_logged \
                and time.monotonic() >= self._next_drop_report:
            self._next_drop_report = time.monotonic() + 1.0
            self._send_drops()

    def _send_drops(self) -> None:
        """The drop count as a message on `DROPS_TOPIC`; one that does not fit is retried later, not counted."""
        message = {"dropped_total": self.dropped, "queue_capacity": -1}
        if self._write_record(_frame_record((DROPS_TOPIC, self._last_log_ns, message, None, 0)), 1, counted=False):
            self._dropped_logged = message["dropped_total"]

    def _write_record(self, record: bytes, messages: int, counted: bool = True) -> bool:
        """Write one pickled record of `messages` messages to the pipe; False (dropped, counted when
        `counted`) when it is full, or lost when the writer died."""
        try:
            if len(record) <= self._PIPE_BUF:
                os.write(self._fd, record)  # atomic: all or EAGAIN
            else:
                _write_fully(self._fd, record)
        except BlockingIOError:
            if counted:
                self.dropped += messages
            return False
        except OSError:  # the writer died: these messages are lost with what it had not settled
            self._sent += messages
            if self._process.poll() is None:
                # the kernel closes a dying process's pipe before its exit status is there: `watch` reports the
                # death with its cause once it is (the messages meanwhile are lost, as these)
                if self._pipe_broken_at is None:
                    self._pipe_broken_at = time.monotonic()
                return False
            self._writer_died()
            return False
        self._sent += messages
        return True

    def watch(self) -> int:
        """Read the writer's reports, notice a writer that died, start a new one when the retry is due; changes
        at every start and end of an outage (`health()` then says more). Call it often (every tick): it does
        its work at most every 50 ms."""
        now = time.monotonic()
        if now < self._next_watch:
            return self._version
        self._next_watch = now + self._WATCH_INTERVAL_S
        for process in list(self._exited):
            if process.poll() is not None:
                self._exited.remove(process)
        if self._fd is not None:
            self._read_reports()
            if self._process.poll() is not None or (
                    self._pipe_broken_at is not None and now - self._pipe_broken_at > self._EXIT_STATUS_WAIT_S):
                self._writer_died()
        elif isinstance(self._replacement, BaseException):
            self._health.retry_failed(now, f"no new writer process: {describe(self._replacement)}")
            self._replacement = None
        elif self._replacement is not None:
            self._attach(*self._replacement)
            self._replacement = None
        elif self._health.retry_due(now) and self._spawner is None:
            self._spawner = threading.Thread(target=self._spawn_replacement, name="mcap-writer-spawn", daemon=True)
            self._spawner.start()
        return self._version

    def _spawn_replacement(self) -> None:
        try:
            self._replacement = self._spawn(self._file)
        except Exception as exc:
            self._replacement = exc
        finally:
            self._spawner = None

    def _read_reports(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while data := os.read(self._report_fd, 1 << 16):
                self._reports += data
        pos = 0
        while len(self._reports) - pos >= 4:
            size = int.from_bytes(self._reports[pos:pos + 4], "little")
            if len(self._reports) - pos - 4 < size:
                break
            self._report(pickle.loads(self._reports[pos + 4:pos + 4 + size]))
            pos += 4 + size
        del self._reports[:pos]

    def _report(self, report: dict[str, Any]) -> None:
        """One of the writer's reports: its outages become this sink's."""
        now, health = time.monotonic(), self._health
        lost, self._child_lost = report["lost_total"] - self._child_lost, report["lost_total"]
        self._settled = report["settled"]
        self._file = report["file"] or self._file
        self._child_reason = "" if report["writing"] else report["reason"]
        if report["writing"] and not health.writing:
            health.lose(lost)
            health.resumed(now, self._file)
            self._version += 1
        elif not report["writing"] and health.writing:
            health.stopped(now - report["stopped_s"], report["cause"], report["reason"], lost)
            self._version += 1
        else:
            health.lose(lost)
        if not report["writing"]:  # the writer's own outage and retries
            health.cause, health.reason, health.retries = report["cause"], report["reason"], report["retries"]
            health.next_retry_at = now + report["next_retry_s"]

    def _writer_died(self) -> None:
        self._read_reports()
        process, health, now = self._process, self._health, time.monotonic()
        code = process.poll()
        how = ("still exiting" if code is None else f"killed by {signal.Signals(-code).name}" if code < 0
               else f"exit code {code}")
        reason = f"the writer process {process.pid} died ({how})"
        if self._child_reason:
            reason = f"{self._child_reason}; {reason}"
        lost = self._sent - self._settled
        os.close(self._fd)
        os.close(self._report_fd)
        self._fd = None
        if code is None:
            self._exited.append(process)
        if health.writing:
            health.stopped(now, outage.WRITER_DIED, reason, lost)
            self._version += 1
        else:  # a new writer that died too, or one in an outage of its own: the same outage, a later retry
            health.stopped(now, outage.WRITER_DIED, reason, lost)
            health.retry_failed(now, reason)

    def health(self) -> dict[str, Any]:
        """Whether the log is being written and its outages (`WriterHealth.as_dict`), and the file."""
        return {**self._health.as_dict(time.monotonic()), "file": self._file}

    @property
    def queued(self) -> int:
        """Bytes in the pipe not yet read by the writer (0: it has caught up), like `ThreadLogSink.queued`."""
        import fcntl
        import termios

        if self._fd is None:
            return 0
        return struct.unpack("i", fcntl.ioctl(self._fd, termios.FIONREAD, b"\0\0\0\0"))[0]

    def backlogged(self) -> bool:
        """More than half the pipe (at most `BACKLOG_BYTES`) waits (a producer that can wait, lockstep,
        should); never once the writer has died (nothing would drain the pipe)."""
        return (self._fd is not None and self.queued > min(BACKLOG_BYTES, self._pipe_bytes // 2)
                and self._process.poll() is None)

    @property
    def paths(self) -> list[Path]:
        """The files this logger's writers have created so far."""
        return [p for p in log_files(self.log_dir)
                if (parsed := rotation.parse_log_file_name(p.name)) and parsed[0] == self._prefix
                and parsed[2] >= self._first_sequence]

    def close(self, timeout_s: float = 30.0) -> None:
        """Close the pipe: the writer writes what is queued, finishes the file and exits. Raises when it did
        not within `timeout_s`; a writer that had died is no failure here (`health()` tells)."""
        spawner = self._spawner
        if spawner is not None:
            spawner.join(timeout_s)
        if isinstance(self._replacement, tuple):
            self._attach(*self._replacement)
        self._replacement = None
        for process in self._exited:
            process.wait(timeout_s)
        if self._fd is None:
            return
        if self.dropped != self._dropped_logged:
            os.set_blocking(self._fd, True)
            with contextlib.suppress(OSError):
                self._send_drops()
        if self._fd is None:
            return
        os.close(self._fd)
        self._fd = None
        try:
            self._process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            raise RuntimeError(f"MCAP writer process did not finish within {timeout_s:g} s") from None
        self._read_reports()
        os.close(self._report_fd)
        if self._process.returncode != 0:
            self._writer_died_at_close()

    def _writer_died_at_close(self) -> None:
        code = self._process.returncode
        how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit code {code}"
        if self._health.writing:
            self._health.stopped(time.monotonic(), outage.WRITER_DIED,
                                 f"the writer process {self._process.pid} died ({how})", self._sent - self._settled)
            self._version += 1

    def __enter__(self) -> ProcessLogSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _write_fully(fd: int, record: bytes) -> None:
    view = memoryview(record)
    while view:
        try:
            view = view[os.write(fd, view):]
        except BlockingIOError:
            if len(view) == len(record):
                raise
            select.select([], [fd], [], 1.0)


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


_REPORT_INTERVAL_S = 0.1


def _writer_process() -> None:
    """The child of `ProcessLogSink`: stdin (the pipe) → `ResilientWriter` until the pipe closes; its reports
    (settled, outages) on stdout."""
    # Ctrl-C and systemd's SIGTERM reach the whole group: the parent decides when logging ends (pipe EOF).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    fd, report_fd = sys.stdin.fileno(), sys.stdout.fileno()
    os.set_blocking(report_fd, False)
    size = int.from_bytes(_read_exactly(fd, 4), "little")
    log_dir, channels, metadata, flush_interval_s, nice, writer_options = pickle.loads(_read_exactly(fd, size))
    with contextlib.suppress(OSError):
        os.setpriority(os.PRIO_PROCESS, 0, nice)

    def report(writer: ResilientWriter | None, failure: BaseException | None = None) -> None:
        if writer is None:
            state = {"writing": False, "cause": outage.cause_of(failure), "reason": outage.describe(failure),
                     "lost_total": 0, "settled": 0, "file": "", "stopped_s": 0.0, "retries": 0, "next_retry_s": 0.0}
        else:
            health = writer.health
            now = time.monotonic()
            state = {"writing": health.writing, "cause": health.cause, "reason": health.reason,
                     "lost_total": health.lost_total, "settled": writer.settled, "file": writer.file,
                     "stopped_s": now - health.stopped_at, "retries": health.retries,
                     "next_retry_s": max(0.0, health.next_retry_at - now)}
        with contextlib.suppress(BlockingIOError, BrokenPipeError):  # a report is superseded by the next
            os.write(report_fd, _frame_record(state))

    try:
        writer = ResilientWriter(log_dir, channels, metadata, **writer_options)
    except Exception as exc:  # the parent retries with a new writer process
        report(None, exc)
        raise
    report(writer)
    buffer = bytearray()
    next_flush = time.monotonic() + flush_interval_s
    reported = (writer.version, writer.settled)
    next_report = 0.0
    try:
        while True:
            ready, _, _ = select.select([fd], [], [], max(0.0, min(next_flush, next_report) - time.monotonic()))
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
                    record = pickle.loads(buffer[pos + 4:pos + 4 + size])
                    for entry in record if type(record) is list else (record,):  # `log_all`'s, `log`'s
                        writer.write(*entry)
                    pos += 4 + size
                del buffer[:pos]
            now = time.monotonic()
            if now >= next_flush:
                writer.flush()
                next_flush = now + flush_interval_s
            elif not writer.health.writing:
                writer.tend()
            state = (writer.version, writer.settled)
            # what a closed chunk settled at once (the parent counts the rest lost if this process dies); the
            # messages counted lost while stopped at most every _REPORT_INTERVAL_S
            if state != reported and (state[0] != reported[0] or writer.health.writing or now >= next_report):
                report(writer)
                reported, next_report = state, now + _REPORT_INTERVAL_S
            elif state == reported:
                next_report = next_flush
    finally:
        writer.close()
        report(writer)
