"""Tick lateness of `cranegw run` with the live view and the metrics on, side by side with them off.

    .venv/bin/python -m bench.liveview [--seconds 40] [--rounds 2]

One run: a `cranegw-hub` on loopback, a `sim-drive` process, and `cranegw run` (5 ms timer ticks, the MCAP
log on, the trolley moving 0 ↔ 0.6 m) in three configurations, alternating round by round so that all see
the same machine: off; `--foxglove` with a WebSocket client subscribed to every channel, reading all it
gets; `--metrics` scraped every second. Lateness comes from the daemon's own statistics over the control
socket, CPU from /proc (the daemon process, % of one core).
Goal (issue 16): tick lateness p99 with the live view within +10 % of the figure with it off.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

from websockets.sync.client import connect

from bench import command_line
from bench.realtime import _cpu_s, _free_port, _request, _wait, alternate

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("off", "live view, a client subscribed to every channel", "metrics, scraped every second")


class _Viewer(threading.Thread):
    """A Foxglove WebSocket client subscribed to every advertised channel, counting what it receives."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.port, self.received, self._done = port, 0, threading.Event()

    def run(self) -> None:
        # close_timeout: frames still streaming in keep the closing handshake from ending before its timeout
        with connect(f"ws://127.0.0.1:{self.port}", subprotocols=["foxglove.sdk.v1"], open_timeout=20,
                     close_timeout=1) as ws:
            while (message := json.loads(ws.recv(timeout=20)))["op"] != "advertise":
                pass
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": i, "channelId": c["id"]} for i, c in enumerate(message["channels"])]}))
            while not self._done.is_set():
                try:
                    if isinstance(ws.recv(timeout=0.5), bytes):
                        self.received += 1
                except TimeoutError:
                    pass

    def stop(self) -> None:
        self._done.set()
        self.join(10)


def measure(bus: str, seconds: float, config: str, work: Path) -> dict:
    sock = work / f"gw-{time.monotonic_ns()}.sock"
    port = _free_port()
    extra = {"off": [], CONFIGS[1]: ["--foxglove", str(port)], CONFIGS[2]: ["--metrics", str(port)]}[config]
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--bus", bus, "--socket", str(sock),
                               "--log-dir", str(work / "logs"), *extra], cwd=ROOT, stderr=subprocess.DEVNULL)
    viewer = _Viewer(port) if config == CONFIGS[1] else None
    scrapes = 0
    try:
        if not _wait(lambda: _request(sock, "reset")["ok"] and _request(sock, "enable")["ok"], 20):
            raise RuntimeError(f"the daemon did not come up: {_request(sock, 'enable')}")
        if viewer is not None:
            viewer.start()
            time.sleep(1.0)
        before = _request(sock, "status")["tick_stats"]["ticks"]
        cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
        target, next_move, next_scrape = 0.6, wall0, wall0
        while time.monotonic() - wall0 < seconds:
            if time.monotonic() >= next_move:
                _request(sock, "move", target)
                target = 0.6 - target
                next_move += 8.0
            if config == CONFIGS[2] and time.monotonic() >= next_scrape:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=5).read()
                scrapes += 1
                next_scrape += 1.0
            time.sleep(0.1)
        cpu = (_cpu_s(daemon.pid) - cpu0) / (time.monotonic() - wall0)
        status = _request(sock, "status")
    finally:
        if viewer is not None:
            viewer.stop()
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(30)
    stats = status["tick_stats"]
    return {**stats, "cpu_percent": 100 * cpu, "ticks_measured": stats["ticks"] - before,
            "received": viewer.received if viewer else scrapes, "fault": status.get("fault")}


def run(seconds: float, rounds: int) -> dict[str, dict]:
    results = alternate(measure, CONFIGS, seconds, rounds)
    for r in results.values():
        r["received"] = sum(x["received"] for x in r["rounds"])
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="measured time per configuration (40)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds the configurations alternate in (2)")
    args = parser.parse_args(argv)
    results = run(args.seconds, args.rounds)
    print("| 5 ms, MCAP log on, and | ticks | lateness p50 / p99 / max (ms) | missed | CPU (% core) | "
          "messages received / scrapes |")
    print("|---|---|---|---|---|---|")
    for key, r in results.items():
        print(f"| {key} | {r['ticks']} | {r['lateness_p50_ms']:.3f} / {r['lateness_p99_ms']:.3f} / "
              f"{r['lateness_max_ms']:.3f} | {r['missed']} | {r['cpu_percent']:.1f} | {r['received']} |")
    for key, r in results.items():
        if r["faults"]:
            print(f"faults ({key}): {'; '.join(r['faults'])}")
    off = results["off"]["lateness_p99_ms"]
    print()
    for key in CONFIGS[1:]:
        ratio = results[key]["lateness_p99_ms"] / off if off else float("inf")
        print(f"- p99 lateness with {key.split(',')[0]} within +10 % of off: ×{ratio:.2f} → "
              f"{'met' if ratio <= 1.1 else 'MISSED'}")
    print(command_line("bench.liveview", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
