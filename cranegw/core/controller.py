"""The tracking controller: PD on the planned trajectory with friction feed-forward, saturated."""

from __future__ import annotations

import math

from cranegw.config import ControllerConfig, CraneConfig
from cranegw.core.physics import girder_friction
from cranegw.core.planner import Setpoint


class ForceCommand:
    """One tick's controller output, with every term for the log (forces in N)."""

    __slots__ = ("acceleration_term", "derivative_term", "error", "error_rate", "force", "friction_term",
                 "proportional_term", "saturated", "unsaturated_force")

    def __init__(self) -> None:
        self.error = 0.0              # e = x − xc, m
        self.error_rate = 0.0         # ė = ẋ − ẋc, m/s
        self.proportional_term = 0.0  # −kp·e
        self.derivative_term = 0.0    # −kd·ė
        self.friction_term = 0.0      # fr0·tanh(v/ξ) − kr·|v|·v, v = ẋc or ẋ
        self.acceleration_term = 0.0  # (M + m)·ẍc when enabled
        self.unsaturated_force = 0.0
        self.force = 0.0
        self.saturated = False

    def as_dict(self) -> dict[str, float | bool]:
        return {name: getattr(self, name) for name in self.__slots__}


class TrackingController:
    """Fa = −kp·e − kd·ė + fr0·tanh(v/ξ) − kr·|v|·v [+ (M + m)·ẍc], e = x − xc, saturated to ±force_limit_n.

    The friction feed-forward's v (`friction_compensation`): the planned velocity ẋc, or the measured ẋ
    as in the paper. On ẋ, the quantised encoder's velocity steps pass through the friction model's
    slope fr0/ξ (440 N·s/m for the paper's crane) and the force chatters at standstill; ẋc is zero there.
    """

    def __init__(self, gains: ControllerConfig, crane: CraneConfig, feedforward_by_default: bool):
        """`feedforward_by_default`: what `acceleration_feedforward: auto` means for the planner in use."""
        self.gains = gains
        mode = gains.acceleration_feedforward
        self.feedforward = mode == "on" or (mode == "auto" and feedforward_by_default)
        self.friction_on_plan = gains.friction_compensation == "planned"
        self.friction = gains.friction_compensation != "off"
        self.crane = crane
        self.total_mass = crane.trolley_mass_kg + crane.payload_mass_kg
        self.command = ForceCommand()

    def update(self, setpoint: Setpoint, trolley_position: float, trolley_velocity: float) -> ForceCommand:
        g, c = self.gains, self.command
        c.error = trolley_position - setpoint.position
        c.error_rate = trolley_velocity - setpoint.velocity
        c.proportional_term = -g.kp_n_m * c.error
        c.derivative_term = -g.kd_n_s_m * c.error_rate
        if self.friction:
            c.friction_term = girder_friction(setpoint.velocity if self.friction_on_plan else trolley_velocity,
                                              self.crane)
        else:
            c.friction_term = 0.0
        c.acceleration_term = self.total_mass * setpoint.acceleration if self.feedforward else 0.0
        force = c.proportional_term + c.derivative_term + c.friction_term + c.acceleration_term
        if not math.isfinite(force):
            raise ValueError(f"non-finite force from x={trolley_position!r}, ẋ={trolley_velocity!r}")
        c.unsaturated_force = force
        limit = g.force_limit_n
        c.saturated = abs(force) > limit
        c.force = max(-limit, min(limit, force))
        return c
