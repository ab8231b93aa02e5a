"""The hoist in the gateway: the rope's inputs, the rope targets of a move, the hoist command of every tick and
the hoist's supervision (following error, slack rope).

A crane with a hoist (`hoist.drive` velocity or position) has a `rope` input (the hoist encoder) and a
`drive_status` input of the axis `hoist` (the hoist drive, whose `actual_force_n` is the rope tension).
The hoist drive never runs in torque mode: disabled or faulted, its command holds the rope (speed 0, or the
rope length where it is) and the drive's brake holds the load.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from cranegw.config import Config, ConfigError
from cranegw.control.commands import TargetError, finite_metres
from cranegw.core.hoist import rope_target_problem
from cranegw.core.law import ControlLaw
from cranegw.gateway.supervision import Input
from cranegw.protocol.base import DRIVE_STATUS, HOIST, ROPE, HoistCommand


class Hoist:
    """The hoist's part of the gateway, for the inputs `rope_input` and `status_input`."""

    def __init__(self, cfg: Config, rope_input: str, status_input: str):
        self.cfg = cfg
        self.rope_input = rope_input
        self.status_input = status_input
        self.tolerance_m = cfg.planner.settle_tolerance_m
        self.slack_tension_n = cfg.hoist.slack_load_fraction * cfg.crane.payload_mass_kg * cfg.crane.gravity_m_s2

    @classmethod
    def of(cls, cfg: Config, inputs: dict[str, Input], protocol: str) -> Hoist | None:
        """The hoist of a crane with one (None without); ConfigError when the protocol gives it no inputs."""
        if cfg.hoist.drive == "none":
            return None
        ropes = [name for name, slot in inputs.items() if slot.spec.kind == ROPE]
        statuses = [name for name, slot in inputs.items() if slot.spec.kind == DRIVE_STATUS and slot.spec.axis == HOIST]
        if len(ropes) != 1 or len(statuses) != 1:
            raise ConfigError([f"hoist.drive = {cfg.hoist.drive!r}: the {protocol} protocol gives the hoist no rope "
                               "encoder and hoist drive status"])
        return cls(cfg, ropes[0], statuses[0])

    def rope_length(self, inputs: dict[str, Input]) -> float | None:
        """The hoist encoder's newest rope length (m); None before its first sample."""
        return inputs[self.rope_input].values.get("rope_length_m")

    def rope_targets(self, value: Any) -> tuple[str | None, tuple[float, ...]]:
        """(why not, rope lengths) of a move's `hoist` entry: a number or a list of one or two, in m."""
        values = value if isinstance(value, Sequence) and not isinstance(value, (str, bytes)) else [value]
        try:
            lengths = tuple(finite_metres(v, "rope length") for v in values)
        except TargetError as exc:
            return str(exc), ()
        return rope_target_problem(self.cfg, lengths), lengths

    def safe_command(self, rope_length: float | None, quick_stop: bool = True) -> HoistCommand:
        """Hold the rope: speed 0, or the length where it is; disabled (the brake holds)."""
        if self.cfg.hoist.drive == "velocity":
            return HoistCommand(0.0, False, quick_stop)
        return HoistCommand(self.cfg.crane.rope_length_m if rope_length is None else rope_length, False, quick_stop)

    def command(self, law: ControlLaw, active: bool, quick_stop: bool, rope_length: float | None,
                enabling: bool = False) -> HoistCommand:
        """This tick's hoist command: the law's while the gateway is active, else hold; while it is enabling
        (a protocol whose drives confirm enabling, CiA 402), hold with the drive told to enable."""
        if active:
            return HoistCommand(law.hoist_command, True, False)
        held = self.safe_command(rope_length, quick_stop)
        return HoistCommand(held.setpoint, True, False) if enabling else held

    def settled(self, law: ControlLaw, rope_length: float | None) -> bool:
        """The rope has reached its last target: no second target pending, plan and encoder within the settle
        tolerance of it."""
        plan = law.rope.plan
        if plan.pending is not None or rope_length is None:
            return False
        target = plan.targets[-1]
        return abs(plan.sample(law.planner.last_time)[0] - target) <= self.tolerance_m \
            and abs(rope_length - target) <= self.tolerance_m

    def problem(self, now: float, law: ControlLaw, inputs: dict[str, Input]) -> str | None:
        """A fault of the hoist while the gateway is active: a following error or a slack rope."""
        rope_length = self.rope_length(inputs)
        limit = self.cfg.hoist.following_error_m
        if rope_length is not None:
            error = rope_length - law.rope.plan.sample(max(now, law.planner.last_time))[0]
            if abs(error) > limit:
                return (f"hoist: following error {error * 1000:+.1f} mm (rope {rope_length:.4f} m against the plan; "
                        f"hoist.following_error_m = {limit * 1000:g} mm)")
        tension = inputs[self.status_input].values.get("actual_force_n")
        if tension is not None and tension < self.slack_tension_n:
            return (f"hoist: slack rope: tension {tension:.1f} N below {self.slack_tension_n:.1f} N "
                    f"(hoist.slack_load_fraction = {self.cfg.hoist.slack_load_fraction:g} of the payload's weight)")
        return None

    def status(self, law: ControlLaw, inputs: dict[str, Input]) -> dict[str, Any]:
        """The hoist's part of the `status` reply."""
        return {"drive": self.cfg.hoist.drive, "rope_length_m": self.rope_length(inputs),
                "rope_targets_m": list(law.rope.plan.targets), "setpoint": law.hoist_command,
                "tension_n": inputs[self.status_input].values.get("actual_force_n")}
