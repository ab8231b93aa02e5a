"""Cycles over no-go zones (issue 26): the combined trolley-and-hoist path against the naive sequence.

    .venv/bin/python -m bench.cycles

Lockstep, the gateway and the simulated drive frame by frame (`devtools.cycles`, `devtools.harness.CoreRig`):
every leg is the gateway's `move` (`Gateway.start_leg`), planned over the config's zones; a leg ends when its
phases are issued and the settle rule holds (`Gateway.leg_done`), then the crane dwells at the entry. A
four-entry cycle over the config's two obstacles, from the origin with the hook low (below both obstacles'
tops) and back to it, on:
- lab: config/hoist.yaml (one axis; zones fixture and rack);
- lab with a bridge: config/bridge-hoist.yaml (two axes; the same zones, each over part of the bridge's travel);
- industrial: config/industrial.yaml (two axes; zones machine-row and coil-stack across the bay).
The naive sequence visits the same entries with the same dwell, each in three moves to rest: lift fully (the
rope to hoist.rope_length_min_m), travel, lower fully. Measured on the simulated load (its point on the rope,
swing included: `cranegw.core.zones.load_point`): the residual swing at every entry (the largest swing magnitude
during its dwell, at least one swing period) and the smallest distance to any zone over the whole cycle, against
that zone's margin. Then 100 seeded random cycles (two random targets each, one to three random zones, every
other target just outside a zone's side) on the lab crane, as tests/test_zone_clearance.py runs them: every leg
planned or refused, and the ticks in which the simulated load was within a zone's margin counted.

Goals (issue 26): the cycle time at least 25 % shorter than the naive sequence's; residual swing < 0.5° at every
target; the load's smallest distance to any zone ≥ its margin; zero violations in the 100 random cycles. The
time and the swing are judged by `bench.verdict`; the clearance and the violations are safety goals: any
shortfall is MISSED.
"""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from bench import command_line, verdict
from cranegw.config import axis_names, load_config, with_overrides
from devtools.cycles import LoadWatch, RandomCycles, enabled_rig, random_cycles, run_leg

ROOT = Path(__file__).resolve().parents[1]
SHORTER_GOAL = 0.25          # the cycle at least this share shorter than the naive sequence
SWING_GOAL_DEG = 0.5
RANDOM_CYCLES = 100
RANDOM_SEED = 26             # tests/test_zone_clearance.py's


@dataclass(frozen=True)
class Crane:
    name: str
    config: str
    start_rope_m: float                                    # at the origin
    entries: tuple[tuple[tuple[float, ...], float], ...]   # (axis targets m, rope length m), the last the origin
    dwell_s: float


CRANES = (
    Crane("lab", "config/hoist.yaml", 1.4,
          (((1.6,), 1.4), ((0.8,), 1.35), ((1.6,), 1.2), ((0.0,), 1.4)), 3.0),
    Crane("lab with a bridge", "config/bridge-hoist.yaml", 1.4,
          (((1.6, 1.0), 1.4), ((0.8, 0.4), 1.35), ((1.6, 0.8), 1.2), ((0.0, 0.0), 1.4)), 3.0),
    Crane("industrial", "config/industrial.yaml", 18.0,
          (((20.0, 10.0), 18.0), ((10.0, 5.0), 17.0), ((20.0, 0.0), 16.0), ((0.0, 0.0), 18.0)), 10.0),
)


@dataclass(frozen=True)
class EntryRun:
    leg_s: float                 # from the end of the previous dwell to at rest here
    residual_deg: float          # the largest swing magnitude during the dwell
    crossed: tuple[str, ...]     # the zones the combined leg passes over (the naive: its travel's)


@dataclass(frozen=True)
class CycleRun:
    cycle_s: float
    entries: tuple[EntryRun, ...]
    spare_m: float               # the least (distance − margin) of the load to any zone
    closest: tuple[float, str, float]    # (distance m, zone, margin m) there
    violations: int
    cpu_s: float


def run_cycle(job: tuple[int, bool]) -> CycleRun:
    """One crane's cycle, combined (False) or naive (True)."""
    index, naive = job
    crane = CRANES[index]
    started = time.process_time()
    cfg = with_overrides(load_config(ROOT / crane.config), crane={"rope_length_m": crane.start_rope_m})
    names = axis_names(cfg)
    rig = enabled_rig(cfg)
    watch = LoadWatch(rig)
    position: tuple[float, ...] = (0.0,) * len(names)
    t0 = rig.t
    entries = []
    for number, (targets, rope) in enumerate(crane.entries, 1):
        watch.label = f"{crane.name}, {'naive' if naive else 'combined'}, entry {number}"
        leg_t0 = rig.t
        steps = [(position, cfg.hoist.rope_length_min_m), (targets, None), (targets, rope)] if naive \
            else [(targets, rope)]
        crossed: list[str] = []
        for axes, length in steps:
            request = {**dict(zip(names, axes, strict=True)), **({"hoist": length} if length is not None else {})}
            reply = run_leg(rig, request)
            if not reply["ok"]:
                raise RuntimeError(f"{watch.label}: {request} refused: {reply['error']}")
            crossed += reply["leg"]["zones_crossed"]
        arrived = rig.t
        swing = 0.0
        for _ in range(round(crane.dwell_s / rig.period)):
            rig.step()
            swing = max(swing, watch.swing_rad)
        entries.append(EntryRun(arrived - leg_t0, math.degrees(swing), tuple(crossed)))
        position = targets
    return CycleRun(rig.t - t0, tuple(entries), watch.smallest_spare_m, watch.closest, len(watch.violations),
                    time.process_time() - started)


