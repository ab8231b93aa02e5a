"""Force chatter at standstill: the paper's law beside each remedy, side by side (docs/CONTROL.md).

    .venv/bin/python -m bench.chatter

The paper's crane and gains, the 0.6 m move, closed loop for 20 s with 10 µm encoder counts and a 0.01°
swing sensor; from the settling time ts to the end: the total variation of Fa per 6 s and its reversals
beyond ±0.05 N, with ts and the final error, for the planners whose force the remedies change.
"""

from __future__ import annotations

import sys

from bench import command_line
from bench.control_quality import CHATTER_TV_N, POSITION_ERROR_M, run_one
from cranegw.config import Config, with_overrides
from cranegw.core.metrics import format_value

PLANNERS = ("zv", "sun-fang", "sun-fang-measured")
# label: (friction feed-forward, velocity estimator, swing-angle fusion time constant)
VARIANTS: dict[str, tuple[str, str, float]] = {
    "the paper's law: feed-forward on the measured ẋ (filtered difference)": ("measured", "difference", 0.0),
    "feed-forward on the planned ẋc": ("planned", "difference", 0.0),
    "velocity observer, feed-forward on the measured ẋ": ("measured", "observer", 0.0),
    "feed-forward on ẋc + velocity observer": ("planned", "observer", 0.0),
    "… + swing angle fused with the swing rate (the built-in defaults)": ("planned", "observer", 1.0),
}


def variant_config(friction: str, estimator: str, fusion_s: float, planner: str) -> Config:
    return with_overrides(Config(), planner={"kind": planner, "swing_angle_filter_s": fusion_s},
                          controller={"friction_compensation": friction, "velocity_estimator": estimator})


def main(argv: list[str] | None = None) -> int:
    print("| remedy | planner | Fa variation at standstill (N per 6 s) | reversals | ts (s) | xf − pr (mm) | "
          "goal |")
    print("|---|---|---|---|---|---|---|")
    for label, (friction, estimator, fusion_s) in VARIANTS.items():
        for planner in PLANNERS:
            run = run_one(variant_config(friction, estimator, fusion_s, planner))
            m, s = run.metrics, run.standstill
            ok = (s.variation_n_per_6s is not None and s.variation_n_per_6s < CHATTER_TV_N and s.reversals == 0
                  and abs(m.final_error_m) <= POSITION_ERROR_M)
            print(f"| {label} | {planner} | {format_value(s.variation_n_per_6s, 2)} | "
                  f"{'—' if s.reversals is None else s.reversals} | {format_value(m.ts_s, 2)} | "
                  f"{m.final_error_m * 1000:.4f} | {'met' if ok else 'MISSED'} |")
    print(f"\ngoal (issue 18): variation < {CHATTER_TV_N:g} N per 6 s, no reversal once settled, "
          f"|xf − pr| ≤ {POSITION_ERROR_M * 1000:g} mm")
    print(command_line("bench.chatter", argv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
