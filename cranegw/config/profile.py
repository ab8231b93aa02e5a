"""A master-switch profile: the deflections an operator plays over time, for the simulated master switch
(`sim-drive --master-switch`), `cranegw demo --manual` and the release benchmark.

The file is YAML:

    end_s: 14.0                 # how long the run lasts, s from the start
    steps:                      # in time order; each holds from its t_s until the next
      - {t_s: 0.0, enable: false}
      - {t_s: 1.0, enable: true, trolley: 1.0}
      - {t_s: 6.0, enable: true, trolley: 0.0}

A deflection is a fraction −1 … 1 of the axis's rated speed (`limits.rated_speed_m_s`; `hoist`: of
`hoist.rated_speed_m_s`, positive paying out); an axis a step does not name stands still (0); `enable` is the
master switch's enable (deadman) bit, false unless given.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cranegw.config.loading import ConfigError
from cranegw.config.schema import AXES


@dataclass(frozen=True)
class ProfileStep:
    t_s: float
    enable: bool
    deflections: tuple[tuple[str, float], ...]    # (axis, fraction) of the axes it names


@dataclass(frozen=True)
class MasterSwitchProfile:
    steps: tuple[ProfileStep, ...]
    end_s: float
    source: str = "<profile>"

    def at(self, t: float, axes: Sequence[str]) -> tuple[tuple[float, ...], bool]:
        """The deflection of each of `axes` and the enable bit at time t (s); before the first step: none."""
        current = None
        for step in self.steps:
            if step.t_s > t:
                break
            current = step
        if current is None:
            return (0.0,) * len(axes), False
        named = dict(current.deflections)
        return tuple(named.get(axis, 0.0) for axis in axes), current.enable

    def release_time(self) -> float | None:
        """When the operator last let go: the start of the last step after which no axis is deflected with the
        enable bit on (None: never)."""
        moving = [bool(step.enable and any(v for _, v in step.deflections)) for step in self.steps]
        for i in range(len(self.steps) - 1, 0, -1):
            if moving[i - 1] and not any(moving[i:]):
                return self.steps[i].t_s
        return None

    def axes_named(self) -> set[str]:
        return {axis for step in self.steps for axis, _ in step.deflections}


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def profile_from_mapping(data: Any, source: str = "<profile>") -> MasterSwitchProfile:
    """A profile from its parsed YAML; ConfigError naming every problem."""
    if not isinstance(data, Mapping):
        raise ConfigError([f"{source}: a master-switch profile is a mapping with steps and end_s"])
    problems = [f"{source}: unknown key {key!r} (known: steps, end_s)" for key in data if key not in ("steps", "end_s")]
    end = data.get("end_s")
    if not _number(end) or end <= 0:
        problems.append(f"{source}: end_s must be a positive number of seconds, got {end!r}")
    raw = data.get("steps")
    steps: list[ProfileStep] = []
    if not isinstance(raw, list) or not raw:
        problems.append(f"{source}: steps must be a non-empty list")
        raw = []
    for i, item in enumerate(raw):
        where = f"{source}: steps[{i}]"
        if not isinstance(item, Mapping):
            problems.append(f"{where}: a step is a mapping (t_s, enable, axis deflections)")
            continue
        t = item.get("t_s")
        if not _number(t) or t < 0:
            problems.append(f"{where}: t_s must be a number of seconds ≥ 0, got {t!r}")
            continue
        if steps and t <= steps[-1].t_s:
            problems.append(f"{where}: t_s {t:g} s is not after the step before ({steps[-1].t_s:g} s)")
        enable = item.get("enable", False)
        if not isinstance(enable, bool):
            problems.append(f"{where}: enable must be true or false, got {enable!r}")
        deflections = []
        for key, value in item.items():
            if key in ("t_s", "enable"):
                continue
            if key not in (*AXES, "hoist"):
                problems.append(f"{where}: unknown key {key!r} (known: t_s, enable, {', '.join(AXES)}, hoist)")
            elif not _number(value) or not -1.0 <= value <= 1.0:
                problems.append(f"{where}: the deflection of {key} must be a fraction −1 … 1, got {value!r}")
            else:
                deflections.append((key, float(value)))
        steps.append(ProfileStep(float(t), enable is True, tuple(deflections)))
    if problems:
        raise ConfigError(problems)
    return MasterSwitchProfile(tuple(steps), float(end), source)


def load_profile(path: str | Path) -> MasterSwitchProfile:
    """Read a master-switch profile; ConfigError (never a traceback) for a missing or bad file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
        data = yaml.safe_load(text)
    except OSError as exc:
        raise ConfigError([f"{path}: {exc.strerror or exc}"]) from None
    except yaml.YAMLError as exc:
        raise ConfigError([f"{path}: not YAML: {exc}"]) from None
    return profile_from_mapping(data, str(path))
