"""Encoding the log's messages: compact JSON, floats written with the decimals their schema declares.

The schema states the meaningful precision of a value (`multipleOf`, a power of ten); writing a float
with just those decimals is most of what keeps the log small (a float's noise digits do not compress).
"""

from __future__ import annotations

import json
import math
from typing import Any

import orjson

from cranegw.core.numbers import json_safe


def _decimals_of(step: float, where: str) -> int:
    decimals = round(-math.log10(step))
    if not math.isclose(10.0 ** -decimals, step, rel_tol=1e-9):
        raise ValueError(f"{where}: multipleOf {step} is not a power of ten")
    return decimals


def rounding_plan(schema: dict, where: str = "") -> dict:
    """Field → decimals (or a nested plan) for every number property declaring `multipleOf` (a power of ten).

    The schema states the meaningful precision of a value; rounding to it is most of what keeps the log
    small (a float's noise digits do not compress).
    """
    plan: dict = {}
    for name, prop in schema.get("properties", {}).items():
        if prop.get("type") == "number" and "multipleOf" in prop:
            plan[name] = _decimals_of(prop["multipleOf"], f"{where}{name}")
        elif prop.get("type") == "object":
            sub = rounding_plan(prop, f"{where}{name}.")
            if sub:
                plan[name] = sub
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


def _json_with_plan(plan: dict, message: dict) -> str:
    parts = []
    for key, value in message.items():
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
    their declared decimals; NaN and infinities as null."""
    if plan:
        return _json_with_plan(plan, message).encode()
    return _plain(message).encode()


def decode_message(data: bytes) -> Any:
    """One message body (JSON) as Python values; orjson: an hour of ticks decodes in ~3 s, not ~12 s."""
    return orjson.loads(data)
