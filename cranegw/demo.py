"""`cranegw demo`: the daemon and the simulated drive in one process on a `virtual` bus."""

from __future__ import annotations

import asyncio
import dataclasses
import uuid
from pathlib import Path
from typing import Any

import can

from cranegw.config import Config
from cranegw.daemon import GatewayDaemon
from cranegw.gateway import DriveState
from cranegw.logschema import DaemonLog
from cranegw.metrics import MoveMetrics, move_metrics
from sim_drive.shell import DriveShell


@dataclasses.dataclass
class DemoResult:
    metrics: MoveMetrics
    records: list[dict[str, Any]]
    daemon: GatewayDaemon
    wall_s: float
    log_dir: Path | None
    log_paths: list[Path]


async def run_demo(cfg: Config, target: float = 0.6, duration_s: float = 15.0, realtime: bool = False,
                   planner_kind: str | None = None, log_dir: str | None = None) -> DemoResult:
    """Enable, move to `target`, record `duration_s` of the move; Table-I indices from the gateway's samples."""
    channel = f"cranegw-demo-{uuid.uuid4().hex[:8]}"
    gw_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    drive_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    daemon = GatewayDaemon(cfg, gw_bus, planner_kind, tick_source="timer" if realtime else "lockstep")
    drive = DriveShell(cfg, drive_bus, lockstep=not realtime)
    # lockstep logs as fast as it ticks: a writer thread would share the GIL with the loop and halve its
    # speed (bench.demo), a writer process works on the other core
    mcap = DaemonLog(cfg, log_dir, channel, writer="thread" if realtime else "process") if log_dir else None
    if mcap is not None:
        mcap.attach(daemon)
    records: list[dict[str, Any]] = []
    move_started: list[float] = []

    def collect(record: dict[str, Any]) -> None:
        if move_started:
            records.append(record)

    daemon.on_tick.append(collect)
    loop = asyncio.get_running_loop()
    started = loop.time()
    tasks = [asyncio.create_task(drive.run()), asyncio.create_task(daemon.run())]
    try:
        while not daemon.gateway.ready():
            await asyncio.sleep(cfg.daemon.period_s)
        _check(daemon.request("enable"))
        _check(daemon.request("move", target))
        move_started.append(daemon.now())
        while daemon.now() - move_started[0] < duration_s:
            if daemon.gateway.state is DriveState.FAULT:
                raise RuntimeError(f"demo faulted: {daemon.gateway.fault}")
            await asyncio.sleep(0.05 if realtime else 0.01)
    finally:
        daemon.stop()
        drive.stop()
        await asyncio.gather(*tasks, return_exceptions=True)
        if mcap is not None:
            mcap.close()
    wall = loop.time() - started
    t0 = records[0]["time_s"]
    metrics = move_metrics([r["time_s"] - t0 for r in records], [r["trolley_position_m"] for r in records],
                           [r["swing_angle_rad"] for r in records], [r["force_n"] for r in records], target,
                           cfg.planner.settle_tolerance_m)
    paths = mcap.logger.paths if mcap is not None else []
    return DemoResult(metrics, records, daemon, wall, Path(log_dir) if log_dir else None, paths)


def _check(reply: dict[str, Any]) -> None:
    if not reply.get("ok"):
        raise RuntimeError(f"demo: the gateway refused: {reply.get('error')}")
