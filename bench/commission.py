"""Commissioning over eight plants that differ from the gateway's config (issue 27).

    .venv/bin/python -m bench.commission

Each plant is a simulated crane with its own true parameters (`cranegw demo --commission --plant`, lockstep,
DBC), commissioned by a gateway that starts from its config's values:
- the lab plants: the built-in defaults (the paper's crane);
- the industrial plant: config/industrial.yaml without its bridge and hoist.
One plant is a double pendulum (a hook, the load on its rigging below): its true l_eff is its primary mode's
g/ω1², its payload the hook and the load, and the second frequency is shown beside the two-mode theory's.
The plants' sensors keep their quantisation and add noise: 0.01° on the swing, 5 µm on the encoder (the
industrial one 50 µm). Each plant's rope is written as the rope plus a 0.1 m hook. The model is a single
pendulum, so the plant's rope length is l_eff = rope + 0.1 m.

The goals on what is identified:
- l_eff within 1 %;
- M + m within 3 %;
- m within 5 %;
- fr0 within 10 %;
- the swing sensor's zero within 0.02°.

The goals on the move that follows:
- settling time ts and θmax within 5 % of the same move with the true config;
- residual swing < 0.5°;
- at most 120 s of crane time on the lab crane.

Beside each plant, the same move with the uncommissioned config: what commissioning buys. And every planner
on the double pendulum, tuned to its primary mode, beside the single pendulum of that length.
"""

from __future__ import annotations

import asyncio
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench import command_line, verdict
from cranegw.cli.commission import (
    GOALS,
    RESIDUAL_SWING_GOAL_DEG,
    VALIDATION_TOLERANCE,
    errors_against,
    frequencies,
    true_values,
)
from cranegw.cli.demo import run_commission_demo, run_demo
from cranegw.config import Config, config_from_mapping, config_to_mapping, load_config, with_overrides

ROOT = Path(__file__).resolve().parents[1]
HOOK_M = 0.1
LAB_TIME_GOAL_S = 120.0
LAB_NOISE = {"angle_noise_deg": 0.01, "position_noise_m": 5e-6}


@dataclass(frozen=True)
class Plant:
    name: str
    crane: dict[str, float]     # the true crane.* (rope: without the hook)
    offset_deg: float
    industrial: bool = False
    source: str = "lab-heavy.yaml"     # a shipped plant (config/plants/), for a plant without its own crane keys


PLANTS = (
    Plant("lab-heavy (config/plants/lab-heavy.yaml)", {}, 0.3),
    Plant("light: M, m, fr0 −50 %, rope 0.4 m", {"trolley_mass_kg": 3.5, "payload_mass_kg": 0.5125,
                                                  "rope_length_m": 0.4, "friction_coulomb_n": 2.2}, -0.3),
    Plant("heavy: M, m, fr0 +50 %, rope 1.5 m", {"trolley_mass_kg": 10.5, "payload_mass_kg": 1.5375,
                                                  "rope_length_m": 1.5, "friction_coulomb_n": 6.6}, 0.3),
    Plant("payload +50 %, rope 0.4 m", {"payload_mass_kg": 1.5375, "rope_length_m": 0.4}, 0.3),
    Plant("trolley +50 %, payload −50 %, fr0 −50 %, rope 1.0 m",
          {"trolley_mass_kg": 10.5, "payload_mass_kg": 0.5125, "rope_length_m": 1.0, "friction_coulomb_n": 2.2}, -0.3),
    Plant("trolley −25 %, payload +25 %, fr0 +25 %, rope 0.8 m",
          {"trolley_mass_kg": 5.25, "payload_mass_kg": 1.28, "rope_length_m": 0.8, "friction_coulomb_n": 5.5}, 0.3),
    Plant("double pendulum (config/plants/lab-double.yaml): a 0.4 kg hook, 0.25 m rigging", {}, 0.3,
          source="lab-double.yaml"),
    Plant("industrial: M +30 %, m −30 %, fr0 +40 %, rope 8 m",
          {"trolley_mass_kg": 2600.0, "payload_mass_kg": 3500.0, "rope_length_m": 8.0, "friction_coulomb_n": 700.0},
          0.3, industrial=True),
)


def gateway_config(plant: Plant) -> Config:
    """The config the gateway starts from."""
    if not plant.industrial:
        return Config()
    data = config_to_mapping(load_config(ROOT / "config" / "industrial.yaml"))
    data["axes"] = {}
    data["hoist"]["drive"] = "none"
    return config_from_mapping(data, "config/industrial.yaml without its bridge and hoist")


def plant_config(plant: Plant) -> Config:
    """The simulated crane's true parameters."""
    if not plant.crane:
        return load_config(ROOT / "config" / "plants" / plant.source)
    base = gateway_config(plant)
    crane = {**plant.crane, "rope_length_m": plant.crane["rope_length_m"] + HOOK_M}
    noise = {"angle_noise_deg": 0.01, "position_noise_m": 5e-5} if plant.industrial else LAB_NOISE
    return with_overrides(base, crane=crane, sim={"sensors": {**config_to_mapping(base.sim.sensors), **noise,
                                                              "angle_offset_deg": plant.offset_deg}})


