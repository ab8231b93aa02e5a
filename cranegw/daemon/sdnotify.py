"""Minimal sd_notify(3) client: tells systemd the daemon is ready, alive, stopping.

The protocol is one AF_UNIX datagram of newline-separated ``KEY=value`` lines sent to the path in
``$NOTIFY_SOCKET`` (a leading ``@`` means the Linux abstract namespace). Without ``$NOTIFY_SOCKET``
(not started by systemd, or ``Type=`` is not ``notify``) every call is a no-op returning False.

Sending never blocks and never raises: a full or vanished notification socket must not stall or
crash the control loop, so failures are reported as False and the caller carries on.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Mapping


def notify_address(environ: Mapping[str, str]) -> str | bytes | None:
    """The socket address from ``$NOTIFY_SOCKET``, or None when unset or not a valid address.

    A filesystem path must be absolute; ``@name`` becomes the abstract address ``b"\\0name"``.
    """
    value = environ.get("NOTIFY_SOCKET", "")
    if value.startswith("@") and len(value) > 1:
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    return None


def watchdog_timeout_s(environ: Mapping[str, str], pid: int) -> float | None:
    """The service watchdog timeout in seconds (``WatchdogSec=``), or None when no watchdog applies.

    Follows sd_watchdog_enabled(3): ``$WATCHDOG_USEC`` must be a positive integer, and when
    ``$WATCHDOG_PID`` is set it must name this process (``pid``), so that children inheriting the
    environment do not ping on the daemon's behalf. Ping at about half this timeout.
    """
    usec = environ.get("WATCHDOG_USEC", "")
    if not usec.isdigit() or int(usec) == 0:
        return None
    watchdog_pid = environ.get("WATCHDOG_PID")
    if watchdog_pid is not None and (not watchdog_pid.isdigit() or int(watchdog_pid) != pid):
        return None
    return int(usec) / 1e6


def notify(state: str, environ: Mapping[str, str] | None = None) -> bool:
    """Send ``state`` (``KEY=value`` lines) to systemd; True when the datagram was sent."""
    address = notify_address(os.environ if environ is None else environ)
    if address is None:
        return False
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
            sock.setblocking(False)
            sock.sendto(state.encode(), address)
    except OSError:
        return False
    return True


def ready(environ: Mapping[str, str] | None = None) -> bool:
    """Start-up is complete (``Type=notify`` services count as started from here)."""
    return notify("READY=1", environ)


def watchdog(environ: Mapping[str, str] | None = None) -> bool:
    """Keep-alive ping; systemd restarts the service when pings stop for ``WatchdogSec=``."""
    return notify("WATCHDOG=1", environ)


def stopping(environ: Mapping[str, str] | None = None) -> bool:
    """A controlled shutdown has begun."""
    return notify("STOPPING=1", environ)


def status(text: str, environ: Mapping[str, str] | None = None) -> bool:
    """One-line status shown by ``systemctl status``; newlines would start new assignments."""
    return notify("STATUS=" + " ".join(text.splitlines()), environ)
