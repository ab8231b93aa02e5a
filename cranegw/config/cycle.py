"""A cycle file: the target list a semi-automatic cycle runs (OPC 40020 SEMIAUTOMATIC, PRESET_DESTINATION), its
schema in this one place. `cranegw cycle FILE` reads and checks it, sends it as the socket's `cycle` request (the
same mapping, `Cycle.as_request`), and the daemon checks it again with the same function, then against the
travel and hoist limits and the zones (docs/CYCLES.md).

The file is YAML:

    name: pick-and-place
    repeat: 1                      # optional (1); `cranegw cycle --repeat N` overrides it
    entries:                       # in the order the crane visits them
      - name: pick
        position_m: {trolley: 0.2} # every axis of the crane by name (a two-axis crane: trolley and bridge)
        hook_height_m: 0.35        # z of the hook above the floor, m; or rope_length_m (only one; a crane with a
                                   #   hoist needs one, a crane without takes neither)
        dwell_s: 2.0               # optional (0): the time at rest at the target, s
        confirm: true              # optional (false): then wait for `cranegw confirm`
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from cranegw.config.loading import ConfigError

MAX_ENTRIES = 32          # the cycle travels as one control-socket request line
NAME_MAX = 40             # characters of a cycle's or an entry's name
MAX_REPEAT = 10000
MAX_DWELL_S = 3600.0
CYCLE_KEYS = ("name", "repeat", "entries")
ENTRY_KEYS = ("name", "position_m", "hook_height_m", "rope_length_m", "dwell_s", "confirm")


class CycleError(ConfigError):
    """A cycle file or request that is invalid; `problems` lists every problem, one line each."""

    def __init__(self, problems: list[str]):
        super().__init__(problems)
        self.args = ("invalid cycle: " + "; ".join(problems),)


@dataclass(frozen=True)
class CycleEntry:
    """One target of the list: a position per axis (m, in the crane's axis order), a hook height above the floor
    or a rope length (m; None on a crane without a hoist), the dwell at rest there (s), and whether the cycle then
    waits for the operator's confirmation."""

    name: str
    position_m: tuple[float, ...]
    hook_height_m: float | None = None
    rope_length_m: float | None = None
    dwell_s: float = 0.0
    confirm: bool = False

    def rope_at(self, suspension_height_m: float) -> float | None:
        """The rope length at this entry (m): its own, or from its hook height (z = H − l)."""
        if self.hook_height_m is not None:
            return suspension_height_m - self.hook_height_m
        return self.rope_length_m

    def as_dict(self, axes: Sequence[str]) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "position_m": dict(zip(axes, self.position_m, strict=True))}
        if self.hook_height_m is not None:
            out["hook_height_m"] = self.hook_height_m
        if self.rope_length_m is not None:
            out["rope_length_m"] = self.rope_length_m
        if self.dwell_s:
            out["dwell_s"] = self.dwell_s
        if self.confirm:
            out["confirm"] = True
        return out


@dataclass(frozen=True)
class Cycle:
    name: str
    entries: tuple[CycleEntry, ...]
    repeat: int = 1

    def as_request(self, axes: Sequence[str]) -> dict[str, Any]:
        """The socket's `cycle` target: the file's own shape."""
        return {"name": self.name, "repeat": self.repeat, "entries": [e.as_dict(axes) for e in self.entries]}


