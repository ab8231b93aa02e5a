"""Control quality and robustness: every planner over the same crane, limits and controller.

    .venv/bin/python -m bench.control_quality [--plot OUT.png] [--markdown OUT.md]

Closed loop (PD controller driving the nonlinear model through the simulated sensors), 20 s per run,
the paper's 0.6 m move. Scenarios change the *plant* only; the planner keeps believing the paper's crane
(l = 0.75 m, m = 1.025 kg). Every scenario runs with three gain sets, the same for every planner: the
paper's, and two tunings of the same S-curve with acceleration feed-forward on — A
(config/tuned-low-swing.yaml, ε = 2.0, λ = 6) for the Table-I comparison, B
(config/tuned-fast-settling.yaml, ε = 2.0, λ = 2.25) for settling time. λ trades the swing during the move
against how fast its λ∫θ tail settles (A keeps θmax at 1.4–1.5°, B lets it reach 2.2–2.7° and settles
~1 s sooner): the tables show both sides.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench import command_line
from cranegw.analysis.simulation import SimulationResult, simulate
from cranegw.config import Config, load_config, with_overrides
from cranegw.core.metrics import PAPER_TABLE_I, MoveMetrics, format_value

PLANNERS = ("reference", "zv", "zvd", "sun-fang", "sun-fang-measured")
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
ROOT = Path(__file__).resolve().parents[1]
PAPER = "paper gains"
# the shipped configs, so that what is benchmarked is what a user loads (None: the built-in paper gains)
GAIN_SETS: dict[str, Path | None] = {
    PAPER: None,
    "tuned A": ROOT / "config" / "tuned-low-swing.yaml",
    "tuned B": ROOT / "config" / "tuned-fast-settling.yaml",
}
SHAPERS = ("zv", "zvd")
DURATION_S = 20.0
TARGET_M = 0.6
COLUMNS = ("final_error_m", "theta_max_deg", "ts_s", "force_max_n", "force_sq_integral_n2s", "residual_swing_deg")


def scenario_config(base: Config, overrides: dict) -> Config:
    return with_overrides(base, **overrides) if overrides else base


Results = dict[tuple[str, str], SimulationResult]


def gain_set_label(label: str, path: Path | None) -> str:
    """"tuned A (config/….yaml: ε = 2.0, λ = 6, feed-forward on)": the values as loaded."""
    if path is None:
        return label
    cfg = load_config(path)
    return (f"{label} ({path.relative_to(ROOT)}: ε = {cfg.planner.reference.epsilon:g}, "
            f"λ = {cfg.planner.swing_gain:g}, feed-forward {cfg.controller.acceleration_feedforward})")


def run_all(base: Config) -> Results:
    """(scenario, planner) → closed-loop result, for one gain set."""
    results = {}
    for scenario, overrides in SCENARIOS.items():
        cfg = scenario_config(base, overrides)
        for planner in PLANNERS:
            planned = with_overrides(cfg, planner={"kind": planner})
            results[(scenario, planner)] = simulate(planned, TARGET_M, DURATION_S)
    return results


def _row(label: str, m: MoveMetrics) -> str:
    cells = [format_value(m.final_error_m * 1000, 3), format_value(m.theta_max_deg, 2), format_value(m.ts_s, 2),
             format_value(m.force_max_n, 2), format_value(m.force_sq_integral_n2s, 1),
             format_value(m.residual_swing_deg, 3)]
    return f"| {label} | " + " | ".join(cells) + " |"


HEADER = ("| planner | xf − pr (mm) | θmax (°) | ts (s) | Fa,max (N) | ∫Fa² dt (N²·s) | residual swing (°) |\n"
          "|---|---|---|---|---|---|---|")


def markdown(grids: dict[str, Results]) -> str:
    paper = grids[PAPER]
    out = ["![Payload swing per scenario and planner](control_quality.png)\n", "### Paper gains\n"]
    for scenario in SCENARIOS:
        out.append(f"**{scenario}**\n\n{HEADER}")
        out.extend(_row(p, paper[(scenario, p)].metrics) for p in PLANNERS)
        out.append("")
    out.append("**the paper's Table I (experiment on the laboratory crane, 0–15 s)**\n\n" + HEADER)
    for name, row in PAPER_TABLE_I.items():
        out.append(f"| {name} | {format_value((row['xf_m'] - TARGET_M) * 1000, 0)} | {row['theta_max_deg']:.2f} | "
                   f"{row['ts_s']:.1f} | {row['force_max_n']:.2f} | {row['force_sq_integral_n2s']:.1f} | — |")
    out.append("")
    for label, grid in grids.items():
        if label == PAPER:
            continue
        out.append(f"### {label}\n\n**nominal**\n\n{HEADER}")
        out.extend(_row(p, grid[("nominal", p)].metrics) for p in PLANNERS)
        out.append("\n**settling time ts (s) per scenario**\n")
        out.append("| scenario | " + " | ".join(PLANNERS) + " | θmax sun-fang-measured (°) |")
        out.append("|---|" + "---|" * (len(PLANNERS) + 1))
        for scenario in SCENARIOS:
            cells = [format_value(grid[(scenario, p)].metrics.ts_s, 2) for p in PLANNERS]
            theta = grid[(scenario, "sun-fang-measured")].metrics.theta_max_deg
            out.append(f"| {scenario} | " + " | ".join(cells) + f" | {theta:.2f} |")
        out.append("")
    return "\n".join(out) + "\n"


def settle_goal(grid: Results) -> tuple[list[str], list[str]]:
    """Per scenario: does sun-fang-measured settle no later than the best shaper, residual swing < 0.5°?
    (lines, the scenarios that missed)."""
    lines, missed = [], []
    for scenario in SCENARIOS:
        measured = grid[(scenario, "sun-fang-measured")].metrics
        best_shaper = min((ts for p in SHAPERS if (ts := grid[(scenario, p)].metrics.ts_s) is not None), default=None)
        ts = measured.ts_s
        settle_ok = ts is not None and (best_shaper is None or ts <= best_shaper)
        swing_ok = measured.residual_swing_deg < 0.5
        if not (settle_ok and swing_ok):
            missed.append(scenario)
        lines.append(f"  - {scenario}: ts {format_value(ts, 2)} s vs best shaper {format_value(best_shaper, 2)} s → "
                     f"{'met' if settle_ok else 'MISSED'}; residual swing {measured.residual_swing_deg:.3f}° → "
                     f"{'met' if swing_ok else 'MISSED'}")
    return lines, missed


def table_i_goal(m: MoveMetrics) -> list[str]:
    """The indices on which `m` does not beat both rows of the paper's Table I."""
    checks = {"θmax < 1.63°": m.theta_max_deg < 1.63, "ts < 6.1 s": m.ts_s is not None and m.ts_s < 6.1,
              "Fa,max < 11.56 N": m.force_max_n < 11.56, "∫Fa² < 118.6 N²·s": m.force_sq_integral_n2s < 118.6,
              "|xf − pr| < 2 mm": abs(m.final_error_m) < 0.002}
    return [k for k, ok in checks.items() if not ok]


