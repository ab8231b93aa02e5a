"""Start-up of the installed `cranegw run`: from the process's start to its control socket, its first tick and
READY=1; and the modules `cranegw demo` imports before its first tick.

    .venv/bin/python -m bench.startup [--rounds 5] [--base TREE]

Per round a `sim-drive` is already running on a `cranegw-hub` (as on a crane: the drive is there before the
daemon), then `.venv/bin/cranegw run` (timer ticks, 5 ms, the MCAP log on) starts with `$NOTIFY_SOCKET`
pointing at a datagram socket of this benchmark. The times are from `Popen` to:
- the control socket answering `status`;
- the first tick (`tick_stats.ticks` ≥ 1 in that reply, polled every 2 ms);
- READY=1 on the notify socket (the gateway has the first frames of its inputs: it serves).
`--base TREE` also runs another checkout's `.venv/bin/cranegw` (with its own `sim-drive` and hub), the two
alternating round by round. Goal (issue 25): ready (socket up and first tick) ≤ 1 s after start.
The import check: what `cranegw demo` imports before its first tick (`cranegw.cli.main`, and the modules its
`demo` command imports before it runs: `cranegw.cli.demo`, `cranegw.analysis.plotting`), in a fresh
interpreter: matplotlib must not be among them (the plot is drawn after the run).
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line
from cranegw.control.client import ControlClient

ROOT = Path(__file__).resolve().parents[1]
GOAL_S = 1.0
# the demo draws its plot after the run: these it imports only then, or never
LATE_MODULES = ("matplotlib", "prometheus_client", "foxglove", "scipy")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _status(path: Path) -> dict | None:
    """The daemon's status reply, or None while its socket does not answer."""
    try:
        with ControlClient(str(path), timeout_s=1.0) as client:
            return client.request("status")
    except OSError:
        return None


class Rig:
    """A hub and a simulated drive of one checkout, kept running across rounds."""

    def __init__(self, tree: Path):
        self.tree = tree
        self.bin = tree / ".venv/bin"
        port = _free_port()
        self.bus = f"remote:ws://127.0.0.1:{port}/"
        self.procs = [subprocess.Popen([str(self.bin / "cranegw-hub"), "--port", str(port)], cwd=tree,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
        deadline = time.monotonic() + 20
        while True:
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            if time.monotonic() > deadline:
                raise RuntimeError(f"{tree}: cranegw-hub did not come up")
            time.sleep(0.05)
        self.procs.append(subprocess.Popen([str(self.bin / "sim-drive"), "--bus", self.bus], cwd=tree,
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        time.sleep(1.0)

    def close(self) -> None:
        for proc in reversed(self.procs):
            proc.terminate()
            proc.wait(10)

    def start_once(self, work: Path) -> dict[str, float]:
        """One start of `cranegw run`: seconds from Popen to socket, first tick and READY=1."""
        sock = work / f"gw-{time.monotonic_ns()}.sock"
        notify_path = work / f"notify-{time.monotonic_ns()}"
        notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        notify.bind(str(notify_path))
        notify.setblocking(False)
        env = {**os.environ, "NOTIFY_SOCKET": str(notify_path)}
        t0 = time.perf_counter()
        daemon = subprocess.Popen([str(self.bin / "cranegw"), "run", "--bus", self.bus, "--socket", str(sock),
                                   "--log-dir", str(work / "logs")], cwd=self.tree, env=env,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times: dict[str, float] = {}
        try:
            while len(times) < 3:
                now = time.perf_counter() - t0
                if now > 20:
                    raise RuntimeError(f"{self.tree}: the daemon did not start within 20 s ({times})")
                if daemon.poll() is not None:
                    raise RuntimeError(f"{self.tree}: the daemon exited {daemon.returncode} at start")
                try:
                    while True:
                        if b"READY=1" in notify.recv(4096) and "ready_s" not in times:
                            times["ready_s"] = time.perf_counter() - t0
                except BlockingIOError:
                    pass
                if "tick_s" not in times:
                    status = _status(sock)
                    if status is not None:
                        times.setdefault("socket_s", time.perf_counter() - t0)
                        if status["tick_stats"]["ticks"] >= 1:
                            times["tick_s"] = time.perf_counter() - t0
                time.sleep(0.002)
        finally:
            daemon.terminate()
            daemon.wait(30)
            notify.close()
            notify_path.unlink(missing_ok=True)
        return times


def demo_imports(tree: Path) -> tuple[float, list[str]]:
    """ms of the imports `cranegw demo` makes before its first tick, and the late modules among them."""
    code = ("import sys, time; t = time.perf_counter(); import cranegw.cli.main, cranegw.cli.demo, "
            "cranegw.analysis.plotting; "
            "print((time.perf_counter() - t) * 1000); print(' '.join(sorted(sys.modules)))")
    out = subprocess.run([str(tree / ".venv/bin/python"), "-c", code], cwd="/", capture_output=True, text=True,
                         check=True).stdout.splitlines()
    modules = out[1].split()
    late = sorted({m.split(".")[0] for m in modules if m.split(".")[0] in LATE_MODULES})
    return float(out[0]), late


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--base", type=Path, help="another checkout with its own .venv, run alternately")
    args = parser.parse_args(argv)
    trees = {"this checkout": ROOT}
    if args.base:
        trees = {f"base {args.base}": args.base.resolve(), **trees}
    results: dict[str, dict[str, list[float]]] = {name: {} for name in trees}
    imports: dict[str, list[float]] = {name: [] for name in trees}
    late: dict[str, list[str]] = {}
    rigs = {name: Rig(tree) for name, tree in trees.items()}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for _ in range(args.rounds):
                for name, rig in rigs.items():
                    for key, value in rig.start_once(Path(tmp)).items():
                        results[name].setdefault(key, []).append(value)
                    ms, late[name] = demo_imports(trees[name])
                    imports[name].append(ms)
    finally:
        for rig in rigs.values():
            rig.close()
    print(f"Medians of {args.rounds} alternating rounds (s from start; rounds in brackets):\n")
    print("| checkout | control socket up | first tick | READY=1 | `cranegw demo`'s imports before its first tick "
          "(ms) | of them imported late or never |")
    print("|---|---|---|---|---|---|")
    for name in trees:
        r = results[name]
        cells = [f"{statistics.median(r[k]):.3f} ({', '.join(f'{v:.2f}' for v in r[k])})"
                 for k in ("socket_s", "tick_s", "ready_s")]
        print(f"| {name} | {' | '.join(cells)} | {statistics.median(imports[name]):.0f} | "
              f"{', '.join(late[name]) or 'none'} |")
    mine = results["this checkout"]
    ready = max(statistics.median(mine["socket_s"]), statistics.median(mine["tick_s"]))
    print(f"\n- daemon ready (control socket up and first tick) ≤ {GOAL_S:g} s after start: {ready:.3f} s → "
          f"{'met' if ready <= GOAL_S else 'MISSED'}")
    print(f"- `cranegw demo` imports none of {', '.join(LATE_MODULES)} before its first tick: "
          f"{', '.join(late['this checkout']) or 'none imported'} → {'MISSED' if late['this checkout'] else 'met'}")
    print(command_line("bench.startup", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
