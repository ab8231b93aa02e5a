"""Two axes (the paper's Remark 3): every planner over the two-axis crane of config/two-axis.yaml.

    .venv/bin/python -m bench.two_axis

Closed loop (a PD controller per axis driving the 3-D crane model through the simulated sensors), 20 s per
run. Scenarios change the plant only; the planners keep believing the nominal crane:
- diagonal: the 0.6 m × 0.4 m move;
- pure x: a 0.6 m move of the trolley alone, beside the same move on the one-axis crane (config/two-axis.yaml
  without its bridge: the same crane, gains and control law)
  with its swing frame mapped without the rate: the two-axis SwingAngles frame carries both angles and no
  rates, so the gateway differentiates the angle, and sun-fang-measured feeds that rate back;
- retarget off the line: the diagonal, retargeted at 3 s to (0.3 m, 0.7 m); its path deviation is measured
  from the line the retarget starts (the plan's position then → the new target);
- initial swing 3° in y during an x move; a gust of 0.15 N·s along y at 3 s of the diagonal; rope ±30 %.
Goals (issue 14): residual swing below 0.5° in every scenario; sun-fang's θmax within 10 % of the one-axis
crane's over the same path length (a 0.7211 m move); path deviation at most 1 % of the move length, over the
undisturbed moves (the diagonal, pure x and rope ±30 %); the excursions from the line after a retarget, an
initial swing or a gust are reported beside it. After a retarget the plan itself leaves the new line: it
keeps the velocity it had along the old one (Remark 2: position and velocity continuous). After an initial
swing or a gust, sun-fang-measured's feedback of the swing moves the trolley and bridge off the line to
damp it.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

from bench import command_line
from cranegw.analysis.simulation import SimulationResult, simulate
from cranegw.config import Config, config_from_mapping, config_to_mapping, load_config, with_overrides
from cranegw.core.metrics import format_value, path_deviation
from cranegw.protocol.dbc.roles import DEFAULT_ROLES

ROOT = Path(__file__).resolve().parents[1]
TWO = load_config(ROOT / "config" / "two-axis.yaml")
ONE = config_from_mapping({k: v for k, v in config_to_mapping(TWO).items() if k != "axes"},
                          "config/two-axis.yaml without its bridge")
ONE_WITHOUT_RATE = with_overrides(ONE, frames={"roles": {**DEFAULT_ROLES, "swing": {
    "message": "SwingAngle", "signals": {"swing_angle_rad": "SwingAngle", "counter": "SwingAngleCounter",
                                         "crc": "SwingAngleCrc"}}}})
PLANNERS = ("reference", "zv", "zvd", "sun-fang", "sun-fang-measured")
DIAGONAL = (0.6, 0.4)
RETARGET = (3.0, (0.3, 0.7))
DURATION_S = 20.0
UNDISTURBED = ("diagonal 0.6 × 0.4 m", "pure x 0.6 m", "rope −30 %", "rope +30 %")
SCENARIOS: dict[str, tuple[dict, tuple[float, float], tuple | None]] = {
    "diagonal 0.6 × 0.4 m": ({}, DIAGONAL, None),
    "pure x 0.6 m": ({}, (0.6, 0.0), None),
    "retarget at 3 s to (0.3, 0.7)": ({}, DIAGONAL, RETARGET),
    "initial swing 3° in y, x move": ({"sim": {"initial_swing_y_deg": 3.0}}, (0.6, 0.0), None),
    "gust 0.15 N·s in y at 3 s": ({"sim": {"gust_time_s": 3.0, "gust_impulse_y_n_s": 0.15}}, DIAGONAL, None),
    "rope −30 %": ({"sim": {"rope_length_m": 0.75 * 0.7}}, DIAGONAL, None),
    "rope +30 %": ({"sim": {"rope_length_m": 0.75 * 1.3}}, DIAGONAL, None),
}


def _relative_difference(two: float | None, one: float | None) -> float:
    """|two − one| / |one| (0 when one is 0); for a ts, 0 when neither settled and infinite when one did not."""
    if two is None or one is None:
        return 0.0 if two is one else math.inf
    return abs(two - one) / abs(one) if one else 0.0


def _planned(cfg: Config, planner: str, overrides: dict) -> Config:
    return with_overrides(with_overrides(cfg, **overrides) if overrides else cfg, planner={"kind": planner})


def deviation(result: SimulationResult, targets: tuple[float, float], retarget: tuple | None
              ) -> tuple[float, float, float]:
    """(largest distance of the trolley/bridge position from the line, of the plan's, the move's length) in m;
    after a retarget, of the new segment."""
    trace = result.trace
    t = trace.array("time_s")
    x, y = trace.array("trolley_position_m"), trace.array("bridge_position_m")
    px, py = trace.array("planned_position_m"), trace.array("bridge_planned_position_m")
    if retarget is None:
        start = (x[0], y[0])
        after = slice(None)
    else:
        k = int(np.searchsorted(t, retarget[0]))
        start = (px[k], py[k])
        after = slice(k, None)
    return (path_deviation([x[after], y[after]], start, targets),
            path_deviation([px[after], py[after]], start, targets), math.dist(start, targets))


def main() -> int:
    print("Closed loop, paper gains on the trolley, mass-scaled gains on the bridge (config/two-axis.yaml), "
          f"{DURATION_S:g} s per run.\n")
    header = ("| scenario | planner | final error (mm) | θmax (°) | ts (s) | residual swing (°) | path deviation "
              "(mm, % of the move) | the plan's (mm) |")
    print(header)
    print("|---|---|---|---|---|---|---|---|")
    worst_path, worst_excursion = 0.0, 0.0
    residual: dict[str, float] = {}
    sun_fang_diagonal = None
    pure_x: dict[str, object] = {}
    for scenario, (overrides, targets, retarget) in SCENARIOS.items():
        for planner in PLANNERS:
            result = simulate(_planned(TWO, planner, overrides), targets, DURATION_S, retarget=retarget)
            final = retarget[1] if retarget else targets
            m = result.metrics
            dev, planned, length = deviation(result, final, retarget)
            share = 100.0 * dev / length
            residual[planner] = max(residual.get(planner, 0.0), m.residual_swing_deg)
            if scenario in UNDISTURBED:
                worst_path = max(worst_path, share)
            else:
                worst_excursion = max(worst_excursion, share)
            if scenario.startswith("diagonal") and planner == "sun-fang":
                sun_fang_diagonal = m
            if scenario.startswith("pure x"):
                pure_x[planner] = m
            print(f"| {scenario} | {planner} | {1000 * m.final_error_m:.3f} | {m.theta_max_deg:.2f} | "
                  f"{format_value(m.ts_s, 2)} | {m.residual_swing_deg:.3f} | {1000 * dev:.2f} ({share:.2f} %) | "
                  f"{1000 * planned:.2f} |")
    print("\nThe pure-x move against the same move on the one-axis crane (config/two-axis.yaml without its bridge, "
          "its swing frame mapped without the rate, as the two-axis SwingAngles frame has none):\n")
    print("| planner | θmax two-axis / one-axis (°) | ts (s) | Fa,max (N) | largest difference |")
    print("|---|---|---|---|---|")
    worst_match = 0.0
    for planner in PLANNERS:
        one = simulate(_planned(ONE_WITHOUT_RATE, planner, {}), 0.6, DURATION_S).metrics
        two = pure_x[planner].axes["trolley"]
        diffs = [_relative_difference(getattr(two, k), getattr(one, k))
                 for k in ("theta_max_deg", "ts_s", "force_max_n")]
        worst_match = max(worst_match, max(diffs))
        print(f"| {planner} | {two.theta_max_deg:.3f} / {one.theta_max_deg:.3f} | {format_value(two.ts_s, 2)} / "
              f"{format_value(one.ts_s, 2)} | {two.force_max_n:.2f} / {one.force_max_n:.2f} | "
              f"{100 * max(diffs):.2f} % |")
    same_length = simulate(_planned(ONE, "sun-fang", {}), math.dist((0, 0), DIAGONAL), DURATION_S).metrics
    ratio = sun_fang_diagonal.theta_max_deg / same_length.theta_max_deg
    print(f"\nsun-fang, the diagonal's swing magnitude against a one-axis move of the same length "
          f"({math.dist((0, 0), DIAGONAL):.4f} m): θmax {sun_fang_diagonal.theta_max_deg:.3f}° / "
          f"{same_length.theta_max_deg:.3f}° = {ratio:.3f}")
    print("\nGoals:")
    print("- residual swing < 0.5° in every scenario, the worst scenario per planner (an open-loop planner does "
          "not see a swing its plan did not cause: an initial swing, a gust):")
    for planner, worst in residual.items():
        print(f"  - {planner}: {worst:.3f}° → {'met' if worst < 0.5 else 'MISSED'}")
    print(f"- sun-fang θmax within 10 % of the one-axis crane over the same path length: {100 * (ratio - 1):+.1f} % "
          f"→ {'met' if abs(ratio - 1) <= 0.10 else 'MISSED'}")
    print(f"- path deviation ≤ 1 % of the move length, undisturbed moves: worst {worst_path:.2f} % → "
          f"{'met' if worst_path <= 1.0 else 'MISSED'}; after a retarget, an initial swing or a gust "
          f"(the carried-over velocity, the swing feedback): worst {worst_excursion:.2f} %, not held to the goal")
    print(f"- pure x on the two-axis crane matches the one-axis crane within 1 %: worst {100 * worst_match:.2f} % → "
          f"{'met' if worst_match <= 0.01 else 'MISSED'}")
    print(command_line("bench.two_axis"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
