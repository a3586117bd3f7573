"""Frame encoder of the HS-CAN contract: one :class:`Encoder` per sending node.

The encoder fills in the alive counter and the CRC of every frame and saturates out-of-range
physical values instead of raising. Messages made of Intel integer signals (all of the shipped
contract) are packed by a function generated per message (:mod:`dbc.fastcodec`); anything else
goes through cantools' ``Message.encode``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import can
from cantools.database.can import Database, Message, Signal

from .crc import CRC8_TABLE, CRC8_XOR_OUT, _crc_seed
from .database import e2e_signal_names, initial_raw, load_database
from .fastcodec import PackField, build_encoder, is_intel_integer
from .fastcodec import raw_limits as _raw_limits
from .scaling import _INF, _MISSING, _as_float, _phys

__all__ = ["Encoder"]

_ISFINITE = math.isfinite
_T = CRC8_TABLE
_XOR = CRC8_XOR_OUT


def _crc_bytes_1_to_7(seed: int, d: bytes) -> int:
    """Final frame CRC from the data-ID seed and bytes 1..7 of ``d`` (unrolled)."""
    t = _T
    return t[t[t[t[t[t[t[seed ^ d[1]] ^ d[2]] ^ d[3]] ^ d[4]] ^ d[5]] ^ d[6]] ^ d[7]] ^ _XOR


class _TxField:
    __slots__ = (
        "name", "shift", "mask", "scale", "offset", "minimum", "maximum",
        "raw_lo", "raw_hi", "initial_raw", "initial_phys", "choices", "is_float",
    )

    def __init__(self, sig: Signal, db: Database) -> None:
        self.name = sig.name
        self.shift = sig.start
        self.mask = (1 << sig.length) - 1
        self.scale = sig.scale
        self.offset = sig.offset
        self.is_float = sig.is_float
        self.choices = (
            {str(v): int(k) for k, v in sig.choices.items()} if sig.choices else {}
        )
        if sig.is_float:
            self.raw_lo = self.raw_hi = None
            self.minimum = -_INF if sig.minimum is None else sig.minimum
            self.maximum = _INF if sig.maximum is None else sig.maximum
            raw0 = initial_raw(sig, db)
            self.initial_raw = raw0
            self.initial_phys = min(max(_phys(sig, raw0), self.minimum), self.maximum)
            return
        self.raw_lo, self.raw_hi, _ = _raw_limits(sig)
        lims = sorted((_phys(sig, self.raw_lo), _phys(sig, self.raw_hi)))
        self.minimum = lims[0] if sig.minimum is None else max(sig.minimum, lims[0])
        self.maximum = lims[1] if sig.maximum is None else min(sig.maximum, lims[1])
        raw0 = int(round(initial_raw(sig, db)))
        self.initial_raw = min(max(raw0, self.raw_lo), self.raw_hi)
        self.initial_phys = _phys(sig, self.initial_raw)

    def pack_field(self, sig: Signal) -> PackField:
        """What the generated encoder needs of this (integer) signal."""
        return PackField(
            self.name, sig.start, sig.length, self.minimum, self.maximum, self.offset,
            self.scale, self.raw_lo, self.raw_hi, self.initial_raw, self,
        )


class _TxMessage:
    __slots__ = (
        "name", "message", "frame_id", "length", "fields", "fast_encode", "accepts",
        "fast", "crc_seed", "crc_name", "counter_name", "cycle_time_s", "counter",
    )

    def __init__(self, msg: Message, db: Database) -> None:
        self.name = msg.name
        self.message = msg
        self.frame_id = msg.frame_id
        self.length = msg.length
        self.crc_name, self.counter_name = e2e_signal_names(msg)
        e2e = {self.crc_name, self.counter_name}
        signals = [s for s in msg.signals if s.name not in e2e]
        self.fields = tuple(_TxField(s, db) for s in signals)
        self.accepts = frozenset(s.name for s in msg.signals)
        # Generated encoder for Intel integer signals; cantools for anything else.
        self.fast = is_intel_integer(msg)
        self.fast_encode = None
        self.crc_seed = None
        if self.crc_name is not None:
            if msg.is_extended_frame or self.length < 8:
                raise ValueError(f"{msg.name}: the CRC needs an 11-bit id and 8 bytes")
            self.crc_seed = _crc_seed(msg.frame_id)
        if self.fast:
            self.fast_encode = build_encoder(
                msg, [f.pack_field(s) for f, s in zip(self.fields, signals)],
                self.crc_seed, self.counter_name is not None, _MISSING, _as_float,
            )
        self.cycle_time_s = msg.cycle_time / 1000.0 if msg.cycle_time else 0.0
        #: alive counter of the next frame (the encoder's state: one _TxMessage per encoder)
        self.counter = 0


class Encoder:
    """Builds the frames of one sending node.

    ``Encoder(db=None)`` uses the shipped contract when ``db`` is None.  It
    keeps one alive counter per message (starting at 0, +1 modulo 16 on every
    :meth:`encode` of that message) and counts per message in
    :attr:`saturations` every signal value it had to replace:

    * physical values outside the DBC ``[minimum, maximum]`` are saturated to
      the limit;
    * NaN and +-inf are replaced by the signal's initial value;
    * signals not given take their initial value (``GenSigStartValue``, else
      the attribute default); this is not counted.

    Values are rounded to the raw grid the way cantools does (``round``, i.e.
    half to even).  Enumerations are passed as ints (a choice name string is
    accepted too).  The CRC and counter signals are always computed by the
    encoder; values given for them are ignored.  Unknown message or signal
    names raise ``KeyError`` and non-numeric values ``TypeError`` (programming
    errors); no numeric value ever raises.

    >>> enc = Encoder()
    >>> m = enc.encode("ABS_VehicleData", {"VehicleSpeed": 400.0}, timestamp_s=1.5)
    >>> (hex(m.arbitration_id), m.dlc, m.is_extended_id, m.timestamp)
    ('0x120', 8, False, 1.5)
    >>> enc.saturations["ABS_VehicleData"]
    1
    >>> load_database().decode_message(m.arbitration_id, m.data)["VehicleSpeed"]
    300.0
    >>> enc.cycle_time_s("ABS_VehicleData")
    0.01
    """

    def __init__(self, db: Database | None = None) -> None:
        self.db: Database = load_database() if db is None else db
        self._tx: dict[str, _TxMessage] = {
            m.name: _TxMessage(m, self.db) for m in self.db.messages
        }
        #: message name -> number of saturated / replaced signal values so far
        self.saturations: dict[str, int] = dict.fromkeys(self._tx, 0)
        #: (message, signal) -> number of saturated / replaced values so far
        self.saturated_signals: dict[tuple[str, str], int] = {}

    def _lookup(self, message: str) -> _TxMessage:
        try:
            return self._tx[message]
        except (KeyError, TypeError):
            raise KeyError(f"unknown message {message!r}") from None

    def cycle_time_s(self, message: str) -> float:
        """``GenMsgCycleTime`` of ``message`` in seconds (0.0 if none)."""
        return self._lookup(message).cycle_time_s

    def next_counter(self, message: str) -> int:
        """Alive counter value the next frame of ``message`` will carry."""
        return self._lookup(message).counter

    def encode(
        self, message: str, signals: Mapping[str, Any], timestamp_s: float
    ) -> can.Message:
        """Frame of ``message`` carrying the physical ``signals``."""
        try:
            tx = self._tx[message]
        except (KeyError, TypeError):
            raise KeyError(f"unknown message {message!r}") from None
        if not tx.accepts.issuperset(signals):
            unknown = sorted(set(signals) - tx.accepts)
            raise KeyError(f"{message}: unknown signal(s) {unknown}")

        if tx.fast:  # generated: values, counter, CRC, frame (dbc.fastcodec)
            return tx.fast_encode(signals.get, self, tx, timestamp_s)
        data, replaced = self._encode_with_cantools(tx, signals)
        if tx.counter_name is not None:
            counter = tx.counter
            tx.counter = (counter + 1) & 0x0F
            data[1] = (data[1] & 0xF0) | counter
        if tx.crc_seed is not None:
            data[0] = _crc_bytes_1_to_7(tx.crc_seed, data)
        if replaced:
            self.saturations[tx.name] += replaced
        return can.Message(
            timestamp=timestamp_s,
            arbitration_id=tx.frame_id,
            is_extended_id=False,
            dlc=tx.length,
            data=data,
        )

    def _encode_with_cantools(
        self, tx: _TxMessage, signals: Mapping[str, Any]
    ) -> tuple[bytearray, int]:
        """Payload of a message the generated packer does not handle; CRC and
        counter bits 0."""
        replaced = 0
        get = signals.get
        physical: dict[str, float] = {}
        for f in tx.fields:
            value = get(f.name, _MISSING)
            if value is _MISSING:
                physical[f.name] = f.initial_phys
                continue
            x = value if value.__class__ is float else _as_float(value, f)
            if not _ISFINITE(x):
                x = f.initial_phys
                replaced += 1
                self._note(tx.name, f.name)
            elif x < f.minimum or x > f.maximum:
                x = f.minimum if x < f.minimum else f.maximum
                replaced += 1
                self._note(tx.name, f.name)
            physical[f.name] = x
        for name in (tx.crc_name, tx.counter_name):
            if name is not None:
                physical[name] = 0
        data = bytearray(tx.message.encode(physical, scaling=True, padding=False, strict=False))
        return data, replaced

    def _note(self, message: str, signal: str) -> None:
        key = (message, signal)
        self.saturated_signals[key] = self.saturated_signals.get(key, 0) + 1
