"""Commissioning (issue 27): the crane identifies itself from its own motion, run by the gateway like any move.

A room of its own beside manual mode: `Commissioning` holds the plan (the range, the speeds), the step in
progress and the samples it collects from the ticks, and each tick tells the gateway the trolley's speed
demand for the coming period. The gateway drives it through manual mode's speed reference under the bare
S-curve law (no swing elimination: the swing must be free to be measured), so every motion keeps the
supervision, the soft limits and the deadman of manual mode. The fits are the core's (`cranegw.core.identify`).

The steps, in order:
1. rest — `rest_s` at rest: the swing sensor's zero offset and noise, the encoder's noise;
2. direction — the first segment's start: the encoder must follow the reference in +x (30 % of it once the
   reference has moved `direction_travel_m`), else the gateway faults with "encoder sign inverted or drive
   reversed?": at once when it moves a third of that the wrong way, after ten times that when it lags; where
   the protocol reports the drive's own position (CiA 402 0x6064), the encoder's travel over the first segment
   must match it within 1 %;
3. drive — six segments at three speeds up to the cap, both ways, alternating inside the range: each
   accelerates, runs at constant speed for `cruise_s` (or as far as the range allows) and brakes; the samples
   give M, m, fr0 and kr (`identify.fit_drive`);
4. swing — the last braking leaves the payload swinging with the trolley held: `swing_periods` periods of
   the configured rope give ω and the damping ratio (`identify.fit_swing`) and l_eff from the pendulum's
   equation with the trolley's measured motion (`identify.fit_pendulum_length`);
5. hoist — on a crane with a hoist only: the trolley held, the hoist takes the rope to each of `HOIST_SHARES`
   of its range in turn (manual mode's rope-speed reference, at the speed cap of its rated speed), a trolley
   segment at the top speed excites the swing and its free swing gives l_eff there as in step 4; with the
   swing of step 4, l_eff = l_hoist + offset over four hoist positions gives the hook-and-rigging offset
   (`identify.fit_rope_offset`, `crane.hook_offset_m`). l_hoist is the hoist encoder's mean over each swing.
A fault ends it with the fault's zero force. Any other end (done, a `stop`, a failed fit) hands the motion over to
the gateway's anti-sway stop, which damps the swing left (`stopping`) before the configured law returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from cranegw.config import Config, axis_limits
from cranegw.core import identify
from cranegw.core.manual import SpeedReference, speed_profiles, stopping_distance
from cranegw.core.metrics import SettleRule, move_metrics

STEPS = ("rest", "direction", "drive", "swing", "hoist")
HOIST_SHARES = (0.15, 0.5, 0.85)     # of the hoist's range: the rope lengths the hoist step swings at
SPEED_FRACTIONS = (1.0 / 3.0, 2.0 / 3.0, 1.0)     # of the speed cap, each both ways
SCALE_TOLERANCE = 0.01       # the encoder's travel against the drive's own position
GAP_SHARE = 0.01             # ticks that came late (missed periods), at most this share of them


@dataclass(frozen=True)
class CommissionPlan:
    """What a commissioning run may do: stay within `range_m` (m), below `speed_cap` of the rated speed."""

    range_m: tuple[float, float]
    speed_cap: float
    rest_s: float = 2.0
    cruise_s: float = 2.0
    settle_s: float = 0.5
    swing_periods: float = 6.0
    direction_travel_m: float = 0.003
    margin_m: float = 0.02

    def speeds_m_s(self, cfg: Config) -> tuple[float, ...]:
        """The segments' speeds (m/s), signed, in the order they run."""
        top = self.speed_cap * axis_limits(cfg, "trolley").rated_speed_m_s
        return tuple(sign * top * fraction for fraction in SPEED_FRACTIONS for sign in (1.0, -1.0))


