"""A one-hour lockstep run logged to MCAP: bytes per hour, and `cranegw replay --json` on it.

    .venv/bin/python -m bench.replay [--hours 1.0] [--keep DIR] [--base TREE] [--rounds 1]

The run: `bench.workload.BusyCrane` (the gateway core and the simulated drive core exchanging their
encoded frames in memory, one period per step, so that an hour of 5 ms ticks is generated in minutes;
a new random target every 10 s). Everything goes through the daemon's own MCAP hooks
(`DaemonLog`, its process writer): every tick, every frame in both directions, every event.

`--base TREE`: a checkout of an earlier commit with its own venv (`git worktree add --detach TREE REV`, then
`python3 -m venv TREE/.venv && TREE/.venv/bin/pip install -e TREE`), side by side in one run: the same hour
logged by its code, and `cranegw replay --json` of each log by each tree, the trees alternating round by
round (this tree reading the earlier log shows that an older log still replays, and to the same summary).
Goals (issues 4 and 25): ≤ 30 MB per hour; `cranegw replay --json` of the hour ≤ 10 s.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line, verdict
from bench.workload import BusyCrane
from cranegw.log.daemonlog import DaemonLog

ROOT = Path(__file__).resolve().parents[1]
GOAL_MB_H = 30.0
GOAL_REPLAY_S = 10.0
# the earlier tree writes its log with its own code: this script's run, in its own interpreter
_WRITE = ("import sys; from pathlib import Path; from bench.replay import run_logged; "
          "print(run_logged(Path(sys.argv[1]), float(sys.argv[2])))")


def run_logged(log_dir: Path, hours: float, writer: str = "process") -> int:
    """Write the run; returns the number of ticks."""
    crane = BusyCrane()
    log = DaemonLog(crane.rig.cfg, str(log_dir), writer=writer)
    log.attach(crane.rig)
    ticks = crane.ticks_in(hours)
    for _ in range(ticks):
        crane.step()
        while any(behind() for behind in crane.rig.backpressure):
            time.sleep(0.001)
    log.close()
    return ticks


def log_bytes(log_dir: Path) -> int:
    return sum(p.stat().st_size for p in log_dir.glob("*.mcap"))


def replay(tree: Path, log_dir: Path) -> tuple[float, dict]:
    """(wall s, summary) of `cranegw replay --json` of `log_dir` by the `cranegw` of `tree`."""
    t0 = time.perf_counter()
    out = subprocess.run([str(tree / ".venv/bin/cranegw"), "replay", str(log_dir), "--json"], cwd=tree,
                         capture_output=True, text=True, check=True).stdout
    summary = json.loads(out)
    summary.pop("loss", None)       # it names the files
    return time.perf_counter() - t0, summary


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--keep", metavar="DIR", help="write the log(s) here and keep them")
    parser.add_argument("--base", metavar="TREE", type=Path, help="an earlier checkout with its .venv, side by side")
    parser.add_argument("--rounds", type=int, default=1, help="replays of each log by each tree (median)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.keep or tmp)
        logs = {"this tree": work / "bench-replay"}
        t0 = time.perf_counter()
        ticks = run_logged(logs["this tree"], args.hours)
        print(f"{ticks} ticks ({args.hours:g} h at 5 ms) generated in {time.perf_counter() - t0:.1f} s")
        if args.base is not None:
            logs["base"] = work / "bench-replay-base"
            subprocess.run([str(args.base / ".venv/bin/python"), "-c", _WRITE, str(logs["base"]), str(args.hours)],
                           cwd=args.base, check=True, capture_output=True)
        trees = {"this tree": ROOT, **({"base": args.base.resolve()} if args.base else {})}
        times: dict[tuple[str, str], list[float]] = {}
        summaries: dict[tuple[str, str], dict] = {}
        for _ in range(args.rounds):
            for log_name, log_dir in logs.items():
                for tree_name, tree in trees.items():
                    if tree_name == "base" and log_name == "this tree":
                        continue            # an older reader is not asked to read a newer log
                    seconds, summaries[log_name, tree_name] = replay(tree, log_dir)
                    times.setdefault((log_name, tree_name), []).append(seconds)
        sizes = {name: log_bytes(log_dir) for name, log_dir in logs.items()}
    print()
    print("| log written by | MB per hour | B per tick | replayed by | `cranegw replay --json` s (rounds) |")
    print("|---|---|---|---|---|")
    for (log_name, tree_name), seconds in times.items():
        size = sizes[log_name]
        print(f"| {log_name} | {size / args.hours / 1e6:.1f} | {size / ticks:.1f} | {tree_name} | "
              f"{statistics.median(seconds):.2f} ({', '.join(f'{s:.2f}' for s in seconds)}) |")
    if "base" in logs:
        old = "the same" if summaries["base", "this tree"] == summaries["base", "base"] else "ANOTHER"
        own = "the same" if summaries["this tree", "this tree"] == summaries["base", "base"] else "another"
        print(f"\nThe base's log replayed by this tree gives {old} summary as by the base; this tree's own log "
              f"{own} as the base's (the same run).")
    per_hour = sizes["this tree"] / args.hours / 1e6
    replay_s = statistics.median(times["this tree", "this tree"]) / args.hours
    print()
    print(f"- ≤ {GOAL_MB_H:g} MB per hour: {per_hour:.1f} MB → {verdict(per_hour, GOAL_MB_H)}")
    scaled = "" if args.hours == 1 else f" (scaled from {args.hours:g} h, its start-up with it)"
    print(f"- replay of one hour ≤ {GOAL_REPLAY_S:g} s: {replay_s:.1f} s{scaled} → {verdict(replay_s, GOAL_REPLAY_S)}")
    if "base" in logs:
        base_mb = sizes["base"] / args.hours / 1e6
        base_s = statistics.median(times["base", "base"]) / args.hours
        print(f"  (base: {base_mb:.1f} MB per hour, ratio {per_hour / base_mb:.2f}; replay {base_s:.1f} s, ratio "
              f"{replay_s / base_s:.2f})")
    print(command_line("bench.replay", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
