"""A CiA 301 slave: NMT, boot-up, heartbeat producer and consumer, an expedited SDO server, PDOs, EMCY.

Time is passed in (`t`, s); frames come in through `on_frame` and go out through `take_frames`. The PDO
rules are CiA 301's: a PDO whose COB-ID has bit 31 set does not exist; its map may change only while it
does not exist and its sub-index 0 is 0; the mapped objects must be mappable and fit 64 bits; a TPDO of
transmission type 1–240 goes out on every n-th SYNC, 254/255 on its event timer (0x18xx:05, ms); an RPDO
of type 0–240 takes effect at the next SYNC, 254/255 at once. PDOs flow only in OPERATIONAL.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from devtools.canopen_slaves.dictionary import UNSIGNED8, UNSIGNED16, UNSIGNED32, Dictionary

BOOT_UP, STOPPED, OPERATIONAL, PRE_OPERATIONAL = 0x00, 0x04, 0x05, 0x7F
NO_OBJECT, NO_SUBINDEX, READ_ONLY, WRITE_ONLY = 0x06020000, 0x06090011, 0x06010002, 0x06010001
VALUE_RANGE, LENGTH, DEVICE_STATE, NOT_MAPPABLE, PDO_TOO_LONG = 0x06090030, 0x06070010, 0x08000022, 0x06040041, \
    0x06040042
BAD_COMMAND = 0x05040001
INVALID, NO_RTR = 0x80000000, 0x40000000


class Abort(Exception):
    def __init__(self, code: int):
        super().__init__(f"SDO abort 0x{code:08X}")
        self.code = code


@dataclass
class Quirks:
    """What a device does that the plain profile does not say (each is a way a real device behaves)."""

    rtr: str = "free"                  # "free": bit 30 as written; "held": always reads 1; "refused": 0 refused
    sdo_pad: bool = False              # every expedited upload answered with 4 bytes, padded
    boot_delay_s: float = 0.0          # from power-on or NMT reset to the boot-up message
    boot_silent_resets: int = 0        # the first this many NMT resets are ignored (a node still powering up)


class Slave:
    """One node. Subclasses add their profile's objects (`build`) and behaviour (`written`, `on_sync`)."""

    rx_pdos = 4
    tx_pdos = 4

    def __init__(self, node_id: int, quirks: Quirks | None = None):
        self.node_id = node_id
        self.quirks = quirks or Quirks()
        self.od = Dictionary(node_id)
        self._communication_objects()
        self.build()
        self.od.reset()
        self.state = BOOT_UP               # not yet booted
        self.out: list[tuple[int, bytes]] = []
        self.boot_at: float | None = 0.0 + self.quirks.boot_delay_s
        self.resets_ignored = 0
        self.next_heartbeat: float | None = None
        self.sync_count = 0
        self.next_event: dict[int, float] = {}
        self.pending_rpdos: list[tuple[int, bytes]] = []
        self.consumed: dict[int, float] = {}       # node watched → when its heartbeat came last
        self.consumer_tripped = False
        self.t = 0.0

    # ---- the dictionary ---------------------------------------------------------------------------------

    def build(self) -> None:
        """The profile's objects and default PDOs."""

    def _communication_objects(self) -> None:
        od = self.od
        od.var(0x1000, "Device type", UNSIGNED32, "ro")
        od.var(0x1001, "Error register", UNSIGNED8, "ro", mappable=True)
        od.var(0x1014, "COB-ID EMCY", UNSIGNED32, "rw")
        od.entries[(0x1014, 0)].node_relative = True
        od.entries[(0x1014, 0)].default = 0x80
        od.record(0x1016, "Consumer heartbeat time", [("Consumer heartbeat time 1", UNSIGNED32, "rw", 0)])
        od.var(0x1017, "Producer heartbeat time", UNSIGNED16, "rw")
        od.record(0x1018, "Identity object", [("Vendor-ID", UNSIGNED32, "ro", 0x999),
                                              ("Product code", UNSIGNED32, "ro", 1)])

    def pdo(self, transmit: bool, number: int, objects: tuple[tuple[int, int, int], ...], cob_id: int,
            transmission: int = 255, event_ms: int = 0, fixed: bool = False) -> None:
        """A PDO's communication and mapping records, with their defaults: `objects` (index, subindex, bits),
        `cob_id` without the node ID (bit 31 set: not valid by default)."""
        comm = (0x1800 if transmit else 0x1400) + number - 1
        if transmit and self.quirks.rtr != "free":
            cob_id |= NO_RTR
        subs = [("COB-ID", UNSIGNED32, "rw", cob_id), ("Transmission type", UNSIGNED8, "rw", transmission)]
        if transmit:
            subs += [("Inhibit time", UNSIGNED16, "rw", 0), ("Reserved", UNSIGNED8, "rw", 0),
                     ("Event timer", UNSIGNED16, "rw", event_ms)]
        self.od.record(comm, f"{'Transmit' if transmit else 'Receive'} PDO {number} parameter", subs,
                       node_relative=(1,))
        access = "ro" if fixed else "rw"
        mapping = [(f"Mapped object {k}", UNSIGNED32, access, o[0] << 16 | o[1] << 8 | o[2])
                   for k, o in enumerate(objects, 1)]
        mapping += [(f"Mapped object {k}", UNSIGNED32, access, 0) for k in range(len(objects) + 1, 9 if not fixed
                                                                                   else len(objects) + 1)]
        index = (0x1A00 if transmit else 0x1600) + number - 1
        self.od.record(index, f"{'Transmit' if transmit else 'Receive'} PDO {number} mapping", mapping,
                       sub0_access=access)
        self.od.entries[(index, 0)].default = len(objects)

    def eds(self) -> str:
        return self.od.eds(self.description, "devtools", self.product, self.rx_pdos, self.tx_pdos)

    description = "a CiA 301 device"
    product = "slave"

    # ---- NMT and heartbeat ------------------------------------------------------------------------------

    def power_on(self, t: float) -> None:
        self.state = BOOT_UP
        self.boot_at = t + self.quirks.boot_delay_s

    def _reset(self, t: float, application: bool) -> None:
        if self.resets_ignored < self.quirks.boot_silent_resets:
            self.resets_ignored += 1
            return
        self.od.reset(0x1000, 0x1FFF)
        if application:
            self.od.reset(0x2000, 0xFFFF)
        self.state = BOOT_UP
        self.consumed.clear()
        self.consumer_tripped = False
        self.boot_at = t + self.quirks.boot_delay_s

    def _send(self, cob_id: int, data: bytes) -> None:
        self.out.append((cob_id, bytes(data)))

    def take_frames(self, t: float) -> list[tuple[int, bytes]]:
        """What the node sends by `t`: answers queued since, its boot-up, heartbeat and timer PDOs when due."""
        self.t = t
        if self.state == BOOT_UP and self.boot_at is not None and t >= self.boot_at - 1e-9:
            self.boot_at = None
            self.state = PRE_OPERATIONAL
            self._send(0x700 + self.node_id, b"\x00")
            self.next_heartbeat = None
        period = self.od.get(0x1017) / 1000.0
        if self.state != BOOT_UP and period > 0:
            if self.next_heartbeat is None:
                self.next_heartbeat = t + period
            elif t >= self.next_heartbeat - 1e-9:
                self.next_heartbeat += period
                self._send(0x700 + self.node_id, bytes((self.state,)))
        if self.state == OPERATIONAL:
            for number in range(1, self.tx_pdos + 1):
                self._timer_tpdo(t, number)
        self._consumer(t)
        out, self.out = self.out, []
        return out

    def _consumer(self, t: float) -> None:
        if self.state == BOOT_UP or self.consumer_tripped:
            return
        entry = self.od.get(0x1016, 1)
        watched, limit = entry >> 16 & 0x7F, (entry & 0xFFFF) / 1000.0
        if not watched or not limit or watched not in self.consumed:
            return                      # CiA 301: a consumer starts with the first heartbeat it sees
        if t - self.consumed[watched] > limit + 1e-9:
            self.consumer_tripped = True
            self.emcy(0x8130, 0x11)
            self.heartbeat_lost()

    def heartbeat_lost(self) -> None:
        """The device's reaction to the master's heartbeat lost (a drive: 0x6007)."""

    def emcy(self, code: int, register: int) -> None:
        self.od.set(0x1001, 0, register)
        cob = self.od.get(0x1014)
        if not cob & INVALID:
            self._send(cob & 0x7FF, struct.pack("<HB5x", code, register))

    # ---- frames in ---------------------------------------------------------------------------------------

    def on_frame(self, t: float, cob_id: int, data: bytes) -> bool:
        """A frame from the bus; True on SYNC."""
        self.t = t
        if cob_id == 0x000 and len(data) >= 2 and data[1] in (0, self.node_id):
            self._nmt(t, data[0])
        elif cob_id == 0x080 and not data:
            self._sync(t)
            return True
        elif cob_id == 0x600 + self.node_id and len(data) == 8 and self.state in (PRE_OPERATIONAL, OPERATIONAL):
            self._sdo(data)
        elif cob_id & 0x780 == 0x700 and len(data) == 1:
            self.consumed[cob_id & 0x7F] = t
        elif self.state == OPERATIONAL:
            self._rpdo(cob_id, data)
        return False

    def _nmt(self, t: float, command: int) -> None:
        if command == 0x81:
            self._reset(t, application=True)
        elif command == 0x82:
            self._reset(t, application=False)
        elif self.state == BOOT_UP:
            return
        elif command == 0x01:
            self.state = OPERATIONAL
            self.next_event.clear()
            self.started()
        elif command == 0x02:
            self.state = STOPPED
        elif command == 0x80:
            self.state = PRE_OPERATIONAL

    def started(self) -> None:
        """NMT start: OPERATIONAL."""

    def _sync(self, t: float) -> None:
        if self.state != OPERATIONAL:
            return
        for cob_id, data in self.pending_rpdos:
            self._apply_rpdo(cob_id, data)
        self.pending_rpdos.clear()
        self.on_sync(t)
        self.sync_count += 1
        for number in range(1, self.tx_pdos + 1):
            comm = 0x1800 + number - 1
            if (comm, 1) not in self.od.entries or self.od.get(comm, 1) & INVALID:
                continue
            kind = self.od.get(comm, 2)
            if 1 <= kind <= 240 and self.sync_count % kind == 0:
                self._send_tpdo(number)

    def on_sync(self, t: float) -> None:
        """Sample the process at SYNC (before the TPDOs go out)."""

    # ---- PDOs -------------------------------------------------------------------------------------------

    def _mapped(self, transmit: bool, number: int) -> list[tuple[int, int, int]]:
        index = (0x1A00 if transmit else 0x1600) + number - 1
        count = self.od.get(index, 0)
        out = []
        for k in range(1, count + 1):
            entry = self.od.get(index, k)
            out.append((entry >> 16, entry >> 8 & 0xFF, entry & 0xFF))
        return out

    def _send_tpdo(self, number: int) -> None:
        data = b"".join(self.od.entries[(i, s)].encode() for i, s, _ in self._mapped(True, number))
        self._send(self.od.get(0x1800 + number - 1, 1) & 0x7FF, data)

    def _timer_tpdo(self, t: float, number: int) -> None:
        comm = 0x1800 + number - 1
        if (comm, 5) not in self.od.entries or self.od.get(comm, 1) & INVALID or self.od.get(comm, 2) < 254:
            return
        timer = self.od.get(comm, 5) / 1000.0
        if timer <= 0:
            return
        due = self.next_event.setdefault(number, t)
        if t >= due - 1e-9:
            self.next_event[number] = due + timer
            self._send_tpdo(number)

    def _rpdo(self, cob_id: int, data: bytes) -> None:
        for number in range(1, self.rx_pdos + 1):
            comm = 0x1400 + number - 1
            if (comm, 1) not in self.od.entries:
                continue
            cob = self.od.get(comm, 1)
            if cob & INVALID or cob & 0x7FF != cob_id:
                continue
            if len(data) != sum(bits for _, _, bits in self._mapped(False, number)) // 8:
                self.emcy(0x8210, 0x11)        # PDO not processed: length error
                return
            if self.od.get(comm, 2) <= 240:
                self.pending_rpdos.append((number, data))
            else:
                self._apply_rpdo(number, data)
            return

    def _apply_rpdo(self, number: int, data: bytes) -> None:
        offset = 0
        for index, subindex, bits in self._mapped(False, number):
            entry = self.od.entries[(index, subindex)]
            entry.value = entry.decode(data[offset:offset + bits // 8])
            offset += bits // 8
            self.written(index, subindex)

    # ---- SDO -------------------------------------------------------------------------------------------

    def _sdo(self, data: bytes) -> None:
        command, index, subindex = struct.unpack_from("<BHB", data)
        head = struct.pack("<HB", index, subindex)
        try:
            if command & 0xE0 == 0x40:
                entry = self._entry(index, subindex)
                if entry.access == "wo":
                    raise Abort(WRITE_ONLY)
                raw = entry.encode()
                if self.quirks.sdo_pad:
                    raw = (raw + b"\xff\xff\xff" if entry.value < 0 else raw + b"\x00\x00\x00")[:4]
                self._send(0x580 + self.node_id, bytes((0x43 | (4 - len(raw)) << 2,)) + head + raw.ljust(4, b"\x00"))
            elif command & 0xE0 == 0x20 and command & 0x02:
                size = 4 - (command >> 2 & 0x3) if command & 0x01 else 4
                self._download(index, subindex, bytes(data[4:4 + size]), bool(command & 0x01))
                self._send(0x580 + self.node_id, b"\x60" + head + b"\x00" * 4)
            else:
                raise Abort(BAD_COMMAND)
        except Abort as abort:
            self._send(0x580 + self.node_id, b"\x80" + head + struct.pack("<I", abort.code))

    def _entry(self, index: int, subindex: int):
        if (index, subindex) in self.od.entries:
            return self.od.entries[(index, subindex)]
        if any(i == index for i, _ in self.od.entries):
            raise Abort(NO_SUBINDEX)
        raise Abort(NO_OBJECT)

    def _download(self, index: int, subindex: int, raw: bytes, sized: bool) -> None:
        entry = self._entry(index, subindex)
        if entry.access in ("ro", "const"):
            raise Abort(READ_ONLY)
        if sized and len(raw) != entry.size:
            raise Abort(LENGTH)
        value = entry.decode(raw[:entry.size])
        if 0x1400 <= index < 0x1C00:
            value = self._pdo_write(index, subindex, value)
        else:
            self.check_write(index, subindex, value)
        entry.value = value
        self.written(index, subindex)

    def _pdo_write(self, index: int, subindex: int, value: int) -> int:
        """A PDO parameter written: the value stored, or `Abort` by the CiA 301 rules."""
        comm = index if index < 0x1600 or 0x1800 <= index < 0x1A00 else index - 0x200
        transmit = comm >= 0x1800
        valid = not self.od.get(comm, 1) & INVALID
        if index == comm and subindex == 1:
            if transmit and self.quirks.rtr == "refused" and not value & NO_RTR:
                raise Abort(VALUE_RANGE)
            if valid and not value & INVALID and (value ^ self.od.get(comm, 1)) & 0x7FF:
                raise Abort(DEVICE_STATE)          # the ID of an existing PDO does not change
            return value | NO_RTR if transmit and self.quirks.rtr == "held" else value
        if index != comm:                          # the map
            if valid:
                raise Abort(DEVICE_STATE)
            if subindex == 0:
                bits = 0
                for k in range(1, value + 1):
                    entry = self.od.get(index, k)
                    target = self.od.entries.get((entry >> 16, entry >> 8 & 0xFF))
                    if target is None or not target.mappable:
                        raise Abort(NOT_MAPPABLE)
                    bits += entry & 0xFF
                if bits > 64 or value > 8:
                    raise Abort(PDO_TOO_LONG)
            elif self.od.get(index, 0):
                raise Abort(DEVICE_STATE)
            else:
                target = self.od.entries.get((value >> 16, value >> 8 & 0xFF))
                if value and (target is None or not target.mappable or target.bits != value & 0xFF):
                    raise Abort(NOT_MAPPABLE)
        return value

    def check_write(self, index: int, subindex: int, value: int) -> None:
        """A profile object written by SDO: `Abort` to refuse it."""

    def written(self, index: int, subindex: int) -> None:
        """A profile object was written (by SDO or RPDO)."""

