"""The operator's commands: the one list the gateway, the control socket and the CLI share.

A target is in metres. It names the axis or axes it is for: a bare number on a one-axis crane, or a
mapping axis → number (`{"trolley": 0.6}`). Anything that is not a finite number is refused here,
before it reaches the gateway; the gateway then checks it against the travel limits (`travel_problem`, which
`cranegw simulate` applies too).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from cranegw.config import Config, axis_limits, axis_names
from cranegw.core.numbers import is_real_number


@dataclass(frozen=True)
class Command:
    name: str
    help: str
    takes_target: bool = False
    takes_mapping: bool = False    # the target is a structure of its own (a cycle, a zone request)


COMMANDS: dict[str, Command] = {c.name: c for c in (
    Command("move", "move to TARGET_M (m): the trolley, and the bridge on a two-axis crane", takes_target=True),
    Command("jog", "manual mode: drive each axis at a fraction −1…1 of its rated speed, for as long as the command "
                   "is refreshed (manual.command_timeout_s)", takes_target=True),
    Command("stop", "controlled anti-sway stop: at rest as soon as the limits allow, no swing left"),
    Command("bypass", "bypass the anti-sway (OPC 40020 BYPASS_ON) with a REASON, speed-limited; --off: back on",
            takes_target=True),
    Command("limit", "an external speed limit SPEED_M_S (m/s) on the travel (OPC 40020's limitation request), "
                     "honoured at once with a controlled deceleration; --off lifts it", takes_target=True),
    Command("estop", "zero force and disable at once (latched FAULT; reset clears it)"),
    Command("enable", "enable the drive and hold position"),
    Command("disable", "disable the drive (not while moving)"),
    Command("reset", "clear a latched fault once its cause is gone"),
    Command("status", "state, position, swing, target, force, fault, ticks"),
    Command("commission", "identify the crane from its own motion within {\"range\": [A, B], \"speed_cap\": F} "
                          "(m; a fraction of the rated speed), or {\"validate\": X}: the validation move to X m under "
                          "the daemon's config; progress and results in status (docs/COMMISSIONING.md)",
            takes_target=True),
    Command("cycle", "run a cycle FILE's target list (SEMIAUTOMATIC): each entry in turn, its dwell, its "
                     "confirmation (docs/CYCLES.md)", takes_target=True, takes_mapping=True),
    Command("confirm", "the cycle's entry that waits for the operator's confirmation: go on"),
    Command("pause", "the cycle: anti-sway stop and hold, the entry stays active (resume goes on)"),
    Command("resume", "the paused cycle: re-plan the leg from where it stopped"),
    Command("skip", "the cycle's active entry: skipped (anti-sway stop), on to the next"),
    Command("zone", "variable no-go zones: add, remove, list (kept across a restart)", takes_target=True,
            takes_mapping=True),
)}


class TargetError(ValueError):
    """A target that is not a finite number of metres for each axis."""


class MoveRefused(ValueError):
    """A move refused as the gateway refuses it (the message says why; nothing moved)."""


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def finite_metres(value: Any, what: str = "target") -> float:
    """`value` as a float if it is a finite real number; TargetError otherwise."""
    if not is_real_number(value):
        if isinstance(value, int) and not isinstance(value, bool):
            raise TargetError(f"{what} must be a finite number of metres, got an integer too large")
        raise TargetError(f"{what} must be a finite number of metres, got {_short(value)}")
    number = float(value)
    if not math.isfinite(number):
        raise TargetError(f"{what} must be a finite number of metres, got {number!r}")
    return number


def parse_target(value: Any, axes: Sequence[str]) -> tuple[float, ...]:
    """The target of every axis (m), in the order of `axes`: a number for a one-axis crane, or a mapping
    that names every axis."""
    if isinstance(value, Mapping):
        unknown = sorted(set(map(str, value)) - set(axes))
        missing = [axis for axis in axes if axis not in value]
        if unknown or missing:
            raise TargetError(f"target must name the axes {', '.join(axes)}"
                              + (f"; unknown: {', '.join(unknown)}" if unknown else "")
                              + (f"; missing: {', '.join(missing)}" if missing else ""))
        return tuple(finite_metres(value[axis], f"target of {axis}") for axis in axes)
    if len(axes) != 1:
        raise TargetError(f"target must name the axes {', '.join(axes)}, e.g. "
                          + "{" + ", ".join(f'"{a}": 0.5' for a in axes) + "}")
    return (finite_metres(value),)


def travel_problem(cfg: Config, targets: Sequence[float]) -> str | None:
    """Why the axes cannot head for `targets` (m, in the order of `axis_names`): a target outside its axis's
    soft travel limits; None when they can."""
    names = axis_names(cfg)
    for axis, value in zip(names, targets, strict=True):
        lim = axis_limits(cfg, axis)
        if not lim.travel_min_m <= value <= lim.travel_max_m:
            which = "" if len(names) == 1 else f"{axis} "
            return f"{which}target {value:g} m outside the travel limits {lim.travel_min_m:g} … {lim.travel_max_m:g} m"
    return None


def move_target(axes: Sequence[str], targets: Sequence[float], rope_lengths: Sequence[float] = ()) -> Any:
    """The `move` request's target: a number for a one-axis crane, else axis → m; with rope targets (m) a
    mapping that names them under `hoist`."""
    if not rope_lengths and len(axes) == 1:
        return targets[0]
    named: dict[str, Any] = dict(zip(axes, targets, strict=True))
    if rope_lengths:
        named["hoist"] = list(rope_lengths)
    return named


def parse_commission(value: Any) -> tuple[tuple[float, float], float, bool]:
    """A commission request's target: {"range": [A, B] (m), "speed_cap": F (a fraction of the rated speed)}, and
    optionally "dry_run": true (only check the plan and say what it would do)."""
    if not isinstance(value, Mapping) or not {"range", "speed_cap"} <= set(value) <= {"range", "speed_cap", "dry_run"}:
        raise TargetError(f'commission takes {{"range": [A, B], "speed_cap": F[, "dry_run": true]}}, got '
                          f'{_short(value)}')
    dry_run = value.get("dry_run", False)
    if not isinstance(dry_run, bool):
        raise TargetError(f"commission dry_run must be true or false, got {_short(dry_run)}")
    bounds = value["range"]
    if not isinstance(bounds, Sequence) or isinstance(bounds, str) or len(bounds) != 2:
        raise TargetError(f"commission range must be two positions [A, B] (m), got {_short(bounds)}")
    low, high = (finite_metres(v, "commission range end") for v in bounds)
    cap = value["speed_cap"]
    if not is_real_number(cap) or not math.isfinite(float(cap)):
        raise TargetError(f"commission speed cap must be a fraction of the rated speed, got {_short(cap)}")
    return (low, high), float(cap), dry_run


def parse_validation(value: Any) -> tuple[float, bool]:
    """A commission request's target for the validation move: {"validate": X (m)}, and optionally "dry_run": true
    (only check it and say what the daemon runs with)."""
    if not isinstance(value, Mapping) or not {"validate"} <= set(value) <= {"validate", "dry_run"}:
        raise TargetError(f'a validation move takes {{"validate": X[, "dry_run": true]}}, got {_short(value)}')
    dry_run = value.get("dry_run", False)
    if not isinstance(dry_run, bool):
        raise TargetError(f"commission dry_run must be true or false, got {_short(dry_run)}")
    return finite_metres(value["validate"], "validation target"), dry_run


REASON_MAX = 200   # characters of a bypass reason


def parse_reason(value: Any) -> str | None:
    """A bypass request's target: a reason (a non-empty line of text) switches the bypass on, None off."""
    if value is None:
        return None
    if not isinstance(value, str) or not value.strip() or len(value) > REASON_MAX or "\n" in value:
        raise TargetError(f"a bypass needs its reason: one line of text, at most {REASON_MAX} characters, got "
                          f"{_short(value)}")
    return value.strip()


