"""One axis of the crane in the gateway: its inputs, its target and its settle check.

A crane with two axes is two `Axis` instances under one state machine and one control law (the planner
plans both axes together: a planar move and the 3-D swing couple them).
"""

from __future__ import annotations

import math

from cranegw.config import Config
from cranegw.core.metrics import SettleRule, SettleTimer
from cranegw.core.sensors import Measurement
from cranegw.gateway.supervision import Input

# the swing values of an axis's direction in a swing input's samples
SWING_KEYS = {"trolley": ("swing_angle_rad", "swing_rate_rad_s"), "bridge": ("swing_angle_y_rad", "swing_rate_y_rad_s")}


class Axis:
    """The axis `name` (index `index` of the control law), measured by the input `position_input` and, for its
    swing, `swing_input` (or none)."""

    def __init__(self, name: str, index: int, cfg: Config, position_input: str, swing_input: str | None):
        self.name = name
        self.index = index
        self.position_input = position_input
        self.swing_input = swing_input
        self._angle_key, self._rate_key = SWING_KEYS[name]
        # the swing sensor's zero (θx): what it reads with the payload hanging still
        self._swing_zero = math.radians(cfg.crane.swing_sensor_zero_deg) if name == "trolley" else 0.0
        self.target: float | None = None
        self.settled = False         # the last move ended by the settle rule, and no move began since
        self._settle = SettleTimer(SettleRule.from_config(cfg))

    def measurement(self, inputs: dict[str, Input]) -> Measurement:
        """The newest samples: position (m), swing angle in this axis's direction (rad, 0 without a swing
        sensor), swing rate (rad/s from the sensor, None without one)."""
        position = inputs[self.position_input].values.get("position_m", 0.0)
        swing = inputs[self.swing_input].values if self.swing_input is not None else {}
        angle = swing.get(self._angle_key)
        return Measurement(position, 0.0 if angle is None else angle - self._swing_zero, swing.get(self._rate_key))

    def has_position(self, inputs: dict[str, Input]) -> bool:
        return inputs[self.position_input].received_at is not None

    def retarget(self, target: float) -> None:
        self.target = target
        self.settled = False
        self._settle.reset()

    def settle_reached(self, now: float, position: float, planned: float, swing_angle: float, velocity: float) -> bool:
        """Feed one tick of a move to the settle rule (swing: the magnitude the crane's rule judges); True once
        this axis has settled."""
        target = self.target if self.target is not None else position
        if self._settle.update(now, self._settle.rule.holds(position, planned, target, swing_angle, velocity)):
            self.settled = True
        return self.settled

    def restart_settle(self) -> None:
        self._settle.reset()
