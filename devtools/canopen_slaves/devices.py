"""The devices: a CiA 402 servo drive (cyclic synchronous torque), a CiA 406 linear absolute encoder and a
CiA 410 inclinometer standing for a rope-angle sensor at the trolley, each with its vendor's quirks.

Their default PDOs are what such devices ship with (CiA 301 defaults, enabled, some on a 10 ms event
timer), so that a master must disable what it does not use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from devtools.canopen_slaves.dictionary import INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16, UNSIGNED32
from devtools.canopen_slaves.node import VALUE_RANGE, Abort, Quirks, Slave

NRTSO, SOD, RTSO, SO, OE, QSA, FRA, FAULT = ("not ready to switch on", "switch on disabled", "ready to switch on",
                                             "switched on", "operation enabled", "quick stop active",
                                             "fault reaction active", "fault")
# the statusword's state bits (0, 1, 2, 3, 5, 6) per state, CiA 402
STATE_BITS = {NRTSO: 0x0000, SOD: 0x0040, RTSO: 0x0021, SO: 0x0023, OE: 0x0027, QSA: 0x0007, FRA: 0x000F,
              FAULT: 0x0008}
CST = 10


@dataclass
class DriveQuirks(Quirks):
    mode_delay_s: float = 0.0          # 0x6061 shows a new 0x6060 this long after it is written
    local: bool = False                # the drive's local control (statusword bit 9 = 0): the bus is ignored
    reset_hold_s: float = 0.0          # a fault reset needs bit 7 held high this long
    fault_stays: bool = False          # a fault whose cause does not go: a reset does not clear it


class Drive402(Slave):
    """A CiA 402 servo drive on the trolley's wheel: a rotary motor behind a gear, in CST (mode 10)."""

    description = "independent CiA 402 servo drive (CST), rotary motor on a gear and wheel"
    product = "slave-drive-402"

    def __init__(self, node_id: int, quirks: DriveQuirks | None = None, rated_torque_mnm: int = 1000,
                 gear_ratio: float = 10.0, radius_m: float = 0.05, efficiency: float = 0.9,
                 increments_per_rev: int = 4096):
        self.rated_torque_mnm = rated_torque_mnm
        self.gear_ratio, self.radius_m, self.efficiency = gear_ratio, radius_m, efficiency
        self.increments_per_rev = increments_per_rev
        super().__init__(node_id, quirks or DriveQuirks())
        self.q: DriveQuirks = self.quirks
        self.cia402 = SOD
        self.mode_written_at = 0.0
        self.warning = False
        self.reset_high_since: float | None = None
        self.last_controlword = 0
        self.fault_cause: int | None = None
        self.force_n = 0.0
        self._status()

    @property
    def increments_per_m(self) -> float:
        return self.increments_per_rev * self.gear_ratio / (2 * math.pi * self.radius_m)

    def build(self) -> None:
        od = self.od
        od.var(0x1000, "Device type", UNSIGNED32, "ro", 0x00020192)
        od.var(0x603F, "Error code", UNSIGNED16, "ro", mappable=True)
        od.var(0x6040, "Controlword", UNSIGNED16, "rw", mappable=True)
        od.var(0x6041, "Statusword", UNSIGNED16, "ro", mappable=True)
        od.var(0x605A, "Quick stop option code", INTEGER16, "rw", 2)
        od.var(0x6007, "Abort connection option code", INTEGER16, "rw", 1)
        od.var(0x6060, "Modes of operation", INTEGER8, "rw", 8, mappable=True)
        od.var(0x6061, "Modes of operation display", INTEGER8, "ro", 8, mappable=True)
        od.var(0x6064, "Position actual value", INTEGER32, "ro", mappable=True)
        od.var(0x606C, "Velocity actual value", INTEGER32, "ro", mappable=True)
        od.var(0x6071, "Target torque", INTEGER16, "rw", mappable=True)
        od.var(0x6072, "Max torque", UNSIGNED16, "rw", 3000, mappable=True)
        od.var(0x6076, "Motor rated torque", UNSIGNED32, "rw", self.rated_torque_mnm)
        od.var(0x6077, "Torque actual value", INTEGER16, "ro", mappable=True)
        od.record(0x60C2, "Interpolation time period", [("Interpolation time period value", UNSIGNED8, "rw", 1),
                                                        ("Interpolation time index", INTEGER8, "rw", -3)])
        od.var(0x6502, "Supported drive modes", UNSIGNED32, "ro", 1 << 7 | 1 << 8 | 1 << 9)  # CSP, CSV, CST
        self.pdo(False, 1, ((0x6040, 0, 16),), 0x200, 255)
        self.pdo(False, 2, ((0x6040, 0, 16), (0x6060, 0, 8)), 0x300, 255)
        self.pdo(False, 3, ((0x6040, 0, 16), (0x6071, 0, 16)), 0x400, 255)
        self.pdo(False, 4, ((0x6040, 0, 16), (0x6072, 0, 16)), 0x500, 255)
        self.pdo(True, 1, ((0x6041, 0, 16),), 0x180, 255)
        self.pdo(True, 2, ((0x6041, 0, 16), (0x6061, 0, 8)), 0x280, 255, 10)
        self.pdo(True, 3, ((0x6041, 0, 16), (0x6064, 0, 32)), 0x380, 255, 10)
        self.pdo(True, 4, ((0x6041, 0, 16), (0x606C, 0, 32)), 0x480, 255, 10)

    def check_write(self, index: int, subindex: int, value: int) -> None:
        if index == 0x6060 and value not in (8, 9, 10):
            raise Abort(VALUE_RANGE)
        if index == 0x6007 and not 0 <= value <= 3:
            raise Abort(VALUE_RANGE)

    def written(self, index: int, subindex: int) -> None:
        if index == 0x6060:
            self.mode_written_at = self.t
        if index == 0x6040:
            self._controlword(self.od.get(0x6040))

    def _controlword(self, cw: int) -> None:
        if self.q.local:
            return                                 # local control: the bus does not command the drive
        rising = cw & 0x80 and not self.last_controlword & 0x80
        if cw & 0x80:
            self.reset_high_since = self.t if rising or self.reset_high_since is None else self.reset_high_since
        else:
            self.reset_high_since = None
        self.last_controlword = cw
        state = self.cia402
        if state == FAULT:
            held = self.reset_high_since is not None and self.t - self.reset_high_since >= self.q.reset_hold_s - 1e-9
            if cw & 0x80 and held and not self.q.fault_stays and (rising or self.q.reset_hold_s > 0):
                self.cia402 = SOD
                self.fault_cause = None
                self.od.set(0x603F, 0, 0)
                self.emcy(0x0000, 0)
                self.reset_high_since = None
            self._status()
            return
        if cw & 0x80:
            return
        disable_voltage = not cw & 0x02
        quick_stop = cw & 0x06 == 0x02
        shutdown, switch_on, enable = cw & 0x87 == 0x06, cw & 0x8F == 0x07, cw & 0x8F == 0x0F
        if disable_voltage:
            self.cia402 = SOD
        elif quick_stop:
            self.cia402 = QSA if state == OE and self.od.get(0x605A) >= 5 else SOD
        elif shutdown and state in (SOD, RTSO, SO, OE):
            self.cia402 = RTSO
        elif state in (RTSO, OE) and switch_on:
            self.cia402 = SO
        elif state in (SO, QSA) and enable:
            self.cia402 = OE
        self._status()

    def _status(self) -> None:
        word = STATE_BITS[self.cia402]
        if self.cia402 in (RTSO, SO, OE, QSA, FRA):
            word |= 0x0010                         # voltage enabled
        if self.cia402 in (RTSO, SO, OE):
            word |= 0x0020                         # quick stop not active
        if self.warning:
            word |= 0x0080
        if not self.q.local:
            word |= 0x0200                         # remote: the bus has control
        self.od.set(0x6041, 0, word)

    def fail(self, code: int) -> None:
        """A drive fault: Fault (through Fault reaction active), EMCY and 0x603F."""
        self.fault_cause = code
        self.cia402 = FAULT
        self.od.set(0x603F, 0, code)
        self.emcy(code, 0x01)
        self._status()

    def set_local(self, local: bool) -> None:
        """The drive's local/remote switch (statusword bit 9)."""
        self.q.local = local
        self._status()

    def set_warning(self, on: bool) -> None:
        self.warning = on
        self._status()

    def heartbeat_lost(self) -> None:
        option = self.od.get(0x6007)
        if option == 1:
            self.fail(0x8130)
        elif option == 2:
            self.cia402 = SOD
        elif option == 3:
            self.cia402 = QSA if self.cia402 == OE and self.od.get(0x605A) >= 5 else SOD
        self._status()

    def take_frames(self, t: float) -> list[tuple[int, bytes]]:
        if self.od.get(0x6061) != self.od.get(0x6060) and t - self.mode_written_at >= self.q.mode_delay_s - 1e-9:
            self.od.set(0x6061, 0, self.od.get(0x6060))      # the mode switched, in any NMT state
        return super().take_frames(t)

    def on_sync(self, t: float) -> None:
        if self.reset_high_since is not None:         # a fault reset held: counted at every SYNC
            self._controlword(self.od.get(0x6040))

    def torque_permille(self) -> int:
        """The torque the drive applies now: its target in CST while Operation enabled, within 0x6072."""
        if self.cia402 != OE or self.od.get(0x6061) != CST:
            return 0
        limit = self.od.get(0x6072)
        return max(-limit, min(limit, self.od.get(0x6071)))

    def force(self) -> float:
        """The force on the trolley (N) of the torque: F = T·i·η / r."""
        torque_nm = self.torque_permille() / 1000.0 * self.rated_torque_mnm / 1000.0
        return torque_nm * self.gear_ratio * self.efficiency / self.radius_m

    def sample(self, position_m: float, velocity_m_s: float) -> None:
        self.od.set(0x6077, 0, self.torque_permille())
        self.od.set(0x6064, 0, round(position_m * self.increments_per_m))
        self.od.set(0x606C, 0, round(velocity_m_s * self.increments_per_m))


