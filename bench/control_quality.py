"""Control quality and robustness: every planner over the same crane, limits and controller.

    .venv/bin/python -m bench.control_quality [--plot OUT.png] [--markdown OUT.md]

Closed loop (PD controller driving the nonlinear model through the simulated sensors), 20 s per run,
the paper's 0.6 m move. Scenarios change the *plant* only; the planner keeps believing the paper's crane
(l = 0.75 m, m = 1.025 kg). Every scenario runs with each gain set, the same for every planner: the
built-in defaults (the paper's crane and gains with the chatter-free controller of issue 18), the
paper's exact law (config/paper.yaml, Table I), and the shipped tunings of the same crane with
acceleration feed-forward on — config/tuned-low-swing.yaml for the Table-I comparison and
config/tuned-fast-settling.yaml (from `python -m bench.tune`) for settling time. The `min-time`
planner plays config/min-time.yaml, the minimum-time trajectory of the move.

Beside the paper's indices: the drive force at standstill (from ts to the end: total variation per 6 s
and reversals beyond ±0.05 N, `cranegw.core.metrics.standstill_force`) and the settling time as a ratio
to the minimum-time bound (`bench.bound`) for the crane's limits on this move and the planner's own
swing θmax in the nominal scenario.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from bench import command_line
from bench.bound import MoveLimits, minimum_time, move_limits
from cranegw.analysis.simulation import SimulationResult, simulate
from cranegw.config import Config, load_config, with_overrides
from cranegw.core.metrics import PAPER_TABLE_I, MoveMetrics, StandstillForce, format_value, standstill_force

PLANNERS = ("reference", "zv", "zvd", "sun-fang", "sun-fang-measured", "min-time")
SCENARIOS: dict[str, dict] = {
    "nominal": {},
    "rope −30 %": {"sim": {"rope_length_m": 0.75 * 0.70}},
    "rope −15 %": {"sim": {"rope_length_m": 0.75 * 0.85}},
    "rope +15 %": {"sim": {"rope_length_m": 0.75 * 1.15}},
    "rope +30 %": {"sim": {"rope_length_m": 0.75 * 1.30}},
    "initial swing 3°": {"sim": {"initial_swing_deg": 3.0}},
    "gust 0.15 N·s at 3 s": {"sim": {"gust_time_s": 3.0, "gust_impulse_n_s": 0.15}},
    "payload ×2": {"sim": {"payload_mass_kg": 2 * 1.025}},
    "sensor noise": {"sim": {"sensors.angle_noise_deg": 0.05, "sensors.position_noise_m": 2e-5}},
}
NOISE = "sensor noise"
ROOT = Path(__file__).resolve().parents[1]
DEFAULTS = "built-in defaults"
PAPER = "paper's law"
FAST = "tuned fast settling"
# the shipped configs, so that what is benchmarked is what a user loads (None: the built-in defaults), each
# with the planner it ships with
GAIN_SETS: dict[str, tuple[Path | None, str]] = {
    DEFAULTS: (None, "sun-fang"),
    PAPER: (ROOT / "config" / "paper.yaml", "sun-fang"),
    "tuned low swing": (ROOT / "config" / "tuned-low-swing.yaml", "sun-fang-measured"),
    FAST: (ROOT / "config" / "tuned-fast-settling.yaml", "sun-fang-measured"),
}
MIN_TIME = ROOT / "config" / "min-time.yaml"
SHAPERS = ("zv", "zvd")
DURATION_S = 20.0
TARGET_M = 0.6
# issue 18's goals
CHATTER_TV_N = 2.0
POSITION_ERROR_M = 1e-4
BOUND_RATIO = 1.2
RESIDUAL_SWING_DEG = 0.5


@dataclass
class Run:
    result: SimulationResult
    standstill: StandstillForce

    @property
    def metrics(self) -> MoveMetrics:
        return self.result.metrics


Results = dict[tuple[str, str], Run]


def scenario_config(base: Config, overrides: dict) -> Config:
    return with_overrides(base, **overrides) if overrides else base


def planner_config(cfg: Config, planner: str, min_time: Config) -> Config:
    """`cfg` with another planner; `min-time` takes its trajectory from config/min-time.yaml."""
    if planner == "min-time":
        mt = min_time.planner.min_time
        return with_overrides(cfg, planner={"kind": planner, "min_time.move_m": mt.move_m,
                                            "min_time.step_s": mt.step_s, "min_time.jerk_m_s3": mt.jerk_m_s3})
    return with_overrides(cfg, planner={"kind": planner})


def run_one(cfg: Config) -> Run:
    result = simulate(cfg, TARGET_M, DURATION_S)
    tr = result.trace
    return Run(result, standstill_force(tr.array("time_s"), tr.array("force_n"), result.metrics.ts_s))


def run_all(base: Config, min_time: Config, planners: tuple[str, ...] = PLANNERS) -> Results:
    """(scenario, planner) → closed-loop run, for one gain set."""
    results = {}
    for scenario, overrides in SCENARIOS.items():
        cfg = scenario_config(base, overrides)
        for planner in planners:
            results[(scenario, planner)] = run_one(planner_config(cfg, planner, min_time))
    return results


class Bounds:
    """The minimum-time bound for the crane's limits on this move, by swing bound (cached: one LP bisection
    each)."""

    def __init__(self, limits: MoveLimits, cfg: Config):
        self.limits = limits
        self.crane = cfg.crane
        self._cache: dict[float, float] = {}
        self.solve_s = 0.0

    def at_swing(self, swing_deg: float) -> float:
        if swing_deg not in self._cache:
            started = time.perf_counter()
            bound = minimum_time(replace(self.limits, swing_deg=swing_deg), self.crane.rope_length_m,
                                 self.crane.gravity_m_s2, TARGET_M)
            self.solve_s += time.perf_counter() - started
            self._cache[swing_deg] = bound.duration_s
        return self._cache[swing_deg]

    def for_planner(self, grid: Results, planner: str) -> float:
        """The bound at the swing the planner reaches in the nominal scenario, rounded up to 0.1° (a bound
        a little below the exact one, and fewer LP bisections)."""
        theta = grid[("nominal", planner)].metrics.theta_max_deg
        return self.at_swing(math.ceil(theta * 10.0 - 1e-9) / 10.0)


def ratio(run: Run, bound_s: float) -> float | None:
    return None if run.metrics.ts_s is None else run.metrics.ts_s / bound_s


HEADER = ("| planner | xf − pr (mm) | θmax (°) | ts (s) | ts / bound | Fa,max (N) | ∫Fa² dt (N²·s) | "
          "residual swing (°) | Fa variation at standstill (N per 6 s) | Fa reversals at standstill |\n"
          "|---|---|---|---|---|---|---|---|---|---|")
PAPER_HEADER = ("| planner | xf − pr (mm) | θmax (°) | ts (s) | Fa,max (N) | ∫Fa² dt (N²·s) | residual swing (°) |\n"
                "|---|---|---|---|---|---|---|")


def _row(label: str, m: MoveMetrics) -> str:
    """The paper's indices (bench.paper)."""
    cells = [format_value(m.final_error_m * 1000, 3), format_value(m.theta_max_deg, 2), format_value(m.ts_s, 2),
             format_value(m.force_max_n, 2), format_value(m.force_sq_integral_n2s, 1),
             format_value(m.residual_swing_deg, 3)]
    return f"| {label} | " + " | ".join(cells) + " |"


