"""What a config must hold for the CANopen protocol: readable EDS files with the objects the gateway uses,
the right profiles, distinct node IDs, a period the drive's 0x60C2 can express, SYNC where it can go out.
"""

from __future__ import annotations

from cranegw.config import Config
from cranegw.protocol.canopen import objects as co
from cranegw.protocol.canopen.nodes import NodeError, NodeSpec, crane_nodes, interpolation_period

# the objects each role's EDS must have, beyond those of its PDOs: (index, subindex)
REQUIRED = {
    "drive": ((co.DEVICE_TYPE, 0), (co.PRODUCER_HEARTBEAT, 0), (co.CONSUMER_HEARTBEAT, 1), (co.ERROR_CODE, 0),
              (co.ABORT_CONNECTION_OPTION, 0), (co.QUICK_STOP_OPTION, 0), (co.MODES_OF_OPERATION, 0),
              (co.MODES_OF_OPERATION_DISPLAY, 0), (co.MAX_TORQUE, 0), (co.RATED_TORQUE, 0),
              (co.INTERPOLATION_PERIOD, 1), (co.INTERPOLATION_PERIOD, 2), (co.SUPPORTED_DRIVE_MODES, 0)),
    "encoder": ((co.DEVICE_TYPE, 0), (co.PRODUCER_HEARTBEAT, 0)),
    "inclinometer": ((co.DEVICE_TYPE, 0), (co.PRODUCER_HEARTBEAT, 0), (co.INCLINOMETER_RESOLUTION, 0)),
    "master_switch": ((co.DEVICE_TYPE, 0), (co.PRODUCER_HEARTBEAT, 0)),
}


def _node_problems(node: NodeSpec) -> list[str]:
    problems = []
    for index, subindex in REQUIRED[node.role]:
        try:
            node.variable(index, subindex)
        except NodeError as exc:
            problems.append(str(exc))
    for pdo in (*node.rpdos, *node.tpdos):
        needed = [(pdo.comm_index, 1), (pdo.comm_index, 2), (pdo.map_index, 0)]
        needed += [(pdo.map_index, k) for k in range(1, len(pdo.entries) + 1)]
        for index, subindex in needed:
            try:
                node.variable(index, subindex)
            except NodeError as exc:
                problems.append(f"{exc} ({pdo.name})")
    try:
        device_type = node.variable(co.DEVICE_TYPE).default
    except NodeError:
        return problems
    profile = co.PROFILES[node.role]
    if device_type is None or device_type & 0xFFFF != profile:
        shown = "no default value" if device_type is None else f"0x{device_type:08X}"
        problems.append(f"{node.label}: {node.eds}: device type 0x1000 is {shown}, a CiA {profile} {node.role} "
                        f"has profile {profile} (0x{profile:04X}) in its low 16 bits")
    return problems


def canopen_problems(cfg: Config) -> list[str]:
    """Every problem of the config for the CANopen protocol, one line each."""
    problems = []
    if cfg.daemon.tick_source == "sync" and cfg.bus.interface != "socketcan":
        problems.append("daemon.tick_source = sync with protocol canopen: the gateway's SYNC then goes out through "
                        "the kernel's broadcast manager and the tick follows it, which needs bus.interface socketcan "
                        f"(not {cfg.bus.interface}); elsewhere use timer or lockstep (SYNC sent from the tick)")
    try:
        interpolation_period(cfg.daemon.period_s)
    except NodeError as exc:
        problems.append(str(exc))
    try:
        nodes = crane_nodes(cfg)
    except NodeError as exc:
        return [*problems, str(exc)]
    for node in nodes:
        problems += _node_problems(node)
    return problems
