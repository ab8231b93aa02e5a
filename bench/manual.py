"""The release test of manual mode (issue 24): full speed, then the operator lets go.

    .venv/bin/python -m bench.manual

Closed loop (the PD per axis driving the crane model through the simulated sensors), manual mode driven by a
master-switch profile: full deflection (the rated speed, `limits.rated_speed_m_s`) from 1 s until the load
travels steadily, then zero. Measured (`cranegw.core.metrics.release_metrics`): the load's sway l·sin θ (the
magnitude over both axes), the time from the trolley's stop (every axis at rest for good, within
`planner.settle_tolerance_m` of where it ends) until the sway stays within the band, and the trolley's
stopping distance from the release. Side by side on the same profiles: `sun-fang` (the swing elimination on
the operator's speed, on the planner's own pendulum), `sun-fang-measured` (the same on the measured swing),
`reference` (the raw jerk-limited ramp, no anti-sway) and `zv` (a ZV-shaped speed command). The goals are
judged for the two Sun & Fang planners; the other two are the baselines.

The cranes:
- industrial: config/industrial.yaml without its hoist (a fixed rope of 10 m and of 18 m), 5 t: the trolley
  alone, the bridge alone and the diagonal; band ±50 mm; goal (the container-crane tender): within the band
  in under 5 s after the stop, at both rope lengths;
- lab: the paper's crane (built-in defaults), the trolley; and config/two-axis.yaml's diagonal; band: l·sin
  0.5°; goal: the residual swing below 0.5° within 2 s of the stop;
- soft limit: the lab crane and the industrial one (10 m) held at full speed into the upper soft limit;
  goal: the trolley never past it.
"""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from bench import command_line
from cranegw.analysis.simulation import simulate_closed_loop
from cranegw.config import (
    Config,
    axis_limits,
    axis_names,
    config_from_mapping,
    config_to_mapping,
    field_name,
    load_config,
)
from cranegw.config.profile import profile_from_mapping
from cranegw.core.metrics import ReleaseMetrics, release_metrics

ROOT = Path(__file__).resolve().parents[1]
PLANNERS = ("sun-fang", "sun-fang-measured", "reference", "zv")
METHODS = ("sun-fang", "sun-fang-measured")      # judged against the goals; the others are the baselines
INDUSTRIAL_BAND_M = 0.05
INDUSTRIAL_GOAL_S = 5.0
LAB_GOAL_DEG = 0.5
LAB_GOAL_S = 2.0


@dataclass(frozen=True)
class Scenario:
    name: str
    crane: str                     # lab, lab-two-axis, industrial
    rope_m: float | None           # industrial: the fixed rope length
    axes: tuple[str, ...]          # the axes deflected
    on_s: float                    # how long the switch is held at full deflection
    after_s: float                 # how long the run goes on after the release
    into_limit: bool = False


SCENARIOS = (
    *(Scenario(f"industrial {rope:g} m, {what}", "industrial", rope, axes, 15.0, 40.0)
      for rope in (10.0, 18.0) for what, axes in (("trolley", ("trolley",)), ("bridge", ("bridge",)),
                                                   ("diagonal", ("trolley", "bridge")))),
    Scenario("lab, trolley", "lab", None, ("trolley",), 4.0, 10.0),
    Scenario("lab, diagonal", "lab-two-axis", None, ("trolley", "bridge"), 4.0, 10.0),
    Scenario("lab, into the soft limit", "lab", None, ("trolley",), 15.0, 8.0, into_limit=True),
    Scenario("industrial 10 m, into the soft limit", "industrial", 10.0, ("trolley",), 45.0, 40.0, into_limit=True),
)


def scenario_config(s: Scenario, planner: str) -> Config:
    if s.crane == "lab":
        cfg = Config()
    elif s.crane == "lab-two-axis":
        cfg = load_config(ROOT / "config" / "two-axis.yaml")
    else:
        data = config_to_mapping(load_config(ROOT / "config" / "industrial.yaml"))
        data["hoist"]["drive"] = "none"
        data["crane"]["rope_length_m"] = s.rope_m
        data["sim"]["rope_length_m"] = None
        cfg = config_from_mapping(data)
    data = config_to_mapping(cfg)
    data["planner"]["kind"] = planner
    return config_from_mapping(data)


