"""The control socket against a real daemon and simulated drive: permissions, fuzz, limits, flood."""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import os
import random
import shutil
import socket
import stat
import struct
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from cranegw.config import Config, with_overrides
from cranegw.control.server import (
    MAX_BACKLOG_BYTES,
    MAX_REQUEST_BYTES,
    AuditThrottle,
    ControlServer,
    Peer,
    PeerPolicy,
    RateLimit,
    RepeatedAudit,
    _Refusals,
)
from cranegw.control.wire import RequestError, parse_request
from cranegw.core.tickstats import percentiles
from devtools.harness import RunningDaemon

UNLIMITED = {"rate_per_s": 1e6, "burst": 1e6, "command_rate_per_s": 1e6, "command_burst": 1e6}
SYSTEM_PYTHON = "/usr/bin/python3"   # readable by `nobody` (the venv's interpreter lives under /root)


class Conn:
    """A raw client: send bytes, read one reply line."""

    def __init__(self, path: Path, timeout_s: float = 10.0):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.sock.connect(str(path))
        self.buffer = b""

    def send(self, data: bytes) -> None:
        """Send; a daemon that closed the connection mid-way (oversized request) is not an error here."""
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            self.sock.sendall(data)

    def reply(self) -> dict | None:
        """The next reply, or None when the daemon closed the connection."""
        while b"\n" not in self.buffer:
            try:
                chunk = self.sock.recv(65536)
            except ConnectionResetError:
                return None
            if not chunk:
                return None
            self.buffer += chunk
        line, self.buffer = self.buffer.split(b"\n", 1)
        return json.loads(line)

    def ask(self, request: dict | bytes) -> dict | None:
        self.send(request if isinstance(request, bytes) else json.dumps(request).encode() + b"\n")
        return self.reply()

    def close(self) -> None:
        self.sock.close()


def well_formed(reply: dict) -> bool:
    if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
        return False
    return isinstance(reply.get("message" if reply["ok"] else "error"), str)


@pytest.fixture
def sock_path(tmp_path: Path) -> Path:
    return tmp_path / "run" / "cranegw.sock"


# ---- the pure parts --------------------------------------------------------------------------------

@pytest.mark.parametrize("line", [
    b'{"command": "move", "target": NaN}', b'{"command": "move", "target": Infinity}',
    b'{"command": "move", "target": -Infinity}', b'{"command": "move", "target": 1e999}',
    b'{"command": "move", "target": -1e999}', b'{"command": "move", "target": "0.6"}',
    b'{"command": "move", "target": true}', b'{"command": "move", "target": [0.6]}',
    b'{"command": "move", "target": {"trolley": "0.6"}}',
        b'{"command": "move", "target": {"trolley": {"x": 1}}}', b'{"command": "move", "target": {"trolley": NaN}}',
        b'{"command": "move", "target": null}',
    b'{"command": "move"}', b'{"command": "move", "target": 1' + b"0" * 400 + b"}",
    b'{"command": "stop", "target": 0.6}', b'{"command": "fly"}', b'{"command": ["move"]}',
    b'{"command": "status", "extra": 1}', b'{"command": "limit", "target": 0}', b'{"command": "limit", "target": -1}',
    b'["move", 0.6]', b'"status"', b"0.6", b"null", b"{", b"",
    b"\xff\xfe{}", b"[" * 3000 + b"]" * 3000,
])
def test_parse_refuses_anything_but_a_plain_request(line):
    with pytest.raises(RequestError):
        parse_request(line)


def test_parse_accepts_plain_requests():
    assert parse_request(b'{"command": "move", "target": 0.6}\n') == ("move", 0.6)
    assert parse_request(b'{"command": "limit", "target": 0.1}') == ("limit", 0.1)
    assert parse_request(b'{"command": "limit"}') == ("limit", None)
    assert parse_request(b'{"command": "move", "target": -0}') == ("move", 0.0)
    assert parse_request(b'{"target": 1, "command": "move"}') == ("move", 1.0)
    assert parse_request(b'{"command": "status"}') == ("status", None)
    assert parse_request(b'{"command": "stop", "target": null}') == ("stop", None)
    assert parse_request(b'{"command": "move", "target": {"trolley": 0.6}}') == ("move", {"trolley": 0.6})


