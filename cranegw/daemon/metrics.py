"""Plant metrics: a Prometheus exposition (prometheus-client) of what the gateway does.

Counted from the daemon's hooks (in the control loop, a few counter increments per tick): ticks, their
lateness (a histogram) and missed ticks, frames received, sent and rejected (by reason), faults (by
reason). Read when scraped (in the exposition's thread): the state, the end-to-end check results per
input and status, the log's drops and bytes, whether it is written, its outages and what they lost.
Every metric is `cranegw_…` with an `instance` label, the crane's name (`daemon.instance`). Off unless
`daemon.metrics` (or `cranegw run --metrics`) names an address; loopback by default.

The exposition serves each scraper in a thread of its own, at most `MAX_SCRAPERS` at once (more are closed
at once), each for at most `SCRAPE_TIMEOUT_S` per read or write: a scraper that hangs up, stalls or sends
garbage costs its connection, never the daemon, and is audited (`audit(message, data)`, called from those
threads), repeats summarised with a count (`RepeatedAudit`).
"""

from __future__ import annotations

import contextlib
import http.server
import logging
import socket
import socketserver
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
from prometheus_client import CollectorRegistry, Counter, Histogram, MetricsHandler
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector

from cranegw.config import Config, listen_address
from cranegw.control.server import Audit, RepeatedAudit, logged
from cranegw.gateway import Event, Gateway, GatewayState
from cranegw.gateway.anticollision import TRIP_KINDS
from cranegw.gateway.cycle import ENTRY_STATES
from cranegw.gateway.manual import MODES
from cranegw.log.outage import CAUSES
from cranegw.log.sinks import LogSink
from cranegw.protocol.e2e import E2EStatus

log = logging.getLogger("cranegw")

# what a received frame's classification means for the count of rejected frames: None (not one of ours)
# and the accepting end-to-end results are not rejections; every other classification names its reason
ACCEPTED = frozenset({None, E2EStatus.INITIAL.value, E2EStatus.OK.value, E2EStatus.SOME_LOST.value})
LATENESS_BUCKETS_S = (5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 5e-2, 0.1)
MAX_SCRAPERS = 8
SCRAPE_TIMEOUT_S = 5.0


def instance_name(cfg: Config) -> str:
    """The crane's name in the metrics: `daemon.instance`, else the config file's name without .yaml."""
    if cfg.daemon.instance:
        return cfg.daemon.instance
    source = Path(cfg.source)
    return source.stem if source.suffix in (".yaml", ".yml") else "cranegw"


