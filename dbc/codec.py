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

from __future__ import annotations

import math
import sys
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import can
from cantools.database.can import Database, Message, Signal

from .crc import CRC8_TABLE, CRC8_XOR_OUT, _crc_seed
from .database import e2e_signal_names, initial_raw, load_database
from .fastcodec import PackField, build_decoder, build_encoder, is_intel_integer
from .fastcodec import raw_limits as _raw_limits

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

#: Every kind of rejected frame counted in :attr:`Receiver.errors`.
ERROR_KINDS: tuple[str, ...] = (
    "unknown_id",
    "wrong_dlc",
    "checksum",
    "counter_repeat",
    "counter_jump",
    "out_of_range",
    "malformed",
    "not_data_frame",
)

#: Rejections that count against a message's E2E state: the frame came, but its protection
#: (CRC, alive counter, length) says it cannot be trusted. Out-of-range values are a content
#: check, not E2E, and malformed input is not a frame of the message at all.
E2E_ERROR_KINDS: tuple[str, ...] = ("wrong_dlc", "checksum", "counter_repeat", "counter_jump")
#: rejections that leave the frame's counter unread: the next good frame jumps over it, and that
#: jump (rejected, as the contract says) is not counted as a second E2E error of the same fault
_COUNTER_UNREAD = frozenset(("wrong_dlc", "checksum", "malformed"))

#: E2E state machine (AUTOSAR E2E_SM style), per consumed message, over its own frames.
#: The window: the results of the last 10 frames (100 ms at the 10 ms cycle of the control
#: messages: the time the TCM's fault reactions are specified over).
E2E_WINDOW_FRAMES = 10
#: More than 2 E2E errors in the window make the message INVALID (no value, like a timeout). Two
#: isolated bad frames are tolerated: the 3-cycle timeout rides through two losses anyway and a
#: healthy bus gives practically none (CAN's own CRC catches line noise), so a 3rd within 100 ms
#: is a broken sender or gateway. A skipping or frozen counter, on every frame, is caught at its
#: 3rd bad frame (20 ms), before the timeout, and is no longer let through one frame in four as a
#: "sender restart" after each timeout.
E2E_MAX_ERRORS = 2
#: An INVALID message is valid again after this many good frames in a row (one clean window:
#: 100 ms at 10 ms, 1 s for the 100 ms ECM_EngineTemp); any E2E error restarts the count, so a
#: sender that alternates good and bad frames stays invalid.
E2E_RECOVERY_FRAMES = 10

#: A message is timed out when its age exceeds ``timeout_cycles * cycle time``
#: by more than this (absorbs float rounding of ``now_s - last_rx_s``).
TIMEOUT_TOLERANCE_S = 1e-9

_MISSING = object()
_INF = math.inf
_FLOAT_MAX = sys.float_info.max
_ISFINITE = math.isfinite
_T = CRC8_TABLE
_XOR = CRC8_XOR_OUT


def _crc_bytes_1_to_7(seed: int, d: bytes) -> int:
    """Final frame CRC from the data-ID seed and bytes 1..7 of ``d`` (unrolled)."""
    t = _T
    return t[t[t[t[t[t[t[seed ^ d[1]] ^ d[2]] ^ d[3]] ^ d[4]] ^ d[5]] ^ d[6]] ^ d[7]] ^ _XOR


def _phys(sig: Signal, raw: float) -> float:
    return raw * sig.scale + sig.offset


# --------------------------------------------------------------------------
# Encoder
# --------------------------------------------------------------------------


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


def _as_float(value: Any, field: _TxField) -> float:
    if isinstance(value, str):
        try:
            return float(field.choices[value])
        except KeyError:
            raise ValueError(
                f"{field.name}: {value!r} is not one of its choices {sorted(field.choices)}"
            ) from None
    inner = getattr(value, "value", _MISSING)  # cantools NamedSignalValue
    if inner is not _MISSING and not isinstance(value, (int, float)):
        value = inner
    try:
        return float(value)
    except OverflowError:  # a finite int beyond float range: saturates
        return _FLOAT_MAX if value > 0 else -_FLOAT_MAX
    except (TypeError, ValueError):
        raise TypeError(
            f"{field.name}: value {value!r} of type {type(value).__name__} is not a number"
        ) from None


