"""Encoding the log's messages: compact JSON, floats written with the decimals declared for their field.

A channel's decimals (field → decimals, e.g. `cranegw.gateway.record.TICK_DECIMALS`) state the meaningful
precision of a value; writing a float with just those decimals is most of what keeps the log small (a
float's noise digits do not compress). They live beside the schema, not in it: a `multipleOf` would be
checked by JSON-schema validators, and rounded binary floats fail it.
"""

from __future__ import annotations

import json
import math
from typing import Any

import orjson

from cranegw.core.numbers import json_safe


def rounding_plan(decimals: dict, schema: dict, where: str = "") -> dict:
    """The encoder's plan from a channel's decimals (field → decimals, or a nested mapping for an object
    field), checked against its schema: every field named is a number (or object) property of it."""
    plan: dict = {}
    properties = schema.get("properties", {})
    for name, rule in decimals.items():
        prop = properties.get(name, {})
        if isinstance(rule, dict) and prop.get("type") == "object":
            plan[name] = rounding_plan(rule, prop, f"{where}{name}.")
        elif type(rule) is int and 0 <= rule <= 15 and prop.get("type") == "number":
            plan[name] = rule
        else:
            raise ValueError(f"{where}{name}: decimals {rule!r} for a {prop.get('type', 'missing')} property "
                             "(an integer 0 … 15 for a number, a mapping for an object)")
    return plan


_dumps = json.JSONEncoder(separators=(",", ":"), allow_nan=False).encode
_KEYS: dict[str, str] = {}


def _plain(value: Any) -> str:
    kind = type(value)
    if kind is int:
        return str(value)
    if kind is bool:
        return "true" if value else "false"
    try:
        return _dumps(value)
    except ValueError:
        return _dumps(json_safe(value))


def _json_with_plan(plan: dict, message: dict, top: bool = False) -> str:
    parts = []
    for key, value in message.items():
        if top and (value is None or (type(value) is float and not math.isfinite(value))):
            continue  # a value that does not exist is left out: a schema property has one type, never null
        prefix = _KEYS.get(key)
        if prefix is None:
            prefix = _KEYS.setdefault(key, _dumps(key) + ":") if len(_KEYS) < 10_000 else _dumps(key) + ":"
        rule = plan.get(key)
        if type(rule) is int and type(value) is float and math.isfinite(value):
            # fixed decimals: the same width tick after tick, which zstd matches more cheaply
            parts.append(f"{prefix}{value:.{rule}f}")
        elif type(rule) is dict and type(value) is dict:
            parts.append(prefix + _json_with_plan(rule, value))
        else:
            parts.append(prefix + _plain(value))
    return "{" + ",".join(parts) + "}"


def encode_message(plan: dict, message: dict) -> bytes:
    """Compact JSON of a message; floats of fields in `plan` (see `rounding_plan`) written with exactly
    their decimals. A field of the message whose value is None, NaN or infinite is left out; deeper
    down (free-form data) NaN and infinities are written as null."""
    return _json_with_plan(plan, message, top=True).encode()


def decode_message(data: bytes) -> Any:
    """One message body (JSON) as Python values; orjson: an hour of ticks decodes in ~3 s, not ~12 s."""
    return orjson.loads(data)
