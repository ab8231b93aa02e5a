"""An object dictionary of a slave: its entries, their values, and the EDS file (CiA 306) that describes it."""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

BOOLEAN, INTEGER8, INTEGER16, INTEGER32, UNSIGNED8, UNSIGNED16, UNSIGNED32 = 0x1, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7
FORMATS = {BOOLEAN: "<?", INTEGER8: "<b", INTEGER16: "<h", INTEGER32: "<i", UNSIGNED8: "<B", UNSIGNED16: "<H",
           UNSIGNED32: "<I"}


@dataclass
class Entry:
    """One sub-index: its type, access ("ro", "rw", "const", "wo"), default and value. `node_relative`: the
    default is written `$NODEID+…` in the EDS (a COB-ID), and the value is that plus the node ID."""

    index: int
    subindex: int
    name: str
    data_type: int
    access: str = "rw"
    default: int = 0
    mappable: bool = False
    node_relative: bool = False
    value: int = 0

    @property
    def size(self) -> int:
        return struct.calcsize(FORMATS[self.data_type])

    @property
    def bits(self) -> int:
        return 8 * self.size

    def encode(self, value: int | None = None) -> bytes:
        return struct.pack(FORMATS[self.data_type], self.value if value is None else value)

    def decode(self, data: bytes) -> int:
        return struct.unpack(FORMATS[self.data_type], data)[0]


@dataclass
class Dictionary:
    """The entries of one device, by (index, subindex), with names of the objects that have sub-indices."""

    node_id: int
    entries: dict[tuple[int, int], Entry] = field(default_factory=dict)
    records: dict[int, str] = field(default_factory=dict)

    def var(self, index: int, name: str, data_type: int, access: str = "rw", default: int = 0,
            mappable: bool = False) -> None:
        self.entries[(index, 0)] = Entry(index, 0, name, data_type, access, default, mappable)

    def record(self, index: int, name: str, subs: list[tuple[str, int, str, int]], mappable: bool = False,
               node_relative: tuple[int, ...] = (), sub0_access: str = "ro") -> None:
        """A record: sub-index 0 is the number of sub-indices (or, on a PDO map, of mapped objects), then the
        subs as (name, data type, access, default)."""
        self.records[index] = name
        self.entries[(index, 0)] = Entry(index, 0, "Highest sub-index supported", UNSIGNED8, sub0_access, len(subs))
        for k, (sub_name, data_type, access, default) in enumerate(subs, 1):
            self.entries[(index, k)] = Entry(index, k, sub_name, data_type, access, default, mappable,
                                             k in node_relative)

    def reset(self, lo: int = 0x0000, hi: int = 0xFFFF) -> None:
        """Every value of the indices lo … hi back to its default (NMT reset communication: 0x1000–0x1FFF)."""
        for entry in self.entries.values():
            if lo <= entry.index <= hi:
                entry.value = entry.default + (self.node_id if entry.node_relative else 0)

    def get(self, index: int, subindex: int = 0) -> int:
        return self.entries[(index, subindex)].value

    def set(self, index: int, subindex: int, value: int) -> None:
        self.entries[(index, subindex)].value = value

    def eds(self, device: str, vendor: str, product: str, rx: int, tx: int) -> str:
        """The EDS file (CiA 306) of this dictionary."""
        lines = ["[FileInfo]", f"FileName={product}.eds", "FileVersion=1", "FileRevision=0", "EDSVersion=4.0",
                 f"Description={device}", "CreatedBy=devtools.canopen_slaves", "", "[DeviceInfo]",
                 f"VendorName={vendor}", "VendorNumber=0x00000999", f"ProductName={product}",
                 "ProductNumber=0x00000001", "RevisionNumber=0x00010000", "BaudRate_125=1", "BaudRate_250=1",
                 "BaudRate_500=1", "BaudRate_1000=1", "SimpleBootUpSlave=1", "SimpleBootUpMaster=0",
                 "Granularity=8", "DynamicChannelsSupported=0", "GroupMessaging=0", f"NrOfRXPDO={rx}",
                 f"NrOfTXPDO={tx}", "LSS_Supported=0", ""]
        indices = sorted({index for index, _ in self.entries})
        mandatory = [i for i in indices if i in (0x1000, 0x1001, 0x1018)]
        optional = [i for i in indices if i not in mandatory]
        lines += ["[MandatoryObjects]", f"SupportedObjects={len(mandatory)}"]
        lines += [f"{k}=0x{i:04X}" for k, i in enumerate(mandatory, 1)]
        lines += ["", "[OptionalObjects]", f"SupportedObjects={len(optional)}"]
        lines += [f"{k}=0x{i:04X}" for k, i in enumerate(optional, 1)]
        lines += ["", "[ManufacturerObjects]", "SupportedObjects=0", ""]
        for index in indices:
            if index in self.records:
                subs = sorted(s for i, s in self.entries if i == index)
                lines += [f"[{index:04X}]", f"ParameterName={self.records[index]}", "ObjectType=0x9",
                          f"SubNumber={len(subs)}", ""]
                for sub in subs:
                    lines += [f"[{index:04X}sub{sub:X}]", *self._entry_lines(self.entries[(index, sub)]), ""]
            else:
                lines += [f"[{index:04X}]", *self._entry_lines(self.entries[(index, 0)]), ""]
        return "\n".join(lines)

    @staticmethod
    def _entry_lines(entry: Entry) -> list[str]:
        default = f"$NODEID+0x{entry.default:X}" if entry.node_relative else \
            (f"0x{entry.default:X}" if entry.default >= 0 else str(entry.default))
        return [f"ParameterName={entry.name}", "ObjectType=0x7", f"DataType=0x{entry.data_type:04X}",
                f"AccessType={entry.access}", f"DefaultValue={default}", f"PDOMapping={int(entry.mappable)}"]
