"""What ``dct-hil monitor`` knows of the whole bus (:class:`BusMonitor`): a
:class:`~hil.tools.monitor_message.MessageState` per message of the DBCs, the gears and sparklines,
the bus load and frame rates, the frames with unknown ids; and the DBCs it decodes with."""
from __future__ import annotations

import math
from collections import Counter, deque
from typing import Any, Sequence

import can

from hil.tools.monitor_message import RATE_WINDOW_S, MessageState

DEFAULT_BITRATE = 500_000


SPARK_DT_S = 0.1


SPARK_LEN = 120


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
