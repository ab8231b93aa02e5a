"""Every planner's Table-I indices on the paper's 0.6 m move, kinematic and closed loop, beside Table I.

    .venv/bin/python -m bench.paper

Kinematic: the paper's simulation (the planned acceleration substituted into (4); Fa is the force (1)
and (3) would need). Closed loop: the PD controller with the paper's gains and law (config/paper.yaml:
friction feed-forward on the measured velocity) driving the nonlinear model through the simulated
sensors. 15 s, as the paper's ∫Fa² dt.
"""

from __future__ import annotations

import sys

from bench.control_quality import PAPER_HEADER as HEADER
from bench.control_quality import ROOT, _row
from cranegw.analysis.simulation import simulate
from cranegw.config import load_config, with_overrides
from cranegw.core.metrics import PAPER_TABLE_I, format_value

PLANNERS = ("reference", "zv", "zvd", "sun-fang", "sun-fang-measured")


def main(argv: list[str] | None = None) -> int:
    cfg = load_config(ROOT / "config" / "paper.yaml")
    for kinematic in (True, False):
        print(f"**{'kinematic (the paper’s simulation)' if kinematic else 'closed loop (PD, paper gains)'}**\n")
        print(HEADER)
        for p in PLANNERS:
            print(_row(p, simulate(with_overrides(cfg, planner={"kind": p}), 0.6, 15.0, kinematic).metrics))
        print()
    print("**the paper's Table I (experiment)**\n")
    print(HEADER)
    for name, row in PAPER_TABLE_I.items():
        print(f"| {name} | {format_value((row['xf_m'] - 0.6) * 1000, 0)} | {row['theta_max_deg']:.2f} | "
              f"{row['ts_s']:.1f} | {row['force_max_n']:.2f} | {row['force_sq_integral_n2s']:.1f} | — |")
    print("\ncommand: python -m bench.paper")
    return 0


if __name__ == "__main__":
    sys.exit(main())
