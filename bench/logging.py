"""How big and how costly the daemon's MCAP log is: bytes per hour by channel, writer CPU, zstd levels.

    .venv/bin/python -m bench.logging [--seconds 60] [--levels 3 9 19]

The messages are those the daemon logs (`cranegw.log.daemonlog`: every tick, every frame both ways, every
event) of `bench.workload.BusyCrane`, the same run as the one-hour log of `bench.replay`, collected in
memory and then written synchronously by `RotatingMcapWriter` once per zstd level, so that the writer's
CPU (JSON with the schema's rounding, zstd, file writes) is measured alone: seconds of CPU per second of
log, as a percentage of one core. Log times are those `DaemonLog` gives (the wall clock at log time).
The effect of logging on tick lateness is measured on the real daemon in `bench.realtime`.
Goal (issue 4): ≤ 30 MB per hour.
"""

from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's directory comes first on sys.path and this file would shadow the standard
# library's `logging` (which python-can imports): drop it, and make the repository importable instead.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).resolve().parent]
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import argparse  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

from bench import command_line  # noqa: E402
from bench.workload import BusyCrane  # noqa: E402
from cranegw.config import Config  # noqa: E402
from cranegw.log.canframes import FRAMES_TOPIC  # noqa: E402
from cranegw.log.daemonlog import EVENT_TOPIC, TICK_TOPIC, DaemonLog, channels, decimals  # noqa: E402
from cranegw.log.files import RotatingMcapWriter  # noqa: E402
from cranegw.log.mcapfile import DEFAULT_ZSTD_LEVEL as ZSTD_LEVEL  # noqa: E402
from cranegw.log.metadata import run_metadata  # noqa: E402

Logged = tuple[str, int, dict[str, Any], int | None]


class _Recorder:
    """A `LogSink` that keeps what `DaemonLog` gives it, in memory."""

    def __init__(self) -> None:
        self.logged: list[Logged] = []
        self.dropped = 0
        self.paths: list[Path] = []

    def log(self, topic: str, log_time_ns: int, message: dict[str, Any], publish_time_ns: int | None = None) -> bool:
        self.logged.append((topic, log_time_ns, message, publish_time_ns))
        return True

    def backlogged(self) -> bool:
        return False

    def close(self) -> None:
        pass


def collect(seconds: float) -> tuple[list[Logged], int]:
    """The (topic, log time ns, message) the daemon's log gets over `seconds` of crane time; ticks."""
    crane = BusyCrane()
    recorder = _Recorder()
    DaemonLog.over(recorder, crane.rig.cfg).attach(crane.rig)
    ticks = crane.ticks_in(seconds / 3600)
    for _ in range(ticks):
        crane.step()
    return recorder.logged, ticks


def write(logged: list[Logged], level: int, topics: frozenset[str] | None = None) -> tuple[int, float]:
    """(bytes on disk, writer CPU s) of writing `logged` (only `topics`, if given) at zstd `level`.

    The bytes exclude what every file has once (metadata with the config, schemas, summary: `empty_file`).
    """
    with tempfile.TemporaryDirectory() as tmp:
        writer = RotatingMcapWriter(tmp, channels(Config()), run_metadata(), zstd_level=level, max_file_bytes=None,
                                    max_file_age_s=None, decimals=decimals(Config()))
        flush_every = 1_000_000_000  # the logger closes a chunk every second of log time
        next_flush = logged[0][1] + flush_every
        cpu0 = time.process_time()
        for sequence, (topic, log_time, message, publish_time) in enumerate(logged, 1):
            if topics is None or topic in topics:
                writer.write(topic, log_time, message, publish_time, sequence)
            if log_time >= next_flush:
                writer.flush()
                next_flush = log_time + flush_every
        writer.close()
        cpu = time.process_time() - cpu0
        size = sum(p.stat().st_size for p in Path(tmp).glob("*.mcap"))
    return size - empty_file(level), cpu


def empty_file(level: int) -> int:
    """Bytes of a log file without messages: paid once per file (a file holds up to an hour or 64 MB)."""
    with tempfile.TemporaryDirectory() as tmp:
        RotatingMcapWriter(tmp, channels(Config()), run_metadata(), zstd_level=level,
                           decimals=decimals(Config())).close()
        return sum(p.stat().st_size for p in Path(tmp).glob("*.mcap"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="crane time to log (s)")
    parser.add_argument("--levels", type=int, nargs="+", default=[3, ZSTD_LEVEL, 19])
    args = parser.parse_args(argv)
    levels = sorted(set(args.levels) | {ZSTD_LEVEL})      # the daemon's level is always measured
    logged, ticks = collect(args.seconds)
    # log times come at the workload's speed, not the crane's: chunks are closed per second of crane time
    span = logged[-1][1] - logged[0][1]
    stretch = 1e9 * args.seconds / span
    logged = [(topic, logged[0][1] + round((t - logged[0][1]) * stretch), m, p) for topic, t, m, p in logged]
    per_hour = 3600 / args.seconds
    counts = {topic: sum(1 for t, *_ in logged if t == topic) for topic in (TICK_TOPIC, FRAMES_TOPIC, EVENT_TOPIC)}
    frames = sum(len(m["frames"]) for t, _, m, _ in logged if t == FRAMES_TOPIC)
    print(f"{ticks} ticks ({args.seconds:g} s of crane time at 5 ms): {counts[TICK_TOPIC]} ticks, "
          f"{frames} frames in {counts[FRAMES_TOPIC]} messages, {counts[EVENT_TOPIC]} events logged")
    print()
    print("| zstd level | MB per hour | B per tick | writer CPU (% of a core) |")
    print("|---|---|---|---|")
    sizes = {}
    for level in levels:
        size, cpu = write(logged, level)
        sizes[level] = size
        mark = " (the daemon's)" if level == ZSTD_LEVEL else ""
        print(f"| {level}{mark} | {size * per_hour / 1e6:.1f} | {size / ticks:.1f} | {cpu / args.seconds * 100:.2f} |")
    print()
    print(f"By channel at zstd {ZSTD_LEVEL} (each written alone):")
    print()
    print("| channel | messages per tick | MB per hour |")
    print("|---|---|---|")
    for topic in (TICK_TOPIC, FRAMES_TOPIC, EVENT_TOPIC):
        size, _ = write(logged, ZSTD_LEVEL, frozenset([topic]))
        print(f"| {topic} | {counts[topic] / ticks:.2f} | {size * per_hour / 1e6:.1f} |")
    headers_only = [(topic, t, {}, p) for topic, t, _, p in logged]
    size, _ = write(headers_only, ZSTD_LEVEL)
    print(f"| the MCAP message records alone (every message's body `{{}}`) | {len(logged) / ticks:.2f} | "
          f"{size * per_hour / 1e6:.1f} |")
    print(f"\nOnce per file: {empty_file(ZSTD_LEVEL) / 1e3:.1f} kB (config and version metadata, schemas, summary).")
    mb_h = sizes[ZSTD_LEVEL] * per_hour / 1e6
    print()
    print(f"- ≤ 30 MB per hour at the daemon's zstd {ZSTD_LEVEL}: {mb_h:.1f} MB → {'met' if mb_h <= 30 else 'MISSED'}")
    budget = 30e6 / (len(logged) * per_hour)
    print(f"  (30 MB per hour is {budget:.1f} B per logged message, compressed and with its MCAP record: "
          f"{len(logged) / ticks:.2f} messages per tick, the frames logged one after another in one message)")
    print(command_line("bench.logging", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
