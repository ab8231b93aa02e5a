"""Log lines for journald: logfmt (`level=info logger=cranegw msg="…"`) on stderr."""

from __future__ import annotations

import logging
import sys


class _LogfmtFormatter(logging.Formatter):
    """Compact structured lines for journald: `level=info logger=cranegw msg="…"`."""

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage().replace('"', "'")
        return f'level={record.levelname.lower()} logger={record.name} msg="{msg}"'


def setup_logging(verbose: bool = False) -> None:
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_LogfmtFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    logging.getLogger("can").setLevel(logging.WARNING)
