"""The CAN bus shell: open any python-can interface and move frames between it and asyncio.

Receiving never goes through python-can's Notifier, whose asyncio path loses exceptions raised by
`recv` (python-can issues #1865, #1912). Where the bus has a pollable file descriptor (socketcan) the
event loop reads it directly; a `virtual` bus (in-process, its peers in the same loop) is polled when
the consumer drains or waits, which keeps lockstep simulation free of thread hand-overs (its receive
times are then the poll times, at most one tick late); elsewhere (remote, …) a reader thread blocks in
`recv`. Either way received frames queue in `rx`, and a failure of `recv` is
kept in `error` for the next tick to turn into a FAULT, never a hang or a silent stop.
"""

from __future__ import annotations

import asyncio
import contextlib
import queue
import socket
import threading
import time
from collections import deque

import can
from can.interfaces.virtual import VirtualBus
from can.interfaces.virtual import channels_lock as virtual_channels_lock

from cranegw.config import BusConfig
from cranegw.io.clock import Clock, MonotonicClock

STANDARD_ID_MASK = 0x7FF


def parse_bus_spec(spec: str) -> tuple[str, str]:
    """`INTERFACE:CHANNEL` → (interface, channel), e.g. `remote:ws://127.0.0.1:54701/`."""
    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"--bus must be INTERFACE:CHANNEL (e.g. socketcan:can0, virtual:demo), got {spec!r}")
    if interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise ValueError(f"unknown python-can interface {interface!r} (known: {known})")
    return interface, channel


def open_bus(cfg: BusConfig, can_filters: list[dict] | None = None) -> can.BusABC:
    """A python-can bus per the config; kernel receive filters where the interface has them."""
    kwargs: dict = {"interface": cfg.interface, "channel": cfg.channel, "can_filters": can_filters}
    if cfg.interface == "virtual":
        kwargs["receive_own_messages"] = False
    elif cfg.interface not in ("socketcan", "remote"):
        kwargs["bitrate"] = cfg.bitrate  # socketcan's bit rate is the kernel's (systemd-networkd)
    try:
        bus = can.Bus(**kwargs)
    except (can.CanError, OSError, ValueError, ImportError) as exc:
        raise BusError(f"cannot open {cfg.interface}:{cfg.channel}: {exc}") from exc
    if cfg.interface == "remote":
        no_delay(bus)
    return bus


def id_filters(arbitration_ids: list[int]) -> list[dict[str, int | bool]]:
    """python-can `can_filters` passing exactly these 11-bit identifiers."""
    return [{"can_id": i, "can_mask": STANDARD_ID_MASK, "extended": False} for i in arbitration_ids]


def no_delay(bus: can.BusABC) -> None:
    """TCP_NODELAY on a python-can-remote connection: Nagle would hold small frames back for up to 40 ms."""
    bus.socket.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)


class OwnFrame(can.Message):
    """A frame this process builds and sends. A `virtual` bus hands each receiver a deep copy of every frame
    it sends, which `copy.deepcopy`'s general machinery makes a tenth of a lockstep tick's cost; a frame's
    only mutable part is its data, so the copy here is a plain `can.Message` with the data copied (its
    fields set as they are, without the constructor's checks of arguments that came from one)."""

    __slots__ = ()

    def __deepcopy__(self, memo: dict | None) -> can.Message:
        copy = _new_message(can.Message)
        copy.timestamp = self.timestamp
        copy.arbitration_id = self.arbitration_id
        copy.is_extended_id = self.is_extended_id
        copy.is_remote_frame = self.is_remote_frame
        copy.is_error_frame = self.is_error_frame
        copy.channel = self.channel
        copy.dlc = self.dlc
        copy.data = bytearray(self.data)
        copy.is_fd = self.is_fd
        copy.is_rx = self.is_rx
        copy.bitrate_switch = self.bitrate_switch
        copy.error_state_indicator = self.error_state_indicator
        return copy


_new_message = can.Message.__new__


class _Mailbox(queue.Queue):
    """A `virtual` bus's receive queue without the locks of `queue.Queue`: a deque's append and popleft are
    atomic, which is all a sender (any thread) and a polling receiver need. A blocking `get` polls."""

    def put(self, item: can.Message, block: bool = True, timeout: float | None = None) -> None:
        self.queue.append(item)

    def get(self, block: bool = True, timeout: float | None = None) -> can.Message:
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                return self.queue.popleft()
            except IndexError:
                if not block or (deadline is not None and time.monotonic() >= deadline):
                    raise queue.Empty from None
            time.sleep(MAILBOX_POLL_S)

    def qsize(self) -> int:
        return len(self.queue)

    def empty(self) -> bool:
        return not self.queue


