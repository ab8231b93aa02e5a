"""Hoisting while travelling (issue 15): every planner given the rope, against itself held at the start length.

    .venv/bin/python -m bench.hoist

Closed loop (a PD controller per axis driving the crane model with a hoist drive in velocity mode, through
the simulated sensors). Each planner runs twice on the same move: hoist-aware (it is given the rope l(t),
with l̇ and l̈) and constant-l (it believes the start length throughout: `simulate(..., planner_rope=False)`).
The cranes:
- lab: config/hoist.yaml, the paper's crane and gains with the built-in law and a 0.3–1.5 m rope; with two
  axes the bridge of config/two-axis.yaml; 20 s per run;
- industrial: config/industrial.yaml, 5 t on a 2–20 m rope, a 20 m travel; with one axis the trolley
  alone (its bridge entry dropped); 60 s per run.
The start length is crane.rope_length_m (and sim.rope_length_m) of each scenario. Residual swing: the
largest swing magnitude over the last 3 s or over the last swing period of the final rope, whichever is
longer (8.5 s at 18 m; the project's metric takes 3 s). ts: the project's settle rule (planner.settle_*).
Goal (issue 15), per scenario and planner: the hoist-aware residual swing below 0.5° and at most the
constant-l one; "at most" is taken within one count of the swing-angle sensor (sim.sensors
.angle_resolution_deg, 0.01°), below which two swings cannot be told apart. A run that raises or diverges
is reported in its row. The runs go to two worker processes (fewer on one core); the kinematic figures of
the positioning argument are in docs/HOISTING.md.
"""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench import command_line
from cranegw.analysis.simulation import SimulationResult, simulate
from cranegw.config import Config, config_from_mapping, config_to_mapping, load_config
from cranegw.core.metrics import RESIDUAL_WINDOW_S, format_value

ROOT = Path(__file__).resolve().parents[1]
LAB = ROOT / "config" / "hoist.yaml"
LAB_BRIDGE = ROOT / "config" / "two-axis.yaml"
INDUSTRIAL = ROOT / "config" / "industrial.yaml"
PLANNERS = ("sun-fang", "sun-fang-measured", "zv", "zvd")
RESIDUAL_GOAL_DEG = 0.5


@dataclass(frozen=True)
class Scenario:
    name: str
    crane: str                      # "lab" or "industrial"
    targets: tuple[float, ...]      # m, one per axis
    start_m: float                  # rope length at start
    hoist: tuple[float, ...]        # rope target(s), m
    duration_s: float


def _scenarios() -> list[Scenario]:
    out = []
    for targets in ((0.6,), (0.6, 0.4)):
        where = f"{len(targets)} ax{'is' if len(targets) == 1 else 'es'}"
        travel = " × ".join(f"{x:g}" for x in targets)
        out += [Scenario(f"lab, {where}: lift 1.2 → 0.4 m, travel {travel} m", "lab", targets, 1.2, (0.4,), 20.0),
                Scenario(f"lab, {where}: lower 0.4 → 1.2 m, travel {travel} m", "lab", targets, 0.4, (1.2,), 20.0),
                Scenario(f"lab, {where}: lift 1.2 → 0.4 m, travel {travel} m, lower → 1.2 m", "lab", targets, 1.2,
                         (0.4, 1.2), 20.0)]
    for targets in ((20.0,), (20.0, 10.0)):
        where = f"{len(targets)} ax{'is' if len(targets) == 1 else 'es'}"
        travel = " × ".join(f"{x:g}" for x in targets)
        out += [Scenario(f"industrial, {where}: lift 18 → 4 m, travel {travel} m", "industrial", targets, 18.0,
                         (4.0,), 60.0),
                Scenario(f"industrial, {where}: lower 4 → 18 m, travel {travel} m", "industrial", targets, 4.0,
                         (18.0,), 60.0)]
    return out


SCENARIOS = _scenarios()


def scenario_config(scenario: Scenario, planner: str) -> Config:
    """The scenario's crane with its axes, start rope length and planner."""
    base = load_config(LAB if scenario.crane == "lab" else INDUSTRIAL)
    data = config_to_mapping(base)
    if len(scenario.targets) == 1:
        data["axes"] = {}
    elif scenario.crane == "lab":
        data["axes"] = {"trolley": {}, "bridge": config_to_mapping(load_config(LAB_BRIDGE))["axes"]["bridge"]}
    data["crane"]["rope_length_m"] = scenario.start_m
    data["sim"]["rope_length_m"] = scenario.start_m
    data["planner"]["kind"] = planner
    return config_from_mapping(data, base.source)


def residual_swing_deg(result: SimulationResult, cfg: Config) -> float:
    """The largest swing magnitude (°) over the last 3 s or the last period of the final rope, the longer."""
    trace = result.trace
    t = trace.array("time_s")
    angles = [trace.array("swing_angle_rad")]
    if "bridge" in trace.axes:
        angles.append(trace.array("bridge_swing_angle_rad"))
    magnitude = np.hypot(*angles) if len(angles) == 2 else np.abs(angles[0])
    period = 2.0 * math.pi * math.sqrt(trace.array("rope_length_m")[-1] / cfg.crane.gravity_m_s2)
    tail = t >= t[-1] - max(RESIDUAL_WINDOW_S, period)
    return math.degrees(float(np.max(magnitude[tail])))