def _full_row(label: str, run: Run, bound_s: float) -> str:
    m, s = run.metrics, run.standstill
    cells = [format_value(m.final_error_m * 1000, 3), format_value(m.theta_max_deg, 2), format_value(m.ts_s, 2),
             format_value(ratio(run, bound_s), 2), format_value(m.force_max_n, 2),
             format_value(m.force_sq_integral_n2s, 1), format_value(m.residual_swing_deg, 3),
             format_value(s.variation_n_per_6s, 2), "—" if s.reversals is None else str(s.reversals)]
    return f"| {label} | " + " | ".join(cells) + " |"


def gain_set_label(label: str, path: Path | None) -> str:
    """"tuned low swing (config/….yaml: ε = 2.0, λ = 6, feed-forward on)": the values as loaded."""
    if path is None:
        return label
    cfg = load_config(path)
    p, c = cfg.planner, cfg.controller
    gain = f"ζ = {p.swing_damping:g}" if p.swing_damping is not None else f"λ = {p.swing_gain:g}"
    ref = p.reference
    curve = f"kv = {ref.kv_m_s:g}, ka = {ref.ka_m_s2:g}, " if ref.kv_m_s is not None else ""
    return (f"{label} ({path.relative_to(ROOT)}: {curve}ε = {ref.epsilon:g}, {gain}, friction feed-forward "
            f"{c.friction_compensation}, velocity {c.velocity_estimator}, acceleration feed-forward "
            f"{c.acceleration_feedforward})")