def run_random(job: tuple[int, int]) -> tuple[RandomCycles, float]:
    first, last = job
    started = time.process_time()
    out = random_cycles(load_config(ROOT / "config" / "hoist.yaml"), range(first, last), RANDOM_SEED)
    return out, time.process_time() - started


# what the random cycles' refusals say, by a phrase of the planner's messages (cranegw.core.path.plan_leg)
REFUSAL_KINDS = (("puts the load inside zone", "a target within a zone's margin"),
                 ("passing over it needs", "no lift within the hoist's range clears a zone on the path"),
                 ("too close to lower", "a target too close beside a zone to lower the load there"),
                 ("limit", "a travel or hoist limit"))


def refusal_kind(message: str) -> str:
    return next((kind for phrase, kind in REFUSAL_KINDS if phrase in message), message[:80])


def _target(targets: tuple[float, ...], rope: float) -> str:
    return " × ".join(f"{x:g}" for x in targets) + f" m, rope {rope:g} m"


def main() -> int:
    started = time.perf_counter()
    workers = max(1, min(2, os.cpu_count() or 1))
    jobs = [(i, naive) for i in range(len(CRANES)) for naive in (False, True)]
    halves = [(0, RANDOM_CYCLES // 2), (RANDOM_CYCLES // 2, RANDOM_CYCLES)]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        random_parts = [pool.submit(run_random, half) for half in halves]
        runs = dict(zip(jobs, pool.map(run_cycle, jobs), strict=True))
        random_runs = [part.result() for part in random_parts]
    wall = time.perf_counter() - started
    print("Lockstep, the gateway and the simulated drive frame by frame; every leg the gateway's move over the "
          "config's zones, ended at rest by the settle rule, then the dwell. Naive: lift fully (the shortest rope), "
          "travel, lower fully, each to rest. Residual swing: the largest swing magnitude during the dwell.\n")
    print("| crane | entry | target | dwell (s) | combined: leg (s) | over | residual swing (°) | naive: leg (s) | "
          "residual swing (°) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for i, crane in enumerate(CRANES):
        combined, naive = runs[(i, False)], runs[(i, True)]
        for number, ((targets, rope), c, n) in enumerate(zip(crane.entries, combined.entries, naive.entries,
                                                               strict=True), 1):
            print(f"| {crane.name} | {number} | {_target(targets, rope)} | {crane.dwell_s:g} | {c.leg_s:.2f} | "
                  f"{', '.join(c.crossed) or '—'} | {c.residual_deg:.3f} | {n.leg_s:.2f} | {n.residual_deg:.3f} |")
    print("\n| crane | cycle, combined (s) | cycle, naive (s) | shorter by | ≥ 25 % shorter | largest residual swing "
          "(°) | < 0.5° | smallest distance to a zone (m) | ≥ its margin | naive's smallest distance (m) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for i, crane in enumerate(CRANES):
        combined, naive = runs[(i, False)], runs[(i, True)]
        shorter = 1.0 - combined.cycle_s / naive.cycle_s
        time_verdict = verdict(combined.cycle_s, (1.0 - SHORTER_GOAL) * naive.cycle_s)
        swing = max(e.residual_deg for e in combined.entries)
        distance, zone, margin = combined.closest
        clear = "met" if combined.spare_m >= 0.0 and combined.violations == 0 else \
            f"MISSED ({combined.violations} ticks within a margin)"
        print(f"| {crane.name} | {combined.cycle_s:.2f} | {naive.cycle_s:.2f} | {100 * shorter:.1f} % | "
              f"{time_verdict} | {swing:.3f} | {verdict(swing, SWING_GOAL_DEG)} | {distance:.3f} ({zone}, margin "
              f"{margin:g}) | {clear} | {naive.closest[0]:.3f} ({naive.closest[1]}) |")
    total = RandomCycles()
    for part, _ in random_runs:
        total.add(part)
    random_verdict = "met" if not total.violations and not total.unnamed else \
        f"MISSED ({len(total.violations)} ticks within a margin, {len(total.unnamed)} refusals naming no zone)"
    print(f"\n{total.cycles} random cycles on the lab crane (config/hoist.yaml, seed {RANDOM_SEED}, two targets "
          f"each): {total.planned} legs planned and run, {total.refused} refused (each naming its zone or limit: "
          f"{total.refused - len(total.unnamed)}), ticks with the load within a zone's margin: "
          f"{len(total.violations)} (goal 0) → {random_verdict}; the least distance to a zone less its margin "
          f"{total.smallest_spare_m * 1000:.1f} mm")
    kinds: dict[str, int] = {}
    for message in total.refusals:
        kinds[refusal_kind(message)] = kinds.get(refusal_kind(message), 0) + 1
    print("refused: " + "; ".join(f"{count} × {kind}" for kind, count in sorted(kinds.items(), key=lambda k: -k[1])))
    for line in total.violations[:3]:
        print(f"- {line}")
    cpu = sum(r.cpu_s for r in runs.values()) + sum(c for _, c in random_runs)
    print(f"\n{len(jobs)} cycles and {total.cycles} random ones in {wall:.0f} s on {workers} worker processes "
          f"({cpu:.0f} s of CPU).")
    print(command_line("bench.cycles"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
