"""`cranegw run`: the daemon as a service (systemd Type=notify), composed from its shells."""

from __future__ import annotations

import asyncio
import contextlib
import errno
import logging
import os
import signal

from cranegw.config import Config
from cranegw.control.server import ControlServer
from cranegw.daemon import sdnotify
from cranegw.daemon.daemon import GatewayDaemon
from cranegw.daemon.liveview import LiveView
from cranegw.daemon.metrics import PlantMetrics, instance_name
from cranegw.daemon.opcua import OpcUaServer
from cranegw.daemon.zonestate import StateFileError, ZoneStateFile
from cranegw.gateway import Event
from cranegw.io.bus import BusError, id_filters, open_bus
from cranegw.log.daemonlog import DaemonLog
from cranegw.protocol import create

log = logging.getLogger("cranegw")


class StartError(Exception):
    """`run` could not take what it serves on (the bus, the control socket, a listen address); logged."""


def _realtime(cfg: Config) -> None:
    """SCHED_FIFO and mlockall when asked and permitted; never required."""
    prio = cfg.daemon.realtime_priority
    if prio is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
            log.info("SCHED_FIFO priority %d", prio)
        except (OSError, AttributeError) as exc:
            log.warning("SCHED_FIFO not permitted (%s): running with normal scheduling", exc)
    if cfg.daemon.lock_memory:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
            log.warning("mlockall not permitted (errno %d): memory may be paged", ctypes.get_errno())
        else:
            log.info("memory locked (mlockall)")


async def serve(cfg: Config) -> int:
    """Run the daemon on `cfg` until SIGTERM or SIGINT (a controlled stop); the exit code. StartError when
    what it serves on cannot be had."""
    # kernel filters on socketcan; elsewhere python-can filters in software, which also drops error frames
    # (bus-off would go unseen), and the gateway ignores foreign IDs itself anyway
    filters = id_filters(create(cfg).receive_ids()) if cfg.bus.interface == "socketcan" else None
    try:
        bus = open_bus(cfg.bus, filters)
    except BusError as exc:
        log.error("%s", exc)
        raise StartError(str(exc)) from None
    log.info("bus %s:%s open (%s protocol)", cfg.bus.interface, cfg.bus.channel, cfg.protocol)
    daemon = GatewayDaemon(cfg, bus)
    if cfg.daemon.state_file:
        zone_state = ZoneStateFile(cfg.daemon.state_file, daemon.gateway)
        try:
            zone_state.load()
        except StateFileError as exc:   # never run without the no-go zones it was told to keep
            log.error("%s", exc)
            bus.shutdown()
            raise StartError(str(exc)) from None
        zone_state.attach(daemon)
    else:
        log.warning("the variable no-go zones are not kept across a restart (empty daemon.state_file)")
    directory = cfg.daemon.log_dir
    mcap = DaemonLog(cfg, directory) if directory else None
    if mcap is not None:
        mcap.attach(daemon)
    else:
        log.warning("MCAP logging is off (empty log directory)")
    servers: list[LiveView | PlantMetrics | OpcUaServer] = []
    logs = [mcap] if mcap is not None else []
    loop = asyncio.get_running_loop()

    def write_audit(message: str, data: dict) -> None:
        for daemon_log in logs:
            daemon_log.event(Event(daemon.now(), "audit", message, data))

    def audit(message: str, data: dict) -> None:
        """A client's misdeed into the logs, always from the loop's next turn: reports come from the servers'
        threads, and from inside the live view's own logging (which must not be re-entered)."""
        with contextlib.suppress(RuntimeError):     # the loop has ended: the log is finished
            loop.call_soon_threadsafe(write_audit, message, data)

    starting = ""
    try:
        if cfg.daemon.foxglove:
            starting = f"live view {cfg.daemon.foxglove}"
            live = LiveView(cfg.daemon.foxglove, cfg, f"cranegw {instance_name(cfg)}", audit)
            servers.append(live)
            logs.append(live.hooks(cfg))
            logs[-1].attach(daemon)
        if cfg.daemon.metrics:
            starting = f"metrics {cfg.daemon.metrics}"
            metrics = PlantMetrics(daemon.gateway, instance_name(cfg), mcap.sink if mcap is not None else None)
            servers.append(metrics)
            metrics.attach(daemon)
            metrics.serve(cfg.daemon.metrics, audit)
        if cfg.daemon.opcua:
            starting = f"OPC UA {cfg.daemon.opcua}"
            opcua = OpcUaServer(cfg, daemon, cfg.daemon.opcua, audit, instance_name(cfg))
            opcua.attach()
            opcua.start()
            servers.append(opcua)
    except (RuntimeError, OSError, ValueError) as exc:  # the address is taken or not ours, a bad users file
        if getattr(exc, "errno", None) == errno.EAFNOSUPPORT or os.strerror(errno.EAFNOSUPPORT) in str(exc):
            exc = OSError(f"{os.strerror(errno.EAFNOSUPPORT)}: IP is not allowed here (under systemd: "
                          "RestrictAddressFamilies; install cranegw@.service.d/network.conf, docs/SERVICE.md §13)")
        log.error("%s: %s", starting, exc)
        for server in servers:
            server.close()
        if mcap is not None:
            mcap.close()
        bus.shutdown()
        raise StartError(f"{starting}: {exc}") from None
    control = None
    if cfg.daemon.socket:
        control = ControlServer(cfg.daemon.socket, daemon, cfg.daemon.socket_group, audit=audit,
                                daemon_clock=daemon.now)
        try:
            await control.start()
        except (RuntimeError, ValueError, OSError) as exc:
            log.error("control socket %s: %s", cfg.daemon.socket, exc)
            for server in servers:
                server.close()
            if mcap is not None:
                mcap.close()
            bus.shutdown()
            raise StartError(f"control socket {cfg.daemon.socket}: {exc}") from None
        log.info("control socket %s", cfg.daemon.socket)
    stopping: list[asyncio.Task] = []

    def on_signal(signame: str) -> None:
        if stopping:
            return
        log.info("%s: controlled stop", signame)
        sdnotify.stopping()
        stopping.append(loop.create_task(daemon.controlled_stop()))

    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, on_signal, sig.name)
    _realtime(cfg)
    try:
        await daemon.run()
    finally:
        if control is not None:
            await control.close()
        for server in servers:
            server.close()
        await asyncio.sleep(0)      # the audits the servers' threads handed to the loop, into the log
        if mcap is not None:
            try:
                mcap.close()
            except RuntimeError as exc:  # a writer hung on its disk: the crane has stopped all the same
                log.error("MCAP log: %s", exc)
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.remove_signal_handler(sig)
    if stopping:
        with contextlib.suppress(Exception):
            await stopping[0]
    last_log = mcap.sink.paths[-1] if mcap is not None and mcap.sink.paths else "-"
    log.info("stopped (%s); log %s", daemon.gateway.state.value, last_log)
    return 0