def test_rate_limit_serves_the_rate_and_a_burst():
    limit = RateLimit(rate_per_s=200.0, burst=20.0, now=0.0)
    assert sum(limit.allow(0.0) for _ in range(100)) == 20
    served = sum(limit.allow(i / 1000.0) for i in range(1, 1001))   # 1000 requests over 1 s
    assert 195 <= served <= 205


def test_audit_throttle_reports_the_first_then_a_count_per_interval():
    throttle = AuditThrottle(interval_s=1.0)
    assert throttle.hit(0.0) == 1
    assert [throttle.hit(0.1 * i) for i in range(1, 10)] == [0] * 9
    assert throttle.hit(1.05) == 10
    assert throttle.pending == 0


def test_repeated_audit_reports_each_reason_first_then_a_count_with_the_latest_and_the_rest_at_flush():
    now, events = [0.0], []
    audit = RepeatedAudit(lambda message, data: events.append((message, data)), {"server": "x"}, 1.0,
                          clock=lambda: now[0])
    for k in range(5):
        now[0] = 0.1 * k
        audit.report("vanished", f"peer {k} hung up", peer=k)
    audit.report("silent", "peer 9 said nothing")
    assert events == [("peer 0 hung up", {"server": "x", "reason": "vanished", "count": 1, "peer": 0}),
                      ("peer 9 said nothing", {"server": "x", "reason": "silent", "count": 1})]
    now[0] = 1.2
    audit.report("vanished", "peer 5 hung up", peer=5)
    assert events[-1] == ("5 times, the latest: peer 5 hung up", {"server": "x", "reason": "vanished", "count": 5,
                                                                   "peer": 5})
    audit.report("vanished", "peer 6 hung up", peer=6)
    audit.flush()
    assert events[-1][1]["count"] == 1 and len(events) == 4
    audit.flush()
    assert len(events) == 4


def test_peer_policy():
    groups = {1001: {1001}, 1002: {1002, 4242}}
    policy = PeerPolicy(4242, own_uid=999, groups_of=lambda peer: groups[peer.uid])
    assert policy.refusal(Peer(1, 0, 0)) is None
    assert policy.refusal(Peer(1, 999, 999)) is None
    assert policy.refusal(Peer(1, 1002, 1002)) is None           # supplementary group
    assert "not in group" in policy.refusal(Peer(1, 1001, 1001))
    assert "neither root" in PeerPolicy(None, own_uid=999).refusal(Peer(1, 1002, 1002))


# ---- the socket file -------------------------------------------------------------------------------

def test_socket_mode_stale_file_and_a_live_daemon(sock_path):
    sock_path.parent.mkdir()
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as stale:
        stale.bind(str(sock_path))       # bound, never listening: what a killed daemon leaves behind
    with RunningDaemon(sock_path, group="nogroup") as d:
        st = sock_path.stat()
        assert stat.S_ISSOCK(st.st_mode)
        assert stat.S_IMODE(st.st_mode) == 0o660
        assert st.st_gid == 65534
        assert Conn(sock_path).ask({"command": "status"})["state"] == "DISABLED"
        with pytest.raises(RuntimeError, match="another daemon is listening"):
            asyncio.run(ControlServer(sock_path, d.daemon).start())
        assert Conn(sock_path).ask({"command": "status"})["ok"] is True     # the first one still serves
    assert not sock_path.exists()


# ---- permissions -----------------------------------------------------------------------------------

def _as_nobody(path: Path, extra_groups: list[int] | None = None, group: int = 65534) -> dict:
    script = textwrap.dedent(f"""
        import json, os, socket
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.settimeout(10)
        s.connect({str(path)!r})
        try:
            s.sendall(b'{{"command": "enable"}}\\n')
        except BrokenPipeError:
            pass        # the daemon refused the peer before it had sent: its reply is still there to read
        data = b""
        while not data.endswith(b"\\n"):
            chunk = s.recv(4096)
            if not chunk:
                break
            data += chunk
        print(json.dumps({{"uid": os.getuid(), "groups": os.getgroups(), "reply": data.decode()}}))
    """)
    out = subprocess.run([SYSTEM_PYTHON, "-c", script], user=65534, group=group,
                         extra_groups=extra_groups or [], capture_output=True, text=True, timeout=30)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


needs_root = pytest.mark.skipif(os.geteuid() != 0 or not os.path.exists(SYSTEM_PYTHON),
                                reason="needs root (to run a client as nobody) and /usr/bin/python3")


