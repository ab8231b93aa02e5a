"""The DBC protocol's role catalogue: what each frame is for and which quantities it carries.

`frames.roles` in the config maps each *role* to a DBC message and each *quantity* (what the gateway
and the drive compute with, in SI units) to a signal of that message; `DEFAULT_ROLES` is the mapping of
the built-in `cranegw.dbc`. The quantities `counter` (4-bit alive counter) and `crc` (CRC-8 byte) are
the end-to-end protection. The roles `encoder`, `swing`, `command` and `status` belong to the trolley
axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

STANDARD_ID_MASK = 0x7FF

# quantity → how its value is typed on the Python side
FLOAT, INT, BOOL = "float", "int", "bool"
QUANTITY_KINDS: dict[str, str] = {
    "trolley_position_m": FLOAT, "swing_angle_rad": FLOAT, "swing_rate_rad_s": FLOAT,
    "force_n": FLOAT, "enable": BOOL, "quick_stop": BOOL,
    "drive_state": INT, "fault_code": INT, "actual_force_n": FLOAT, "gateway_state": INT,
}
PROTECTION = ("counter", "crc")


@dataclass(frozen=True)
class RoleSpec:
    """What the gateway and the drive need from a role's frame."""

    quantities: tuple[str, ...]
    optional: tuple[str, ...] = ()
    protected: bool = False          # counter and crc required
    needed: bool = True              # the role must be mapped
    default_data_id: int | None = None
    choices: tuple[tuple[str, tuple[str, ...]], ...] = ()  # quantity → value names its DBC table must have


# value names the gateway and the drive use; a DBC's value tables (VAL_) give their numbers
DRIVE_STATES = ("DISABLED", "ENABLED", "QUICK_STOP", "FAULT")
DRIVE_FAULTS = ("NONE", "COMMAND_TIMEOUT", "COMMAND_INVALID")
GATEWAY_STATES = ("DISABLED", "HOLDING", "MOVING", "FAULT")

ROLES: dict[str, RoleSpec] = {
    "command": RoleSpec(("force_n", "enable", "quick_stop"), protected=True, default_data_id=0xC010),
    "encoder": RoleSpec(("trolley_position_m",), protected=True, default_data_id=0xC100),
    "swing": RoleSpec(("swing_angle_rad",), ("swing_rate_rad_s",), protected=True, needed=False,
                      default_data_id=0xC110),
    "status": RoleSpec(("drive_state", "fault_code", "actual_force_n"), protected=True,
                       default_data_id=0xC180, choices=(("drive_state", DRIVE_STATES),
                                                        ("fault_code", DRIVE_FAULTS))),
    "gateway_heartbeat": RoleSpec(("gateway_state",), choices=(("gateway_state", GATEWAY_STATES),)),
    "drive_heartbeat": RoleSpec(("drive_state",), needed=False, choices=(("drive_state", DRIVE_STATES),)),
    "sync": RoleSpec((), needed=False),
}

DEFAULT_ROLES: dict[str, dict[str, Any]] = {
    "command": {"message": "DriveCommand", "signals": {
        "force_n": "ForceSetpoint", "enable": "DriveEnable", "quick_stop": "QuickStop",
        "counter": "DriveCommandCounter", "crc": "DriveCommandCrc"}},
    "encoder": {"message": "TrolleyEncoder", "signals": {
        "trolley_position_m": "TrolleyPosition",
        "counter": "TrolleyEncoderCounter", "crc": "TrolleyEncoderCrc"}},
    "swing": {"message": "SwingAngle", "signals": {
        "swing_angle_rad": "SwingAngle", "swing_rate_rad_s": "SwingRate",
        "counter": "SwingAngleCounter", "crc": "SwingAngleCrc"}},
    "status": {"message": "DriveStatus", "signals": {
        "drive_state": "DriveState", "fault_code": "DriveFaultCode", "actual_force_n": "ActualForce",
        "counter": "DriveStatusCounter", "crc": "DriveStatusCrc"}},
    "gateway_heartbeat": {"message": "GatewayHeartbeat", "signals": {
        "gateway_state": "GatewayState", "counter": "GatewayHeartbeatCounter"}},
    "drive_heartbeat": {"message": "DriveHeartbeat", "signals": {
        "drive_state": "DriveHeartbeatState", "counter": "DriveHeartbeatCounter"}},
    "sync": {"message": "Sync", "signals": {"counter": "SyncCounter"}},
}
