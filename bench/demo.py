"""Speed of the lockstep demo: 15 s of the paper's move (daemon + simulated drive on a `virtual` bus).

    .venv/bin/python -m bench.demo [--repeats 5]

`cranegw demo`'s own run (`cranegw.demo.run_demo`), without and with its MCAP log; the wall time is
`run_demo`'s own: from the start of the loop to the log file closed (the writer's start-up is outside
it). Goal (issue 3): ≥ 20× real time.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile

from bench import command_line
from cranegw.cli.demo import run_demo
from cranegw.config import Config

DURATION_S = 15.0


def speed(log: bool, repeats: int) -> float:
    """Median crane seconds per wall second over `repeats` demos."""
    walls = []
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as tmp:
            result = asyncio.run(run_demo(Config(), duration_s=DURATION_S, log_dir=tmp if log else None))
        walls.append(result.wall_s)
    return DURATION_S / statistics.median(walls)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    without, with_log = speed(False, args.repeats), speed(True, args.repeats)
    print(f"lockstep demo, {DURATION_S:g} s of crane time, median of {args.repeats}: {without:.1f}× real time "
          f"without the log, {with_log:.1f}× with it (process writer)")
    print(f"- ≥ 20× real time (as `cranegw demo` runs, with its log): {with_log:.1f}× → "
          f"{'met' if with_log >= 20 else 'MISSED'}")
    print(command_line("bench.demo", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
