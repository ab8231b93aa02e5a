"""The benchmarks; `python -m bench` runs them all (see bench/__main__.py)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def command_line(module: str, argv: Sequence[str] | None = None) -> str:
    """The `command: …` line every benchmark ends with: how to run it again exactly (argv None: this
    process's own arguments)."""
    args = list(argv) if argv is not None else sys.argv[1:]
    return " ".join(["command: python -m", module, *args])


# issue 25: a figure that misses its goal by more than this share prints MISSED (CI's log shows it)
BUDGET_MARGIN = 0.2


def verdict(figure: float, goal: float, higher_is_better: bool = False) -> str:
    """`met`, `missed by N % (within the 20 % margin)` or `MISSED by N %` of a figure against its goal."""
    ratio = goal / figure if higher_is_better else figure / goal
    if ratio <= 1:
        return "met"
    over = (ratio - 1) * 100
    if ratio <= 1 + BUDGET_MARGIN:
        return f"missed by {over:.0f} % (within the 20 % margin)"
    return f"MISSED by {over:.0f} %"
