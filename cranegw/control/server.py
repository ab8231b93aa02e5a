"""The control socket: operators command the daemon over a Unix stream socket, one JSON line each way
(`cranegw.control.wire`; the commands: `cranegw.control.commands`).

Protection, so that no peer can move the crane uninvited or stall the control tick:
- the socket file is mode 0660 (group: ``daemon.socket_group`` when set); every peer is checked with
  SO_PEERCRED: root, the daemon's own uid, or a member of the configured group (supplementary groups
  from /proc/<pid>/status, else the group database);
- a request line is at most `MAX_REQUEST_BYTES`: a longer one is answered with an error and the
  connection closed (the stream buffer stays bounded, the rest is never read); an empty line is answered
  with an error too;
- replies are never awaited: a peer that does not read them is dropped once more than
  `MAX_BACKLOG_BYTES` of them wait in the daemon (beyond the kernel's socket buffer), and a peer that hung
  up costs only its connection;
- at most `MAX_CONNECTIONS` connections; each serves at most `RATE_PER_S` requests per second (burst
  `RATE_BURST`), the rest get a "busy" error without being parsed, and of those at most
  `COMMAND_RATE_PER_S` commands other than status (each is an audited gateway event); a status reply is
  built at most once per tick however many ask; each connection handles one request per event-loop
  iteration, so the tick (a timerfd reader in the same loop) waits for at most one O(1) request per
  connection;
- malformed requests are refused before they reach the gateway (`cranegw.control.wire`).

The gateway audits the commands it receives (its "command" events); this module audits what never gets
that far (kind "audit", its `reason`: peer refused, too many connections, oversized, malformed (an empty line
too), rate-limited, backlog (a peer that does not read), vanished (a peer that hung up before its reply),
silent (a connection closed without a request)). Malformed and rate-limited requests of one connection are
audited as the first one, then at most one event a second with the count and the latest example, so that a
flood of garbage cannot flood the log; so are refused peers, silent, vanished and too many connections,
server-wide.
"""

from __future__ import annotations

import asyncio
import contextlib
import grp
import logging
import os
import pwd
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from cranegw.control.wire import RequestError, encode_reply, error_reply, parse_request

log = logging.getLogger("cranegw")

MAX_REQUEST_BYTES = 4096
MAX_BACKLOG_BYTES = 64 * 1024   # unread replies held in the daemon per connection, beyond the socket buffer
MAX_CONNECTIONS = 16
RATE_PER_S = 200.0
RATE_BURST = 20.0
COMMAND_RATE_PER_S = 20.0       # of those, commands other than status (each one is an audited gateway event)
COMMAND_BURST = 10.0
IDLE_TIMEOUT_S = 300.0          # a silent connection gives its slot back
AUDIT_SUMMARY_S = 1.0           # repeated refusals of one kind are audited at most this often, with a count


class Commanded(Protocol):
    """What the server commands: the daemon."""

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        """One operator command; the reply (`ok`, `message` or `error`, and data)."""

    @property
    def ticks(self) -> int:
        """Ticks so far: a status reply is built at most once per tick."""


@dataclass(frozen=True)
class Peer:
    """The credentials of the process at the other end (SO_PEERCRED)."""

    pid: int
    uid: int
    gid: int


class RateLimit:
    """Token bucket: `rate_per_s` requests per second on average, bursts up to `burst` (time passed in)."""

    def __init__(self, rate_per_s: float = RATE_PER_S, burst: float = RATE_BURST, now: float = 0.0):
        self.rate = rate_per_s
        self.burst = burst
        self.tokens = burst
        self.updated = now

    def allow(self, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + (now - self.updated) * self.rate)
        self.updated = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        return False


class FasterClock:
    """Seconds of whichever of two clocks ran faster since the last reading. The command rate limit counts
    the daemon's seconds where they run ahead of the wall clock (lockstep: a jog must refresh a few times per
    deadman timeout of the daemon's time) and wall seconds otherwise (real time, or a lockstep stalled)."""

    def __init__(self, wall: Callable[[], float], daemon: Callable[[], float]):
        self.wall = wall
        self.daemon = daemon
        self.t = 0.0
        self._last = (wall(), daemon())

    def __call__(self) -> float:
        now = (self.wall(), self.daemon())
        self.t += max(0.0, now[0] - self._last[0], now[1] - self._last[1])
        self._last = now
        return self.t


