"""The OPC UA server (asyncua): the crane on the plant network, modelled after OPC 40020-1 (Cranes and Hoists).

It runs in a child process of the daemon (`OpcUaServer` starts it, `_ServerProcess` is the server): the
daemon's tick hook writes a snapshot of the tick record into a non-blocking pipe `daemon.opcua_rate_hz` times
a second, dropping it (counted) when the pipe is full, and the child copies it into the address space. A slow
or flooding client costs that process, never the tick: it shares neither the GIL nor a lock with the loop.

The address space (docs/OPCUA.md): the crane a `CraneMotionDeviceSystemType` under DI's `DeviceSet`, one
`CraneMotionDeviceType` per axis and one for the hoist, each with its `CraneAxisType` axis under `Axes`, in
the namespaces of DI, Machinery, Robotics and CranesHoists with the specification's browse names and numeric
type identifiers; what the specification does not model (the gateway's state and fault, the methods, the swing
angle, the target) in the crane's own namespace, `urn:cranegw:<instance>`.

Methods (Enable, Stop, EStop, Reset on the crane; MoveTo on each axis and the hoist) come back over a pipe to
the daemon's `request`, in the daemon's loop, as the control socket's commands do: the gateway checks and audits them as
its own. Anonymous sessions may read, browse and subscribe; a call needs a user from the users file
(`cranegw.daemon.opcuausers`). Every call, its refusal, and every failed log-in is audited
(`audit(message, data)`, called in the daemon's loop).
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import itertools
import json
import logging
import os
import pickle
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from cranegw.config import Config, axis_limits, axis_names, field_name, listen_address
from cranegw.control.server import COMMAND_BURST, COMMAND_RATE_PER_S, Audit, RateLimit, RepeatedAudit, logged
from cranegw.daemon.opcuausers import check_password, read_users
from cranegw.gateway.duty import ENABLED, LOAD_CLASSES, DutyCounters
from cranegw.gateway.events import Event
from cranegw.gateway.supervision import TRAVEL_LIMITS_FAULT
from cranegw.log.sinks import _frame_record, _read_exactly, _write_fully

log = logging.getLogger("cranegw")

DI_URI = "http://opcfoundation.org/UA/DI/"
MACHINERY_URI = "http://opcfoundation.org/UA/Machinery/"
ROBOTICS_URI = "http://opcfoundation.org/UA/Robotics/"
CRANES_URI = "http://opcfoundation.org/UA/CranesHoists/"
START_TIMEOUT_S = 60.0
REQUEST_TIMEOUT_S = 5.0
CLOSE_TIMEOUT_S = 10.0
SERVER_NICE = 10        # the server's process, this much nicer than the daemon, yields the cores to the control loop
# OPC 40020 CraneOperationalModeEnum, CraneMotionDeviceCategoryEnum and the CraneAxisFunction values
EXTERNAL_CONTROL_REQUESTS = ("NOT_REQUESTED", "REQUESTED_AND_CONTROL_ACTIVE", "REQUESTED_AND_CONTROL_INACTIVE",
                             "REQUESTED_AND_CONTROL_BYPASSED")
OPERATIONAL_MODES = ("OTHER", "MANUAL", "SEMIAUTOMATIC", "FULLAUTOMATIC", "BYPASS_ON", "MAINTENANCE")
DEVICE_CATEGORIES = ("HOIST", "TROLLEY_TRAVERSE", "BRIDGE_OR_GANTRY_TRAVEL", "LOAD_LIFTING_ATTACHMENT",
                     "ROTATING_OR_SLEWING", "LUFFING", "POWER_SUPPLY_MACHINERY", "OTHER")
AXIS_FUNCTIONS = ("RATED_SPEED", "EXTENDED_SPEED", "MICROSPEED", "INCHING", "ANTISWAY", "TANDEM_HOIST",
                  "TANDEM_TROLLEY", "TANDEM_CRANE", "PRESET_DESTINATION")
RATED_SPEED, ANTISWAY, PRESET_DESTINATION = (AXIS_FUNCTIONS.index(name) for name in
                                             ("RATED_SPEED", "ANTISWAY", "PRESET_DESTINATION"))
PROTECTIVE_FUNCTIONS = ("OTHER", "FORCE_LIMITER", "OVERSPEED_CONTROL", "MOTION_LIMITER", "ANTICOLLISION")
AXIS_CATEGORY = {"trolley": "TROLLEY_TRAVERSE", "bridge": "BRIDGE_OR_GANTRY_TRAVEL"}
LINEAR = 3  # Robotics AxisMotionProfileEnumeration
# UNECE Rec. 20 common codes of the engineering units (OPC 10000-8 EUInformation)
UNITS = {"m": ("MTR", "m", "metre"), "m/s": ("MTS", "m/s", "metre per second"), "rad": ("C81", "rad", "radian"),
         "kg": ("KGM", "kg", "kilogram"), "h": ("HUR", "h", "hour")}
DUTY_SAVE_S = 10.0      # the duty counters are saved this often (wall time) while they change, and at the end
UNITS_URI = "http://www.opcfoundation.org/UA/units/un/cefact"

_UNSET = object()     # a variable not written yet
_caller: contextvars.ContextVar[str] = contextvars.ContextVar("opcua_caller", default="?")


class OpcUaError(RuntimeError):
    """The OPC UA server could not start as configured (the message says why)."""


def state_directory(cfg: Config) -> Path:
    """Where the server keeps its certificate: `daemon.opcua_state_dir`, else systemd's $STATE_DIRECTORY
    (StateDirectory=), else ./cranegw-state."""
    if cfg.daemon.opcua_state_dir:
        return Path(cfg.daemon.opcua_state_dir)
    env = os.environ.get("STATE_DIRECTORY")
    return Path(env.split(":")[0]) if env else Path("cranegw-state")


@dataclass(frozen=True)
class _Feed:
    """One variable copied from the tick record: its node, the record's field (or a function of the record and
    the `_Extras`) and its OPC UA type."""

    node: Any
    source: str | Callable[[dict[str, Any], _Extras], Any]
    variant: Any


@dataclass(frozen=True)
class _Extras:
    """What the tick record does not carry, taken with it: the fault, the bypass reason, the speed limit (m/s),
    the number of no-go zones, the anticollision's trip holding, its last trip's reason and time (s)."""

    fault: str | None
    bypass: str | None
    speed_limit: float | None
    zones: int
    tripped: bool
    last_trip: str | None
    last_trip_s: float | None


class OpcUaServer:
    """The daemon's side of an OPC UA server on `address` ([HOST:]PORT) for the daemon's crane: the server runs in
    a child process (`_server_process`); `attach()` it to the daemon from the daemon's event loop, `start()` it,
    `close()` at the end.

    The tick hook pickles a snapshot (the record, the fault, the bypass reason, the speed limit, the duty
    counters) `daemon.opcua_rate_hz` times a second into a non-blocking pipe; while the pipe cannot take one,
    snapshots are dropped and counted. The child's method calls come back over a second pipe, read by the
    daemon's loop, and go to `daemon.request` there, rate-limited and audited as the control socket's commands.
    A child that ends is reported (an `opcua` event, the status's `opcua` section), and not restarted: the
    gateway runs on without it (docs/OPCUA.md)."""

    def __init__(self, cfg: Config, daemon: Any, address: str, audit: Audit | None = None,
                 name: str = "cranegw"):
        self.cfg = cfg
        self.host, self.port = listen_address(address)
        self.name = name
        self._daemon = daemon
        self._daemon_loop: asyncio.AbstractEventLoop | None = None
        self._audit = logged(audit)
        self._refusals = RepeatedAudit(self._audit, {"server": "opcua"})
        self._commands = RateLimit(COMMAND_RATE_PER_S, COMMAND_BURST, time.monotonic())
        self._has_users = bool(read_users(cfg.daemon.opcua_users)) if cfg.daemon.opcua_users else False
        self._duty_path = state_directory(cfg) / "duty.json"
        self._measured_load = cfg.hoist.drive != "none"
        self._duty = _load_duty(self._duty_path, self._measured_load)
        # the rope tension's mass as a fraction of the rated load: tension (N) × this
        self._load_per_n = 1.0 / (cfg.crane.gravity_m_s2 * (cfg.crane.rated_load_kg or cfg.crane.payload_mass_kg))
        self._load_sampled_s: float | None = None
        self._last_time_s = 0.0
        self._period_s = 1.0 / cfg.daemon.opcua_rate_hz
        self._next_snapshot = 0.0
        self._process: subprocess.Popen | None = None
        self._fd: int | None = None            # snapshots and replies to the child (non-blocking)
        self._report_fd: int | None = None     # its calls and audits
        self._out = bytearray()                # what the pipe has not taken yet (at most one snapshot)
        self._frames = _Frames()
        self.snapshots = 0
        self.dropped = 0
        self.endpoint = f"opc.tcp://{self.host if ':' not in self.host else f'[{self.host}]'}:{self.port}/"

    @property
    def pid(self) -> int | None:
        """The server process's id (None before it starts)."""
        return self._process.pid if self._process is not None else None

    @property
    def running(self) -> bool:
        return self._report_fd is not None

    def attach(self) -> None:
        """Feed from the daemon's ticks and events; methods are run in the calling (the daemon's) event loop."""
        self._daemon_loop = asyncio.get_running_loop()
        self._daemon.on_tick.append(self.tick)
        self._daemon.on_event.append(self.event)
        self._daemon.status_sections["opcua"] = self.status

    def status(self) -> dict[str, Any]:
        """The status reply's `opcua` section."""
        exit_status = self._process.poll() if self._process is not None and not self.running else None
        return {"running": self.running, "endpoint": self.endpoint, "pid": self.pid, "snapshots": self.snapshots,
                "dropped": self.dropped, "exit_status": exit_status}

    def event(self, event: Any) -> None:
        """The event hook: a state change counts into the duty counters."""
        if event.kind == "state":
            self._duty.on_state(event.time, event.data["old"], event.data["new"])

    def tick(self, record: dict[str, Any]) -> None:
        """The tick hook: a snapshot to the server at its rate; never waits (a full pipe drops it, counted)."""
        self._last_time_s = record["time_s"]
        if self._fd is not None:
            self._flush()
        now = time.monotonic()
        if now < self._next_snapshot:
            return
        self._next_snapshot += self._period_s
        if self._next_snapshot <= now:     # behind (a stalled loop): the rate again from now, no burst
            self._next_snapshot = now + self._period_s
        if self._measured_load:
            self._sample_load(record)
        if self._fd is None:
            return
        if self._out:
            self.dropped += 1
            return
        gateway = self._daemon.gateway
        trips = gateway.anticollision
        last = trips.last_trip
        self._send(("snapshot", record, (gateway.fault, gateway.bypass, gateway.speed_limit, len(gateway.zones),
                                         trips.tripped, last.message if last is not None else None,
                                         trips.last_trip_s), self._duty.as_dict(record["time_s"])))
        self.snapshots += 1

    def _sample_load(self, record: dict[str, Any]) -> None:
        """The load spectrum at the snapshots' rate: the time since the last sample at this sample's load, while
        the drives are enabled and the hoist drive reports its tension."""
        now, tension = record["time_s"], record.get("rope_tension_n")
        if tension is None or record["state"] not in ENABLED:
            self._load_sampled_s = None     # the next measured stretch starts at its first sample
            return
        if self._load_sampled_s is not None:
            self._duty.on_load(now - self._load_sampled_s, tension * self._load_per_n)
        self._load_sampled_s = now

    def _send(self, message: tuple) -> None:
        self._out += _frame_record(message)
        self._flush()

    def _flush(self) -> None:
        while self._out and self._fd is not None:
            try:
                written = os.write(self._fd, self._out)
            except BlockingIOError:
                return
            except OSError:     # the child has gone: its report pipe's end tells
                self._out.clear()
                return
            del self._out[:written]

    def start(self) -> None:
        """Start the server's process; OSError when the address is taken, OpcUaError otherwise."""
        read_fd, fd = os.pipe()
        report_r, report_w = os.pipe()
        package_root = str(Path(__file__).resolve().parents[2])
        env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [package_root, os.environ.get("PYTHONPATH")]))}
        # a plain child interpreter (no fork of the daemon's threads and loop), as the log's writer process
        self._process = subprocess.Popen(
            [sys.executable, "-c", "from cranegw.daemon.opcua import _server_process; _server_process()",
             str(report_w)], stdin=read_fd, pass_fds=(report_w,), env=env, close_fds=True)
        os.close(read_fd)
        os.close(report_w)
        try:
            _write_fully(fd, _frame_record((self.cfg, self.host, self.port, self.name,
                                            self._duty.as_dict(self._last_time_s))))
            answer = self._started(report_r)
        except BaseException:
            os.close(fd)
            os.close(report_r)
            self._stop_process()
            raise
        if answer[0] != "started":
            os.close(fd)
            os.close(report_r)
            self._stop_process()
            _, kind, number, message = answer
            raise OSError(number, message) if kind == "OSError" else OpcUaError(message)
        os.set_blocking(fd, False)
        os.set_blocking(report_r, False)
        self._fd, self._report_fd = fd, report_r
        if self._daemon_loop is not None:
            self._daemon_loop.call_soon_threadsafe(self._watch)
        log.info("OPC UA server %s (%s), process %d", self.endpoint, ", ".join(_policy_names(self.cfg)), self.pid)
        if not self._has_users:
            log.warning("OPC UA: no users (daemon.opcua_users): every method call is refused")

    def _started(self, report_fd: int) -> tuple:
        """The child's first report: ("started",) or ("error", kind, errno, message)."""
        deadline = time.monotonic() + START_TIMEOUT_S
        while True:
            for message in self._frames.messages():
                if message[0] in ("started", "error"):
                    return message
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([report_fd], [], [], left)[0]:
                raise OpcUaError(f"the OPC UA server process did not start within {START_TIMEOUT_S:g} s")
            data = os.read(report_fd, 65536)
            if not data:
                raise OpcUaError(f"the OPC UA server process ended at its start ({self._process.wait(10)})")
            self._frames.feed(data)

    def _watch(self) -> None:
        if self._report_fd is not None:
            assert self._daemon_loop is not None
            self._daemon_loop.add_reader(self._report_fd, self._readable)
            self._readable()

    def _readable(self) -> None:
        """The child's reports, in the daemon's loop; its end when the pipe closes."""
        assert self._report_fd is not None
        try:
            data = os.read(self._report_fd, 65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        self._frames.feed(data)
        for message in self._frames.messages():
            self._handle(message)
        if not data:
            self._ended()

    def _handle(self, message: tuple) -> None:
        if message[0] == "audit":
            self._audit(message[1], message[2])
        elif message[0] == "request":
            _, number, what, user, command, target = message
            self._send(("reply", number, *self._call(what, user, command, target)))

    def _call(self, what: str, user: str, command: str, target: Any) -> tuple[bool, str]:
        """A method call: the daemon's `request`; (accepted, message), audited."""
        if not self._commands.allow(time.monotonic()):
            self._refusals.report("rate", f"OPC UA: {what} by {user} refused: more than {COMMAND_RATE_PER_S:g} "
                                  "calls/s", user=user, method=what)
            return False, "busy"
        try:
            reply = self._daemon.request(command, _target(self.cfg, self._daemon.gateway, target))
        except Exception as exc:  # a bug behind one call must not leave the client without an answer
            log.exception("OPC UA: %s failed", what)
            reply = {"ok": False, "error": f"internal error: {exc!r}"}
        accepted = bool(reply.get("ok"))
        message = str(reply.get("message") if accepted else reply.get("error"))
        self._audit(f"OPC UA: {what} by {user}: {'accepted' if accepted else 'refused'}: {message}",
                    {"server": "opcua", "reason": "call", "user": user, "method": what, "accepted": accepted})
        return accepted, message

    def _ended(self) -> None:
        """The child's report pipe closed while it served: the server is down, the gateway goes on."""
        self._forget_pipes()
        status = self._process.poll() if self._process is not None else None
        how = f"exit status {status}" if status is not None else "its pipe closed"
        self._daemon.shell_event(Event(self._daemon.now(), "opcua", f"the OPC UA server process ended ({how}): "
                                       "the OPC UA server is down, the crane runs on without it (restart the "
                                       "daemon to serve it again)", {"running": False, "exit_status": status}))

    def _forget_pipes(self) -> None:
        if self._report_fd is not None:
            if self._daemon_loop is not None:
                with contextlib.suppress(RuntimeError):     # the loop has ended
                    self._daemon_loop.remove_reader(self._report_fd)
            os.close(self._report_fd)
            self._report_fd = None
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        self._out.clear()

    def close(self) -> None:
        """Stop the server (its last audits reported), save the duty counters."""
        if self._fd is not None and self._report_fd is not None:
            with contextlib.suppress(OSError):
                os.set_blocking(self._fd, True)
                self._out += _frame_record(("stop",))
                _write_fully(self._fd, bytes(self._out))
                self._out.clear()
            os.set_blocking(self._report_fd, True)
            deadline = time.monotonic() + CLOSE_TIMEOUT_S
            while time.monotonic() < deadline and select.select([self._report_fd], [], [],
                                                                deadline - time.monotonic())[0]:
                data = os.read(self._report_fd, 65536)
                self._frames.feed(data)
                for message in self._frames.messages():
                    if message[0] == "audit":
                        self._audit(message[1], message[2])
                if not data:
                    break
        self._forget_pipes()
        self._stop_process()
        _save_duty(self._duty_path, self._duty.as_dict(self._last_time_s))
        self._refusals.flush()

    def _stop_process(self) -> None:
        if self._process is None:
            return
        try:
            self._process.wait(CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            log.warning("OPC UA server process %d did not stop: killed", self._process.pid)
            self._process.kill()
            self._process.wait()


def _target(cfg: Config, gateway: Any, target: Any) -> Any:
    """A method's target for `daemon.request` (in the daemon's loop): ("axis", AXIS, m) moves that axis there,
    ("hoist", m) the rope, the others to where they head or stand; ("value", x) is x; None is None."""
    if target is None or target[0] == "value":
        return None if target is None else target[1]
    named = {other.name: (other.target if other.target is not None
                          else gateway.inputs[other.position_input].values.get("position_m"))
             for other in gateway.axes}
    if target[0] == "hoist":
        return {**named, "hoist": [target[1]]}
    _, axis, value = target
    return value if len(axis_names(cfg)) == 1 else {**named, axis: value}


class _Frames:
    """Length-prefixed pickles (`_frame_record`) out of a byte stream."""

    def __init__(self) -> None:
        self._data = bytearray()

    def feed(self, data: bytes) -> None:
        self._data += data

    def messages(self) -> list[Any]:
        out = []
        while len(self._data) >= 4:
            size = int.from_bytes(self._data[:4], "little")
            if len(self._data) < 4 + size:
                break
            out.append(pickle.loads(self._data[4:4 + size]))
            del self._data[:4 + size]
        return out


def _policy_names(cfg: Config) -> list[str]:
    names = ["Basic256Sha256 Sign", "Basic256Sha256 SignAndEncrypt"]
    return [*names, "None"] if cfg.daemon.opcua_security_none else names


def _save_duty(path: Path, duty: dict[str, Any]) -> None:
    """The duty counters into the state directory (written whole, then renamed); a failure is logged, the
    counters stay in memory for the next save."""
    temporary = path.with_name(path.name + ".new")
    try:
        temporary.write_text(json.dumps(duty) + "\n")
        temporary.replace(path)
    except OSError as exc:
        log.warning("OPC UA: duty counters not saved to %s: %s", path, exc.strerror or exc)


def _server_process() -> None:
    """The child of `OpcUaServer`: its configuration, then snapshots, replies and the stop on stdin; its
    start, the method calls and audits on the file descriptor in argv[1]."""
    # Ctrl-C and systemd's SIGTERM reach the whole group: the daemon decides when the server ends (stop, or EOF)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    with contextlib.suppress(OSError):
        os.nice(SERVER_NICE)
    fd, report_fd = sys.stdin.fileno(), int(sys.argv[1])
    size = int.from_bytes(_read_exactly(fd, 4), "little")
    cfg, host, port, name, duty = pickle.loads(_read_exactly(fd, size))
    asyncio.run(_ServerProcess(cfg, host, port, name, duty, fd, report_fd).run())


class _ServerProcess:
    """The server in its own process: the address space fed from the daemon's snapshots, the method calls sent
    to the daemon and answered with its replies."""

    def __init__(self, cfg: Config, host: str, port: int, name: str, duty: dict[str, Any], fd: int,
                 report_fd: int):
        self.cfg, self.host, self.port, self.name = cfg, host, port, name
        self.duty = duty                # the latest snapshot's, as served and saved
        self._fd, self._report_fd = fd, report_fd
        self._refusals = RepeatedAudit(self._report_audit, {"server": "opcua"})
        self._users = read_users(cfg.daemon.opcua_users) if cfg.daemon.opcua_users else {}
        self._duty_path = state_directory(cfg) / "duty.json"
        self._duty_saved = dict(duty)
        self._latest: tuple[dict[str, Any], _Extras] | None = None
        self._feeds: list[_Feed] = []
        self._frames = _Frames()
        self._pending: dict[int, asyncio.Future] = {}
        self._calls = itertools.count(1)
        self._stopped = asyncio.Event()
        self._server: Any = None
        self.endpoint = f"opc.tcp://{host if ':' not in host else f'[{host}]'}:{port}/"

    def _report(self, message: tuple) -> None:
        _write_fully(self._report_fd, _frame_record(message))

    def _report_audit(self, message: str, data: dict[str, Any]) -> None:
        self._report(("audit", message, data))

    async def run(self) -> None:
        try:
            await self._start()
        except OSError as exc:
            self._report(("error", "OSError", exc.errno, str(exc)))
            return
        except Exception as exc:    # reported to the daemon, which refuses to start with it
            self._report(("error", type(exc).__name__, None, str(exc) if isinstance(exc, OpcUaError)
                          else f"OPC UA server: {exc!r}"))
            return
        self._report(("started",))
        os.set_blocking(self._fd, False)
        loop = asyncio.get_running_loop()
        loop.add_reader(self._fd, self._readable)
        updater = asyncio.create_task(self._update())
        await self._stopped.wait()
        loop.remove_reader(self._fd)
        updater.cancel()
        self._save_duty()
        await self._server.stop()
        self._refusals.flush()

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 1 << 16)
        except BlockingIOError:
            return
        self._frames.feed(data)
        for message in self._frames.messages():
            if message[0] == "snapshot":
                _, record, extras, self.duty = message
                self._latest = (record, _Extras(*extras))
            elif message[0] == "reply":
                future = self._pending.pop(message[1], None)
                if future is not None and not future.done():
                    future.set_result(message[2:])
            elif message[0] == "stop":
                self._stopped.set()
        if not data:    # the daemon has gone
            self._stopped.set()

    async def _start(self) -> None:
        from asyncua import Server, ua
        from asyncua.crypto.cert_gen import setup_self_signed_certificate
        from cryptography.x509.oid import ExtendedKeyUsageOID

        # asyncua's own lines are about single requests (a refused call, a client's certificate): what matters
        # of them is audited here, the rest would flood the journal
        if logging.getLogger("asyncua").level == logging.NOTSET:
            logging.getLogger("asyncua").setLevel(logging.ERROR)
        server = Server(user_manager=_Users(self))
        await server.init()
        uri = f"urn:cranegw:{self.name}"
        server.set_endpoint(self.endpoint)
        server.set_server_name(f"cranegw {self.name}")
        await server.set_application_uri(uri)
        policies = [ua.SecurityPolicyType.Basic256Sha256_Sign, ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt]
        if self.cfg.daemon.opcua_security_none:
            policies.append(ua.SecurityPolicyType.NoSecurity)
        server.set_security_policy(policies, permission_ruleset=_Permissions(self))
        server.set_identity_tokens([ua.AnonymousIdentityToken, ua.UserNameIdentityToken])
        directory = state_directory(self.cfg) / "opcua"
        try:
            directory.mkdir(parents=True, exist_ok=True, mode=0o750)
            key, cert = directory / "server-key.pem", directory / "server-cert.der"
            created = not cert.exists()
            await setup_self_signed_certificate(key, cert, uri, socket.gethostname(),
                                                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH],
                                                {"commonName": f"cranegw {self.name}", "organizationName": "cranegw"})
            key.chmod(0o600)
        except OSError as exc:
            raise OpcUaError(f"OPC UA certificate in {directory}: {exc.strerror or exc}") from None
        if created:
            log.info("OPC UA: server certificate created in %s", cert)
        await server.load_certificate(str(cert))
        await server.load_private_key(str(key))
        self._server = server
        await _AddressSpace(self, server).build()
        await server.start()

    async def _update(self) -> None:
        from asyncua import ua

        period = 1.0 / self.cfg.daemon.opcua_rate_hz
        server = self._server
        next_save = time.monotonic() + DUTY_SAVE_S
        shown: list[Any] = [_UNSET] * len(self._feeds)
        while True:
            latest = self._latest
            if latest is not None:
                record, extras = latest
                if time.monotonic() >= next_save:
                    next_save = time.monotonic() + DUTY_SAVE_S
                    self._save_duty()
                stamp = datetime.now(UTC)
                for index, feed in enumerate(self._feeds):
                    value = record.get(feed.source) if isinstance(feed.source, str) else feed.source(record, extras)
                    # only what changed: a crane at rest costs the server's process next to nothing
                    if value == shown[index]:
                        continue
                    shown[index] = value
                    if value is None:
                        data = ua.DataValue(ua.Variant(),      # asyncua: a typed Variant cannot be empty
                                            StatusCode=ua.StatusCode(ua.StatusCodes.BadWaitingForInitialData))
                    else:
                        data = ua.DataValue(ua.Variant(value, feed.variant), SourceTimestamp=stamp)
                    await server.write_attribute_value(feed.node.nodeid, data)
            await asyncio.sleep(period)

    def _save_duty(self) -> None:
        if self.duty != self._duty_saved:
            _save_duty(self._duty_path, self.duty)
            self._duty_saved = dict(self.duty)

    async def request(self, what: str, command: str, target: Any = None) -> list[Any]:
        """A method call: to the daemon, which runs it through its `request` and audits it; [accepted,
        message]."""
        from asyncua import ua

        number = next(self._calls)
        reply = self._pending[number] = asyncio.get_running_loop().create_future()
        self._report(("request", number, what, _caller.get(), command, target))
        try:
            accepted, message = await asyncio.wait_for(reply, REQUEST_TIMEOUT_S)
        except TimeoutError:
            self._pending.pop(number, None)
            accepted, message = False, f"the gateway did not answer within {REQUEST_TIMEOUT_S:g} s"
        return [ua.Variant(accepted, ua.VariantType.Boolean), ua.Variant(message, ua.VariantType.String)]

    def user(self, username: str | None, password: str | None) -> str | None:
        """The session's user name, "anonymous" without a user name, None (refused, audited) for a wrong
        password or an unknown user."""
        if username is None:
            return "anonymous"
        stored = self._users.get(username)
        if stored is not None and password is not None and check_password(stored, password):
            self._report_audit(f"OPC UA: user {username} logged in", {"server": "opcua", "reason": "login",
                                                                      "user": username})
            return username
        self._refusals.report("login", f"OPC UA: log-in of {username!r} refused: "
                              + ("wrong password" if stored is not None else "unknown user"), user=username)
        return None