def run(job: tuple[int, str]) -> tuple[ReleaseMetrics | None, str | None, float]:
    index, planner = job
    s = SCENARIOS[index]
    cfg = scenario_config(s, planner)
    release = 1.0 + s.on_s
    profile = profile_from_mapping({"end_s": release + s.after_s, "steps": [
        {"t_s": 0.0, "enable": True},
        {"t_s": 1.0, "enable": True, **dict.fromkeys(s.axes, 1.0)},
        {"t_s": release, "enable": True}]})
    started = time.process_time()
    try:
        result = simulate_closed_loop(cfg, (0.0,) * len(axis_names(cfg)), profile.end_s, manual=profile)
    except (ValueError, ArithmeticError) as exc:
        return None, f"{type(exc).__name__}: {exc}", time.process_time() - started
    trace = result.trace
    names = axis_names(cfg)
    band = INDUSTRIAL_BAND_M if s.crane == "industrial" else cfg.crane.rope_length_m * math.sin(math.radians(
        LAB_GOAL_DEG))
    limits = [(axis_limits(cfg, a).travel_min_m, axis_limits(cfg, a).travel_max_m) for a in names]
    positions = [trace.columns[field_name(a, "trolley_position_m")] for a in names]
    metrics = release_metrics(trace.columns["time_s"], positions,
                              [trace.columns[field_name(a, "swing_angle_rad")] for a in names],
                              cfg.sim.plant(cfg.crane).rope_length_m, release, band, cfg.planner.settle_tolerance_m,
                              limits)
    return metrics, None, time.process_time() - started


def goal(s: Scenario, planner: str, m: ReleaseMetrics | None) -> str:
    if m is None:
        return "MISSED (the run failed)"
    if planner not in METHODS:
        return "(baseline)"
    if s.into_limit:
        return "met" if m.limit_overshoot_m <= 0.0 else f"MISSED ({m.limit_overshoot_m * 1000:.2f} mm past)"
    if s.crane == "industrial":
        return "met" if m.in_band_s < INDUSTRIAL_GOAL_S else f"MISSED ({m.in_band_s:.2f} s ≥ {INDUSTRIAL_GOAL_S:g} s)"
    return "met" if m.in_band_s < LAB_GOAL_S else f"MISSED ({m.in_band_s:.2f} s ≥ {LAB_GOAL_S:g} s)"


def main() -> int:
    started = time.perf_counter()
    jobs = [(i, planner) for i in range(len(SCENARIOS)) for planner in PLANNERS]
    order = sorted(jobs, key=lambda j: SCENARIOS[j[0]].on_s + SCENARIOS[j[0]].after_s, reverse=True)
    workers = max(1, min(2, os.cpu_count() or 1))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        rows = dict(zip(order, pool.map(run, order), strict=True))
    wall = time.perf_counter() - started
    print("Closed loop, manual mode: full deflection from 1 s, released after the time held; industrial: "
          "config/industrial.yaml, hoist fixed; lab: the paper's crane, config/two-axis.yaml's diagonal. "
          "Sway s = l·sin θ (magnitude); stop: every axis first within planner.settle_tolerance_m of where it ends.\n")
    print("| scenario | planner | stop after release (s) | stopping distance from release (m) | sway band (mm) | "
          "stop → in band (s) | release → in band (s) | largest sway after stop (mm) | swing after stop (°) | "
          "past a soft limit (mm) | goal |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    met = total = 0
    for i, s in enumerate(SCENARIOS):
        for planner in PLANNERS:
            m, failure, _ = rows[(i, planner)]
            verdict = goal(s, planner, m)
            if verdict != "(baseline)":
                total += 1
                met += verdict == "met"
            if m is None:
                print(f"| {s.name} | {planner} | {failure} | — | — | — | — | — | — | — | {verdict} |")
                continue
            print(f"| {s.name} | {planner} | {m.stop_after_release_s:.2f} | {m.stopping_distance_m:.2f} | "
                  f"±{m.band_m * 1000:.1f} | {m.in_band_s:.2f} | {m.release_to_band_s:.2f} | "
                  f"{m.sway_after_stop_m * 1000:.1f} | {m.swing_after_stop_deg:.3f} | {m.limit_overshoot_m * 1000:.3f} "
                  f"| {verdict} |")
    print(f"\nGoals (issue 24), for sun-fang and sun-fang-measured: industrial sway within "
          f"±{INDUSTRIAL_BAND_M * 1000:.0f} mm in under {INDUSTRIAL_GOAL_S:g} s after the stop at 10 m and 18 m; lab "
          f"residual swing < {LAB_GOAL_DEG:g}° within {LAB_GOAL_S:g} s of the stop; no axis past a soft limit.")
    print(f"goals met: {met} of {total}")
    cpu = sum(r[2] for r in rows.values())
    print(f"\n{len(jobs)} runs in {wall:.0f} s on {workers} worker processes ({cpu:.0f} s of CPU).")
    print(command_line("bench.manual"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