@dataclass(frozen=True)
class Row:
    residual_deg: float | None = None
    final_error_mm: float | None = None
    ts_s: float | None = None
    theta_max_deg: float | None = None
    saturated_pct: float | None = None
    failure: str | None = None      # the run raised or diverged
    cpu_s: float = 0.0


def run(job: tuple[int, str, bool]) -> Row:
    """One closed-loop run: (scenario index, planner, hoist-aware)."""
    index, planner, aware = job
    scenario = SCENARIOS[index]
    started = time.process_time()
    try:
        cfg = scenario_config(scenario, planner)
        result = simulate(cfg, scenario.targets, scenario.duration_s, hoist=scenario.hoist, planner_rope=aware)
        m = result.metrics
        saturated = 100.0 * max(float(np.mean(result.trace.array(name))) for name in result.trace.columns
                                if name.endswith("saturated"))
        row = Row(residual_swing_deg(result, cfg), 1000.0 * m.final_error_m, m.ts_s, m.theta_max_deg, saturated)
        if not all(math.isfinite(v) for v in (row.residual_deg, row.final_error_mm, row.theta_max_deg)):
            row = Row(failure="diverged (non-finite)")
    except Exception as exc:  # a planner that blows up is a finding, not a crash of the benchmark
        row = Row(failure=f"{type(exc).__name__}: {(str(exc).splitlines() or [''])[0][:120]}")
    return Row(**{**row.__dict__, "cpu_s": time.process_time() - started})


def goal(aware: Row, constant: Row, tolerance_deg: float) -> tuple[bool, str]:
    """(met, why) of one scenario and planner."""
    if aware.failure is not None:
        return False, "MISSED (the hoist-aware run failed)"
    below = aware.residual_deg < RESIDUAL_GOAL_DEG
    # a constant-l run that failed leaves nothing to exceed
    at_most = constant.failure is not None or aware.residual_deg <= constant.residual_deg + tolerance_deg
    if below and at_most:
        return True, "met"
    why = [*([f"≥ {RESIDUAL_GOAL_DEG:g}°"] if not below else []), *(["above constant-l"] if not at_most else [])]
    return False, f"MISSED ({', '.join(why)})"


def _cells(row: Row) -> str:
    if row.failure is not None:
        return f"{row.failure} | — | — | — | — "
    return (f"{row.residual_deg:.3f} | {row.final_error_mm:+.3f} | {format_value(row.ts_s, 2)} | "
            f"{row.theta_max_deg:.2f} | {row.saturated_pct:.1f} ")


def main() -> int:
    started = time.perf_counter()
    jobs = [(i, planner, aware) for i in range(len(SCENARIOS)) for planner in PLANNERS for aware in (True, False)]
    # the longest runs first, so that the workers finish together
    order = sorted(jobs, key=lambda j: (SCENARIOS[j[0]].duration_s * len(SCENARIOS[j[0]].targets)), reverse=True)
    workers = max(1, min(2, os.cpu_count() or 1))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        rows = dict(zip(order, pool.map(run, order), strict=True))
    wall = time.perf_counter() - started
    cpu = sum(r.cpu_s for r in rows.values())
    print("Closed loop; the lab crane: config/hoist.yaml (two axes: with config/two-axis.yaml's bridge), 20 s per "
          "run; the industrial crane: config/industrial.yaml, 60 s per run. hoist-aware: the planner is given "
          "l(t); constant-l: it believes the start length.\n")
    print("| scenario | planner | planner's rope | residual swing (°) | final error (mm) | ts (s) | θmax (°) | "
          "force saturated (% of ticks) | goal |")
    print("|---|---|---|---|---|---|---|---|---|")
    met = total = 0
    misses = []
    for i, scenario in enumerate(SCENARIOS):
        tolerance = scenario_config(scenario, PLANNERS[0]).sim.sensors.angle_resolution_deg
        for planner in PLANNERS:
            aware, constant = rows[(i, planner, True)], rows[(i, planner, False)]
            ok, why = goal(aware, constant, tolerance)
            met += ok
            total += 1
            if not ok:
                misses.append(f"{scenario.name}, {planner}: {why}")
            print(f"| {scenario.name} | {planner} | hoist-aware | {_cells(aware)}| {why} |")
            print(f"| {scenario.name} | {planner} | constant-l | {_cells(constant)}| (baseline) |")
    print(f"\nGoal (issue 15): hoist-aware residual swing < {RESIDUAL_GOAL_DEG:g}° and ≤ the constant-l one (within "
          "one swing-sensor count, 0.01°), every scenario and planner:")
    for miss in misses:
        print(f"- {miss}")
    print(f"\ngoals met: {met} of {total}")
    print(f"\n{len(jobs)} runs in {wall:.0f} s on {workers} worker processes ({cpu:.0f} s of CPU).")
    print(command_line("bench.hoist"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
