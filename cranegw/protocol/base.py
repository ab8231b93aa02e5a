"""The drive-protocol interface: frames in and out of the gateway, in the crane's own quantities.

A protocol is to the gateway what a python-can interface is to `can.BusABC`: one small interface, and a
plugin per way of talking to drives and sensors. It turns received frames into typed results (a
`Sample` of an input, a `Rejection` by its end-to-end check, a `ProtocolFault`), turns the axes' force
commands into the frames of one tick, and owns the frames sent at start-up and shut-down. It keeps no
clock: every call gets the time (s, the gateway's monotonic clock) passed in.

Inputs are what the gateway supervises, each with a kind:
- `position`: an axis encoder; `values["position_m"]` (m);
- `swing`: the swing sensor; `values["swing_angle_rad"]` and, when it has one, `values["swing_rate_rad_s"]`;
- `drive_status`: a drive's state; `values["condition"]` (one of `DRIVE_CONDITIONS`), `values["fault"]`
  (the drive's fault name, "NONE" without one) and `values["actual_force_n"]` (N); optionally
  `values["detail"]`, the drive's state in the protocol's own words (for messages);
- `heartbeat`: a node's life sign; `values["condition"]`;
- `rope`: the hoist encoder of a crane with a hoist; `values["rope_length_m"]` (m). The hoist drive's
  status is a `drive_status` input of the axis `hoist`, its `actual_force_n` the rope tension (N).

A protocol with states of its own (CANopen: boot over many ticks, the CiA 402 enable handshake, SYNC,
deadlines of its own) uses the optional parts: `supervise` (what it detects at the start of a tick),
`not_ready` (why the drives cannot be enabled yet), `enable_handshake` (the gateway passes through
ENABLING until every drive status reports ENABLED, and faults when one leaves ENABLED while enabled),
`lockstep_ready` (which frames a lockstep tick waits for), `periodic_frames` (frames for the interface's
own periodic sender), `notes` (what it reports for the event log), `status_info` and `describe` (a frame
in its own words, for the log).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

from cranegw.config import Config

POSITION, SWING, DRIVE_STATUS, HEARTBEAT, ROPE = "position", "swing", "drive_status", "heartbeat", "rope"
HOIST = "hoist"     # the axis name of the hoist drive's inputs
# the operator's master switch: a deflection −1 … 1 per axis (`<axis>_deflection`) and its `enable` bit; its
# freshness is manual mode's deadman (manual.command_timeout_s), not a fault
MASTER_SWITCH = "master_switch"
DRIVE_CONDITIONS = ("DISABLED", "ENABLED", "QUICK_STOP", "FAULT")
HEARTBEAT_TIMEOUT_PERIODS = 1.5     # a heartbeat is late after this many of its cycle times


class Frame(NamedTuple):
    """One classical CAN frame as the protocol sees it."""

    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_error_frame: bool = False
    is_remote_frame: bool = False


@dataclass(frozen=True)
class InputSpec:
    """One supervised input of the gateway."""

    name: str                     # also the name in the tick record's `<name>_age_s`
    kind: str                     # POSITION, SWING, DRIVE_STATUS, HEARTBEAT, ROPE or MASTER_SWITCH
    axis: str | None              # the axis it belongs to; None: shared by all axes
    label: str                    # how fault messages name it
    timeout_s: float | None = None    # its own freshness deadline; None: daemon.encoder_timeout_periods
    resolution: float = 0.0       # one step of its main quantity (m for a position), for plausibility
    quantities: tuple[str, ...] = ()  # the keys of its samples' values


@dataclass(slots=True)
class Sample:
    """Accepted values of one input."""

    input: str
    values: dict[str, Any]
    steps: int | None             # sensor periods since the previous accepted sample (None: unknown)
    status: str                   # how the frame was classified, for the log ("ok", "initial", …)


@dataclass(frozen=True, slots=True)
class Rejection:
    """A frame of a protected input that its end-to-end check refused."""

    input: str
    status: str                   # "crc_error", "repeated", "wrong_sequence", …
    in_row: int                   # results in a row not accepted, this one included
    limit: int                    # this many in a row are a fault


@dataclass(frozen=True, slots=True)
class ProtocolFault:
    """A frame that proves something is wrong on the bus (another node sending our command)."""

    reason: str
    status: str


@dataclass(slots=True)
class AxisCommand:
    """What one axis's drive is told this tick."""

    force_n: float
    enable: bool
    quick_stop: bool


SAFE_COMMAND = AxisCommand(0.0, False, True)


@dataclass(slots=True)
class HoistCommand:
    """What the hoist drive is told this tick: a rope speed (m/s, velocity mode) or length (m, position mode)."""

    setpoint: float
    enable: bool
    quick_stop: bool

