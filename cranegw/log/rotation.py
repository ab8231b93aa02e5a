"""When to start a new MCAP log file, what to call it, and which old files to delete.

Pure decisions: sizes and times are passed in (times in ns since the Unix epoch), nothing here touches
the file system or reads a clock. `cranegw.log.files` acts on the answers.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterable

LOG_PREFIX = "cranegw"
_NAME = re.compile(r"^(?P<prefix>[A-Za-z0-9_.-]+?)-(?P<stamp>\d{8}T\d{6}Z)-(?P<seq>\d{4,})\.mcap$")


def log_file_name(start_ns: int, sequence: int, prefix: str = LOG_PREFIX) -> str:
    """`cranegw-20261213T090000Z-0001.mcap`: the UTC second the file was opened and a sequence number.

    Names sort in the order the files were written (the sequence breaks ties within one second).
    """
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(start_ns // 1_000_000_000))
    return f"{prefix}-{stamp}-{sequence:04d}.mcap"


def parse_log_file_name(name: str) -> tuple[str, str, int] | None:
    """(prefix, UTC stamp, sequence) of a name made by `log_file_name`, or None for any other name."""
    m = _NAME.match(name)
    return (m["prefix"], m["stamp"], int(m["seq"])) if m else None


def log_sort_key(name: str) -> tuple[str, int, str]:
    """Sort key putting our log files in the order they were written (others by name, after ours)."""
    parsed = parse_log_file_name(name)
    return (parsed[1], parsed[2], name) if parsed else ("~", 0, name)


def next_sequence(existing_names: Iterable[str], prefix: str = LOG_PREFIX) -> int:
    """One more than the highest sequence number of our files already in the directory (1 if none)."""
    seqs = [p[2] for p in map(parse_log_file_name, existing_names) if p and p[0] == prefix]
    return max(seqs, default=0) + 1


def should_rotate(file_bytes: int, opened_ns: int, now_ns: int, max_file_bytes: int | None,
                  max_file_age_s: float | None) -> bool:
    """A file is closed when it reaches `max_file_bytes` or has been open `max_file_age_s` (None: no limit)."""
    if max_file_bytes is not None and file_bytes >= max_file_bytes:
        return True
    return max_file_age_s is not None and now_ns - opened_ns >= max_file_age_s * 1e9


def files_to_delete(files: list[tuple[str, int]], max_total_bytes: int | None, keep: str) -> list[str]:
    """The oldest files to delete so that the total size is at most `max_total_bytes`.

    `files` is (name, size in bytes), oldest first; `keep` (the file being written) is never deleted,
    even if it alone exceeds the cap.
    """
    if max_total_bytes is None:
        return []
    total = sum(size for _, size in files)
    doomed = []
    for name, size in files:
        if total <= max_total_bytes:
            break
        if name == keep:
            continue
        doomed.append(name)
        total -= size
    return doomed
