"""The gateway's state machine: DISABLED → HOLDING (enabled, holding position) → MOVING → HOLDING.

FAULT is latched with its reason (zero force, drive disabled, quick stop) and only `reset` clears it,
once its cause is gone. Start-up is DISABLED, and FAULT as soon as the drive reports a latched fault (the
watchdog trip a dead predecessor left behind): a restart never resumes motion.
"""

from __future__ import annotations

import enum


class GatewayState(enum.Enum):
    DISABLED = "DISABLED"
    HOLDING = "HOLDING"
    MOVING = "MOVING"
    FAULT = "FAULT"

    @property
    def active(self) -> bool:
        """The drive is enabled and the control law runs."""
        return self in (GatewayState.HOLDING, GatewayState.MOVING)
