"""What ``dct-hil monitor`` knows of the bus: per message its rate, age, alive counter, checksum and
timeout state and decoded signals (:class:`MessageState`), and the whole bus (:class:`BusMonitor`):
gears, sparklines, bus load, unknown ids."""
from __future__ import annotations

import math
import re
from collections import Counter, deque
from typing import Any, Sequence

import can

DEFAULT_BITRATE = 500_000


RATE_WINDOW_S = 1.0


RECENT_ERROR_S = 1.0


UNKNOWN_CYCLE_TIMEOUT_S = 1.0


SPARK_DT_S = 0.1


SPARK_LEN = 120


_COUNTER_RE = re.compile(r"(_Counter|_No_Cnt|_Cnt|^COUNTER)$", re.IGNORECASE)


_CHECKSUM_RE = re.compile(r"(_CRC|_No_Cs|_Cs|CHECKSUM|_Chksum)$", re.IGNORECASE)


#: what the transmission panel shows: label -> candidate (message, signal), first found wins
GEAR_SIGNALS: dict[str, tuple[tuple[str, str], ...]] = {
    "gear": (("TCM_Status", "CurrentGear"), ("TransData_2_CG1", "GearPos_D_Actl")),
    "target": (("TCM_Status", "TargetGear"), ("TransGearData", "GearPos_D_Trg")),
    "phase": (("TCM_Status", "ShiftPhase"), ("TransGearData", "TrnShifActv_B_Actl")),
    "type": (("TCM_Status", "ShiftType"),),
    "mode": (("TCM_Status", "DriveMode"),),
    "lever": (("GSM_Lever", "LeverPosition"), ("TransGearData", "GearLvrPos_D_Actl")),
}


