"""What the `/scene` channel (the crane in Foxglove's 3D panel) costs: the log's size with and without it, and
the time to make one scene, on the sample cycle of the lab crane with its hoist over its two zones.

    .venv/bin/python -m bench.scene [--interval 0.1]

The cycle runs twice in lockstep (`cranegw demo --cycle config/cycle-hoist.yaml`), once with the scene at the
interval and once with it off; the figures are bytes of the finished MCAP file per hour of crane time. The
times, medians of 2000 on that crane under way (its zones, a leg's path, the cycle's targets): the tick's part,
`SceneFeed.scene` (the `Scene` tuple, once per interval), and the writer's, `Scene.message` (its dicts; the live
view's too, while a viewer subscribes). No goal in the issue: figures only (docs/LOGS.md).
"""

from __future__ import annotations

import argparse
import asyncio
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from bench import command_line
from cranegw.cli.demo import run_cycle_demo
from cranegw.config import Config, axis_names, load_config, with_overrides
from cranegw.config.cycle import load_cycle
from cranegw.log.daemonlog import SceneFeed
from cranegw.log.reader import log_files, read_messages

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config/hoist.yaml"
CYCLE = ROOT / "config/cycle-hoist.yaml"


def log_mb_per_hour(cfg: Config) -> tuple[float, float]:
    """(MB per hour of crane time, crane seconds) of the sample cycle's log on `cfg`."""
    cycle = load_cycle(CYCLE, axis_names(cfg), cfg.hoist.drive != "none")
    with tempfile.TemporaryDirectory() as scratch:
        asyncio.run(run_cycle_demo(cfg, cycle, log_dir=scratch))
        [path] = log_files(scratch)
        times = [m["time_s"] for _, _, m in read_messages(path, topics=["/cranegw/tick"])]
        span = times[-1] - times[0]
        return os.path.getsize(path) / span * 3600 / 1e6, span


def _median_us(work: Callable[[], object]) -> float:
    samples = []
    for _ in range(2000):
        start = time.perf_counter()
        work()
        samples.append(time.perf_counter() - start)
    return statistics.median(samples) * 1e6


def build_us(cfg: Config) -> tuple[float, float]:
    """Median µs of the tick's part of one scene and of making its message, on a gateway of `cfg` under way on a
    cycle's first leg."""
    from devtools.harness import RecordingRig

    rig = RecordingRig(cfg)
    rig.run(0.1)
    rig.request("enable")
    rig.run(0.1)
    rig.request("cycle", load_cycle(CYCLE, axis_names(cfg), True).as_request(axis_names(cfg)))
    rig.run(1.0)
    feed = SceneFeed(cfg, rig.gw)
    record = rig.records[-1]
    scene = feed.scene(record, 0)
    assert "path" in scene.ids() and "targets" in scene.ids(), scene.ids()
    return _median_us(lambda: feed.scene(record, 0)), _median_us(scene.message)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--interval", type=float, default=0.1, help="daemon.scene_interval_s, s")
    args = parser.parse_args(argv)
    cfg = load_config(CONFIG)
    with_scene, span = log_mb_per_hour(with_overrides(cfg, daemon={"scene_interval_s": args.interval}))
    without, _ = log_mb_per_hour(with_overrides(cfg, daemon={"scene_interval_s": 0.0}))
    tick_us, message_us = build_us(cfg)
    print(f"- the sample cycle's log ({span:.1f} s of crane time): {with_scene:.1f} MB/h with the scene every "
          f"{args.interval:g} s, {without:.1f} MB/h without: +{with_scene - without:.1f} MB/h "
          f"({(with_scene / without - 1) * 100:.0f} %)")
    print(f"- one scene: {tick_us:.0f} µs on the tick (median), once per {args.interval:g} s; its message made in "
          f"{message_us:.0f} µs by the writer")
    print(command_line("bench.scene", argv))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
