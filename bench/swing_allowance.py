"""The swing allowance of the leg planner (docs/ZONES.md): how far the simulated load gets from the planned
trolley, against the bound l·k·a/g the planner inflates the zones' footprints by (k = 2 with a planner that
damps or shapes the swing, 5 with the bare reference), and the time a leg takes to plan.

    .venv/bin/python -m bench.swing_allowance

Closed loop in lockstep (`devtools.harness.CoreRig`: the gateway and the simulated drive, frame by frame), a
rest-to-rest move per scenario, no zones: for every tick the load's point (its swing included) against the
planner's trolley setpoint, |p − x_c| / l, in units of a_peak/g for the leg's peak planned acceleration; and
how far the load gets ahead of the positioning reference along the line. Goal: the largest ratio below the
planner's bound k, every scenario.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from cranegw.config import load_config, with_overrides
from cranegw.core.path import SWING_FACTOR, UNDAMPED_SWING_FACTOR, PathSetup, peak_acceleration, plan_leg
from cranegw.core.scurve import reference_curve
from cranegw.core.zones import config_zones
from devtools.harness import CoreRig

ROOT = Path(__file__).resolve().parents[1]
# config, planner, start rope (m), move (m per axis), rope target (m) or None, run (s)
SCENARIOS = (
    ("hoist.yaml", "sun-fang", 1.2, (1.5,), None, 15.0),
    ("hoist.yaml", "sun-fang", 1.2, (1.5,), 0.4, 15.0),
    ("hoist.yaml", "sun-fang-measured", 1.2, (1.5,), None, 15.0),
    ("hoist.yaml", "zv", 1.2, (1.5,), None, 15.0),
    ("hoist.yaml", "zvd", 0.4, (1.8,), None, 15.0),
    ("hoist.yaml", "reference", 1.2, (1.5,), None, 15.0),
    ("bridge-hoist.yaml", "sun-fang", 1.2, (1.5, 0.75), None, 15.0),
    ("industrial.yaml", "sun-fang", 18.0, (20.0, 10.0), None, 60.0),
    ("industrial.yaml", "zvd", 18.0, (20.0, 10.0), 6.0, 60.0),
)


def measure(name: str, planner: str, rope: float, move: tuple[float, ...], hoist: float | None, run_s: float
            ) -> dict[str, float]:
    cfg = load_config(ROOT / "config" / name)
    cfg = with_overrides(cfg, planner={"kind": planner}, crane={"rope_length_m": rope}, zones=[])
    rig = CoreRig(cfg)
    rig.run(0.05)
    rig.request("enable")
    rig.run(0.1)
    target = dict(zip(rig.gw.axis_names, move, strict=True))
    if hoist is not None:
        target["hoist"] = hoist
    reply = rig.request("move", target)
    if not reply["ok"]:
        raise RuntimeError(f"{name} {planner}: {reply['error']}")
    length = math.hypot(*move)
    direction = [x / length for x in move]
    a_peak = peak_acceleration(rig.gw.law.planner.reference.curve, length)
    ratio = ahead = 0.0
    for _ in range(round(run_s / rig.period)):
        rig.step()
        model, planner_ = rig.drive.model, rig.gw.law.planner
        if hasattr(model, "positions"):
            (tx, ty), (x, y) = model.swing_angles, model.positions
            load = [x + model.rope_length * math.sin(tx) * math.cos(ty), y + model.rope_length * math.sin(ty)]
        else:
            load = [model.trolley_position + model.rope_length * math.sin(model.swing_angle)]
        planned = [sp.position for sp in planner_.setpoints]
        reference = [x for x, _, _ in planner_.reference.sample(planner_.last_time)]
        ratio = max(ratio, math.hypot(*(p - c for p, c in zip(load, planned, strict=True))) / model.rope_length)
        ahead = max(ahead, sum((p - r) * u for p, r, u in zip(load, reference, direction, strict=True)))
    return {"a_peak": a_peak, "ratio": ratio / (a_peak / cfg.crane.gravity_m_s2), "ahead": ahead}


def plan_time_us(name: str, start: tuple[float, ...], target: tuple[float, ...], rope0: float, rope1: float
                 ) -> tuple[float, tuple[str, ...]]:
    cfg = load_config(ROOT / "config" / name)
    setup, zones = PathSetup.of(cfg, reference_curve(cfg.planner.reference)), config_zones(cfg)
    count = 200
    began = time.perf_counter()
    for _ in range(count):
        plan = plan_leg(setup, zones, start, target, rope0, rope1)
    return (time.perf_counter() - began) / count * 1e6, plan.zones_crossed


def main() -> int:
    print("| crane | planner | rope (m) | move (m) | rope target (m) | a_peak (m/s²) | max \\|p − x_c\\|/l in a_peak/g "
          "| bound k | load ahead of the reference (m) | goal |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    missed = 0
    for name, planner, rope, move, hoist, run_s in SCENARIOS:
        figures = measure(name, planner, rope, move, hoist, run_s)
        bound = UNDAMPED_SWING_FACTOR if planner == "reference" else SWING_FACTOR
        met = figures["ratio"] < bound
        missed += not met
        print(f"| {name} | {planner} | {rope:g} | {' × '.join(f'{m:g}' for m in move)} | "
              f"{'—' if hoist is None else f'{hoist:g}'} | {figures['a_peak']:.3f} | {figures['ratio']:.2f} | "
              f"{bound:g} | {figures['ahead']:.3f} | {'met' if met else 'MISSED'} |")
    print()
    for name, start, target, rope0, rope1 in (("hoist.yaml", (0.0,), (1.5,), 1.4, 1.4),
                                              ("bridge-hoist.yaml", (0.0, 0.0), (1.6, 1.0), 1.4, 1.3),
                                              ("industrial.yaml", (0.0, 0.0), (20.0, 10.0), 18.0, 18.0),
                                              ("hoist.yaml", (0.0,), (0.2,), 1.4, 1.4)):
        micro, crossed = plan_time_us(name, start, target, rope0, rope1)
        print(f"plan_leg, {name} {start} → {target}, rope {rope0:g} → {rope1:g} m, zones crossed "
              f"{', '.join(crossed) or 'none'}: {micro:.0f} µs")
    print("\ncommand: python -m bench.swing_allowance")
    return 1 if missed else 0


if __name__ == "__main__":
    sys.exit(main())
