"""Supervision of the gateway's inputs: the newest sample of each, its freshness and its plausibility.

Every input has a freshness deadline on the monotonic clock the shell passes in (bus timestamps never
enter here): its own (a heartbeat's), else `daemon.encoder_timeout_periods` periods. A sample is
implausible when it is not a finite number or lies outside what the crane can physically do: a position
outside the travel limits or a step faster than the top speed, a swing beyond the physical swing limit, a rope
length beyond the hoist's limits (by more than its following error) or a rope step faster than its top speed.
"""

from __future__ import annotations

import math
from typing import Any

from cranegw.config import TROLLEY, Config, LimitsConfig, axis_limits
from cranegw.protocol.base import HEARTBEAT, MASTER_SWITCH, POSITION, ROPE, SWING, InputSpec, Sample

# a position step may exceed the top speed by this many encoder steps (quantisation, sampling jitter)
JUMP_ALLOWANCE_STEPS = 3
# how a position fault names the travel limits (OPC UA shows such a fault as MOTION_LIMITER active)
TRAVEL_LIMITS_FAULT = "outside the travel limits"


def late(age: float, deadline: float) -> bool:
    """Past the deadline by more than rounding (1 ns): a sample exactly one deadline old is still on time."""
    return age > deadline + 1e-9


class Input:
    """The newest accepted sample of one input, with its receive time (s)."""

    __slots__ = ("deadline", "fresh", "limits", "received_at", "spec", "values")

    def __init__(self, spec: InputSpec, deadline: float, limits: LimitsConfig | None = None):
        self.spec = spec
        self.deadline = deadline
        self.limits = limits          # a position's: its own axis's limits (resolved once, checked every frame)
        self.values: dict[str, Any] = {}
        self.received_at: float | None = None
        self.fresh = False           # a new accepted sample since the last tick

    def age(self, now: float) -> float:
        return math.inf if self.received_at is None else now - self.received_at

    def overdue(self, now: float) -> bool:
        """No sample for longer than the deadline (or none at all)."""
        return self.received_at is None or now - self.received_at > self.deadline + 1e-9

    def stale_message(self, now: float, lost: str = "") -> str:
        """`<label>[ lost]: no valid frame for … ms (deadline … ms)`."""
        what = "none" if self.spec.kind == HEARTBEAT else "no valid frame"
        return (f"{self.spec.label}{lost}: {what} for {self.age(now) * 1000:.1f} ms "
                f"(deadline {self.deadline * 1000:.1f} ms)")


def make_inputs(specs: tuple[InputSpec, ...], cfg: Config) -> dict[str, Input]:
    default = cfg.daemon.encoder_timeout_periods * cfg.daemon.period_s
    return {spec.name: Input(spec, spec.timeout_s if spec.timeout_s is not None else default,
                             axis_limits(cfg, spec.axis or TROLLEY) if spec.kind == POSITION else None)
            for spec in specs}


def implausible(cfg: Config, slot: Input, sample: Sample) -> str | None:
    """Why a sample cannot be true of the crane, or None (positions against their own axis's limits)."""
    for key, value in sample.values.items():
        # a float signal of a DBC or an EDS can carry NaN or infinity, which no comparison below would catch
        if isinstance(value, float) and not math.isfinite(value):
            return f"{slot.spec.label}: {key} = {value!r} is not a number the sensor can read (a non-finite value)"
    kind = slot.spec.kind
    if kind == POSITION:
        axis = slot.spec.axis or TROLLEY
        limits = slot.limits
        x = sample.values["position_m"]
        overrun = limits.travel_overrun_m
        if not limits.travel_min_m - overrun <= x <= limits.travel_max_m + overrun:
            return f"{axis} position {x:.4f} m {TRAVEL_LIMITS_FAULT} " \
                   f"{limits.travel_min_m:g} … {limits.travel_max_m:g} m (by more than " \
                   f"limits.travel_overrun_m = {overrun * 1000:g} mm)"
        if slot.values and sample.steps is not None:
            step = abs(x - slot.values["position_m"])
            allowed = (limits.max_speed_m_s * sample.steps * cfg.daemon.period_s
                       + JUMP_ALLOWANCE_STEPS * slot.spec.resolution)
            if step > allowed:
                return f"{slot.spec.label} jumped {step * 1000:.2f} mm in {sample.steps} period(s): more than the " \
                       f"physical top speed {limits.max_speed_m_s:g} m/s allows"
    elif kind == ROPE:
        h = cfg.hoist
        length = sample.values["rope_length_m"]
        margin = h.following_error_m
        if not h.rope_length_min_m - margin <= length <= h.rope_length_max_m + margin:
            return f"rope length {length:.4f} m beyond the hoist limits {h.rope_length_min_m:g} … " \
                   f"{h.rope_length_max_m:g} m"
        if slot.values and sample.steps is not None:
            step = abs(length - slot.values["rope_length_m"])
            allowed = h.max_speed_m_s * sample.steps * cfg.daemon.period_s + JUMP_ALLOWANCE_STEPS * slot.spec.resolution
            if step > allowed:
                return f"{slot.spec.label} jumped {step * 1000:.2f} mm in {sample.steps} period(s): more than the " \
                       f"hoist's top speed {h.max_speed_m_s:g} m/s allows"
    elif kind == SWING:
        limit = math.radians(cfg.limits.swing_max_deg)
        for key, direction in (("swing_angle_rad", ""), ("swing_angle_y_rad", " in y")):
            th = sample.values.get(key)
            if th is not None and abs(th) > limit:
                return f"swing angle{direction} {math.degrees(th):.2f}° beyond the physical limit " \
                       f"{cfg.limits.swing_max_deg:g}°"
    elif kind == MASTER_SWITCH:
        for key, value in sample.values.items():
            if key.endswith("_deflection") and not -1.0 <= value <= 1.0:
                return f"{slot.spec.label}: {key.removesuffix('_deflection')} deflection {value:g} beyond −1 … 1"
    return None


def missing(inputs: dict[str, Input], now: float) -> str:
    """The inputs an enable needs that are not fresh, or "" (neither a heartbeat nor the master switch is needed
    to enable)."""
    stale = [f"{name} (age {slot.age(now) * 1000:.0f} ms)" if slot.received_at is not None else f"{name} (none yet)"
             for name, slot in inputs.items() if slot.spec.kind not in (HEARTBEAT, MASTER_SWITCH) and slot.overdue(now)]
    return ("no fresh " + ", ".join(stale)) if stale else ""
