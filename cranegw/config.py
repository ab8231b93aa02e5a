"""The configuration schema: every key, its unit, default and bound, in one place.

The defaults are the paper's crane and gains (Sun & Fang 2013, eq. 46), so `cranegw run` without
`--config` drives the paper's laboratory crane. `config/paper.yaml` states the same values explicitly.
Loading never raises a traceback at a user: every problem is collected into a `ConfigError` whose
message names the key, the value and the bound.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import yaml

PACKAGE_DATA = Path(__file__).resolve().parent / "data"
DEFAULT_DBC = PACKAGE_DATA / "cranegw.dbc"


class _Loader(yaml.SafeLoader):
    """SafeLoader reading numbers as YAML 1.2 does: PyYAML's 1.1 rules make `1e-5` (no dot) a string."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
                  |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
                  |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
                  |[-+]?\.(?:inf|Inf|INF)
                  |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))


class ConfigError(ValueError):
    """A configuration is invalid; `problems` lists every problem found, one line each."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("invalid configuration:\n  " + "\n  ".join(problems))


def _key(default: Any, doc: str, unit: str = "", lo: float | None = None, hi: float | None = None,
         lo_open: bool = False, choices: tuple[str, ...] | None = None) -> Any:
    """A schema field: default, meaning, unit and bounds (inclusive unless `lo_open`)."""
    meta = {"doc": doc, "unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "choices": choices}
    if isinstance(default, (dict, list)):
        return field(default_factory=lambda: type(default)(default), metadata=meta)
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class CraneConfig:
    """The crane as the planner and controller believe it (and the simulated plant, unless overridden)."""

    trolley_mass_kg: float = _key(7.0, "trolley mass M", "kg", 0.01, 1e6, lo_open=True)
    payload_mass_kg: float = _key(1.025, "payload mass m", "kg", 0.0, 1e6, lo_open=True)
    rope_length_m: float = _key(0.75, "rope length l", "m", 0.05, 100.0)
    gravity_m_s2: float = _key(9.8, "gravitational acceleration g", "m/s²", 9.7, 9.9)
    friction_coulomb_n: float = _key(4.4, "girder friction fr0 in fr = fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ", "N", 0.0, 1e5)
    friction_xi_m_s: float = _key(0.01, "friction smoothing speed ξ", "m/s", 1e-5, 10.0)
    friction_kr_n_s2_m2: float = _key(0.5, "friction speed coefficient kr", "N·s²/m²", -1e4, 1e4)


@dataclass(frozen=True)
class ReferenceConfig:
    """The S-shaped positioning reference (47), from (k1, k2) or from the bounds (kv, ka)."""

    k1_per_s: float = _key(1.2, "k1 = 2·ka/kv (ignored when kv and ka are given)", "1/s", 0.0, 100.0, lo_open=True)
    k2_per_m: float = _key(0.48, "k2 = 2·ka/kv² (ignored when kv and ka are given)", "1/m", 0.0, 1e3, lo_open=True)
    epsilon: float = _key(3.5, "time shift ε of (47): the start lies ε/k1 before the acceleration peak",
                          "", 0.5, 50.0)
    kv_m_s: float | None = _key(None, "velocity bound kv; with ka_m_s2 replaces k1, k2", "m/s", 0.0, 20.0,
                                lo_open=True)
    ka_m_s2: float | None = _key(None, "acceleration bound ka; with kv_m_s replaces k1, k2", "m/s²", 0.0,
                                 20.0, lo_open=True)

    @property
    def k1(self) -> float:
        return 2.0 * self.ka_m_s2 / self.kv_m_s if self.kv_m_s and self.ka_m_s2 else self.k1_per_s

    @property
    def k2(self) -> float:
        return 2.0 * self.ka_m_s2 / self.kv_m_s**2 if self.kv_m_s and self.ka_m_s2 else self.k2_per_m


PLANNERS = ("reference", "sun-fang", "sun-fang-measured", "zv", "zvd")


@dataclass(frozen=True)
class PlannerConfig:
    kind: str = _key("sun-fang", "trajectory planner", choices=PLANNERS)
    swing_gain: float = _key(8.0, "swing-elimination gain λ of (9); must satisfy (14): λ > 1/cos(swing_limit)",
                             "m/(s·rad)", 0.0, 1000.0, lo_open=True)
    swing_limit_deg: float = _key(10.0, "largest swing amplitude θmax assumed by the gain check (14)", "°",
                                  0.0, 80.0, lo_open=True)
    substeps: int = _key(1, "RK4 sub-steps of the pendulum model (6) per control period", "", 1, 100)
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    swing_rate_filter_s: float = _key(0.01, "sun-fang-measured: time constant of the measured swing-rate filter",
                                      "s", 0.0, 1.0)
    invariant_filter_s: float = _key(1.5, "sun-fang-measured: time constant with which the position offset "
                                     "left by unmodelled swing is returned to the target", "s", 0.05, 100.0)
    settle_tolerance_m: float = _key(0.001, "a move is settled when |x − target| is within this", "m",
                                     1e-6, 1.0)
    settle_swing_deg: float = _key(0.5, "… and |θ| is within this", "°", 0.0, 10.0)


@dataclass(frozen=True)
class ControllerConfig:
    """Fa = −kp·e − kd·ė + fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ (+ feed-forward), saturated to force_limit_n."""

    kp_n_m: float = _key(250.0, "proportional gain kp", "N/m", 0.0, 1e7)
    kd_n_s_m: float = _key(30.0, "derivative gain kd", "N·s/m", 0.0, 1e6)
    friction_compensation: bool = _key(True, "add the friction feed-forward fr0·tanh(ẋ/ξ) − kr·|ẋ|·ẋ")
    acceleration_feedforward: str = _key(
        "auto", "add (M + m)·ẍc: auto = off for the paper's open-loop planners (paper-faithful), on for "
        "sun-fang-measured, whose swing feedback through the trolley is unstable at λ = 8 without it",
        choices=("auto", "on", "off"))
    velocity_filter_s: float = _key(0.01, "time constant of the trolley-velocity estimate from encoder positions",
                                    "s", 0.0, 1.0)
    force_limit_n: float = _key(60.0, "drive force limit; commands are saturated to ±this", "N", 0.0, 1e6,
                                lo_open=True)


@dataclass(frozen=True)
class LimitsConfig:
    travel_min_m: float = _key(-0.1, "soft travel limit, lower end: targets and positions below are refused",
                               "m", -1e4, 1e4)
    travel_max_m: float = _key(2.0, "soft travel limit, upper end", "m", -1e4, 1e4)
    max_speed_m_s: float = _key(1.5, "physical top speed: an encoder step implying more is implausible", "m/s",
                                0.0, 100.0, lo_open=True)
    swing_max_deg: float = _key(30.0, "physical swing limit: a larger measured angle is implausible", "°",
                                0.0, 89.0, lo_open=True)


@dataclass(frozen=True)
class SensorConfig:
    """What the simulated drive's sensors deliver (and what `simulate` feeds the planner)."""

    encoder_resolution_m: float = _key(1e-5, "encoder quantum (one count)", "m", 1e-9, 0.01)
    angle_resolution_deg: float = _key(0.01, "swing-angle sensor quantum", "°", 1e-6, 1.0)
    rate_resolution_rad_s: float = _key(1e-4, "swing-rate quantum (when the frame mapping has a swing rate; "
                                        "without one the gateway differentiates the angle)", "rad/s", 1e-7, 1.0)
    position_noise_m: float = _key(0.0, "encoder noise, standard deviation", "m", 0.0, 0.01)
    angle_noise_deg: float = _key(0.0, "swing-angle noise, standard deviation", "°", 0.0, 5.0)
    latency_s: float = _key(0.0, "sensor latency (delivered this much after sampling)", "s", 0.0, 0.1)
    noise_seed: int = _key(1, "seed of the sensor-noise generator (runs are reproducible)", "", 0, 2**32 - 1)