def _load_duty(path: Path, measured_load: bool) -> DutyCounters:
    """The saved duty counters, or fresh ones when there is no file; OpcUaError (nothing overwritten) when the
    file is not theirs. `measured_load`: a hoist drive measures the load for the load spectrum."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return DutyCounters(measured_load=measured_load)
    except OSError as exc:
        raise OpcUaError(f"duty counters {path}: {exc.strerror or exc}") from None
    try:
        return DutyCounters.from_dict(json.loads(text), measured_load)
    except (ValueError, AttributeError) as exc:
        raise OpcUaError(f"duty counters {path}: {exc} (move the file away to start them anew)") from None


class _Users:
    """asyncua's user manager: our users file; anonymous sessions get the anonymous role."""

    def __init__(self, owner: _ServerProcess):
        self.owner = owner

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> Any:
        from asyncua.crypto.permission_rules import User, UserRole

        name = self.owner.user(username, password)
        if name is None:
            return None
        return User(role=UserRole.Anonymous if username is None else UserRole.User, name=name)


class _Permissions:
    """Anonymous sessions may read, browse, subscribe, and nothing else; users may also call methods. Nobody
    writes or changes the address space. A call's user is kept for the call's audit."""

    def __init__(self, owner: _ServerProcess):
        from asyncua import ua
        from asyncua.crypto.permission_rules import USER_TYPES

        self.owner = owner
        self._call = ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)
        self._refused = {ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary)}
        self._read = {ua.NodeId(kind) for kind in USER_TYPES} - self._refused - {self._call}

    def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
        from asyncua.crypto.permission_rules import UserRole

        if action_type_id in self._read:
            return True
        if action_type_id == self._call:
            if user is not None and user.role is UserRole.User:
                _caller.set(user.name)
                return True
            self.owner._refusals.report("anonymous", "OPC UA: a method call of an anonymous session refused "
                                        "(methods need a user)")
        return False


