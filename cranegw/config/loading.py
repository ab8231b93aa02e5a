"""Loading and checking a configuration: YAML 1.2 numbers, types, bounds and cross-checks.

Loading never raises a traceback at a user: every problem is collected into a `ConfigError` whose
message names the key, the value and the bound.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from cranegw.config.axes import axis_limits, axis_names, axis_swing_gain
from cranegw.config.schema import Config, PlannerConfig, ZoneConfig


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


def _duplicate_keys(node: yaml.Node | None, path: str = "") -> list[str]:
    """Every key given twice in one mapping, with both lines (YAML leaves a duplicate to the loader, and
    PyYAML keeps the last one silently). `<<` merges are overrides by design and not counted."""
    problems: list[str] = []
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            name = key.value if isinstance(key, yaml.ScalarNode) and key.tag != "tag:yaml.org,2002:merge" else None
            where = f"{path}.{name}" if path else name
            if name is not None:
                line = key.start_mark.line + 1
                if name in seen:
                    problems.append(f"key '{where}' given twice, at line {seen[name]} and line {line}")
                else:
                    seen[name] = line
            problems += _duplicate_keys(value, where if name is not None else path)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            problems += _duplicate_keys(item, f"{path}[{i}]")
    return problems


class ConfigError(ValueError):
    """A configuration is invalid; `problems` lists every problem found, one line each."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("invalid configuration:\n  " + "\n  ".join(problems))


def gain_bound(swing_limit_deg: float) -> float:
    """The smallest admissible λ by (14): λ > 1/cos(θ_limit)."""
    return 1.0 / math.cos(math.radians(swing_limit_deg))


def rope_range(cfg: Config) -> tuple[float, float]:
    """The rope lengths (m) the planner must work over: the hoist's range, or the one configured length."""
    if cfg.hoist.drive == "none":
        return cfg.crane.rope_length_m, cfg.crane.rope_length_m
    return cfg.hoist.rope_length_min_m, cfg.hoist.rope_length_max_m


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
    if kind.startswith("tuple"):
        if not isinstance(value, (list, tuple)) or not all(
                not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v) for v in value):
            problems.append(f"{path}: must be a list of finite numbers")
            return f.default
        lo, hi = meta.get("lo"), meta.get("hi")
        outside = [v for v in value if (lo is not None and v < lo) or (hi is not None and v > hi)]
        if outside:
            problems.append(f"{path}: {outside[0]!r} outside {lo} … {hi} {meta.get('unit', '')}".rstrip())
        return tuple(float(v) for v in value)
    if kind.startswith("str"):
        legacy = meta.get("legacy") or {}
        if isinstance(value, bool) and value in legacy:
            return legacy[value]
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
        elif f.metadata.get("entries") is not None:
            values[name] = _build_entries(f, data[name], sub, problems)
        elif f.metadata.get("items") is not None:
            values[name] = _build_items(f, data[name], sub, problems)
        else:
            values[name] = _check_value(sub, data[name], f, problems)
    return cls(**values)


