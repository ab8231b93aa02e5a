"""The live view: the log's channels streamed over the Foxglove WebSocket protocol (the official foxglove-sdk).

`LiveView` is a `LogSink` behind its own `DaemonLog`: the same hooks, the same messages (tick records,
events, `foxglove.Log` lines, the frames in their batches), the same schemas and the same encoding as the
MCAP log. A message is encoded only while a client subscribes to its channel; sending is the SDK's
(its own threads, a bounded backlog per client that drops the oldest): the tick never waits for a
client. Off unless `daemon.foxglove` (or `cranegw run --foxglove`) names an address; loopback by default.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from cranegw.config import Config, listen_address
from cranegw.log.daemonlog import DaemonLog, channels, decimals
from cranegw.log.encoding import encode_message, rounding_plan

log = logging.getLogger("cranegw")


class LiveView:
    """A Foxglove WebSocket server on `address` ([HOST:]PORT) carrying the daemon log's channels of the crane
    `cfg` describes."""

    dropped = 0

    def __init__(self, address: str, cfg: Config, name: str = "cranegw"):
        import foxglove  # only when asked for: the SDK starts its own runtime

        host, port = listen_address(address)
        self._context = foxglove.Context()
        self._channels = {topic: foxglove.Channel(topic, schema=schema, message_encoding="json",
                                                  context=self._context)
                          for topic, schema in channels(cfg).items()}
        places = decimals(cfg)
        self._plans = {topic: rounding_plan(places.get(topic, {}), schema) for topic, schema in channels(cfg).items()}
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context)
        self.host, self.port = host, self._server.port
        log.info("live view: Foxglove WebSocket ws://%s:%d", host if ":" not in host else f"[{host}]", self.port)

    def hooks(self, cfg: Config) -> DaemonLog:
        """The daemon's log hooks feeding this view (`.attach(daemon)` them)."""
        return DaemonLog.over(self, cfg)

    def log(self, topic: str, log_time_ns: int, message: dict[str, Any], publish_time_ns: int | None = None) -> bool:
        channel = self._channels[topic]
        if channel.has_sinks():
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