def plan_problem(cfg: Config, plan: CommissionPlan, position_m: float) -> str | None:
    """Why commissioning cannot run with `plan` from `position_m` (m); None when it can."""
    low, high = plan.range_m
    limits = axis_limits(cfg, "trolley")
    if not 0.0 < plan.speed_cap <= 1.0:
        return f"speed cap {plan.speed_cap:g} outside (0, 1] (a fraction of limits.rated_speed_m_s)"
    if not limits.travel_min_m <= low < high <= limits.travel_max_m:
        return (f"range {low:g} … {high:g} m must lie within the travel limits {limits.travel_min_m:g} … "
                f"{limits.travel_max_m:g} m, lower end first")
    if not low + plan.margin_m <= position_m <= high - plan.margin_m:
        return (f"the trolley at {position_m:.3f} m is not inside the range {low:g} … {high:g} m (with "
                f"{plan.margin_m:g} m to spare): move it there first")
    profile = speed_profiles(cfg)[0]
    top = max(abs(v) for v in plan.speeds_m_s(cfg))
    braking = stopping_distance(top, 0.0, profile.acceleration_m_s2, profile.jerk_m_s3)
    needed = 2.0 * braking + top * 0.5 + 2 * plan.margin_m
    if high - low < needed:
        return (f"range {low:g} … {high:g} m too short for {top:.3f} m/s: at least {needed:.3f} m (or a lower "
                "--speed-cap)")
    return None


def rope_targets_m(cfg: Config) -> list[float]:
    """The rope lengths (m) the hoist step takes the rope to: `HOIST_SHARES` of the hoist's range (none without
    a hoist)."""
    if cfg.hoist.drive == "none":
        return []
    shortest, longest = cfg.hoist.rope_length_min_m, cfg.hoist.rope_length_max_m
    return [shortest + share * (longest - shortest) for share in HOIST_SHARES]


@dataclass
class _Segment:
    speed_m_s: float
    start_m: float
    end_m: float                 # where the reference is to come to rest, at the latest
    positions: list[float]
    forces: list[float]
    angles: list[float]
    released: bool = False
    rested_at: float | None = None