@needs_root
def test_a_peer_outside_the_group_is_refused_and_audited():
    run = Path(f"/tmp/cranegw-perm-{os.getpid()}")      # tmp_path is 0700: nobody could not reach it
    run.mkdir(mode=0o755)
    try:
        path = run / "cranegw.sock"
        with RunningDaemon(path, group="root") as d:
            os.chmod(path, 0o666)   # a wrong mode lets anyone connect: SO_PEERCRED still refuses
            result = _as_nobody(path)
            assert result["uid"] == 65534
            reply = json.loads(result["reply"])
            assert reply["ok"] is False and "permission denied" in reply["error"]
            assert d.state() == "DISABLED"
            assert [a.data["reason"] for a in d.audits] == ["peer"]
            assert d.audits[0].data["uid"] == 65534
            assert not any(e.kind == "command" for e in d.events)      # it never reached the gateway
    finally:
        shutil.rmtree(run)


@needs_root
def test_a_member_of_the_group_is_served_also_by_a_supplementary_group():
    run = Path(f"/tmp/cranegw-perm-{os.getpid()}")
    run.mkdir(mode=0o755)
    try:
        path = run / "cranegw.sock"
        cfg = with_overrides(Config(), daemon={"encoder_timeout_periods": 100.0})
        with RunningDaemon(path, cfg, group="nogroup") as d:
            primary = json.loads(_as_nobody(path)["reply"])
            assert "permission denied" not in json.dumps(primary)
            os.chmod(path, 0o666)
            supplementary = _as_nobody(path, extra_groups=[65534], group=1)   # primary group daemon (1)
            assert supplementary["groups"] and 65534 in supplementary["groups"]
            reply = json.loads(supplementary["reply"])
            assert well_formed(reply) and "permission denied" not in json.dumps(reply)
            assert not d.audits
            assert sum(e.kind == "command" for e in d.events) == 2
    finally:
        shutil.rmtree(run)


# ---- fuzz ------------------------------------------------------------------------------------------

_WEIRD = [float("nan"), float("inf"), -float("inf"), "0.6", "", True, False, None, [0.6], {"m": 0.6}, [], {},
          10 ** 400, -(10 ** 400), "NaN", [[[[]]]]]


def _garbage(rng: random.Random, bit_flips: bool) -> bytes:
    """A request that must not move the crane: malformed, refused, or (`bit_flips`) harmless while disabled."""
    kind = rng.randrange(10)
    if kind == 0:
        return bytes(rng.randrange(256) for _ in range(rng.randrange(1, 200)))
    if kind == 1:
        return rng.choice([b"NaN", b"Infinity", b"-Infinity", b"1e999", b'{"command": "move", "target": 1e999}',
                           b'{"command": "move", "target": NaN}', b'{"command": "move", "target": -Infinity}',
                           b"[" * 2000 + b"]" * 2000, b'{"command": "move", "target": ' + b"[" * 1500])
    if kind == 2:
        return json.dumps(rng.choice([*_WEIRD[1:4], 1, "move", None, [1, 2], 0.6])).encode()
    if kind == 3:
        return json.dumps({"command": "move", "target": rng.choice(_WEIRD)}).encode()   # NaN, Infinity, …
    if kind == 4:
        name = rng.choice(["enable", "move", "stop", "estop", "reset", "disable", "status"])
        return json.dumps({"command": name, "target": rng.uniform(-5, 5), "extra": rng.random()}).encode()
    if kind == 5:
        return json.dumps({"command": rng.choice(["ENABLE", "enable ", "mov", "", 7, None, ["enable"],
                                                  {"c": 1}, "status\u0000"])}).encode()
    if kind == 6:
        return json.dumps({"command": rng.choice(["stop", "enable", "reset", "disable"]),
                           "target": rng.choice([0.5, "x", [1]])}).encode()
    if kind == 7 and bit_flips:   # may turn into a valid move (refused while disabled) or status
        base = bytearray(rng.choice([b'{"command": "move", "target": 0.6}', b'{"command": "stop"}',
                                     b'{"command": "status"}']))
        for _ in range(rng.randrange(1, 4)):
            base[rng.randrange(len(base))] ^= 1 << rng.randrange(8)
        return bytes(base)
    if kind == 8:   # outside the travel limits -0.1 … 2 m
        return json.dumps({"command": "move", "target": rng.choice([-1, 1]) * rng.uniform(2.5, 1e6)}).encode()
    return b'{"command": "status"}'


