"""CRC-8 with the SAE J1850 polynomial 0x1D, as in AUTOSAR E2E profiles 1 and 11.

End-to-end protection follows AUTOSAR E2E profile 11 with DataIDMode BOTH (as implemented in the
AUTOSAR E2E library, e.g. Elektrobit's E2E_P11): effective start value 0x00 and final XOR 0x00 (the
library passes 0xFF to Crc_CalculateCRC8, which XORs it away, and XORs the result with 0xFF again),
computed over the 16-bit data ID (low byte, then high byte, never transmitted) followed by every payload
byte except the CRC byte, in order.
"""

from __future__ import annotations

from collections.abc import Iterable

CRC8_POLY = 0x1D


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC_TABLE = _crc_table()


def crc8(data: Iterable[int], crc: int = 0x00) -> int:
    """CRC-8, polynomial 0x1D, no reflection, final XOR 0x00; `crc` continues a running CRC."""
    table = _CRC_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc
