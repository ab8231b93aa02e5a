"""What the gateway tells the log and the operator: events, and replies to requests."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

# state: a transition; fault: a latched fault or its reset; command: an operator command (accepted or
# refused); target: a new target; sensor: the swing sensor lost or back; bus: a receive or send failure;
# audit: what the control socket refused before it reached the gateway; protocol: what the drive protocol
# reports of its own (a node booted, a fault reset confirmed); log: the MCAP log stopped or resumed (the
# daemon's, never the gateway's: logging is not a safety function); mode: the operational mode changed (OPC
# 40020: MANUAL, SEMIAUTOMATIC, BYPASS_ON), a manual command lapsed (the deadman); sway: the sway supervision
# stopped the crane (a growing oscillation); path: a leg's plan over the no-go zones, a phase of it issued or
# cancelled; cycle: a semi-automatic cycle started, paused, resumed or ended, an entry's state changed (pending →
# active → reached or skipped, with the reason); zone: a variable no-go zone added or removed over the socket, or
# its state file not written; commission: a commissioning run's step done, its end or its failure; approach: manual
# mode's soft approach started or ended holding the operator back from a zone; anticollision: the measured load came
# within a zone's margin (the crane stops) or into its box (a fault); opcua: the OPC UA server's process ended (the
# daemon's, as log)
EVENT_KINDS = ("state", "fault", "command", "target", "sensor", "bus", "audit", "protocol", "log", "mode", "sway",
               "path", "cycle", "zone", "commission", "approach", "anticollision", "opcua")


@dataclass
class Event:
    """Something the log and the operator must know, at `time` (s, the gateway's clock)."""

    time: float
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)


def event_level(event: Event) -> str:
    """How serious an event is, as a log level: ERROR for a latched fault, WARNING for what degrades or was
    refused (a bus failure, a swing sensor lost, a refused command, an audit, the log stopped or messages
    lost), INFO for the rest."""
    data = event.data
    if event.kind == "fault":
        return "INFO" if "cleared" in data else "ERROR"
    if event.kind in ("bus", "audit", "sway", "anticollision", "opcua"):
        return "WARNING"
    if event.kind in ("cycle", "zone") and (data.get("state") == "ended" or data.get("persisted") is False):
        return "WARNING"
    if event.kind == "sensor":
        return "INFO" if data.get("swing_source") == "measured" else "WARNING"
    if event.kind == "command" and data.get("accepted") is False:
        return "WARNING"
    if event.kind == "log":
        return "INFO" if data.get("writing") and not data.get("lost") else "WARNING"
    return "INFO"


@dataclass
class Reply:
    ok: bool
    message: str = ""
    data: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"ok": self.ok}
        out["message" if self.ok else "error"] = self.message
        out.update(self.data)
        return out
