"""Real-time figures of `cranegw run`: tick lateness, compute time, CPU, at 5 ms and 1 ms, logging on and off,
a live-view client connected, and the machine's own floor (a C `clock_nanosleep` loop) in the same run.

    .venv/bin/python -m bench.realtime [--seconds 20] [--periods 0.005 0.001] [--base TREE]

One run: a `cranegw-hub` on loopback; per period a `sim-drive` process and the installed `cranegw run`
(timer ticks), the trolley moving 0 ↔ 0.6 m all the time. The configurations (at 5 ms: log on, log off, log
on with a Foxglove client subscribed to every channel; at 1 ms: log on) alternate in rounds so that all see
the same machine. Lateness (wake-up − deadline) and compute time (wake-up to command sent, frame decode and
encode included) come from the daemon's own statistics over the control socket; CPU is the daemon process's
user + system time over the wall time (% of one core). During every round the C loop of bench/floor.c (built
here with `cc -O2`: a C compiler is needed, `apt-get install gcc`) sleeps to the same period's absolute
deadlines with `clock_nanosleep` and counts its own missed deadlines and lateness: what this machine allows
any process at that moment. `--base TREE` runs another checkout's installed `cranegw run` and `sim-drive`
too (its own `.venv`, its own hub), the two alternating round by round.
Goals: issue 3: at 5 ms p99 lateness ≤ 0.2 ms, max ≤ 1 ms, no missed tick; compute p99 ≤ 100 µs; with
logging, p99 lateness within +10 % of without. Issue 25: CPU at 5 ms with the log ≤ 8 % of a core; at 1 ms
no missed tick beyond the C floor's in the same rounds.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from bench import command_line
from cranegw.control.client import ControlClient
from cranegw.io.hub import running_hub

ROOT = Path(__file__).resolve().parents[1]
ROUNDS = 2
LIVE_VIEW = "live-view client"
CPU_GOAL_PERCENT = 8.0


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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def alternate(measure: Callable[[str, float, str, Path], dict], configs: Sequence[str], seconds: float,
              rounds: int) -> dict[str, dict]:
    """Each of `configs` `rounds` times in turn, `seconds / rounds` each, beside one simulated drive on a loopback
    hub, so that the machine's load falls on all alike: `measure(bus, seconds, config, work)` gives one round's
    tick statistics. Per configuration: its rounds, the median p50 and the worst p99 and max lateness, the missed
    ticks, the ticks measured, the mean CPU and the faults."""
    results: dict[str, dict] = {}
    with running_hub() as channel, tempfile.TemporaryDirectory() as tmp:
        bus = f"remote:{channel}"
        drive = subprocess.Popen([sys.executable, "-m", "sim_drive", "--bus", bus], cwd=ROOT,
                                 stderr=subprocess.DEVNULL)
        try:
            for _ in range(rounds):
                for config in configs:
                    results.setdefault(config, {"rounds": []})["rounds"].append(
                        measure(bus, seconds / rounds, config, Path(tmp)))
        finally:
            drive.terminate()
            drive.wait(10)
    for r in results.values():
        rounds_ = r["rounds"]
        r["lateness_p50_ms"] = sorted(x["lateness_p50_ms"] for x in rounds_)[len(rounds_) // 2]
        r["lateness_p99_ms"] = max(x["lateness_p99_ms"] for x in rounds_)
        r["lateness_max_ms"] = max(x["lateness_max_ms"] for x in rounds_)
        r["missed"] = sum(x["missed"] for x in rounds_)
        r["ticks"] = sum(x["ticks_measured"] for x in rounds_)
        r["cpu_percent"] = sum(x["cpu_percent"] for x in rounds_) / len(rounds_)
        r["faults"] = [x["fault"] for x in rounds_ if x["fault"]]
    return results


def _bin(tree: Path | None, name: str) -> str:
    """An installed entry point: of this interpreter's venv, or of another checkout's `.venv`."""
    return str((tree / ".venv/bin" if tree is not None else Path(sys.executable).parent) / name)


def build_floor(work: Path) -> Path:
    """bench/floor.c compiled into `work`; RuntimeError naming what to install where there is no compiler."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise RuntimeError("no C compiler for the clock_nanosleep floor (bench/floor.c): apt-get install gcc")
    binary = work / "floor"
    subprocess.run([cc, "-O2", "-o", str(binary), str(ROOT / "bench" / "floor.c")], check=True)
    return binary


