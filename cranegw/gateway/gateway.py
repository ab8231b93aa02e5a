"""The gateway's functional core: frames in, command frames out, one tick at a time, no I/O.

The daemon shell feeds it received frames (`on_frame`), bus failures (`on_bus_failure`,
`on_send_failure`), operator requests (`request`) and ticks (`tick`), each with the time on the
monotonic clock (s) passed in, and sends the frames it returns. Everything the log needs comes back as
data: the tick record and events. Fed the same inputs at the same times, it gives the same frames:
`cranegw replay --rerun` feeds it a log.

What it is made of:
- a `DriveProtocol` (cranegw.protocol) that turns frames into samples and commands into frames;
- the inputs and their supervision (cranegw.gateway.supervision);
- the axes (cranegw.gateway.axis), each with its control law, target and settle check;
- the state machine (cranegw.gateway.state) over all axes, latching FAULT with its reason;
- the swing-loss mode (cranegw.gateway.swingloss);
- manual mode (cranegw.gateway.manual): the operator's speed commands and their deadman;
- semi-automatic cycles (cranegw.gateway.cycle): a target list, entry by entry, each leg through `start_leg`;
- on a crane with a hoist, the rope: its encoder (a `rope` input), the hoist drive's status, the rope
  targets of a move and the hoist command of every tick (cranegw.gateway.hoist);
- the no-go zones (`zones`) and the leg under way (`leg`): a move's combined trolley-and-hoist path over them,
  its phases issued at their planned times (cranegw.gateway.path, docs/ZONES.md); the measured load's clearance
  to them supervised every tick (`anticollision`, cranegw.gateway.anticollision).

Supervision (docs/SAFETY.md has the whole fault table): every input has a freshness deadline; protected
frames are classified end to end by the protocol and `daemon.e2e_fault_after` bad ones in a row fault;
error frames, bus-off, a foreign frame with our command ID, implausible sensor values,
`daemon.send_fault_after` send failures in a row, a stalled control loop and a drive that reports
FAULT or stops its heartbeat all latch FAULT, and so does whatever the protocol's own supervision reports
(`DriveProtocol.supervise`: CANopen's boot, SYNC and CiA 402 deadlines).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from cranegw.config import (
    Config,
    ConfigError,
    axis_limits,
    axis_names,
    axis_swing_gain,
    gain_bound,
    suspension_problem,
    with_overrides,
)
from cranegw.config.cycle import CycleError, cycle_from_mapping, entry_label
from cranegw.control.commands import (
    COMMANDS,
    TargetError,
    parse_commission,
    parse_deflections,
    parse_reason,
    parse_speed_limit,
    parse_target,
    parse_validation,
    travel_problem,
)
from cranegw.core.hoist import rope_target_problem
from cranegw.core.law import ControlLaw
from cranegw.core.numbers import is_real_number, json_safe
from cranegw.core.path import LegPlan, PathRefused, PathSetup, plan_leg
from cranegw.core.planner import PLANNERS, MeasuredSwingPlanner
from cranegw.core.scurve import SCurve, reference_curve
from cranegw.core.sensors import Measurement
from cranegw.core.zones import Zone, ZoneSet, clearance, config_zones, load_point, zone_from_dict
from cranegw.gateway.anticollision import COLLISION, Anticollision
from cranegw.gateway.axis import Axis
from cranegw.gateway.commission import (
    Commissioning,
    CommissionPlan,
    ValidationMove,
    identified_values,
    plan_problem,
    rope_targets_m,
)
from cranegw.gateway.cycle import CycleMode
from cranegw.gateway.events import Event, Reply
from cranegw.gateway.hoist import Hoist
from cranegw.gateway.manual import BYPASS_ON, MANUAL, SEMIAUTOMATIC, ManualMode
from cranegw.gateway.path import TRAVEL, LegPhases
from cranegw.gateway.record import tick_record
from cranegw.gateway.state import GatewayState
from cranegw.gateway.supervision import Input, implausible, late, make_inputs, missing
from cranegw.gateway.swingloss import SwingLoss
from cranegw.gateway.swingmonitor import GrowingSwing, start_refusal
from cranegw.protocol import create
from cranegw.protocol.base import (
    DRIVE_STATUS,
    HEARTBEAT,
    MASTER_SWITCH,
    POSITION,
    ROPE,
    SAFE_COMMAND,
    SWING,
    AxisCommand,
    CommandError,
    DriveProtocol,
    Frame,
    HoistCommand,
    ProtocolFault,
    Received,
    Sample,
    inputs_of,
)

# what a commissioning run refuses while it drives the crane (stop and estop end it; of `zone`, all but a list)
STOP_GAIN_MARGIN = 1.05     # commissioning's anti-sway stop keeps λ this far above (14)'s bound
STOP_SPEED_SHARE = 0.8      # … and λ·θ within this share of the speed left to the cap (its return term adds)
COMMISSION_EXCLUDES = frozenset({"move", "jog", "bypass", "commission", "disable", "cycle", "confirm", "pause",
                                 "resume", "skip", "limit"})

# error class bits of a SocketCAN error frame's identifier (linux/can/error.h), for the fault reason
CAN_ERROR_CLASSES = ((0x001, "TX timeout"), (0x002, "arbitration lost"), (0x004, "controller problem"),
                     (0x008, "protocol violation"), (0x010, "transceiver status"), (0x020, "no ACK"),
                     (0x040, "bus-off"), (0x080, "bus error"), (0x100, "controller restarted"))


_AT_REST_M_S = 1e-3   # a planned speed below this is at rest for a leg over zones (a settled S-curve's tail)


LEG_CHECK_STEP_S = 0.05      # the planned hook path of the leg under way, sampled against a zone added meanwhile


def error_frame_reason(arbitration_id: int) -> str:
    """What a CAN error frame reports, from its error class bits."""
    names = [name for bit, name in CAN_ERROR_CLASSES if arbitration_id & bit]
    return ", ".join(names) if names else f"error class 0x{arbitration_id:03X}"


class Gateway:
    """Supervision, state machine and the control law of the crane's axes behind a drive protocol."""

    def __init__(self, cfg: Config, protocol: DriveProtocol | None = None):
        self.cfg = cfg
        self.protocol = protocol or create(cfg)
        self.period = cfg.daemon.period_s
        self.inputs: dict[str, Input] = make_inputs(self.protocol.inputs, cfg)
        by_kind = {kind: [slot for slot in self.inputs.values() if slot.spec.kind == kind]
                   for kind in (POSITION, SWING, DRIVE_STATUS, HEARTBEAT, ROPE)}
        self._positions, self._swings, self._drive_status = by_kind[POSITION], by_kind[SWING], by_kind[DRIVE_STATUS]
        # encoders: the axes' positions and the rope length, supervised alike
        self._encoders = by_kind[POSITION] + by_kind[ROPE]
        # supervised once their first sample is in: the drives' statuses, then the heartbeats
        self._supervised_after_start = by_kind[DRIVE_STATUS] + by_kind[HEARTBEAT]
        swing = inputs_of(self.protocol, SWING)
        swing_input = swing[0].name if swing else None
        positions = {spec.axis: spec.name for spec in inputs_of(self.protocol, POSITION)}
        self.axis_names = axis_names(cfg)
        missing_axes = [name for name in self.axis_names if name not in positions]
        if missing_axes:
            raise ConfigError([f"axis {name}: the {self.protocol.name} protocol has no position input for it"
                               for name in missing_axes])
        self.axes = tuple(Axis(name, i, cfg, positions[name], swing_input) for i, name in enumerate(self.axis_names))
        self.hoist = Hoist.of(cfg, self.inputs, self.protocol.name)
        self.law = ControlLaw(cfg)
        self.state = GatewayState.DISABLED
        self.fault: str | None = None
        self.events: list[Event] = []
        self.tick_index = 0
        self.last_tick: float | None = None
        self.missed_ticks = 0
        self.frames_rejected = 0
        self.send_failures_in_row = 0
        self.send_failures = 0
        self.swing_loss = SwingLoss(cfg)
        self.last_commands = [AxisCommand(0.0, False, False) for _ in self.axes]
        self.manual = ManualMode(cfg, self.axis_names)
        self.growing_swing = GrowingSwing(cfg)
        self.bypass: str | None = None    # why the anti-sway is bypassed (BYPASS_ON), None: it is not
        self.speed_limit: float | None = None   # an external speed limit on the travel (m/s), None: none
        self._law_curve = reference_curve(cfg.planner.reference)   # the law's S-curve before that limit
        self._jog_refreshed = False   # the last jog request repeated the command in force: not audited again
        self.commissioning: Commissioning | None = None    # a commissioning run in progress
        self.commissioned: dict[str, Any] | None = None     # the last run's status, once it ended
        self.validation: ValidationMove | None = None       # a validation move in progress
        self.validated: dict[str, Any] | None = None        # the last validation move's status, once it ended
        self.zones = ZoneSet(config_zones(cfg))
        self.anticollision = Anticollision(self.zones, cfg.limits.zone_tolerance_m, cfg.crane.suspension_height_m)
        self.leg: LegPlan | None = None          # the leg under way (its plan), None: none
        self._leg_t0 = 0.0                       # when it started (s, the control law's time)
        self._leg_why = ""                       # its target events' wording
        self._leg_phases: LegPhases | None = None   # a leg over zones: its phases not issued yet
        self.cycle = CycleMode(self.axis_names, cfg.crane.suspension_height_m, cfg.crane.rope_length_m,
                               lambda now, message, data: self._event(now, "cycle", message, data))

    @property
    def axis(self) -> Axis:
        """The axis of a one-axis crane."""
        (axis,) = self.axes
        return axis

    @property
    def targets(self) -> tuple[float | None, ...]:
        return tuple(axis.target for axis in self.axes)

    @property
    def mode(self) -> str:
        """The operational mode (OPC 40020): BYPASS_ON while the anti-sway is bypassed, else MANUAL while the
        planner follows the operator's speed."""
        if self.bypass is not None:
            return BYPASS_ON
        return MANUAL if self.law.manual is not None else SEMIAUTOMATIC

    @property
    def uses_measured_swing(self) -> bool:
        return self.law.planner.uses_measured_swing

    # ---- inputs -------------------------------------------------------------------------------------

    def on_frame(self, now: float, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                 is_error_frame: bool = False, is_remote_frame: bool = False) -> str | None:
        """Take one received frame; returns its classification (for the log) or None if ignored."""
        if is_error_frame:
            self._latch(now, f"CAN error frame: {error_frame_reason(arbitration_id)}")
            return "error_frame"
        result = self.protocol.receive(now, arbitration_id, data, is_extended_id, is_remote_frame)
        if result is None:
            return None
        if type(result) is not Sample:
            return self._not_a_sample(now, result)
        slot = self.inputs[result.input]
        kind = slot.spec.kind
        if kind == HEARTBEAT:
            slot.received_at, slot.values = now, result.values
            return result.status
        if kind != DRIVE_STATUS:
            reason = implausible(self.cfg, slot, result)
            if reason:
                self._latch(now, reason)
                return "implausible"
        slot.values, slot.received_at, slot.fresh = result.values, now, True
        if kind == MASTER_SWITCH:
            values = result.values
            if self.state.active:
                self._operator_command(now, tuple(values.get(f"{axis}_deflection", 0.0) for axis in self.axis_names),
                                       bool(values["enable"]), "master switch", values.get("hoist_deflection", 0.0))
        elif kind == DRIVE_STATUS:
            condition = result.values["condition"]
            if condition == "FAULT" and self.state is not GatewayState.FAULT:
                drive = slot.spec.label.removesuffix(" status")
                self._latch(now, f"{drive} reports FAULT ({result.values['fault']})")
            elif condition != "ENABLED" and self.state.active and self.protocol.enable_handshake:
                # enabled only after the drive confirmed it: a drive that leaves ENABLED by itself is a fault
                detail = result.values.get("detail", condition)
                self._latch(now, f"{slot.spec.label}: the drive left ENABLED ({detail})")
        return result.status

    def _not_a_sample(self, now: float, result: Received) -> str:
        if isinstance(result, ProtocolFault):
            self._latch(now, result.reason)
            return result.status
        self.frames_rejected += 1
        if result.in_row >= result.limit:
            self._latch(now, f"{result.input}: {result.in_row} bad frames in a row ({result.status})")
        return result.status

    def on_bus_failure(self, now: float, reason: str) -> None:
        """Receive failed, bus-off, …: FAULT at once."""
        self._event(now, "bus", f"receive failed: {reason}", {"failure": "receive", "reason": reason})
        self._latch(now, f"bus failure: {reason}")

    def on_send_failure(self, now: float, reason: str, frame_index: int = 0) -> None:
        """Frame `frame_index` of this tick could not be sent (never retried later: the next tick sends fresh
        frames)."""
        self._event(now, "bus", f"send failed: {reason}", {"failure": "send", "reason": reason,
                                                           "frame_index": frame_index})
        self.send_failures += 1
        self.send_failures_in_row += 1
        limit = self.cfg.daemon.send_fault_after
        if self.send_failures_in_row >= limit:
            self._latch(now, f"bus failure: {self.send_failures_in_row} send failure(s) in a row "
                             f"(daemon.send_fault_after = {limit}): {reason}")

    def on_sent(self) -> None:
        """This tick's command went out."""
        self.send_failures_in_row = 0

    # ---- operator requests --------------------------------------------------------------------------

    def request(self, now: float, command: str, target: Any = None) -> Reply:
        """An operator command (`cranegw.control.commands`); every one but status is audited as an event."""
        spec = COMMANDS.get(command) if isinstance(command, str) else None
        if spec is None:
            reply = Reply(False, f"unknown command {command!r} (known: {', '.join(COMMANDS)})")
        elif self.commissioning is not None and (command in COMMISSION_EXCLUDES or (
                command == "zone" and not (isinstance(target, Mapping) and target.get("action") == "list"))):
            reply = Reply(False, f"commissioning runs (step {self.commissioning.step}): `cranegw stop` ends it")
        elif self.validation is not None and command in COMMISSION_EXCLUDES:
            reply = Reply(False, "the validation move runs: `cranegw stop` ends it")
        elif spec.takes_target:
            reply = getattr(self, f"_on_{command}")(now, target)
        else:
            reply = getattr(self, f"_on_{command}")(now)
        if command != "status" and not (command == "jog" and self._jog_refreshed):
            logged = json_safe(target) if target is None or is_real_number(target) or isinstance(target, dict) \
                else repr(target)
            self._event(now, "command", f"{command} {'accepted' if reply.ok else 'refused'}: {reply.message}",
                        {"command": command, "target": logged, "accepted": reply.ok})
        return reply

    def _on_move(self, now: float, target: Any) -> Reply:
        rope_lengths: tuple[float, ...] = ()
        if isinstance(target, Mapping) and "hoist" in target:
            if self.hoist is None:
                return Reply(False, "this crane has no hoist drive (hoist.drive: none): a move cannot name a rope "
                                    "length")
            problem, rope_lengths = self.hoist.rope_targets(target["hoist"])
            if problem:
                return Reply(False, problem)
            target = {axis: value for axis, value in target.items() if axis != "hoist"}
        try:
            targets = parse_target(target, self.axis_names)
        except TargetError as exc:
            return Reply(False, str(exc))
        if self.cycle.running:
            return Reply(False, f"cycle {self.cycle.cycle.name} is running: a move waits until it is over (or stop "
                                "it)")
        if len(rope_lengths) == 2:
            return self.start_leg(now, targets, rope_lengths[1], "target {old} → {new:g} m", rope_lengths[0])
        return self.start_leg(now, targets, rope_lengths[0] if rope_lengths else None, "target {old} → {new:g} m")

    def start_leg(self, now: float, targets: tuple[float, ...], rope_length_m: float | None, why: str,
                  rope_travel_m: float | None = None) -> Reply:
        """The one way a move (and a cycle's leg) starts: the axes head for `targets` (m) and, with
        `rope_length_m`, the rope for that length, on one path over the zones (docs/ZONES.md). `rope_travel_m`
        is a move's first rope target (`hoist: [L1, L2]`): the rope length during the travel. Checks the limits,
        the state and the zones; a refusal names the zone. `why` words the target events ({old}, {new})."""
        targets = tuple(float(value) for value in targets)
        problem = travel_problem(self.cfg, targets)
        if problem is None and rope_length_m is not None:
            lengths = (rope_length_m,) if rope_travel_m is None else (rope_travel_m, rope_length_m)
            problem = rope_target_problem(self.cfg, lengths)
        if problem is not None:
            return Reply(False, problem)
        if not self.state.active:
            return Reply(False, self._inactive(f"cannot move while {self.state.value}"))
        problem = self.law.planner.refusal(targets)
        if problem is None and self.state is GatewayState.HOLDING:
            problem = start_refusal(self.cfg, self._measured_swing(), self.uses_measured_swing)
        if problem is not None:
            return Reply(False, problem)
        loss = self.swing_loss
        if loss.active and loss.speed_limit is None and self.bypass is None:
            if loss.reaction == "stop":
                return Reply(False, f"{loss.reason}: moves refused until reset")
            if self.state is GatewayState.MOVING:
                return Reply(False, f"{loss.reason}: let this move end; later moves are speed-limited")
            self._limit_speed(now)
        try:
            plan, moving = self._plan_leg(targets, rope_length_m, rope_travel_m)
        except PathRefused as exc:
            return Reply(False, str(exc), {"zone": exc.zone})
        if plan.zones_crossed and moving:
            return Reply(False, f"the path crosses zone {plan.zones_crossed[0]!r}: a leg over zones starts from "
                                "rest; stop first, or let the move end", {"zone": plan.zones_crossed[0]})
        self._cancel_leg(now, "a new move")
        self._end_manual(now, "an automatic move")
        self.leg, self._leg_t0, self._leg_why = plan, self.law.planner.last_time, why
        if plan.phased:
            self._start_phases(now, plan)
        else:
            rope_lengths = () if rope_length_m is None else \
                (rope_length_m,) if rope_travel_m is None else (rope_travel_m, rope_length_m)
            self._retarget(now, targets, why, rope_lengths)
        self._set_state(now, GatewayState.MOVING)
        rope = [rope_length_m] if rope_travel_m is None else [rope_travel_m, rope_length_m]
        hoisting = (", rope " + " then ".join(f"{value:g} m" for value in rope)) if rope_length_m is not None else ""
        over = f", over {', '.join(plan.zones_crossed)}" if plan.phased else ""
        return Reply(True, "moving to " + ", ".join(f"{value:g} m" for value in targets) + hoisting + over,
                     {"leg": plan.as_dict()} if self.zones else {})

    def _plan_leg(self, targets: tuple[float, ...], rope_length_m: float | None, rope_travel_m: float | None
                  ) -> tuple[LegPlan, bool]:
        """The leg from where the plan is now (the last tick) to `targets`, and whether the plan still moves
        there (axes or rope): a retarget then bends the path off the line by up to v²/ka + v/(4·k1) (the
        reference's carry), which widens the footprints. PathRefused naming the zone."""
        t = self.law.planner.last_time
        reference = self.law.planner.reference
        sample = reference.sample(t)
        start = tuple(x for x, _, _ in sample)
        speed = math.hypot(*(v for _, v, _ in sample))
        rope, rope_rate, _ = self.law.rope.plan.sample(t) if self.law.rope is not None \
            else (self.cfg.crane.rope_length_m, 0.0, 0.0)
        moving = speed >= _AT_REST_M_S or abs(rope_rate) >= _AT_REST_M_S
        curve = reference.curve
        bend = speed * speed / curve.acceleration_bound_m_s2 + 0.25 * speed / curve.k1 if moving else 0.0
        setup = PathSetup.of(self.cfg, curve, self.law.planner.kind)
        return plan_leg(setup, self.zones.all(), start, targets, rope, rope_length_m, rope_travel_m, bend), moving

    def _start_phases(self, now: float, plan: LegPlan) -> None:
        """A leg over zones: the rope lifts from the last tick on; the travel and the rope's second phase wait for
        their times (`_leg_tick`)."""
        t0 = self._leg_t0
        self._leg_phases = LegPhases(plan, t0)
        if plan.rope_travel_m != plan.rope_start_m:
            self.law.rope.plan.retarget(t0, (plan.rope_travel_m,))
            self._event(now, "target", f"rope target → {plan.rope_travel_m:g} m (lift over the zones)",
                        {"new": [plan.rope_travel_m], "axis": "hoist"})
        lowering = f", the rope to {plan.rope_target_m:g} m from {plan.lower_start_s:.2f} s" \
            if plan.lower_start_s is not None else ""
        self._event(now, "path", f"leg over {', '.join(plan.zones_crossed)}: hook up to "
                                 f"{plan.suspension_height_m - plan.rope_travel_m:.3f} m, travel from "
                                 f"{plan.travel_delay_s:.2f} s{lowering}, {plan.duration_s:.2f} s in all",
                    {"leg": plan.as_dict()})
        self._leg_tick(now, t0)

    def _leg_tick(self, now: float, t: float) -> None:
        """Issue the leg's phases due at time t (s, the control law's time: the last tick)."""
        phases = self._leg_phases
        plan = phases.plan
        positions = [sp.position for sp in self.law.planner.setpoints]
        for phase in phases.due(t, positions, self.cfg.planner.settle_tolerance_m,
                                lambda: self._swing_amplitude_m(plan.rope_target_m)):
            if phase == TRAVEL:
                self._retarget(now, plan.targets, self._leg_why)
            else:
                self.law.rope.plan.retarget(t, (plan.rope_target_m,))
                self._event(now, "target", f"rope target → {plan.rope_target_m:g} m (clear of the zones)",
                            {"new": [plan.rope_target_m], "axis": "hoist"})
            self._event(now, "path", f"leg: {phase} issued at {t - phases.t0:.3f} s", {"phase": phase})
        if phases.issued:
            self._leg_phases = None

    def _swing_amplitude_m(self, rope_target_m: float) -> float:
        """The load's horizontal swing amplitude (m) once lowered to `rope_target_m`: per axis √(θ² + (θ̇/ω)²)
        from the swing estimates (the planner's model swing without a sensor), times the rope, grown by
        (l1/l)^¼ as a pendulum's amplitude does while it is slowly lengthened."""
        rope = self.law.rope.at(self.law.planner.last_time)[0]
        omega = math.sqrt(self.cfg.crane.gravity_m_s2 / rope)
        swing = self.axes[0].swing_input
        if swing is not None and self.inputs[swing].received_at is not None and not self.swing_loss.active:
            pairs = zip(self.law.swing_angles, self.law.swing_rates, strict=True)
        else:
            pairs = ((sp.swing_angle, sp.swing_rate) for sp in self.law.planner.setpoints)
        amplitude = math.hypot(*(math.hypot(angle, rate / omega) for angle, rate in pairs))
        return rope * amplitude * (max(rope_target_m, rope) / rope) ** 0.25

    def _cancel_leg(self, now: float, why: str) -> None:
        """The leg's pending phases are not issued (a stop, a new move, the law restarting)."""
        self.leg = None
        if self._leg_phases is None:
            return
        self._leg_phases = None
        self._event(now, "path", f"leg cancelled ({why}): its pending phases are not issued", {"phase": "cancelled"})

    def leg_done(self, now: float) -> bool:
        """The leg under way has had its last phase issued and the settle rule found it settled."""
        return self.leg is not None and self._leg_phases is None and self.state is GatewayState.HOLDING

    def _retarget(self, now: float, targets: tuple[float, ...], what: str,
                  rope_lengths: tuple[float, ...] = ()) -> None:
        """Every axis (and with `rope_lengths` the rope) heads for its target from the last tick on; one target
        event per axis, one for the rope."""
        self.law.retarget(targets, rope_lengths)
        for axis, value in zip(self.axes, targets, strict=True):
            old = axis.target
            axis.retarget(value)
            self._event(now, "target", what.format(old=old, new=value), {"old": old, "new": value, "axis": axis.name})
        if rope_lengths:
            self._event(now, "target", "rope target → " + " then ".join(f"{value:g} m" for value in rope_lengths),
                        {"new": list(rope_lengths), "axis": "hoist"})

    def _inactive(self, what: str) -> str:
        hint = ": the drive is being enabled" if self.state is GatewayState.ENABLING else ": enable first"
        return what + (f" ({self.fault})" if self.fault else hint)

    def _on_commission(self, now: float, target: Any) -> Reply:
        if isinstance(target, Mapping) and "validate" in target:
            return self._on_validate(now, target)
        try:
            bounds, cap, dry_run = parse_commission(target)
        except TargetError as exc:
            return Reply(False, str(exc))
        if len(self.axes) != 1:
            return Reply(False, "commissioning identifies a one-axis crane (axes: trolley only)")
        if self.state is not GatewayState.HOLDING or self.law.manual is not None:
            return Reply(False, self._inactive(f"commissioning starts holding at rest, not while {self.state.value}"))
        if self.bypass is not None or self.swing_loss.active:
            return Reply(False, "commissioning needs the swing sensor and the anti-sway on (no bypass, no swing loss)")
        if self.axes[0].swing_input is None:
            return Reply(False, "commissioning needs a swing sensor")
        if self.cycle.running:
            return Reply(False, f"cycle {self.cycle.cycle.name} is running: stop it first")
        plan = CommissionPlan(bounds, cap)
        position = self.axes[0].measurement(self.inputs).position_m
        problem = plan_problem(self.cfg, plan, position)
        if problem is None:
            problem = self._commission_zone_problem(bounds)
        if problem is not None:
            return Reply(False, problem)
        speeds = ", ".join(f"{abs(v):.3f}" for v in plan.speeds_m_s(self.cfg)[::2])
        if dry_run:
            return Reply(True, f"commissioning would run in {bounds[0]:g} … {bounds[1]:g} m (the trolley at "
                               f"{position:.3f} m) at {speeds} m/s both ways",
                         {"range_m": list(bounds), "speeds_m_s": list(plan.speeds_m_s(self.cfg)),
                          "position_m": position})
        self.commissioning = Commissioning(self.cfg, plan, self._law_time(now), position)
        self.commissioned = None
        self._rebuild_law(now, None)     # the bare S-curve law: the swing stays free to be measured
        self._event(now, "commission", f"commissioning started: range {bounds[0]:g} … {bounds[1]:g} m, speeds "
                    f"{speeds} m/s both ways", {"step": "start", "range_m": list(bounds), "speed_cap": cap})
        return Reply(True, f"commissioning in {bounds[0]:g} … {bounds[1]:g} m at {speeds} m/s both ways",
                     {"commission": self.commissioning.status(now)})

    def _on_validate(self, now: float, target: Any) -> Reply:
        """The validation move after commissioning: one move under the gateway's own config, its Table-I indices
        in status (`validation`)."""
        try:
            target_m, dry_run = parse_validation(target)
        except TargetError as exc:
            return Reply(False, str(exc))
        if len(self.axes) != 1:
            return Reply(False, "the validation move is a one-axis crane's (axes: trolley only)")
        if self.state is not GatewayState.HOLDING or self.law.manual is not None:
            return Reply(False, self._inactive(f"the validation move starts holding at rest, not while "
                                               f"{self.state.value}"))
        if self.bypass is not None or self.swing_loss.active:
            return Reply(False, "the validation move needs the swing sensor and the anti-sway on (no bypass, no swing "
                                "loss)")
        if self.axes[0].swing_input is None:
            return Reply(False, "the validation move needs a swing sensor")
        start = self.axes[0].measurement(self.inputs).position_m
        values = {"start_m": start, "config": identified_values(self.cfg)}
        if dry_run:
            return Reply(True, f"validation move {start:.4f} m → {target_m:g} m with the daemon's config", values)
        reply = self._on_move(now, target_m)
        if not reply.ok:
            return reply
        self.validation = ValidationMove(self.cfg, self._law_time(now), start, target_m)
        self.validated = None
        self._event(now, "commission", f"validation move {start:.4f} m → {target_m:g} m",
                    {"step": "validate", **values, "target_m": target_m})
        return Reply(True, f"validation move {start:.4f} m → {target_m:g} m, recorded for "
                           f"{self.validation.duration_s:g} s", {"validation": self.validation.status(now)})

    def _validation_tick(self, now: float, measurement: Measurement, force: float) -> None:
        room = self.validation
        room.sample(now, measurement.position_m, measurement.swing_angle_rad, force)
        if room.finished:
            self._end_validation(now)

    def _end_validation(self, now: float) -> None:
        room, self.validation = self.validation, None
        self.validated = room.status(now)
        metrics = room.metrics or {}
        self._event(now, "commission", f"validation move {'done' if room.error is None else 'failed'}"
                    + (f": {room.error}" if room.error else f": ts {metrics.get('ts_s')} s, θmax "
                       f"{metrics.get('theta_max_deg'):.3f}°"), {"step": "validated", "validation": self.validated})

    def _commission_zone_problem(self, bounds: tuple[float, float]) -> str | None:
        """A zone the load could meet within the commissioning range: commissioning does not plan around zones.
        The load hangs at the configured rope (with a hoist: the longest the hoist step lowers it to, and the hook
        offset) below the suspension point, swinging by up to planner.swing_limit_deg; a zone whose footprint
        (with its margin) the range reaches and whose top (with its margin) is above the load's lowest point is in
        the way."""
        rope = max([self.cfg.crane.rope_length_m, *rope_targets_m(self.cfg)]) + self.cfg.crane.hook_offset_m
        reach = rope * math.sin(math.radians(self.cfg.planner.swing_limit_deg))
        lowest = self.cfg.crane.suspension_height_m - rope
        for zone in self.zones.all():
            if zone.x_m[0] - zone.margin_m < bounds[1] + reach and bounds[0] - reach < zone.x_m[1] + zone.margin_m \
                    and zone.top_m + zone.margin_m > lowest:
                return (f"zone {zone.name!r} lies under the range {bounds[0]:g} … {bounds[1]:g} m (its top "
                        f"{zone.top_m:g} m + {zone.margin_m:g} m, the load at {lowest:g} m): commissioning does not "
                        "plan around zones; give a range clear of them")
        return None

    def _commission_tick(self, now: float, measurement: Measurement, force: float) -> None:
        """Commissioning's part of a tick: the room's speed demand for the coming period, through manual mode's
        reference; once it has ended and the trolley is at rest, the configured law again."""
        room = self.commissioning
        if room.stopping:
            problem = room.range_problem(measurement.position_m)
            if problem is not None:
                self._latch(now, f"commissioning: {problem}")
            elif self.state is GatewayState.HOLDING:
                self._end_commissioning(now)
            return
        if self.swing_loss.active:
            room.abort(f"{self.swing_loss.reason}: the identification needs the measured swing")
        reference = self.law.manual
        if reference is None:
            reference = self.law.follow_speeds(self.manual.profiles)
            self._event(now, "mode", f"{SEMIAUTOMATIC} → {MANUAL}: commissioning drives the trolley",
                        {"old": SEMIAUTOMATIC, "new": MANUAL, "source": "commissioning"})
        rope = self.law.rope
        demand = room.demand(now, measurement.position_m, measurement.swing_angle_rad, force, reference,
                             self.protocol.drive_position_m("trolley"),
                             self.hoist.rope_length(self.inputs) if self.hoist is not None else None,
                             rope.plan.reference if rope is not None else None)
        self._commission_notes(now)
        if room.fault is not None:
            self._latch(now, f"commissioning: {room.fault}")
            return
        rated = self.manual.profiles[0].rated_speed_m_s
        if room.finished:
            self._controlled_stop(now, "commissioning " + ("failed" if room.error else "done"))
        else:
            hoist = room.hoist_demand_m_s / self.cfg.hoist.rated_speed_m_s
            self._operator_command(now, (max(-1.0, min(1.0, demand / rated)),), True, "commissioning",
                                   max(-1.0, min(1.0, hoist)))

    def _commission_notes(self, now: float) -> None:
        for message, data in self.commissioning.notes:
            self._event(now, "commission", message, data)
        self.commissioning.notes.clear()

    def _commission_hand_over(self, now: float, why: str) -> None:
        """The end of a commissioning run (not a fault's): the motion goes over, bumpless, to the anti-sway law
        that damps the measured swing, and the controlled stop runs on it; once settled, `_end_commissioning`."""
        room = self.commissioning
        angle = self.axes[0].measurement(self.inputs).swing_angle_rad - room.swing_zero_rad
        rope = self.law.rope.at(now)[0] if self.law.rope is not None else self.cfg.crane.rope_length_m
        omega = math.sqrt(self.cfg.crane.gravity_m_s2 / rope)
        amplitude = math.hypot(angle, self.law.swing_rates[0] / omega)
        headroom = STOP_SPEED_SHARE * (max(abs(v) for v in room.speeds) - abs(self.law.planner.setpoints[0].velocity))
        room.stop_config = self._anti_sway_stop_config(amplitude, headroom)
        room.stopping = True
        self._commission_notes(now)
        old = self.law
        self.law = ControlLaw(self._law_config())
        self.law.take_over(old)
        self.manual.release()
        self._event(now, "mode", f"{MANUAL} → {SEMIAUTOMATIC}: {why}; the anti-sway stop "
                                 f"({self.law.planner.kind}) takes the motion over",
                    {"old": MANUAL, "new": SEMIAUTOMATIC, "planner": self.law.planner.kind})

    def _end_commissioning(self, now: float) -> None:
        """Settled after the anti-sway stop: the configured law again, holding here."""
        self.commissioned = {**self.commissioning.status(now), "ended": True}
        self.commissioning = None
        self._rebuild_law(now, None)
        self._event(now, "commission", f"commissioning ended: the configured law ({self.law.planner.kind}) again",
                    {"step": "ended", "planner": self.law.planner.kind})

    def _on_jog(self, now: float, target: Any) -> Reply:
        self._jog_refreshed = False
        try:
            deflections, hoist = parse_deflections(target, self.axis_names)
        except TargetError as exc:
            return Reply(False, str(exc))
        if not self.state.active:
            return Reply(False, self._inactive(f"cannot jog while {self.state.value}"))
        before = (self.manual.deflections(now), self.manual.hoist_deflection(now))
        reply = self._operator_command(now, deflections, True, "socket", hoist)
        self._jog_refreshed = reply.ok and before == (deflections, hoist)
        return reply

    def _operator_command(self, now: float, deflections: tuple[float, ...], enable: bool, source: str,
                          hoist: float = 0.0) -> Reply:
        """A speed command from `source` (the socket's jog, the bus's master switch) while enabled: a deflection
        hands the crane to the operator (MANUAL), bumpless, ending an automatic move."""
        loss = self.swing_loss
        if loss.active and loss.reaction == "stop" and self.bypass is None:
            return Reply(False, f"{loss.reason}: manual driving refused until reset (or bypass the anti-sway)")
        problem = self.manual.command(now, deflections, enable, source, hoist)
        if problem is not None:
            return Reply(False, problem)
        law = self.law
        moving = enable and (any(deflections) or bool(hoist))
        pacing = {"command_timeout_s": self.manual.timeout, "t": now}   # the client paces its refreshes by them
        if law.manual is None:
            if not moving:
                return Reply(True, "no deflection: nothing to drive", pacing)
            overridden = self.state is GatewayState.MOVING
            self.cycle.end(now, f"manual takeover ({source}): {MANUAL}")
            self._cancel_leg(now, "operator override")
            law.follow_speeds(self.manual.profiles)
            self._event(now, "mode", f"{SEMIAUTOMATIC} → {MANUAL}" + (
                        ": operator override, the automatic move ends" if overridden else ""),
                        {"old": SEMIAUTOMATIC, "new": MANUAL, "override": overridden, "source": source})
        if moving and (self.state is not GatewayState.MOVING or self.axes[0].target is not None):
            for axis in self.axes:
                axis.target = None
                axis.settled = False
            self._set_state(now, GatewayState.MOVING)
        hoisting = f", hoist {hoist:+.2f}" if hoist else ""
        return Reply(True, "jog " + ", ".join(f"{name} {value:+.2f}" for name, value
                                               in zip(self.axis_names, deflections, strict=True)) + hoisting,
                     pacing)

    def _on_bypass(self, now: float, target: Any) -> Reply:
        try:
            reason = parse_reason(target)
        except TargetError as exc:
            return Reply(False, str(exc))
        if self.state is GatewayState.MOVING and not self._plan_at_rest():
            return Reply(False, "moving: stop first, then switch the bypass")
        old = self.mode
        if reason is None:
            if self.bypass is None:
                return Reply(True, "the anti-sway is not bypassed")
            cleared, self.bypass = self.bypass, None
            self.manual.limit(None)
            self._rebuild_law(now, None)
            self._event(now, "mode", f"{old} → {self.mode}: the anti-sway back on (bypassed for: {cleared})",
                        {"old": old, "new": self.mode, "cleared": cleared})
            return Reply(True, "anti-sway on")
        self.bypass = reason
        fraction = self.cfg.manual.bypass_speed_fraction
        self.manual.limit(fraction)
        self._rebuild_law(now, None)
        kv = self.law.planner.reference.curve.velocity_bound_m_s
        self._event(now, "mode", f"{old} → {BYPASS_ON}: {reason}; speeds at most {fraction:g} of rated, moves at "
                                 f"most {kv:g} m/s", {"old": old, "new": BYPASS_ON, "reason": reason,
                                                      "speed_fraction": fraction, "speed_limit_m_s": kv})
        return Reply(True, f"anti-sway bypassed ({reason}): speed-limited to {fraction:g} of rated")

    def _on_limit(self, now: float, target: Any) -> Reply:
        try:
            limit = parse_speed_limit(target)
        except TargetError as exc:
            return Reply(False, str(exc))
        if self.law.planner.kind == "min-time":
            return Reply(False, "min-time plays its one trajectory: it cannot take a speed limit")
        if self.law.manual is not None:
            return Reply(False, "manual mode: a speed limit is taken for automatic moves only; stop first")
        old, self.speed_limit = self.speed_limit, limit
        self.law.limit_speed(self._limited(self._law_curve))
        kv = self.law.planner.reference.curve.velocity_bound_m_s
        moving = self.state is GatewayState.MOVING
        if limit is None:
            message = f"speed limit lifted: moves at most {kv:g} m/s"
        else:
            message = (f"speed limit {limit:g} m/s: " + ("the move decelerates to it" if moving else "moves")
                       + f" at most {kv:g} m/s")
        self._event(now, "limit", message, {"old": old, "new": limit, "speed_limit_m_s": kv, "moving": moving})
        return Reply(True, message)

    def _limited(self, curve: SCurve) -> SCurve:
        """`curve` with its velocity bound at most the external speed limit (the same ka and ε)."""
        if self.speed_limit is None or curve.velocity_bound_m_s <= self.speed_limit:
            return curve
        return SCurve.from_bounds(self.speed_limit, curve.acceleration_bound_m_s2, curve.epsilon)

    def _plan_at_rest(self) -> bool:
        """Every axis's plan stands still (the load may still swing)."""
        return all(sp.velocity == 0.0 and sp.acceleration == 0.0 for sp in self.law.planner.setpoints)

    def _law_config(self) -> Config:
        """The control law's config: the configured one, or with the anti-sway bypassed or while commissioning
        the bare reference."""
        room = self.commissioning
        if room is not None and room.stopping:
            return room.stop_config
        if self.bypass is None and room is None:
            return self.cfg
        return with_overrides(self.cfg, planner={"kind": "reference", "start_with_swing": False})

    def _anti_sway_stop_config(self, swing_rad: float, speed_m_s: float) -> Config:
        """The law of commissioning's anti-sway stop: the configured planner where it damps the measured swing,
        else `sun-fang-measured` (a planner on the model swing cannot damp a free swing it did not plan, and
        commissioning always has the swing sensor). Its gain λ is the configured one, lowered where its speed
        correction λ·θ for a swing of amplitude `swing_rad` would pass `speed_m_s` (what commissioning's top
        speed leaves beside the reference's own), but kept above (14)'s bound."""
        kind = self.cfg.planner.kind
        if not PLANNERS[kind].uses_measured_swing:
            kind = MeasuredSwingPlanner.kind
        gain = axis_swing_gain(self.cfg, "trolley")
        if gain * swing_rad > speed_m_s:
            gain = max(STOP_GAIN_MARGIN * gain_bound(self.cfg.planner.swing_limit_deg),
                       max(speed_m_s, 0.0) / swing_rad)
        # λ as it is at this rope: commissioning runs without a hoist, so no schedule over rope lengths
        overrides: dict[str, Any] = {"planner": {"kind": kind, "swing_gain": gain, "swing_damping": None,
                                                 "swing_gain_schedule": "fixed"}}
        if "trolley" in self.cfg.axes and self.cfg.axes["trolley"].swing_gain is not None:
            overrides["axes"] = {"trolley.swing_gain": gain}
        return with_overrides(self.cfg, **overrides)

    def _bypass_curve(self, curve: SCurve | None) -> SCurve | None:
        """With the bypass on, the S-curve's velocity bound at most the bypass's share of the slowest rated
        speed (the same ka and ε)."""
        if self.bypass is None:
            return curve
        base = curve or reference_curve(self.cfg.planner.reference)
        rated = min(axis_limits(self.cfg, name).rated_speed_m_s for name in self.axis_names) \
            * self.cfg.manual.bypass_speed_fraction
        return SCurve.from_bounds(min(rated, base.velocity_bound_m_s), base.acceleration_bound_m_s2, base.epsilon)

    def _end_manual(self, now: float, why: str) -> None:
        """Leave manual mode (the S-curve reference takes the motion over, bumpless)."""
        if self.law.manual is None:
            return
        self.law.head_for_targets()
        self.manual.release()
        self._event(now, "mode", f"{MANUAL} → {SEMIAUTOMATIC}: {why}", {"old": MANUAL, "new": SEMIAUTOMATIC})

    def _manual_tick(self, now: float) -> None:
        """Manual mode's part of a tick: the coming period's reference from the operator's command; once it is
        at rest, the axes' targets are where it stopped, and the settle rule ends the motion."""
        for kind, message, data in self.manual.update(now, self.law, self.zones.all() if self.zones else ()):
            self._event(now, kind, message, data)
        reference, rope = self.law.manual, self.law.manual_rope
        if self.state is GatewayState.MOVING and reference.at_rest() and (rope is None or rope.at_rest()) \
                and self.axes[0].target is None:
            for axis, value in zip(self.axes, reference.targets, strict=True):
                axis.retarget(value)

    def _on_stop(self, now: float) -> Reply:
        if not self.state.active:
            return Reply(False, f"nothing to stop while {self.state.value}")
        self.cycle.stop(now)
        return Reply(True, self._controlled_stop(now, "stop"))

    def _controlled_stop(self, now: float, why: str) -> str:
        """The anti-sway stop: in manual mode the speed demand goes to zero, else the axes head for their stopping
        positions; what it does, for the reply."""
        ended = f"{why}: ended by the operator" if why == "stop" else f"{why}: the anti-sway stop"
        if self.validation is not None:
            self.validation.abort(ended)
            self._end_validation(now)
        room = self.commissioning
        if room is not None and not room.stopping:
            room.abort(ended)     # nothing when it has ended by itself
            self._commission_hand_over(now, why)
        if self.law.manual is not None:
            self.manual.release()
            return "stopping: manual speed demand zero"
        self._cancel_leg(now, why)
        stops = self.law.stopping_targets()
        self._retarget(now, stops, why + ": target {old} → {new:.4f} m")
        self._set_state(now, GatewayState.MOVING)
        return "stopping at " + ", ".join(f"{value:.4f} m" for value in stops)

    def _measured_swing(self) -> float | None:
        """The measured swing magnitude (rad), None without a swing sensor or its samples."""
        swing = self.axes[0].swing_input
        if swing is None or self.inputs[swing].received_at is None or self.swing_loss.active:
            return None
        return math.hypot(*(axis.measurement(self.inputs).swing_angle_rad for axis in self.axes))

    def _watch_swing(self, now: float, measurements: list[Measurement]) -> None:
        """The growing-oscillation monitor on the measured swing against the plan's, while moving."""
        if self._measured_swing() is None:
            return
        rope = self.law.rope.at(now)[0] if self.law.rope is not None else self.cfg.crane.rope_length_m
        reason = self.growing_swing.update(now, [m.swing_angle_rad for m in measurements],
                                           [sp.swing_angle for sp in self.law.planner.setpoints], rope)
        if reason is not None:
            self.cycle.end(now, reason)
            what = self._controlled_stop(now, "growing oscillation")
            self._event(now, "sway", f"{reason}: controlled stop ({what})", {"reason": reason})

    def _guard_clearance(self, now: float, measurements: list[Measurement], rope_length_m: float | None) -> bool:
        """Anticollision on the measured load (the settle rule's swing: measured, else the planner's), before the
        law's update: a margin trip makes the controlled stop and ends a cycle, a collision faults. Whether the
        gateway is still active."""
        rope = self.cfg.crane.rope_length_m if rope_length_m is None else rope_length_m
        trip = self.anticollision.update(now, [m.position_m for m in measurements], rope,
                                         self._settle_swings(measurements), self.state is GatewayState.HOLDING)
        if trip is None:
            return True
        if trip.kind == COLLISION:
            self._event(now, "anticollision", trip.message, trip.data)
            self._latch(now, trip.message)
            return False
        self.cycle.end(now, trip.message)
        what = self._controlled_stop(now, "anticollision")
        self._event(now, "anticollision", f"{trip.message}: controlled stop ({what})", trip.data)
        return True

    def _on_estop(self, now: float) -> Reply:
        self._latch(now, "emergency stop requested by the operator")
        return Reply(True, "zero force, drive disabled; reset to clear")

    def _on_enable(self, now: float) -> Reply:
        if self.state is GatewayState.FAULT:
            return Reply(False, f"faulted ({self.fault}): reset first")
        if self.swing_loss.active and self.state is GatewayState.DISABLED:
            return Reply(False, f"{self.swing_loss.reason}: reset first")
        if self.state is not GatewayState.DISABLED:
            return Reply(True, f"already {self.state.value}")
        gaps = self.protocol.not_ready() or missing(self.inputs, now)
        if gaps:
            return Reply(False, f"cannot enable: {gaps}", {"booting": True} if self.protocol.booting() else {})
        self._hold_here(self._law_time(now))
        if self.protocol.enable_handshake:
            self._set_state(now, GatewayState.ENABLING)
            return Reply(True, "enabling: holding at zero force until the drive confirms")
        self._set_state(now, GatewayState.HOLDING)
        return Reply(True, "enabled, holding position")

    def _on_disable(self, now: float) -> Reply:
        if self.state is GatewayState.MOVING:
            return Reply(False, "moving: use stop (controlled) or estop, then disable")
        if self.state is GatewayState.FAULT:
            return Reply(True, "faulted: the drive is already disabled")
        self._set_state(now, GatewayState.DISABLED)
        return Reply(True, "disabled")

    def _on_reset(self, now: float) -> Reply:
        loss = self.swing_loss
        if self.state is not GatewayState.FAULT:
            if not loss.active:
                return Reply(True, f"no fault to clear ({self.state.value})")
            if self.state is GatewayState.MOVING:
                return Reply(False, f"{loss.reason}: moving; reset once holding")
        gaps = missing(self.inputs, now)
        if gaps:
            return Reply(False, f"fault cause still present: {gaps}")
        if loss.active:
            self._clear_swing_loss(now)
        if self.state is not GatewayState.FAULT:
            return Reply(True, f"swing sensor back in use; {self.state.value}")
        cleared = self.fault
        self.protocol.reset()
        self.fault = None
        self.send_failures_in_row = 0
        self._event(now, "fault", f"fault cleared by reset: {cleared}", {"cleared": cleared})
        self._set_state(now, GatewayState.DISABLED)
        pending = self.protocol.resets_pending()
        if pending:
            return Reply(True, f"fault reset sent to {', '.join(pending)} (cleared once confirmed: {cleared}); "
                               "DISABLED", {"fault_reset_pending": pending})
        return Reply(True, f"cleared: {cleared}; DISABLED")

    def _on_status(self, now: float) -> Reply:
        return Reply(True, self.state.value, self.status(now))

    # ---- semi-automatic cycles (cranegw.gateway.cycle) ------------------------------------------------

    def _on_cycle(self, now: float, target: Any) -> Reply:
        try:
            cycle = cycle_from_mapping(target, self.axis_names, self.hoist is not None, "cycle")
        except CycleError as exc:
            return Reply(False, str(exc))
        if not self.state.active:
            return Reply(False, self._inactive(f"cannot start a cycle while {self.state.value}"))
        if self.state is GatewayState.MOVING:
            return Reply(False, "moving: a cycle starts at rest (wait until HOLDING, or stop)")
        here = tuple(axis.measurement(self.inputs).position_m for axis in self.axes)
        return self.cycle.start(now, cycle, self, here, self._rope_now())

    def _on_confirm(self, now: float) -> Reply:
        return self.cycle.confirm(now, self)

    def _on_pause(self, now: float) -> Reply:
        return self.cycle.pause(now, self)

    def _on_resume(self, now: float) -> Reply:
        return self.cycle.resume(now, self, self.state is GatewayState.HOLDING)

    def _on_skip(self, now: float) -> Reply:
        return self.cycle.skip(now, self)

    # ---- variable no-go zones over the socket ----------------------------------------------------------

    def _on_zone(self, now: float, target: Any) -> Reply:
        action = target.get("action")
        if action == "list":
            return Reply(True, f"{len(self.zones.all())} zone(s)",
                         {"zones": [{**zone.as_dict(), "fixed": zone.fixed} for zone in self.zones.all()]})
        if action == "remove":
            name = target.get("name")
            if not isinstance(name, str):
                return Reply(False, f"zone remove takes the zone's name, got {name!r}")
            try:
                zone = self.zones.remove(name)
            except KeyError as exc:
                return Reply(False, exc.args[0])
            except ValueError as exc:
                return Reply(False, str(exc))
            self._event(now, "zone", f"zone {zone.name} removed", {"action": "remove", "zone": zone.as_dict()})
            return Reply(True, f"zone {zone.name} removed")
        if action != "add":
            return Reply(False, f"zone takes an action add, remove or list, got {action!r}")
        problem = suspension_problem(self.cfg)
        if problem is not None:
            return Reply(False, f"no zone can be added: {problem}")
        try:
            zone = zone_from_dict(target.get("zone"), False, self.axis_names, self.cfg.crane.suspension_height_m)
        except ValueError as exc:
            return Reply(False, str(exc))
        problem = self._zone_refusal(zone)
        if problem is None:
            try:
                self.zones.add(zone)
            except ValueError as exc:
                problem = str(exc)
        if problem is not None:
            return Reply(False, problem)
        self._event(now, "zone", f"zone {zone.name} added: {zone.as_dict()}", {"action": "add", "zone": zone.as_dict()})
        return Reply(True, f"zone {zone.name} added")

    def _zone_refusal(self, zone: Zone) -> str | None:
        """Why a variable zone cannot be added now: its margin would hold the load or the target the crane heads
        for, or a leg still to come of the cycle that runs would have no path."""
        if not self.ready():
            return f"zone {zone.name} refused: where the load hangs is not known yet (no sensor frames)"
        rope = self._rope_now()
        rope = self.cfg.crane.rope_length_m if rope is None else rope
        height = self.cfg.crane.suspension_height_m
        measurements = [axis.measurement(self.inputs) for axis in self.axes]
        points = [("the load", load_point([m.position_m for m in measurements], rope,
                                          [m.swing_angle_rad for m in measurements], height))]
        if self.state is GatewayState.MOVING and all(value is not None for value in self.targets):
            rope_target = self.law.rope.plan.targets[-1] if self.law.rope is not None else rope
            points.append(("the target", (self.targets[0], self.targets[1] if len(self.targets) > 1 else 0.0,
                                          height - rope_target)))
        for what, point in points:
            distance = clearance(zone, point)
            if distance < zone.margin_m:
                return (f"zone {zone.name} refused: {what} would lie within its margin ({distance:.3f} m from it, "
                        f"margin {zone.margin_m:g} m)")
        leg = self.leg
        if leg is not None and self.state is GatewayState.MOVING:
            # the leg under way keeps its plan: its hook path must keep clear with the plan's own swing allowance
            distance = min(clearance(zone, point) for point in leg.points(LEG_CHECK_STEP_S))
            if distance < zone.margin_m + leg.swing_allowance_m:
                return (f"zone {zone.name} refused: the leg under way passes {distance:.3f} m from it (its margin "
                        f"{zone.margin_m:g} m and the leg's swing allowance {leg.swing_allowance_m:.3f} m); add it "
                        "once the leg is over")
        cycle = self.cycle
        zones = (*self.zones.all(), zone)
        for i, start, start_rope in cycle.remaining_legs():
            entry = cycle.cycle.entries[i]
            problem = self.leg_problem(start, start_rope, entry.position_m, cycle.rope_of(entry), zones)
            if problem is not None:
                return (f"zone {zone.name} refused: the running cycle's leg to {entry_label(i + 1, entry.name)} "
                        f"would have no path: {problem}")
        return None

    def restore_zones(self, zones: Sequence[Zone]) -> None:
        """The variable zones of the state file, at start; ValueError when one clashes with the config's."""
        for zone in zones:
            self.zones.add(zone)

    def leg_problem(self, start: tuple[float, ...], start_rope_m: float | None, targets: tuple[float, ...],
                    rope_length_m: float | None, zones: Sequence[Zone] | None = None) -> str | None:
        """Why a leg from `start` (m, the rope at `start_rope_m`) to `targets` (the rope to `rope_length_m`) could
        not be planned: the travel and hoist limits, then the path over the zones in force (or `zones`)."""
        problem = travel_problem(self.cfg, targets)
        if problem is None and rope_length_m is not None:
            problem = rope_target_problem(self.cfg, (rope_length_m,))
        if problem is not None:
            return problem
        try:
            plan_leg(PathSetup.of(self.cfg, self.law.planner.reference.curve, self.law.planner.kind),
                     self.zones.all() if zones is None else zones, start, targets,
                     self.cfg.crane.rope_length_m if start_rope_m is None else start_rope_m, rope_length_m)
        except PathRefused as exc:
            return str(exc)
        return None

    def anti_sway_stop(self, now: float, why: str) -> str:
        """The controlled anti-sway stop (the cycle's pause and skip); what it does."""
        return self._controlled_stop(now, why)

    # ---- the tick -----------------------------------------------------------------------------------

    def tick(self, now: float, missed: int = 0) -> tuple[list[Frame], dict[str, Any]]:
        """One control period at time `now`: returns the frames to send and the tick record for the log."""
        self.tick_index += 1
        self.missed_ticks += missed
        for result in self.protocol.supervise(now):
            self._not_a_sample(now, result)
        self._supervise(now)
        if self.state is GatewayState.ENABLING and self._drives_enabled():
            self._hold_here(self._law_time(now))
            self._set_state(now, GatewayState.HOLDING)
        state = self.state
        active = state is GatewayState.HOLDING or state is GatewayState.MOVING
        enabling = state is GatewayState.ENABLING
        swing_model = active and self.swing_loss.reason is not None
        measurements = [axis.measurement(self.inputs) for axis in self.axes]
        law = self.law
        rope_length = self.hoist.rope_length(self.inputs) if self.hoist is not None else None
        if swing_model:
            angles, rates = self.swing_loss.model.step(now, [sp.acceleration for sp in law.planner.setpoints],
                                                       law.rope.at if law.rope is not None else None)
            measurements = [Measurement(m.position_m, angle, rate)
                            for m, angle, rate in zip(measurements, angles, rates, strict=True)]
        if active and self.zones:
            active = self._guard_clearance(now, measurements, rope_length)
            law = self.law          # its stop or fault may have handed commissioning's law over
        if active:
            if self.commissioning is None and self.validation is None:
                forces = [c.force for c in law.update(now, measurements, rope_length)]
            else:
                measurements, forces = self._room_update(now, measurements, rope_length)
            if self.law.manual is not None:
                self._manual_tick(now)
            if self.growing_swing.enabled and self.state is GatewayState.MOVING:
                self._watch_swing(now, measurements)
            if self._leg_phases is not None:
                self._leg_tick(now, now)
            if self.state is GatewayState.MOVING and self.axes[0].target is not None and self._leg_phases is None:
                swing = math.hypot(*self._settle_swings(measurements))
                settled = [axis.settle_reached(now, m.position_m, sp.position, swing, law.velocities[axis.index])
                           for axis, m, sp in zip(self.axes, measurements, law.planner.setpoints, strict=True)]
                if all(settled) and (self.hoist is None or self.hoist.settled(law, rope_length)):
                    self._set_state(now, GatewayState.HOLDING)
            if self.cycle.running:
                swing = self._measured_swing()
                self.cycle.update(now, self, self.state is GatewayState.HOLDING,
                                  None if swing is None else math.degrees(swing))
        else:
            self._hold(now, measurements)
            forces = [0.0] * len(self.axes)
        quick_stop = self.state is GatewayState.FAULT
        hoist_command = self.hoist.command(law, active, quick_stop, rope_length, enabling) \
            if self.hoist is not None else None
        frames = self._frames(now, [AxisCommand(force, active or enabling, quick_stop) for force in forces],
                              hoist_command)
        record = tick_record(self.tick_index, now, self.state.value, law, self.axis_names, measurements, self.targets,
                             [c.force_n for c in self.last_commands], active, self.missed_ticks, swing_model,
                             self.inputs)
        record.update(self.manual.record(now, self.law, self.mode))
        for slot in self.inputs.values():
            slot.fresh = False
        self.last_tick = now
        return frames, record

    def _room_update(self, now: float, measurements: list[Measurement], rope_length: float | None
                     ) -> tuple[list[Measurement], list[float]]:
        """The law's update while commissioning or a validation move runs, and theirs; the measurements used."""
        room = self.commissioning
        if room is not None and room.stopping:
            # the anti-sway stop damps the swing about the zero the rest step measured
            measurements = [Measurement(m.position_m, m.swing_angle_rad - room.swing_zero_rad, m.swing_rate_rad_s)
                            for m in measurements]
        forces = [c.force for c in self.law.update(now, measurements, rope_length)]
        if room is not None:
            self._commission_tick(now, measurements[0], forces[0])
        if self.validation is not None:
            self._validation_tick(now, measurements[0], forces[0])
        return measurements, forces

    def _frames(self, now: float, commands: list[AxisCommand], hoist: HoistCommand | None) -> list[Frame]:
        try:
            frames = self.protocol.frames(now, self.state.value, commands, hoist)
        except CommandError as exc:
            self._latch(now, f"command cannot be encoded: {exc}")
            commands = [SAFE_COMMAND for _ in self.axes]
            hoist = self.hoist.safe_command(self._rope_now()) if self.hoist is not None else None
            frames = self.protocol.frames(now, self.state.value, commands, hoist)
        self.last_commands = commands
        return frames

    def _rope_now(self) -> float | None:
        return self.hoist.rope_length(self.inputs) if self.hoist is not None else None

    def _settle_swings(self, measurements: list[Measurement]) -> list[float]:
        """The swing the settle rule judges, per axis: the measured one (or the model's after a loss), the
        planner's when there is no swing sensor."""
        swing = self.axes[0].swing_input
        if swing is not None and self.inputs[swing].received_at is not None:
            return [m.swing_angle_rad for m in measurements]
        return [sp.swing_angle for sp in self.law.planner.setpoints]

    def _drives_enabled(self) -> bool:
        return all(slot.values.get("condition") == "ENABLED" for slot in self._drive_status)

    def _supervise(self, now: float) -> None:
        """Freshness deadlines, while the drive is enabled or being enabled (when disabled, `enable` checks
        them instead)."""
        if not self.state.supervised:
            return
        timeout = self.cfg.daemon.encoder_timeout_periods * self.period
        if self.last_tick is not None and late(now - self.last_tick, timeout):
            # the loop itself stalled (blocked, SIGSTOP, overload): the drive's watchdog may have cut in
            self._latch(now, f"control loop stalled: {(now - self.last_tick) * 1000:.1f} ms between ticks "
                             f"(deadline {timeout * 1000:.1f} ms)")
            return
        for slot in self._encoders:
            if slot.received_at is not None and not slot.fresh:
                self.protocol.idle(slot.spec.name)
            if slot.overdue(now):
                self._latch(now, slot.stale_message(now))
                return
        for slot in self._swings:
            if slot.received_at is not None and slot.overdue(now) and self.uses_measured_swing \
                    and not self.swing_loss.active:
                self._swing_lost(now, slot.stale_message(now, " lost"))
        for slot in self._supervised_after_start:
            if slot.received_at is not None and slot.overdue(now):
                self._latch(now, slot.stale_message(now))
                return
        if self.hoist is not None and self.state.active:
            problem = self.hoist.problem(now, self.law, self.inputs)
            if problem:
                self._latch(now, problem)

    def _swing_lost(self, now: float, why: str) -> None:
        """Continue on the model swing from where the measured one left off."""
        setpoints = self.law.planner.setpoints
        self.swing_loss.begin(self.last_tick if self.last_tick is not None else now, why,
                              [sp.swing_angle for sp in setpoints], [sp.swing_rate for sp in setpoints])
        reaction = self.swing_loss.reaction
        if reaction == "stop":
            what = "controlled stop on the model swing, moves refused until reset"
            self.cycle.end(now, why)
            if self.law.manual is not None:
                self.manual.release()
            elif self.state is GatewayState.MOVING:
                self._cancel_leg(now, "swing sensor lost")
                self._retarget(now, self.law.stopping_targets(), "swing sensor lost: target {old} → {new:.4f} m")
        else:
            what = (f"continuing on the model swing, later moves at most "
                    f"{self.swing_loss.speed_m_s:g} m/s")
        self._event(now, "sensor", f"{why}: {what}", {"reason": why, "reaction": reaction, "swing_source": "model"})

    def _limit_speed(self, now: float) -> None:
        """Re-plan at rest here with the reference's velocity bound lowered to swing_loss_speed_m_s."""
        self._rebuild_law(now, self.swing_loss.slow_curve(self.law.planner.reference.curve))
        kv = self.swing_loss.speed_limit
        self._event(now, "sensor", f"swing sensor lost: moves speed-limited to {kv:g} m/s",
                    {"speed_limit_m_s": kv, "reset_time_s": self._law_time(now)})

    def _clear_swing_loss(self, now: float) -> None:
        cleared = self.swing_loss.clear()
        self._rebuild_law(now, None)
        self._event(now, "sensor", f"swing sensor back in use after reset ({cleared})",
                    {"cleared": cleared, "swing_source": "measured"})

    def _law_time(self, now: float) -> float:
        """When a request restarts the control law: at the last tick, since the next one may be due already
        (a request is served between ticks, possibly after the deadline of a tick that has not run yet)."""
        return self.last_tick if self.last_tick is not None else now

    def _rebuild_law(self, now: float, curve: SCurve | None) -> None:
        """A fresh control law with another S-curve (None: the configured one), at rest where the axes are
        (only ever while holding or disabled)."""
        self._law_curve = self._bypass_curve(curve) or reference_curve(self.cfg.planner.reference)
        self.law = ControlLaw(self._law_config(), self._limited(self._law_curve))
        measurements = [axis.measurement(self.inputs) for axis in self.axes]
        if self.swing_loss.active:
            measurements = [Measurement(m.position_m, angle, None)
                            for m, angle in zip(measurements, self.swing_loss.model.swing_angles, strict=True)]
        self._hold(self._law_time(now), measurements)

    def _hold_here(self, now: float) -> None:
        """Restart the control law at rest where the axes are now."""
        self._hold(now, [axis.measurement(self.inputs) for axis in self.axes])

    def _hold(self, now: float, measurements: list[Measurement]) -> None:
        """Restart the control law at rest where the axes (and the rope) are: no target without a position."""
        if self.leg is not None:
            self._cancel_leg(now, "the control law restarts")
        if self.law.manual is not None:
            self.manual.release()
            self._event(now, "mode", f"{MANUAL} → {SEMIAUTOMATIC}: the control law restarts",
                        {"old": MANUAL, "new": SEMIAUTOMATIC})
        self.law.reset(now, [m.position_m for m in measurements], [m.swing_angle_rad for m in measurements],
                       self._rope_now())
        for axis, m in zip(self.axes, measurements, strict=True):
            axis.target = m.position_m if axis.has_position(self.inputs) else None
            axis.settled = False

    def _set_state(self, now: float, state: GatewayState, **data: Any) -> None:
        if state is self.state:
            return
        old, self.state = self.state, state
        if state is GatewayState.FAULT or state is GatewayState.DISABLED:
            why = f"fault: {self.fault}" if self.fault else "the drive was disabled"
            self.cycle.end(now, why)
            if self.validation is not None:
                self.validation.abort(why)
                self._end_validation(now)
        self.growing_swing.reset()
        for axis in self.axes:
            axis.restart_settle()
        self._event(now, "state", f"{old.value} → {state.value}", {"old": old.value, "new": state.value, **data})

    def _latch(self, now: float, reason: str) -> None:
        if self.state is GatewayState.FAULT:
            return
        room = self.commissioning
        if room is not None:
            room.abort(f"fault: {reason}")
            for message, data in room.notes:
                self._event(now, "commission", message, data)
            self.commissioned, self.commissioning = {**room.status(now), "ended": True}, None
            self.law = ControlLaw(self._law_config())
        self.fault = reason
        self._event(now, "fault", reason, {"reason": reason})
        self._set_state(now, GatewayState.FAULT)

    def _event(self, now: float, kind: str, message: str, data: dict[str, Any] | None = None) -> None:
        self.events.append(Event(now, kind, message, data or {}))

    def drain_events(self) -> list[Event]:
        for time_s, message, data in self.protocol.notes():
            self._event(time_s, "protocol", message, data)
        events, self.events = self.events, []
        return events

    def ready(self) -> bool:
        """The bus is up and the first valid sensor frames are in (for READY=1)."""
        return all(slot.received_at is not None for slot in self.inputs.values()
                   if slot.spec.kind in (POSITION, SWING, ROPE))

    def lockstep_complete(self) -> bool:
        """A period's frames are in: every encoder, and the drive status (the drive sends it last). A lost
        swing sensor then does not hold lockstep up (it is supervised like any other input). A protocol that
        knows better (which frames answer its own requests) says so itself."""
        ready = self.protocol.lockstep_ready()
        if ready is not None:
            return ready
        return all(slot.fresh for slot in self.inputs.values() if slot.spec.kind in (POSITION, DRIVE_STATUS, ROPE))

    def status(self, now: float) -> dict[str, Any]:
        out: dict[str, Any] = {"state": self.state.value, "mode": self.mode, "bypass": self.bypass,
                               "fault": self.fault}
        per_axis = {}
        for axis, command in zip(self.axes, self.last_commands, strict=True):
            m = axis.measurement(self.inputs)
            has_swing = axis.swing_input is not None and bool(self.inputs[axis.swing_input].values)
            per_axis[axis.name] = {
                "position_m": self.inputs[axis.position_input].values.get("position_m"),
                "swing_angle_deg": math.degrees(m.swing_angle_rad) if has_swing else None,
                "target_m": axis.target, "settled": axis.settled, "force_n": command.force_n}
        trolley = per_axis["trolley"]
        out.update({"trolley_position_m": trolley["position_m"], "swing_angle_deg": trolley["swing_angle_deg"],
                    "target_m": trolley["target_m"], "settled": all(a["settled"] for a in per_axis.values()),
                    "force_n": trolley["force_n"]})
        if len(self.axes) > 1:
            out["axes"] = per_axis
        if self.hoist is not None:
            out["hoist"] = self.hoist.status(self.law, self.inputs)
        if self.leg is not None:
            phases = self._leg_phases
            out["leg"] = {**self.leg.as_dict(), "started_s": self._leg_t0,
                          "phase": phases.phase if phases is not None else
                          "settled" if self.state is GatewayState.HOLDING else "issued"}
        out.update({
            "planner": self.law.planner.kind, "protocol": self.protocol.name,
            "ticks": self.tick_index, "missed_ticks": self.missed_ticks,
            "frames_rejected": self.frames_rejected, "send_failures": self.send_failures,
            "degraded": self.swing_loss.reason, "speed_limit_m_s": self.swing_loss.speed_limit,
            "external_speed_limit_m_s": self.speed_limit,
            "e2e": self.protocol.e2e_counts(), **self.protocol.status_info(),
        })
        if self.commissioning is not None or self.commissioned is not None:
            out["commission"] = self.commissioning.status(now) if self.commissioning is not None else self.commissioned
        if self.validation is not None or self.validated is not None:
            out["validation"] = self.validation.status(now) if self.validation is not None else self.validated
        out["cycle"] = self.cycle.status(now)
        out["anticollision"] = {"zones": len(self.zones), **self.anticollision.status()}
        if self.law.manual is not None:
            valid = self.manual.deflections(now)
            last = self.manual.last
            out["manual"] = {"deflections": dict(zip(self.axis_names, valid or (0.0,) * len(self.axes), strict=True)),
                             "speed_demands_m_s": dict(zip(self.axis_names, self.law.manual.speed_demands,
                                                           strict=True)),
                             "hoist_deflection": self.manual.hoist_deflection(now) if self.hoist is not None else None,
                             "source": last.source if last is not None else None,
                             "command_age_s": now - last.received_at if last is not None else None,
                             "approach": {name: zone.name for name, (zone, _) in self.manual.approaching.items()}}
        return out
