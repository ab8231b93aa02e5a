"""Chaos: the installed `cranegw run` (a process of its own, SIGPIPE as a shipped binary has it), with the
installed `sim-drive` and `cranegw-hub`, in lockstep, against every client that misbehaves, in the middle of
a move. The move settles as in a quiet run, every misdeed is an audit event in the MCAP log, SIGTERM still
exits 0 and removes the socket.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from websockets.sync.client import connect

from cranegw.cli.exitcodes import ExitCode
from cranegw.io.hub import free_port
from cranegw.log.daemonlog import EVENT_TOPIC, TICK_TOPIC
from cranegw.log.reader import read_messages

BIN = Path(sys.executable).parent          # the venv's installed entry points
TARGET_M = 0.6
STATUS = b'{"command": "status"}\n'


def _listening(port: int) -> bool:
    with socket.socket() as s:
        return s.connect_ex(("127.0.0.1", port)) == 0


def _linger_zero(sock: socket.socket) -> None:
    """Close with a reset (RST), as a process that crashes or a NAT that drops the connection."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))


class Crane:
    """Hub, simulated drive and gateway as their installed commands, lockstep, metrics and live view on."""

    def __init__(self, run_dir: Path):
        self.dir = run_dir
        self.sock = run_dir / "gw.sock"
        self.logs = run_dir / "logs"
        self.metrics_port, self.live_port, hub_port = free_port(), free_port(), free_port()
        bus = f"remote:ws://127.0.0.1:{hub_port}/"
        self.procs: list[subprocess.Popen] = []
        self.hub = self._start([BIN / "cranegw-hub", "--port", str(hub_port)], "hub")
        self._until(lambda: _listening(hub_port), 20, "the hub")
        self.drive = self._start([BIN / "sim-drive", "--bus", bus, "--lockstep"], "drive")
        self.gw = self._start([BIN / "cranegw", "run", "--bus", bus, "--tick-source", "lockstep", "--socket",
                               str(self.sock), "--log-dir", str(self.logs), "--metrics",
                               f"127.0.0.1:{self.metrics_port}", "--foxglove", str(self.live_port)], "gw")
        self._until(lambda: self.cli("enable").returncode == 0, 30, "enable")

    def _start(self, argv: list, name: str) -> subprocess.Popen:
        err = open(self.dir / f"{name}.err", "wb")      # noqa: SIM115 (closed with the process)
        proc = subprocess.Popen([str(a) for a in argv], stdout=subprocess.DEVNULL, stderr=err)
        err.close()
        self.procs.append(proc)
        return proc

    def _until(self, ok: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not ok():
            assert self.gw_alive(), f"cranegw run died (exit {self.procs[-1].poll()}) waiting for {what}"
            assert time.monotonic() < deadline, f"no {what} within {timeout_s} s"
            time.sleep(0.2)

    def gw_alive(self) -> bool:
        return all(p.poll() is None for p in self.procs)

    def cli(self, *args: str, timeout_s: float = 30) -> subprocess.CompletedProcess:
        return subprocess.run([str(BIN / "cranegw"), *args], capture_output=True, text=True, timeout=timeout_s,
                              env={**os.environ, "CRANEGW_SOCKET": str(self.sock)})

    def status(self) -> dict:
        out = self.cli("status", "--json")
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    def terminate(self) -> int:
        """SIGTERM to the gateway: its exit code."""
        self.gw.send_signal(signal.SIGTERM)
        return self.gw.wait(60)

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(20)
                except subprocess.TimeoutExpired:
                    proc.kill()

    def events(self) -> list[dict]:
        return [m for _, _, m in read_messages(self.logs, [EVENT_TOPIC])]

    def move_indices(self) -> dict:
        """The Table-I indices of the run's move, from its log (the installed `cranegw replay`)."""
        out = self.cli("replay", str(self.logs), "--json", timeout_s=120)
        assert out.returncode == 0, out.stderr
        moves = json.loads(out.stdout)["moves"]
        assert moves[0]["target_m"] == TARGET_M, moves        # then SIGTERM's controlled stop, where it stands
        return moves[0]

    def gw_stderr(self) -> str:
        return (self.dir / "gw.err").read_text(errors="replace")


@contextlib.contextmanager
def crane(run_dir: Path) -> Iterator[Crane]:
    run_dir.mkdir(mode=0o755)
    c = None
    try:
        c = Crane(run_dir)
        yield c
    finally:
        if c is not None:
            c.close()


def _move(c: Crane) -> dict:
    """Move to the target and wait (the installed CLI); the settled state."""
    out = c.cli("move", str(TARGET_M), "--wait", "--timeout", "120", timeout_s=150)
    assert out.returncode == 0 and "settled at" in out.stdout, (out.returncode, out.stdout, out.stderr)
    return c.status()


# ---- the abuses: each returns what the client saw ---------------------------------------------------------

def _unix(path: Path, timeout_s: float = 10.0) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    s.settimeout(timeout_s)
    s.connect(str(path))
    return s


def _answer(s: socket.socket) -> bytes:
    """Everything until the daemon closes or ends a line; b"" on a reset (a close, not silence)."""
    data = b""
    with contextlib.suppress(ConnectionResetError):
        while not data.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            data += chunk
    return data


def connect_and_close(c: Crane) -> str:
    for _ in range(3):
        _unix(c.sock).close()
    return "closed"


def send_and_close(c: Crane) -> str:
    for reset in (False, True, False, True):
        s = _unix(c.sock)
        s.sendall(STATUS)
        if reset:
            _linger_zero(s)
        s.close()
    return "closed"


def half_close(c: Crane) -> dict:
    with _unix(c.sock) as s:
        s.sendall(STATUS)
        s.shutdown(socket.SHUT_WR)
        return json.loads(_answer(s))


def never_reads(c: Crane) -> int:
    """Requests without reading a reply, until the daemon drops the connection; the bytes sent."""
    sent = 0
    with _unix(c.sock, timeout_s=20) as s:
        try:
            while sent < 50_000_000:
                s.sendall(STATUS * 64)
                sent += len(STATUS) * 64
        except (BrokenPipeError, ConnectionResetError):
            return sent
    raise AssertionError(f"{sent} bytes sent, never dropped")


def long_line(c: Crane) -> bytes:
    with _unix(c.sock) as s:
        with contextlib.suppress(BrokenPipeError, ConnectionResetError):
            s.sendall(b'{"command": "status", "pad": "' + b"x" * 1_000_000 + b'"}\n')
        return _answer(s)


def garbage(c: Crane) -> dict:
    with _unix(c.sock) as s:
        s.sendall(b"\x00\xff\x13garbage{{{\n")
        return json.loads(_answer(s))


def empty_line(c: Crane) -> dict:
    with _unix(c.sock) as s:
        s.sendall(b"\n")
        return json.loads(_answer(s))


def connect_flood(c: Crane, count: int = 1000, rate_per_s: float = 1000.0) -> int:
    """`count` connects at `rate_per_s` (loopback, a Unix socket), each closed at once; the ones accepted."""
    accepted, start = 0, time.monotonic()
    for k in range(count):
        with contextlib.suppress(OSError), _unix(c.sock, timeout_s=2):
            accepted += 1
        pause = start + (k + 1) / rate_per_s - time.monotonic()
        if pause > 0:
            time.sleep(pause)
    return accepted


def as_nobody(c: Crane, read: bool) -> bytes:
    """A client as uid 65534 in a forked child (the socket file opened to everyone: the peer-credential
    check alone refuses it), that sends a status request and hangs up, or reads its reply."""
    rd, wr = os.pipe()
    pid = os.fork()
    if pid == 0:        # the child: nothing but system calls, then _exit
        code = 1
        try:
            os.close(rd)
            os.setgroups([])
            os.setgid(65534)
            os.setuid(65534)
            s = _unix(c.sock)
            with contextlib.suppress(BrokenPipeError):
                s.sendall(STATUS)
            os.write(wr, _answer(s) if read else b"hung up")
            s.close()
            code = 0
        finally:
            os._exit(code)
    os.close(wr)
    with os.fdopen(rd, "rb") as pipe:
        out = pipe.read()
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, out
    return out


def scrape_and_hang_up(c: Crane) -> str:
    for reset in (False, True, False, True):
        with socket.create_connection(("127.0.0.1", c.metrics_port), timeout=10) as s:
            s.sendall(b"GET /metrics HTTP/1.1\r\nHost: chaos\r\n\r\n")
            if reset:
                _linger_zero(s)
    with socket.create_connection(("127.0.0.1", c.metrics_port), timeout=10) as s:
        s.sendall(b"GET /metrics HTTP/1.1\r\nHost: chaos\r\n\r\n")
        s.recv(100)                 # the first bytes of the response, then gone
        _linger_zero(s)
    return "hung up"


def scrape_garbage_and_stall(c: Crane) -> bytes:
    with socket.create_connection(("127.0.0.1", c.metrics_port), timeout=10) as s:
        s.sendall(b"\x16\x03\x01 not HTTP at all\r\n\r\n")
        answer = s.recv(100)
    with socket.create_connection(("127.0.0.1", c.metrics_port), timeout=20) as s:
        stalled = s.recv(100)       # a scraper that never sends its request: the daemon gives up on it
    return answer + b" / " + stalled


def live_view_stall_and_hang_up(c: Crane) -> int:
    """Garbage instead of a handshake; a viewer that subscribes to everything and never reads, then one that
    reads a little; both end with a reset. The messages the second one got."""
    with socket.create_connection(("127.0.0.1", c.live_port), timeout=10) as s:
        s.sendall(b"\x00\xffgarbage\r\n\r\n")
        answer = s.recv(100)
        assert answer == b"" or answer.startswith(b"HTTP/1.1 4"), answer     # a close or an error, never silence
    got = 0
    for reads in (0, 5):
        raw = socket.socket()
        raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        raw.connect(("127.0.0.1", c.live_port))
        with connect(f"ws://127.0.0.1:{c.live_port}", sock=raw, open_timeout=10,
                     subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
            channels = {}
            while not channels:
                message = json.loads(ws.recv(timeout=10))
                if message["op"] == "advertise":
                    channels = {ch["topic"]: ch["id"] for ch in message["channels"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": cid} for i, cid in
                                                                     enumerate(channels.values())]}))
            if reads:
                while got < reads:
                    got += isinstance(ws.recv(timeout=10), bytes)
            else:
                time.sleep(4.0)          # messages pile up in the daemon: the SDK's bounded outbox
            _linger_zero(raw)
            raw.close()
    return got


