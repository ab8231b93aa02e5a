"""Soak: lockstep operation with random retargets and random single-frame faults, checked as it runs.

The daemon and the simulated drive run in one process on a `virtual` bus in lockstep (deterministic for
a seed), with the MCAP log. Every few seconds of crane time a new target (some while still moving, some
after the move settled); every second or two one single-frame fault the gateway must ride through
(a dropped, bit-flipped or repeated sensor frame, a burst of foreign IDs). Pass criteria (exit 0):

- no FAULT at all (none of these faults may cause one);
- after every settle (MOVING → HOLDING) the error is below 1 mm, both measured and true (the model's);
- no leak: the Python objects alive (pymalloc's allocated blocks: every object of up to 512 bytes, and the
  head of every larger one) grow by less than `LEAK_BOUND_BLOCKS` from the first window after the warm-up
  (30 s of crane time; a window is a minute) to the last, the lowest sample of each (the log writer's queue
  breathes by tens of thousands, so the fewest at any tick). The bound is a third of what one object kept
  per tick would add between the windows of the shortest run (150 s, 30 000 ticks), and 2.5 times the
  spread of the minutes' troughs over an hour (4 100 blocks); the open MCAP file's summary adds no object
  per chunk, and the soak keeps its samples in arrays (docs/BENCHMARKS.md, "Memory");
- every tick is in the MCAP log: the tick numbers read back are 1 … ticks run, none missing.

Reported besides: the gc-tracked objects by type that grew between the end of the first window and the end,
and with `--trace` the live allocations by traceback through cranegw/ and sim_drive/ (tracemalloc from the
warm-up on; it slows the run ten-fold and more). The process's RSS is a goal, reported as met or MISSED, not a pass
criterion: it also holds what the C allocator keeps (glibc's arenas, zstd's buffers), which settles over
minutes on a loaded machine. Goal: less than 5 MB from the first window to the last (lowest sample of
each); `--window 3600` compares the first hour after the warm-up with the last.

    .venv/bin/python -m bench.soak --duration 300                  # CI (five minutes of crane time)
    .venv/bin/python -m bench.soak --duration 3600                 # the benchmark (one hour)
    .venv/bin/python -m bench.soak --duration 28800 --window 3600  # the bound: the first hour against the 8th

Prints one JSON object with the figures (and a line per failed criterion on stderr).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import math
import random
import sys
import tempfile
import time
import tracemalloc
from array import array
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from cranegw.cli.demo import LocalCrane
from cranegw.config import Config, with_overrides
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.gateway import Event, GatewayState
from cranegw.log.daemonlog import TICK_TOPIC
from cranegw.log.reader import read_raw_messages
from sim_drive.faults import Fault
from sim_drive.shell import DriveShell

WARMUP_S = 30.0
SAMPLE_EVERY_S = 2.0
WINDOW_S = 60.0
TRAVEL = (0.05, 1.8)
RETARGET_EVERY_S = (2.0, 6.0)
FAULT_EVERY_S = (0.5, 2.5)
SENSOR_ROLES = ("encoder", "swing", "status")   # heartbeats are not per-tick: one lost is a timeout by design
SETTLE_ERROR_M = 1e-3
RSS_GROWTH_MB = 5.0
LEAK_BOUND_BLOCKS = 10_000
TRACE_FRAMES = 6          # enough to reach our own frame from inside json, zstd or mcap
TOP_DIFFS = 8
OUR_CODE = ("*/cranegw/*", "*/sim_drive/*")


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


class Series:
    """(a, b) pairs kept in two arrays of doubles: no Python object per sample, so the soak's own records do
    not grow the objects it counts."""

    def __init__(self) -> None:
        self._a, self._b = array("d"), array("d")

    def append(self, pair: tuple[float, float]) -> None:
        self._a.append(pair[0])
        self._b.append(pair[1])

    def __iter__(self) -> Iterator[tuple[float, float]]:
        return zip(self._a, self._b, strict=True)

    def __len__(self) -> int:
        return len(self._a)


def object_counts() -> Counter[str]:
    """gc-tracked objects by type name."""
    return Counter(type(o).__name__ for o in gc.get_objects())


def trough_growth(samples: Series, first: tuple[float, float], last: tuple[float, float]
                  ) -> tuple[float, float]:
    """(lowest sample in the `first` window, lowest in `last` minus it); NaN when a window has none.
    Troughs, so that the log writer's breathing is neither taken for growth nor hides it."""
    early = [v for t, v in samples if first[0] <= t < first[1]]
    late = [v for t, v in samples if last[0] <= t <= last[1]]
    if not early or not late:
        return math.nan, math.nan
    return min(early), min(late) - min(early)