def measure(bus: str, config: Path, seconds: float, logging: bool, work: Path, tree: Path | None = None,
            live_view: bool = False, floor: Path | None = None, period_s: float = 0.005) -> dict:
    """One round of the installed `cranegw run` of `tree` (None: this checkout) for `seconds`; with `floor`,
    the C loop at `period_s` over the same seconds."""
    sock = work / f"gw-{time.monotonic_ns()}.sock"
    log_dir = str(work / "logs") if logging else ""
    port = _free_port()
    extra = ["--foxglove", str(port)] if live_view else []
    daemon = subprocess.Popen([_bin(tree, "cranegw"), "run", "--config", str(config), "--bus", bus,
                               "--socket", str(sock), "--log-dir", log_dir, *extra], cwd=tree or ROOT,
                              stderr=subprocess.DEVNULL)
    viewer = None
    c_loop = None
    try:
        # the drive may still report the previous round's end (a fault latched when its daemon stopped)
        if not _wait(lambda: _request(sock, "reset")["ok"] and _request(sock, "enable")["ok"], 20):
            raise RuntimeError(f"the daemon did not come up: {_request(sock, 'enable')}")
        if live_view:
            from bench.liveview import _Viewer

            viewer = _Viewer(port)
            viewer.start()
            time.sleep(1.0)
        before = _request(sock, "status")["tick_stats"]["ticks"]
        if floor is not None:
            c_loop = subprocess.Popen([str(floor), str(round(period_s * 1e9)), str(seconds)], stdout=subprocess.PIPE,
                                      text=True)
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
        floor_stats = json.loads(c_loop.communicate(timeout=30)[0]) if c_loop is not None else None
    finally:
        if viewer is not None:
            viewer.stop()
        if c_loop is not None and c_loop.poll() is None:
            c_loop.kill()
            c_loop.wait()
        daemon.send_signal(signal.SIGTERM)
        daemon.wait(30)
    stats = status["tick_stats"]
    return {**stats, "cpu_percent": 100 * cpu, "ticks_measured": stats["ticks"] - before,
            "state": status.get("state"), "fault": status.get("fault"), "floor": floor_stats,
            "received": viewer.received if viewer is not None else None}


def _summary(rounds: list[dict]) -> dict:
    r: dict = {"rounds": rounds}
    r["lateness_p50_ms"] = statistics.median(x["lateness_p50_ms"] for x in rounds)
    r["lateness_p99_ms"] = max(x["lateness_p99_ms"] for x in rounds)
    r["lateness_max_ms"] = max(x["lateness_max_ms"] for x in rounds)
    r["compute_p50_ms"] = statistics.median(x["compute_p50_ms"] for x in rounds)
    r["compute_p99_ms"] = max(x["compute_p99_ms"] for x in rounds)
    r["missed"] = sum(x["missed"] for x in rounds)
    r["ticks"] = sum(x["ticks_measured"] for x in rounds)
    r["cpu_percent"] = statistics.median(x["cpu_percent"] for x in rounds)
    r["cpu_rounds"] = [x["cpu_percent"] for x in rounds]
    r["faults"] = [x["fault"] for x in rounds if x["fault"]]
    floors = [x["floor"] for x in rounds if x["floor"]]
    if floors:
        r["floor"] = {"ticks": sum(f["ticks"] for f in floors), "missed": sum(f["missed"] for f in floors),
                      "lateness_p99_ms": max(f["lateness_p99_ms"] for f in floors),
                      "lateness_max_ms": max(f["lateness_max_ms"] for f in floors)}
    return r


