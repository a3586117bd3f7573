"""Frame codec of the HS-CAN contract: one :class:`Encoder` per sending node,
one :class:`Receiver` per receiving node.

The encoder fills in the alive counter and the CRC of every frame and
saturates out-of-range physical values instead of raising.  The receiver
checks every frame (data frame, known id, DLC, CRC, alive counter, value
ranges), keeps the last good values of each message it consumes and reports
timeouts; it never raises on bus input.

Messages made of Intel integer signals (all of the shipped contract) are
packed and unpacked by functions generated per message from the signal table
(:mod:`dbc.fastcodec`), bit-exact with cantools and several times faster;
anything else (Motorola or float signals, multiplexing) goes through
cantools' ``Message.encode`` / ``Message.decode``.

This module is the codec's import path; the parts live in :mod:`dbc.encoder`
(:class:`Encoder`), :mod:`dbc.receiver` (:class:`Receiver`), :mod:`dbc.reception`
(error kinds, E2E parameters, :class:`MessageStatus`) and :mod:`dbc.scaling`
(raw <-> physical helpers of both).

>>> enc = Encoder()
>>> rx = Receiver(messages=["GSM_Lever"])
>>> frame = enc.encode("GSM_Lever", {"LeverPosition": 3}, timestamp_s=0.0)
>>> rx.feed(frame, now_s=0.0)
'GSM_Lever'
>>> rx.get("GSM_Lever", "LeverPosition", now_s=0.005)
3
>>> rx.feed(frame, now_s=0.01) is None          # same counter again: frozen
True
>>> rx.errors["counter_repeat"]
1
>>> rx.get("GSM_Lever", "LeverPosition", now_s=0.030)   # 3 cycles: still valid
3
>>> rx.value("GSM_Lever", now_s=0.031) is None          # more than 3 cycles: timed out
True
>>> rx.status("GSM_Lever", now_s=0.031).timeouts
1
"""

from .database import load_database  # noqa: F401 - importable from here too (bench/frame_floor.py)
from .encoder import Encoder
from .receiver import Receiver
from .reception import (
    E2E_ERROR_KINDS,
    E2E_MAX_ERRORS,
    E2E_RECOVERY_FRAMES,
    E2E_WINDOW_FRAMES,
    ERROR_KINDS,
    TIMEOUT_TOLERANCE_S,
    MessageStatus,
)

__all__ = [
    "ERROR_KINDS",
    "E2E_ERROR_KINDS",
    "E2E_WINDOW_FRAMES",
    "E2E_MAX_ERRORS",
    "E2E_RECOVERY_FRAMES",
    "TIMEOUT_TOLERANCE_S",
    "Encoder",
    "Receiver",
    "MessageStatus",
]
