"""Tick lateness of a `cranegw run` process while another process floods its control socket.

    .venv/bin/python -m bench.control_socket [--rate 1000] [--rounds 3] [--seconds 3] [--connections 4]

The daemon runs alone on a `virtual` bus (timer ticks, DISABLED: the tick, the log and the socket are the
same as with a drive). Quiet and flood rounds alternate, so that the shared machine's own noise falls on
both alike; the lateness of each tick (wake-up − deadline) is read back from the daemon's MCAP log. The
flood mixes status requests, NaN targets, malformed JSON and targets outside the travel limits over
several connections; above 200 requests/s per connection the daemon answers "busy".
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

from cranegw.core.tickstats import percentiles
from cranegw.log.daemonlog import TICK_TOPIC
from cranegw.log.reader import read_messages

REQUESTS = [b'{"command": "status"}\n', b'{"command": "move", "target": NaN}\n', b'{"comm\n',
            b'{"command": "move", "target": 9}\n']


def flood(path: str, rate: float, seconds: float, connections: int, requests: list[bytes]) -> dict[str, int]:
    """Send `rate` requests/s for `seconds` over `connections` connections; count the replies by kind."""
    counts = {"sent": 0, "ok": 0, "busy": 0, "refused": 0}
    lock = threading.Lock()

    def read(sock: socket.socket) -> None:
        buffer = b""
        while chunk := sock.recv(65536):
            buffer += chunk
            *lines, buffer = buffer.split(b"\n")
            with lock:
                for line in lines:
                    reply = json.loads(line)
                    kind = "ok" if reply["ok"] else "busy" if reply["error"].startswith("busy") else "refused"
                    counts[kind] += 1

    socks = []
    for _ in range(connections):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        sock.connect(path)
        threading.Thread(target=read, args=(sock,), daemon=True).start()
        socks.append(sock)
    start = time.monotonic()
    sent = 0
    while (elapsed := time.monotonic() - start) < seconds:
        while sent < int(elapsed * rate):
            socks[sent % connections].sendall(requests[sent % len(requests)])
            sent += 1
        time.sleep(0.001)
    time.sleep(0.3)
    for sock in socks:
        sock.shutdown(socket.SHUT_WR)
    with lock:
        counts["sent"] = sent
        return dict(counts)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="flood requests per second (1000)")
    parser.add_argument("--rounds", type=int, default=3, help="quiet/flood round pairs (3)")
    parser.add_argument("--seconds", type=float, default=3.0, help="length of each round, s (3)")
    parser.add_argument("--connections", type=int, default=4, help="flood connections (4)")
    parser.add_argument("--status-only", action="store_true", help="flood with status requests only")
    parser.add_argument("--config", help="the daemon's config (e.g. with daemon.realtime_priority)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="cranegw-bench-") as tmp:
        sock_path, log_dir = Path(tmp) / "cranegw.sock", Path(tmp) / "logs"
        cranegw = str(Path(sys.executable).parent / "cranegw")
        daemon = subprocess.Popen([cranegw, "run", "--bus", f"virtual:bench-{uuid.uuid4().hex[:8]}", "--socket",
                                   str(sock_path), "--log-dir", str(log_dir),
                                   *(["--config", args.config] if args.config else [])], stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 30.0
        while not sock_path.exists():
            if time.monotonic() > deadline or daemon.poll() is not None:
                print("the daemon did not come up", file=sys.stderr)
                return 1
            time.sleep(0.05)
        time.sleep(1.0)
        windows: dict[str, list[tuple[int, int]]] = {"quiet": [], "flood": []}
        totals = {"sent": 0, "ok": 0, "busy": 0, "refused": 0}
        for _ in range(args.rounds):
            t0 = time.monotonic_ns()
            time.sleep(args.seconds)
            windows["quiet"].append((t0, time.monotonic_ns()))
            t0 = time.monotonic_ns()
            for key, value in flood(str(sock_path), args.rate, args.seconds, args.connections,
                                    REQUESTS[:1] if args.status_only else REQUESTS).items():
                totals[key] += value
            windows["flood"].append((t0, time.monotonic_ns()))
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(60)
        ticks = [m for _, _, m in read_messages(log_dir, topics=[TICK_TOPIC])]
    mix = "status" if args.status_only else "mixed"
    print(f"cranegw run (timer, {args.config or 'defaults'}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}); "
          f"flood {args.rate:g} req/s ({mix}) over {args.connections} connections: {totals}")
    for name, spans in windows.items():
        late = [t["lateness_s"] for t in ticks if any(a <= t["wake_ns"] < b for a, b in spans)]
        p = percentiles(late)
        over = sum(x > 0.001 for x in late)
        print(f"  {name:5s} {len(late):6d} ticks: lateness p50 {p['p50'] * 1e3:.3f} ms, p99 {p['p99'] * 1e3:.3f} ms, "
              f"max {p['max'] * 1e3:.3f} ms, > 1 ms: {over} ({over / max(1, len(late)):.2%})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
