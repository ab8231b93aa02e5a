"""A one-hour lockstep run logged to MCAP: bytes per hour, and `cranegw replay --json` on it.

    .venv/bin/python -m bench.replay [--hours 1.0] [--keep DIR]

The run: `bench.workload.BusyCrane` (the gateway core and the simulated drive core exchanging their
encoded frames in memory, one period per step, so that an hour of 5 ms ticks is generated in minutes;
a new random target every 10 s). Everything goes through the daemon's own MCAP hooks
(`DaemonLog`, its process writer): every tick, every frame in both directions, every event.
Goals (issue 4): ≤ 30 MB per hour; `cranegw replay --json` on it within 15 s. With `--hours` below 1 (`python
-m bench` writes a quarter of an hour) both figures are scaled to the hour: size and replay time grow with the
log, and the replay's fixed start-up scaled too makes the figure a little worse, never better.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line
from bench.workload import BusyCrane
from cranegw.log.daemonlog import DaemonLog

ROOT = Path(__file__).resolve().parents[1]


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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--hours", type=float, default=1.0)
    parser.add_argument("--keep", metavar="DIR", help="write the log here and keep it")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = Path(args.keep or tmp) / "bench-replay"
        t0 = time.perf_counter()
        ticks = run_logged(log_dir, args.hours)
        generated = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in log_dir.glob("*.mcap"))
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-m", "cranegw", "replay", str(log_dir), "--json"], cwd=ROOT,
                             capture_output=True, text=True, check=True).stdout
        replay_s = time.perf_counter() - t0
    per_hour = size / args.hours / 1e6
    replay_hour_s = replay_s / args.hours   # replay is linear in the log: a part of an hour, scaled
    print(f"{ticks} ticks ({args.hours:g} h at 5 ms) generated in {generated:.1f} s; log {size / 1e6:.1f} MB "
          f"= {per_hour:.1f} MB per hour, {size / ticks:.1f} B per tick")
    print(f"cranegw replay --json: {replay_s:.1f} s ({len(out)} bytes of JSON)"
          + (f" = {replay_hour_s:.1f} s per hour of log" if args.hours != 1.0 else ""))
    print(f"- ≤ 30 MB per hour: {per_hour:.1f} MB → {'met' if per_hour <= 30 else 'MISSED'}")
    print(f"- replay of one hour within 15 s: {replay_hour_s:.1f} s → {'met' if replay_hour_s <= 15 else 'MISSED'}")
    print(command_line("bench.replay", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
