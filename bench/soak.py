"""Soak: lockstep operation with random retargets and random single-frame faults, checked as it runs.

The daemon and the simulated drive run in one process on a `virtual` bus in lockstep (deterministic for
a seed), with the MCAP log. Every few seconds of crane time a new target (some while still moving, some
after the move settled); every second or two one single-frame fault the gateway must ride through
(a dropped, bit-flipped or repeated sensor frame, a burst of foreign IDs). Pass criteria (exit 0):

- no FAULT at all (none of these faults may cause one);
- after every settle (MOVING → HOLDING) the error is below 1 mm, both measured and true (the model's);
- RSS grows by less than 5 MB from the minute after the warm-up (30 s of crane time) to the last minute
  (lowest sample of each: the log writer's buffers breathe by ~10 MB);
- every tick is in the MCAP log: the tick numbers read back are 1 … ticks run, none missing.

    .venv/bin/python -m bench.soak --duration 300      # CI (five minutes of crane time)
    .venv/bin/python -m bench.soak --duration 3600     # the benchmark (one hour)

Prints one JSON object with the figures (and a line per failed criterion on stderr).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import random
import sys
import tempfile
import time
from collections import Counter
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
RSS_EVERY_S = 2.0
RSS_WINDOW_S = 60.0
TRAVEL = (0.05, 1.8)
RETARGET_EVERY_S = (2.0, 6.0)
FAULT_EVERY_S = (0.5, 2.5)
SENSOR_ROLES = ("encoder", "swing", "status")   # heartbeats are not per-tick: one lost is a timeout by design
SETTLE_ERROR_M = 1e-3
RSS_GROWTH_MB = 5.0


def rss_mb() -> float:
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


class Soak:
    """The schedule (driven by the daemon's tick hook, so crane time is exact) and the checks."""

    def __init__(self, daemon: GatewayDaemon, drive: DriveShell, duration_s: float, seed: int):
        self.daemon, self.drive = daemon, drive
        self.duration = duration_s
        self.rng = random.Random(seed)
        self.next_retarget = 1.0
        self.next_fault = WARMUP_S / 2
        self.wait_for_settle = False
        self.retargets = 0
        self.mid_move_retargets = 0
        self.settles: list[tuple[float, float]] = []      # (measured, true) |x − target| at each settle, m
        self.faults_injected: Counter[str] = Counter()
        self.unexpected: list[str] = []
        self.rss: list[tuple[float, float]] = []          # (crane time s, RSS MB)
        self._next_rss = 0.0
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
        if t >= self._next_rss:
            self.rss.append((t, rss_mb()))
            self._next_rss = t + RSS_EVERY_S
        if t >= self.duration:
            self.done.set()
            return
        if gw.state is GatewayState.DISABLED and gw.ready():
            self.daemon.request("enable")
        elif gw.state in (GatewayState.HOLDING, GatewayState.MOVING) and t >= self.next_retarget:
            self._retarget(t, gw.state is GatewayState.MOVING)
        if t >= self.next_fault:
            self._fault()
            self.next_fault = t + self.rng.uniform(*FAULT_EVERY_S)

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

    def rss_growth_mb(self) -> tuple[float, float]:
        """(RSS after the warm-up, growth since), MB: the lowest sample of the minute after the warm-up
        against the lowest of the last minute. The log writer's queue and chunk buffer breathe by ~10 MB;
        their troughs are the baseline, so that breathing is not taken for growth (nor hides it)."""
        early = [mb for t, mb in self.rss if WARMUP_S <= t < WARMUP_S + RSS_WINDOW_S]
        late = [mb for t, mb in self.rss if t >= self.duration - RSS_WINDOW_S]
        if not early or not late:
            return math.nan, math.nan
        return min(early), min(late) - min(early)


async def run(duration_s: float, seed: int, log_dir: str) -> dict[str, Any]:
    cfg = with_overrides(Config(), daemon={"tick_source": "lockstep"})
    crane = LocalCrane(cfg, log_dir=log_dir, fault_seed=seed)
    daemon, drive = crane.daemon, crane.drive
    soak = Soak(daemon, drive, duration_s, seed)
    wall = time.monotonic()
    async with crane:
        while not soak.done.is_set() and not crane.finished():
            await asyncio.sleep(0.2)
    wall = time.monotonic() - wall
    paths = crane.log.sink.paths
    gw = daemon.gateway
    logged = [json.loads(data)["tick"] for _, _, data in read_raw_messages(log_dir, [TICK_TOPIC])]
    settle_errors = [max(pair) for pair in soak.settles]
    rss_warm, rss_growth = soak.rss_growth_mb()
    return {
        "command": f"python -m bench.soak --duration {duration_s:g} --seed {seed}",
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
        "rss_warm_mb": round(rss_warm, 1), "rss_growth_mb": round(rss_growth, 2),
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
    if not result["rss_growth_mb"] < RSS_GROWTH_MB:
        problems.append(f"RSS grew {result['rss_growth_mb']} MB ≥ {RSS_GROWTH_MB:g} MB")
    if not result["log_complete"]:
        problems.append(f"the log holds {result['ticks_logged']} ticks of {result['ticks']} (or not in order)")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.soak", description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=300.0, help="crane time to run, s (300; 3600 benchmark)")
    parser.add_argument("--seed", type=int, default=1, help="random schedule and faults (1)")
    parser.add_argument("--log-dir", help="MCAP log directory (default: a temporary one, removed afterwards)")
    args = parser.parse_args(argv)
    if args.duration < WARMUP_S + 2 * RSS_WINDOW_S:
        parser.error(f"--duration must be at least {WARMUP_S + 2 * RSS_WINDOW_S:g} s (warm-up and two RSS windows)")
    with tempfile.TemporaryDirectory(prefix="cranegw-soak-") as tmp:
        log_dir = args.log_dir or str(Path(tmp) / "logs")
        result = asyncio.run(run(args.duration, args.seed, log_dir))
    problems = failures(result, args.duration)
    result["passed"] = not problems
    print(json.dumps(result, indent=1))
    for problem in problems:
        print(f"soak: FAILED: {problem}", file=sys.stderr)
    return 0 if not problems else 1


if __name__ == "__main__":
    sys.exit(main())
