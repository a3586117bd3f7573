"""One message on the monitored bus (:class:`MessageState`): its frame rate and age, alive-counter
and checksum checks, timeout, and decoded signals as text."""
from __future__ import annotations

import math
import re
from collections import deque
from typing import Any

import can

RATE_WINDOW_S = 1.0


RECENT_ERROR_S = 1.0


UNKNOWN_CYCLE_TIMEOUT_S = 1.0


_COUNTER_RE = re.compile(r"(_Counter|_No_Cnt|_Cnt|^COUNTER)$", re.IGNORECASE)


_CHECKSUM_RE = re.compile(r"(_CRC|_No_Cs|_Cs|CHECKSUM|_Chksum)$", re.IGNORECASE)


def _decimals(scale: float, offset: float) -> int | None:
    """Decimal places for a signal's display (the decoder's rule, at most 6 places here)."""
    from hil.logs.signal_table import _decimals as decimals_for
    return decimals_for(scale, offset, max_places=6)


class _Sig:
    __slots__ = ("name", "unit", "choices", "decimals")

    def __init__(self, s) -> None:
        self.name = s.name
        self.unit = s.unit or ""
        self.choices = {int(k): str(v) for k, v in s.choices.items()} if s.choices else None
        self.decimals = None if s.is_float else _decimals(s.scale, s.offset)

    def text(self, v: Any) -> str:
        if v is None:
            return "-"
        if self.choices is not None:
            try:
                name = self.choices.get(int(v))
            except (TypeError, ValueError):
                name = None
            if name is not None:
                return name
        if isinstance(v, float):
            if not math.isfinite(v):
                return str(v)
            if self.decimals is not None:
                return f"{v:.{self.decimals}f}"
            return f"{v:.4g}"
        return str(v)