#: sparklines: label -> candidate signals (message, signal)
SPARK_SIGNALS: dict[str, tuple[tuple[str, str], ...]] = {
    "engine": (("ECM_EngineData", "EngineSpeed"), ("EngVehicleSpThrottle_CG1", "EngAout_N_Actl")),
    "vehicle": (("ABS_VehicleData", "VehicleSpeed"), ("EngVehicleSpThrottle_CG1", "Veh_V_ActlEng")),
    "input 1": (("HIL_ShaftSpeeds", "InputShaft1Speed"),),
    "input 2": (("HIL_ShaftSpeeds", "InputShaft2Speed"),),
    "output": (("HIL_ShaftSpeeds", "OutputShaftSpeed"),),
}


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Nominal bits of a classic data frame on the wire (stuff bits not counted)."""
    return (67 if extended else 47) + 8 * min(dlc, 8)


def load_dbcs(names: Sequence[str] | None) -> list[Any]:
    """cantools databases for ``--dbc`` values (``dct``, ``ford`` or file paths); [dct] if none."""
    from hil.logs.decode import load_dbc
    from hil.logs.io import LogError
    out = []
    for name in names or ["dct"]:
        if name == "dct":
            out.append(load_dbc(None))
        elif name == "ford":
            try:
                from plant.ford import load_ford_database
                out.append(load_ford_database())
            except ImportError as e:
                raise LogError(f"--dbc ford: {e}") from None
        else:
            out.append(load_dbc(name))
    return out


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


class BusMonitor:
    """The monitor's model: feed it frames with their time, ask it for rates and states.

    >>> from dbc import Encoder
    >>> mon = BusMonitor()
    >>> enc = Encoder()
    >>> for k in range(10):
    ...     mon.feed(enc.encode("ECM_EngineData", {"EngineSpeed": 812.0}, 0.0), k * 0.01)
    >>> st = mon.by_name["ECM_EngineData"]
    >>> st.status(0.095), st.value_text("EngineSpeed"), st.counter_text(), st.crc_text()
    ('OK', '812.00', 'ok', 'ok')
    >>> st.status(0.2)
    'TIMEOUT'
    >>> mon.feed(can.Message(arbitration_id=0x7DF, data=b"12345678", is_extended_id=False), 0.2)
    >>> mon.unknown_frames, dict(mon.unknown_ids)
    (1, {'0x7DF': 1})
    """

    def __init__(self, dbs: Sequence[Any] | None = None, *, bitrate: int | None = None,
                 timeout_cycles: float = 3.0) -> None:
        if dbs is None:
            from dbc import load_database
            dbs = [load_database()]
        self.dbs = list(dbs)
        self.timeout_cycles = timeout_cycles
        self.bitrate = int(bitrate or _dbc_bitrate(self.dbs) or DEFAULT_BITRATE)
        self.by_key: dict[tuple[int, bool], MessageState] = {}
        self.by_name: dict[str, MessageState] = {}
        for db in self.dbs:
            for m in db.messages:
                key = (m.frame_id, bool(m.is_extended_frame))
                if key in self.by_key or m.name in self.by_name:
                    continue
                st = MessageState(m, db, timeout_cycles)
                self.by_key[key] = st
                self.by_name[m.name] = st
        self.frames = 0
        self.unknown_frames = 0
        self.unknown_ids: Counter[str] = Counter()
        self.non_data_frames = 0
        self.first_t: float | None = None
        self._bits: deque[tuple[float, int]] = deque()
        self._bits_sum = 0
        self._unknown_times: deque[float] = deque()
        #: label -> the (message, signal) candidates the DBCs have; the first one seen is shown
        self.spark_candidates = {k: c for k, c in ((k, self._present(v)) for k, v in SPARK_SIGNALS.items()) if c}
        self.gear_candidates = {k: c for k, c in ((k, self._present(v)) for k, v in GEAR_SIGNALS.items()) if c}
        #: (message, signal) -> the last spark_len values, sampled every SPARK_DT_S
        self.spark_len = SPARK_LEN
        self.spark: dict[tuple[str, str], deque[float]] = {}
        self._spark_t: dict[tuple[str, str], float] = {}
        self._spark_by_msg: dict[str, list[tuple[str, str]]] = {}
        for cands in self.spark_candidates.values():
            for key in cands:
                self.spark[key] = deque(maxlen=self.spark_len)
                self._spark_t[key] = -math.inf
                self._spark_by_msg.setdefault(key[0], []).append(key)

    def _present(self, candidates) -> list[tuple[str, str]]:
        out = []
        for msg_name, sig in candidates:
            st = self.by_name.get(msg_name)
            if st is not None and any(s.name == sig for s in st.signals):
                out.append((msg_name, sig))
        return out

    def _pick(self, cands: list[tuple[str, str]]) -> tuple[str, str]:
        for key in cands:
            if self.by_name[key[0]].frames:
                return key
        return cands[0]

    def spark_source(self, label: str) -> tuple[str, str] | None:
        """The (message, signal) the sparkline ``label`` shows: the first candidate seen on the bus."""
        cands = self.spark_candidates.get(label)
        return self._pick(cands) if cands else None

    def gear_source(self, label: str) -> tuple[str, str] | None:
        cands = self.gear_candidates.get(label)
        return self._pick(cands) if cands else None

    def feed(self, frame: can.Message, t: float) -> None:
        self.frames += 1
        if self.first_t is None:
            self.first_t = t
        bits = frame_bits(frame.dlc, frame.is_extended_id)
        self._bits.append((t, bits))
        self._bits_sum += bits
        if frame.is_error_frame or frame.is_remote_frame:
            self.non_data_frames += 1
            return
        st = self.by_key.get((frame.arbitration_id, bool(frame.is_extended_id)))
        if st is None:
            self.unknown_frames += 1
            width = 8 if frame.is_extended_id else 3
            self.unknown_ids[f"0x{frame.arbitration_id:0{width}X}"] += 1
            self._unknown_times.append(t)
            return
        st.feed(frame, t)
        for key in self._spark_by_msg.get(st.name, ()):
            if t - self._spark_t[key] >= SPARK_DT_S and st.values:
                v = st.values.get(key[1])
                if isinstance(v, (int, float)):
                    self.spark[key].append(float(v))
                    self._spark_t[key] = t

    def window_s(self, now: float) -> float:
        """The span the rates and the bus load are taken over now [s]."""
        if self.first_t is None:
            return RATE_WINDOW_S
        return min(RATE_WINDOW_S, max(now - self.first_t, 1e-3))

    def bus_load(self, now: float) -> float:
        """Fraction of the bitrate used over the last second (nominal frame bits)."""
        b = self._bits
        while b and b[0][0] < now - RATE_WINDOW_S:
            self._bits_sum -= b.popleft()[1]
        return self._bits_sum / (self.bitrate * self.window_s(now))

    def frame_rate(self, now: float) -> float:
        self.bus_load(now)
        return len(self._bits) / self.window_s(now)

    def unknown_rate(self, now: float) -> float:
        u = self._unknown_times
        while u and u[0] < now - RATE_WINDOW_S:
            u.popleft()
        return len(u) / self.window_s(now)

    def errors(self) -> dict[str, int]:
        sts = self.by_name.values()
        return {"crc": sum(s.crc_errors for s in sts),
                "counter": sum(s.counter_repeats + s.counter_jumps for s in sts),
                "bad": sum(s.bad_frames for s in sts)}

    def gear_text(self, label: str, now: float) -> tuple[str, str]:
        """``(value, status)`` of a transmission-panel item."""
        src = self.gear_source(label)
        if src is None:
            return "n/a", "NO DATA"
        st = self.by_name[src[0]]
        return st.value_text(src[1]) or "-", st.status(now)


def _dbc_bitrate(dbs) -> int | None:
    for db in dbs:
        attrs = getattr(getattr(db, "dbc", None), "attributes", None) or {}
        if "Baudrate" in attrs:
            try:
                return int(attrs["Baudrate"].value)
            except (TypeError, ValueError):
                pass
    return None