class PlantMetrics:
    """The metrics of one gateway; `attach` to a daemon's hooks, `serve` to expose them over HTTP."""

    def __init__(self, gateway: Gateway, instance: str, log_sink: LogSink | None = None):
        self.registry = CollectorRegistry()
        self.instance = instance
        label = {"instance": instance}

        def counter(name: str, doc: str, *labels: str) -> Counter:
            return Counter(name, doc, ["instance", *labels], registry=self.registry)

        self._ticks = counter("cranegw_ticks", "control ticks run").labels(**label)
        self._missed = counter("cranegw_missed_ticks", "control ticks missed (the loop woke too late for them)"
                               ).labels(**label)
        self._lateness = Histogram("cranegw_tick_lateness_seconds", "wake-up after the tick's deadline, s",
                                   ["instance"], buckets=LATENESS_BUCKETS_S, registry=self.registry).labels(**label)
        self._received = counter("cranegw_frames_received", "CAN frames received").labels(**label)
        self._sent = counter("cranegw_frames_sent", "CAN frames sent").labels(**label)
        self._rejected = counter("cranegw_frames_rejected", "received frames refused, by reason (E2E result, "
                                 "implausible, error frame, another node's command)", "reason")
        self._faults = counter("cranegw_faults", "faults latched, by reason", "reason")
        self._warnings = counter("cranegw_drive_warnings", "drive warnings raised (CiA 402 statusword bit 7), by node",
                                 "node")
        self._missed_seen = 0
        self.registry.register(_ReadAtScrape(gateway, instance, log_sink))
        self._server: Any = None

    def attach(self, daemon: Any) -> None:
        daemon.on_tick.append(self.tick)
        daemon.on_event.append(self.event)
        daemon.on_frame.append(self.frame)

    def tick(self, record: dict[str, Any]) -> None:
        self._ticks.inc()
        self._lateness.observe(record["lateness_s"])
        missed = record["missed_ticks"]  # the gateway's running total
        if missed > self._missed_seen:
            self._missed.inc(missed - self._missed_seen)
            self._missed_seen = missed

    def event(self, event: Event) -> None:
        if event.kind == "fault" and "cleared" not in event.data:
            self._faults.labels(instance=self.instance, reason=event.data.get("reason", event.message)).inc()
        elif event.kind == "protocol" and event.data.get("warning") is True:
            self._warnings.labels(instance=self.instance, node=str(event.data.get("node"))).inc()

    def frame(self, at: float, msg: can.Message, direction: str) -> None:
        if direction == "tx":
            self._sent.inc()
            return
        self._received.inc()
        status = direction.partition(":")[2] or None
        if status not in ACCEPTED:
            self._rejected.labels(instance=self.instance, reason=status).inc()

    def serve(self, address: str, audit: Audit | None = None) -> tuple[str, int]:
        """Start the exposition on [HOST:]PORT (a thread of its own); the address it listens on. OSError when
        the address is taken or not this host's."""
        host, port = listen_address(address)
        self._server = _Exposition(host, port, MetricsHandler.factory(self.registry), audit)
        threading.Thread(target=self._server.serve_forever, name="cranegw-metrics", daemon=True).start()
        port = self._server.server_address[1]
        log.info("metrics: http://%s:%d/metrics", host if ":" not in host else f"[{host}]", port)
        return host, port

    def close(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()


class _Exposition(socketserver.ThreadingMixIn, http.server.HTTPServer):
    """The HTTP server of the metrics: bounded in scrapers and in time, every misbehaving one audited."""

    daemon_threads = True

    def __init__(self, host: str, port: int, handler: type[MetricsHandler], audit: Audit | None):
        self.address_family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
        self.audits = RepeatedAudit(logged(audit), {"server": "metrics"})
        self._lock = threading.Lock()
        self._active = 0
        handler = type("Scrape", (_Scrape, handler), {})
        super().__init__((host, port), handler)

    def process_request(self, request: Any, client_address: Any) -> None:
        with self._lock:
            full = self._active >= MAX_SCRAPERS
            self._active += not full
        if full:
            self.report("connections", f"more than {MAX_SCRAPERS} scrapers at once: closed", client_address)
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            with self._lock:
                self._active -= 1

    def handle_error(self, request: Any, client_address: Any) -> None:
        exc = sys.exc_info()[1]
        reason = "vanished" if isinstance(exc, ConnectionError) else "error"
        self.report(reason, f"{type(exc).__name__}: {exc}", client_address)

    def report(self, reason: str, message: str, client_address: Any) -> None:
        """Audit one misbehaving scraper (repeats summarised: `RepeatedAudit`)."""
        peer = f"{client_address[0]}:{client_address[1]}" if isinstance(client_address, tuple) else "?"
        self.audits.report(reason, f"metrics: scraper {peer}: {message}", peer=peer)

    def server_close(self) -> None:
        super().server_close()
        self.audits.flush()


class _Scrape(MetricsHandler):
    """One scraper's connection: one request, each read or write within `SCRAPE_TIMEOUT_S`."""

    timeout = SCRAPE_TIMEOUT_S
    server: _Exposition

    def handle(self) -> None:
        super().handle()
        if not getattr(self, "raw_requestline", b"x"):
            self.server.report("silent", "closed without a request", self.client_address)

    def log_error(self, format: str, *args: Any) -> None:  # a timeout, a malformed request (answered 4xx)
        self.server.report("request", format % args, self.client_address)


class _ReadAtScrape(Collector):
    """What is read when scraped: the state, the operational mode and the deflections in force, the E2E results,
    the log's drops and bytes."""

    def __init__(self, gateway: Gateway, instance: str, log_sink: LogSink | None):
        self._gateway, self._instance, self._sink = gateway, instance, log_sink

    def collect(self) -> Iterator[Any]:
        state = GaugeMetricFamily("cranegw_state", "gateway state (1: the current one)",
                                  labels=["instance", "state"])
        current = self._gateway.state
        for s in GatewayState:
            state.add_metric([self._instance, s.value], 1.0 if s is current else 0.0)
        yield state
        yield from self._manual()
        yield from self._cycle()
        yield from self._anticollision()
        e2e = CounterMetricFamily("cranegw_e2e_status", "end-to-end check results, per protected input and status",
                                  labels=["instance", "input", "status"])
        for name, counts in self._gateway.protocol.e2e_counts().items():
            for status, n in counts.items():
                e2e.add_metric([self._instance, name, status], n)
        yield e2e
        if self._sink is None:
            return
        dropped = CounterMetricFamily("cranegw_log_dropped", "log messages dropped (the writer fell behind)",
                                      labels=["instance"])
        dropped.add_metric([self._instance], self._sink.dropped)
        yield dropped
        health = self._sink.health()
        writing = GaugeMetricFamily("cranegw_log_writing", "1 while the log is written, 0 while logging is stopped "
                                    "(a full disk, its directory removed, the writer died)", labels=["instance"])
        writing.add_metric([self._instance], 1.0 if health["writing"] else 0.0)
        yield writing
        lost = CounterMetricFamily("cranegw_log_lost", "log messages lost while logging was stopped",
                                   labels=["instance"])
        lost.add_metric([self._instance], health["lost_total"])
        yield lost
        outages = CounterMetricFamily("cranegw_log_outages", "times logging stopped, by cause",
                                      labels=["instance", "cause"])
        for cause in CAUSES:
            outages.add_metric([self._instance, cause], health["outages_by_cause"].get(cause, 0))
        yield outages
        size = GaugeMetricFamily("cranegw_log_bytes", "bytes of the log files this run has written (on disk now)",
                                 labels=["instance"])
        total = 0
        for path in self._sink.paths:
            with contextlib.suppress(FileNotFoundError):  # rotated away over the size cap
                total += path.stat().st_size
        size.add_metric([self._instance], total)
        yield size

    def _manual(self) -> Iterator[Any]:
        gateway = self._gateway
        mode = GaugeMetricFamily("cranegw_mode", "operational mode, OPC 40020 (1: the current one)",
                                 labels=["instance", "mode"])
        for name in MODES:
            mode.add_metric([self._instance, name], 1.0 if name == gateway.mode else 0.0)
        yield mode
        deflection = GaugeMetricFamily("cranegw_deflection", "manual mode: the operator's deflection in force, a "
                                       "fraction −1 … 1 of the rated speed (0: none)", labels=["instance", "axis"])
        valid = gateway.manual.deflections(gateway.last_tick or 0.0) if gateway.law.manual is not None else None
        for i, axis in enumerate(gateway.axis_names):
            deflection.add_metric([self._instance, axis], valid[i] if valid is not None else 0.0)
        yield deflection

    def _anticollision(self) -> Iterator[Any]:
        room = self._gateway.anticollision
        nearest = room.nearest
        gauge = GaugeMetricFamily("cranegw_zone_clearance_m", "anticollision: the measured load's smallest clearance "
                                  "to a no-go zone less that zone's margin, m (negative: inside the margin), at the "
                                  "last active tick", labels=["instance", "zone"])
        if nearest is not None:
            zone, clearance, margin, _ = nearest
            gauge.add_metric([self._instance, zone], clearance - margin)
        yield gauge
        trips = CounterMetricFamily("cranegw_anticollision_trips", "anticollision trips, by kind (margin: a "
                                    "controlled stop; collision: a fault)", labels=["instance", "kind"])
        for kind in TRIP_KINDS:
            trips.add_metric([self._instance, kind], room.trips[kind])
        yield trips

    def _cycle(self) -> Iterator[Any]:
        cycle = self._gateway.cycle
        status = cycle.status()
        state = GaugeMetricFamily("cranegw_cycle_entry_state", "the semi-automatic cycle's entries (the last cycle's "
                                  "once over): 1 for each entry's current state", labels=["instance", "entry", "name",
                                                                                         "state"])
        for entry in status.get("entries", ()):
            for name in ENTRY_STATES:
                state.add_metric([self._instance, str(entry["index"]), entry["name"], name],
                                 1.0 if entry["state"] == name else 0.0)
        yield state
        running = GaugeMetricFamily("cranegw_cycle_running", "1 while a semi-automatic cycle runs",
                                    labels=["instance"])
        running.add_metric([self._instance], 1.0 if cycle.running else 0.0)
        yield running
        for what, total in (("reached", cycle.reached_total), ("skipped", cycle.skipped_total)):
            counter = CounterMetricFamily(f"cranegw_cycle_entries_{what}", f"cycle entries {what} since the start",
                                          labels=["instance"])
            counter.add_metric([self._instance], total)
            yield counter