MAILBOX_POLL_S = 0.0005   # a blocking receive on a `LocalBus` looks again this often (BusPort never blocks)


class LocalBus(VirtualBus):
    """A python-can `virtual` bus for peers in one process that poll it (`BusPort`): the same channels, frames
    and copies as `virtual` (a `virtual` bus on the same channel talks to it), with a lock-free receive queue
    (`_Mailbox`): a lockstep demo's frames then cost a copy and a deque's append and popleft."""

    def __init__(self, channel: str, receive_own_messages: bool = False):
        super().__init__(channel=channel, receive_own_messages=receive_own_messages)
        with virtual_channels_lock:
            index = self.channel.index(self.queue)
            self.queue = self.channel[index] = _Mailbox()


class BusError(RuntimeError):
    """The bus failed: opening, receiving or sending."""


class BusPort:
    """Frames in and out of one bus for an asyncio program.

    `rx` holds (receive time on `clock` in s, message): call `poll()` before reading it, and
    `await wait(timeout)` to wait for frames (lockstep ticking).
    """

    def __init__(self, bus: can.BusABC, loop: asyncio.AbstractEventLoop, clock: Clock | None = None):
        self.bus = bus
        self.loop = loop
        self.clock = (clock or MonotonicClock()).now
        self.rx: deque[tuple[float, can.Message]] = deque()
        self.error: BaseException | None = None
        self._arrived = asyncio.Event()
        self._thread: threading.Thread | None = None
        self._polled = isinstance(bus, VirtualBus)
        self._running = False
        self._fd: int | None = None

    def start(self) -> None:
        self._running = True
        fd = -1
        if self.bus.__class__.__name__ == "SocketcanBus":
            fd = self.bus.fileno()
        if fd >= 0:
            self._fd = fd
            self.loop.add_reader(fd, self._drain_fd)
        elif not self._polled:
            self._thread = threading.Thread(target=self._read_thread, name="can-rx", daemon=True)
            self._thread.start()

    def _notify(self) -> None:
        self._arrived.set()

    def poll(self) -> None:
        """Move frames a polled (virtual) bus holds into `rx`; the other kinds fill `rx` by themselves."""
        if not self._polled or self.error is not None:
            return
        waiting = self.bus.queue.qsize   # an empty `recv` costs an exception inside python-can: not asked for
        try:
            while waiting() and (msg := self.bus.recv(0.0)) is not None:
                self.rx.append((self.clock(), msg))
        except Exception as exc:  # any recv failure must reach the tick as a FAULT
            self.error = exc

    async def wait(self, timeout_s: float) -> None:
        """Return when frames may have arrived, or after `timeout_s` (the caller checks `rx` and loops)."""
        if self._polled:
            self.poll()
            if not self.rx:
                await asyncio.sleep(0)  # the peers of a virtual bus run in this loop: let them send
                self.poll()
            if not self.rx:
                # still nothing: the peer waits too (e.g. for a log writer thread), so sleep for real and
                # leave the GIL to the other threads instead of spinning
                await asyncio.sleep(min(timeout_s, 0.0005))
                self.poll()
            return
        if self.rx or self.error is not None:
            return
        self._arrived.clear()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._arrived.wait(), timeout_s)

    def _drain_fd(self) -> None:
        try:
            while (msg := self.bus.recv(0.0)) is not None:
                self.rx.append((self.clock(), msg))
        except Exception as exc:  # any recv failure must reach the tick as a FAULT
            self.error = exc
            self.loop.remove_reader(self._fd)
            self._fd = None
        self._notify()

    def _read_thread(self) -> None:
        while self._running:
            try:
                msg = self.bus.recv(0.05)
            except Exception as exc:  # any recv failure must reach the tick as a FAULT
                if self._running:
                    self.error = exc
                    self.loop.call_soon_threadsafe(self._notify)
                return
            if msg is not None:
                self.rx.append((self.clock(), msg))
                if not self._arrived.is_set():
                    self.loop.call_soon_threadsafe(self._notify)

    def send(self, arbitration_id: int, data: bytes) -> None:
        """Send now or raise BusError: never blocks (a full queue fails at once), never queues for later."""
        msg = OwnFrame(arbitration_id=arbitration_id, data=data, is_extended_id=False)
        try:
            self.bus.send(msg, timeout=0.0)
        except Exception as exc:  # ENOBUFS, buffer full, closed socket, lost hub connection, …
            raise BusError(f"send 0x{arbitration_id:03X} failed: {exc}") from exc

    def close(self) -> None:
        self._running = False
        if self._fd is not None:
            self.loop.remove_reader(self._fd)
            self._fd = None
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        with contextlib.suppress(Exception):  # shutting down a failed bus must not mask the failure reported
            self.bus.shutdown()
