"""A CANopen SDO client that runs frame by frame: expedited upload and download (≤ 4 bytes), no blocking.

One `SdoRequest` is one transfer on one node's SDO channel: `frame()` is the request (COB-ID 0x600 + node),
`answer(data)` classifies the server's reply (0x580 + node). The command specifiers are python canopen's
(`canopen.sdo.constants`); the values are encoded and decoded with the EDS's data types
(`canopen.objectdictionary.ODVariable`). The caller sends the request from its tick and feeds the reply back
from its receive path, and keeps the deadline itself.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from canopen.objectdictionary import ODVariable
from canopen.sdo.constants import (
    EXPEDITED,
    REQUEST_DOWNLOAD,
    REQUEST_UPLOAD,
    RESPONSE_ABORTED,
    RESPONSE_DOWNLOAD,
    RESPONSE_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
)

from cranegw.protocol.canopen.objects import abort_text

_ABORT = struct.Struct("<BHBL")
_SIGNED = (0x02, 0x03, 0x04, 0x15)        # INTEGER8, 16, 32, 64


class SdoFailure(Exception):
    """The transfer failed; `abort_code` is the server's abort code (None: a reply that is no valid answer)."""

    def __init__(self, message: str, abort_code: int | None = None):
        super().__init__(message)
        self.abort_code = abort_code


@dataclass
class SdoRequest:
    """Read (`value` None) or write one object of one node."""

    variable: ODVariable
    value: int | None = None

    @property
    def index(self) -> int:
        return self.variable.index

    @property
    def subindex(self) -> int:
        return self.variable.subindex

    @property
    def writing(self) -> bool:
        return self.value is not None

    def describe(self) -> str:
        what = f"0x{self.index:04X}:{self.subindex:02X} ({self.variable.name})"
        if not self.writing:
            return f"read {what}"
        # PDO COB-IDs and mapping entries are bit fields: shown in hex, as the EDS and the manuals write them
        shown = f"0x{self.value:08X}" if 0x1400 <= self.index < 0x1C00 and self.subindex > 0 and self.value > 255 \
            else str(self.value)
        return f"write {what} = {shown}"

    def frame(self) -> bytes:
        """The 8-byte request."""
        request = bytearray(8)
        if self.writing:
            data = self.variable.encode_raw(self.value)
            if len(data) > 4:
                raise ValueError(f"0x{self.index:04X}:{self.subindex:02X}: {len(data)} bytes need a segmented SDO")
            command = REQUEST_DOWNLOAD | EXPEDITED | SIZE_SPECIFIED | (4 - len(data)) << 2
            request[4:4 + len(data)] = data
        else:
            command = REQUEST_UPLOAD
        SDO_STRUCT.pack_into(request, 0, command, self.index, self.subindex)
        return bytes(request)

    def answers(self, data: bytes) -> bool:
        """The reply names this request's object (an abort too). One that names another answers an earlier
        request on the channel, of a boot begun again, and is no answer to this one."""
        return len(data) >= 4 and SDO_STRUCT.unpack_from(data)[1:] == (self.index, self.subindex)

    def answer(self, data: bytes) -> int | None:
        """The value read (None for a write) from the server's reply; raises `SdoFailure`."""
        if len(data) < 8:
            raise SdoFailure(f"SDO reply of {len(data)} bytes (8 expected)")
        command, index, subindex = SDO_STRUCT.unpack_from(data)
        if command == RESPONSE_ABORTED:
            _, _, _, code = _ABORT.unpack_from(data)
            raise SdoFailure(f"SDO abort 0x{code:08X} ({abort_text(code)})", code)
        if (index, subindex) != (self.index, self.subindex):
            raise SdoFailure(f"SDO reply for 0x{index:04X}:{subindex:02X}, not for the request")
        if self.writing:
            if command != RESPONSE_DOWNLOAD:
                raise SdoFailure(f"SDO reply command 0x{command:02X} to a download")
            return None
        if command & 0xE0 != RESPONSE_UPLOAD or not command & EXPEDITED:
            raise SdoFailure(f"SDO reply command 0x{command:02X}: not an expedited upload (segmented transfers "
                             "are not used for the objects the gateway reads)")
        size = 4 - (command >> 2 & 0x3) if command & SIZE_SPECIFIED else 4
        expected = len(self.variable) // 8
        if size < expected:
            raise SdoFailure(f"SDO reply of {size} bytes, the EDS says {expected}")
        value = self.variable.decode_raw(bytes(data[4:4 + expected]))
        # CiA 301 lets a server pad an expedited upload to 4 bytes (or not indicate its size): the bytes beyond
        # the object's width must then be padding, zero or the sign's extension, or the value does not fit
        padding = bytes(data[4 + expected:4 + size])
        fill = b"\xff" if self.variable.data_type in _SIGNED and value < 0 else b"\x00"
        if padding.strip(fill):
            raise SdoFailure(f"SDO reply of {size} bytes 0x{bytes(data[4:4 + size])[::-1].hex().upper()}: beyond the "
                             f"{expected} bytes of the EDS's data type (not padding)")
        return value