def test_fuzz_1000_requests_nothing_moves_every_reply_well_formed(sock_path):
    rng = random.Random(20131)
    cfg = with_overrides(Config(), daemon={"encoder_timeout_periods": 100.0})
    with RunningDaemon(sock_path, cfg, **UNLIMITED) as d:
        d.wait_until(lambda: d.daemon.gateway.ready(), 20.0, "sensor frames")
        conn = Conn(sock_path)
        replies = closed = refused = 0
        for _ in range(1500):
            request = _garbage(rng, bit_flips=True).replace(b"\n", b" ")
            if rng.random() < 0.01:
                request = b'{"command": "status", "pad": "' + b"x" * (MAX_REQUEST_BYTES + rng.randrange(50_000))
            reply = conn.ask(request + b"\n")
            if reply is None:       # the connection was closed after an oversized request's reply
                closed += 1
                conn = Conn(sock_path)
                continue
            replies += 1
            assert well_formed(reply), reply
            assert reply.get("state") in (None, "DISABLED")
            refused += not reply["ok"]
            if len(request) > MAX_REQUEST_BYTES:
                assert not reply["ok"] and "longer than" in reply["error"]
                assert conn.reply() is None
                closed += 1
                conn = Conn(sock_path)
        assert conn.ask({"command": "status"})["state"] == "DISABLED"
        conn.close()
        gateway_refused = sum(e.kind == "command" and not e.data["accepted"] for e in d.events)
        d.wait_until(lambda: sum(a.data["count"] for a in d.audits if a.data["reason"] == "malformed")
                     + closed + gateway_refused == refused, 10.0, "every refused request in the audit trail")
        ticks = list(d.ticks)
        assert ticks, "the daemon ticked"
        assert all(t["force_n"] == 0.0 and t["enable"] is False for t in ticks)
        assert all(t["state"] == "DISABLED" for t in ticks)
        assert d.call(lambda: d.daemon.gateway.tick_index) > 0
    assert replies == 1500
    assert closed >= 5
    reasons = {a.data["reason"] for a in d.audits}
    assert reasons == {"malformed", "oversized"}
    assert sum(a.data["reason"] == "oversized" for a in d.audits) == closed
    assert sum(a.data["reason"] == "malformed" for a in d.audits) < 100     # summarised, not one per request


@pytest.mark.slow
def test_fuzz_while_holding_target_never_changes(sock_path):
    rng = random.Random(7)
    cfg = with_overrides(Config(), daemon={"encoder_timeout_periods": 100.0})
    with RunningDaemon(sock_path, cfg, tick_source="lockstep", **UNLIMITED) as d:
        d.enable()
        conn = Conn(sock_path)
        before = conn.ask({"command": "status"})
        assert before["state"] == "HOLDING"
        for _ in range(600):
            reply = conn.ask(_garbage(rng, bit_flips=False).replace(b"\n", b" ") + b"\n")
            assert well_formed(reply), reply
            assert reply.get("state") in (None, "HOLDING")
        after = conn.ask({"command": "status"})
    assert after["state"] == "HOLDING"
    assert after["target_m"] == before["target_m"]
    assert abs(after["trolley_position_m"] - before["trolley_position_m"]) < 1e-3
    assert not any(e.kind == "target" for e in d.events)


# ---- limits ----------------------------------------------------------------------------------------

def test_oversized_request_is_refused_and_the_connection_closed(sock_path):
    with RunningDaemon(sock_path) as d:
        conn = Conn(sock_path)
        conn.send(b'{"command": "status", "pad": "' + b"x" * (MAX_REQUEST_BYTES * 4))   # no newline at all
        reply = conn.reply()
        assert reply["ok"] is False and "longer than" in reply["error"]
        assert conn.reply() is None
        assert Conn(sock_path).ask({"command": "status"})["ok"] is True
        assert [a.data["reason"] for a in d.audits] == ["oversized"]


def test_connection_limit(sock_path):
    with RunningDaemon(sock_path, max_connections=4) as d:
        held = [Conn(sock_path) for _ in range(4)]
        for conn in held:
            assert conn.ask({"command": "status"})["ok"]
        extra = Conn(sock_path)
        reply = extra.reply()
        assert reply["ok"] is False and "at most 4 connections" in reply["error"]
        held.pop().close()
        d.wait_until(lambda: len(d.server.connections) < 4, 5.0, "a slot comes free")
        assert Conn(sock_path).ask({"command": "status"})["ok"]
        assert [a.data["reason"] for a in d.audits] == ["connections"]


