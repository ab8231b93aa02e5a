"""Tick lateness of `cranegw run` with the OPC UA server on, side by side with it off.

    .venv/bin/python -m bench.opcua [--seconds 40] [--rounds 2]

One run: a `cranegw-hub` on loopback, a `sim-drive` process, and `cranegw run` (5 ms timer ticks, the MCAP
log on, the trolley moving 0 ↔ 0.6 m) in two configurations, alternating round by round so that all see the
same machine: off; `--opcua` (at its default 10 Hz) with an asyncua client in a process of its own
subscribed to every variable of the crane at 100 ms and reading the trolley's position ten times a second.
Lateness comes from the daemon's own statistics over the control socket, CPU from /proc (% of one core: the
daemon's process, and the OPC UA server's child process apart), the snapshots the tick dropped because the
server's pipe was full from the status's `opcua` section.
Goal (issue 28): tick lateness p99 with the OPC UA server within +10 % of the figure with it off.
"""

from __future__ import annotations

import argparse
import asyncio
import signal
import subprocess
import sys
import time
from pathlib import Path

from bench import command_line, verdict
from bench.realtime import _cpu_s, _free_port, _request, _wait, alternate

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ("off", "OPC UA, a client subscribed to every variable")


async def _client(url: str, seconds: float) -> None:
    """Subscribe to every variable under the crane and poll the position, for `seconds`; print the counts."""
    from asyncua import Client, ua

    notifications = [0]

    class Handler:
        def datachange_notification(self, node: object, value: object, data: object) -> None:
            notifications[0] += 1

    async with Client(url, timeout=20) as client:
        device_set = await client.nodes.objects.get_child(
            [f"{(await client.get_namespace_array()).index('http://opcfoundation.org/UA/DI/')}:DeviceSet"])
        variables, todo = [], [device_set]
        while todo:
            node = todo.pop()
            for child in await node.get_children(refs=ua.ObjectIds.HierarchicalReferences):
                kind = await child.read_node_class()
                if kind == ua.NodeClass.Variable:
                    variables.append(child)
                elif kind == ua.NodeClass.Object:
                    todo.append(child)
        subscription = await client.create_subscription(100, Handler())
        await subscription.subscribe_data_change(variables)
        names = [(await v.read_browse_name()).Name for v in variables]
        position = variables[names.index("ActualPosition")]
        reads, end = 0, time.monotonic() + seconds
        while time.monotonic() < end:
            await position.read_value()
            reads += 1
            await asyncio.sleep(0.1)
        print(f"{len(variables)} {notifications[0]} {reads}", flush=True)


def measure(bus: str, seconds: float, config: str, work: Path) -> dict:
    sock = work / f"gw-{time.monotonic_ns()}.sock"
    port = _free_port()
    settings = work / "opcua.yaml"
    settings.write_text(f"daemon:\n  opcua_security_none: true\n  opcua_state_dir: {work / 'state'}\n")
    extra = [] if config == "off" else ["--opcua", f"127.0.0.1:{port}"]
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--config", str(settings), "--bus", bus,
                               "--socket", str(sock), "--log-dir", str(work / "logs"), *extra], cwd=ROOT,
                              stderr=subprocess.DEVNULL)
    client = None
    try:
        if not _wait(lambda: _request(sock, "reset")["ok"] and _request(sock, "enable")["ok"], 30):
            raise RuntimeError(f"the daemon did not come up: {_request(sock, 'enable')}")
        if config != "off":
            client = subprocess.Popen([sys.executable, "-m", "bench.opcua", "--client", f"opc.tcp://127.0.0.1:{port}/",
                                       "--seconds", str(seconds + 2)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
            time.sleep(2.0)     # connected and subscribed
        first = _request(sock, "status")
        before, server = first["tick_stats"]["ticks"], first.get("opcua", {}).get("pid")
        cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
        server0 = _cpu_s(server) if server else 0.0
        target, next_move = 0.6, wall0
        while time.monotonic() - wall0 < seconds:
            if time.monotonic() >= next_move:
                _request(sock, "move", target)
                target = 0.6 - target
                next_move += 8.0
            time.sleep(0.1)
        cpu = (_cpu_s(daemon.pid) - cpu0) / (time.monotonic() - wall0)
        server_cpu = (_cpu_s(server) - server0) / (time.monotonic() - wall0) if server else 0.0
        status = _request(sock, "status")
        counts = client.communicate(timeout=60)[0].split() if client is not None else ["0", "0", "0"]
    finally:
        if client is not None and client.poll() is None:
            client.kill()
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(30)
    if len(counts) != 3:
        raise RuntimeError("the OPC UA client did not report (no server, or it failed)")
    stats = status["tick_stats"]
    return {**stats, "cpu_percent": 100 * cpu, "server_cpu_percent": 100 * server_cpu,
            "dropped": status.get("opcua", {}).get("dropped", 0), "ticks_measured": stats["ticks"] - before,
            "variables": int(counts[0]), "notifications": int(counts[1]), "reads": int(counts[2]),
            "fault": status.get("fault")}


def run(seconds: float, rounds: int) -> dict[str, dict]:
    results = alternate(measure, CONFIGS, seconds, rounds)
    for r in results.values():
        rounds_ = r["rounds"]
        r["server_cpu_percent"] = sum(x["server_cpu_percent"] for x in rounds_) / len(rounds_)
        r["dropped"] = sum(x["dropped"] for x in rounds_)
        r["variables"] = max(x["variables"] for x in rounds_)
        for key in ("notifications", "reads"):
            r[key] = sum(x[key] for x in rounds_)
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="measured time per configuration (40)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds the configurations alternate in (2)")
    parser.add_argument("--client", metavar="URL", help=argparse.SUPPRESS)   # the subscribing client's process
    args = parser.parse_args(argv)
    if args.client:
        asyncio.run(_client(args.client, args.seconds))
        return 0
    results = run(args.seconds, args.rounds)
    print("| 5 ms, MCAP log on, and | ticks | lateness p50 / p99 / max (ms) | missed | CPU daemon / server (% core) | "
          "snapshots dropped | variables subscribed / notifications / reads |")
    print("|---|---|---|---|---|---|---|")
    for key, r in results.items():
        print(f"| {key} | {r['ticks']} | {r['lateness_p50_ms']:.3f} / {r['lateness_p99_ms']:.3f} / "
              f"{r['lateness_max_ms']:.3f} | {r['missed']} | {r['cpu_percent']:.1f} / {r['server_cpu_percent']:.1f} | "
              f"{r['dropped']} | "
              f"{r['variables']} / {r['notifications']} / {r['reads']} |")
    for key, r in results.items():
        if r["faults"]:
            print(f"faults ({key}): {'; '.join(r['faults'])}")
    off, on = results[CONFIGS[0]]["lateness_p99_ms"], results[CONFIGS[1]]["lateness_p99_ms"]
    print()
    print(f"- p99 lateness with the OPC UA server: {on:.3f} ms against {off:.3f} ms off (×{on / off:.2f}); "
          f"goal within +10 % ({1.1 * off:.3f} ms): {verdict(on, 1.1 * off)}")
    print(command_line("bench.opcua", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