@dataclass(frozen=True)
class SimConfig:
    """The simulated plant: the physical crane, which may differ from what the planner believes."""

    rope_length_m: float | None = _key(None, "actual rope length (default: crane.rope_length_m)", "m",
                                       0.05, 100.0)
    payload_mass_kg: float | None = _key(None, "actual payload mass (default: crane.payload_mass_kg)", "kg",
                                         0.0, 1e6, lo_open=True)
    model_step_s: float = _key(0.001, "integration step of the nonlinear model (force held between commands)",
                               "s", 1e-5, 0.001)
    initial_swing_deg: float = _key(0.0, "payload swing angle at start", "°", -45.0, 45.0)
    watchdog_periods: float = _key(4.0, "drive watchdog: no valid command for this many periods → zero force and "
                                   "COMMAND_TIMEOUT", "", 1.0, 100.0)
    gust_time_s: float | None = _key(None, "time of a force impulse on the payload", "s", 0.0, 1e6)
    gust_impulse_n_s: float = _key(0.0, "size of that impulse (horizontal, on the payload)", "N·s", -1e4, 1e4)
    sensors: SensorConfig = field(default_factory=SensorConfig)

    def plant(self, crane: CraneConfig) -> CraneConfig:
        """The physical crane: the believed one with this section's overrides."""
        changes = {k: v for k, v in (("rope_length_m", self.rope_length_m),
                                     ("payload_mass_kg", self.payload_mass_kg)) if v is not None}
        return dataclasses.replace(crane, **changes)


