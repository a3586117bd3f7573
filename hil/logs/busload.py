"""The bus-load estimate: bits on the wire of one classic CAN frame, stuffing included (worst
case), and of a received message.

>>> bits = frame_bits(8)            # 11-bit id, 8 data bytes, worst-case stuffing
>>> bits
135
>>> frame_bits(0), frame_bits(8, extended=True)
(55, 160)
"""
from __future__ import annotations

import can

#: bit rate of the HS-CAN contract (``BA_ "Baudrate"`` of the DBC)
DEFAULT_BITRATE = 500_000


def frame_bits(n_bytes: int, extended: bool = False, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one classic CAN data frame with ``n_bytes`` data bytes.

    SOF, arbitration, control, data, CRC and delimiters, ACK, EOF and the 3-bit
    intermission; plus the stuff bits of the stuffed part (SOF to the end of the CRC):
    at most one per 4 bits after the first (worst case, the usual bus-load estimate).
    11-bit: 47 + 8n fixed bits, 34 + 8n of them stuffed; 29-bit: 67 + 8n, 54 + 8n.
    """
    n = max(0, min(int(n_bytes), 8))
    fixed, stuffed = (67, 54) if extended else (47, 34)
    bits = fixed + 8 * n
    if worst_case_stuffing:
        bits += (stuffed + 8 * n - 1) // 4
    return bits


def message_bits(msg: can.Message) -> int:
    """:func:`frame_bits` of a received message (error frames count 0, CAN FD roughly)."""
    if msg.is_error_frame:
        return 0
    n = 0 if msg.is_remote_frame else len(msg.data)
    if msg.is_fd:   # arbitration at nominal rate, data counted as if at nominal rate too
        return frame_bits(8, msg.is_extended_id) + 8 * max(0, n - 8)
    return frame_bits(n, msg.is_extended_id)
