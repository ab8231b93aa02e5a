"""The minimum-time bound of a move: the fastest trajectory the crane's limits allow, with no residual swing.

    .venv/bin/python -m bench.bound [--config FILE] [--move 0.6] [--step 0.005] [--write config/min-time.yaml]

After Zhang, Fang & Sun, "Minimum-time trajectory planning for underactuated overhead crane systems with
state and control constraints", IEEE TIE 61(12), 2014: the linearised crane (4), l·θ̈ + ẍ + g·θ = 0,
discretised exactly with the trolley jerk held over each step h; for a horizon of N steps the states
s_k = (x, ẋ, ẍ, θ, θ̇) and jerks j_k are the variables of a linear feasibility problem:

    s_(k+1) = Ad·s_k + Bd·j_k,  s_0 = 0,  s_N = (D, 0, 0, 0, 0)   (from rest to rest, no residual swing)
    |ẋ_k| ≤ kv,  |ẍ_k| ≤ ka,  |j_k| ≤ kj,  |θ_k| ≤ θmax

solved by HiGHS (scipy's `linprog`, a bench-only dependency); bisection on N finds the shortest feasible
horizon (feasibility is monotone in N: a feasible move followed by rest is feasible).

The limits are those of the configured S-curve on this move — its peak velocity, acceleration and jerk
(for the paper's k1 = 1.2, k2 = 0.48 and 0.6 m: 0.357 m/s, 0.333 m/s², not the (47) parameters
kv = 2.5 m/s, ka = 1.5 m/s², which so short a move never approaches) — and the swing bound of the
planners, `planner.swing_limit_deg`. `--write` stores the trajectory as a config for the `min-time`
planner, which plays it back without scipy.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from scipy.linalg import expm
from scipy.optimize import linprog
from scipy.sparse import coo_matrix

from bench import command_line
from cranegw.config import Config, config_to_mapping, load_config
from cranegw.core.scurve import PositioningReference, reference_curve

ROOT = Path(__file__).resolve().parents[1]
TARGET_M = 0.6
STEP_S = 0.005
SAMPLE_S = 0.001
LP_TIME_LIMIT_S = 60.0


@dataclass(frozen=True)
class MoveLimits:
    velocity_m_s: float
    acceleration_m_s2: float
    jerk_m_s3: float
    swing_deg: float

    def describe(self) -> str:
        return (f"|ẋ| ≤ {self.velocity_m_s:.4f} m/s, |ẍ| ≤ {self.acceleration_m_s2:.4f} m/s², "
                f"|x⃛| ≤ {self.jerk_m_s3:.4f} m/s³, |θ| ≤ {self.swing_deg:g}°")


@dataclass(frozen=True)
class Bound:
    """The minimum-time trajectory: `steps` jerk values of `step_s` each; duration_s = steps·step_s."""

    duration_s: float
    step_s: float
    jerk_m_s3: tuple[float, ...]
    solves: int


def reference_peaks(cfg: Config, move_m: float) -> tuple[float, float, float]:
    """Peak |ẋr|, |ẍr|, |x⃛r| of the configured positioning reference on a move of `move_m` from rest
    (sampled at 1 ms; the jerk as the difference of the acceleration)."""
    ref = PositioningReference(reference_curve(cfg.planner.reference))
    ref.retarget(0.0, (move_m,))
    t = np.arange(0.0, ref.curve.duration_s(move_m), SAMPLE_S)
    samples = np.array([ref.sample(float(x))[0] for x in t])
    jerk = np.diff(samples[:, 2]) / SAMPLE_S
    return float(np.max(np.abs(samples[:, 1]))), float(np.max(np.abs(samples[:, 2]))), float(np.max(np.abs(jerk)))


def move_limits(cfg: Config, move_m: float = TARGET_M) -> MoveLimits:
    return MoveLimits(*reference_peaks(cfg, move_m), cfg.planner.swing_limit_deg)


def discretise(rope_length_m: float, gravity_m_s2: float, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(Ad, Bd) of s = (x, ẋ, ẍ, θ, θ̇) under a jerk held for `step_s`: the exact zero-order hold."""
    a = np.zeros((6, 6))
    a[0, 1] = a[1, 2] = a[3, 4] = 1.0
    a[4, 2] = -1.0 / rope_length_m
    a[4, 3] = -gravity_m_s2 / rope_length_m
    a[2, 5] = 1.0
    e = expm(a * step_s)
    return e[:5, :5], e[:5, 5]


