"""A reproducible search for the fast-settling tuning of `sun-fang-measured` on the paper's crane.

    .venv/bin/python -m bench.tune [--seed 18] [--random 16] [--refine 24] [--start FILE] [--write FILE]

Searched: the S-curve (47) — its shape k2 = 2·ka/kv² and time shift ε, with k1 = 2·ka/kv then the largest
that keeps the reference within the crane's limits on the 0.6 m move, the peak velocity, acceleration and
jerk of the paper's S-curve on it (`bench.bound`): a faster crane is not a better tuning, and the bound
is for those limits —, the swing-elimination damping ζ (λ = 2ζ·√(g·l)), the invariant filter of
`sun-fang-measured`, and the acceleration feed-forward on/off. The config is written as kv, ka, ε.

Objective (minimised): the worst settling time over the scenarios as a ratio to the minimum-time bound at
the candidate's own nominal θmax, over the eight scenarios of bench.control_quality without the gust
(the bound knows no gust; the gust is reported). Constraints, each a penalty of 10 on the objective:
every scenario settles with residual swing < 0.5° and Fa within the force limit; nominal, the force at
standstill varies < 2 N per 6 s with no reversal and |xf − pr| ≤ 0.1 mm.

Search: a start candidate (issue 8's tuning, or `--start FILE`), `--random` candidates drawn uniformly
(seeded), then `--refine` steps of a (1+1) evolution strategy around the best (seeded, step size halved
after four failures in a row). It is a local search: a longer one is not always better, so a long search
starts from the shipped tuning and can only improve on it. The default budget runs in about a minute
here; the lead's long search: `--random 64 --refine 192 --start config/tuned-fast-settling.yaml`.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from bench import command_line
from bench.bound import MoveLimits, move_limits, reference_peaks
from bench.control_quality import (
    BOUND_RATIO,
    CHATTER_TV_N,
    POSITION_ERROR_M,
    RESIDUAL_SWING_DEG,
    SCENARIOS,
    TARGET_M,
    Bounds,
    Run,
    ratio,
    run_one,
    scenario_config,
)
from cranegw.config import Config, ConfigError, config_from_mapping, load_config
from cranegw.core.metrics import format_value

PLANNER = "sun-fang-measured"
GUST = "gust 0.15 N·s at 3 s"
SEARCHED = [s for s in SCENARIOS if s != GUST]
PENALTY = 10.0
# name: (low, high) of each continuous parameter
SPACE: dict[str, tuple[float, float]] = {
    "k2_per_m": (0.2, 8.0),
    "epsilon": (1.0, 4.0),
    "swing_damping": (0.25, 2.0),
    "invariant_filter_s": (0.3, 3.0),
}
FEEDFORWARD = ("on", "off")


@dataclass
class Candidate:
    values: dict[str, float]
    feedforward: str
    k1_per_s: float = math.nan

    @classmethod
    def from_config(cls, cfg: Config) -> Candidate:
        """The searched values of a `sun-fang-measured` config (λ as ζ at the configured rope)."""
        p, crane = cfg.planner, cfg.crane
        ref = p.reference
        k2 = 2.0 * ref.ka_m_s2 / ref.kv_m_s ** 2 if ref.kv_m_s is not None else ref.k2_per_m
        zeta = p.swing_damping if p.swing_damping is not None else (
            p.swing_gain / (2.0 * math.sqrt(crane.gravity_m_s2 * crane.rope_length_m)))
        return cls({"k2_per_m": k2, "epsilon": ref.epsilon, "swing_damping": zeta,
                    "invariant_filter_s": p.invariant_filter_s}, cfg.controller.acceleration_feedforward)

    def fit(self, limits: MoveLimits) -> Candidate:
        """k1 as large as the limits allow: the reference scales in time with k1 at fixed k2 and ε (velocity
        ∝ k1, acceleration ∝ k1², jerk ∝ k1³)."""
        unit = config_from_mapping({"planner": {"reference": {"k1_per_s": 1.0, "k2_per_m": self.values["k2_per_m"],
                                                              "epsilon": self.values["epsilon"]}}})
        v, a, j = reference_peaks(unit, TARGET_M)
        scale = min(limits.velocity_m_s / v, math.sqrt(limits.acceleration_m_s2 / a),
                    (limits.jerk_m_s3 / j) ** (1 / 3))
        self.k1_per_s = scale * (1.0 - 1e-6)
        return self

    @property
    def bounds(self) -> tuple[float, float]:
        """(kv, ka) of the S-curve: kv = k1/k2, ka = k1²/(2·k2)."""
        k1, k2 = self.k1_per_s, self.values["k2_per_m"]
        return k1 / k2, k1 * k1 / (2.0 * k2)

    def config(self) -> Config:
        v = self.values
        kv, ka = self.bounds
        return config_from_mapping({
            "planner": {"kind": PLANNER, "swing_damping": v["swing_damping"],
                        "invariant_filter_s": v["invariant_filter_s"],
                        "reference": {"kv_m_s": kv, "ka_m_s2": ka, "epsilon": v["epsilon"]}},
            "controller": {"acceleration_feedforward": self.feedforward}}, "<bench.tune>")

    def describe(self) -> str:
        v = self.values
        kv, ka = self.bounds
        return (f"kv = {kv:.4f} m/s, ka = {ka:.4f} m/s² (k2 = {v['k2_per_m']:.3f}/m), ε = {v['epsilon']:.3f}, "
                f"ζ = {v['swing_damping']:.3f}, invariant filter {v['invariant_filter_s']:.3f} s, "
                f"acceleration feed-forward {self.feedforward}")


@dataclass
class Evaluation:
    objective: float
    why: str
    runs: dict[str, Run]
    bound_s: float | None


class Tuner:
    def __init__(self) -> None:
        paper = Config()
        self.limits = move_limits(paper)
        self.bounds = Bounds(self.limits, paper)
        self.evaluations = 0

    def evaluate(self, candidate: Candidate, scenarios: list[str] = SEARCHED) -> Evaluation:
        self.evaluations += 1
        try:
            cfg = candidate.config()
        except ConfigError as exc:
            return Evaluation(math.inf, f"invalid: {exc.problems[0]}", {}, None)
        runs: dict[str, Run] = {}
        penalties: list[str] = []
        for scenario in ["nominal"] + [s for s in scenarios if s != "nominal"]:
            try:
                run = runs[scenario] = run_one(scenario_config(cfg, SCENARIOS[scenario]))
            except (ValueError, OverflowError) as exc:  # the closed loop diverged (non-finite state)
                return Evaluation(math.inf, f"{scenario}: unstable ({exc})", runs, None)
            m = run.metrics
            if m.ts_s is None or m.residual_swing_deg >= RESIDUAL_SWING_DEG:
                penalties.append(f"{scenario}: residual swing {m.residual_swing_deg:.3f}°")
            if m.force_max_n > cfg.controller.force_limit_n:
                penalties.append(f"{scenario}: Fa,max {m.force_max_n:.1f} N")
            if scenario == "nominal":
                s = run.standstill
                if (s.variation_n_per_6s is None or s.variation_n_per_6s >= CHATTER_TV_N or s.reversals
                        or abs(m.final_error_m) > POSITION_ERROR_M):
                    penalties.append(f"standstill: {format_value(s.variation_n_per_6s, 2)} N per 6 s, "
                                     f"{s.reversals} reversals, error {m.final_error_m * 1000:.3f} mm")
        bound = self.bounds.for_planner({("nominal", PLANNER): runs["nominal"]}, PLANNER)
        ratios = [ratio(runs[s], bound) for s in scenarios]
        worst = max(PENALTY if r is None else r for r in ratios)
        return Evaluation(worst + PENALTY * bool(penalties), "; ".join(penalties), runs, bound)


def draw(rng: random.Random, limits: MoveLimits) -> Candidate:
    return Candidate({k: rng.uniform(lo, hi) for k, (lo, hi) in SPACE.items()}, rng.choice(FEEDFORWARD)).fit(limits)


def mutate(rng: random.Random, best: Candidate, sigma: float, limits: MoveLimits) -> Candidate:
    values = {}
    for k, (lo, hi) in SPACE.items():
        values[k] = min(hi, max(lo, best.values[k] + rng.gauss(0.0, sigma * (hi - lo))))
    feedforward = best.feedforward if rng.random() > 0.1 else rng.choice(FEEDFORWARD)
    return Candidate(values, feedforward).fit(limits)


def search(seed: int, n_random: int, n_refine: int, start: Candidate | None = None, log=print
           ) -> tuple[Candidate, Evaluation, Tuner]:
    rng = random.Random(seed)
    tuner = Tuner()
    best, best_eval = None, None
    # the first candidate (by default issue 8's tuning: the paper's k2, ε = 2, λ = 2.25 as ζ), its k1 fitted
    # to the limits: the search never returns anything worse
    issue_8 = {"k2_per_m": 0.48, "epsilon": 2.0, "swing_damping": 2.25 / (2.0 * math.sqrt(9.8 * 0.75)),
               "invariant_filter_s": 1.5}
    start = (start or Candidate(issue_8, "on")).fit(tuner.limits)
    pool = [start] + [draw(rng, tuner.limits) for _ in range(n_random)]
    for i, cand in enumerate(pool):
        ev = tuner.evaluate(cand)
        log(f"  random {i:3d}: J = {ev.objective:7.3f}  {cand.describe()}" + (f"  [{ev.why}]" if ev.why else ""))
        if best_eval is None or ev.objective < best_eval.objective:
            best, best_eval = cand, ev
    sigma, failures = 0.15, 0
    for i in range(n_refine):
        cand = mutate(rng, best, sigma, tuner.limits)
        ev = tuner.evaluate(cand)
        better = ev.objective < best_eval.objective
        log(f"  refine {i:3d} (σ {sigma:.3f}): J = {ev.objective:7.3f}{' *' if better else ''}  {cand.describe()}"
            + (f"  [{ev.why}]" if ev.why else ""))
        if better:
            best, best_eval, failures = cand, ev, 0
        else:
            failures += 1
            if failures >= 4:
                sigma, failures = sigma / 2.0, 0
    return best, best_eval, tuner


def write_config(path: Path, cand: Candidate, ev: Evaluation, argv: list[str]) -> None:
    """The tuning as found (full precision: the file reproduces the search's figures)."""
    v = cand.values
    kv, ka = cand.bounds
    data = {"planner": {"kind": PLANNER, "swing_damping": v["swing_damping"],
                        "invariant_filter_s": v["invariant_filter_s"],
                        "reference": {"kv_m_s": kv, "ka_m_s2": ka, "epsilon": v["epsilon"]}},
            "controller": {"acceleration_feedforward": cand.feedforward}}
    worst = max(r for s in SEARCHED if (r := ratio(ev.runs[s], ev.bound_s)) is not None)
    header = (f"# The paper's crane tuned for settling time by `{command_line('bench.tune', argv)[9:]}`\n"
              "# (seeded; objective and constraints: bench/tune.py). Worst settling time over the scenarios\n"
              f"# without the gust: {worst:.2f} × the minimum-time bound at its θmax ({ev.bound_s:.3f} s,\n"
              "# bench.bound);"
              " every scenario: docs/BENCHMARKS.md. The S-curve stays within the limits of the paper's\n"
              "# S-curve on the 0.6 m move; λ = 2ζ·√(g·l) follows the rope length. Keys not given keep the built-in\n"
              "# values.\n")
    path.write_text(header + yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=18)
    parser.add_argument("--random", type=int, default=16, help="candidates drawn at random")
    parser.add_argument("--refine", type=int, default=24, help="refinement steps around the best")
    parser.add_argument("--start", type=Path, help="a sun-fang-measured config to start from")
    parser.add_argument("--write", type=Path, help="write the best tuning as a config file")
    args = parser.parse_args(argv)
    argv = sys.argv[1:] if argv is None else argv
    started = time.perf_counter()
    start = Candidate.from_config(load_config(args.start)) if args.start else None
    best, ev, tuner = search(args.seed, args.random, args.refine, start)
    print(f"limits (the paper's S-curve on the {TARGET_M:g} m move): {tuner.limits.describe()}")
    final = tuner.evaluate(best, list(SCENARIOS))
    print(f"\nbest: {best.describe()}\nobjective {ev.objective:.3f}" + (f" (penalised: {ev.why})" if ev.why else ""))
    print(f"bound at its nominal θmax {final.runs['nominal'].metrics.theta_max_deg:.2f}°: {final.bound_s:.3f} s\n")
    print("| scenario | ts (s) | ts / bound | θmax (°) | residual swing (°) | Fa,max (N) | Fa variation at standstill "
          "(N per 6 s) | reversals | xf − pr (mm) | ts ≤ 1.2 × bound |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for scenario in SCENARIOS:
        run = final.runs[scenario]
        m, s, r = run.metrics, run.standstill, ratio(run, final.bound_s)
        print(f"| {scenario} | {format_value(m.ts_s, 2)} | {format_value(r, 2)} | {m.theta_max_deg:.2f} | "
              f"{m.residual_swing_deg:.3f} | {m.force_max_n:.2f} | {format_value(s.variation_n_per_6s, 2)} | "
              f"{'—' if s.reversals is None else s.reversals} | {m.final_error_m * 1000:.4f} | "
              f"{'met' if r is not None and r <= BOUND_RATIO else 'MISSED'} |")
    if args.write:
        write_config(args.write, best, final, argv)
        print(f"\nwrote {args.write}")
    print(f"\n{tuner.evaluations} evaluations in {time.perf_counter() - started:.0f} s")
    print(command_line("bench.tune", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