def markdown(grids: dict[str, Results], bounds: Bounds, titles: dict[str, str]) -> str:
    lim = bounds.limits
    out = ["![Payload swing per scenario and planner](control_quality.png)\n",
           f"Bound: the minimum-time trajectory for the crane's limits on this move, |ẋ| ≤ {lim.velocity_m_s:.4f} m/s, "
           f"|ẍ| ≤ {lim.acceleration_m_s2:.4f} m/s², |x⃛| ≤ {lim.jerk_m_s3:.4f} m/s³ (the paper's S-curve's peaks), "
           "and each planner's own θmax in the nominal scenario, rounded up to 0.1°, with no residual swing "
           "(`python -m bench.bound`). Standstill: from ts to the end of the 20 s run.\n"]
    for label, grid in grids.items():
        out.append(f"### {titles[label]}\n")
        planners = sorted({p for _, p in grid}, key=PLANNERS.index)
        bound = {p: bounds.for_planner(grid, p) for p in planners}
        out.append("bound (s): " + ", ".join(f"{p} {bound[p]:.3f}" for p in planners) + "\n")
        for scenario in SCENARIOS:
            out.append(f"**{scenario}**\n\n{HEADER}")
            out.extend(_full_row(p, grid[(scenario, p)], bound[p]) for p in planners)
            out.append("")
    out.append("**the paper's Table I (experiment on the laboratory crane, 0–15 s)**\n\n" + PAPER_HEADER)
    for name, row in PAPER_TABLE_I.items():
        out.append(f"| {name} | {format_value((row['xf_m'] - TARGET_M) * 1000, 0)} | {row['theta_max_deg']:.2f} | "
                   f"{row['ts_s']:.1f} | {row['force_max_n']:.2f} | {row['force_sq_integral_n2s']:.1f} | — |")
    out.append("")
    return "\n".join(out) + "\n"


def chatter_goal(label: str, planner: str, run: Run) -> tuple[str, bool]:
    """Issue 18: with 10 µm counts (nominal), Fa variation at standstill < 2 N per 6 s, no reversal once
    settled, final error ≤ 0.1 mm."""
    m, s = run.metrics, run.standstill
    ok = (s.variation_n_per_6s is not None and s.variation_n_per_6s < CHATTER_TV_N and s.reversals == 0
          and abs(m.final_error_m) <= POSITION_ERROR_M)
    line = (f"| {label} | {planner} | {format_value(s.variation_n_per_6s, 2)} | "
            f"{'—' if s.reversals is None else s.reversals} | {format_value(m.final_error_m * 1000, 4)} | "
            f"{'met' if ok else 'MISSED'} |")
    return line, ok


def tuning_goal(grid: Results, planner: str, bound_s: float, force_limit_n: float) -> tuple[list[str], int]:
    """Issue 18's shipped tuning: per scenario ts ≤ 1.2 × bound; residual swing < 0.5° and Fa within the
    limit (the issue names every scenario but the gust for these); (lines, scenarios missed)."""
    lines, missed = [], 0
    for scenario in SCENARIOS:
        run = grid[(scenario, planner)]
        m, r = run.metrics, ratio(run, bound_s)
        settle_ok = r is not None and r <= BOUND_RATIO
        swing_ok = m.residual_swing_deg < RESIDUAL_SWING_DEG
        force_ok = m.force_max_n <= force_limit_n
        missed += not (settle_ok and swing_ok and force_ok)
        lines.append(f"  - {scenario}: ts {format_value(m.ts_s, 2)} s = {format_value(r, 2)} × bound → "
                     f"{'met' if settle_ok else 'MISSED'}; residual swing {m.residual_swing_deg:.3f}° → "
                     f"{'met' if swing_ok else 'MISSED'}; Fa,max {m.force_max_n:.2f} N ≤ {force_limit_n:g} N → "
                     f"{'met' if force_ok else 'MISSED'}")
    return lines, missed


