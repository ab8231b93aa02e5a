"""The live view (Foxglove WebSocket protocol, foxglove-sdk) and the plant metrics (Prometheus exposition)."""

from __future__ import annotations

import json
import socket
import struct
import subprocess
import sys
import time
import urllib.request
from collections import Counter
from pathlib import Path

import jsonschema
import pytest
from prometheus_client.parser import text_string_to_metric_families
from websockets.sync.client import connect

from cranegw.config import Config, ConfigError, load_config, with_overrides
from cranegw.daemon.liveview import LiveView
from cranegw.daemon.metrics import PlantMetrics, instance_name
from cranegw.gateway import GatewayState
from cranegw.io.hub import running_hub
from cranegw.log.canframes import FRAMES_TOPIC
from cranegw.log.daemonlog import TICK_TOPIC, DaemonLog, channels
from devtools.harness import RecordingRig

ROOT = Path(__file__).resolve().parents[1]
MESSAGE_DATA = 0x01  # the Foxglove WebSocket protocol's binary opcode for a subscribed channel's message


class FoxgloveClient:
    """The client side of the Foxglove WebSocket protocol, as far as a viewer needs it to subscribe."""

    def __init__(self, port: int):
        # close_timeout: the messages the client left unread fill its queue, so the server's closing frame is
        # never read and the closing handshake would wait out the default 10 s
        self._connection = connect(f"ws://127.0.0.1:{port}",
                                   subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], open_timeout=10,
                                   close_timeout=0.5)
        self.ws = self._connection.__enter__()
        self.server_info = self._op("serverInfo")
        self.channels = {c["topic"]: c for c in self._op("advertise")["channels"]}
        self.subscriptions: dict[int, str] = {}

    def _op(self, op: str) -> dict:
        while True:
            message = json.loads(self.ws.recv(timeout=10))
            if message["op"] == op:
                return message

    def subscribe(self, *topics: str) -> None:
        subs = [{"id": len(self.subscriptions) + i, "channelId": self.channels[t]["id"]} for i, t in enumerate(topics)]
        self.subscriptions.update({s["id"]: t for s, t in zip(subs, topics, strict=True)})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, count: int) -> list[tuple[str, int, dict]]:
        """(topic, log time ns, message) of the next `count` messages of the subscriptions."""
        out = []
        while len(out) < count:
            data = self.ws.recv(timeout=10)
            if isinstance(data, bytes) and data[0] == MESSAGE_DATA:
                _, subscription, log_time = struct.unpack_from("<BIQ", data)
                out.append((self.subscriptions[subscription], log_time, json.loads(data[13:])))
        return out

    def close(self) -> None:
        self._connection.__exit__(None, None, None)


def test_a_websocket_client_subscribes_and_gets_ticks_of_the_advertised_schema():
    rig = RecordingRig()
    live = LiveView("127.0.0.1:0", rig.cfg)
    live.hooks(rig.cfg).attach(rig)
    client = FoxgloveClient(live.port)
    try:
        assert set(client.channels) == set(channels(rig.cfg))
        tick_channel = client.channels[TICK_TOPIC]
        assert (tick_channel["encoding"], tick_channel["schemaEncoding"]) == ("json", "jsonschema")
        assert json.loads(tick_channel["schema"]) == channels(rig.cfg)[TICK_TOPIC]
        rig.run(0.05)                                   # nobody subscribed: nothing encoded, nothing sent
        client.subscribe(TICK_TOPIC, FRAMES_TOPIC)
        time.sleep(0.3)                                 # the subscription reaches the server's threads
        rig.start_move(0.4)
        rig.run(0.5)
        got = client.messages(100)
    finally:
        client.close()
        live.close()
    by_topic = Counter(topic for topic, _, _ in got)
    assert by_topic[TICK_TOPIC] >= 40 and by_topic[FRAMES_TOPIC] >= 40
    validators = {t: jsonschema.Draft202012Validator(json.loads(client.channels[t]["schema"]))
                  for t in (TICK_TOPIC, FRAMES_TOPIC)}
    for topic, _, message in got:
        validators[topic].validate(message)
    ticks = [m for topic, _, m in got if topic == TICK_TOPIC]
    # the live ticks are the gateway's, in order, as the log has them (rounded the same way)
    assert [m["tick"] for m in ticks] == list(range(ticks[0]["tick"], ticks[0]["tick"] + len(ticks)))
    logged = {r["tick"]: r for r in rig.records}
    assert all(m["force_n"] == logged[m["tick"]]["force_n"] for m in ticks)
    assert any(m["state"] == "MOVING" for m in ticks)


def test_live_view_and_metrics_addresses_are_checked_and_default_to_loopback():
    cfg = with_overrides(Config(), daemon={"foxglove": "8765", "metrics": "[::1]:9100"})
    assert (cfg.daemon.foxglove, cfg.daemon.metrics) == ("8765", "[::1]:9100")
    with pytest.raises(ConfigError, match=r"daemon\.foxglove = 'nope'"):
        with_overrides(Config(), daemon={"foxglove": "nope"})
    with pytest.raises(ConfigError, match=r"daemon\.metrics = '1:2:3'"):
        with_overrides(Config(), daemon={"metrics": "1:2:3"})
    assert Config().daemon.foxglove == Config().daemon.metrics == ""          # off by default
    live = LiveView("0", Config())
    try:
        assert live.host == "127.0.0.1"
    finally:
        live.close()