class Commissioning:
    """One commissioning run of a one-axis crane, started at `now` (s) with the trolley at `position_m`."""

    def __init__(self, cfg: Config, plan: CommissionPlan, now: float, position_m: float):
        self.cfg = cfg
        self.plan = plan
        self.period = cfg.daemon.period_s
        self.gravity = cfg.crane.gravity_m_s2
        self.speeds = plan.speeds_m_s(cfg)
        self.started = now
        self.step = STEPS[0]
        self.step_started = now
        self.error: str | None = None
        self.fault: str | None = None        # a reason the gateway must latch FAULT for (the direction check)
        self.finished = False
        self.stopping = False     # ended (not by a fault): the gateway's anti-sway stop brings the crane to rest
        self.stop_config: Config | None = None     # the law of that stop, the gateway's
        self.results: dict[str, Any] = {}
        self.notes: list[tuple[str, dict[str, Any]]] = []     # events for the gateway to emit
        self._rest_angles: list[float] = []
        self._rest_positions: list[float] = []
        self._zero = 0.0
        self._segments: list[_Segment] = []
        self._swing_times: list[float] = []
        self._swing_angles: list[float] = []
        self._swing_positions: list[float] = []
        self._drive_position: float | None = None
        self._scale_start: tuple[float, float] | None = None     # (encoder, drive) at the first segment's start
        self._last_tick: float | None = None
        self._ticks = 0
        self._gaps = 0
        self._swing_s = self._swing_duration_s(cfg.crane.rope_length_m + cfg.crane.hook_offset_m)
        self.hoist_demand_m_s = 0.0       # the rope's speed demand for the coming period (the hoist step)
        self._rope_targets = rope_targets_m(cfg)
        self._ropes: list[float] = []              # the hoist encoder over the swing being recorded, m
        self._positions: list[tuple[float, float]] = []     # (l_hoist, l_eff) of each swing, m
        self._hoist_phase = "move"
        self._released = False
        self._excite: _Segment | None = None

    def _swing_duration_s(self, pendulum_m: float) -> float:
        return max(8.0, self.plan.swing_periods * 2.0 * math.pi * math.sqrt(pendulum_m / self.gravity))

    # ---- the tick --------------------------------------------------------------------------------

    def demand(self, now: float, position_m: float, swing_angle_rad: float, force_n: float,
               reference: SpeedReference, drive_position_m: float | None = None,
               rope_length_m: float | None = None, rope_reference: SpeedReference | None = None) -> float:
        """The trolley's speed demand (m/s) for the coming period, from this tick's samples (the force is the
        one this tick commands, held until the next; `drive_position_m`: the drive's own position where the
        protocol reports one; with a hoist, the hoist encoder's `rope_length_m` and the rope's reference, and
        the rope's demand is `hoist_demand_m_s`)."""
        self.hoist_demand_m_s = 0.0
        if self.finished:
            return 0.0
        self._drive_position = drive_position_m
        # the fits take one sample per period: a tick that came late (missed periods) leaves a gap
        if self._last_tick is not None and now - self._last_tick > 1.5 * self.period:
            self._gaps += 1
        self._last_tick = now
        self._ticks += 1
        problem = self.range_problem(position_m)
        if problem is not None:
            self._fail(problem, fault=True)
            return 0.0
        step = self.step
        if step == "rest":
            return self._rest(now, position_m, swing_angle_rad)
        if step in ("direction", "drive"):
            return self._drive(now, position_m, swing_angle_rad, force_n, reference)
        if self._rope_targets and rope_length_m is None:
            self._fail("no hoist encoder reading: the hoist step needs the rope length")
            return 0.0
        if step == "swing":
            return self._swing(now, position_m, swing_angle_rad, rope_length_m)
        return self._hoist(now, position_m, swing_angle_rad, rope_length_m, reference, rope_reference)

    def range_problem(self, position_m: float) -> str | None:
        """Why the trolley at `position_m` is out of bounds: more than the margin outside the range."""
        low, high = self.plan.range_m
        if low - self.plan.margin_m <= position_m <= high + self.plan.margin_m:
            return None
        return f"the trolley at {position_m:.4f} m left the commissioning range {low:g} … {high:g} m"

    def _next(self, now: float, step: str, message: str, data: dict[str, Any]) -> None:
        self.notes.append((f"commissioning: {message}", {"step": self.step, "next": step, **data}))
        self.step, self.step_started = step, now

    def _fail(self, reason: str, fault: bool = False) -> None:
        self.error = reason
        self.finished = True
        if fault:
            self.fault = reason
        self.notes.append((f"commissioning failed in step {self.step}: {reason}", {"step": self.step,
                                                                                   "error": reason}))

    def abort(self, reason: str) -> None:
        """The operator stopped it (or the gateway must end it): the speed demand goes to zero."""
        if not self.finished:
            self._fail(reason)

    @property
    def swing_zero_rad(self) -> float:
        """The swing sensor's zero the rest step measured, beyond the configured one (0 before it has)."""
        return self._zero

    def _rest(self, now: float, position_m: float, angle: float) -> float:
        self._rest_angles.append(angle)
        self._rest_positions.append(position_m)
        if now - self.step_started < self.plan.rest_s - 1e-9:
            return 0.0
        try:
            rest = identify.at_rest(self._rest_angles, self._rest_positions)
        except identify.IdentificationError as exc:
            self._fail(str(exc))
            return 0.0
        # the gateway's angles already have its configured zero taken off: the sensor's own is that plus this
        self._zero = rest.swing_offset_rad.value
        configured = self.cfg.crane.swing_sensor_zero_deg
        self.results["rest"] = {
            "swing_offset_deg": {"value": configured + math.degrees(rest.swing_offset_rad.value),
                                 "ci95": math.degrees(rest.swing_offset_rad.ci95)},
            "swing_noise_deg": math.degrees(rest.swing_noise_rad), "position_noise_m": rest.position_noise_m,
            "samples": rest.samples}
        self._next(now, "direction", f"at rest: swing sensor zero {configured + math.degrees(self._zero):+.4f}°, "
                   f"noise {math.degrees(rest.swing_noise_rad):.4f}°; encoder noise {rest.position_noise_m:.2e} m",
                   {"rest": self.results["rest"]})
        self._open_segment(position_m)
        return self.speeds[0]

    def _open_segment(self, position_m: float) -> None:
        drive = self._drive_position
        if not self._segments and drive is not None:
            self._scale_start = (position_m, drive)
        elif len(self._segments) == 1:
            self._check_scale(position_m)
            if self.finished:
                return
        speed = self.speeds[len(self._segments)]
        low, high = self.plan.range_m
        ramp = abs(speed) / self.cfg.manual.accel_m_s2
        reach = abs(speed) * (self.plan.cruise_s + 2.0 * ramp)
        end = min(high - self.plan.margin_m, position_m + reach) if speed > 0 else \
            max(low + self.plan.margin_m, position_m - reach)
        self._segments.append(_Segment(speed, position_m, end, [], [], []))

    def _check_scale(self, position_m: float) -> None:
        """The encoder's travel over the first segment against the drive's own (CiA 402 0x6064), within 1 %."""
        if self._scale_start is None or self._drive_position is None:
            self.results["scale"] = None      # the protocol reports no drive position: not checked
            return
        encoder = position_m - self._scale_start[0]
        drive = self._drive_position - self._scale_start[1]
        ratio = encoder / drive if drive else math.inf
        self.results["scale"] = {"encoder_m": encoder, "drive_m": drive, "ratio": ratio}
        if not abs(ratio - 1.0) <= SCALE_TOLERANCE:
            self._fail(f"encoder scale: the encoder travelled {encoder:.4f} m, the drive's own position {drive:.4f} m "
                       f"(ratio {ratio:.4f}): check the encoder's and the drive's increments per metre")
            return
        self.notes.append((f"commissioning: encoder scale checked against the drive's position: ratio {ratio:.5f}",
                           {"step": "drive", "scale": self.results["scale"]}))

    def _drive(self, now: float, position_m: float, angle: float, force_n: float,
               reference: SpeedReference) -> float:
        segment = self._segments[-1]
        segment.positions.append(position_m)
        segment.forces.append(force_n)
        segment.angles.append(angle - self._zero)
        ((x_ref, _, _),) = reference.sample(now)
        if self.step == "direction":
            travelled = position_m - segment.start_m
            planned = x_ref - segment.start_m
            check = self.plan.direction_travel_m
            # a slow loop lags the reference: the wrong way is a fault at once, too little only much later
            if travelled <= -check / 3.0 or (planned >= 10.0 * check and travelled < 0.3 * planned):
                self._fail(f"the reference moved {planned * 1000:+.1f} mm in +x, the encoder "
                           f"{travelled * 1000:+.1f} mm: encoder sign inverted or drive reversed?", fault=True)
                return 0.0
            if planned >= check and travelled >= 0.3 * planned:
                self._next(now, "drive", f"direction checked: the encoder follows +x ({travelled * 1000:+.2f} mm "
                           f"for {planned * 1000:+.2f} mm)", {"encoder_m": travelled, "reference_m": planned})
        if not segment.released:
            (stop,) = reference.stopping_positions(now)
            ahead = stop + segment.speed_m_s * self.period
            if (segment.speed_m_s > 0 and ahead >= segment.end_m) or (segment.speed_m_s < 0 and ahead <= segment.end_m):
                segment.released = True
            else:
                return segment.speed_m_s
        if not reference.at_rest():
            return 0.0
        if segment.rested_at is None:
            segment.rested_at = now
        if now - segment.rested_at < self.plan.settle_s - 1e-9:
            return 0.0
        if len(self._segments) < len(self.speeds):
            self.notes.append((f"commissioning: segment {len(self._segments)} of {len(self.speeds)} at "
                               f"{segment.speed_m_s:+.3f} m/s done", {"step": "drive",
                                                                      "segment": len(self._segments)}))
            self._open_segment(position_m)
            return 0.0 if self.finished else self.speeds[len(self._segments) - 1]
        self._next(now, "swing", "drive segments done; measuring the free swing", {})
        return 0.0

    def _swing(self, now: float, position_m: float, angle: float, rope_length_m: float | None) -> float:
        self._swing_times.append(now)
        self._swing_positions.append(position_m)
        self._swing_angles.append(angle - self._zero)
        if rope_length_m is not None:
            self._ropes.append(rope_length_m)
        if now - self.step_started < self._swing_s - 1e-9:
            return 0.0
        try:
            self._identify()
        except identify.IdentificationError as exc:
            self._fail(str(exc))
            return 0.0
        if self._rope_targets:
            length = self.results["identified"]["crane.rope_length_m"]["value"]
            self._positions.append((sum(self._ropes) / len(self._ropes), length))
            self._next(now, "hoist", f"free swing done; the hoist takes the rope to {self._rope_targets[0]:.3f} m",
                       {"rope_m": self._positions[-1][0], "l_eff_m": length})
            self._start_rope(now)
            return 0.0
        self._done(now)
        return 0.0

    def _done(self, now: float) -> None:
        self.finished = True
        self.notes.append((f"commissioning done in {now - self.started:.1f} s of crane time",
                           {"step": "done", "crane_time_s": now - self.started}))
        self.results["crane_time_s"] = now - self.started
        self.results["late_ticks"] = self._gaps

    # ---- the hoist step ----------------------------------------------------------------------------

    def _start_rope(self, now: float) -> None:
        self._hoist_phase, self._released, self._excite = "move", False, None
        self._swing_times, self._swing_positions, self._swing_angles, self._ropes = [], [], [], []
        self.step_started = now

    def _hoist(self, now: float, position_m: float, angle: float, rope_length_m: float,
               reference: SpeedReference, rope_reference: SpeedReference | None) -> float:
        if rope_reference is None:
            self._fail("the rope's reference is missing: the hoist step moves the hoist under manual mode")
            return 0.0
        target = self._rope_targets[len(self._positions) - 1]
        phase = self._hoist_phase
        if phase == "move":
            if not self._released:
                speed = math.copysign(self.plan.speed_cap * self.cfg.hoist.rated_speed_m_s, target - rope_length_m)
                (stop,) = rope_reference.stopping_positions(now)
                if (stop + speed * self.period - target) * speed < 0.0:
                    self.hoist_demand_m_s = speed
                    return 0.0
                self._released = True
            if rope_reference.at_rest() and reference.at_rest():
                self._hoist_phase = "excite"
                low, high = self.plan.range_m
                speed = self.speeds[-2] if position_m < 0.5 * (low + high) else self.speeds[-1]
                reach = abs(speed) * (1.0 + 2.0 * abs(speed) / self.cfg.manual.accel_m_s2)
                end = min(high - self.plan.margin_m, position_m + reach) if speed > 0 else \
                    max(low + self.plan.margin_m, position_m - reach)
                self._excite = _Segment(speed, position_m, end, [], [], [])
            return 0.0
        segment = self._excite
        if phase == "excite":
            (stop,) = reference.stopping_positions(now)
            if (stop + segment.speed_m_s * self.period - segment.end_m) * segment.speed_m_s < 0.0:
                return segment.speed_m_s
            if reference.at_rest():
                self._hoist_phase, self.step_started = "swing", now
            return 0.0
        self._swing_times.append(now)
        self._swing_positions.append(position_m)
        self._swing_angles.append(angle - self._zero)
        self._ropes.append(rope_length_m)
        rope = sum(self._ropes) / len(self._ropes)
        if now - self.step_started < self._swing_duration_s(rope + self.cfg.crane.hook_offset_m) - 1e-9:
            return 0.0
        try:
            length = self._free_swing_length()
        except identify.IdentificationError as exc:
            self._fail(f"at the rope {rope:.3f} m: {exc}")
            return 0.0
        self._positions.append((rope, length.value))
        self.notes.append((f"commissioning: l_eff = {length.value:.4f} m at the rope {rope:.4f} m",
                           {"step": "hoist", "rope_m": rope, "l_eff_m": length.value}))
        if len(self._positions) <= len(self._rope_targets):
            self._start_rope(now)
            return 0.0
        hoist, effective = zip(*self._positions, strict=True)
        try:
            offset = identify.fit_rope_offset(hoist, effective)
        except identify.IdentificationError as exc:
            self._fail(str(exc))
            return 0.0
        self.results["identified"]["crane.hook_offset_m"] = _entry(
            offset, "m", f"mean of l_eff − l_hoist at {len(hoist)} hoist positions")
        del self.results["identified"]["crane.rope_length_m"]     # the hoist encoder's, not commissioning's
        self.results["hoist"] = [{"rope_m": r, "l_eff_m": e} for r, e in self._positions]
        self._done(now)
        return 0.0

    def _free_swing_length(self) -> identify.Estimate:
        """l_eff (m) from the free swing recorded: from the pendulum's equation, smoothed over 1 % of a period."""
        swing = identify.fit_swing(self._swing_times, self._swing_angles, self.gravity)
        if swing.amplitude_rad < math.radians(0.2):
            raise identify.IdentificationError(f"the free swing of {math.degrees(swing.amplitude_rad):.3f}° is too "
                                               "small to measure (at least 0.2°): a higher --speed-cap excites more")
        smoothing = max(0.04, 0.01 * 2.0 * math.pi / swing.omega_n_rad_s.value)
        return identify.fit_pendulum_length(self.period, self._swing_positions, self._swing_angles, self.gravity,
                                            smoothing)

    def _identify(self) -> None:
        if self._gaps > GAP_SHARE * self._ticks:
            raise identify.IdentificationError(
                f"{self._gaps} of {self._ticks} ticks came late (missed periods): the fits need one sample per "
                f"{self.period * 1000:g} ms period; commission on a machine that keeps its deadlines")
        crane = self.cfg.crane
        swing = identify.fit_swing(self._swing_times, self._swing_angles, self.gravity)
        if swing.amplitude_rad < math.radians(0.2):
            raise identify.IdentificationError(f"the free swing of {math.degrees(swing.amplitude_rad):.3f}° is too "
                                               "small to measure (at least 0.2°): a higher --speed-cap excites more")
        # the length from the pendulum's equation with the trolley's motion in it, smoothed over 1 % of a period
        smoothing = max(0.04, 0.01 * 2.0 * math.pi / swing.omega_n_rad_s.value)
        length = identify.fit_pendulum_length(self.period, self._swing_positions, self._swing_angles, self.gravity,
                                              smoothing)
        drive = identify.fit_drive(self.period, [(s.positions, s.forces, s.angles) for s in self._segments],
                                   self.gravity, crane.friction_xi_m_s)
        rest = self.results["rest"]
        self.results["identified"] = {
            "crane.swing_sensor_zero_deg": {**rest["swing_offset_deg"], "unit": "°",
                                            "fit": f"mean of {rest['samples']} readings at rest"},
            "crane.rope_length_m": _entry(length, "m", f"l·θ̈ = −(ẍ·cos θ + g·sin θ) over a free swing of "
                                          f"{math.degrees(swing.amplitude_rad):.2f}° (g/ω² = "
                                          f"{swing.rope_length_m.value:.4f} m)"),
            "crane.trolley_mass_kg": _entry(drive.trolley_mass_kg, "kg", _drive_quality(drive)),
            "crane.payload_mass_kg": _entry(drive.payload_mass_kg, "kg", "the swing's reaction on the trolley"),
            "crane.friction_coulomb_n": _entry(drive.friction_coulomb_n, "N", _drive_quality(drive)),
            "crane.friction_kr_n_s2_m2": _entry(drive.friction_kr_n_s2_m2, "N·s²/m²", _drive_quality(drive)),
        }
        self.results["total_mass_kg"] = {"value": drive.total_mass_kg.value, "ci95": drive.total_mass_kg.ci95}
        second = identify.second_mode(self._swing_times, self._swing_angles, swing)
        self.results["swing"] = {"omega_n_rad_s": swing.omega_n_rad_s.value, "damping_ratio": swing.damping_ratio.value,
                                 "second_omega_rad_s": second[0] if second else None,
                                 "second_relative_amplitude": second[1] if second else None,
                                 "amplitude_deg": math.degrees(swing.amplitude_rad), "l_eff_m": length.value,
                                 "times_s": [t - self._swing_times[0] for t in self._swing_times[::4]],
                                 "angles_deg": [math.degrees(a) for a in self._swing_angles[::4]]}
        self.results["friction_points"] = [{"speed_m_s": v, "force_n": f} for v, f in drive.friction_points]
        self.results["friction_xi_m_s"] = drive.friction_xi_m_s

    # ---- what it reports ---------------------------------------------------------------------------

    def progress(self, now: float) -> float:
        """A rough fraction done (0 … 1): the steps' share of the crane time."""
        if self.finished:
            return 1.0
        if self.step == "rest":
            return 0.05 * min(1.0, (now - self.step_started) / self.plan.rest_s)
        if self.step in ("direction", "drive"):
            return 0.05 + 0.6 * (len(self._segments) - 1) / len(self.speeds)
        swing_share = 0.1 if self._rope_targets else 0.35
        if self.step == "swing":
            return 0.65 + swing_share * min(1.0, (now - self.step_started) / self._swing_s)
        return 0.75 + 0.25 * (len(self._positions) - 1) / len(self._rope_targets)

    def status(self, now: float) -> dict[str, Any]:
        state = "failed" if self.error else "done" if self.finished else "running"
        return {"state": state, "ended": False, "stopping": self.stopping, "step": self.step,
                "progress": self.progress(now), "error": self.error,
                "range_m": list(self.plan.range_m), "speed_cap": self.plan.speed_cap,
                "speeds_m_s": list(self.speeds), "crane_time_s": now - self.started, **self.results}


