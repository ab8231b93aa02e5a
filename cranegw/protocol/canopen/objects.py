"""CANopen facts the gateway uses: COB-IDs, NMT, SDO, EMCY and the CiA 402/406/410 objects, with their texts.

The state tables, NMT state names, SDO command specifiers and abort texts are python canopen's own
(`canopen.profiles.p402.State402`, `canopen.nmt`, `canopen.sdo`), so that master and simulated nodes
read one table.
"""

from __future__ import annotations

from canopen.emcy import EmcyError
from canopen.nmt import NMT_COMMANDS, NMT_STATES
from canopen.profiles.p402 import OperationMode, State402
from canopen.sdo.exceptions import SdoAbortedError

# CiA 301 function codes (COB-ID = function code + node ID)
NMT_ID, SYNC_ID = 0x000, 0x080
EMCY_BASE, SDO_TX_BASE, SDO_RX_BASE, HEARTBEAT_BASE = 0x080, 0x580, 0x600, 0x700
TPDO_BASES = (0x180, 0x280, 0x380, 0x480)
RPDO_BASES = (0x200, 0x300, 0x400, 0x500)
TPDO_COMM, TPDO_MAP, RPDO_COMM, RPDO_MAP = 0x1800, 0x1A00, 0x1400, 0x1600
PDO_INVALID = 0x80000000          # bit 31 of a PDO COB-ID: the PDO does not exist
PDO_NO_RTR = 0x40000000           # bit 30: no remote request allowed (kept as the device has it)
SYNCHRONOUS = 1                    # transmission type: every SYNC

NMT_START = NMT_COMMANDS["OPERATIONAL"]
NMT_RESET_COMMUNICATION = NMT_COMMANDS["RESET COMMUNICATION"]
BOOT_UP, OPERATIONAL = 0x00, 0x05

DEVICE_TYPE, ERROR_REGISTER, CONSUMER_HEARTBEAT, PRODUCER_HEARTBEAT = 0x1000, 0x1001, 0x1016, 0x1017

# CiA 402
ABORT_CONNECTION_OPTION, ERROR_CODE, CONTROLWORD, STATUSWORD = 0x6007, 0x603F, 0x6040, 0x6041
QUICK_STOP_OPTION, MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY = 0x605A, 0x6060, 0x6061
POSITION_ACTUAL, VELOCITY_ACTUAL, TARGET_TORQUE, MAX_TORQUE = 0x6064, 0x606C, 0x6071, 0x6072
RATED_TORQUE, TORQUE_ACTUAL, INTERPOLATION_PERIOD, SUPPORTED_DRIVE_MODES = 0x6076, 0x6077, 0x60C2, 0x6502
TARGET_POSITION, TARGET_VELOCITY = 0x607A, 0x60FF
CST = OperationMode.CYCLIC_SYNCHRONOUS_TORQUE
CST_SUPPORTED = OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS TORQUE"]
CSV = OperationMode.CYCLIC_SYNCHRONOUS_VELOCITY
CSV_SUPPORTED = OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS VELOCITY"]
CSP = OperationMode.CYCLIC_SYNCHRONOUS_POSITION
CSP_SUPPORTED = OperationMode.SUPPORTED["CYCLIC SYNCHRONOUS POSITION"]
FAULT_RESET = 0x0080              # controlword bit 7: its rising edge resets a fault
SW_WARNING, SW_REMOTE = 0x0080, 0x0200   # statusword bit 7 (warning), bit 9 (remote: the bus has control)

# CiA 406 and CiA 410
ENCODER_POSITION = 0x6004
INCLINOMETER_RESOLUTION, INCLINOMETER_SLOPE, INCLINOMETER_SLOPE_LATERAL = 0x6000, 0x6010, 0x6020

PROFILES = {"drive": 402, "encoder": 406, "inclinometer": 410}

# EMCY error codes (CiA 301 and CiA 402) the gateway names; others by their class
ERROR_TEXTS = {
    0x1000: "generic error", 0x2310: "continuous over-current", 0x3210: "DC-link over-voltage",
    0x3220: "DC-link under-voltage", 0x4210: "excess temperature of the device", 0x5000: "device hardware",
    0x5530: "non-volatile memory", 0x6100: "internal software", 0x7300: "sensor", 0x7305: "incremental sensor fault",
    0x8110: "CAN overrun, messages lost", 0x8120: "CAN in error passive mode",
    0x8130: "heartbeat or life-guard error (the master's heartbeat lost)", 0x8140: "recovered from bus-off",
    0x8210: "PDO not processed: length error", 0x8220: "PDO length exceeded", 0x8250: "RPDO timeout",
    0x8611: "following error", 0x8700: "SYNC controller error", 0xFF00: "device specific",
}


def error_text(code: int) -> str:
    """The meaning of an EMCY / 0x603F error code: its own text where known, else its class."""
    if code in ERROR_TEXTS:
        return ERROR_TEXTS[code]
    return EmcyError(code, 0, b"", 0.0).get_desc().lower() or "unknown error code"


def abort_text(code: int) -> str:
    return SdoAbortedError.CODES.get(code, "unknown abort code")


def nmt_state_name(state: int) -> str:
    return "BOOT-UP" if state == BOOT_UP else NMT_STATES.get(state & 0x7F, f"state 0x{state:02X}")


def drive_state(statusword: int) -> str:
    """The CiA 402 state a statusword shows ("UNKNOWN" when none matches)."""
    for state, (mask, value) in State402.SW_MASK.items():
        if statusword & mask == value:
            return state
    return "UNKNOWN"


# the gateway's four drive conditions (cranegw.protocol.base.DRIVE_CONDITIONS) of the CiA 402 states
CONDITIONS = {"OPERATION ENABLED": "ENABLED", "QUICK STOP ACTIVE": "QUICK_STOP", "FAULT": "FAULT",
              "FAULT REACTION ACTIVE": "FAULT"}


def controlword_towards(state: str, target: str) -> int:
    """The controlword of the next CiA 402 transition from `state` towards `target` (python canopen's
    transition table: shutdown, switch on, enable operation; disable voltage back to Switch on disabled)."""
    if (state, target) in State402.TRANSITIONTABLE:
        return State402.TRANSITIONTABLE[(state, target)]
    step = State402.next_state_indirect(state)
    return State402.TRANSITIONTABLE.get((state, step), State402.CW_DISABLE_VOLTAGE)


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """A PDO mapping entry: index << 16 | subindex << 8 | bit length."""
    return index << 16 | subindex << 8 | bits
