"""Each axis's own view of the config: the one-axis sections with that axis's `axes.<name>` entries applied.

The trolley of a one-axis crane sees the sections themselves (the very objects): nothing changes for it.
"""

from __future__ import annotations

import dataclasses
import math

from cranegw.config.schema import (
    AXES,
    AxisConfig,
    Config,
    ControllerConfig,
    CraneConfig,
    LimitsConfig,
    PlannerConfig,
    SensorConfig,
)

TROLLEY, BRIDGE = AXES


def axis_names(cfg: Config) -> tuple[str, ...]:
    """("trolley",) or, with an `axes.bridge` entry, ("trolley", "bridge")."""
    return AXES if BRIDGE in cfg.axes else (TROLLEY,)


def _entry(cfg: Config, name: str) -> AxisConfig:
    return cfg.axes.get(name, AxisConfig())


def _changes(entry: AxisConfig, pairs: tuple[tuple[str, str], ...]) -> dict:
    return {target: getattr(entry, source) for source, target in pairs if getattr(entry, source) is not None}


def carriage_mass_kg(cfg: Config, name: str) -> float:
    """The axis's own carriage: the trolley (M) or the bridge girder (kg)."""
    mass = _entry(cfg, name).carriage_mass_kg
    if mass is not None:
        return mass
    if name == TROLLEY:
        return cfg.crane.trolley_mass_kg
    raise ValueError("axes.bridge.carriage_mass_kg is required")


def axis_crane(cfg: Config, name: str, crane: CraneConfig | None = None) -> CraneConfig:
    """The crane as the axis's drive sees it: `trolley_mass_kg` is what the drive moves besides the payload
    (the trolley; the bridge and the trolley it carries), the friction is the axis's own. `crane`: the
    crane to start from (the believed one by default; the simulated plant's for the simulator)."""
    crane = crane or cfg.crane
    entry = _entry(cfg, name)
    changes = _changes(entry, (("friction_coulomb_n", "friction_coulomb_n"), ("friction_xi_m_s", "friction_xi_m_s"),
                               ("friction_kr_n_s2_m2", "friction_kr_n_s2_m2")))
    if name == BRIDGE:
        changes["trolley_mass_kg"] = carriage_mass_kg(cfg, BRIDGE) + carriage_mass_kg(cfg, TROLLEY)
    elif entry.carriage_mass_kg is not None:
        changes["trolley_mass_kg"] = entry.carriage_mass_kg
    return dataclasses.replace(crane, **changes) if changes else crane


def axis_controller(cfg: Config, name: str) -> ControllerConfig:
    changes = _changes(_entry(cfg, name), (("force_limit_n", "force_limit_n"), ("kp_n_m", "kp_n_m"),
                                           ("kd_n_s_m", "kd_n_s_m")))
    return dataclasses.replace(cfg.controller, **changes) if changes else cfg.controller


def axis_limits(cfg: Config, name: str) -> LimitsConfig:
    changes = _changes(_entry(cfg, name), (("travel_min_m", "travel_min_m"), ("travel_max_m", "travel_max_m"),
                                           ("max_speed_m_s", "max_speed_m_s"),
                                           ("rated_speed_m_s", "rated_speed_m_s")))
    return dataclasses.replace(cfg.limits, **changes) if changes else cfg.limits


def axis_sensors(cfg: Config, name: str) -> SensorConfig:
    changes = _changes(_entry(cfg, name), (("encoder_resolution_m", "encoder_resolution_m"),
                                           ("position_noise_m", "position_noise_m")))
    return dataclasses.replace(cfg.sim.sensors, **changes) if changes else cfg.sim.sensors


def swing_gain_for(planner: PlannerConfig, rope_length_m: float, gravity_m_s2: float) -> float:
    """λ (m/(s·rad)) for a rope length: 2ζ·√(g·l) when `swing_damping` ζ is given, else `swing_gain`.

    Linearised, (6) reads l·θ̈ + λ·θ̇ + g·θ = −ẍr: the loop's damping ratio is λ/(2·√(g·l)), so a fixed λ
    that damps the paper's 0.75 m rope at ζ = 1.47 damps a 3 m rope at 0.74 only."""
    if planner.swing_damping is None:
        return planner.swing_gain
    return 2.0 * planner.swing_damping * math.sqrt(gravity_m_s2 * rope_length_m)


def axis_swing_gain(cfg: Config, name: str, rope_length_m: float | None = None) -> float:
    """λ of an axis's swing-elimination component for a rope length (default crane.rope_length_m): the
    axis's own swing_gain when it has one, else the planner's (`swing_gain_for`); with a hoist and
    `planner.swing_gain_schedule: sqrt`, a configured λ scaled by √(l / crane.rope_length_m)."""
    gain = _entry(cfg, name).swing_gain
    length = cfg.crane.rope_length_m if rope_length_m is None else rope_length_m
    if gain is None:
        if cfg.planner.swing_damping is not None:
            return swing_gain_for(cfg.planner, length, cfg.crane.gravity_m_s2)
        gain = cfg.planner.swing_gain
    if cfg.hoist.drive == "none" or cfg.planner.swing_gain_schedule == "fixed":
        return gain
    return gain * math.sqrt(length / cfg.crane.rope_length_m)


def swing_gain_exponent(cfg: Config, name: str) -> float:
    """e in λ(l) = λ(l0)·(l/l0)^e of an axis while a hoist changes the rope length l (l0 = crane.rope_length_m):
    ½ for λ = 2ζ·√(g·l) and for the `sqrt` schedule, 0 for a fixed λ or a crane without a hoist."""
    if cfg.hoist.drive == "none":
        return 0.0
    if _entry(cfg, name).swing_gain is None and cfg.planner.swing_damping is not None:
        return 0.5
    return 0.5 if cfg.planner.swing_gain_schedule == "sqrt" else 0.0


def field_name(axis: str, key: str) -> str:
    """A per-axis field of a record or trace: the trolley's keeps the one-axis name (`trolley_position_m`,
    `planned_position_m`, `swing_angle_rad`), the bridge's is prefixed (`bridge_position_m`,
    `bridge_planned_position_m`, `bridge_swing_angle_rad`: θy)."""
    if axis == TROLLEY:
        return key
    return f"{axis}_{key.removeprefix('trolley_')}"
