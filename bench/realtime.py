"""Real-time figures of `cranegw run`: tick lateness, compute time, CPU, at 5 ms and 1 ms, logging on and off.

    .venv/bin/python -m bench.realtime [--seconds 40] [--periods 0.005 0.001]

One run: a `cranegw-hub` on loopback; per period a `sim-drive` process and `cranegw run` processes
(timer ticks), the trolley moving 0 ↔ 0.6 m all the time. Logging on and off alternate in rounds so
that both see the same machine. Lateness (wake-up − deadline) and compute time (wake-up to command
sent, frame decode and encode included) come from the daemon's own statistics over the control
socket; CPU is the daemon process's user + system time over the wall time (% of one core).
Goals (issue 3): at 5 ms p99 lateness ≤ 0.2 ms, max ≤ 1 ms, no missed tick; compute p99 ≤ 100 µs;
CPU ≤ 15 % of one core; with logging, p99 lateness within +10 % of without.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line
from cranegw.control.client import ControlClient
from cranegw.io.hub import running_hub

ROOT = Path(__file__).resolve().parents[1]
ROUNDS = 2


def _request(path: Path, command: str, target: float | None = None) -> dict:
    with ControlClient(str(path), timeout_s=5.0) as client:
        return client.request(command, target)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if predicate():
                return True
        except OSError:
            pass
        time.sleep(0.05)
    return False


def measure(bus: str, config: Path, seconds: float, logging: bool, work: Path) -> dict:
    sock = work / f"gw-{time.monotonic_ns()}.sock"
    log_dir = str(work / "logs") if logging else ""
    daemon = subprocess.Popen([sys.executable, "-m", "cranegw", "run", "--config", str(config), "--bus", bus,
                               "--socket", str(sock), "--log-dir", log_dir], cwd=ROOT, stderr=subprocess.DEVNULL)
    try:
        # the drive may still report the previous round's end (a fault latched when its daemon stopped)
        if not _wait(lambda: _request(sock, "reset")["ok"] and _request(sock, "enable")["ok"], 20):
            raise RuntimeError(f"the daemon did not come up: {_request(sock, 'enable')}")
        before = _request(sock, "status")["tick_stats"]["ticks"]
        cpu0, wall0 = _cpu_s(daemon.pid), time.monotonic()
        target = 0.6
        next_move = wall0
        while time.monotonic() - wall0 < seconds:
            if time.monotonic() >= next_move:
                _request(sock, "move", target)
                target = 0.6 - target
                next_move += 8.0
            time.sleep(0.1)
        cpu = (_cpu_s(daemon.pid) - cpu0) / (time.monotonic() - wall0)
        status = _request(sock, "status")
    finally:
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(30)
    stats = status["tick_stats"]
    return {**stats, "cpu_percent": 100 * cpu, "ticks_measured": stats["ticks"] - before,
            "state": status.get("state"), "fault": status.get("fault")}


def run(seconds: float, periods: list[float]) -> dict[str, dict]:
    results: dict[str, dict] = {}
    with running_hub() as channel, tempfile.TemporaryDirectory() as tmp:
        bus = f"remote:{channel}"
        work = Path(tmp)
        for period in periods:
            config = work / f"p{period}.yaml"
            config.write_text(f"daemon:\n  period_s: {period}\n")
            drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--config", str(config), "--bus", bus],
                                     cwd=ROOT, stderr=subprocess.DEVNULL)
            try:
                for _ in range(ROUNDS):
                    for logging in (True, False):
                        key = f"{period * 1000:g} ms, logging {'on' if logging else 'off'}"
                        r = measure(bus, config, seconds / ROUNDS, logging, work)
                        results.setdefault(key, {"rounds": []})["rounds"].append(r)
            finally:
                drive.terminate()
                drive.wait(10)
    for r in results.values():
        rounds = r["rounds"]
        r["lateness_p50_ms"] = sorted(x["lateness_p50_ms"] for x in rounds)[len(rounds) // 2]
        r["lateness_p99_ms"] = max(x["lateness_p99_ms"] for x in rounds)
        r["lateness_max_ms"] = max(x["lateness_max_ms"] for x in rounds)
        r["compute_p50_ms"] = sorted(x["compute_p50_ms"] for x in rounds)[len(rounds) // 2]
        r["compute_p99_ms"] = max(x["compute_p99_ms"] for x in rounds)
        r["missed"] = sum(x["missed"] for x in rounds)
        r["ticks"] = sum(x["ticks_measured"] for x in rounds)
        r["cpu_percent"] = sum(x["cpu_percent"] for x in rounds) / len(rounds)
        r["faults"] = [x["fault"] for x in rounds if x["fault"]]
    return results


def markdown(results: dict[str, dict]) -> str:
    lines = ["| period, log | ticks | lateness p50 / p99 / max (ms) | missed | compute p50 / p99 (ms) | CPU (% core) |",
             "|---|---|---|---|---|---|"]
    for key, r in results.items():
        lines.append(f"| {key} | {r['ticks']} | {r['lateness_p50_ms']:.3f} / {r['lateness_p99_ms']:.3f} / "
                     f"{r['lateness_max_ms']:.3f} | {r['missed']} | {r['compute_p50_ms']:.3f} / "
                     f"{r['compute_p99_ms']:.3f} | {r['cpu_percent']:.1f} |")
    return "\n".join(lines) + "\n"


def goals(results: dict[str, dict]) -> list[str]:
    out = []
    five = results.get("5 ms, logging on")
    off = results.get("5 ms, logging off")
    if five:
        out.append(f"- 5 ms p99 lateness ≤ 0.2 ms: {five['lateness_p99_ms']:.3f} ms → "
                   f"{'met' if five['lateness_p99_ms'] <= 0.2 else 'MISSED'}")
        out.append(f"- 5 ms max lateness ≤ 1 ms: {five['lateness_max_ms']:.3f} ms → "
                   f"{'met' if five['lateness_max_ms'] <= 1.0 else 'MISSED'}")
        out.append(f"- no missed tick at 5 ms: {five['missed']} → {'met' if five['missed'] == 0 else 'MISSED'}")
        out.append(f"- compute p99 ≤ 0.1 ms: {five['compute_p99_ms']:.3f} ms → "
                   f"{'met' if five['compute_p99_ms'] <= 0.1 else 'MISSED'}")
        out.append(f"- CPU ≤ 15 % of a core at 5 ms: {five['cpu_percent']:.1f} % → "
                   f"{'met' if five['cpu_percent'] <= 15 else 'MISSED'}")
    if five and off:
        ratio = five["lateness_p99_ms"] / off["lateness_p99_ms"] if off["lateness_p99_ms"] else float("inf")
        out.append(f"- p99 lateness with logging within +10 % of without: ×{ratio:.2f} → "
                   f"{'met' if ratio <= 1.1 else 'MISSED'}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=40.0, help="measured time per configuration (40)")
    parser.add_argument("--periods", type=float, nargs="+", default=[0.005, 0.001])
    args = parser.parse_args(argv)
    results = run(args.seconds, args.periods)
    print(markdown(results))
    print("\n".join(goals(results)))
    print(command_line("bench.realtime", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