class Encoder406(Slave):
    """A CiA 406 linear absolute encoder on the rail: 0x6004 in µm from its zero (U32, or I32 on some)."""

    description = "independent CiA 406 linear absolute encoder, 1 um per count"
    product = "slave-encoder-406"
    rx_pdos = 0
    tx_pdos = 2

    def __init__(self, node_id: int, quirks: Quirks | None = None, signed: bool = False, zero_at_m: float = 0.0,
                 increments_per_m: float = 1e6):
        self.signed, self.zero_at_m, self.increments_per_m = signed, zero_at_m, increments_per_m
        super().__init__(node_id, quirks)

    def build(self) -> None:
        od = self.od
        od.var(0x1000, "Device type", UNSIGNED32, "ro", 0x00080196)
        od.var(0x6000, "Operating parameters", UNSIGNED16, "rw", 0)
        od.var(0x6002, "Total measuring range in measuring units", UNSIGNED32, "ro", 0xFFFFFFFF)
        od.var(0x6003, "Preset value", UNSIGNED32, "rw", 0)
        od.var(0x6004, "Position value", INTEGER32 if self.signed else UNSIGNED32, "ro", mappable=True)
        od.var(0x6200, "Cyclic timer", UNSIGNED16, "rw", 10)
        self.pdo(True, 1, ((0x6004, 0, 32),), 0x180, 254, 0)
        self.pdo(True, 2, ((0x6004, 0, 32),), 0x280, 254, 10)

    def sample(self, position_m: float) -> None:
        counts = round((position_m - self.zero_at_m) * self.increments_per_m) + self.od.get(0x6003)
        self.od.set(0x6004, 0, counts if self.signed else counts % (1 << 32))


