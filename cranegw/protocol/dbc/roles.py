"""The DBC protocol's role catalogue: what each frame is for and which quantities it carries.

`frames.roles` in the config maps each *role* to a DBC message and each *quantity* (what the gateway
and the drive compute with, in SI units) to a signal of that message; `DEFAULT_ROLES` is the mapping of
the built-in `cranegw.dbc`. The quantities `counter` (4-bit alive counter) and `crc` (CRC-8 byte) are
the end-to-end protection. The roles `encoder`, `command`, `status` and `drive_heartbeat` belong to the
trolley axis; their `bridge_` twins to the bridge of a two-axis crane, whose `swing` frame carries both
angles (`swing_angle_y_rad`: θy). `TWO_AXIS_ROLES` is the built-in mapping of a two-axis crane. A crane
with a hoist maps `hoist_command` (the rope speed or length), `hoist_encoder` (the rope length) and
`hoist_status` (the hoist drive's state and its rope tension as `actual_force_n`): `HOIST_ROLES`. The
operator's master switch, `master_switch`, carries a deflection −1 … 1 per axis (`trolley_deflection`,
`bridge_deflection`) and its enable bit; the built-in mapping has it on every crane.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

STANDARD_ID_MASK = 0x7FF

# quantity → how its value is typed on the Python side
FLOAT, INT, BOOL = "float", "int", "bool"
QUANTITY_KINDS: dict[str, str] = {
    "trolley_position_m": FLOAT, "bridge_position_m": FLOAT, "swing_angle_rad": FLOAT, "swing_rate_rad_s": FLOAT,
    "swing_angle_y_rad": FLOAT, "swing_rate_y_rad_s": FLOAT,
    "force_n": FLOAT, "enable": BOOL, "quick_stop": BOOL,
    "drive_state": INT, "fault_code": INT, "actual_force_n": FLOAT, "gateway_state": INT,
    "rope_length_m": FLOAT, "hoist_setpoint": FLOAT, "trolley_deflection": FLOAT, "bridge_deflection": FLOAT,
    "hoist_deflection": FLOAT,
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
    "swing": RoleSpec(("swing_angle_rad",), ("swing_rate_rad_s", "swing_angle_y_rad", "swing_rate_y_rad_s"),
                      protected=True, needed=False, default_data_id=0xC110),
    "status": RoleSpec(("drive_state", "fault_code", "actual_force_n"), protected=True,
                       default_data_id=0xC180, choices=(("drive_state", DRIVE_STATES),
                                                        ("fault_code", DRIVE_FAULTS))),
    "gateway_heartbeat": RoleSpec(("gateway_state",), choices=(("gateway_state", GATEWAY_STATES),)),
    "drive_heartbeat": RoleSpec(("drive_state",), needed=False, choices=(("drive_state", DRIVE_STATES),)),
    "sync": RoleSpec((), needed=False),
    "bridge_command": RoleSpec(("force_n", "enable", "quick_stop"), protected=True, needed=False,
                               default_data_id=0xC011),
    "bridge_encoder": RoleSpec(("bridge_position_m",), protected=True, needed=False, default_data_id=0xC101),
    "bridge_status": RoleSpec(("drive_state", "fault_code", "actual_force_n"), protected=True, needed=False,
                              default_data_id=0xC181, choices=(("drive_state", DRIVE_STATES),
                                                               ("fault_code", DRIVE_FAULTS))),
    "bridge_drive_heartbeat": RoleSpec(("drive_state",), needed=False, choices=(("drive_state", DRIVE_STATES),)),
    "hoist_command": RoleSpec(("hoist_setpoint", "enable", "quick_stop"), protected=True, needed=False,
                              default_data_id=0xC012),
    "hoist_encoder": RoleSpec(("rope_length_m",), protected=True, needed=False, default_data_id=0xC102),
    "hoist_status": RoleSpec(("drive_state", "fault_code", "actual_force_n"), protected=True, needed=False,
                             default_data_id=0xC182, choices=(("drive_state", DRIVE_STATES),
                                                              ("fault_code", DRIVE_FAULTS))),
    "master_switch": RoleSpec(("trolley_deflection", "enable"), ("bridge_deflection", "hoist_deflection"),
                              protected=True, needed=False, default_data_id=0xC200),
}
BRIDGE_ROLES = ("bridge_command", "bridge_encoder", "bridge_status")   # what a two-axis crane must map
HOIST_ROLE_NAMES = ("hoist_command", "hoist_encoder", "hoist_status")  # what a crane with a hoist must map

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

TWO_AXIS_ROLES: dict[str, dict[str, Any]] = {
    **{role: entry for role, entry in DEFAULT_ROLES.items() if role != "swing"},
    "swing": {"message": "SwingAngles", "data_id": 0xC111, "signals": {
        "swing_angle_rad": "SwingAngleX", "swing_angle_y_rad": "SwingAngleY",
        "counter": "SwingAnglesCounter", "crc": "SwingAnglesCrc"}},
    "bridge_command": {"message": "BridgeCommand", "signals": {
        "force_n": "BridgeForceSetpoint", "enable": "BridgeEnable", "quick_stop": "BridgeQuickStop",
        "counter": "BridgeCommandCounter", "crc": "BridgeCommandCrc"}},
    "bridge_encoder": {"message": "BridgeEncoder", "signals": {
        "bridge_position_m": "BridgePosition", "counter": "BridgeEncoderCounter", "crc": "BridgeEncoderCrc"}},
    "bridge_status": {"message": "BridgeStatus", "signals": {
        "drive_state": "BridgeState", "fault_code": "BridgeFaultCode", "actual_force_n": "BridgeActualForce",
        "counter": "BridgeStatusCounter", "crc": "BridgeStatusCrc"}},
    "bridge_drive_heartbeat": {"message": "BridgeDriveHeartbeat", "signals": {
        "drive_state": "BridgeDriveHeartbeatState", "counter": "BridgeDriveHeartbeatCounter"}},
}

HOIST_ROLES: dict[str, dict[str, Any]] = {
    "hoist_command": {"message": "HoistCommand", "signals": {
        "hoist_setpoint": "HoistSetpoint", "enable": "HoistEnable", "quick_stop": "HoistQuickStop",
        "counter": "HoistCommandCounter", "crc": "HoistCommandCrc"}},
    "hoist_encoder": {"message": "HoistEncoder", "signals": {
        "rope_length_m": "RopeLength", "counter": "HoistEncoderCounter", "crc": "HoistEncoderCrc"}},
    "hoist_status": {"message": "HoistStatus", "signals": {
        "drive_state": "HoistState", "fault_code": "HoistFaultCode", "actual_force_n": "RopeTension",
        "counter": "HoistStatusCounter", "crc": "HoistStatusCrc"}},
}


def master_switch_role(two_axes: bool, hoist: bool) -> dict[str, Any]:
    """The built-in `MasterSwitch` mapping: the trolley's deflection, the bridge's on a two-axis crane, the
    hoist's on a crane with a hoist."""
    signals = {"trolley_deflection": "TrolleyDeflection", "enable": "MasterSwitchEnable",
               "counter": "MasterSwitchCounter", "crc": "MasterSwitchCrc"}
    if two_axes:
        signals["bridge_deflection"] = "BridgeDeflection"
    if hoist:
        signals["hoist_deflection"] = "HoistDeflection"
    return {"message": "MasterSwitch", "signals": signals}


def builtin_roles(two_axes: bool, hoist: bool) -> dict[str, dict[str, Any]]:
    """The built-in mapping of `cranegw.dbc` for a crane of one or two axes, with or without a hoist, with the
    operator's master switch."""
    roles = {**(TWO_AXIS_ROLES if two_axes else DEFAULT_ROLES), "master_switch": master_switch_role(two_axes, hoist)}
    return {**roles, **HOIST_ROLES} if hoist else roles