@dataclass(frozen=True)
class BusConfig:
    interface: str = _key("virtual", "python-can interface", choices=tuple(sorted(can.VALID_INTERFACES)))
    channel: str = _key("cranegw", "python-can channel (can0, vcan0, a virtual bus name, ws://127.0.0.1:54701/)")
    bitrate: int = _key(500000, "CAN bit rate (set on the interface by systemd-networkd for socketcan)",
                        "bit/s", 10000, 1000000)


@dataclass(frozen=True)
class FramesConfig:
    """Which DBC message and signal carries each role (swap the DBC and this mapping, never the code)."""

    dbc: str = _key(str(DEFAULT_DBC), "DBC file defining every frame (relative paths: to the config file)")
    roles: dict = _key({}, "role → {message: NAME, signals: {quantity: SIGNAL}}; empty: the built-in mapping")  # noqa: RUF009 (_key returns a field with a default_factory)


TICK_SOURCES = ("timer", "lockstep", "sync")


@dataclass(frozen=True)
class DaemonConfig:
    period_s: float = _key(0.005, "control period", "s", 0.001, 0.020)
    tick_source: str = _key("timer", "what triggers a tick", choices=TICK_SOURCES)
    socket: str = _key("/run/cranegw/cranegw.sock", "control socket path")
    socket_group: str | None = _key(None, "group whose members may use the control socket (besides root)")
    log_dir: str = _key("./cranegw-logs", "MCAP log directory (empty: no MCAP log, for benchmarks only)")
    encoder_timeout_periods: float = _key(3.0, "no valid encoder frame for this many periods → FAULT", "",
                                          1.0, 100.0)
    e2e_fault_after: int = _key(3, "protected frames of one role not accepted in a row (CRC error, repeated, "
                                "wrong sequence, or a tick without one) → FAULT", "", 1, 15)
    send_fault_after: int = _key(1, "ticks in a row whose command could not be sent → FAULT; 1 (default): the "
                                 "first send failure faults within its tick", "", 1, 100)
    swing_loss_reaction: str = _key(
        "stop", "sun-fang-measured, swing sensor lost while enabled: stop = controlled anti-sway stop on the "
        "model swing, then hold (moves refused until reset); fallback = continue on the model swing, later "
        "moves at most swing_loss_speed_m_s", choices=("stop", "fallback"))
    swing_loss_speed_m_s: float = _key(0.2, "fallback: velocity bound kv of the moves planned after a "
                                       "swing-sensor loss", "m/s", 0.0, 20.0, lo_open=True)
    realtime_priority: int | None = _key(None, "SCHED_FIFO priority when the system permits (None: off)", "",
                                         1, 99)
    lock_memory: bool = _key(False, "mlockall() when the system permits")