def feasible_jerk(steps: int, limits: MoveLimits, ad: np.ndarray, bd: np.ndarray, move_m: float
                  ) -> np.ndarray | None:
    """A jerk profile of `steps` steps meeting every constraint, or None when there is none."""
    n_state = 5 * steps
    rows, cols, vals = [], [], []
    for k in range(steps):
        for i in range(5):
            row = 5 * k + i
            rows.append(row)
            cols.append(5 * k + i)
            vals.append(1.0)
            if k > 0:
                for m in range(5):
                    if ad[i, m] != 0.0:
                        rows.append(row)
                        cols.append(5 * (k - 1) + m)
                        vals.append(-ad[i, m])
            if bd[i] != 0.0:
                rows.append(row)
                cols.append(n_state + k)
                vals.append(-bd[i])
    a_eq = coo_matrix((vals, (rows, cols)), shape=(n_state, n_state + steps)).tocsr()
    theta = math.radians(limits.swing_deg)
    state_bounds = [(None, None), (-limits.velocity_m_s, limits.velocity_m_s),
                    (-limits.acceleration_m_s2, limits.acceleration_m_s2), (-theta, theta), (None, None)]
    bounds = state_bounds * (steps - 1) + [(move_m, move_m), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)]
    bounds += [(-limits.jerk_m_s3, limits.jerk_m_s3)] * steps
    # the interior-point method: HiGHS's simplex can take minutes on these near-degenerate problems
    result = linprog(np.zeros(n_state + steps), A_eq=a_eq, b_eq=np.zeros(n_state), bounds=bounds,
                     method="highs-ipm", options={"time_limit": LP_TIME_LIMIT_S})
    if result.status not in (0, 2):
        raise RuntimeError(f"LP with {steps} steps: {result.message}")
    return result.x[n_state:] if result.status == 0 else None


def minimum_time(limits: MoveLimits, rope_length_m: float, gravity_m_s2: float, move_m: float = TARGET_M,
                 step_s: float = STEP_S) -> Bound:
    """Bisection on the horizon: the fewest steps with a feasible jerk profile."""
    ad, bd = discretise(rope_length_m, gravity_m_s2, step_s)
    # no move of D is shorter than the velocity bound allows
    low = max(1, math.floor(move_m / limits.velocity_m_s / step_s))
    high, solves = 2 * low, 0
    best = None
    while best is None:
        solves += 1
        best = feasible_jerk(high, limits, ad, bd, move_m)
        if best is None:
            low, high = high, 2 * high
    while high - low > 1:
        mid = (low + high) // 2
        solves += 1
        found = feasible_jerk(mid, limits, ad, bd, move_m)
        if found is None:
            low = mid
        else:
            high, best = mid, found
    return Bound(high * step_s, step_s, tuple(float(j) for j in best), solves)


def paper_bound(move_m: float = TARGET_M, step_s: float = STEP_S) -> tuple[MoveLimits, Bound]:
    """The bound of the paper's move: the paper's crane, the limits of its S-curve and swing bound."""
    cfg = Config()
    limits = move_limits(cfg, move_m)
    return limits, minimum_time(limits, cfg.crane.rope_length_m, cfg.crane.gravity_m_s2, move_m, step_s)


def min_time_config(base: Config, move_m: float, bound: Bound) -> dict:
    """The config mapping of the `min-time` planner playing `bound` (acceleration feed-forward on)."""
    data = config_to_mapping(base)
    data["planner"]["kind"] = "min-time"
    data["planner"]["min_time"] = {"move_m": move_m, "step_s": bound.step_s,
                                   "jerk_m_s3": [float(f"{j:.9g}") + 0.0 for j in bound.jerk_m_s3]}
    data["controller"]["acceleration_feedforward"] = "on"
    return data


def write_config(path: Path, move_m: float, limits: MoveLimits, bound: Bound) -> None:
    data = min_time_config(Config(), move_m, bound)
    keep = {"planner": {"kind": data["planner"]["kind"], "min_time": data["planner"]["min_time"]},
            "controller": {"acceleration_feedforward": "on"}}
    header = (f"# The minimum-time trajectory of the paper's {move_m:g} m move (written by `python -m bench.bound "
              f"--write {path.name}`):\n# {limits.describe()}, from rest to rest with no residual swing "
              f"(linearised pendulum, l = 0.75 m);\n# {bound.duration_s:.3f} s, the bound every planner's "
              "settling time is compared with (docs/BENCHMARKS.md). The `min-time` planner plays it\n"
              f"# back for moves of exactly ±{move_m:g} m from rest only; other keys keep the built-in (paper) "
              "values.\n")
    body = yaml.safe_dump(keep, sort_keys=False, default_flow_style=None, width=110)
    path.write_text(header + body, encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", help="the crane, S-curve and swing bound (default: the paper's)")
    parser.add_argument("--move", type=float, default=TARGET_M, help="move length, m")
    parser.add_argument("--step", type=float, default=STEP_S, help="time step of the jerk profile, s")
    parser.add_argument("--write", type=Path, help="write the trajectory as a min-time planner config")
    args = parser.parse_args(argv)
    cfg = load_config(args.config)
    limits = move_limits(cfg, args.move)
    started = time.perf_counter()
    bound = minimum_time(limits, cfg.crane.rope_length_m, cfg.crane.gravity_m_s2, args.move, args.step)
    took = time.perf_counter() - started
    print(f"limits of the S-curve on the {args.move:g} m move: {limits.describe()}")
    print(f"minimum time, no residual swing: {bound.duration_s:.3f} s ({len(bound.jerk_m_s3)} steps of "
          f"{bound.step_s * 1000:g} ms; {bound.solves} LPs in {took:.1f} s)")
    if args.write:
        write_config(args.write, args.move, limits, bound)
        print(f"wrote {args.write}")
    print(command_line("bench.bound", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
