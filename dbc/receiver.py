"""Frame receiver of the HS-CAN contract: one :class:`Receiver` per receiving node.

The receiver checks every frame (data frame, known id, DLC, CRC, alive counter, value ranges),
keeps the last good values of each message it consumes, keeps each message's E2E state and
reports timeouts; it never raises on bus input. Intel integer messages are decoded (and their
raw values range-checked) by a function generated per message (:mod:`dbc.fastcodec`); anything
else goes through cantools' ``Message.decode``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

import can
from cantools.database.can import Database, Message

from .crc import CRC8_TABLE, CRC8_XOR_OUT, _crc_seed
from .database import e2e_signal_names, load_database
from .fastcodec import build_decoder, is_intel_integer
from .fastcodec import raw_limits as _raw_limits
from .reception import (
    E2E_ERROR_KINDS,
    E2E_MAX_ERRORS,
    E2E_RECOVERY_FRAMES,
    E2E_WINDOW_FRAMES,
    ERROR_KINDS,
    TIMEOUT_TOLERANCE_S,
    MessageStatus,
    _COUNTER_UNREAD,
)
from .scaling import _INF, _phys

__all__ = ["Receiver"]

_ISFINITE = math.isfinite
_T = CRC8_TABLE
_XOR = CRC8_XOR_OUT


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
                t = _T  # dbc.encoder._crc_bytes_1_to_7, inlined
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
