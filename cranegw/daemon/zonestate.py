"""The variable no-go zones' state file (`daemon.state_file`): read at start, written on every change.

The zones added over the socket (`cranegw zone add`) hold across a restart: the daemon shell writes them all
to this file whenever one is added or removed (a gateway `zone` event), atomically (a temporary file in the
same directory, fsync, rename, fsync of the directory), so that a crash or a power cut leaves the old file or
the new one, never half of one. At start it reads them back into the gateway before the first tick.

A state file that cannot be read or makes no sense (not JSON, not this format, a zone that is invalid or clashes
with the config's zones) stops the start with a clear error naming the file and the problem, and the file is
left as it is: the daemon never runs without no-go zones it was told to keep, nor overwrites them. A missing file
is no zones yet. The format: docs/CYCLES.md, "The zones' state file".
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from cranegw.core.zones import Zone, zone_from_dict
from cranegw.gateway import Event, Gateway

log = logging.getLogger("cranegw")

FORMAT = "cranegw-zones"
VERSION = 1


class StateFileError(Exception):
    """The state file exists and cannot be used; the message names it and the problem."""


def read_zones(path: Path, axes: Sequence[str], suspension_height_m: float) -> list[Zone]:
    """The variable zones of the state file at `path` ([] when there is none); StateFileError otherwise."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    except (OSError, UnicodeDecodeError) as exc:
        raise StateFileError(f"state file {path}: cannot be read: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        data = json.loads(text)
    except ValueError as exc:
        raise StateFileError(f"state file {path}: not JSON ({exc}): fix or remove it") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT or data.get("version") != VERSION \
            or not isinstance(data.get("zones"), list):
        raise StateFileError(f"state file {path}: not a {FORMAT} file of version {VERSION} (format, version, "
                             "zones): fix or remove it")
    zones = []
    for i, entry in enumerate(data["zones"]):
        try:
            zones.append(zone_from_dict(entry, False, axes, suspension_height_m))
        except ValueError as exc:
            raise StateFileError(f"state file {path}: zones[{i}]: {exc}") from None
    return zones


def write_zones(path: Path, zones: Sequence[Zone]) -> None:
    """Write the variable zones atomically; OSError when the file system refuses."""
    path.parent.mkdir(mode=0o750, parents=True, exist_ok=True)
    body = json.dumps({"format": FORMAT, "version": VERSION, "zones": [zone.as_dict() for zone in zones]}, indent=1)
    temporary = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(temporary, "w", encoding="utf-8") as out:
            out.write(body + "\n")
            out.flush()
            os.fsync(out.fileno())
        os.replace(temporary, path)
    except OSError:
        temporary.unlink(missing_ok=True)
        raise
    directory = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(directory)
    finally:
        os.close(directory)


class ZoneStateFile:
    """The state file of one gateway's variable zones: `load` at start, `attach` to write it on every change."""

    def __init__(self, path: str | Path, gateway: Gateway):
        self.path = Path(path)
        self.gateway = gateway
        self.error: str | None = None     # why the last write failed (None: the file holds every zone)
        self._daemon: Any = None

    def load(self) -> int:
        """Read the state file's zones into the gateway; how many. StateFileError naming the problem."""
        cfg = self.gateway.cfg
        zones = read_zones(self.path, self.gateway.axis_names, cfg.crane.suspension_height_m)
        try:
            self.gateway.restore_zones(zones)
        except ValueError as exc:
            raise StateFileError(f"state file {self.path}: {exc} (the config has changed?): fix or remove it") \
                from None
        log.info("state file %s: %d variable zone(s)%s", self.path, len(zones),
                 "" if not zones else ": " + ", ".join(zone.name for zone in zones))
        return len(zones)

    def attach(self, daemon: Any) -> None:
        self._daemon = daemon
        daemon.on_event.append(self.event)
        daemon.status_sections["zones_state"] = self.status

    def event(self, event: Event) -> None:
        if event.kind != "zone" or event.data.get("action") not in ("add", "remove"):
            return
        variable = [zone for zone in self.gateway.zones.all() if not zone.fixed]
        try:
            write_zones(self.path, variable)
        except OSError as exc:
            self.error = f"{exc.strerror or exc}: {exc.filename or self.path}"
            self._daemon.shell_event(Event(event.time, "zone", f"state file {self.path} not written: {self.error}; "
                                           "the zones hold until the daemon restarts",
                                           {"persisted": False, "reason": self.error, "file": str(self.path)}))
            return
        self.error = None

    def status(self) -> dict[str, Any]:
        return {"file": str(self.path), "written": self.error is None, "error": self.error}