class AuditThrottle:
    """Counts one kind of repeated refusal; says when to audit (the first, then at most every `interval_s`)."""

    def __init__(self, interval_s: float = AUDIT_SUMMARY_S):
        self.interval = interval_s
        self.pending = 0
        self.last: float | None = None

    def hit(self, now: float) -> int:
        """Count one refusal; returns how many to report now (0: stay quiet)."""
        self.pending += 1
        if self.last is None or now - self.last >= self.interval:
            return self.flush(now)
        return 0

    def flush(self, now: float) -> int:
        count, self.pending, self.last = self.pending, 0, now
        return count


Audit = Callable[[str, dict[str, Any]], None]


def logged(audit: Audit | None) -> Audit:
    """`audit` that also writes a warning line (journald)."""

    def both(message: str, data: dict[str, Any]) -> None:
        log.warning("%s", message)
        if audit is not None:
            audit(message, data)

    return both


class RepeatedAudit:
    """Audits, by reason, what can come in floods: the first at once, then the count with the latest at most
    every `interval_s`, and what is still pending at `flush`. Thread-safe: the metrics and the live view
    report from their own threads. `data` goes into every event."""

    def __init__(self, audit: Audit, data: dict[str, Any] | None = None, interval_s: float = AUDIT_SUMMARY_S,
                 clock: Callable[[], float] = time.monotonic):
        self.audit = audit
        self.data = data or {}
        self.interval = interval_s
        self.clock = clock
        self._lock = threading.Lock()
        self._throttles: dict[str, AuditThrottle] = {}
        self._latest: dict[str, tuple[str, dict[str, Any]]] = {}

    def report(self, reason: str, message: str, **data: Any) -> None:
        with self._lock:
            self._latest[reason] = (message, data)
            count = self._throttles.setdefault(reason, AuditThrottle(self.interval)).hit(self.clock())
        if count:
            self._emit(reason, count)

    def flush(self) -> None:
        with self._lock:
            pending = [(reason, t.flush(self.clock())) for reason, t in self._throttles.items() if t.pending]
        for reason, count in pending:
            self._emit(reason, count)

    def _emit(self, reason: str, count: int) -> None:
        message, data = self._latest[reason]
        text = message if count == 1 else f"{count} times, the latest: {message}"
        self.audit(text, {**self.data, "reason": reason, "count": count, **data})


def peer_credentials(sock: socket.socket) -> Peer:
    pid, uid, gid = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
    return Peer(pid, uid, gid)


def process_groups(peer: Peer) -> set[int]:
    """The peer's primary and supplementary groups: the kernel's (/proc/<pid>/status), else the group database."""
    try:
        text = Path(f"/proc/{peer.pid}/status").read_text()
    except OSError:
        text = ""
    for line in text.splitlines():
        if line.startswith("Groups:"):
            return {peer.gid, *(int(g) for g in line.split()[1:])}
    try:
        return set(os.getgrouplist(pwd.getpwuid(peer.uid).pw_name, peer.gid))
    except KeyError:
        return {peer.gid}


class PeerPolicy:
    """Who may use the socket: root, the daemon's own uid, members of `group_id` (None: nobody else)."""

    def __init__(self, group_id: int | None, own_uid: int | None = None,
                 groups_of: Callable[[Peer], set[int]] = process_groups):
        self.group_id = group_id
        self.own_uid = os.getuid() if own_uid is None else own_uid
        self.groups_of = groups_of

    def refusal(self, peer: Peer) -> str | None:
        """None when the peer may command the crane, else why not."""
        if peer.uid in (0, self.own_uid):
            return None
        if self.group_id is not None and self.group_id in self.groups_of(peer):
            return None
        who = f"uid {peer.uid} (pid {peer.pid})"
        if self.group_id is None:
            return f"permission denied: {who} is neither root nor the daemon's user"
        return f"permission denied: {who} is not in group {_group_name(self.group_id)}"


def _who(peer: Peer | None) -> str:
    return "(unknown)" if peer is None else f"uid {peer.uid} (pid {peer.pid})"


def _group_name(gid: int) -> str:
    try:
        return grp.getgrgid(gid).gr_name
    except KeyError:
        return str(gid)


def resolve_group(group: str | None) -> int | None:
    """A group name or number → gid (None stays None); ValueError when it does not exist."""
    if group is None:
        return None
    if group.isdigit():
        return int(group)
    try:
        return grp.getgrnam(group).gr_gid
    except KeyError:
        raise ValueError(f"daemon.socket_group: no group {group!r} on this system") from None


