"""How big and how costly the daemon's MCAP log is: bytes per hour by channel, writer CPU, zstd levels, and
the encodings weighed against the one the daemon writes.

    .venv/bin/python -m bench.logging [--seconds 60] [--levels 3 9 19]

The messages are those the daemon logs (`cranegw.log.daemonlog`: every tick, every frame both ways, every
event) of `bench.workload.BusyCrane`, the same run as the one-hour log of `bench.replay`, collected in
memory and then written synchronously by `RotatingMcapWriter` once per zstd level, so that the writer's
CPU (JSON with the schema's rounding, the frames' protobuf blocks, zstd, file writes) is measured alone:
seconds of CPU per second of log, as a percentage of one core. Log times are those `DaemonLog` gives (the
wall clock at log time). The effect of logging on tick lateness is measured on the real daemon in
`bench.realtime`.

The encodings weighed (docs/LOGS.md, "Why this encoding"), each lossless, each in MCAP chunks of a second at
the daemon's zstd level: the tick channel as JSON (the daemon's), as protobuf (a message per tick, its floats
as doubles) and in columns (a block per second: rounded fields as integer steps, exact floats as the XOR of
the one before, byte planes; not written by the daemon: a viewer could not plot it); the frames as JSON (a
message per tick, 87765f4) and as the daemon's protobuf blocks; and the floor of a message per tick on two
channels (every body empty: the MCAP message records and their indexes alone).
Goal (issues 4 and 25): ≤ 30 MB per hour for the one-axis crane at 5 ms ticks, nothing dropped.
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

from bench import command_line, verdict  # noqa: E402
from bench.workload import BusyCrane  # noqa: E402
from cranegw.config import Config  # noqa: E402
from cranegw.log.canframes import FRAMES_TOPIC  # noqa: E402
from cranegw.log.daemonlog import EVENT_TOPIC, TICK_TOPIC, DaemonLog, channels, decimals  # noqa: E402
from cranegw.log.encoding import encode_message, rounding_plan  # noqa: E402
from cranegw.log.files import RotatingMcapWriter  # noqa: E402
from cranegw.log.mcapfile import DEFAULT_ZSTD_LEVEL as ZSTD_LEVEL  # noqa: E402
from cranegw.log.mcapfile import McapFile  # noqa: E402
from cranegw.log.metadata import run_metadata  # noqa: E402
from cranegw.log.scene import SCENE_TOPIC  # noqa: E402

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


GOAL_MB_H = 30.0


def _chunked_bytes(encoded: list[tuple[str, int, bytes, int | None]]) -> int:
    """Bytes of an MCAP file (our writer, a chunk per second of log time) holding these encoded messages, less
    those of the same file without them."""
    def size(messages: list[tuple[str, int, bytes, int | None]]) -> int:
        with tempfile.TemporaryFile() as out:
            mcap = McapFile(out)
            mcap.start("bench")
            ids = {topic: mcap.add_channel(topic, {"title": topic}) for topic in {m[0] for m in encoded}}
            next_flush = encoded[0][1] + 1_000_000_000
            for sequence, (topic, log_time, data, publish) in enumerate(messages, 1):
                mcap.add_message(ids[topic], log_time, data, publish, sequence)
                if log_time >= next_flush:
                    mcap.flush_chunk()
                    next_flush = log_time + 1_000_000_000
            mcap.finish()
            return out.tell()
    return size(encoded) - size([])


def _tick_protobuf(ticks: list[dict[str, Any]]) -> list[bytes]:
    """Each tick as a protobuf message of the tick schema's fields (numbers double, integers int64), its
    rounded fields rounded as the JSON writes them."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    fd = descriptor_pb2.FieldDescriptorProto
    schema = channels(Config())[TICK_TOPIC]
    places = decimals(Config())[TICK_TOPIC]
    file = descriptor_pb2.FileDescriptorProto(name="bench_tick.proto", package="bench", syntax="proto3")
    message = file.message_type.add(name="Tick")
    kinds = {"number": fd.TYPE_DOUBLE, "integer": fd.TYPE_INT64, "boolean": fd.TYPE_BOOL, "string": fd.TYPE_STRING}
    for number, (name, prop) in enumerate(schema["properties"].items(), 1):
        message.field.add(name=name, number=number, type=kinds[prop["type"]], label=fd.LABEL_OPTIONAL,
                          proto3_optional=True, oneof_index=number - 1)
        message.oneof_decl.add(name=f"_{name}")
    pool = descriptor_pool.DescriptorPool()
    pool.Add(file)
    tick = message_factory.GetMessageClass(pool.FindMessageTypeByName("bench.Tick"))
    return [tick(**{k: round(v, places[k]) if k in places else v for k, v in record.items() if v is not None})
            .SerializeToString() for record in ticks]


def _planes(values: Any) -> bytes:
    """A column's bytes plane by plane (every value's first byte, then every second byte, …)."""
    import numpy as np

    return np.ascontiguousarray(values.view(np.uint8).reshape(len(values), -1).T).tobytes()