class MessageState:
    """What the monitor knows of one DBC message."""

    def __init__(self, msg, db, timeout_cycles: float) -> None:
        from dbc.database import e2e_signal_names
        from dbc.fastcodec import build_decoder, is_intel_integer
        self.message = msg
        self.name = msg.name
        self.frame_id = msg.frame_id
        self.extended = bool(msg.is_extended_frame)
        self.length = msg.length
        self.cycle_s = msg.cycle_time / 1000.0 if msg.cycle_time else None
        self.timeout_cycles = timeout_cycles
        self.signals = [_Sig(s) for s in msg.signals]
        self._fast = build_decoder(msg) if is_intel_integer(msg) and not self.extended else None
        # checksum
        self.crc_kind: str | None = None        # "crc8" verified, "unknown" present, None absent
        self.crc_signal: str | None = None
        algo = None
        dbc_attrs = getattr(getattr(db, "dbc", None), "attributes", None) or {}
        if "ChecksumAlgorithm" in dbc_attrs:
            algo = dbc_attrs["ChecksumAlgorithm"].value
        try:
            crc_name, _ = e2e_signal_names(msg)
        except ValueError:
            crc_name = None
        if crc_name is not None and algo == "CRC8_SAE_J1850" and not self.extended and msg.length >= 8:
            self.crc_kind, self.crc_signal = "crc8", crc_name
        else:
            for s in msg.signals:
                if _CHECKSUM_RE.search(s.name):
                    self.crc_kind, self.crc_signal = "unknown", s.name
                    break
        # alive counter
        self.counter_signal: str | None = None
        self.counter_mod = 0
        for s in msg.signals:
            if _COUNTER_RE.search(s.name) and not s.is_float and s.scale == 1 and s.offset == 0:
                self.counter_signal, self.counter_mod = s.name, 1 << s.length
                break
        self.reset()

    def reset(self) -> None:
        self.frames = 0
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.values: dict[str, Any] = {}
        self.times: deque[float] = deque()
        self.intervals: deque[float] = deque(maxlen=16)
        self.crc_errors = 0
        self.counter_repeats = 0
        self.counter_jumps = 0
        self.bad_frames = 0                 # wrong DLC or undecodable
        self.range_errors = 0
        self.last_crc_error_t = -math.inf
        self.last_counter_error_t = -math.inf
        self.last_bad_t = -math.inf
        self.last_counter: int | None = None
        self.timeouts = 0
        self._timed_out = False

    # ---- feeding ------------------------------------------------------------------------------
    def feed(self, frame: can.Message, t: float) -> None:
        data = bytes(frame.data)
        if len(data) != self.length:
            self.bad_frames += 1
            self.last_bad_t = t
            return
        values = self._fast(data) if self._fast is not None else None
        if values is None:
            if self._fast is not None:
                self.range_errors += 1
            try:
                values = self.message.decode(data, decode_choices=False, scaling=True)
            except Exception:                   # noqa: BLE001 - a monitor never raises on bus input
                self.bad_frames += 1
                self.last_bad_t = t
                return
        if self.crc_kind == "crc8":
            from dbc.crc import frame_crc
            if frame_crc(self.frame_id, data) != data[0]:
                self.crc_errors += 1
                self.last_crc_error_t = t
        if self.counter_signal is not None:
            c = int(values.get(self.counter_signal, 0))
            last = self.last_counter
            if last is not None:
                if c == last:
                    self.counter_repeats += 1
                    self.last_counter_error_t = t
                elif c != (last + 1) % self.counter_mod:
                    self.counter_jumps += 1
                    self.last_counter_error_t = t
            self.last_counter = c
        if self.last_t is not None and t > self.last_t:
            self.intervals.append(t - self.last_t)
        if self.first_t is None:
            self.first_t = t
        self.last_t = t
        self.frames += 1
        self.times.append(t)
        self.values = values
        self._timed_out = False

    # ---- reading ------------------------------------------------------------------------------
    @property
    def observed_cycle_s(self) -> float | None:
        if len(self.intervals) < 3:
            return None
        iv = sorted(self.intervals)
        return iv[len(iv) // 2]

    @property
    def timeout_s(self) -> float:
        cyc = self.cycle_s or self.observed_cycle_s
        return self.timeout_cycles * cyc if cyc else UNKNOWN_CYCLE_TIMEOUT_S

    def age_s(self, now: float) -> float | None:
        return None if self.last_t is None else max(0.0, now - self.last_t)

    def rate_hz(self, now: float, window: float = RATE_WINDOW_S) -> float:
        """Frames per second over the last ``window`` seconds (shorter while the monitor is young)."""
        ts = self.times
        while ts and ts[0] < now - RATE_WINDOW_S:
            ts.popleft()
        return len(ts) / window

    def timed_out(self, now: float) -> bool:
        if self.last_t is None:
            return False
        out = now - self.last_t > self.timeout_s + 1e-9
        if out and not self._timed_out:
            self.timeouts += 1
        self._timed_out = out
        return out

    def status(self, now: float) -> str:
        """NO DATA, TIMEOUT, CRC ERR, CNT ERR, BAD FRAME or OK."""
        if self.last_t is None:
            return "BAD FRAME" if self.bad_frames else "NO DATA"
        if self.timed_out(now):
            return "TIMEOUT"
        if now - self.last_crc_error_t <= RECENT_ERROR_S:
            return "CRC ERR"
        if now - self.last_counter_error_t <= RECENT_ERROR_S:
            return "CNT ERR"
        if now - self.last_bad_t <= RECENT_ERROR_S:
            return "BAD FRAME"
        return "OK"

    def crc_text(self) -> str:
        if self.crc_kind is None:
            return "-"
        if self.crc_kind == "unknown":
            return "?"
        if self.frames == 0 and self.crc_errors == 0:
            return ""
        return f"ERR {self.crc_errors}" if self.crc_errors else "ok"

    def counter_text(self) -> str:
        if self.counter_signal is None:
            return "-"
        if self.frames == 0:
            return ""
        parts = []
        if self.counter_repeats:
            parts.append(f"rep {self.counter_repeats}")
        if self.counter_jumps:
            parts.append(f"jmp {self.counter_jumps}")
        return " ".join(parts) if parts else "ok"

    def signal_texts(self) -> list[tuple[str, str, str]]:
        """``(name, value, unit)`` of every signal but the checksum and counter."""
        out = []
        for s in self.signals:
            if s.name in (self.crc_signal, self.counter_signal):
                continue
            out.append((s.name, s.text(self.values.get(s.name)) if self.values else "-", s.unit))
        return out

    def value_text(self, signal_name: str) -> str | None:
        for s in self.signals:
            if s.name == signal_name:
                return s.text(self.values.get(signal_name)) if self.values else None
        return None