def test_rate_limit_answers_busy_and_audits_a_count(sock_path):
    with RunningDaemon(sock_path, rate_per_s=200.0, burst=20.0) as d:
        conn = Conn(sock_path)
        n = 2000
        sender = threading.Thread(target=conn.send, args=(b'{"command": "status"}\n' * n,))
        sender.start()                                 # as fast as the socket takes them
        replies = [conn.reply() for _ in range(n)]
        sender.join()
        conn.close()
        ok = sum(r["ok"] for r in replies)
        busy = [r for r in replies if not r["ok"]]
        assert all("busy" in r["error"] for r in busy)
        assert 20 <= ok < n / 2, ok
        d.wait_until(lambda: sum(a.data.get("count", 0) for a in d.audits) == len(busy), 5.0,
                     "every busy reply counted in the audit")
        assert {a.data["reason"] for a in d.audits} == {"rate"}
        assert len(d.audits) < 20
        assert "busy" in d.audits[-1].message


def test_commands_have_their_own_lower_rate_limit(sock_path):
    with RunningDaemon(sock_path) as d:
        conn = Conn(sock_path)
        replies = [conn.ask({"command": "move", "target": 9.0}) for _ in range(100)]
        time.sleep(0.2)                                         # the general limit refills
        statuses = [conn.ask({"command": "status"}) for _ in range(10)]
    reached = sum(e.kind == "command" for e in d.events)
    busy = sum("busy" in r["error"] for r in replies)
    assert 10 <= reached <= 30 and reached + busy == 100      # burst 10, then 20/s
    assert all(r["ok"] for r in statuses)                       # status is not held back by that


def test_a_status_after_a_command_is_never_a_stale_cached_one(sock_path):
    with RunningDaemon(sock_path, tick_source="lockstep") as d:
        d.wait_until(lambda: all(s.received_at is not None for s in d.daemon.gateway.inputs.values()), 20.0,
                     "sensor and drive status frames")
        refusals = _Refusals(d.server, {"pid": 0, "uid": 0})
        limit = RateLimit(1e6, 1e6)

        def enable_then_status() -> tuple[dict, dict, dict]:    # all within one loop callback: no tick between
            before = json.loads(d.server._handle(b'{"command": "status"}', refusals, limit))
            d.server._handle(b'{"command": "enable"}', refusals, limit)
            after = json.loads(d.server._handle(b'{"command": "status"}', refusals, limit))
            return before, after, json.loads(d.server._handle(b'{"command": "status"}', refusals, limit))

        before, after, again = d.call(enable_then_status)
    assert before["state"] == "DISABLED"
    assert after["state"] == "HOLDING"
    assert again == after


def test_a_status_reply_reports_the_whole_run_after_a_long_one(sock_path):
    with RunningDaemon(sock_path) as d:
        def full_history_status() -> dict:
            stats = d.daemon.stats
            for i in range(120_000):                    # ten minutes of ticks at 5 ms
                stats.add(1e-4 + (i % 100) * 1e-6, 2e-4)
            d.server._changes += 1                      # no cached reply
            return json.loads(d.server._status())

        status = d.call(full_history_status)
    assert status["tick_stats"]["ticks"] >= 120_000
    assert status["tick_stats"]["lateness_max_ms"] == pytest.approx(0.199)
    assert status["tick_stats"]["lateness_p50_ms"] == pytest.approx(0.15, rel=0.02)


FLOOD = textwrap.dedent("""
    import json, socket, sys, threading, time
    path, rate, seconds, conns = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4])
    counts = {"ok": 0, "busy": 0, "other": 0}
    lock = threading.Lock()
    def reader(s):
        buf = b""
        while True:
            try:
                chunk = s.recv(65536)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            *lines, buf = buf.split(b"\\n")
            with lock:
                for line in lines:
                    r = json.loads(line)
                    counts["ok" if r["ok"] else "busy" if "busy" in r.get("error", "") else "other"] += 1
    socks = []
    for _ in range(conns):
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        s.connect(path)
        threading.Thread(target=reader, args=(s,), daemon=True).start()
        socks.append(s)
    requests = [b'{"command": "status"}\\n', b'{"command": "move", "target": NaN}\\n', b'{"comm\\n',
                b'{"command": "move", "target": 9}\\n']
    start = time.monotonic()
    sent = 0
    while time.monotonic() - start < seconds:
        due = int((time.monotonic() - start) * rate)
        while sent < due:
            socks[sent % conns].sendall(requests[sent % len(requests)])
            sent += 1
        time.sleep(0.002)
    time.sleep(0.5)
    with lock:
        print(json.dumps({"sent": sent, **counts}))
""")