def listen_address(spec: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """`[HOST:]PORT` → (host, port): `8765`, `0.0.0.0:8765`, `[::1]:8765` (port 0: any free port);
    ValueError says what is wrong."""
    host, sep, port = spec.rpartition(":")
    bracketed = host.startswith("[") and host.endswith("]")
    if not sep:
        host = default_host
    elif bracketed:
        host = host[1:-1]
    if not port.isdigit() or int(port) > 65535 or (sep and not host) or (":" in host and not bracketed):
        raise ValueError(f"{spec!r}: expected [HOST:]PORT with a port 0 … 65535 (e.g. 8765, 127.0.0.1:8765, "
                         "[::1]:8765)")
    return host, int(port)


def _build_entries(f: dataclasses.Field, data: Any, path: str, problems: list[str]) -> dict:
    """A mapping of names (the field's `choices`, in their order) → sections of its `entries` dataclass."""
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        problems.append(f"{path}: must be a mapping of {' / '.join(f.metadata['choices'])} → sections")
        return {}
    names = f.metadata["choices"]
    for unknown in sorted(set(data) - set(names), key=str):
        problems.append(f"{path}.{unknown}: unknown (known: {', '.join(names)})")
    return {name: _build(f.metadata["entries"], data[name], f"{path}.{name}", problems)
            for name in names if name in data}


def _build_items(f: dataclasses.Field, data: Any, path: str, problems: list[str]) -> tuple:
    """A list of sections of the field's `items` dataclass; each problem names the entry (its `name` if it has
    one)."""
    if data is None:
        return ()
    if not isinstance(data, (list, tuple)):
        problems.append(f"{path}: must be a list of entries")
        return ()
    return tuple(_build(f.metadata["items"], entry, _entry_path(path, i, entry), problems)
                 for i, entry in enumerate(data))


def _entry_path(path: str, index: int, entry: Any) -> str:
    name = entry.get("name") if isinstance(entry, Mapping) else None
    return f"{path}[{index}]" + (f" {name!r}" if isinstance(name, str) and name else "")


def zone_problems(zone: ZoneConfig, where: str, axes: Sequence[str], suspension_height_m: float | None) -> list[str]:
    """What is wrong with one no-go zone entry (its keys' types and bounds already checked), each line starting
    with `where`, which names the zone."""
    problems = []
    if not zone.name:
        problems.append(f"{where}: name: a name is required (refusals name the zone)")
    for key in ("x_m", "top_m", "margin_m"):
        if getattr(zone, key) is None:
            problems.append(f"{where}: {key}: a value is required")
    if zone.y_m is not None and len(axes) < 2:
        problems.append(f"{where}: y_m: only on a two-axis crane (axes.bridge); a one-axis crane's zone spans every y")
    for key in ("x_m", "y_m"):
        span = getattr(zone, key)
        if span is None:
            continue
        if len(span) != 2:
            problems.append(f"{where}: {key} = {list(span)}: must be [min, max]")
        elif not span[0] < span[1]:
            problems.append(f"{where}: {key} = {list(span)}: min {span[0]:g} must be below max {span[1]:g}")
    if zone.top_m is not None and suspension_height_m is not None and zone.top_m > suspension_height_m:
        problems.append(f"{where}: top_m = {zone.top_m:g}: above the rope's suspension point, "
                        f"crane.suspension_height_m = {suspension_height_m:g} m")
    return problems


def zone_entry(data: Any, where: str, axes: Sequence[str], suspension_height_m: float | None
               ) -> tuple[ZoneConfig, list[str]]:
    """One no-go zone entry (the config's `zones:` item, or the socket's `zone add`) checked: the entry and
    every problem with it, each naming the zone."""
    problems: list[str] = []
    if not isinstance(data, Mapping):
        return ZoneConfig(), [f"{where}: must be a mapping of zone keys, not {type(data).__name__}"]
    zone = _build(ZoneConfig, data, where, problems)
    return zone, problems + zone_problems(zone, where, axes, suspension_height_m)


def suspension_problem(cfg: Config) -> str | None:
    """Why the hook heights of no-go zones cannot be worked out: the suspension point does not lie above the
    longest rope; None when it does."""
    height = cfg.crane.suspension_height_m
    longest = max(rope_range(cfg)[1], cfg.sim.rope_length_m or 0.0)
    if height > longest:
        return None
    key = "hoist.rope_length_max_m" if cfg.hoist.drive != "none" else "crane.rope_length_m"
    return (f"crane.suspension_height_m = {height:g}: must exceed the longest rope ({key}, sim.rope_length_m) "
            f"{longest:g} m, or the hook would hang below the floor")


def _zone_checks(cfg: Config, problems: list[str]) -> None:
    """With zones: the suspension point lies above the longest rope; every zone is well-formed and named once.
    A crane without zones never works out a hook height, so its suspension height is not checked."""
    height = cfg.crane.suspension_height_m
    problem = suspension_problem(cfg) if cfg.zones else None
    if problem is not None:
        problems.append(problem)
    names = axis_names(cfg)
    seen: set[str] = set()
    for i, zone in enumerate(cfg.zones):
        where = f"zones[{i}]" + (f" {zone.name!r}" if zone.name else "")
        problems.extend(zone_problems(zone, where, names, height))
        if zone.name and zone.name in seen:
            problems.append(f"{where}: the name {zone.name!r} is taken by an earlier zone")
        seen.add(zone.name)


def gain_bound_3d(swing_limit_deg: float) -> tuple[float, float]:
    """The smallest admissible (λx, λy) of Remark 3's components: the coefficient of each axis's swing rate,
    λx·cos θx·cos θy and λy·cos θy, must exceed 1 over the swing range, as λ·cos θ does in (14)."""
    c = math.cos(math.radians(swing_limit_deg))
    return 1.0 / (c * c), 1.0 / c


def _gain_checks(cfg: Config, problems: list[str]) -> None:
    """(14), or its 3-D analogue with two axes, at the shortest rope of the range (λ = 2ζ·√(g·l) grows with l);
    λ's own bound at the longest."""
    p, g = cfg.planner, cfg.crane.gravity_m_s2
    names = axis_names(cfg)
    limit = p.swing_limit_deg
    shortest, longest = (end + cfg.crane.hook_offset_m for end in rope_range(cfg))     # the planners' pendulum
    if len(names) == 1:
        checks = [(names[0], gain_bound(limit), "1/cos(θ_limit)", "(14)")]
    else:
        checks = [(name, bound, what, "the 3-D analogue of (14)") for name, bound, what
                  in zip(names, gain_bound_3d(limit), ("1/cos²(θ_limit)", "1/cos(θ_limit)"), strict=True)]
    for name, bound, what, rule in checks:
        own = name in cfg.axes and cfg.axes[name].swing_gain is not None
        low, high = axis_swing_gain(cfg, name, shortest), axis_swing_gain(cfg, name, longest)
        if own or p.swing_damping is None:
            key = "planner.swing_gain" if len(names) == 1 else f"axes.{name}.swing_gain (or planner.swing_gain)"
            configured = cfg.axes[name].swing_gain if own else p.swing_gain
            at = f" (scheduled ∝ √l: λ = {low:.4f} at the shortest rope {shortest:g} m)" if low != high else ""
            if not low > bound:
                problems.append(f"{key} = {configured:g}{at}: must satisfy {rule} λ > {what} = {bound:.4f} for "
                                f"planner.swing_limit_deg = {limit:g}°")
            if high > _SWING_GAIN_MAX:
                problems.append(f"{key}: λ = {high:.1f} at the longest rope {longest:g} m exceeds the bound of "
                                f"planner.swing_gain, {_SWING_GAIN_MAX:g}")
            continue
        if not low > bound:
            problems.append(
                f"planner.swing_damping = {p.swing_damping:g}: λ = 2ζ·√(g·l) = {low:.4f} at the shortest rope "
                f"{shortest:g} m must satisfy {rule} λ > {what} = {bound:.4f} for planner.swing_limit_deg = "
                f"{limit:g}°: ζ > {bound / (2.0 * math.sqrt(g * shortest)):.4f}")
        if high > _SWING_GAIN_MAX:
            problems.append(f"planner.swing_damping = {p.swing_damping:g}: λ = {high:.1f} at the longest rope "
                            f"{longest:g} m exceeds the bound of planner.swing_gain, {_SWING_GAIN_MAX:g}")


def _hoist_checks(cfg: Config, problems: list[str]) -> None:
    """The rope range holds the rope lengths the crane starts with, and sun-fang-measured stays stable over it."""
    h = cfg.hoist
    if h.drive == "none":
        return
    shortest, longest = h.rope_length_min_m, h.rope_length_max_m
    if not shortest < longest:
        problems.append(f"hoist: rope_length_min_m = {shortest:g} must be below rope_length_max_m = {longest:g}")
        return
    for key, value in (("crane.rope_length_m", cfg.crane.rope_length_m), ("sim.rope_length_m", cfg.sim.rope_length_m)):
        if value is not None and not shortest <= value <= longest:
            problems.append(f"{key} = {value:g}: the rope the crane starts with must lie within hoist."
                            f"rope_length_min_m … rope_length_max_m = {shortest:g} … {longest:g} m")
    if cfg.planner.kind == "min-time":
        problems.append("planner.kind = 'min-time' plays a trajectory for one constant rope length: a crane with a "
                        "hoist (hoist.drive not none) needs another planner")


def _return_term_check(cfg: Config, problems: list[str]) -> None:
    """sun-fang-measured's return term feeds the trolley speed back with the gain λ/(g·τ): τ > λ/g over the
    rope range."""
    if cfg.planner.kind != "sun-fang-measured":
        return
    longest = rope_range(cfg)[1] + cfg.crane.hook_offset_m     # the planners' pendulum
    g = cfg.crane.gravity_m_s2
    gain = max(axis_swing_gain(cfg, name, longest) for name in axis_names(cfg))
    tau = cfg.planner.invariant_filter_s
    if not tau > gain / g:
        problems.append(f"planner.invariant_filter_s = {tau:g} s must exceed λ/g = {gain / g:.3f} s at the "
                        f"longest rope {longest:g} m (hook offset included; λ = {gain:.3f}): its return term feeds the "
                        "trolley speed back with the gain λ/(g·τ), unstable from 1 on (docs/HOISTING.md)")


def _min_time_checks(cfg: Config, problems: list[str]) -> None:
    mt = cfg.planner.min_time
    if cfg.planner.kind != "min-time":
        return
    if not mt.jerk_m_s3 or mt.move_m <= 0.0:
        problems.append("planner.kind = 'min-time' needs planner.min_time.move_m > 0 and its jerk_m_s3 profile "
                        "(written by `python -m bench.bound --write FILE`)")
    if len(axis_names(cfg)) > 1:
        problems.append("planner.kind = 'min-time' plays a one-axis trajectory: a two-axis crane needs another "
                        "planner")


def _cross_checks(cfg: Config, problems: list[str]) -> None:
    for key in ("foxglove", "metrics", "opcua"):
        spec = getattr(cfg.daemon, key)
        if spec:
            try:
                listen_address(spec)
            except ValueError as exc:
                problems.append(f"daemon.{key} = {exc}")
    _gain_checks(cfg, problems)
    _hoist_checks(cfg, problems)
    _return_term_check(cfg, problems)
    _min_time_checks(cfg, problems)
    if cfg.crane.rigging_length_m > 0.0 and (cfg.crane.hook_mass_kg <= 0.0 or len(axis_names(cfg)) > 1
                                             or cfg.hoist.drive != "none"):
        problems.append("crane.rigging_length_m > 0 (a double pendulum in the simulated plant) needs "
                        "crane.hook_mass_kg > 0, one axis and hoist.drive: none")
    if cfg.crane.hook_offset_m > 0.0 and (cfg.hoist.drive == "none" or len(axis_names(cfg)) > 1):
        problems.append("crane.hook_offset_m > 0 needs hoist.drive velocity or position and one axis (on a fixed "
                        "rope, crane.rope_length_m is the pendulum's length, the hook included)")
    _zone_checks(cfg, problems)
    if len(axis_names(cfg)) > 1 and cfg.axes["bridge"].carriage_mass_kg is None:
        problems.append("axes.bridge.carriage_mass_kg: a value is required (the bridge girder's mass)")
    ref = cfg.planner.reference
    if (ref.kv_m_s is None) != (ref.ka_m_s2 is None):
        problems.append("planner.reference: give both kv_m_s and ka_m_s2, or neither (then k1_per_s, k2_per_m)")
    for name in axis_names(cfg):
        lim = axis_limits(cfg, name)
        where = "limits" if name not in cfg.axes else f"axes.{name} / limits"
        if lim.travel_min_m >= lim.travel_max_m:
            problems.append(f"{where}: travel_min_m = {lim.travel_min_m:g} must be below travel_max_m = "
                            f"{lim.travel_max_m:g}")
        if not lim.travel_min_m <= 0.0 <= lim.travel_max_m:
            problems.append(f"{where}: the start position 0 m must lie within travel_min_m … travel_max_m")
    if cfg.planner.start_with_swing and cfg.planner.kind != "sun-fang-measured":
        problems.append(f"planner.start_with_swing: only sun-fang-measured damps the measured swing, not "
                        f"{cfg.planner.kind}")
    wait = cfg.daemon.lockstep_wait_s
    for key in ("lockstep_resend_s", "lockstep_command_timeout_s"):
        value = getattr(cfg.sim, key)
        if not value > wait:
            problems.append(f"sim.{key} = {value:g} s must exceed daemon.lockstep_wait_s = {wait:g} s (a lockstep "
                            "gateway waiting for a lost frame is silent that long)")


_SWING_GAIN_MAX = next(f for f in dataclasses.fields(PlannerConfig) if f.name == "swing_gain").metadata["hi"]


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
    loader = _Loader(text)       # a SafeLoader subclass: no arbitrary objects
    try:
        node = loader.get_single_node()
        problems = [f"{p}: {problem}" for problem in _duplicate_keys(node)]
        if problems:
            raise ConfigError(problems)
        data = loader.construct_document(node) if node is not None else None
    except yaml.YAMLError as exc:
        raise ConfigError([f"{p}: not valid YAML: {exc}"]) from None
    finally:
        loader.dispose()
    planner = data.get("planner") if isinstance(data, Mapping) else None
    if isinstance(planner, Mapping) and planner.get("swing_gain") is not None \
            and planner.get("swing_damping") is not None:
        raise ConfigError([f"{p}: planner: give swing_gain (a fixed λ) or swing_damping (λ = 2ζ·√(g·l)), not both"])
    cfg = config_from_mapping(data, str(p))
    dbc = Path(cfg.frames.dbc)
    if not dbc.is_absolute():
        cfg = dataclasses.replace(cfg, frames=dataclasses.replace(cfg.frames, dbc=str((p.parent / dbc).resolve())))
    return _eds_relative_to(cfg, p.parent)


def _eds_relative_to(cfg: Config, directory: Path) -> Config:
    """Every `canopen.*.eds` path relative to the config file's directory."""
    nodes = {}
    for f in dataclasses.fields(cfg.canopen):
        node = getattr(cfg.canopen, f.name)
        if dataclasses.is_dataclass(node) and not Path(node.eds).is_absolute():
            nodes[f.name] = dataclasses.replace(node, eds=str((directory / node.eds).resolve()))
    return dataclasses.replace(cfg, canopen=dataclasses.replace(cfg.canopen, **nodes)) if nodes else cfg


def config_to_mapping(cfg: Any) -> dict:
    """The config as plain data (for the MCAP metadata and `config show`)."""
    out = {}
    for f in dataclasses.fields(cfg):
        if f.metadata.get("internal"):
            continue
        v = getattr(cfg, f.name)
        if dataclasses.is_dataclass(v):
            out[f.name] = config_to_mapping(v)
        elif f.metadata.get("entries") is not None:
            out[f.name] = {name: config_to_mapping(entry) for name, entry in v.items()}
        elif f.metadata.get("items") is not None:
            out[f.name] = [{k: list(x) if isinstance(x, tuple) else x for k, x in config_to_mapping(entry).items()
                            if x is not None} for entry in v]
        else:
            out[f.name] = v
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