def parse_speed_limit(value: Any) -> float | None:
    """A limit request's target: a speed limit (m/s, finite, above zero), or None (lift it)."""
    if value is None:
        return None
    if not is_real_number(value) or not math.isfinite(float(value)) or float(value) <= 0.0:
        raise TargetError(f"a speed limit must be a finite speed above 0 m/s, got {_short(value)}")
    return float(value)


def parse_deflections(value: Any, axes: Sequence[str]) -> tuple[tuple[float, ...], float]:
    """The deflection of every axis (a fraction of its rated speed, not yet range-checked), in the order of
    `axes`, and the hoist's: a number for a one-axis crane, or a mapping that names some axes and `hoist` (the
    others stand still)."""
    if isinstance(value, Mapping):
        unknown = sorted(set(map(str, value)) - {*axes, "hoist"})
        if unknown:
            raise TargetError(f"jog names the axes {', '.join(axes)} and hoist; unknown: {', '.join(unknown)}")
        return (tuple(_finite(value.get(axis, 0.0), f"deflection of {axis}") for axis in axes),
                _finite(value.get("hoist", 0.0), "deflection of hoist"))
    if len(axes) != 1:
        raise TargetError(f"jog must name the axes {', '.join(axes)}, e.g. "
                          + "{" + ", ".join(f'"{a}": 0.5' for a in axes) + "}")
    return (_finite(value, "deflection"),), 0.0


def _finite(value: Any, what: str) -> float:
    if not is_real_number(value) or not math.isfinite(float(value)):
        raise TargetError(f"{what} must be a finite fraction −1 … 1 of the rated speed, got {_short(value)}")
    return float(value)
