"""The gateway's state machine: DISABLED → HOLDING (enabled, holding position) → MOVING → HOLDING.

A protocol whose drives confirm enabling in steps (`DriveProtocol.enable_handshake`, CiA 402) passes
through ENABLING on the way from DISABLED to HOLDING: zero force, the drive told to enable, until every
drive reports ENABLED. FAULT is latched with its reason (zero force, drive disabled, quick stop) and only
`reset` clears it, once its cause is gone. Start-up is DISABLED, and FAULT as soon as a drive reports a
latched fault (the watchdog trip a dead predecessor left behind): a restart never resumes motion.
"""

from __future__ import annotations

import enum


class GatewayState(enum.Enum):
    DISABLED = "DISABLED"
    ENABLING = "ENABLING"
    HOLDING = "HOLDING"
    MOVING = "MOVING"
    FAULT = "FAULT"

    @property
    def active(self) -> bool:
        """The drive is enabled and the control law runs."""
        return self in (GatewayState.HOLDING, GatewayState.MOVING)

    @property
    def supervised(self) -> bool:
        """The drive is being enabled or is enabled: every input's deadline counts."""
        return self in (GatewayState.ENABLING, GatewayState.HOLDING, GatewayState.MOVING)