@pytest.mark.slow
def test_a_1000_per_s_flood_does_not_delay_the_tick(sock_path, capsys):
    """Tick lateness without and with 1000 requests/s from another process (status, malformed, refused).

    Real-time figures on a shared machine: the assertion is generous, the figures are printed."""
    cfg = with_overrides(Config(), daemon={"encoder_timeout_periods": 100.0})
    with RunningDaemon(sock_path, cfg) as d:
        d.wait_until(lambda: d.daemon.gateway.ready(), 20.0, "sensor frames")
        time.sleep(0.5)
        mark = len(d.ticks)
        time.sleep(3.0)
        quiet = [t["lateness_s"] for t in d.ticks[mark:]]
        mark = len(d.ticks)
        flood = subprocess.run([sys.executable, "-c", FLOOD, str(sock_path), "1000", "3", "4"],
                               capture_output=True, text=True, timeout=60, check=True)
        loaded = [t["lateness_s"] for t in d.ticks[mark:]]
        served = d.server.served
    counts = json.loads(flood.stdout)
    q, f = percentiles(quiet), percentiles(loaded)
    with capsys.disabled():
        print(f"\ntick lateness quiet: p50 {q['p50'] * 1e3:.3f} ms p99 {q['p99'] * 1e3:.3f} ms max {q['max'] * 1e3:.3f}"
              f" ms ({len(quiet)} ticks); 1000 req/s flood: p50 {f['p50'] * 1e3:.3f} ms p99 {f['p99'] * 1e3:.3f} ms "
              f"max {f['max'] * 1e3:.3f} ms ({len(loaded)} ticks); flood {counts}, served {served}")
    assert counts["sent"] >= 2500
    assert counts["ok"] + counts["busy"] + counts["other"] >= 0.95 * counts["sent"]
    assert counts["ok"] > 0 and counts["busy"] > 0
    assert f["p50"] < 1e-3          # the typical tick stays on time
    late = sum(x > cfg.daemon.period_s for x in loaded) / len(loaded)
    assert late < 0.1, f"{late:.1%} of the ticks under the flood were more than a period late"


# ---- peers that misbehave ---------------------------------------------------------------------------------

def test_an_empty_line_is_answered_not_ignored(sock_path):
    with RunningDaemon(sock_path) as d:
        conn = Conn(sock_path)
        reply = conn.ask(b"\n")
        assert reply["ok"] is False and "empty" in reply["error"]
        assert conn.ask({"command": "status"})["ok"] is True
        d.wait_until(lambda: [a.data["reason"] for a in d.audits] == ["malformed"], 5.0, "the empty line audited")


def test_a_peer_that_never_reads_is_dropped_after_a_bounded_backlog(sock_path):
    with RunningDaemon(sock_path, **UNLIMITED) as d:
        conn = Conn(sock_path, timeout_s=20)
        sent = 0
        with pytest.raises((BrokenPipeError, ConnectionResetError)):
            while sent < 50_000_000:
                conn.sock.sendall(b'{"command": "status"}\n' * 64)
                sent += 22 * 64
        d.wait_until(lambda: any(a.data["reason"] == "backlog" for a in d.audits), 5.0, "the drop audited")
        backlog = next(a for a in d.audits if a.data["reason"] == "backlog")
        assert MAX_BACKLOG_BYTES < backlog.data["bytes"] < 2 * MAX_BACKLOG_BYTES
        assert Conn(sock_path).ask({"command": "status"})["ok"] is True      # the daemon serves on


def test_peers_that_hang_up_or_say_nothing_are_audited_with_a_count(sock_path):
    with RunningDaemon(sock_path) as d:
        for _ in range(3):
            Conn(sock_path).close()
        for _ in range(5):
            conn = Conn(sock_path)
            conn.send(b'{"command": "status"}\n')
            conn.sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            conn.close()
        assert Conn(sock_path).ask({"command": "status"})["ok"] is True
    counts = collections.Counter()
    for a in d.audits:
        counts[a.data["reason"]] += a.data["count"]
    assert counts["silent"] == 3
    assert 1 <= counts["vanished"] <= 5         # a reset before the request was read ends it silently
    assert counts["vanished"] + counts["silent"] >= 3 + 1
    assert len(d.audits) <= 4                   # the first of each kind, then one summary each at close