@dataclass
class InclinometerQuirks(Quirks):
    fixed_map: bool = False            # TPDO1 fixed to slope long16 + slope lateral16, read-only
    synchronous: bool = False          # TPDO1 set to every SYNC (type 1) with the vendor's tool beforehand


class Inclinometer410(Slave):
    """A CiA 410 two-axis inclinometer as a rope-angle sensor at the trolley: 0x6010 the rope's angle along
    the trolley's travel, 0x6020 across it."""

    description = "independent CiA 410 two-axis inclinometer (rope-angle sensor at the trolley)"
    product = "slave-inclinometer-410"
    rx_pdos = 0
    tx_pdos = 1

    def __init__(self, node_id: int, quirks: InclinometerQuirks | None = None):
        super().__init__(node_id, quirks or InclinometerQuirks())

    def build(self) -> None:
        od = self.od
        od.var(0x1000, "Device type", UNSIGNED32, "ro", 0x0002019A)
        od.var(0x6000, "Resolution", UNSIGNED16, "rw", 10)
        od.var(0x6010, "Slope long16", INTEGER16, "ro", mappable=True)
        od.var(0x6011, "Slope long16 operating parameter", UNSIGNED8, "rw", 0)
        od.var(0x6020, "Slope lateral16", INTEGER16, "ro", mappable=True)
        od.var(0x6021, "Slope lateral16 operating parameter", UNSIGNED8, "rw", 0)
        kind = 1 if self.quirks.synchronous else 254
        if self.quirks.fixed_map:
            self.pdo(True, 1, ((0x6010, 0, 16), (0x6020, 0, 16)), 0x180, kind, 10, fixed=True)
        else:
            self.pdo(True, 1, ((0x6010, 0, 16),), 0x180, kind, 10)

    def check_write(self, index: int, subindex: int, value: int) -> None:
        if index == 0x6000 and value not in (1, 10, 100, 1000):
            raise Abort(VALUE_RANGE)

    def sample(self, long_rad: float, lateral_rad: float) -> None:
        step_deg = self.od.get(0x6000) / 1000.0
        for index, angle in ((0x6010, long_rad), (0x6020, lateral_rad)):
            counts = round(math.degrees(angle) / step_deg)
            if self.od.get(index + 1) & 0x01:
                counts = -counts
            self.od.set(index, 0, max(-32768, min(32767, counts)))