# --------------------------------------------------------------------------
# Receiver
# --------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class MessageStatus:
    """Reception state of one consumed message at the time it was asked for."""

    name: str
    #: time of the last accepted frame, None if none ever was
    last_rx_s: float | None
    #: ``now_s - last_rx_s``; ``inf`` if never received
    age_s: float
    #: frames accepted
    accepted: int
    #: frames rejected for a repeated (frozen) or jumping alive counter
    counter_errors: int
    checksum_errors: int
    dlc_errors: int
    range_errors: int
    malformed: int
    #: no valid value right now (never received, older than the timeout, or E2E-invalid)
    timed_out: bool
    #: valid -> timed-out transitions seen so far
    timeouts: int
    #: too many E2E errors in the window: no value until the recovery frames came
    e2e_invalid: bool = False
    #: transitions into the E2E-invalid state so far
    e2e_invalidations: int = 0

    @property
    def errors_total(self) -> int:
        """All frames of this message rejected so far."""
        return (
            self.counter_errors + self.checksum_errors + self.dlc_errors
            + self.range_errors + self.malformed
        )


class _RxMessage:
    __slots__ = (
        "name", "message", "frame_id", "length", "crc_seed", "has_counter",
        "decode", "range_checks", "signal_names", "cycle_time_s", "timeout_s", "limit_s",
        "values", "last_rx_s", "last_counter", "valid", "accepted", "timeouts",
        "errors", "e2e_hist", "e2e_invalid", "e2e_ok_run", "e2e_invalidations", "e2e_unread",
    )

    def __init__(self, msg: Message, timeout_cycles: float) -> None:
        self.name = msg.name
        self.message = msg
        self.frame_id = msg.frame_id
        self.length = msg.length
        crc_name, counter_name = e2e_signal_names(msg)
        self.crc_seed = None
        if crc_name is not None:
            if msg.length < 8:
                raise ValueError(f"{msg.name}: the CRC needs 8 bytes")
            self.crc_seed = _crc_seed(msg.frame_id)
        self.has_counter = counter_name is not None
        checks = []
        for sig in msg.signals:
            if sig.is_float:
                lo = -_INF if sig.minimum is None else sig.minimum
                hi = _INF if sig.maximum is None else sig.maximum
                checks.append((sig.name, lo, hi))
                continue
            raw_lo, raw_hi, wider = _raw_limits(sig)
            if wider:  # only those signals can carry an out-of-range value
                lo, hi = sorted((_phys(sig, raw_lo), _phys(sig, raw_hi)))
                tol = 1e-6 * abs(sig.scale)
                checks.append((sig.name, lo - tol, hi + tol))
        self.range_checks = tuple(checks)
        # Generated decoder for Intel integer signals (it does the range checks
        # on the raw values); cantools and range_checks for anything else.
        self.decode = build_decoder(msg) if is_intel_integer(msg) else None
        self.signal_names = frozenset(s.name for s in msg.signals)
        self.cycle_time_s = msg.cycle_time / 1000.0 if msg.cycle_time else 0.0
        self.timeout_s = timeout_cycles * self.cycle_time_s if self.cycle_time_s else _INF
        self.limit_s = self.timeout_s + TIMEOUT_TOLERANCE_S
        self.values: dict[str, float] | None = None
        self.last_rx_s: float | None = None
        self.last_counter: int | None = None
        self.valid = False
        self.accepted = 0
        self.timeouts = 0
        self.errors = dict.fromkeys(ERROR_KINDS, 0)
        self.e2e_hist = 0  # bit i set: the (i+1)-th last frame was an E2E error
        self.e2e_invalid = False
        self.e2e_ok_run = 0  # good frames in a row while invalid
        self.e2e_invalidations = 0
        self.e2e_unread = False  # the last frame was rejected before its counter was read

    def age_out(self, now_s: float) -> None:
        if self.valid and now_s - self.last_rx_s > self.limit_s:
            self.valid = False
            self.timeouts += 1


