"""One axis of the crane in the gateway: its inputs, its control law, its target and its settle check.

A crane with two axes is two `Axis` instances under one state machine (`cranegw.gateway.gateway`).
"""

from __future__ import annotations

from cranegw.config import Config
from cranegw.core.controller import ForceCommand
from cranegw.core.law import ControlLaw
from cranegw.core.metrics import SettleRule, SettleTimer
from cranegw.core.scurve import SCurve
from cranegw.core.sensors import Measurement
from cranegw.gateway.supervision import Input


class Axis:
    """The axis `name`, measured by the input `position_input` and, for its swing, `swing_input` (or none)."""

    def __init__(self, name: str, cfg: Config, position_input: str, swing_input: str | None):
        self.name = name
        self.cfg = cfg
        self.position_input = position_input
        self.swing_input = swing_input
        self.law = ControlLaw(cfg)
        self.target: float | None = None
        self.settled = False         # the last move ended by the settle rule, and no move began since
        self._settle = SettleTimer(SettleRule.from_config(cfg.planner))

    @property
    def command(self) -> ForceCommand:
        return self.law.controller.command

    def measurement(self, inputs: dict[str, Input]) -> Measurement:
        """The newest samples: position (m), swing angle (rad, 0 without a swing sensor), swing rate (rad/s
        from the sensor, None without one)."""
        position = inputs[self.position_input].values.get("position_m", 0.0)
        swing = inputs[self.swing_input].values if self.swing_input is not None else {}
        return Measurement(position, swing.get("swing_angle_rad", 0.0), swing.get("swing_rate_rad_s"))

    def has_position(self, inputs: dict[str, Input]) -> bool:
        return inputs[self.position_input].received_at is not None

    def hold(self, t: float, position: float, swing_angle: float, known: bool) -> None:
        """Restart the control law at rest at `position` (m) at time t; `known`: a position was received
        (else there is no target)."""
        self.law.reset(t, position, swing_angle)
        self.target = position if known else None

    def rebuild(self, t: float, curve: SCurve | None, position: float, swing_angle: float, known: bool) -> None:
        """A fresh control law with another S-curve (None: the configured one), at rest at `position`."""
        self.law = ControlLaw(self.cfg, curve)
        self.hold(t, position, swing_angle, known)

    def retarget(self, target: float) -> None:
        self.law.retarget(target)
        self.target = target
        self.settled = False
        self._settle.reset()

    def update(self, t: float, measurement: Measurement) -> ForceCommand:
        return self.law.update(t, measurement)

    def settle_reached(self, now: float, position: float, swing_angle: float) -> bool:
        """Feed one tick of a move to the settle rule; True once the move has settled."""
        sp = self.law.planner.setpoint
        target = self.target if self.target is not None else position
        holds = self._settle.rule.holds(position, sp.position, target, swing_angle, self.law.trolley_velocity)
        if self._settle.update(now, holds):
            self.settled = True
        return self.settled

    def restart_settle(self) -> None:
        self._settle.reset()