@dataclass(frozen=True)
class Config:
    crane: CraneConfig = field(default_factory=CraneConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    bus: BusConfig = field(default_factory=BusConfig)
    frames: FramesConfig = field(default_factory=FramesConfig)
    daemon: DaemonConfig = field(default_factory=DaemonConfig)
    source: str = field(default="<built-in defaults>", compare=False, metadata={"internal": True})


def gain_bound(swing_limit_deg: float) -> float:
    """The smallest admissible λ by (14): λ > 1/cos(θ_limit)."""
    return 1.0 / math.cos(math.radians(swing_limit_deg))


def _check_value(path: str, value: Any, f: dataclasses.Field, problems: list[str]) -> Any:
    meta = f.metadata
    kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    optional = "None" in kind
    if value is None:
        if optional:
            return None
        problems.append(f"{path}: a value is required")
        return f.default
    if kind.startswith("bool"):
        if not isinstance(value, bool):
            problems.append(f"{path} = {value!r}: must be true or false")
        return value
    if kind.startswith(("float", "int")):
        is_int = kind.startswith("int")
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (is_int and not isinstance(value, int)):
            problems.append(f"{path} = {value!r}: must be {'an integer' if is_int else 'a number'}")
            return f.default
        if not math.isfinite(value):
            problems.append(f"{path} = {value!r}: must be a finite number")
            return f.default
        lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit", "")
        if lo is not None and (value <= lo if meta.get("lo_open") else value < lo):
            problems.append(f"{path} = {value!r}: must be {'>' if meta.get('lo_open') else '≥'} {lo} {unit}".rstrip())
        if hi is not None and value > hi:
            problems.append(f"{path} = {value!r}: must be ≤ {hi} {unit}".rstrip())
        return value if is_int else float(value)
    if kind.startswith("str"):
        if not isinstance(value, str):
            hint = (" (YAML reads unquoted on/off/yes/no as booleans: write \"on\" or \"off\" in quotes)"
                    if isinstance(value, bool) else "")
            problems.append(f"{path} = {value!r}: must be a string{hint}")
            return f.default
        choices = meta.get("choices")
        if choices and value not in choices:
            problems.append(f"{path} = {value!r}: must be one of {', '.join(choices)}")
        return value
    if kind.startswith("dict"):
        if not isinstance(value, Mapping):
            problems.append(f"{path}: must be a mapping")
            return f.default
        return dict(value)
    return value


def _build(cls: type, data: Any, path: str, problems: list[str]) -> Any:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        problems.append(f"{path or 'config'}: must be a mapping of keys, not {type(data).__name__}")
        return cls()
    fields = {f.name: f for f in dataclasses.fields(cls) if not f.metadata.get("internal")}
    for unknown in sorted(set(data) - set(fields), key=str):
        problems.append(f"{path + '.' if path else ''}{unknown}: unknown key (known: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        if name not in data:
            continue
        sub = f"{path + '.' if path else ''}{name}"
        if dataclasses.is_dataclass(f.default_factory if f.default_factory is not dataclasses.MISSING else None):
            values[name] = _build(f.default_factory, data[name], sub, problems)
        else:
            values[name] = _check_value(sub, data[name], f, problems)
    return cls(**values)


def _cross_checks(cfg: Config, problems: list[str]) -> None:
    bound = gain_bound(cfg.planner.swing_limit_deg)
    if not cfg.planner.swing_gain > bound:
        problems.append(
            f"planner.swing_gain = {cfg.planner.swing_gain:g}: must satisfy (14) λ > 1/cos(θ_limit) = {bound:.4f} "
            f"for planner.swing_limit_deg = {cfg.planner.swing_limit_deg:g}°")
    ref = cfg.planner.reference
    if (ref.kv_m_s is None) != (ref.ka_m_s2 is None):
        problems.append("planner.reference: give both kv_m_s and ka_m_s2, or neither (then k1_per_s, k2_per_m)")
    if cfg.limits.travel_min_m >= cfg.limits.travel_max_m:
        problems.append(f"limits.travel_min_m = {cfg.limits.travel_min_m:g} must be below "
                        f"limits.travel_max_m = {cfg.limits.travel_max_m:g}")
    if not cfg.limits.travel_min_m <= 0.0 <= cfg.limits.travel_max_m:
        problems.append("limits: the start position 0 m must lie within travel_min_m … travel_max_m")


def config_from_mapping(data: Any, source: str = "<mapping>") -> Config:
    """Build and validate a `Config` from parsed YAML; raises `ConfigError` listing every problem."""
    problems: list[str] = []
    cfg = _build(Config, data, "", problems)
    if not problems:
        _cross_checks(cfg, problems)
    if problems:
        raise ConfigError([f"{source}: {p}" for p in problems])
    return dataclasses.replace(cfg, source=source)


def load_config(path: str | Path | None) -> Config:
    """Load a YAML config file; `None` gives the built-in defaults (the paper's crane)."""
    if path is None:
        return Config()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError([f"{p}: cannot read: {exc.strerror or exc}"]) from None
    try:
        data = yaml.load(text, Loader=_Loader)  # a SafeLoader subclass: no arbitrary objects
    except yaml.YAMLError as exc:
        raise ConfigError([f"{p}: not valid YAML: {exc}"]) from None
    cfg = config_from_mapping(data, str(p))
    dbc = Path(cfg.frames.dbc)
    if not dbc.is_absolute():
        cfg = dataclasses.replace(cfg, frames=dataclasses.replace(cfg.frames, dbc=str((p.parent / dbc).resolve())))
    return cfg


def config_to_mapping(cfg: Any) -> dict:
    """The config as plain data (for the MCAP metadata and `config show`)."""
    out = {}
    for f in dataclasses.fields(cfg):
        if f.metadata.get("internal"):
            continue
        v = getattr(cfg, f.name)
        out[f.name] = config_to_mapping(v) if dataclasses.is_dataclass(v) else v
    return out


def with_overrides(cfg: Config, **sections: dict) -> Config:
    """A copy with some keys replaced, validated like a file: `with_overrides(c, planner={"kind": "zv"})`."""
    data = config_to_mapping(cfg)
    for section, values in sections.items():
        node = data[section]
        for key, value in values.items():
            *parents, leaf = key.split(".")
            for parent in parents:
                node = node[parent]
            node[leaf] = value
            node = data[section]
    return config_from_mapping(data, cfg.source)