def _entry(estimate: identify.Estimate, unit: str, fit: str) -> dict[str, Any]:
    return {"value": estimate.value, "ci95": estimate.ci95, "unit": unit, "fit": fit}


def _drive_quality(drive: identify.DriveFit) -> str:
    return f"least squares over {drive.samples} samples, residual {drive.residual_rms_n:.3f} N rms"


# the keys commissioning identifies and writes (its config's only changes)
IDENTIFIED_KEYS = ("crane.swing_sensor_zero_deg", "crane.rope_length_m", "crane.trolley_mass_kg",
                   "crane.payload_mass_kg", "crane.friction_coulomb_n", "crane.friction_kr_n_s2_m2",
                   "crane.hook_offset_m")
VALIDATION_S = 15.0     # the validation move's record from its start, as `demo --commission` takes it


def identified_values(cfg: Config) -> dict[str, float]:
    """The values of the identified keys in `cfg`: what a validation move runs with."""
    return {key: getattr(cfg.crane, key.split(".")[1]) for key in IDENTIFIED_KEYS}


class ValidationMove:
    """The validation move after commissioning: one move of the gateway's own config (the daemon restarted with
    the identified one) from where the trolley holds to `target_m`, sampled every tick for `duration_s` from its
    start (the settle rule's proof and the residual window inside it), and its Table-I indices."""

    def __init__(self, cfg: Config, now: float, start_m: float, target_m: float, duration_s: float = VALIDATION_S):
        self.cfg = cfg
        self.started = now
        self.start_m, self.target_m, self.duration_s = start_m, target_m, duration_s
        self.finished = False
        self.error: str | None = None
        self.metrics: dict[str, Any] | None = None
        self._times: list[float] = []
        self._positions: list[float] = []
        self._angles: list[float] = []
        self._forces: list[float] = []

    def sample(self, now: float, position_m: float, swing_angle_rad: float, force_n: float) -> None:
        """One tick's samples (the force the tick commands)."""
        if self.finished:
            return
        self._times.append(now)
        self._positions.append(position_m)
        self._angles.append(swing_angle_rad)
        self._forces.append(force_n)
        if now - self.started >= self.duration_s - 1e-9:
            self.finished = True
            self.metrics = move_metrics(self._times, self._positions, self._angles, self._forces, self.target_m,
                                        SettleRule.from_config(self.cfg)).as_dict()

    def abort(self, reason: str) -> None:
        if not self.finished:
            self.finished, self.error = True, reason

    def status(self, now: float) -> dict[str, Any]:
        state = "failed" if self.error else "done" if self.finished else "running"
        return {"state": state, "ended": self.finished, "start_m": self.start_m, "target_m": self.target_m,
                "duration_s": self.duration_s, "elapsed_s": min(now - self.started, self.duration_s),
                "metrics": self.metrics, "error": self.error, "config": identified_values(self.cfg)}