def _tick_columns(ticks: list[dict[str, Any]], per_block: int) -> list[bytes]:
    """The ticks in blocks of `per_block`, field by field: a rounded field as the steps of its integer count
    of its last decimal, an exact float as the XOR of its bits with the one before, an integer as the step of
    its step; byte planes; a presence column per field (a value may be absent)."""
    import numpy as np

    schema = channels(Config())[TICK_TOPIC]["properties"]
    places = decimals(Config())[TICK_TOPIC]
    blocks = []
    for start in range(0, len(ticks), per_block):
        block = ticks[start:start + per_block]
        parts = []
        for name, prop in schema.items():
            values = [record.get(name) for record in block]
            parts.append(bytes(v is not None for v in values))
            if prop["type"] == "number" and name in places:
                counts = np.array([int(f"{v:.{places[name]}f}".replace(".", "")) if v is not None else 0
                                   for v in values], dtype=np.int64)
                parts.append(_planes(np.diff(counts, prepend=0)))
            elif prop["type"] == "number":
                bits = np.array([0.0 if v is None else v for v in values]).view(np.uint64)
                parts.append(_planes(bits ^ np.concatenate([[0], bits[:-1]]).astype(np.uint64)))
            elif prop["type"] == "integer":
                ints = np.array([0 if v is None else v for v in values], dtype=np.int64)
                parts.append(_planes(np.diff(np.diff(ints, prepend=0), prepend=0)))
            else:
                names = prop.get("enum", [False, True])
                parts.append(bytes(0 if v is None else names.index(v) for v in values))
        blocks.append(b"".join(parts))
    return blocks


def alternatives(logged: list[Logged], per_hour: float) -> list[tuple[str, float]]:
    """(encoding, MB per hour) of each encoding weighed, at the daemon's zstd level."""
    plans = {topic: rounding_plan(decimals(Config()).get(topic, {}), schema)
             for topic, schema in channels(Config()).items()}
    ticks = [(t, m, p) for topic, t, m, p in logged if topic == TICK_TOPIC]
    frames = [(t, m, p) for topic, t, m, p in logged if topic == FRAMES_TOPIC]
    ticks_per_s = round(1e9 / ((ticks[-1][0] - ticks[0][0]) / (len(ticks) - 1)))
    mb = per_hour / 1e6
    rows = [
        ("tick channel: JSON, a message per tick (the daemon's)",
         _chunked_bytes([(TICK_TOPIC, t, encode_message(plans[TICK_TOPIC], m), p) for t, m, p in ticks]) * mb),
        ("tick channel: protobuf, a message per tick (floats as doubles)",
         _chunked_bytes([(TICK_TOPIC, t, data, p) for (t, _, p), data in
                         zip(ticks, _tick_protobuf([m for _, m, _ in ticks]), strict=True)]) * mb),
        ("tick channel: columns, a block per second (a viewer cannot plot it; not written)",
         _chunked_bytes([(TICK_TOPIC, ticks[k * ticks_per_s][0], data, None) for k, data in
                         enumerate(_tick_columns([m for _, m, _ in ticks], ticks_per_s))]) * mb),
        ("frames channel: JSON, a message per tick's frames (87765f4)",
         _chunked_bytes([(FRAMES_TOPIC, t, encode_message({}, m), p) for t, m, p in frames]) * mb),
        ("frames channel: protobuf columns, a block per chunk (the daemon's)",
         write(logged, ZSTD_LEVEL, frozenset([FRAMES_TOPIC]))[0] * per_hour / 1e6),
        ("the floor of a message per tick on two channels (bodies empty: records and indexes)",
         _chunked_bytes([(topic, t, b"", p) for topic, t, _, p in logged if topic in (TICK_TOPIC, FRAMES_TOPIC)])
         * mb),
    ]
    return rows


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
    counts = {topic: sum(1 for t, *_ in logged if t == topic)
              for topic in (TICK_TOPIC, FRAMES_TOPIC, EVENT_TOPIC, SCENE_TOPIC)}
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
    for topic in (TICK_TOPIC, FRAMES_TOPIC, EVENT_TOPIC, SCENE_TOPIC):
        size, _ = write(logged, ZSTD_LEVEL, frozenset([topic]))
        print(f"| {topic} | {counts[topic] / ticks:.2f} | {size * per_hour / 1e6:.1f} |")
    print(f"\nOnce per file: {empty_file(ZSTD_LEVEL) / 1e3:.1f} kB (config and version metadata, schemas, summary).")
    print(f"\nThe encodings weighed (each alone, zstd {ZSTD_LEVEL}, chunks of a second):")
    print()
    print("| encoding | MB per hour |")
    print("|---|---|")
    for name, mb_per_hour in alternatives(logged, per_hour):
        print(f"| {name} | {mb_per_hour:.1f} |")
    mb_h = sizes[ZSTD_LEVEL] * per_hour / 1e6
    print()
    print(f"- ≤ {GOAL_MB_H:g} MB per hour at the daemon's zstd {ZSTD_LEVEL}: {mb_h:.1f} MB → "
          f"{verdict(mb_h, GOAL_MB_H)}")
    budget = GOAL_MB_H * 1e6 / (ticks * per_hour)
    print(f"  ({GOAL_MB_H:g} MB per hour is {budget:.1f} B per tick for everything, compressed, with the MCAP "
          "records; a message per tick costs its record and its 16-byte index before a byte of its content)")
    print(command_line("bench.logging", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
