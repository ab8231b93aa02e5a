"""This checkout against an earlier commit, side by side in one run: tick compute, lockstep demo, replay.

    .venv/bin/python -m bench.versions --base REV [--rounds 3] [--seconds 30]

The earlier commit is checked out into a temporary worktree with a venv of its own; each figure is
measured through what both versions share, the two versions alternating round by round so that both
see the same machine:
- tick compute p99 (wake-up to command sent): `cranegw run` in real time beside `sim-drive` on a
  `cranegw-hub`, moving 0 ↔ 0.6 m, from the daemon's own statistics (`cranegw status --json`);
- the gateway core's own work per period (receiving a period's frames and ticking), in process on the
  frame-by-frame rig (`CoreRig`), without a bus: the same work as the p99 above without the machine's
  noise;
- lockstep demo speed: crane seconds per wall second of `cranegw demo --json` (with its MCAP log);
- replay of one hour: the wall time of `cranegw replay --json` on a one-hour log written by the earlier
  commit's `bench.replay` (so the new code also shows that it reads an old log, and gives the same JSON).
Goal (issue 12): each within 10 % of the earlier commit, or better.
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line

ROOT = Path(__file__).resolve().parents[1]
DEMO_S = 15.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def prepare(rev: str, where: Path) -> Path:
    """A worktree of `rev` with its own venv (the project installed from it); returns its directory."""
    tree = where / "base"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), rev], check=True,
                   capture_output=True)
    subprocess.run([sys.executable, "-m", "venv", str(tree / ".venv")], check=True)
    subprocess.run([str(tree / ".venv/bin/pip"), "install", "-q", "-e", str(tree)], check=True, capture_output=True)
    return tree


def _cli(tree: Path, *args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([str(tree / ".venv/bin/cranegw"), *args], cwd=tree, capture_output=True, text=True,
                          timeout=timeout)


def demo_speed(tree: Path, work: Path) -> float:
    out = _cli(tree, "demo", "--json", "--duration", str(DEMO_S), "--log-dir", str(work / f"demo-{time.time_ns()}"))
    return DEMO_S / json.loads(out.stdout)["wall_s"]


def realtime_compute(tree: Path, work: Path, seconds: float) -> dict[str, float]:
    """p99 and max of compute and lateness (ms) of `cranegw run` over `seconds` of real time."""
    port = _free_port()
    bus = f"remote:ws://127.0.0.1:{port}/"
    sock = work / f"gw-{time.time_ns()}.sock"
    venv = tree / ".venv/bin"
    procs = [subprocess.Popen([str(venv / "cranegw-hub"), "--port", str(port)], cwd=tree,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        time.sleep(1.0)
        procs.append(subprocess.Popen([str(venv / "sim-drive"), "--bus", bus], cwd=tree,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        procs.append(subprocess.Popen([str(venv / "cranegw"), "run", "--bus", bus, "--socket", str(sock),
                                       "--log-dir", str(work / "rt-logs")], cwd=tree,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        deadline = time.monotonic() + 30
        while _cli(tree, "enable", "--socket", str(sock)).returncode != 0:
            if time.monotonic() > deadline:
                raise RuntimeError(f"{tree}: the daemon did not enable")
            time.sleep(0.2)
        end = time.monotonic() + seconds
        target = 0.6
        while time.monotonic() < end:
            if _cli(tree, "move", str(target), "--socket", str(sock)).returncode != 0:
                _cli(tree, "reset", "--socket", str(sock))
                _cli(tree, "enable", "--socket", str(sock))
            target = 0.6 - target
            time.sleep(min(5.0, max(0.0, end - time.monotonic())))
        stats = json.loads(_cli(tree, "status", "--json", "--socket", str(sock)).stdout)["tick_stats"]
        return {k: stats[k] for k in ("compute_p99_ms", "compute_max_ms", "lateness_p99_ms", "ticks")}
    finally:
        for proc in reversed(procs):
            proc.terminate()
            proc.wait(10)


_CORE = """
import statistics, time
try:
    from devtools.harness import CoreRig
except ImportError:
    from sim_drive.rig import CoreRig