def goals(grids: dict[str, Results]) -> list[str]:
    """The issue's goals for every gain set, each stated as met or missed with the numbers."""
    lines = []
    for label, grid in grids.items():
        detail, missed = settle_goal(grid)
        verdict = "met in every scenario" if not missed else f"MISSED in {len(missed)} of {len(SCENARIOS)}"
        lines.append(f"- {label}: sun-fang-measured settles no later than the best shaper, residual swing < 0.5° "
                     f"→ {verdict}")
        lines.extend(detail)
        for p in ("sun-fang", "sun-fang-measured"):
            failed = table_i_goal(grid[("nominal", p)].metrics)
            verdict = "met" if not failed else f"MISSED ({', '.join(failed)})"
            lines.append(f"- {label}, nominal, {p}: beats both rows of Table I on every index → {verdict}")
    return lines


def plot(results: dict, path: str) -> None:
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
            tr = results[(scenario, p)].trace
            ax.plot(tr.array("time_s"), np.degrees(tr.array("swing_angle_rad")), label=p, linewidth=1.0)
        ax.set_title(scenario, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.set_ylabel("θ [deg]")
    for ax in axes.flat[n:]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("Time [s]")
    fig.suptitle("Payload swing per scenario and planner (closed loop, paper gains)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", default="docs/control_quality.png", help="PNG grid of the swing curves")
    parser.add_argument("--markdown", help="also write the tables to this file")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    grids = {gain_set_label(label, path): run_all(load_config(path)) for label, path in GAIN_SETS.items()}
    text = markdown(grids) + "\nGoals:\n\n" + "\n".join(goals(grids)) + "\n"
    plot(grids[PAPER], args.plot)
    if args.markdown:
        with open(args.markdown, "w", encoding="utf-8") as fh:
            fh.write(text)
    print(text)
    print(command_line("bench.control_quality", argv))
    runs = sum(len(grid) for grid in grids.values())
    print(f"{runs} closed-loop runs of {DURATION_S:g} s in {time.perf_counter() - started:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