def top_diffs(new: tracemalloc.Snapshot, old: tracemalloc.Snapshot) -> list[dict[str, Any]]:
    """The tracebacks through our code (cranegw/, sim_drive/) whose live allocations grew most between the
    snapshots: the innermost of our frames and the innermost frame."""
    filters = [tracemalloc.Filter(True, pattern, all_frames=True) for pattern in OUR_CODE]
    stats = new.filter_traces(filters).compare_to(old.filter_traces(filters), "traceback")
    out = []
    for stat in sorted(stats, key=lambda s: s.size_diff, reverse=True)[:TOP_DIFFS]:
        frames = list(reversed(stat.traceback))      # innermost first
        ours = next(f for f in frames if "/cranegw/" in f.filename or "/sim_drive/" in f.filename)
        where = [f"{frame.filename.rpartition('/')[2]}:{frame.lineno}" for frame in (ours, frames[0])]
        out.append({"bytes": stat.size_diff, "blocks": stat.count_diff, "ours": where[0], "innermost": where[1]})
    return out


class Soak:
    """The schedule (driven by the daemon's tick hook, so crane time is exact) and the checks."""

    def __init__(self, daemon: GatewayDaemon, drive: DriveShell, duration_s: float, seed: int,
                 window_s: float = WINDOW_S, trace: bool = False):
        self.daemon, self.drive = daemon, drive
        self.duration = duration_s
        self.first_window = (WARMUP_S, WARMUP_S + window_s)
        self.last_window = (duration_s - window_s, duration_s)
        self.rng = random.Random(seed)
        self.next_retarget = 1.0
        self.next_fault = WARMUP_S / 2
        self.wait_for_settle = False
        self.retargets = 0
        self.mid_move_retargets = 0
        self.settles = Series()                           # (measured, true) |x − target| at each settle, m
        self.faults_injected: Counter[str] = Counter()
        self.unexpected: list[str] = []
        self.rss = Series()                               # (crane time s, RSS MB)
        # (crane time s, the fewest pymalloc blocks allocated at any tick since the last sample)
        self.blocks = Series()
        self._fewest_blocks = sys.maxsize
        self.trace = trace
        self.traced = Series()                            # (crane time s, KiB allocated since the warm-up, alive)
        # at the end of the first window and at the end: gc-tracked objects by type (and tracemalloc's snapshot)
        self.snapshots: list[tuple[Counter[str], tracemalloc.Snapshot | None]] = []
        self._next_sample = 0.0
        self._last_state = ""
        self.done = asyncio.Event()
        daemon.on_tick.append(self.on_tick)
        daemon.on_event.append(self.on_event)

    def on_tick(self, record: dict[str, Any]) -> None:
        t = record["time_s"]
        gw = self.daemon.gateway
        if record["state"] == "HOLDING" and self._last_state == "MOVING":
            # settled this tick (the record holds the target it settled on; the drive is at the same time)
            target = record["target_m"]
            self.settles.append((abs(record["trolley_position_m"] - target),
                                 abs(self.drive.node.model.trolley_position - target)))
        self._last_state = record["state"]
        # every tick (~10 µs): the writer's queue and chunk breathe by tens of thousands of blocks between ticks
        self._fewest_blocks = min(self._fewest_blocks, sys.getallocatedblocks())
        if t >= self._next_sample:
            self._sample(t)
            self._next_sample = t + SAMPLE_EVERY_S
        if t >= self.duration:
            self._snapshot()
            self.done.set()
            return
        if gw.state is GatewayState.DISABLED and gw.ready():
            self.daemon.request("enable")
        elif gw.state in (GatewayState.HOLDING, GatewayState.MOVING) and t >= self.next_retarget:
            self._retarget(t, gw.state is GatewayState.MOVING)
        if t >= self.next_fault:
            self._fault()
            self.next_fault = t + self.rng.uniform(*FAULT_EVERY_S)

    def _sample(self, t: float) -> None:
        self.rss.append((t, rss_mb()))
        self.blocks.append((t, self._fewest_blocks))
        self._fewest_blocks = sys.maxsize
        if self.trace and t >= WARMUP_S and not tracemalloc.is_tracing():
            tracemalloc.start(TRACE_FRAMES)
        if tracemalloc.is_tracing():
            self.traced.append((t, tracemalloc.get_traced_memory()[0] / 1024))
        if t >= self.first_window[1] and not self.snapshots:
            self._snapshot()

    def _snapshot(self) -> None:
        if len(self.snapshots) < 2:
            self.snapshots.append((object_counts(), tracemalloc.take_snapshot() if tracemalloc.is_tracing() else None))

    def _retarget(self, t: float, moving: bool) -> None:
        if moving and self.wait_for_settle:
            return                        # this one is to settle before the next target
        target = round(self.rng.uniform(*TRAVEL), 4)
        if self.daemon.request("move", target)["ok"]:
            self.retargets += 1
            self.mid_move_retargets += moving
        self.wait_for_settle = self.rng.random() < 0.5
        self.next_retarget = t + self.rng.uniform(*RETARGET_EVERY_S)

    def _fault(self) -> None:
        kind = self.rng.choice(("drop", "flip", "repeat", "flood"))
        if kind == "flood":
            fault = Fault("flood", count=self.rng.randint(5, 40), duration=self.daemon.period)
        else:
            fault = Fault(kind, role=self.rng.choice(SENSOR_ROLES), count=1)
        self.drive.faults.add(fault, self.drive.node.t)
        self.faults_injected[f"{kind}:{fault.role}" if fault.role else kind] += 1

    def on_event(self, event: Event) -> None:
        if event.kind == "fault":
            self.unexpected.append(f"{event.time:.3f} s: {event.message}")
            self.done.set()

    def growth(self, samples: Series) -> tuple[float, float]:
        """(first window's trough, last window's trough minus it) of samples (RSS, blocks, traced)."""
        return trough_growth(samples, self.first_window, self.last_window)

    def where_it_grew(self) -> dict[str, Any]:
        """Between the end of the first window and the end: the gc-tracked types whose count grew most, and
        (traced) the tracebacks through our code whose live allocations grew most."""
        if len(self.snapshots) < 2:
            return {}
        (old_counts, old), (new_counts, new) = self.snapshots
        grown = sorted(((n, new_counts[n] - old_counts[n]) for n in new_counts), key=lambda kv: -kv[1])
        out: dict[str, Any] = {"objects_total": [sum(old_counts.values()), sum(new_counts.values())],
                               "objects": {name: n for name, n in grown[:TOP_DIFFS] if n > 0}}
        if old is not None and new is not None:
            out["allocations"] = top_diffs(new, old)
        return out