class Receiver:
    """Checks and stores the frames one receiving node consumes.

    ``messages`` names the messages this node consumes (default: all of the
    database); frames of the database's other messages are counted in
    :attr:`ignored` and otherwise ignored.  A message times out when no frame
    was accepted for more than ``timeout_cycles`` cycle times (strictly more,
    with a tolerance of :data:`TIMEOUT_TOLERANCE_S`).  ``now_s`` must not go
    backwards.

    :meth:`feed` classifies every frame as accepted, ignored, or rejected with
    exactly one kind of :data:`ERROR_KINDS`, checked in this order:

    1. ``not_data_frame``: remote, error, extended-id or CAN FD frame;
    2. ``unknown_id``: id not in the database (a known id the node does not
       consume is *ignored*, not an error);
    3. ``wrong_dlc``: DLC or data length not 8 (also ``data`` None);
    4. ``checksum``: byte 0 is not the CRC-8 SAE J1850 of data ID + bytes 1..7;
    5. ``counter_repeat`` / ``counter_jump``: the alive counter is compared
       with the last counter of a checksum-valid frame of the message (whether
       that frame was accepted or not): a repeat (frozen counter) is always
       rejected; any step other than +1 is rejected but resynchronises, so the
       next +1 is accepted.  While the message has no valid value (never
       received, or timed out) a jump is accepted (sender restart) -- but a
       repeat is not, so a frozen sender stays timed out, and neither is a
       jump while the message is E2E-invalid (below);
    6. ``malformed``: cantools could not decode the frame, or the input was
       not a usable ``can.Message`` at all (or ``now_s`` not a finite number);
    7. ``out_of_range``: a decoded physical value lies outside the signal's
       DBC ``[minimum, maximum]``; the whole frame is rejected.

    Counts add up: ``accepted + errors_total + ignored == frames_fed``.

    E2E state per message (AUTOSAR E2E state machine style): the results of
    its last ``e2e_window`` frames are kept; a rejection of a kind in
    :data:`E2E_ERROR_KINDS` is an error (a counter jump right after a frame
    rejected for its length or CRC is that frame's doing: not counted
    again). More than ``e2e_max_errors`` errors
    in the window make the message *E2E-invalid*: it has no value (as if timed
    out) until ``e2e_recovery_frames`` frames in a row passed every check.
    Those frames count as accepted (their values are kept, so the newest is
    there at recovery) but :meth:`feed` returns None for them and
    :meth:`value` stays None. Defaults :data:`E2E_WINDOW_FRAMES`,
    :data:`E2E_MAX_ERRORS`, :data:`E2E_RECOVERY_FRAMES` (reasons there).
    """

    def __init__(
        self,
        db: Database | None = None,
        messages: Iterable[str] | None = None,
        timeout_cycles: int = 3,
        e2e_window: int = E2E_WINDOW_FRAMES,
        e2e_max_errors: int = E2E_MAX_ERRORS,
        e2e_recovery_frames: int = E2E_RECOVERY_FRAMES,
    ) -> None:
        self.db: Database = load_database() if db is None else db
        if not timeout_cycles > 0:
            raise ValueError(f"timeout_cycles must be > 0, got {timeout_cycles!r}")
        if not (isinstance(e2e_window, int) and 1 <= e2e_window <= 64):
            raise ValueError(f"e2e_window must be an int in 1..64 frames, got {e2e_window!r}")
        if not (isinstance(e2e_max_errors, int) and 0 <= e2e_max_errors < e2e_window):
            raise ValueError(f"e2e_max_errors must be an int in 0..e2e_window-1, got {e2e_max_errors!r}")
        if not (isinstance(e2e_recovery_frames, int) and e2e_recovery_frames >= 1):
            raise ValueError(f"e2e_recovery_frames must be an int >= 1, got {e2e_recovery_frames!r}")
        self.timeout_cycles = timeout_cycles
        self.e2e_window = e2e_window
        self.e2e_max_errors = e2e_max_errors
        self.e2e_recovery_frames = e2e_recovery_frames
        self._e2e_mask = (1 << e2e_window) - 1
        if messages is None:
            names = [m.name for m in self.db.messages]
        elif isinstance(messages, str):
            raise TypeError("messages must be an iterable of message names, not a str")
        else:
            names = list(dict.fromkeys(messages))
        by_name = {}
        for name in names:
            try:
                msg = self.db.get_message_by_name(name)
            except KeyError:
                raise KeyError(f"unknown message {name!r}") from None
            if msg.is_extended_frame:
                raise ValueError(f"{name}: only 11-bit identifiers are supported")
            by_name[name] = _RxMessage(msg, timeout_cycles)
        self._by_name: dict[str, _RxMessage] = by_name
        self._by_id: dict[int, _RxMessage] = {rx.frame_id: rx for rx in by_name.values()}
        self._ignored_ids = frozenset(
            m.frame_id for m in self.db.messages
            if not m.is_extended_frame and m.frame_id not in self._by_id
        )
        #: names of the consumed messages, in the order given
        self.messages: tuple[str, ...] = tuple(by_name)
        #: error kind -> number of frames rejected for it (all kinds present)
        self.errors: dict[str, int] = dict.fromkeys(ERROR_KINDS, 0)
        #: frames accepted, of all consumed messages
        self.accepted = 0
        #: frames of known messages this node does not consume
        self.ignored = 0
        #: every call of :meth:`feed`
        self.frames_fed = 0

    # -- bus side -----------------------------------------------------------

    def feed(self, msg: can.Message, now_s: float) -> str | None:
        """Check one received frame; the accepted message's name when its value
        is usable now, else None (rejected, ignored, or accepted while the
        message is still E2E-invalid).

        Never raises, whatever ``msg`` is.  The checks run in the order the
        class documents; the first that fails names the error kind.
        """
        self.frames_fed += 1
        try:
            if not _ISFINITE(now_s):
                return self._reject("malformed", None)
            if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
                return self._reject("not_data_frame", None)
            rx = self._by_id.get(msg.arbitration_id)
            if rx is None:
                if msg.arbitration_id in self._ignored_ids:
                    self.ignored += 1
                    return None
                return self._reject("unknown_id", None)
            if rx.valid and now_s - rx.last_rx_s > rx.limit_s:
                rx.valid = False
                rx.timeouts += 1

            data = msg.data
            if data is None:
                return self._reject("wrong_dlc", rx)
            if data.__class__ is not bytearray and data.__class__ is not bytes:
                try:
                    data = bytes(data)
                except Exception:  # noqa: BLE001
                    return self._reject("malformed", rx)
            if msg.dlc != rx.length or len(data) != rx.length:
                return self._reject("wrong_dlc", rx)

            seed = rx.crc_seed
            if seed is not None:
                t = _T  # _crc_bytes_1_to_7, inlined
                crc = t[t[t[t[t[t[t[seed ^ data[1]] ^ data[2]] ^ data[3]] ^ data[4]]
                                ^ data[5]] ^ data[6]] ^ data[7]] ^ _XOR
                if crc != data[0]:
                    return self._reject("checksum", rx)

            if rx.has_counter:
                counter = data[1] & 0x0F
                last = rx.last_counter
                rx.last_counter = counter
                if last is not None:
                    delta = (counter - last) & 0x0F
                    if delta == 0:
                        return self._reject("counter_repeat", rx)
                    if delta != 1 and (rx.valid or rx.e2e_invalid):
                        return self._reject("counter_jump", rx)

            decode = rx.decode
            if decode is not None:  # generated: decodes and checks the raw ranges
                values = decode(data)
                if values is None:
                    return self._reject("out_of_range", rx)
            else:
                try:
                    values = rx.message.decode(data, decode_choices=False, scaling=True)
                except Exception:  # noqa: BLE001
                    return self._reject("malformed", rx)
                for name, lo, hi in rx.range_checks:
                    if not lo <= values[name] <= hi:
                        return self._reject("out_of_range", rx)
        except Exception:  # noqa: BLE001 - feed must never raise on bus input
            return self._reject("malformed", None)

        rx.values = values
        rx.last_rx_s = now_s
        rx.accepted += 1
        self.accepted += 1
        rx.e2e_unread = False
        if rx.e2e_invalid:
            rx.e2e_ok_run += 1
            if rx.e2e_ok_run < self.e2e_recovery_frames:
                return None  # good, but the message is not trusted again yet
            rx.e2e_invalid = False
            rx.e2e_hist = 0
        elif rx.e2e_hist:
            rx.e2e_hist = (rx.e2e_hist << 1) & self._e2e_mask
        rx.valid = True
        return rx.name

    def _reject(self, kind: str, rx: _RxMessage | None) -> None:
        self.errors[kind] += 1
        if rx is not None:
            rx.errors[kind] += 1
            if kind in E2E_ERROR_KINDS:
                self._e2e_error(rx, kind)
            rx.e2e_unread = kind in _COUNTER_UNREAD
        return None

    def _e2e_error(self, rx: _RxMessage, kind: str) -> None:
        if rx.e2e_invalid:
            rx.e2e_ok_run = 0
            return
        if kind == "counter_jump" and rx.e2e_unread:
            # the jump over a frame rejected unread: one fault, counted once (a slot, no error)
            rx.e2e_hist = (rx.e2e_hist << 1) & self._e2e_mask
            return
        rx.e2e_hist = ((rx.e2e_hist << 1) | 1) & self._e2e_mask
        if rx.e2e_hist.bit_count() > self.e2e_max_errors:
            rx.e2e_invalid = True
            rx.e2e_ok_run = 0
            rx.e2e_invalidations += 1
            rx.valid = False

    # -- application side ---------------------------------------------------

    def _rx(self, message: str) -> _RxMessage:
        try:
            return self._by_name[message]
        except (KeyError, TypeError):
            raise KeyError(f"message {message!r} is not consumed by this receiver") from None

    def last_rx(self, message: str) -> float | None:
        """Receive time of the last accepted frame of ``message``, None if none was (the age of
        its values is ``now_s - last_rx``: a receiver can compensate it)."""
        return self._rx(message).last_rx_s

    def value(self, message: str, now_s: float) -> dict[str, float] | None:
        """Copy of the last accepted values of ``message`` (all its signals,
        CRC and counter included), or None if never received or timed out."""
        rx = self._rx(message)
        rx.age_out(now_s)
        return dict(rx.values) if rx.valid else None

    def get(self, message: str, signal: str, now_s: float, default: Any = None) -> Any:
        """Last accepted value of one signal, or ``default`` if the message was
        never received or has timed out.  Unknown names raise ``KeyError``."""
        rx = self._rx(message)
        if signal not in rx.signal_names:
            raise KeyError(f"{message} has no signal {signal!r}")
        rx.age_out(now_s)
        return rx.values[signal] if rx.valid else default

    def status(self, message: str, now_s: float) -> MessageStatus:
        """Reception state of ``message`` at ``now_s``."""
        rx = self._rx(message)
        rx.age_out(now_s)
        e = rx.errors
        return MessageStatus(
            name=rx.name,
            last_rx_s=rx.last_rx_s,
            age_s=_INF if rx.last_rx_s is None else now_s - rx.last_rx_s,
            accepted=rx.accepted,
            counter_errors=e["counter_repeat"] + e["counter_jump"],
            checksum_errors=e["checksum"],
            dlc_errors=e["wrong_dlc"],
            range_errors=e["out_of_range"],
            malformed=e["malformed"],
            timed_out=not rx.valid,
            timeouts=rx.timeouts,
            e2e_invalid=rx.e2e_invalid,
            e2e_invalidations=rx.e2e_invalidations,
        )

    def statuses(self, now_s: float) -> dict[str, MessageStatus]:
        """:meth:`status` of every consumed message, by name."""
        return {name: self.status(name, now_s) for name in self._by_name}

    def timeout_s(self, message: str) -> float:
        """Timeout of ``message``: ``timeout_cycles`` cycle times (inf if none)."""
        return self._rx(message).timeout_s

    def cycle_time_s(self, message: str) -> float:
        """``GenMsgCycleTime`` of a consumed message in seconds."""
        return self._rx(message).cycle_time_s

    @property
    def errors_total(self) -> int:
        """All frames rejected so far (sum of :attr:`errors`)."""
        return sum(self.errors.values())