def table_i_goal(m: MoveMetrics) -> list[str]:
    """The indices on which `m` does not beat both rows of the paper's Table I."""
    checks = {"θmax < 1.63°": m.theta_max_deg < 1.63, "ts < 6.1 s": m.ts_s is not None and m.ts_s < 6.1,
              "Fa,max < 11.56 N": m.force_max_n < 11.56, "∫Fa² < 118.6 N²·s": m.force_sq_integral_n2s < 118.6,
              "|xf − pr| < 2 mm": abs(m.final_error_m) < 0.002}
    return [k for k, ok in checks.items() if not ok]


def goals(grids: dict[str, Results], bounds: Bounds, shipped: dict[str, str]) -> list[str]:
    """The issues' goals, each stated as met or MISSED with the numbers."""
    lines = ["**Force at standstill, every shipped config on its own planner, nominal (10 µm counts)** — "
             f"goal: variation < {CHATTER_TV_N:g} N per 6 s, no reversal once settled, |xf − pr| ≤ 0.1 mm "
             "(config/paper.yaml is the paper's exact law, kept for Table I: it chatters by design)\n",
             "| config | planner | Fa variation (N per 6 s) | reversals | xf − pr (mm) | goal |",
             "|---|---|---|---|---|---|"]
    for label, grid in grids.items():
        lines.append(chatter_goal(label, shipped[label], grid[("nominal", shipped[label])])[0])
    lines.append(chatter_goal("config/min-time.yaml", "min-time", grids[DEFAULTS][("nominal", "min-time")])[0])
    lines.append("")
    fast = grids[FAST]
    bound_s = bounds.for_planner(fast, shipped[FAST])
    force_limit = load_config(GAIN_SETS[FAST][0]).controller.force_limit_n
    detail, missed = tuning_goal(fast, shipped[FAST], bound_s, force_limit)
    verdict = "met in every scenario" if not missed else f"MISSED in {missed} of {len(SCENARIOS)}"
    lines.append(f"- {FAST}, {shipped[FAST]}: ts ≤ {BOUND_RATIO:g} × the bound ({bound_s:.3f} s at its "
                 f"θmax), residual swing < {RESIDUAL_SWING_DEG:g}°, Fa within the limit → {verdict}")
    lines.extend(detail)
    for label, grid in grids.items():
        failed = table_i_goal(grid[("nominal", shipped[label])].metrics)
        verdict = "met" if not failed else f"MISSED ({', '.join(failed)})"
        lines.append(f"- {label}, nominal, {shipped[label]}: beats both rows of Table I on every index → {verdict}")
    return lines


def plot(results: Results, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    n = len(SCENARIOS)
    cols = 3
    rows = (n + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(14, 3.0 * rows), sharex=True)
    for ax, scenario in zip(axes.flat, SCENARIOS, strict=False):
        for p in PLANNERS:
            tr = results[(scenario, p)].result.trace
            ax.plot(tr.array("time_s"), np.degrees(tr.array("swing_angle_rad")), label=p, linewidth=1.0)
        ax.set_title(scenario, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("θ [deg]")
    for ax in axes.flat[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("Time [s]")
    fig.suptitle(f"Payload swing per scenario and planner (closed loop, {title})", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_gain_sets() -> dict[str, Results]:
    min_time = load_config(MIN_TIME)
    return {label: run_all(load_config(path), min_time) for label, (path, _) in GAIN_SETS.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", default="docs/control_quality.png", help="PNG grid of the swing curves")
    parser.add_argument("--markdown", help="also write the tables to this file")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    grids = run_gain_sets()
    simulated = time.perf_counter() - started
    bounds = Bounds(move_limits(Config()), Config())
    titles = {label: gain_set_label(label, path) for label, (path, _) in GAIN_SETS.items()}
    shipped = {label: planner for label, (_, planner) in GAIN_SETS.items()}
    text = markdown(grids, bounds, titles) + "\nGoals:\n\n" + "\n".join(goals(grids, bounds, shipped)) + "\n"
    plot(grids[DEFAULTS], args.plot, DEFAULTS)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as fh:
            fh.write(text)
    print(text)
    print(command_line("bench.control_quality", argv))
    runs = sum(len(grid) for grid in grids.values())
    print(f"{runs} closed-loop runs of {DURATION_S:g} s in {simulated:.1f} s; bounds (LP bisections) in "
          f"{bounds.solve_s:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
