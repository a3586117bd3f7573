"""The HS-CAN contract of the DCT HIL rig: the shipped DBC and the code that speaks it.

``dct_hscan.dbc`` (package data) is the contract between the plant, the TCM and the rig (500
kbit/s, 11-bit identifiers, classic 8-byte frames, Intel byte order, a CRC-8 SAE J1850 in byte 0
and a 4-bit alive counter in bits 8..11 of every frame); this room imports nothing of ours (not
plant, tcm or hil: they all build on it). Its modules: ``database`` loads the DBC (cached) and
answers small queries on it; ``crc`` is the frame checksum; ``enums`` the value tables as
IntEnums; ``encoder`` the :class:`Encoder`, one per sending node (counters, CRC, saturation);
``receiver`` the :class:`Receiver`, one per receiving node (checks, last good values, E2E state,
timeouts); ``reception`` the error kinds, E2E parameters and :class:`MessageStatus` it reports
in; ``scaling`` the raw <-> physical helpers of both; ``fastcodec`` the packers and unpackers
generated per message; ``codec`` re-exports the encoder and receiver side.

>>> from dbc import Encoder, Receiver
>>> rx = Receiver(messages=messages_received_by("TCM"))
>>> rx.feed(Encoder().encode("ECM_EngineData", {"EngineSpeed": 812.3}, 0.0), 0.0)
'ECM_EngineData'
>>> rx.get("ECM_EngineData", "EngineSpeed", now_s=0.01)
812.25
"""

from .codec import (
    E2E_ERROR_KINDS,
    E2E_MAX_ERRORS,
    E2E_RECOVERY_FRAMES,
    E2E_WINDOW_FRAMES,
    ERROR_KINDS,
    TIMEOUT_TOLERANCE_S,
    Encoder,
    MessageStatus,
    Receiver,
)
from .crc import crc8_sae_j1850, data_id_bytes, frame_crc, with_alive_counter
from .database import (
    DBC_FILE,
    VIRTUAL_TIME_MESSAGES,
    cycle_time_s,
    e2e_signal_names,
    load_database,
    messages_received_by,
    messages_sent_by,
)

__all__ = [
    "DBC_FILE",
    "E2E_ERROR_KINDS",
    "E2E_MAX_ERRORS",
    "E2E_RECOVERY_FRAMES",
    "E2E_WINDOW_FRAMES",
    "ERROR_KINDS",
    "TIMEOUT_TOLERANCE_S",
    "Encoder",
    "MessageStatus",
    "Receiver",
    "crc8_sae_j1850",
    "cycle_time_s",
    "data_id_bytes",
    "e2e_signal_names",
    "frame_crc",
    "load_database",
    "messages_received_by",
    "with_alive_counter",
    "messages_sent_by",
    "VIRTUAL_TIME_MESSAGES",
]
