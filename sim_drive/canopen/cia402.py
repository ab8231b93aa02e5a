"""The CiA 402 device state machine of the simulated drive: controlword in, state and statusword out.

One transition per evaluation (an SDO write of the controlword, or the controlword of the RPDO applied at
SYNC), as a drive that confirms each step in its statusword: shutdown 0x06 → Ready to switch on, switch on
0x07 → Switched on, enable operation 0x0F → Operation enabled; disable voltage → Switch on disabled;
quick stop → Quick stop active, then (0x605A 0–4) Switch on disabled by itself; a fault → Fault, left only
on the rising edge of bit 7. The state names and statusword values are python canopen's `State402` table.
"""

from __future__ import annotations

from canopen.profiles.p402 import State402

NRTSO, SOD, RTSO, SO = "NOT READY TO SWITCH ON", "SWITCH ON DISABLED", "READY TO SWITCH ON", "SWITCHED ON"
OE, QSA, FRA, FAULT = "OPERATION ENABLED", "QUICK STOP ACTIVE", "FAULT REACTION ACTIVE", "FAULT"
VOLTAGE_ENABLED, REMOTE = 0x0010, 0x0200


def _command(controlword: int) -> str | None:
    """The CiA 402 device control command of a controlword (bits 0–3)."""
    if not controlword & 0x0002:
        return "disable voltage"
    if not controlword & 0x0004:
        return "quick stop"
    low = controlword & 0x000F
    if low & 0x0007 == 0x0006:
        return "shutdown"
    if low == 0x0007:
        return "switch on"
    if low == 0x000F:
        return "enable operation"
    return None


class Cia402:
    def __init__(self) -> None:
        self.state = SOD              # Not ready to switch on passes to Switch on disabled by itself at power-up
        self.controlword = 0
        self.quick_stop_option = 2

    @property
    def statusword(self) -> int:
        word = State402.SW_MASK[self.state][1] | REMOTE
        if self.state in (SO, OE, QSA, FRA):
            word |= VOLTAGE_ENABLED
        return word

    @property
    def torque_on(self) -> bool:
        return self.state == OE

    def evaluate(self, controlword: int) -> None:
        """Take a controlword: at most one transition."""
        edge = controlword & 0x0080 and not self.controlword & 0x0080
        self.controlword = controlword
        state, command = self.state, _command(controlword)
        if state in (FAULT, FRA):
            if edge and state == FAULT:
                self.state = SOD
            return
        if state == QSA:
            if command == "disable voltage" or self.quick_stop_option in range(0, 5):
                self.state = SOD
            elif command == "enable operation" and self.quick_stop_option in range(5, 9):
                self.state = OE
            return
        if command == "disable voltage":
            self.state = SOD
        elif command == "quick stop":
            self.state = QSA if state == OE else SOD
            if self.state == QSA and self.quick_stop_option in range(0, 5):
                self.state = SOD      # the ramp of a simulated drive takes no time
        elif command == "shutdown" and state in (SOD, SO, OE):
            self.state = RTSO
        elif command == "switch on" and state in (RTSO, OE):
            self.state = SO
        elif command == "enable operation":
            self.state = {RTSO: SO, SO: OE}.get(state, state)

    def trip(self) -> None:
        """A fault: Fault reaction active, which ends in Fault at once (a simulated drive needs no ramp)."""
        self.state = FAULT

    def quick_stop(self) -> None:
        """The drive's own quick stop (the abort connection option 3)."""
        if self.state == OE:
            self.state = QSA if self.quick_stop_option in range(5, 9) else SOD

    def disable_voltage(self) -> None:
        if self.state not in (FAULT, FRA):
            self.state = SOD
