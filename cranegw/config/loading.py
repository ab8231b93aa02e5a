"""Loading and checking a configuration: YAML 1.2 numbers, types, bounds and cross-checks.

Loading never raises a traceback at a user: every problem is collected into a `ConfigError` whose
message names the key, the value and the bound.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

from cranegw.config.schema import Config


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
    wait = cfg.daemon.lockstep_wait_s
    for key in ("lockstep_resend_s", "lockstep_command_timeout_s"):
        value = getattr(cfg.sim, key)
        if not value > wait:
            problems.append(f"sim.{key} = {value:g} s must exceed daemon.lockstep_wait_s = {wait:g} s (a lockstep "
                            "gateway waiting for a lost frame is silent that long)")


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


def with_overrides(cfg: Config, **sections: Any) -> Config:
    """A copy with some keys replaced, validated like a file: `with_overrides(c, planner={"kind": "zv"})`;
    a top-level key takes its value directly (`protocol="dbc"`)."""
    data = config_to_mapping(cfg)
    for section, values in sections.items():
        if not isinstance(values, Mapping):
            data[section] = values
            continue
        node = data[section]
        for key, value in values.items():
            *parents, leaf = key.split(".")
            for parent in parents:
                node = node[parent]
            node[leaf] = value
            node = data[section]
    return config_from_mapping(data, cfg.source)
