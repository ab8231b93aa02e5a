"""The control socket's wire protocol: one JSON object per line each way.

Request: ``{"command": "move", "target": 0.6}`` (``target`` only with ``move``: a number, or a mapping
axis → number, which on a crane with a hoist may name the rope targets too: ``"hoist": [0.4]`` or
``[0.4, 0.75]``, m). Reply: ``{"ok": true, "message": …, …}`` or ``{"ok": false, "error": …}``. Malformed
JSON, a non-object, unknown keys or commands, and a target that is not a finite number (NaN, ±Infinity,
1e999, strings, booleans, nested values) are refused here, before they reach the gateway. ``bypass`` takes
its reason, a line of text (or null: the bypass off). ``cycle`` and ``zone`` take a mapping, which the gateway
checks by its own schema (the cycle file's, `cranegw.config.cycle`; a zone's, `cranegw.core.zones`);
``commission`` its plan, ``{"range": [A, B], "speed_cap": F}`` (and ``"dry_run": true`` to only check it).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from typing import Any

from cranegw.control.commands import (
    COMMANDS,
    TargetError,
    finite_metres,
    parse_commission,
    parse_reason,
    parse_speed_limit,
    parse_validation,
)
from cranegw.core.numbers import json_safe


class RequestError(ValueError):
    """A request line that must not reach the gateway; the message is the reply's error."""


def _refuse_constant(name: str) -> float:
    raise RequestError(f"{name} is not a number a crane can move to")


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "…"


def parse_request(line: bytes) -> tuple[str, Any]:
    """One request line → (command, target: None, a float in m, or a mapping axis → float in m);
    raises RequestError for anything else."""
    try:
        data = json.loads(line.decode("utf-8"), parse_constant=_refuse_constant)
    except RequestError:
        raise
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise RequestError(f"malformed JSON: {exc}") from None
    if not isinstance(data, dict):
        raise RequestError(f"a request is a JSON object, got {type(data).__name__}")
    unknown = sorted(set(data) - {"command", "target"})
    if unknown:
        raise RequestError(f"unknown keys {', '.join(repr(k) for k in unknown)} (known: command, target)")
    command = data.get("command")
    if not isinstance(command, str) or command not in COMMANDS:
        raise RequestError(f"unknown command {_short(command)} (known: {', '.join(COMMANDS)})")
    target = data.get("target")
    if not COMMANDS[command].takes_target:
        if target is not None:
            raise RequestError(f"{command} takes no target")
        return command, None
    if COMMANDS[command].takes_mapping:
        if not isinstance(target, Mapping):     # its content is checked by its own schema, in the gateway
            raise RequestError(f"{command} takes a mapping, got {_short(target)}")
        return command, target
    try:
        if command == "bypass":
            return command, parse_reason(target)
        if command == "limit":
            return command, parse_speed_limit(target)
        if command == "commission" and isinstance(target, Mapping) and "validate" in target:
            to, dry_run = parse_validation(target)
            return command, {"validate": to, "dry_run": dry_run}
        if command == "commission":
            (low, high), cap, dry_run = parse_commission(target)
            return command, {"range": [low, high], "speed_cap": cap, "dry_run": dry_run}
        if command == "jog" and isinstance(target, Mapping):
            return command, {str(axis): finite_metres(value, f"deflection of {axis}") for axis, value in target.items()}
        if isinstance(target, Mapping):
            return command, {str(axis): _rope_lengths(value) if axis == "hoist" else
                             finite_metres(value, f"target of {axis}") for axis, value in target.items()}
        return command, finite_metres(target)
    except TargetError as exc:
        raise RequestError(str(exc)) from None


def encode_reply(reply: dict[str, Any]) -> bytes:
    """One reply line; values that are not finite numbers become null (JSON has no NaN)."""
    try:
        text = json.dumps(reply, allow_nan=False, separators=(",", ":"))
    except ValueError:
        text = json.dumps(json_safe(reply), separators=(",", ":"))
    return text.encode() + b"\n"


def error_reply(message: str) -> bytes:
    return encode_reply({"ok": False, "error": message})


def encode_request(command: str, target: Any = None) -> bytes:
    """One request line (the client's side)."""
    message: dict[str, Any] = {"command": command}
    if target is not None:
        message["target"] = target
    return json.dumps(message).encode() + b"\n"


def _rope_lengths(value: Any) -> list[float]:
    """A move's rope targets: a list of one or two finite numbers of metres."""
    if not isinstance(value, list) or not 1 <= len(value) <= 2:
        raise TargetError(f"hoist must be a list of one or two rope lengths in m, got {_short(value)}")
    return [finite_metres(v, "rope length") for v in value]
