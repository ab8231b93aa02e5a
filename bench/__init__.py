"""The benchmarks; `python -m bench` runs them all (see bench/__main__.py)."""

from __future__ import annotations

import sys
from collections.abc import Sequence


def command_line(module: str, argv: Sequence[str] | None = None) -> str:
    """The `command: …` line every benchmark ends with: how to run it again exactly (argv None: this
    process's own arguments)."""
    args = list(argv) if argv is not None else sys.argv[1:]
    return " ".join(["command: python -m", module, *args])
