"""The `cranegw-hub` server: a loopback CAN hub for separate processes on a kernel without CAN (python-can-remote).

python-can-remote's server leaves Nagle's algorithm on. With a few small CAN frames per period on one
TCP connection, Nagle holds every frame after the first until the peer's (delayed) ACK arrives, which
stalls frames by up to 40 ms: more than the drive watchdog. This runs the same server with TCP_NODELAY
on every connection. Clients opened by `cranegw.bus.open_bus` set it on their side too.
"""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

from can_remote.server import RemoteServer


class NoDelayServer(RemoteServer):
    def get_request(self) -> tuple[socket.socket, object]:
        conn, address = super().get_request()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return conn, address


def free_port() -> int:
    """A TCP port on loopback that nothing listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def running_hub(timeout_s: float = 20.0) -> Iterator[str]:
    """A hub in its own process on a free loopback port, for tests and benchmarks; yields its python-can
    channel (`ws://127.0.0.1:PORT/`, use with interface `remote`) once it accepts connections."""
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "cranegw.cli.hub", "--port", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + timeout_s
        while True:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"cranegw-hub on port {port} did not come up")
            time.sleep(0.05)
        yield f"ws://127.0.0.1:{port}/"
    finally:
        proc.terminate()
        proc.wait(10)


def serve(host: str, port: int, channel: str) -> None:
    """Serve the hub on `host`:`port` until SIGTERM or Ctrl-C. OSError if the address cannot be had (in use)."""
    server = NoDelayServer(host, port, bustype="virtual", channel=channel)
    signal.signal(signal.SIGTERM, lambda *_: threading.Thread(target=server.shutdown).start())
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
