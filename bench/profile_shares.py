"""Shares of a sampled profile: each named function's inclusive share of the samples under a root function.

    .venv/bin/py-spy record -r 1000 -f raw -o demo.txt -- .venv/bin/cranegw demo --json --duration 30 --log-dir L
    .venv/bin/python -m bench.profile_shares demo.txt [--root BaseEventLoop.run_forever] [NAME ...]

py-spy (from PyPI: `.venv/bin/pip install py-spy`; not a dependency of the project) samples the running
program without slowing its calls (cProfile's cost per call falls hardest on the many small ones and inflates
them); its `raw` output is one line per distinct stack, `frame;frame;… count`, each frame `function
(file:line)`. A NAME is a function as py-spy names it (`Gateway.tick`, `CraneModel.advance`); without NAMEs
the rows of the lockstep demo's loop (`DEMO_ROWS`) are listed.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

from bench import command_line

# the lockstep demo's loop, by layer: what issue 25's profile tables show
DEMO_ROWS = (
    "GatewayDaemon._tick", "GatewayDaemon._drain", "Gateway.tick", "Gateway.on_frame", "ControlLaw.update",
    "DbcProtocol.receive", "FrameCodec.decode", "FrameCodec.encode", "tick_record", "DaemonLog.tick",
    "DaemonLog.frame", "DriveShell._run_lockstep", "DriveShell._send", "DriveShell._drain", "CraneModel.advance",
    "CraneModel3D.advance", "VirtualBus.send", "BusPort.poll", "lockstep_ticks",
)


def function_of(frame: str) -> str:
    return frame.split(" (", 1)[0]


def shares(path: Path, root: str) -> tuple[int, collections.Counter]:
    """(samples under `root`, samples per function that were under it: each stack counted once a function)."""
    total = 0
    inclusive: collections.Counter = collections.Counter()
    for line in path.read_text().splitlines():
        stack, _, count = line.rpartition(" ")
        names = [function_of(frame) for frame in stack.split(";")]
        if root not in names:
            continue
        n = int(count)
        total += n
        for name in set(names[names.index(root):]):
            inclusive[name] += n
    return total, inclusive


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("profile", type=Path, help="py-spy record -f raw output")
    parser.add_argument("names", nargs="*", help="functions to show (default: the demo loop's rows)")
    parser.add_argument("--root", default="BaseEventLoop.run_forever", help="the function whose samples are 100 %%")
    args = parser.parse_args(argv)
    total, inclusive = shares(args.profile, args.root)
    if not total:
        print(f"no sample under {args.root}")
        return 1
    print(f"{total} samples under {args.root}\n\n| function | share |\n|---|---|")
    for name in args.names or DEMO_ROWS:
        print(f"| `{name}` | {inclusive[name] / total * 100:.1f} % |")
    print(command_line("bench.profile_shares", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