def _scrape(port: int) -> dict[tuple[str, tuple], float]:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    return {(sample.name, tuple(sorted(sample.labels.items()))): sample.value
            for family in text_string_to_metric_families(text) for sample in family.samples}


def test_a_scrape_tells_what_the_run_did(tmp_path):
    rig = RecordingRig()
    log = DaemonLog(rig.cfg, str(tmp_path))
    log.attach(rig)
    metrics = PlantMetrics(rig.gw, "crane7", log.sink)
    metrics.attach(rig)
    sent = []
    rig.on_frame.append(lambda at, msg, direction: sent.append(msg) if direction == "tx" else None)
    _, port = metrics.serve("127.0.0.1:0")
    try:
        rig.start_move(0.5)
        rig.run(0.2)
        rig.inject("flip", role="encoder", count=1)     # one CRC error: rejected, no fault
        rig.inject("repeat", role="swing")              # one repeated frame: rejected, no fault
        rig.run(0.2)
        rig.inject("masquerade", duration=0.02)          # another node sends our command: FAULT
        rig.run(0.2)
        log.close()
        got = _scrape(port)
    finally:
        metrics.close()

    def value(name: str, **labels: str) -> float:
        return got[(name, tuple(sorted({"instance": "crane7", **labels}.items())))]

    ticks = len(rig.records)
    assert value("cranegw_ticks_total") == ticks
    assert value("cranegw_tick_lateness_seconds_count") == ticks
    assert value("cranegw_tick_lateness_seconds_bucket", le="5e-05") == ticks   # the rig's ticks are never late
    assert value("cranegw_missed_ticks_total") == rig.records[-1]["missed_ticks"] == 0
    received = [s for _, _, s in rig.received]
    assert value("cranegw_frames_received_total") == len(received)
    assert value("cranegw_frames_sent_total") == len(sent) > ticks
    rejected = Counter(s for s in received if s not in (None, "ok", "initial", "some_lost"))
    assert rejected["crc_error"] == 1 and rejected["repeated"] == 1 and rejected
    for reason, n in rejected.items():
        assert value("cranegw_frames_rejected_total", reason=reason) == n
    [fault] = rig.faults_logged()
    assert value("cranegw_faults_total", reason=fault) == 1
    assert value("cranegw_state", state="FAULT") == 1 and value("cranegw_state", state="MOVING") == 0
    assert rig.gw.state is GatewayState.FAULT
    for name, counts in rig.gw.protocol.e2e_counts().items():
        for status, n in counts.items():
            assert value("cranegw_e2e_status_total", input=name, status=status) == n
    assert value("cranegw_e2e_status_total", input="encoder", status="crc_error") == 1
    assert value("cranegw_log_dropped_total") == 0
    assert value("cranegw_log_bytes") == sum(p.stat().st_size for p in log.sink.paths) > 10_000
    assert all(dict(labels)["instance"] == "crane7" for name, labels in got if name.startswith("cranegw_"))


def test_the_instance_is_the_config_file_unless_named(tmp_path):
    path = tmp_path / "crane1.yaml"
    path.write_text("daemon: {socket: /tmp/x.sock}\n")
    assert instance_name(load_config(path)) == "crane1"
    assert instance_name(Config()) == "cranegw"
    assert instance_name(with_overrides(Config(), daemon={"instance": "north"})) == "north"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_cranegw_run_with_foxglove_and_metrics(tmp_path):
    """`cranegw run --foxglove --metrics` (lockstep, on a hub with the simulated drive): a viewer subscribes
    and a scrape counts the ticks."""
    live_port, metrics_port = _free_port(), _free_port()
    procs = []
    with running_hub() as channel:
        bus = f"remote:{channel}"
        try:
            procs.append(subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", bus, "--lockstep"], cwd=ROOT,
                                          stderr=subprocess.DEVNULL))
            procs.append(subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", bus, "--tick-source",
                                           "lockstep", "--socket", str(tmp_path / "gw.sock"), "--log-dir",
                                           str(tmp_path / "logs"), "--foxglove", str(live_port), "--metrics",
                                           f"127.0.0.1:{metrics_port}"], cwd=ROOT, stderr=subprocess.DEVNULL))
            deadline = time.monotonic() + 30
            while True:
                try:
                    client = FoxgloveClient(live_port)
                    break
                except OSError:
                    assert time.monotonic() < deadline, "no live view"
                    time.sleep(0.2)
            client.subscribe(TICK_TOPIC)
            got = client.messages(20)
            client.close()
            assert all(topic == TICK_TOPIC for topic, _, _ in got)
            # lockstep: the live log time is the crane time, as in the file
            assert all(log_time == round(m["time_s"] * 1e9) for _, log_time, m in got)
            first = _scrape(metrics_port)[("cranegw_ticks_total", (("instance", "cranegw"),))]
            time.sleep(0.5)
            assert _scrape(metrics_port)[("cranegw_ticks_total", (("instance", "cranegw"),))] > first > 0
        finally:
            for p in procs:
                p.terminate()
                p.wait(20)