def _listening(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as probe:
        probe.setblocking(False)
        try:
            probe.connect(str(path))
        except (ConnectionRefusedError, FileNotFoundError):
            return False
        except BlockingIOError:
            return True      # a listener with a full backlog
    return True


class ControlServer:
    """Serves the control socket at `path` for `daemon` in the running event loop.

    `audit(message, data)` receives what this server refused (the daemon logs it as an "audit" event).
    """

    def __init__(self, path: str | os.PathLike, daemon: Commanded, group: str | None = None,
                 audit: Callable[[str, dict[str, Any]], None] | None = None, policy: PeerPolicy | None = None,
                 max_connections: int = MAX_CONNECTIONS, rate_per_s: float = RATE_PER_S,
                 burst: float = RATE_BURST, command_rate_per_s: float = COMMAND_RATE_PER_S,
                 command_burst: float = COMMAND_BURST, clock: Callable[[], float] = time.monotonic,
                 daemon_clock: Callable[[], float] | None = None):
        self.path = Path(path)
        self.daemon = daemon
        self.group_id = resolve_group(group)
        self.audit = audit
        self.policy = policy or PeerPolicy(self.group_id)
        self.max_connections = max_connections
        self.rate_per_s = rate_per_s
        self.burst = burst
        self.command_rate_per_s = command_rate_per_s
        self.command_burst = command_burst
        self.clock = clock
        # the command rate limit's time: the daemon's clock `daemon_clock` (s) where it runs ahead
        self.command_clock = clock if daemon_clock is None else FasterClock(clock, daemon_clock)
        self.connections: set[asyncio.Task] = set()
        self.served = 0
        self.refused = 0
        self._server: asyncio.AbstractServer | None = None
        self._repeats = RepeatedAudit(lambda message, data: self._audit(message, **data), clock=clock)  # server-wide
        self._busy_reply = error_reply(f"busy: more than {rate_per_s:g} requests/s")
        self._status_cache: tuple[tuple[int, int], bytes] | None = None
        self._changes = 0       # served commands other than status: a status cached before is stale

    async def start(self) -> None:
        """Bind (replacing a stale socket file), set mode 0660 and the group, listen."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_socket():
            if _listening(self.path):
                raise RuntimeError("another daemon is listening on it")   # the caller names the socket
            self.path.unlink()
        self._server = await asyncio.start_unix_server(self._on_connect, str(self.path), limit=MAX_REQUEST_BYTES)
        os.chmod(self.path, 0o660)
        if self.group_id is not None:
            os.chown(self.path, -1, self.group_id)

    async def close(self) -> None:
        self._repeats.flush()
        if self._server is not None:
            self._server.close()
            for task in list(self.connections):
                task.cancel()
            await asyncio.gather(*self.connections, return_exceptions=True)
            await self._server.wait_closed()
            self._server = None
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()

    def _audit(self, message: str, **data: Any) -> None:
        log.warning("control socket: %s", message)
        if self.audit is not None:
            self.audit(message, data)

    async def _on_connect(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        peer = None
        try:
            peer = peer_credentials(writer.get_extra_info("socket"))
            refusal = self.policy.refusal(peer)
            if refusal is not None:
                self.refused += 1
                self._repeats.report("peer", refusal, pid=peer.pid, uid=peer.uid, gid=peer.gid)
                writer.write(error_reply(refusal))
                return
            if len(self.connections) >= self.max_connections:
                self.refused += 1
                self._repeats.report("connections", f"too many connections ({self.max_connections}): refused",
                                   pid=peer.pid, uid=peer.uid)
                writer.write(error_reply(f"busy: at most {self.max_connections} connections"))
                return
            self.connections.add(task)
            await self._serve(reader, writer, peer)
        except ConnectionError as exc:
            self._repeats.report("vanished", f"peer {_who(peer)} hung up: {exc.strerror or exc}",
                               **({} if peer is None else {"pid": peer.pid, "uid": peer.uid}))
        except asyncio.CancelledError:
            pass
        finally:
            self.connections.discard(task)
            with contextlib.suppress(Exception):
                writer.close()

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter, peer: Peer) -> None:
        refusals = _Refusals(self, {"pid": peer.pid, "uid": peer.uid})
        limit = RateLimit(self.rate_per_s, self.burst, self.clock())
        commands = RateLimit(self.command_rate_per_s, self.command_burst, self.command_clock())
        requests = 0
        try:
            while True:
                try:
                    async with asyncio.timeout(IDLE_TIMEOUT_S):
                        line = await reader.readline()
                except ValueError:
                    message = f"request longer than {MAX_REQUEST_BYTES} bytes: connection closed"
                    self.refused += 1
                    self._audit(message, reason="oversized", **refusals.who)
                    writer.write(error_reply(message))
                    return
                except TimeoutError:
                    return
                if not line:
                    if requests == 0:
                        self._repeats.report("silent", f"peer {_who(peer)} closed without a request", **refusals.who)
                    return
                requests += 1
                if not line.endswith(b"\n"):
                    line += b"\n"       # the last request before the peer shut its side down
                if not line.strip():
                    refusals.add("malformed", "request refused: an empty line", request="")
                    writer.write(error_reply("an empty line is not a request"))
                elif limit.allow(self.clock()):
                    writer.write(self._handle(line, refusals, commands))
                else:
                    refusals.add("rate", f"busy: more than {self.rate_per_s:g} requests/s")
                    writer.write(self._busy_reply)
                if writer.transport.is_closing():   # the write found the peer gone
                    raise ConnectionResetError("the peer closed before its reply")
                backlog = writer.transport.get_write_buffer_size()
                if backlog > MAX_BACKLOG_BYTES:
                    self.refused += 1
                    self._audit(f"peer {_who(peer)} does not read its replies ({backlog} bytes waiting): dropped",
                                reason="backlog", bytes=backlog, **refusals.who)
                    writer.transport.abort()
                    return
                await asyncio.sleep(0)      # one request per loop iteration: the tick comes first
        finally:
            refusals.flush()

    def _handle(self, line: bytes, refusals: _Refusals, commands: RateLimit) -> bytes:
        try:
            command, target = parse_request(line)
        except RequestError as exc:
            refusals.add("malformed", f"request refused: {exc}", request=line[:200].decode("utf-8", "replace"))
            return error_reply(str(exc))
        if command == "status":
            self.served += 1
            return self._status()
        if not commands.allow(self.command_clock()):
            message = f"busy: more than {commands.rate:g} commands/s"
            refusals.add("rate", message)
            return error_reply(message)
        self.served += 1
        self._changes += 1
        try:
            reply = self.daemon.request(command, target)
        except Exception as exc:  # a bug behind one request must not end the connection without an answer
            log.exception("control socket: %s failed", command)
            return error_reply(f"internal error: {exc!r}")
        return encode_reply(reply)

    def _status(self) -> bytes:
        """The status reply, built at most once per tick (and after each command): a flood of status
        requests costs one build per tick, however many there are."""
        key = (self.daemon.ticks, self._changes)
        if self._status_cache is None or self._status_cache[0] != key:
            reply = self.daemon.request("status")   # tick_stats: constant time, over the whole run
            reply["control_socket"] = {"connections": len(self.connections), "served": self.served,
                                       "refused": self.refused}
            self._status_cache = (key, encode_reply(reply))
        return self._status_cache[1]


class _Refusals:
    """One connection's malformed and rate-limited requests, audited so that a flood cannot flood the log:
    the first of a kind at once, then at most one event per `AUDIT_SUMMARY_S` (and one at the end) with
    the count and the latest example."""

    def __init__(self, server: ControlServer, who: dict[str, int]):
        self.server = server
        self.who = who
        self.throttles: dict[str, AuditThrottle] = {}
        self.latest: dict[str, tuple[str, dict[str, Any]]] = {}

    def add(self, reason: str, message: str, **data: Any) -> None:
        self.server.refused += 1
        self.latest[reason] = (message, data)
        count = self.throttles.setdefault(reason, AuditThrottle()).hit(self.server.clock())
        if count:
            self._report(reason, count)

    def flush(self) -> None:
        for reason, throttle in self.throttles.items():
            if throttle.pending:
                self._report(reason, throttle.flush(self.server.clock()))

    def _report(self, reason: str, count: int) -> None:
        message, data = self.latest[reason]
        summary = message if count == 1 else f"{count} requests refused, the latest: {message}"
        self.server._audit(summary, reason=reason, count=count, **self.who, **data)