class _AddressSpace:
    """Builds the types and the crane's instance (docs/OPCUA.md)."""

    def __init__(self, owner: _ServerProcess, server: Any):
        from asyncua import ua

        self.owner, self.server, self.cfg, self.ua = owner, server, owner.cfg, ua

    async def build(self) -> None:
        ua, server = self.ua, self.server
        self.di = await server.register_namespace(DI_URI)
        await server.register_namespace(MACHINERY_URI)   # a model OPC 40020 requires; nothing of ours in it yet
        self.robotics = await server.register_namespace(ROBOTICS_URI)
        self.cranes = await server.register_namespace(CRANES_URI)
        self.own = await server.register_namespace(f"urn:cranegw:{self.owner.name}")
        await self._types()
        device_set = await server.nodes.objects.add_object(ua.NodeId(5001, self.di), ua.QualifiedName("DeviceSet",
                                                                                                        self.di))
        await self._crane(device_set)

    def _q(self, ns: int, name: str) -> Any:
        return self.ua.QualifiedName(name, ns)

    async def _object_type(self, parent: Any, ns: int, number: int, name: str) -> Any:
        return await parent.add_object_type(self.ua.NodeId(number, ns), self._q(ns, name))

    async def _enum(self, number: int, name: str, values: tuple[str, ...]) -> Any:
        from asyncua.common.structures104 import new_enum

        return await new_enum(self.server, self.ua.NodeId(number, self.cranes), self._q(self.cranes, name),
                              list(values))

    async def _types(self) -> None:
        ua, nodes = self.ua, self.server.nodes
        folder = self.server.get_node(ua.NodeId(ua.ObjectIds.FolderType))
        self.functional_group = await self._object_type(folder, self.di, 1005, "FunctionalGroupType")
        topology = await self._object_type(nodes.base_object_type, self.di, 1001, "TopologyElementType")
        component = await self._object_type(topology, self.di, 15063, "ComponentType")
        self.load_type = await self._object_type(nodes.base_object_type, self.robotics, 1018, "LoadType")
        system = await self._object_type(component, self.robotics, 1002, "MotionDeviceSystemType")
        device = await self._object_type(component, self.robotics, 1004, "MotionDeviceType")
        axis = await self._object_type(component, self.robotics, 16601, "AxisType")
        self.system_type = await self._object_type(system, self.cranes, 2112, "CraneMotionDeviceSystemType")
        self.device_type = await self._object_type(device, self.cranes, 1392, "CraneMotionDeviceType")
        self.axis_type = await self._object_type(axis, self.cranes, 1369, "CraneAxisType")
        self.mode_enum = await self._enum(3000, "CraneOperationalModeEnum", OPERATIONAL_MODES)
        self.category_enum = await self._enum(3003, "CraneMotionDeviceCategoryEnum", DEVICE_CATEGORIES)
        self.request_enum = await self._enum(3001, "ExternalControlRequestEnum", EXTERNAL_CONTROL_REQUESTS)
        self.protective_enum = await self._enum(3002, "ProtectiveFunctionEnum", PROTECTIVE_FUNCTIONS)
        self.protective_type = await self._object_type(nodes.base_object_type, self.cranes, 1462,
                                                       "ProtectiveFunctionType")
        non_hierarchical = self.server.get_node(ua.NodeId(ua.ObjectIds.NonHierarchicalReferences))
        self.protects_axis = await non_hierarchical.add_reference_type(
            ua.NodeId(4001, self.cranes), self._q(self.cranes, "ProtectsAxis"), symmetric=False,
            inversename="AxisProtectedBy")

    async def _folder(self, parent: Any, ns: int, name: str, path: str) -> Any:
        return await parent.add_folder(self.ua.NodeId(path, self.own), self._q(ns, name))

    async def _variable(self, parent: Any, ns: int, name: str, path: str, value: Any, variant: Any,
                        unit: str | None = None, datatype: Any = None, operational: Any = None) -> Any:
        ua = self.ua
        node = await parent.add_variable(ua.NodeId(path, self.own), self._q(ns, name),
                                         ua.Variant(0.0 if value is None else value, variant),
                                         varianttype=variant, datatype=datatype)
        if value is None:       # nothing to show before the first sample
            await node.write_value(ua.DataValue(ua.Variant(),
                                                StatusCode=ua.StatusCode(ua.StatusCodes.BadWaitingForInitialData)))
        if unit is not None:
            code, symbol, description = UNITS[unit]
            await node.delete_reference(ua.NodeId(ua.ObjectIds.BaseDataVariableType), ua.ObjectIds.HasTypeDefinition)
            await node.add_reference(ua.NodeId(ua.ObjectIds.AnalogUnitType), ua.ObjectIds.HasTypeDefinition)
            unit_id = (ord(code[0]) << 16) | (ord(code[1]) << 8) | ord(code[2])
            info = ua.EUInformation(NamespaceUri=UNITS_URI, UnitId=unit_id, DisplayName=ua.LocalizedText(symbol),
                                    Description=ua.LocalizedText(description))
            await node.add_property(ua.NodeId(path + ".EngineeringUnits", self.own), "EngineeringUnits",
                                    ua.Variant(info, ua.VariantType.ExtensionObject))
        if operational is not None:
            await operational.add_reference(node.nodeid, ua.ObjectIds.Organizes)
        return node

    def _feed(self, node: Any, source: Any, variant: Any) -> None:
        self.owner._feeds.append(_Feed(node, source, variant))

    async def _method(self, parent: Any, path: str, name: str, doc: str, handler: Callable[..., Any],
                      inputs: list[Any]) -> None:
        ua = self.ua
        outputs = [ua.Argument(Name="Accepted", DataType=ua.NodeId(ua.ObjectIds.Boolean), ValueRank=-1,
                               Description=ua.LocalizedText("the gateway took the command")),
                   ua.Argument(Name="Message", DataType=ua.NodeId(ua.ObjectIds.String), ValueRank=-1,
                               Description=ua.LocalizedText("what the gateway does, or why it refused"))]
        node = await parent.add_method(ua.NodeId(f"{path}.{name}", self.own), self._q(self.own, name), handler,
                                       inputs, outputs)
        await node.write_attribute(ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(doc))))

    async def _identification(self, node: Any, path: str, serial: str, product: str | None = None) -> None:
        """The DI identification properties MotionDeviceSystemType and MotionDeviceType carry."""
        ua = self.ua
        values = [("Manufacturer", ua.LocalizedText("cranegw")), ("Model", ua.LocalizedText("cranegw gateway")),
                  ("SerialNumber", serial)]
        if product is not None:
            values.append(("ProductCode", product))
        for prop, value in values:
            await node.add_property(ua.NodeId(f"{path}.{prop}", self.own), self._q(self.di, prop), value)

    async def _crane(self, device_set: Any) -> None:
        ua, cfg, own = self.ua, self.cfg, self.own
        name = self.owner.name
        crane = await device_set.add_object(ua.NodeId(name, own), self._q(own, name), self.system_type.nodeid)
        await self._identification(crane, name, name)
        params = await crane.add_object(ua.NodeId(f"{name}.ParameterSet", own), self._q(self.di, "ParameterSet"))
        operational = await crane.add_object(ua.NodeId(f"{name}.Operational", own), self._q(self.di, "Operational"),
                                             self.functional_group.nodeid)
        system_on = await self._variable(params, self.cranes, "SystemOn", f"{name}.SystemOn", False,
                                         ua.VariantType.Boolean, operational=operational)
        self._feed(system_on, lambda r, g: r["state"] in ("ENABLING", "HOLDING", "MOVING"), ua.VariantType.Boolean)
        mode = await self._variable(params, self.cranes, "CraneOperationalMode", f"{name}.CraneOperationalMode",
                                    OPERATIONAL_MODES.index("SEMIAUTOMATIC"), ua.VariantType.Int32,
                                    datatype=self.mode_enum.nodeid, operational=operational)
        self._feed(mode, lambda r, g: OPERATIONAL_MODES.index(r.get("mode", "SEMIAUTOMATIC")), ua.VariantType.Int32)
        request = await self._variable(params, self.cranes, "ExternalControlRequest", f"{name}.ExternalControlRequest",
                                       0, ua.VariantType.Int32, datatype=self.request_enum.nodeid,
                                       operational=operational)
        self._feed(request, lambda r, g: int(g.speed_limit is not None), ua.VariantType.Int32)
        gateway = await crane.add_object(ua.NodeId(f"{name}.Gateway", own), self._q(own, "Gateway"))
        for field, value, source in (("State", "DISABLED", lambda r, g: r["state"]),
                                     ("FaultReason", "", lambda r, g: g.fault or ""),
                                     ("BypassReason", "", lambda r, g: g.bypass or "")):
            node = await self._variable(gateway, own, field, f"{name}.Gateway.{field}", value, ua.VariantType.String)
            self._feed(node, source, ua.VariantType.String)
        for field, value, source in (("Fault", False, lambda r, g: r["state"] == "FAULT"),
                                     ("AntiSwayActive", True, lambda r, g: r.get("mode") != "BYPASS_ON")):
            node = await self._variable(gateway, own, field, f"{name}.Gateway.{field}", value, ua.VariantType.Boolean)
            self._feed(node, source, ua.VariantType.Boolean)
        duty = await crane.add_object(ua.NodeId(f"{name}.Duty", own), self._q(own, "Duty"))
        hours = await self._variable(duty, own, "OperatingHours", f"{name}.Duty.OperatingHours", 0.0,
                                     ua.VariantType.Double, "h")
        self._feed(hours, lambda r, g: self.owner.duty["operating_hours"], ua.VariantType.Double)
        cycles = await self._variable(duty, own, "MoveCycles", f"{name}.Duty.MoveCycles", 0, ua.VariantType.UInt64)
        self._feed(cycles, lambda r, g: self.owner.duty["move_cycles"], ua.VariantType.UInt64)
        await self._load_spectrum(duty, f"{name}.Duty")
        for method, command, doc in (("Enable", "enable", "enable the drives and hold position"),
                                     ("Stop", "stop", "the controlled anti-sway stop"),
                                     ("EStop", "estop", "zero force and disable at once (latched FAULT)"),
                                     ("Reset", "reset", "clear a latched fault once its cause is gone")):
            await self._method(crane, name, method, doc, self._call(method, command), [])
        limit = ua.Argument(Name="SpeedLimit", DataType=ua.NodeId(ua.ObjectIds.Double), ValueRank=-1,
                            Description=ua.LocalizedText("the travel's speed limit, m/s"))
        await self._method(crane, name, "SetSpeedLimit", "the limitation request: every travel axis at most "
                           "SpeedLimit (m/s), a running move decelerating to it at once",
                           self._call("SetSpeedLimit", "limit", lambda value: ("value", value)), [limit])
        await self._method(crane, name, "ClearSpeedLimit", "lift the speed limit",
                           self._call("ClearSpeedLimit", "limit"), [])
        devices = await self._folder(crane, self.robotics, "MotionDevices", f"{name}.MotionDevices")
        axes = axis_names(cfg)
        for axis in axes:
            await self._travel_axis(devices, axis, axes)
        await self._hoist(devices, axes)
        await self._protective_functions(crane, axes)

    async def _describe(self, node: Any, text: str) -> None:
        ua = self.ua
        await node.write_attribute(ua.AttributeIds.Description, ua.DataValue(ua.Variant(ua.LocalizedText(text))))

    async def _load_spectrum(self, duty: Any, path: str) -> None:
        """ISO 4301-1's load spectrum, from the hoist drive's rope tension; empty without a hoist drive."""
        ua, cfg, own = self.ua, self.cfg, self.own
        rated = cfg.crane.rated_load_kg or cfg.crane.payload_mass_kg
        await self._variable(duty, own, "RatedLoad", f"{path}.RatedLoad", rated, ua.VariantType.Double, "kg")
        spectrum = await self._variable(duty, own, "LoadSpectrum", f"{path}.LoadSpectrum", [],
                                        ua.VariantType.Double, "h")
        if cfg.hoist.drive == "none":
            await self._describe(spectrum, "empty: this crane has no hoist drive (hoist.drive none), so nothing "
                                 "measures its load, and a spectrum of the configured payload mass would be a "
                                 "fiction")
            return
        await self._describe(spectrum, f"hours enabled (HOLDING or MOVING) per load class: class k of {LOAD_CLASSES} "
                             f"holds the loads from k/{LOAD_CLASSES} to (k+1)/{LOAD_CLASSES} of RatedLoad, the last "
                             "one also the overloads; the load is the hoist drive's rope tension / g")
        self._feed(spectrum, lambda r, g: self.owner.duty["load_spectrum_h"], ua.VariantType.Double)
        factor = await self._variable(duty, own, "LoadSpectrumFactor", f"{path}.LoadSpectrumFactor", None,
                                      ua.VariantType.Double)
        await self._describe(factor, "ISO 4301-1's spectrum factor km: the cubic mean Σ (load / RatedLoad)³ · "
                             "(time fraction), over the hours in LoadSpectrum")
        self._feed(factor, lambda r, g: self.owner.duty["load_spectrum_factor"], ua.VariantType.Double)

    async def _protective_functions(self, crane: Any, axes: tuple[str, ...]) -> None:
        """OPC 40020's ProtectiveFunctions: those the gateway has, each with the axes it protects."""
        ua, own, name = self.ua, self.own, self.owner.name
        folder = await self._folder(crane, self.cranes, "ProtectiveFunctions", f"{name}.ProtectiveFunctions")
        travel = [ua.NodeId(f"{name}.{axis}", own) for axis in axes]
        trips = await self._protective_function(
            folder, "Anticollision", "ANTICOLLISION", "the load's clearance to the no-go zones (docs/ZONES.md): a "
            "margin trip makes the controlled anti-sway stop, a collision latches FAULT", True, travel,
            lambda r, g: g.zones > 0 and r["state"] in ENABLED, lambda r, g: g.tripped)
        path = f"{name}.ProtectiveFunctions.Anticollision"
        last = await self._variable(trips, own, "LastTrip", f"{path}.LastTrip", "", ua.VariantType.String)
        self._feed(last, lambda r, g: g.last_trip or "", ua.VariantType.String)
        last_time = await self._variable(trips, own, "LastTripTime", f"{path}.LastTripTime", None,
                                         ua.VariantType.Double)
        await self._describe(last_time, "the last trip's time on the gateway's clock, s")
        self._feed(last_time, lambda r, g: g.last_trip_s, ua.VariantType.Double)
        await self._protective_function(
            folder, "TravelLimits", "MOTION_LIMITER", "the travel limits (limits.travel_*): targets outside refused, "
            "a position past one latches FAULT (zero force)", False, travel,
            lambda r, g: True,      # every position sample is checked, in every state
            lambda r, g: r["state"] == "FAULT" and g.fault is not None and TRAVEL_LIMITS_FAULT in g.fault)

    async def _protective_function(self, folder: Any, function: str, mode: str, doc: str, ramp_down: bool,
                                   axes: list[Any], enabled: Callable[..., bool], active: Callable[..., bool]) -> Any:
        """A ProtectiveFunctionType: its Name, Mode and RampDown, Enabled and Active in its ParameterSet (Active
        never without Enabled), ProtectsAxis to `axes`. Returns its ParameterSet."""
        ua, own, path = self.ua, self.own, f"{self.owner.name}.ProtectiveFunctions.{function}"
        node = await folder.add_object(ua.NodeId(path, own), self._q(own, function), self.protective_type.nodeid)
        await self._describe(node, doc)
        await node.add_property(ua.NodeId(f"{path}.Name", own), self._q(self.cranes, "Name"), function)
        await node.add_property(ua.NodeId(f"{path}.ProtectiveFunctionMode", own),
                                self._q(self.cranes, "ProtectiveFunctionMode"),
                                ua.Variant(PROTECTIVE_FUNCTIONS.index(mode), ua.VariantType.Int32),
                                datatype=self.protective_enum.nodeid)
        await node.add_property(ua.NodeId(f"{path}.RampDown", own), self._q(self.cranes, "RampDown"), ramp_down)
        params = await node.add_object(ua.NodeId(f"{path}.ParameterSet", own), self._q(self.di, "ParameterSet"))
        is_enabled = await self._variable(params, self.cranes, "Enabled", f"{path}.Enabled", False,
                                          ua.VariantType.Boolean)
        self._feed(is_enabled, enabled, ua.VariantType.Boolean)
        is_active = await self._variable(params, self.cranes, "Active", f"{path}.Active", False,
                                         ua.VariantType.Boolean)
        self._feed(is_active, lambda r, g: bool(enabled(r, g) and active(r, g)), ua.VariantType.Boolean)
        for axis in axes:
            await node.add_reference(axis, self.protects_axis.nodeid)
        return params

    def _call(self, what: str, command: str, target: Callable[..., Any] | None = None) -> Callable[..., Any]:
        async def handler(parent: Any, *args: Any) -> list[Any]:
            values = [arg.Value if hasattr(arg, "Value") else arg for arg in args]
            return await self.owner.request(what, command, target(*values) if target else None)

        return handler

    async def _device(self, devices: Any, device: str, category: str) -> tuple[Any, Any]:
        ua, own, path = self.ua, self.own, f"{self.owner.name}.{device}"
        node = await devices.add_object(ua.NodeId(path, own), self._q(own, device), self.device_type.nodeid)
        await self._identification(node, path, f"{self.owner.name}.{device}", category)
        await node.add_property(ua.NodeId(f"{path}.CraneMotionDeviceCategory", own),
                                self._q(self.cranes, "CraneMotionDeviceCategory"),
                                ua.Variant(DEVICE_CATEGORIES.index(category), ua.VariantType.Int32),
                                datatype=self.category_enum.nodeid)
        params = await node.add_object(ua.NodeId(f"{path}.ParameterSet", own), self._q(self.di, "ParameterSet"))
        await self._variable(params, self.robotics, "SpeedOverride", f"{path}.SpeedOverride", 1.0,
                             ua.VariantType.Double)
        in_control = await self._variable(params, self.robotics, "InControl", f"{path}.InControl", False,
                                          ua.VariantType.Boolean)
        self._feed(in_control, "enable", ua.VariantType.Boolean)
        axes = await self._folder(node, self.robotics, "Axes", f"{path}.Axes")
        return node, axes

    async def _axis(self, folder: Any, axis: str, rated_speed: float) -> tuple[Any, Any, Any, str]:
        ua, own, path = self.ua, self.own, f"{self.owner.name}.{axis}"
        node = await folder.add_object(ua.NodeId(path, own), self._q(own, axis), self.axis_type.nodeid)
        await node.add_property(ua.NodeId(f"{path}.MotionProfile", own), self._q(self.robotics, "MotionProfile"),
                                ua.Variant(LINEAR, ua.VariantType.Int32))
        params = await node.add_object(ua.NodeId(f"{path}.ParameterSet", own), self._q(self.di, "ParameterSet"))
        operational = await node.add_object(ua.NodeId(f"{path}.Operational", own), self._q(self.di, "Operational"),
                                            self.functional_group.nodeid)
        await self._variable(params, self.cranes, "RatedSpeed", f"{path}.RatedSpeed", rated_speed,
                             ua.VariantType.Double, "m/s", operational=operational)
        moving = await self._variable(params, self.cranes, "IsMoving", f"{path}.IsMoving", False,
                                      ua.VariantType.Boolean, operational=operational)
        self._feed(moving, lambda r, g: r["state"] == "MOVING", ua.VariantType.Boolean)
        return node, params, operational, path

    async def _travel_axis(self, devices: Any, axis: str, axes: tuple[str, ...]) -> None:
        ua = self.ua
        _, folder = await self._device(devices, axis.capitalize(), AXIS_CATEGORY[axis])
        node, params, operational, path = await self._axis(folder, axis, axis_limits(self.cfg, axis).rated_speed_m_s)
        for ns, field, key, unit in ((self.robotics, "ActualPosition", "trolley_position_m", "m"),
                                     (self.robotics, "ActualSpeed", "trolley_velocity_m_s", "m/s"),
                                     (self.own, "TargetPosition", "target_m", "m"),
                                     (self.own, "SwingAngle", "swing_angle_rad", "rad")):
            var = await self._variable(params, ns, field, f"{path}.{field}", 0.0, ua.VariantType.Double, unit,
                                       operational=operational)
            self._feed(var, field_name(axis, key), ua.VariantType.Double)
        top_speed = axis_limits(self.cfg, axis).max_speed_m_s
        for field in ("SpeedLimitDirPlus", "SpeedLimitDirMinus"):
            var = await self._variable(params, self.cranes, field, f"{path}.{field}", top_speed, ua.VariantType.Double,
                                       "m/s", operational=operational)
            self._feed(var, lambda r, g: top_speed if g.speed_limit is None else min(top_speed, g.speed_limit),
                       ua.VariantType.Double)
        functions = await self._variable(params, self.cranes, "CraneAxisFunction", f"{path}.CraneAxisFunction",
                                         [RATED_SPEED, ANTISWAY, PRESET_DESTINATION], ua.VariantType.UInt16,
                                         operational=operational)
        self._feed(functions, lambda r, g: [RATED_SPEED, PRESET_DESTINATION] if r.get("mode") == "BYPASS_ON"
                   else [RATED_SPEED, ANTISWAY, PRESET_DESTINATION], ua.VariantType.UInt16)
        argument = ua.Argument(Name="TargetPosition", DataType=ua.NodeId(ua.ObjectIds.Double), ValueRank=-1,
                               Description=ua.LocalizedText("the axis's target, m"))
        await self._method(node, path, "MoveTo", f"move the {axis} to TargetPosition (m), with the anti-sway",
                           self._call(f"{axis} MoveTo", "move", lambda value: ("axis", axis, value)),
                           [argument])

    async def _hoist(self, devices: Any, axes: tuple[str, ...]) -> None:
        ua, cfg = self.ua, self.cfg
        _, folder = await self._device(devices, "Hoist", "HOIST")
        has_drive = cfg.hoist.drive != "none"
        node, params, operational, path = await self._axis(folder, "hoist", cfg.hoist.rated_speed_m_s)
        rope = cfg.crane.rope_length_m
        for ns, field, key in ((self.robotics, "ActualPosition", "rope_length_m"),
                               (self.own, "TargetPosition", "rope_target_m")):
            var = await self._variable(params, ns, field, f"{path}.{field}", rope, ua.VariantType.Double, "m",
                                       operational=operational)
            if has_drive:
                self._feed(var, key, ua.VariantType.Double)
        load = await node.add_object(ua.NodeId(f"{path}.ActualLoad", self.own), self._q(self.cranes, "ActualLoad"),
                                     self.load_type.nodeid)
        await self._variable(load, self.robotics, "Mass", f"{path}.ActualLoad.Mass", cfg.crane.payload_mass_kg,
                             ua.VariantType.Double, "kg")
        if not has_drive:
            return
        argument = ua.Argument(Name="RopeLength", DataType=ua.NodeId(ua.ObjectIds.Double), ValueRank=-1,
                               Description=ua.LocalizedText("the rope length to reach, m"))
        await self._method(node, path, "MoveTo", "pay the rope out or in to RopeLength (m)",
                           self._call("hoist MoveTo", "move", lambda value: ("hoist", value)), [argument])