def plan(plant: Plant) -> tuple[tuple[float, float], float, float, float]:
    """The commissioning range (m), the speed cap, and the validation move's target (m) and duration (s)."""
    if plant.industrial:
        return (-0.4, 24.0), 0.8, 10.0, 60.0
    return (-0.05, 1.0), 0.8, 0.6, 15.0


def run(index: int) -> dict[str, Any]:
    plant = PLANTS[index]
    cfg, truth_cfg = gateway_config(plant), plant_config(plant)
    bounds, cap, target, duration = plan(plant)
    started = time.process_time()
    result = asyncio.run(run_commission_demo(cfg, truth_cfg, bounds, cap))
    out: dict[str, Any] = {"plant": plant.name, "result": result}
    if result["state"] != "done":
        out["cpu_s"] = time.process_time() - started
        return out
    truth = true_values(truth_cfg)
    found = {key: entry["value"] for key, entry in result["identified"].items()}
    leaves = {key.split(".")[1]: value for key, value in found.items()}
    true_leaves = {key.split(".")[1]: truth[key] for key in found}
    moves = {}
    configs = (("commissioned", with_overrides(cfg, crane=leaves)), ("true", with_overrides(cfg, crane=true_leaves)),
               ("defaults", cfg))
    for name, c in configs:
        moves[name] = asyncio.run(run_demo(c, target, duration, plant=truth_cfg)).metrics.as_dict()
    out.update(errors=errors_against(result, truth), moves=moves, target=target, cpu_s=time.process_time() - started,
               frequencies=frequencies(result, truth_cfg))
    return out


DOUBLE_PLANNERS = ("reference", "sun-fang", "sun-fang-measured", "zv", "zvd")


def double_pendulum_move(planner: str) -> dict[str, Any]:
    """`cranegw simulate` (closed loop) of the 0.6 m move with `planner` tuned to the lab-double plant's primary
    mode (crane.rope_length_m = g/ω1², the payload the hook and the load), on that plant and on a single
    pendulum of the primary's length."""
    from cranegw.analysis.simulation import simulate
    from cranegw.core.physics import double_pendulum_frequencies

    c = load_config(ROOT / "config" / "plants" / "lab-double.yaml").crane
    primary, second = double_pendulum_frequencies(c.rope_length_m, c.rigging_length_m, c.hook_mass_kg,
                                                  c.payload_mass_kg, c.gravity_m_s2)
    tuned = with_overrides(Config(), planner={"kind": planner}, crane={
        "rope_length_m": c.gravity_m_s2 / primary ** 2, "payload_mass_kg": c.payload_mass_kg + c.hook_mass_kg})
    double = with_overrides(tuned, crane={"hook_mass_kg": c.hook_mass_kg, "rigging_length_m": c.rigging_length_m},
                            sim={"rope_length_m": c.rope_length_m, "payload_mass_kg": c.payload_mass_kg})
    return {"planner": planner, "primary_rad_s": primary, "second_rad_s": second,
            "primary_length_m": tuned.crane.rope_length_m,
            "single": simulate(tuned, (0.6,), 15.0).metrics.as_dict(),
            "double": simulate(double, (0.6,), 15.0).metrics.as_dict()}


def _pct(row: dict[str, Any]) -> str:
    return f"{row['relative_error'] * 100:+.2f} %"


def _fmt(value: Any, spec: str = ".3f") -> str:
    return "—" if value is None else format(value, spec)


