"""`cranegw demo`: the daemon and the simulated drive in one process on a `virtual` bus.

`LocalCrane` is that pair, the one wiring of daemon and drive in one process: the demo, the tests'
harnesses and the soak benchmark all run it.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import math
import sys
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from cranegw.config import Config, axis_limits, axis_names, field_name, with_overrides
from cranegw.config.cycle import Cycle
from cranegw.config.plant import plant_config
from cranegw.config.profile import MasterSwitchProfile
from cranegw.control.commands import MoveRefused, move_target
from cranegw.core.metrics import MoveMetrics, PlanarMetrics, ReleaseMetrics, SettleRule, release_metrics
from cranegw.core.zones import Zone, load_point, margin_violation, smallest_clearance
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.gateway import GatewayState
from cranegw.gateway.cycle import CONFIRMING, ENDED
from cranegw.io.bus import LocalBus
from cranegw.log.daemonlog import DaemonLog
from sim_drive.shell import DriveShell


def _virtual(channel: str) -> can.BusABC:
    return LocalBus(channel)


class LocalCrane:
    """`async with LocalCrane(cfg) as crane:` runs a `GatewayDaemon` and a `DriveShell` on one in-process
    virtual bus (the drive in lockstep when the daemon's tick source is), with an MCAP log in `log_dir`; with
    `plant`, the simulated crane has that config's true parameters and the daemon keeps `cfg`."""

    def __init__(self, cfg: Config, *, log_dir: str | Path | None = None, writer: str = "thread",
                 gateway_bus: Callable[[str], can.BusABC] = _virtual, fault_seed: int = 1,
                 master_switch: MasterSwitchProfile | None = None, plant: Config | None = None):
        self.channel = f"cranegw-{uuid.uuid4().hex[:8]}"
        # the bus it really runs on, in the config: the log names this interface and its metadata says so
        cfg = self.cfg = with_overrides(cfg, bus={"interface": "virtual", "channel": self.channel})
        # the log first: a log directory that cannot be had leaves no bus open
        self.log = DaemonLog(cfg, str(log_dir), writer) if log_dir is not None else None
        self.daemon = GatewayDaemon(cfg, gateway_bus(self.channel))
        # the simulated crane: the gateway's config, or with `plant`'s true parameters (cranegw.config.plant)
        self.drive_cfg = plant_config(cfg, plant) if plant is not None else cfg
        self.drive = DriveShell(self.drive_cfg, _virtual(self.channel), lockstep=cfg.daemon.tick_source == "lockstep",
                                fault_seed=fault_seed, master_switch=master_switch)
        if self.log is not None:
            self.log.attach(self.daemon)
        self._tasks: list[asyncio.Task] = []

    async def __aenter__(self) -> LocalCrane:
        self._tasks = [asyncio.create_task(self.drive.run()), asyncio.create_task(self.daemon.run())]
        return self

    async def __aexit__(self, *exc: object) -> None:
        self.daemon.stop()
        self.drive.stop()
        results = await asyncio.gather(*self._tasks, return_exceptions=True)
        if self.log is not None:
            self.log.close()
        for result in results:
            if isinstance(result, BaseException) and exc[0] is None:
                raise result

    def finished(self) -> bool:
        """The daemon or the drive has ended (a failure: leaving the block raises it)."""
        return any(task.done() for task in self._tasks)

    def ended_because(self) -> BaseException:
        """Why the daemon or the drive ended: its exception (a simulated crane that diverged, say)."""
        failures = [task.exception() for task in self._tasks if task.done() and not task.cancelled()]
        return next((exc for exc in failures if exc is not None),
                    RuntimeError("demo: the daemon or the simulated drive ended early"))

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        return self.daemon.request(command, target)


class _OwnRefusal(logging.Filter):
    """The daemon's log line of a refused command: the demo reports the refusal of its own move itself."""

    def filter(self, record: logging.LogRecord) -> bool:
        return not (isinstance(record.args, tuple) and record.args[:1] == ("command",))


@dataclasses.dataclass
class DemoResult:
    metrics: MoveMetrics | PlanarMetrics
    records: list[dict[str, Any]]
    daemon: GatewayDaemon
    wall_s: float
    log_dir: Path | None
    log_paths: list[Path]


async def run_demo(cfg: Config, targets: float | tuple[float, ...] = 0.6, duration_s: float = 15.0,
                   realtime: bool = False, log_dir: str | None = None, hoist: tuple[float, ...] = (),
                   plant: Config | None = None, opcua: str | None = None) -> DemoResult:
    """Enable, move to `targets` (one per axis; a number for one axis) with the rope to `hoist` (m, one or
    two; a crane with a hoist), record `duration_s` of the move; Table-I indices from the gateway's samples.
    `plant`: the simulated crane's true parameters (the gateway keeps `cfg`). With `opcua` ([HOST:]PORT) an
    OPC UA server serves the crane while the demo runs."""
    targets = (targets,) if isinstance(targets, (int, float)) else tuple(targets)
    cfg = with_overrides(cfg, daemon={"tick_source": "timer" if realtime else "lockstep"})
    # lockstep logs as fast as it ticks: a writer thread would share the GIL with the loop and halve its
    # speed (bench.demo), a writer process works on the other core
    crane = LocalCrane(cfg, log_dir=log_dir, writer="thread" if realtime else "process", plant=plant)
    daemon = crane.daemon
    records: list[dict[str, Any]] = []
    move_started: list[float] = []

    def collect(record: dict[str, Any]) -> None:
        if move_started:
            records.append(record)

    daemon.on_tick.append(collect)
    loop = asyncio.get_running_loop()
    try:
        server = _opcua_server(crane, opcua) if opcua else None
    except BaseException:
        if crane.log is not None:
            crane.log.close()
        raise
    started = loop.time()
    try:
        await _demo_move(crane, targets, hoist, duration_s, realtime, move_started)
    finally:
        if server is not None:
            server.close()
    wall = loop.time() - started
    t0 = records[0]["time_s"]
    # the loop above notices the end some ticks late (it polls the wall clock): the indices cover the duration
    # asked for, whatever the polling, so that lockstep demos repeat to the digit
    records = [r for r in records if r["time_s"] - t0 < duration_s - 1e-9]
    from cranegw.analysis.replay import record_metrics  # after the run: the demo's start does not wait for it

    metrics = record_metrics(records, axis_names(cfg), targets, SettleRule.from_config(cfg))
    paths = crane.log.sink.paths if crane.log is not None else []
    return DemoResult(metrics, records, daemon, wall, Path(log_dir) if log_dir else None, paths)


def _opcua_server(crane: LocalCrane, address: str) -> Any:
    """The demo crane's OPC UA server (started, attached); its audits into the demo's log."""
    from cranegw.daemon.opcua import OpcUaServer
    from cranegw.gateway import Event

    loop = asyncio.get_running_loop()

    def audit(message: str, data: dict[str, Any]) -> None:
        if crane.log is not None:
            loop.call_soon_threadsafe(crane.log.event, Event(crane.daemon.now(), "audit", message, data))

    server = OpcUaServer(crane.cfg, crane.daemon, address, audit, "demo")
    server.attach()
    server.start()
    print(f"demo: the crane served over OPC UA at {server.endpoint} while the demo runs", file=sys.stderr)
    return server


async def _demo_move(crane: LocalCrane, targets: tuple[float, ...], hoist: tuple[float, ...], duration_s: float,
                     realtime: bool, move_started: list[float]) -> None:
    """Bring the crane up, enable, start the move (its start time into `move_started`), run `duration_s`."""
    daemon, cfg = crane.daemon, crane.cfg
    async with crane:
        await _enabled(crane)
        quiet = _OwnRefusal()
        logging.getLogger("cranegw").addFilter(quiet)
        try:
            reply = daemon.request("move", move_target(axis_names(cfg), targets, hoist))
        finally:
            logging.getLogger("cranegw").removeFilter(quiet)
        if not reply.get("ok"):
            raise MoveRefused(str(reply.get("error")))
        move_started.append(daemon.now())
        while daemon.now() - move_started[0] < duration_s:
            if crane.finished():      # before the gateway's fault: a drive that stopped sending is its cause
                raise crane.ended_because()
            if daemon.gateway.state is GatewayState.FAULT:
                raise RuntimeError(f"demo faulted: {daemon.gateway.fault}")
            await asyncio.sleep(0.05 if realtime else 0.01)


@dataclasses.dataclass
class ManualDemoResult:
    release: ReleaseMetrics
    records: list[dict[str, Any]]
    daemon: GatewayDaemon
    wall_s: float
    log_paths: list[Path]


async def run_manual_demo(cfg: Config, profile: MasterSwitchProfile, log_dir: str | None = None) -> ManualDemoResult:
    """Enable, then let the simulated master switch play `profile` in lockstep until its end; the release
    figures (`release_metrics`) from the gateway's samples after the operator last let go, with the sway band
    l·sin(planner.settle_swing_deg)."""
    cfg = with_overrides(cfg, daemon={"tick_source": "lockstep"}, manual={"master_switch": True})
    crane = LocalCrane(cfg, log_dir=log_dir, writer="process", master_switch=profile)
    daemon = crane.daemon
    records: list[dict[str, Any]] = []
    daemon.on_tick.append(records.append)
    loop = asyncio.get_running_loop()
    started = loop.time()
    async with crane:
        await _enabled(crane)
        while crane.drive.node.t < profile.end_s:
            if daemon.gateway.state is GatewayState.FAULT:
                raise RuntimeError(f"demo faulted: {daemon.gateway.fault}")
            await asyncio.sleep(0.01)
    wall = loop.time() - started
    names = axis_names(cfg)
    deflected = [r["time_s"] for r in records if any(r.get(field_name(a, "deflection")) for a in names)]
    if not deflected:
        raise RuntimeError(f"demo: {profile.source} never drove the crane (no enabled deflection reached it)")
    release = deflected[-1] + cfg.daemon.period_s
    rope = cfg.sim.plant(cfg.crane).rope_length_m
    band = rope * math.sin(math.radians(cfg.planner.settle_swing_deg))
    limits = [(axis_limits(cfg, a).travel_min_m, axis_limits(cfg, a).travel_max_m) for a in names]
    metrics = release_metrics([r["time_s"] for r in records],
                              [[r[field_name(a, "trolley_position_m")] for r in records] for a in names],
                              [[r[field_name(a, "swing_angle_rad")] for r in records] for a in names], rope, release,
                              band, cfg.planner.settle_tolerance_m, limits)
    paths = crane.log.sink.paths if crane.log is not None else []
    return ManualDemoResult(metrics, records, daemon, wall, paths)


@dataclasses.dataclass
class CycleDemoResult:
    cycle: dict[str, Any]                 # the gateway's `cycle` status at the end
    entries: list[dict[str, Any]]         # per entry: state, reason, arrival (s after the start), residual swing
    clearance: dict[str, Any]             # the load's smallest distance to any zone, swing included
    records: list[dict[str, Any]]
    daemon: GatewayDaemon
    wall_s: float
    log_paths: list[Path]


async def run_cycle_demo(cfg: Config, cycle: Cycle, log_dir: str | None = None, max_s: float = 900.0
                         ) -> CycleDemoResult:
    """Enable, run `cycle` in lockstep (confirming each entry that waits at once, as an operator would) until it
    is over or `max_s` of crane time passed; per entry its arrival and the largest swing while it dwelt, and the
    smallest clearance of the load to any zone over the whole run (`load_point` of every tick record)."""
    cfg = with_overrides(cfg, daemon={"tick_source": "lockstep"})
    crane = LocalCrane(cfg, log_dir=log_dir, writer="process")
    daemon = crane.daemon
    records: list[dict[str, Any]] = []
    daemon.on_tick.append(records.append)
    loop = asyncio.get_running_loop()
    started = loop.time()
    async with crane:
        await _enabled(crane)
        quiet = _OwnRefusal()
        logging.getLogger("cranegw").addFilter(quiet)
        try:
            reply = daemon.request("cycle", cycle.as_request(axis_names(cfg)))
        finally:
            logging.getLogger("cranegw").removeFilter(quiet)
        if not reply.get("ok"):
            raise MoveRefused(str(reply.get("error")))
        start = daemon.now()
        room = daemon.gateway.cycle
        while room.running and daemon.now() - start < max_s:
            if crane.finished():
                raise crane.ended_because()
            if room.phase == CONFIRMING:
                _check(daemon.request("confirm"))
            await asyncio.sleep(0.01)
        if room.running:
            daemon.request("stop")
        # the log goes on as long as replay needs to prove the last entry's settling time
        ended, proof_s = daemon.now(), SettleRule.from_config(cfg).proof_s
        while daemon.now() - ended < proof_s and not crane.finished():
            await asyncio.sleep(0.01)
    wall = loop.time() - started
    status = room.status(daemon.now())
    if status["state"] == ENDED and daemon.gateway.state is GatewayState.FAULT:
        raise RuntimeError(f"demo faulted: {daemon.gateway.fault}")
    run = [r for r in records if r["time_s"] >= start]
    paths = crane.log.sink.paths if crane.log is not None else []
    clearance = {**_smallest_clearance(cfg, daemon.gateway.zones.all(), run),
                 "anticollision_trips": dict(daemon.gateway.anticollision.trips)}
    return CycleDemoResult(status, _entry_figures(status, run, start, axis_names(cfg)), clearance, run, daemon, wall,
                           paths)


def _swing_deg(record: dict[str, Any], axes: tuple[str, ...]) -> float:
    return math.degrees(math.hypot(*(record[field_name(a, "swing_angle_rad")] for a in axes)))


def _entry_figures(status: dict[str, Any], records: list[dict[str, Any]], start: float, axes: tuple[str, ...]
                   ) -> list[dict[str, Any]]:
    """Each entry's state and reason, its arrival (s after the cycle's start) and its residual swing: the
    largest swing magnitude from its arrival until the crane left it (°)."""
    out = []
    for entry in status["entries"]:
        figures = {key: entry[key] for key in ("index", "name", "state", "reason")}
        reached, left = entry["reached_at_s"], entry["left_at_s"]
        figures["arrival_s"] = None if reached is None else reached - start
        window = [r for r in records if reached is not None and reached - 1e-9 <= r["time_s"] <= (left or reached)
                  + 1e-9]
        figures["residual_swing_deg"] = max((_swing_deg(r, axes) for r in window), default=None)
        out.append(figures)
    return out


def _smallest_clearance(cfg: Config, zones: tuple[Zone, ...], records: list[dict[str, Any]]) -> dict[str, Any]:
    """The load's smallest distance to any zone over `records` (its point from the measured positions, rope and
    swing of each tick), the zone and when; and whether every zone's margin held, else the first breach."""
    axes = axis_names(cfg)
    rope = cfg.sim.plant(cfg.crane).rope_length_m
    height = cfg.crane.suspension_height_m
    best: tuple[float, str | None, float | None] = (math.inf, None, None)
    breach = None
    for r in records:
        point = load_point([r[field_name(a, "trolley_position_m")] for a in axes], r.get("rope_length_m", rope),
                           [r[field_name(a, "swing_angle_rad")] for a in axes], height)
        distance, name = smallest_clearance(zones, point)
        if distance < best[0]:
            best = (distance, name, r["time_s"])
        hit = margin_violation(zones, point) if breach is None else None
        if hit is not None:
            breach = {"zone": hit[0].name, "clearance_m": hit[1], "margin_m": hit[0].margin_m,
                      "at_s": r["time_s"] - records[0]["time_s"]}
    distance, name, when = best
    margins = {zone.name: zone.margin_m for zone in zones}
    return {"smallest_clearance_m": None if name is None else distance, "zone": name, "margin_m": margins.get(name),
            "at_s": None if when is None else when - records[0]["time_s"], "margins_kept": breach is None,
            "first_breach": breach}


async def _enabled(crane: LocalCrane) -> None:
    """Once the gateway is up (its inputs fresh, the protocol's boot done), enable it and wait until the drives
    confirm; the crane's end or a fault on the way is an error."""
    daemon, period = crane.daemon, crane.cfg.daemon.period_s
    while not daemon.gateway.ready() or daemon.gateway.protocol.not_ready():
        if crane.finished():
            raise crane.ended_because()
        if daemon.gateway.state is GatewayState.FAULT:
            raise RuntimeError(f"demo: the gateway did not come up: {daemon.gateway.fault}")
        await asyncio.sleep(period)
    _check(daemon.request("enable"))
    while daemon.gateway.state is GatewayState.ENABLING:
        if crane.finished():
            raise crane.ended_because()
        await asyncio.sleep(period)


def _check(reply: dict[str, Any]) -> None:
    if not reply.get("ok"):
        raise RuntimeError(f"demo: the gateway refused: {reply.get('error')}")


async def run_commission_demo(cfg: Config, plant: Config | None, bounds: tuple[float, float], speed_cap: float,
                              log_dir: str | None = None) -> dict[str, Any]:
    """Enable, then commission the simulated crane (true parameters: `plant`) in lockstep within `bounds` (m) at
    `speed_cap` of the rated speed: the commissioning's final status (`cranegw.gateway.commission`)."""
    cfg = with_overrides(cfg, daemon={"tick_source": "lockstep"})
    crane = LocalCrane(cfg, log_dir=log_dir, writer="process", plant=plant)
    daemon = crane.daemon
    async with crane:
        await _enabled(crane)
        _check(daemon.request("commission", {"range": list(bounds), "speed_cap": speed_cap}))
        while daemon.gateway.commissioning is not None:
            if crane.finished():
                raise crane.ended_because()
            await asyncio.sleep(0.01)
    return daemon.gateway.commissioned