rig = CoreRig()
gw = rig.gw
spent = [0.0]
clock = time.perf_counter
for name in ("on_frame", "tick"):
    def timed(*args, _f=getattr(gw, name), **kwargs):
        t0 = clock()
        result = _f(*args, **kwargs)
        spent[0] += clock() - t0
        return result
    setattr(gw, name, timed)
rig.run(0.05); rig.request("enable"); rig.request("move", 0.6)
rounds = []
for _ in range(9):
    spent[0] = 0.0
    rig.step(400)
    rounds.append(spent[0] / 400 * 1e6)
print(statistics.median(rounds))
"""


def core_work_us(tree: Path) -> float:
    """µs of `Gateway.on_frame` + `Gateway.tick` per period on the rig, mid-move."""
    out = subprocess.run([str(tree / ".venv/bin/python"), "-c", _CORE], cwd=tree, capture_output=True, text=True,
                         check=True, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})
    return float(out.stdout)


def replay_hour(tree: Path, log_dir: Path) -> tuple[float, dict]:
    t0 = time.perf_counter()
    out = _cli(tree, "replay", str(log_dir), "--json")
    took = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"{tree}: replay failed: {out.stderr.strip()}")
    return took, json.loads(out.stdout)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--base", required=True, metavar="REV", help="the earlier commit")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=30.0, help="real-time seconds per compute measurement")
    args = parser.parse_args(argv)
    base_rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.base], check=True,
                              capture_output=True, text=True).stdout.strip()
    head_rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base = prepare(args.base, work)
        try:
            hour = work / "hour"
            subprocess.run([str(base / ".venv/bin/python"), "-m", "bench.replay", "--keep", str(hour)], cwd=base,
                           check=True, capture_output=True)
            hour = hour / "bench-replay"
            trees = {"base": base, "head": ROOT}
            figures: dict[str, dict[str, list[float]]] = {name: {"compute_p99_ms": [], "lateness_p99_ms": [],
                                                                 "core_us": [], "demo_x": [], "replay_s": []}
                                                          for name in trees}
            summaries = {}
            for _ in range(args.rounds):
                for name, tree in trees.items():
                    rt = realtime_compute(tree, work, args.seconds)
                    figures[name]["compute_p99_ms"].append(rt["compute_p99_ms"])
                    figures[name]["lateness_p99_ms"].append(rt["lateness_p99_ms"])
                    figures[name]["core_us"].append(core_work_us(tree))
                    figures[name]["demo_x"].append(demo_speed(tree, work))
                    took, summaries[name] = replay_hour(tree, hour)
                    figures[name]["replay_s"].append(took)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], capture_output=True)
    median = {name: {key: statistics.median(values) for key, values in fig.items()} for name, fig in figures.items()}
    print(f"{head_rev} (this checkout) against {base_rev}, medians of {args.rounds} alternating rounds:\n")
    print("| figure | " + base_rev + " | " + head_rev + " | ratio | goal: within 10 % | rounds " + base_rev
          + " / " + head_rev + " |")
    print("|---|---|---|---|---|---|")
    for key, label, higher_is_better in (("compute_p99_ms", "tick compute p99 (ms), real time", False),
                                         ("lateness_p99_ms", "tick lateness p99 (ms), real time", None),
                                         ("core_us", "gateway core work per period (µs), in process", False),
                                         ("demo_x", "lockstep demo with its log (× real time)", True),
                                         ("replay_s", "`cranegw replay --json` of one hour (s)", False)):
        b, h = median["base"][key], median["head"][key]
        ratio = h / b
        ok = ratio >= 0.9 if higher_is_better else ratio <= 1.1
        goal = "—" if higher_is_better is None else ("met" if ok else "MISSED")
        spread = " / ".join(", ".join(f"{v:.3g}" for v in figures[name][key]) for name in trees)
        print(f"| {label} | {b:.3f} | {h:.3f} | {ratio:.2f} | {goal} | {spread} |")
    same = summaries["base"] == summaries["head"]
    print(f"\nThe one-hour log of {base_rev}, replayed by both: {'the same' if same else 'DIFFERENT'} JSON summary "
          f"({summaries['head']['ticks']} ticks, {len(summaries['head']['moves'])} moves).")
    print(command_line("bench.versions", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