def run(seconds: float, periods: list[float], base: Path | None = None, rounds: int = ROUNDS,
        live_view: bool = True) -> dict[str, dict[str, dict]]:
    """{checkout: {configuration: summary}}; the checkouts and configurations alternate round by round."""
    trees: dict[str, Path | None] = {"this checkout": None} if base is None else {"base": base, "this checkout": None}
    raw: dict[str, dict[str, list[dict]]] = {name: {} for name in trees}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        floor = build_floor(work)
        hubs = {}
        try:
            for name, tree in trees.items():
                port = _free_port()
                hubs[name] = (f"remote:ws://127.0.0.1:{port}/",
                              subprocess.Popen([_bin(tree, "cranegw-hub"), "--port", str(port)],
                                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
                if not _wait(lambda p=port: socket.create_connection(("127.0.0.1", p), 1).close() is None, 20):
                    raise RuntimeError(f"cranegw-hub of {name} did not come up")
            for period in periods:
                config = work / f"p{period}.yaml"
                config.write_text(f"daemon:\n  period_s: {period}\n")
                configs = [(True, False), (False, False)] + ([(True, True)] if live_view else [])
                if period != 0.005:
                    configs = [(True, False)]
                drives = [subprocess.Popen([_bin(tree, "sim-drive"), "--config", str(config), "--bus", hubs[name][0]],
                                           cwd=tree or ROOT, stderr=subprocess.DEVNULL)
                          for name, tree in trees.items()]
                try:
                    for _ in range(rounds):
                        for logging, live in configs:
                            for name, tree in trees.items():
                                key = (f"{period * 1000:g} ms, logging {'on' if logging else 'off'}"
                                       + (f", {LIVE_VIEW}" if live else ""))
                                raw[name].setdefault(key, []).append(
                                    measure(hubs[name][0], config, seconds / rounds, logging, work, tree, live, floor,
                                            period))
                finally:
                    for drive in drives:
                        drive.terminate()
                        drive.wait(10)
        finally:
            for _, hub in hubs.values():
                hub.terminate()
                hub.wait(10)
    return {name: {key: _summary(r) for key, r in configs_.items()} for name, configs_ in raw.items()}


def markdown(results: dict[str, dict]) -> str:
    lines = ["| period, log | ticks | lateness p50 / p99 / max (ms) | missed | compute p50 / p99 (ms) | "
             "CPU (% core), median (rounds) | C floor: missed / ticks, lateness p99 / max (ms) |",
             "|---|---|---|---|---|---|---|"]
    for key, r in results.items():
        f = r.get("floor")
        floor = (f"{f['missed']} / {f['ticks']}, {f['lateness_p99_ms']:.3f} / {f['lateness_max_ms']:.3f}" if f
                 else "—")
        lines.append(f"| {key} | {r['ticks']} | {r['lateness_p50_ms']:.3f} / {r['lateness_p99_ms']:.3f} / "
                     f"{r['lateness_max_ms']:.3f} | {r['missed']} | {r['compute_p50_ms']:.3f} / "
                     f"{r['compute_p99_ms']:.3f} | {r['cpu_percent']:.1f} "
                     f"({', '.join(f'{c:.1f}' for c in r['cpu_rounds'])}) | {floor} |")
    return "\n".join(lines) + "\n"


def goals(results: dict[str, dict]) -> list[str]:
    out = []
    five = results.get("5 ms, logging on")
    off = results.get("5 ms, logging off")
    live = results.get(f"5 ms, logging on, {LIVE_VIEW}")
    one = results.get("1 ms, logging on")
    if five:
        out.append(f"- 5 ms p99 lateness ≤ 0.2 ms: {five['lateness_p99_ms']:.3f} ms → "
                   f"{'met' if five['lateness_p99_ms'] <= 0.2 else 'MISSED'}")
        out.append(f"- 5 ms max lateness ≤ 1 ms: {five['lateness_max_ms']:.3f} ms → "
                   f"{'met' if five['lateness_max_ms'] <= 1.0 else 'MISSED'}")
        out.append(f"- no missed tick at 5 ms: {five['missed']} → {'met' if five['missed'] == 0 else 'MISSED'}")
        out.append(f"- compute p99 ≤ 0.1 ms: {five['compute_p99_ms']:.3f} ms → "
                   f"{'met' if five['compute_p99_ms'] <= 0.1 else 'MISSED'}")
        out.append(f"- CPU ≤ {CPU_GOAL_PERCENT:g} % of a core at 5 ms with the log (issue 25; issue 3's was 15 %): "
                   f"{five['cpu_percent']:.1f} % → {'met' if five['cpu_percent'] <= CPU_GOAL_PERCENT else 'MISSED'}")
    if live:
        out.append(f"- the same with a live-view client subscribed to every channel (no goal of its own): "
                   f"{live['cpu_percent']:.1f} %")
    if five and off:
        ratio = five["lateness_p99_ms"] / off["lateness_p99_ms"] if off["lateness_p99_ms"] else float("inf")
        out.append(f"- p99 lateness with logging within +10 % of without: ×{ratio:.2f} → "
                   f"{'met' if ratio <= 1.1 else 'MISSED'}")
    if one and one.get("floor"):
        f = one["floor"]
        out.append(f"- 1 ms: no missed tick beyond the C clock_nanosleep floor of the same rounds (issue 25): "
                   f"{one['missed']} of {one['ticks']} against the floor's {f['missed']} of {f['ticks']} "
                   f"(lateness p99 {one['lateness_p99_ms']:.3f} against {f['lateness_p99_ms']:.3f} ms) → "
                   f"{'met' if one['missed'] <= f['missed'] else 'MISSED'}")
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0,
                        help="measured time per configuration and checkout, over the rounds (20)")
    parser.add_argument("--periods", type=float, nargs="+", default=[0.005, 0.001])
    parser.add_argument("--rounds", type=int, default=ROUNDS, help=f"rounds the configurations alternate in ({ROUNDS})")
    parser.add_argument("--base", type=Path, help="another checkout with its own .venv, side by side")
    parser.add_argument("--no-live-view", action="store_true", help="leave out the live-view configuration")
    args = parser.parse_args(argv)
    results = run(args.seconds, args.periods, args.base.resolve() if args.base else None, args.rounds,
                  not args.no_live_view)
    for name, configs in results.items():
        if len(results) > 1:
            print(f"### {name}{f' ({args.base})' if name == 'base' else ''}\n")
        print(markdown(configs))
        print("\n".join(goals(configs)) + "\n")
    if len(results) > 1:
        print("Side by side (this checkout / base, medians of the rounds; CPU from /proc):\n")
        print("| configuration | CPU % base | CPU % this | ratio | missed base / this | "
              "lateness p99 base / this (ms) |")
        print("|---|---|---|---|---|---|")
        for key, mine in results["this checkout"].items():
            b = results["base"][key]
            print(f"| {key} | {b['cpu_percent']:.1f} | {mine['cpu_percent']:.1f} | "
                  f"{mine['cpu_percent'] / b['cpu_percent']:.2f} | {b['missed']} / {mine['missed']} | "
                  f"{b['lateness_p99_ms']:.3f} / {mine['lateness_p99_ms']:.3f} |")
        print()
    print(command_line("bench.realtime", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
