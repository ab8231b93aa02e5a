"""The live view: the log's channels streamed over the Foxglove WebSocket protocol (the official foxglove-sdk).

`LiveView` is a `LogSink` behind its own `DaemonLog`: the same hooks, the same messages (tick records,
events, `foxglove.Log` lines, the frames in their batches), the same schemas and the same encoding as the
MCAP log. A message is encoded only while a client subscribes to its channel; sending is the SDK's
(its own threads, a bounded backlog per client that drops the oldest): the tick never waits for a
client. Off unless `daemon.foxglove` (or `cranegw run --foxglove`) names an address; loopback by default.

Each client's backlog is `MESSAGE_BACKLOG` messages. What clients do is audited (`audit(message, data)`,
called from the SDK's threads): a subscription, its end (a client that leaves or hangs up), and what the
SDK reports of a client that does not read (its outbox full), vanished (a failed send or receive) or failed
the handshake, each kind summarised with a count (`RepeatedAudit`); the SDK's own lines about clients go
no further.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from cranegw.config import Config, listen_address
from cranegw.control.server import Audit, RepeatedAudit, logged
from cranegw.log.daemonlog import DaemonLog, channels, decimals
from cranegw.log.encoding import encode_message, rounding_plan
from cranegw.log.scene import Scene

log = logging.getLogger("cranegw")

MESSAGE_BACKLOG = 1024
SDK_LOGGER = "foxglove.websocket"
# what the SDK's lines about one client say, by the words they contain
SDK_CLIENT_LINES = (("handshake failed", "handshake", "not a WebSocket client of the protocol: dropped"),
                    ("outbox", "backlog", "does not read: its outbox is full, the oldest messages dropped"),
                    ("Error sending", "vanished", "a send failed"),
                    ("Error receiving", "vanished", "a receive failed"),
                    ("Connection closed", "closed", "a client closed its connection"))


class _ClientAudit(logging.Handler):
    """The live view's audit trail: the listener of the SDK's server, and the handler of its client lines."""

    def __init__(self, audit: Audit | None):
        super().__init__(logging.INFO)
        self.audits = RepeatedAudit(logged(audit), {"server": "liveview"})

    def report(self, reason: str, message: str, **data: Any) -> None:
        self.audits.report(reason, f"live view: {message}", **data)

    def on_subscribe(self, client: Any, channel: Any) -> None:
        self.report("subscribe", f"client {client.id} subscribed to {channel.topic}", client=client.id)

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self.report("unsubscribe", f"client {client.id} left {channel.topic}", client=client.id)

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        for words, reason, meaning in SDK_CLIENT_LINES:
            if words in text:
                self.report(reason, f"{meaning} ({text[:200]})")
                return
        logging.getLogger().handle(record)      # the SDK's other lines, as before


class LiveView:
    """A Foxglove WebSocket server on `address` ([HOST:]PORT) carrying the daemon log's channels of the crane
    `cfg` describes."""

    dropped = 0

    def __init__(self, address: str, cfg: Config, name: str = "cranegw", audit: Audit | None = None):
        import foxglove  # only when asked for: the SDK starts its own runtime

        host, port = listen_address(address)
        self._context = foxglove.Context()
        self._channels = {topic: foxglove.Channel(topic, schema=schema, message_encoding="json",
                                                  context=self._context)
                          for topic, schema in channels(cfg).items()}
        places = decimals(cfg)
        self._plans = {topic: rounding_plan(places.get(topic, {}), schema) for topic, schema in channels(cfg).items()}
        self._clients = _ClientAudit(audit)
        sdk = logging.getLogger(SDK_LOGGER)
        sdk.addHandler(self._clients)
        sdk.propagate = False
        sdk.setLevel(logging.INFO)
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                             server_listener=self._clients, message_backlog_size=MESSAGE_BACKLOG)
        self.host, self.port = host, self._server.port
        log.info("live view: Foxglove WebSocket ws://%s:%d", host if ":" not in host else f"[{host}]", self.port)

    def hooks(self, cfg: Config) -> DaemonLog:
        """The daemon's log hooks feeding this view (`.attach(daemon)` them)."""
        return DaemonLog.over(self, cfg)

    def log(self, topic: str, log_time_ns: int, message: dict[str, Any] | Scene,
            publish_time_ns: int | None = None) -> bool:
        channel = self._channels[topic]
        if channel.has_sinks():
            if type(message) is Scene:        # made only for a subscriber
                message = message.message()
            channel.log(encode_message(self._plans[topic], message), log_time=log_time_ns)
        return True

    def backlogged(self) -> bool:
        """Never: a slow client loses messages (the SDK's backlog), it never holds a lockstep run up."""
        return False

    @property
    def paths(self) -> list[Path]:
        return []

    def close(self) -> None:
        self._server.stop()
        sdk = logging.getLogger(SDK_LOGGER)
        sdk.removeHandler(self._clients)
        sdk.propagate = True
        self._clients.audits.flush()
