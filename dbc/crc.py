"""CRC-8 SAE J1850 as used by every frame of the HS-CAN contract.

Parameters (CRC catalogue name ``CRC-8/SAE-J1850``): width 8, polynomial 0x1D,
initial value 0xFF, final XOR 0xFF, input and output not reflected, check
value 0x4B for ``b"123456789"``.

The frame checksum in byte 0 covers the *data ID* -- the 11-bit CAN
identifier as two bytes, low byte first -- followed by bytes 1..7 of the frame.

>>> hex(crc8_sae_j1850(b"123456789"))
'0x4b'
>>> data = bytes([0x00, 0x05, 0, 0, 0, 0, 0, 0])
>>> frame_crc(0x100, data) == crc8_sae_j1850(bytes([0x00, 0x01]) + data[1:])
True
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "CRC8_POLY",
    "CRC8_INIT",
    "CRC8_XOR_OUT",
    "CRC8_TABLE",
    "crc8_sae_j1850",
    "data_id_bytes",
    "frame_crc",
    "with_alive_counter",
]

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOR_OUT = 0xFF


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            if crc & 0x80:
                crc = ((crc << 1) ^ CRC8_POLY) & 0xFF
            else:
                crc = (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: Byte-wise lookup table of the (non-reflected) polynomial 0x1D.
CRC8_TABLE: tuple[int, ...] = _make_table()


def _crc8_update(crc: int, data: Iterable[int]) -> int:
    """Feed ``data`` into a running (not yet final-XORed) CRC register."""
    table = CRC8_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 of ``data`` (any bytes-like object or iterable of 0..255).

    >>> crc8_sae_j1850(b"")
    0
    >>> crc8_sae_j1850(b"123456789")
    75
    """
    return _crc8_update(CRC8_INIT, data) ^ CRC8_XOR_OUT


def data_id_bytes(frame_id: int) -> bytes:
    """The data ID that prefixes the checksummed bytes: 11-bit id, low byte first.

    >>> data_id_bytes(0x1A0).hex()
    'a001'
    """
    if not 0 <= frame_id <= 0x7FF:
        raise ValueError(f"frame id {frame_id!r} is not an 11-bit CAN identifier")
    return bytes((frame_id & 0xFF, frame_id >> 8))


def _crc_seed(frame_id: int) -> int:
    """CRC register after the data ID, before any payload byte (precomputable)."""
    return _crc8_update(CRC8_INIT, data_id_bytes(frame_id))


def frame_crc(frame_id: int, data: bytes) -> int:
    """Checksum that belongs in byte 0 of a frame with id ``frame_id``.

    Computed over the data ID followed by ``data[1:8]``; byte 0 (the CRC
    itself) and anything beyond byte 7 are not covered.

    >>> frame = bytearray(8)
    >>> frame[0] = frame_crc(0x80, frame)
    >>> frame_crc(0x80, frame) == frame[0]
    True
    """
    return _crc8_update(_crc_seed(frame_id), bytes(data[1:8])) ^ CRC8_XOR_OUT


def with_alive_counter(frame_id: int, data: bytes, counter: int) -> bytearray:
    """An 8-byte payload with its alive counter (bits 8..11) set to ``counter`` and the CRC in
    byte 0 recomputed: the frame a healthy sender would have made with that counter.

    >>> d = with_alive_counter(0x100, bytes(8), 5)
    >>> d[1] & 0x0F, d[0] == frame_crc(0x100, d)
    (5, True)
    """
    out = bytearray(data)
    out[1] = (out[1] & 0xF0) | (counter & 0x0F)
    out[0] = frame_crc(frame_id, out)
    return out