ABUSES = (connect_and_close, send_and_close, half_close, never_reads, long_line, garbage, empty_line,
          connect_flood, scrape_and_hang_up, scrape_garbage_and_stall, live_view_stall_and_hang_up)


@pytest.fixture
def run_dir() -> Iterator[Path]:
    path = Path(f"/tmp/cranegw-chaos-{os.getpid()}")    # not tmp_path (0700): uid 65534 must reach the socket
    shutil.rmtree(path, ignore_errors=True)
    path.mkdir(mode=0o755)
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0, reason="needs root: a client as another uid (os.setuid)")
def test_the_daemon_survives_every_client_mid_move(run_dir):
    with crane(run_dir / "quiet") as c:
        quiet = _move(c)
        assert c.terminate() == 0
        quiet_indices = c.move_indices()
    with crane(run_dir / "chaos") as c:
        os.chmod(c.sock, 0o666)     # a wrong mode lets anyone connect: SO_PEERCRED still refuses
        results: dict[str, dict] = {}
        mover = threading.Thread(target=lambda: results.__setitem__("move", _move(c)))
        mover.start()
        c._until(lambda: c.status()["state"] == "MOVING", 30, "MOVING")
        with ThreadPoolExecutor(len(ABUSES) + 2) as pool:
            futures = {abuse.__name__: pool.submit(abuse, c) for abuse in ABUSES}
            futures["refused, hung up"] = pool.submit(as_nobody, c, False)
            futures["refused, read"] = pool.submit(as_nobody, c, True)
            seen = {name: f.result(timeout=60) for name, f in futures.items()}
        assert c.gw_alive(), f"cranegw run exited {c.gw.poll()}: {c.gw_stderr()[-2000:]}"
        mover.join(150)
        assert "move" in results, "the move did not settle"
        chaos = results["move"]
        after = c.status()
        assert c.terminate() == 0, c.gw_stderr()[-2000:]
        assert not c.sock.exists(), "the socket file is left behind"
        events = c.events()
        chaos_indices = c.move_indices()
    # every client got a reply or a close, never silence
    assert seen["half_close"]["ok"] is True and seen["half_close"]["state"] in ("MOVING", "HOLDING")
    assert seen["garbage"]["ok"] is False and "malformed" in seen["garbage"]["error"]
    assert seen["empty_line"]["ok"] is False and "empty" in seen["empty_line"]["error"]
    assert seen["long_line"] == b"" or b"longer than" in seen["long_line"], seen["long_line"]
    assert seen["never_reads"] < 50_000_000
    assert seen["connect_flood"] >= 100, seen["connect_flood"]     # the rest: the listen backlog full
    assert b"permission denied" in seen["refused, read"]
    assert b"<title>Error" in seen["scrape_garbage_and_stall"], seen["scrape_garbage_and_stall"]
    assert seen["scrape_garbage_and_stall"].endswith(b" / "), "a scraper that never asks is closed"
    assert seen["live_view_stall_and_hang_up"] >= 5
    # the move as in a quiet run
    for settled in (quiet, chaos, after):
        assert settled["state"] == "HOLDING" and settled["settled"] is True, settled
        assert abs(settled["trolley_position_m"] - TARGET_M) < 1e-3, settled
    assert abs(chaos["trolley_position_m"] - quiet["trolley_position_m"]) < 2e-4, (chaos, quiet)
    assert abs(chaos_indices["final_error_m"] - quiet_indices["final_error_m"]) < 2e-4, (chaos_indices, quiet_indices)
    assert abs(chaos_indices["theta_max_deg"] - quiet_indices["theta_max_deg"]) < 0.05, (chaos_indices, quiet_indices)
    assert abs(chaos_indices["ts_s"] - quiet_indices["ts_s"]) < 0.25, (chaos_indices, quiet_indices)
    assert not any(e["kind"] == "fault" for e in events), [e for e in events if e["kind"] == "fault"]
    # every misdeed audited, with what happened
    audits = [e for e in events if e["kind"] == "audit"]
    control = {e["data"]["reason"] for e in audits if "server" not in e["data"]}
    assert {"silent", "vanished", "backlog", "oversized", "malformed", "peer"} <= control, control
    assert any(e["data"].get("uid") == 65534 for e in audits if e["data"]["reason"] == "peer")
    metrics = {e["data"]["reason"] for e in audits if e["data"].get("server") == "metrics"}
    assert {"vanished", "request"} <= metrics, metrics
    live = {e["data"]["reason"] for e in audits if e["data"].get("server") == "liveview"}
    assert {"handshake", "subscribe", "unsubscribe"} <= live, live
    assert "backlog" in live or "vanished" in live, live
    # and the log stays readable as a whole
    assert next(iter(read_messages(run_dir / "chaos" / "logs", [TICK_TOPIC])), None) is not None


def test_sigpipe_is_the_default_only_for_one_shot_commands():
    """`cranegw status | head` ends quietly; `cranegw run` and `demo` keep Python's SIG_IGN: a client that
    hangs up must not kill the daemon."""
    probe = ("import signal, sys; from cranegw.cli import main as m; m.main = lambda *args: "
             "print(signal.getsignal(signal.SIGPIPE) == signal.SIG_DFL) or 0; sys.argv[0] = 'cranegw'; m.entry()")
    shown = {cmd: subprocess.run([sys.executable, "-c", probe, cmd], capture_output=True, text=True,
                                 check=True).stdout.strip() for cmd in ("status", "replay", "run", "demo")}
    assert shown == {"status": "True", "replay": "True", "run": "False", "demo": "False"}


def test_a_metrics_port_in_use_is_a_clear_error_at_start(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        out = subprocess.run([str(BIN / "cranegw"), "run", "--bus", "virtual:chaos", "--socket",
                              str(tmp_path / "gw.sock"), "--log-dir", str(tmp_path / "logs"), "--metrics",
                              f"127.0.0.1:{port}"], capture_output=True, text=True, timeout=60)
    assert out.returncode == ExitCode.UNAVAILABLE, (out.returncode, out.stderr)
    assert f"metrics 127.0.0.1:{port}" in out.stderr and "in use" in out.stderr, out.stderr
    assert not (tmp_path / "gw.sock").exists()


def test_the_unit_allows_ip_only_through_the_documented_network_drop_in():
    """The shipped unit keeps IP out; the shipped drop-in lets it in for metrics and the live view, and the
    service page says how to install it."""
    root = Path(__file__).resolve().parents[1]

    def families(path: Path) -> set[str]:
        lines = [line for line in path.read_text().splitlines() if line.startswith("RestrictAddressFamilies=")]
        return {family for line in lines for family in line.partition("=")[2].split()}

    assert not families(root / "systemd" / "cranegw@.service") & {"AF_INET", "AF_INET6"}
    drop_in = root / "systemd" / "cranegw@.service.d" / "network.conf.example"
    assert families(drop_in) == {"AF_INET", "AF_INET6"}
    service = (root / "docs" / "SERVICE.md").read_text()
    assert "cranegw@.service.d/network.conf.example" in service and "daemon.metrics" in service