def troughs(samples: Series, start_s: float, window_s: float) -> list[float]:
    """The lowest sample of each consecutive window from `start_s` on (the trend, without the breathing)."""
    by_window: dict[int, float] = {}
    for t, v in samples:
        if t >= start_s:
            k = int((t - start_s) // window_s)
            by_window[k] = min(v, by_window.get(k, v))
    return [by_window[k] for k in sorted(by_window)]


async def run(duration_s: float, seed: int, log_dir: str, window_s: float = WINDOW_S, trace: bool = False
              ) -> dict[str, Any]:
    cfg = with_overrides(Config(), daemon={"tick_source": "lockstep"})
    crane = LocalCrane(cfg, log_dir=log_dir, fault_seed=seed)
    daemon, drive = crane.daemon, crane.drive
    soak = Soak(daemon, drive, duration_s, seed, window_s, trace)
    wall = time.monotonic()
    async with crane:
        while not soak.done.is_set() and not crane.finished():
            await asyncio.sleep(0.2)
    wall = time.monotonic() - wall
    paths = crane.log.sink.paths
    gw = daemon.gateway
    logged = [json.loads(data)["tick"] for _, _, data in read_raw_messages(log_dir, [TICK_TOPIC])]
    settle_errors = [max(pair) for pair in soak.settles]
    rss_warm, rss_growth = soak.growth(soak.rss)
    blocks_first, blocks_growth = soak.growth(soak.blocks)
    options = (f" --window {window_s:g}" if window_s != WINDOW_S else "") + (" --trace" if trace else "")
    memory: dict[str, Any] = {}
    if trace:
        traced_first, traced_growth = soak.growth(soak.traced)
        memory = {"traced_first_kib": round(traced_first, 1), "traced_growth_kib": round(traced_growth, 1),
                  "tracemalloc_own_kib": round(tracemalloc.get_tracemalloc_memory() / 1024)}
        tracemalloc.stop()
    return {
        "command": f"python -m bench.soak --duration {duration_s:g} --seed {seed}{options}",
        "crane_time_s": daemon.now(), "wall_s": round(wall, 1), "speed_x": round(daemon.now() / wall, 1),
        "ticks": gw.tick_index, "ticks_logged": len(logged),
        "log_complete": logged == list(range(1, gw.tick_index + 1)),
        "log_files": len(paths), "log_bytes": sum(p.stat().st_size for p in paths),
        "retargets": soak.retargets, "mid_move_retargets": soak.mid_move_retargets, "settles": len(soak.settles),
        "settle_error_max_mm": round(1e3 * max(settle_errors, default=0.0), 4),
        "settle_error_max_true_mm": round(1e3 * max((t for _, t in soak.settles), default=0.0), 4),
        "faults_injected": dict(sorted(soak.faults_injected.items())),
        "frames_rejected": gw.frames_rejected,
        "e2e": gw.protocol.e2e_counts(),
        "unexpected_faults": soak.unexpected, "final_state": gw.state.value,
        "windows_s": [soak.first_window, soak.last_window],
        "blocks_first": blocks_first, "blocks_growth": blocks_growth, "blocks_bound": LEAK_BOUND_BLOCKS,
        "blocks_troughs": [round(n) for n in troughs(soak.blocks, WARMUP_S, window_s)],
        **memory, "grew": soak.where_it_grew(),
        "rss_first_mb": round(rss_warm, 1), "rss_growth_mb": round(rss_growth, 2),
        "rss_goal": f"< {RSS_GROWTH_MB:g} MB → {'met' if rss_growth < RSS_GROWTH_MB else 'MISSED'}",
        "rss_troughs_mb": [round(mb, 1) for mb in troughs(soak.rss, WARMUP_S, window_s)],
        "rss_min_max_mb": [round(min(mb for _, mb in soak.rss), 1), round(max(mb for _, mb in soak.rss), 1)],
        "tick_stats": daemon.stats.summary(),
    }


def failures(result: dict[str, Any], duration_s: float) -> list[str]:
    problems = []
    if result["unexpected_faults"]:
        problems.append(f"unexpected FAULT: {result['unexpected_faults'][0]}")
    if result["crane_time_s"] < duration_s - 1.0:
        problems.append(f"ran {result['crane_time_s']:.1f} s of crane time, not {duration_s:g} s")
    if result["settles"] == 0:
        problems.append("no move settled")
    if result["settle_error_max_mm"] >= SETTLE_ERROR_M * 1e3:
        problems.append(f"settle error {result['settle_error_max_mm']} mm ≥ 1 mm")
    if not result["blocks_growth"] < LEAK_BOUND_BLOCKS:
        problems.append(f"the Python objects alive grew by {result['blocks_growth']:.0f} blocks ≥ "
                        f"{LEAK_BOUND_BLOCKS} (grew: {result['grew']})")
    if not result["log_complete"]:
        problems.append(f"the log holds {result['ticks_logged']} ticks of {result['ticks']} (or not in order)")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0,
                        help="crane time to run, s (300: CI; 3600: the hour; 28800 with --window 3600: the bound)")
    parser.add_argument("--seed", type=int, default=1, help="random schedule and faults (1)")
    parser.add_argument("--window", type=float, default=WINDOW_S,
                        help=f"crane time of the first and the last window compared, s ({WINDOW_S:g})")
    parser.add_argument("--trace", action="store_true",
                        help="trace the allocations from the warm-up on (tracemalloc, ten times slower) and "
                             "report where they grew")
    parser.add_argument("--log-dir", help="MCAP log directory (default: a temporary one, removed afterwards)")
    args = parser.parse_args(argv)
    if args.window < 5 * SAMPLE_EVERY_S or args.duration < WARMUP_S + 2 * args.window:
        parser.error(f"--window must be at least {5 * SAMPLE_EVERY_S:g} s and --duration at least "
                     f"{WARMUP_S:g} s + 2 × --window (the warm-up and two windows)")
    with tempfile.TemporaryDirectory(prefix="cranegw-soak-") as tmp:
        log_dir = args.log_dir or str(Path(tmp) / "logs")
        result = asyncio.run(run(args.duration, args.seed, log_dir, args.window, args.trace))
    problems = failures(result, args.duration)
    result["passed"] = not problems
    print(json.dumps(result, indent=1))
    for problem in problems:
        print(f"soak: FAILED: {problem}", file=sys.stderr)
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