def _number(value: Any) -> bool:
    """A finite real number that fits a float (not a bool, not an integer too large)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        return math.isfinite(float(value))
    except OverflowError:
        return False


def _name(value: Any) -> bool:
    return isinstance(value, str) and bool(value.strip()) and len(value) <= NAME_MAX and "\n" not in value


def entry_label(index: int, name: str) -> str:
    """How messages name an entry: its number in the list (from 1) and its name."""
    return f"entry {index} ({name})"


def _entry(item: Any, where: str, axes: Sequence[str], hoist: bool, problems: list[str]) -> CycleEntry | None:
    if not isinstance(item, Mapping):
        problems.append(f"{where}: an entry is a mapping ({', '.join(ENTRY_KEYS)})")
        return None
    before = len(problems)
    problems += [f"{where}: unknown key {key!r} (known: {', '.join(ENTRY_KEYS)})" for key in item
                 if key not in ENTRY_KEYS]
    name = item.get("name")
    if not _name(name):
        problems.append(f"{where}: name must be one line of text, at most {NAME_MAX} characters, got {name!r}")
    position = item.get("position_m")
    values: list[float] = []
    if not isinstance(position, Mapping):
        problems.append(f"{where}: position_m must name the axes {', '.join(axes)} (m), got {position!r}")
    else:
        problems += [f"{where}: position_m: unknown axis {axis!r} (this crane: {', '.join(axes)})" for axis in position
                     if axis not in axes]
        for axis in axes:
            value = position.get(axis)
            if not _number(value):
                problems.append(f"{where}: position_m.{axis} must be a finite number of metres, got {value!r}")
            else:
                values.append(float(value))
    heights = {key: item[key] for key in ("hook_height_m", "rope_length_m") if key in item}
    if not hoist and heights:
        problems.append(f"{where}: {', '.join(heights)}: this crane has no hoist (hoist.drive: none)")
    elif hoist and len(heights) != 1:
        problems.append(f"{where}: give hook_height_m or rope_length_m (one of them), got "
                        f"{', '.join(heights) or 'neither'}")
    for key, value in heights.items():
        if not _number(value) or (key == "rope_length_m" and value <= 0):
            problems.append(f"{where}: {key} must be a finite number of metres"
                            f"{' > 0' if key == 'rope_length_m' else ''}, got {value!r}")
    dwell = item.get("dwell_s", 0.0)
    if not _number(dwell) or not 0.0 <= dwell <= MAX_DWELL_S:
        problems.append(f"{where}: dwell_s must be a number of seconds 0 … {MAX_DWELL_S:g}, got {dwell!r}")
    confirm = item.get("confirm", False)
    if not isinstance(confirm, bool):
        problems.append(f"{where}: confirm must be true or false, got {confirm!r}")
    if len(problems) > before:
        return None
    return CycleEntry(name.strip(), tuple(values),
                      float(heights["hook_height_m"]) if "hook_height_m" in heights else None,
                      float(heights["rope_length_m"]) if "rope_length_m" in heights else None,
                      float(dwell), confirm)


def cycle_from_mapping(data: Any, axes: Sequence[str], hoist: bool, source: str = "<cycle>",
                       repeat: int | None = None) -> Cycle:
    """A cycle from its parsed YAML (or the socket's request) for a crane of these axes, with or without a hoist;
    `repeat` overrides the file's. CycleError naming every problem: the entry (number and name) and the key."""
    if not isinstance(data, Mapping):
        raise CycleError([f"{source}: a cycle is a mapping ({', '.join(CYCLE_KEYS)})"])
    problems = [f"{source}: unknown key {key!r} (known: {', '.join(CYCLE_KEYS)})" for key in data
                if key not in CYCLE_KEYS]
    name = data.get("name")
    if not _name(name):
        problems.append(f"{source}: name must be one line of text, at most {NAME_MAX} characters, got {name!r}")
    rounds = data.get("repeat", 1) if repeat is None else repeat
    if not isinstance(rounds, int) or isinstance(rounds, bool) or not 1 <= rounds <= MAX_REPEAT:
        problems.append(f"{source}: repeat must be a whole number 1 … {MAX_REPEAT}, got {rounds!r}")
    raw = data.get("entries")
    if not isinstance(raw, list) or not 1 <= len(raw) <= MAX_ENTRIES:
        problems.append(f"{source}: entries must be a list of 1 … {MAX_ENTRIES} entries, got "
                        f"{len(raw) if isinstance(raw, list) else repr(raw)}")
        raw = []
    entries = []
    for i, item in enumerate(raw, 1):
        label = item.get("name") if isinstance(item, Mapping) and _name(item.get("name")) else "?"
        entry = _entry(item, f"{source}: {entry_label(i, label)}", axes, hoist, problems)
        if entry is not None:
            entries.append(entry)
    if problems:
        raise CycleError(problems)
    return Cycle(name.strip(), tuple(entries), rounds)


def read_cycle_file(path: str | Path) -> Any:
    """A cycle file's parsed YAML, not yet checked; CycleError (never a traceback) for a missing or unreadable
    file, or one that is not YAML."""
    try:
        return yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise CycleError([f"{path}: {exc.strerror or exc}"]) from None
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CycleError([f"{path}: not YAML: {exc}"]) from None


def load_cycle(path: str | Path, axes: Sequence[str], hoist: bool, repeat: int | None = None) -> Cycle:
    """Read and check a cycle file; CycleError naming every problem."""
    return cycle_from_mapping(read_cycle_file(path), axes, hoist, str(path), repeat)