def main() -> int:
    started = time.perf_counter()
    workers = max(1, min(2, os.cpu_count() or 1))
    with ProcessPoolExecutor(max_workers=workers) as pool:
        doubles = pool.map(double_pendulum_move, DOUBLE_PLANNERS)
        rows = list(pool.map(run, range(len(PLANTS))))
        doubles = list(doubles)
    wall = time.perf_counter() - started
    print("`cranegw demo --commission --plant` in lockstep (DBC) on each plant; the gateway starts from its "
          "config (the lab: the built-in defaults; industrial: config/industrial.yaml, one axis, no hoist). "
          "Errors: identified − true.\n")
    print("| plant | crane time (s) | l_eff | M + m | m | fr0 | zero (°) | goals |")
    print("|---|---|---|---|---|---|---|---|")
    met = total = 0
    for row in rows:
        result = row["result"]
        if "errors" not in row:
            print(f"| {row['plant']} | — | failed in step {result['step']}: {result['error']} | | | | | MISSED |")
            total += 1
            continue
        e = row["errors"]
        verdicts = []
        for key in ("crane.rope_length_m", "total_mass_kg", "crane.payload_mass_kg", "crane.friction_coulomb_n",
                    "crane.swing_sensor_zero_deg"):
            kind, bound = GOALS[key]
            figure = abs(e[key]["relative_error"] if kind == "relative" else e[key]["error"])
            verdicts.append(verdict(figure, bound))
        if "industrial" not in row["plant"]:
            verdicts.append(verdict(result["crane_time_s"], LAB_TIME_GOAL_S))
        total += len(verdicts)
        met += sum(v == "met" for v in verdicts)
        missed = [v for v in verdicts if v != "met"]
        print(f"| {row['plant']} | {result['crane_time_s']:.1f} | {_pct(e['crane.rope_length_m'])} | "
              f"{_pct(e['total_mass_kg'])} | {_pct(e['crane.payload_mass_kg'])} | "
              f"{_pct(e['crane.friction_coulomb_n'])} | "
              f"{e['crane.swing_sensor_zero_deg']['error']:+.4f} | {'met' if not missed else '; '.join(missed)} |")
    print("\nThe move that follows (lab 0.6 m, 15 s; industrial 10 m, 60 s) with the identified config, with the "
          "true config, and with the uncommissioned one:\n")
    print("| plant | ts (s): identified / true / uncommissioned | θmax (°): identified / true / uncommissioned | "
          "residual swing (°): identified / true / uncommissioned | goals |")
    print("|---|---|---|---|---|")
    for row in rows:
        if "moves" not in row:
            continue
        ours, true, base = row["moves"]["commissioned"], row["moves"]["true"], row["moves"]["defaults"]
        verdicts = []
        for index in ("ts_s", "theta_max_deg"):
            if ours.get(index) is None or true.get(index) is None:
                verdicts.append(f"{index}: did not settle, MISSED")
            else:
                verdicts.append(verdict(abs(ours[index] - true[index]) / true[index], VALIDATION_TOLERANCE))
        verdicts.append(verdict(ours["residual_swing_deg"], RESIDUAL_SWING_GOAL_DEG))
        total += len(verdicts)
        met += sum(v == "met" for v in verdicts)
        missed = [v for v in verdicts if v != "met"]
        print(f"| {row['plant']} | {_fmt(ours.get('ts_s'), '.2f')} / {_fmt(true.get('ts_s'), '.2f')} / "
              f"{_fmt(base.get('ts_s'), '.2f')} | {ours['theta_max_deg']:.3f} / {true['theta_max_deg']:.3f} / "
              f"{base['theta_max_deg']:.3f} | {ours['residual_swing_deg']:.3f} / {true['residual_swing_deg']:.3f} / "
              f"{base['residual_swing_deg']:.3f} | {'met' if not missed else '; '.join(missed)} |")
    print("\nThe swing's frequencies (rad/s), found / theory (the pendulum or the double pendulum hanging from a "
          "fixed point; a second frequency without a rigging is the trolley's own loop under the load's swing):\n")
    print("| plant | primary | second | damping ratio |")
    print("|---|---|---|---|")
    for row in rows:
        if "frequencies" in row:
            f = row["frequencies"]
            second = "none found" if f["second_rad_s"] is None else f"{f['second_rad_s']:.3f}"
            theory = "—" if f["true_second_rad_s"] is None else f"{f['true_second_rad_s']:.3f}"
            print(f"| {row['plant']} | {f['primary_rad_s']:.4f} / {f['true_primary_rad_s']:.4f} | {second} / "
                  f"{theory} | {f['damping_ratio']:.4f} |")
    d = doubles[0]
    print(f"\nEvery planner on the double pendulum (config/plants/lab-double.yaml: modes {d['primary_rad_s']:.3f} and "
          f"{d['second_rad_s']:.3f} rad/s), tuned to its primary mode (crane.rope_length_m = g/ω1² = "
          f"{d['primary_length_m']:.4f} m): the 0.6 m move, closed loop (`cranegw simulate`), beside the same "
          "planner on a single pendulum of that length. No goal: what the second mode adds.\n")
    print("| planner | ts (s): single / double | θmax (°): single / double | residual swing (°): single / double |")
    print("|---|---|---|---|")
    for d in doubles:
        a, b = d["single"], d["double"]
        print(f"| {d['planner']} | {_fmt(a.get('ts_s'), '.2f')} / {_fmt(b.get('ts_s'), '.2f')} | "
              f"{a['theta_max_deg']:.3f} / {b['theta_max_deg']:.3f} | {a['residual_swing_deg']:.4f} / "
              f"{b['residual_swing_deg']:.4f} |")
    print("\nGoals (issue 27): l_eff within 1 %, M + m within 3 %, m within 5 %, fr0 within 10 %, the swing zero "
          "within 0.02°, at most 120 s of crane time on the lab crane; the move after: ts and θmax within 5 % of "
          "the true config's, residual swing < 0.5°. \"—\": did not settle within the move's duration.")
    print(f"goals met: {met} of {total}")
    cpu = sum(row["cpu_s"] for row in rows)
    print(f"\n{len(PLANTS)} plants and {len(DOUBLE_PLANNERS)} double-pendulum moves in {wall:.0f} s on {workers} "
          f"worker processes ({cpu:.0f} s of CPU in the plants).")
    print(command_line("bench.commission"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