Received = Sample | Rejection | ProtocolFault


class CommandError(ValueError):
    """A command cannot be put into a frame (out of the frame's range, not finite)."""


class DriveProtocol(ABC):
    """The gateway's side of one drive protocol; one instance per gateway."""

    name: ClassVar[str]
    inputs: tuple[InputSpec, ...]
    sync_id: int | None = None    # the frame that triggers a tick under daemon.tick_source: sync
    enable_handshake: ClassVar[bool] = False   # the drives confirm enabling over ticks (gateway state ENABLING)

    @abstractmethod
    def receive(self, now: float, arbitration_id: int, data: bytes, is_extended_id: bool = False,
                is_remote_frame: bool = False) -> Received | None:
        """Classify one received frame (not an error frame); None for a frame of no input."""

    @abstractmethod
    def idle(self, input_name: str) -> None:
        """A tick passed without a new sample of this input (end-to-end: no new data)."""

    @abstractmethod
    def frames(self, now: float, state: str, commands: Sequence[AxisCommand], hoist: HoistCommand | None = None
               ) -> list[Frame]:
        """The frames of one tick for the gateway `state`, one command per axis and the hoist's command (a crane
        with a hoist); raises `CommandError`."""

    @abstractmethod
    def reset(self) -> None:
        """The operator cleared a fault: the end-to-end checks start afresh."""

    @abstractmethod
    def receive_ids(self) -> list[int]:
        """The 11-bit identifiers the gateway must receive (kernel filters on socketcan)."""

    @classmethod
    def config_problems(cls, cfg: Config) -> list[str]:
        """Every problem of the config for this protocol, one line each (`cranegw config check`)."""
        return []

    def start(self, now: float) -> list[Frame]:
        """Frames to send once, before the first tick."""
        return []

    def stop(self, now: float) -> list[Frame]:
        """Frames to send once, after the last tick."""
        return []

    def e2e_counts(self) -> dict[str, dict[str, int]]:
        """Per protected input, how many frames had each end-to-end result (for `status`)."""
        return {}

    def supervise(self, now: float) -> list[ProtocolFault | Rejection]:
        """At the start of every tick, in every gateway state: what the protocol's own deadlines found."""
        return []

    def not_ready(self) -> str:
        """Why the drives cannot be enabled now ("" when they can), e.g. a boot still running."""
        return ""

    def booting(self) -> bool:
        """A node is still being brought up (`not_ready` says which and how far): enabling can wait for it."""
        return False

    def resets_pending(self) -> list[str]:
        """The drives whose fault reset (after the operator's `reset`) they have not confirmed yet."""
        return []

    def lockstep_ready(self) -> bool | None:
        """Lockstep: whether the frames the next tick waits for are in; None: the gateway decides from its
        inputs (every position and drive status fresh)."""
        return None

    def periodic_frames(self) -> list[tuple[Frame, float]]:
        """Frames (with their period, s) that the daemon hands to the interface's periodic sender (the
        kernel's broadcast manager) instead of sending them from the tick."""
        return []

    def notes(self) -> list[tuple[str, dict[str, Any]]]:
        """What happened since the last call that the event log should say: (message, data) pairs."""
        return []

    def status_info(self) -> dict[str, Any]:
        """Keys added to the gateway's `status` reply."""
        return {}

    def drive_position_m(self, axis: str) -> float | None:
        """The axis drive's own position (m), where the protocol reports one beside the encoder (CiA 402 position
        actual 0x6064): commissioning checks the encoder's scale against it. None where it reports none."""
        return None

    def describe(self, arbitration_id: int, data: bytes) -> dict[str, Any] | None:
        """A frame in the protocol's own words, for the log; None: nothing to add to the raw frame."""
        return None


def inputs_of(protocol: DriveProtocol, kind: str) -> list[InputSpec]:
    return [spec for spec in protocol.inputs if spec.kind == kind]


def swing_has_rate(protocol: DriveProtocol) -> bool:
    """The swing sensor reports its rate (else the gateway differentiates the angle)."""
    return any("swing_rate_rad_s" in spec.quantities for spec in inputs_of(protocol, SWING))


__all__ = ["DRIVE_CONDITIONS", "DRIVE_STATUS", "HEARTBEAT", "HEARTBEAT_TIMEOUT_PERIODS", "HOIST", "MASTER_SWITCH",
           "POSITION", "ROPE",
           "SAFE_COMMAND", "SWING", "AxisCommand", "CommandError", "DriveProtocol", "Frame", "HoistCommand",
           "InputSpec", "ProtocolFault", "Received", "Rejection", "Sample", "inputs_of", "swing_has_rate"]
