"""The control socket's client: a blocking connection that sends one request line and reads one reply."""

from __future__ import annotations

import json
import os
import socket
from typing import Any

from cranegw.config import DaemonConfig
from cranegw.control.wire import encode_request

REPLY_TIMEOUT_S = 5.0       # a daemon that does not answer within this is treated as absent
MAX_REPLY_BYTES = 1 << 20


def default_socket(path: str | None = None) -> str:
    """`path`, else `$CRANEGW_SOCKET`, else daemon.socket's default (/run/cranegw/cranegw.sock)."""
    return path or os.environ.get("CRANEGW_SOCKET") or DaemonConfig().socket


class NoDaemon(ConnectionError):
    """Nothing answers on the control socket."""


class ControlClient:
    """A blocking connection to the daemon's control socket; `request` sends one line, reads one reply."""

    def __init__(self, path: str, timeout_s: float = REPLY_TIMEOUT_S):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(path)
        except PermissionError:
            self.sock.close()
            raise
        except OSError as exc:
            self.sock.close()
            raise NoDaemon(f"no daemon on {path}: {exc.strerror or exc}") from None
        self._buffer = b""

    def request(self, command: str, target: Any = None) -> dict[str, Any]:
        try:
            self.sock.sendall(encode_request(command, target))
            while b"\n" not in self._buffer:
                chunk = self.sock.recv(65536)
                if not chunk:
                    raise NoDaemon(f"the daemon on {self.path} closed the connection")
                self._buffer += chunk
                if len(self._buffer) > MAX_REPLY_BYTES:
                    raise NoDaemon(f"the daemon on {self.path} sent an overlong reply")
        except TimeoutError:
            raise NoDaemon(f"the daemon on {self.path} did not answer within {self.sock.gettimeout():g} s") from None
        except OSError as exc:
            raise NoDaemon(f"the daemon on {self.path}: {exc.strerror or exc}") from None
        line, self._buffer = self._buffer.split(b"\n", 1)
        try:
            reply = json.loads(line)
        except ValueError:
            raise NoDaemon(f"the daemon on {self.path} sent a malformed reply") from None
        if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
            raise NoDaemon(f"the daemon on {self.path} sent a malformed reply")
        return reply

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> ControlClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
