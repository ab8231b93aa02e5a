"""Cost of one planner + controller tick, and of a 15 s closed-loop `simulate`, per planner.

    .venv/bin/python -m bench.planner [--ticks N] [--repeats R]

A tick is `ControlLaw.tick` (velocity and swing-rate estimates, planner step, PD controller) fed with
the sensor values of a real 0.6 m move, timed one call at a time with perf_counter_ns and the garbage
collector frozen as in the daemon. Goals (issue 2): tick median ≤ 20 µs; simulate ≤ 0.5 s wall.
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

from bench import command_line
from bench.control_quality import MIN_TIME
from cranegw.analysis.simulation import simulate
from cranegw.config import PLANNERS, Config, load_config, with_overrides
from cranegw.core.law import ControlLaw
from cranegw.core.sensors import Measurement
from cranegw.core.tickstats import percentiles


def planner_config(kind: str) -> Config:
    """The built-in defaults with another planner; min-time plays config/min-time.yaml's trajectory."""
    return load_config(MIN_TIME) if kind == "min-time" else with_overrides(Config(), planner={"kind": kind})


def tick_cost(kind: str, ticks: int) -> dict[str, float]:
    cfg = planner_config(kind)
    trace = simulate(cfg, 0.6, ticks * cfg.daemon.period_s).trace.columns
    xs, ths = trace["trolley_position_m"], trace["swing_angle_rad"]
    law = ControlLaw(cfg)
    law.retarget((0.6,))
    period = cfg.daemon.period_s
    samples = []
    clock = time.perf_counter_ns
    gc.collect()
    gc.freeze()
    try:
        for k in range(len(xs)):
            t0 = clock()
            law.update(k * period, (Measurement(xs[k], ths[k], 0.0),))
            samples.append((clock() - t0) / 1e3)
    finally:
        gc.unfreeze()
    return percentiles(samples[100:])


def simulate_wall(kind: str, repeats: int) -> float:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        simulate(planner_config(kind), 0.6, 15.0)
        walls.append(time.perf_counter() - t0)
    return sorted(walls)[len(walls) // 2]


def run(ticks: int = 3000, repeats: int = 5) -> dict[str, dict[str, float]]:
    return {kind: {**{f"tick_{k}_us": v for k, v in tick_cost(kind, ticks).items()},
                   "simulate_15s_wall_s": simulate_wall(kind, repeats)} for kind in PLANNERS}


def markdown(results: dict[str, dict[str, float]]) -> str:
    lines = ["| planner | tick p50 (µs) | tick p99 (µs) | tick max (µs) | 15 s closed-loop simulate, median (s) |",
             "|---|---|---|---|---|"]
    for kind, r in results.items():
        lines.append(f"| {kind} | {r['tick_p50_us']:.1f} | {r['tick_p99_us']:.1f} | {r['tick_max_us']:.0f} | "
                     f"{r['simulate_15s_wall_s']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    results = run(args.ticks, args.repeats)
    print(markdown(results))
    worst = max(r["tick_p50_us"] for r in results.values())
    slowest = max(r["simulate_15s_wall_s"] for r in results.values())
    print(f"goal tick median ≤ 20 µs: worst planner {worst:.1f} µs → {'met' if worst <= 20 else 'MISSED'}")
    print(f"goal simulate 15 s ≤ 0.5 s: slowest planner {slowest:.3f} s → {'met' if slowest <= 0.5 else 'MISSED'}")
    print(command_line("bench.planner", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
