"""Numbers from the outside world: what counts as a real number, and JSON without NaN."""

from __future__ import annotations

import math
from typing import Any


def is_real_number(value: Any) -> bool:
    """A real number that fits a float: not a bool, not a string, not an int too large for a float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return False
    try:
        float(value)
    except OverflowError:
        return False
    return True


def is_finite_number(value: Any) -> bool:
    return is_real_number(value) and math.isfinite(value)


def json_safe(value: Any) -> Any:
    """JSON has no NaN or infinity (Foxglove and JSON parsers reject them): they become null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value
