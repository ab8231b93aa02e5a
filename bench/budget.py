"""The budget guard (issue 25): the quick budget figures of this checkout, each against its goal, in a minute or
two.

    .venv/bin/python -m bench.budget [--rounds 3] [--periods 1500]

CI runs this (.ci/run): every goal is printed met, missed within the 20 % margin, or MISSED (by more than
20 %: `bench.verdict`); a MISSED never fails CI, a crash does. The figures, each a median of `--rounds`:
- per-tick compute and lockstep speed, measured as `bench.tick_budget` measures them (its rigs and demos,
  here for this checkout alone): the CPU time of the daemon's per-tick work on the frame-by-frame rig,
  `--periods` ticks over a move, p50 ≤ 50 µs and p99 ≤ 200 µs for one axis on DBC, CANopen and two axes with
  the hoist beside it; crane seconds per wall second of the installed `cranegw demo --json` with its log:
  ≥ 30× one axis on DBC, ≥ 20× over CANopen, ≥ 15× two axes with the hoist;
- log size: the one-axis DBC demo's MCAP files per crane hour (its files over its 15 s of crane time):
  ≤ 30 MB per hour;
- start-up: `bench.startup`'s rig (a `sim-drive` on a `cranegw-hub` already running, then the installed
  `cranegw run`): the control socket answering and the first tick ≤ 1 s after start.
`python -m bench.tick_budget --base REV`, `bench.replay`, `bench.realtime` and `bench.startup --base` give the
same figures side by side with an earlier commit, with more rounds.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from bench import command_line, verdict
from bench.startup import GOAL_S, Rig
from bench.tick_budget import COMPUTE_GOAL_US, DEMO_S, DEMOS, RIGS, compute, demo_speed

ROOT = Path(__file__).resolve().parents[1]
GOAL_MB_H = 30.0
# the rigs of bench.tick_budget the guard measures: one axis on DBC (the goal), CANopen, two axes with the hoist
GUARDED_RIGS = [rig for rig in RIGS if rig[0] in ("one axis, DBC", "one axis, CANopen",
                                                  "two axes with the hoist, DBC")]


def _spread(values: list[float], digits: int = 0) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--periods", type=int, default=1500, help="rig ticks per compute measurement (5 ms each)")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    ticks: dict[str, list[dict[str, float]]] = {rig[0]: [] for rig in GUARDED_RIGS}
    speed: dict[str, list[float]] = {name: [] for name, _, _ in DEMOS}
    log_mb_h: list[float] = []
    ready: list[float] = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        rig = Rig(ROOT)
        try:
            for round_ in range(args.rounds):
                for guarded in GUARDED_RIGS:
                    ticks[guarded[0]].append(compute(ROOT, guarded, args.periods))
                for name, demo_args, _goal in DEMOS:
                    demo_dir = work / f"demo-{round_}-{len(speed[name])}-{name.replace(' ', '')}"
                    demo_dir.mkdir()
                    speed[name].append(demo_speed(ROOT, demo_args, demo_dir))
                    if not demo_args:
                        size = sum(p.stat().st_size for p in demo_dir.rglob("*.mcap"))
                        log_mb_h.append(size / DEMO_S * 3600 / 1e6)
                times = rig.start_once(work)
                ready.append(max(times["socket_s"], times["tick_s"]))
        finally:
            rig.close()
    print(f"This checkout, medians of {args.rounds} rounds (rounds in brackets); {time.perf_counter() - started:.0f} s "
          "in all.\n")
    print("| crane | per-tick compute p50 / p99 (µs CPU; the gateway's own part) | lockstep demo with its log (×) |")
    print("|---|---|---|")
    for name, _, _, _ in GUARDED_RIGS:
        r = ticks[name]
        fig = {k: statistics.median(x[k] for x in r) for k in ("p50", "p99", "own_p50", "own_p99")}
        x = f"{statistics.median(speed[name]):.1f} ({_spread(speed[name], 1)})" if name in speed else "—"
        print(f"| {name} | {fig['p50']:.0f} / {fig['p99']:.0f} ({_spread([v['p50'] for v in r])} / "
              f"{_spread([v['p99'] for v in r])}; own {fig['own_p50']:.0f} / {fig['own_p99']:.0f}) | {x} |")
    print()
    one = ticks["one axis, DBC"]
    for q in ("p50", "p99"):
        value = statistics.median(x[q] for x in one)
        print(f"- per-tick compute {q} ≤ {COMPUTE_GOAL_US[q]:g} µs (one axis, DBC): {value:.0f} µs → "
              f"{verdict(value, COMPUTE_GOAL_US[q])}")
    for name, _, goal in DEMOS:
        x = statistics.median(speed[name])
        print(f"- lockstep ≥ {goal:g}× ({name}, with its log): {x:.1f}× → {verdict(x, goal, higher_is_better=True)}")
    mb = statistics.median(log_mb_h)
    print(f"- log ≤ {GOAL_MB_H:g} MB per hour (one axis, DBC, full rate): {mb:.1f} MB/h ({_spread(log_mb_h, 1)}) → "
          f"{verdict(mb, GOAL_MB_H)}")
    up = statistics.median(ready)
    print(f"- daemon ready (control socket up and first tick) ≤ {GOAL_S:g} s after start: {up:.2f} s "
          f"({_spread(ready, 2)}) → {verdict(up, GOAL_S)}")
    print(command_line("bench.budget", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
