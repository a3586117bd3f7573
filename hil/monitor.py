"""``dct-hil monitor``: a live terminal view of a CAN bus, decoded with a DBC.

    dct-hil monitor --interface virtual --channel dct [--dbc FILE.dbc ...] [--bitrate 500000]
    dct-hil monitor --interface socketcan --channel vcan0 --dbc ford --dbc dct

Every message of the DBC(s) is a row: id, frame rate, age of the last frame, alive-counter and
checksum state, status (OK, TIMEOUT, CRC ERR, CNT ERR, BAD FRAME, never seen) and its decoded
signals with their units (enumerations by name). Above it: current / target gear, shift phase,
lever and mode (from TCM_Status, or TransData_2_CG1 / TransGearData on a Ford bus), sparklines of
engine speed, vehicle speed and the shaft speeds, the bus load and the frame rates, and the frames
whose id no DBC knows (counted per id). It works on any bus python-can opens; keys: ``q`` quits
(exit 0, the terminal restored), ``f`` pauses / resumes an in-process feed.

Checks, per message:

* checksum: verified when the DBC's ``ChecksumAlgorithm`` is ``CRC8_SAE_J1850`` and the message
  has our ``*_CRC`` in byte 0 (``dbc.frame_crc``); a checksum-like signal the monitor cannot
  verify (``*_No_Cs``, ``CHECKSUM``) shows ``?``; none: ``-``;
* alive counter: a signal named ``*_Counter``, ``*_No_Cnt``/``*_Cnt`` or ``COUNTER`` must advance
  by one modulo its range on every frame (``rep`` repeated, ``jmp`` skipped values counted);
* timeout: no frame for more than ``--timeout-cycles`` (3) cycle times; the cycle time comes from
  ``GenMsgCycleTime``, else from the observed frame interval, else a timeout of 1 s.

Bus load is the nominal frame length (47 + 8 x DLC bits for an 11-bit id, 67 + 8 x DLC for a
29-bit id, stuff bits not counted) over the last second, against ``--bitrate`` (default: the
bus's, else the DBC's ``Baudrate``, else 500 kbit/s).

``--dbc`` takes a file, ``dct`` (the shipped dct_hscan.dbc, the default) or ``ford`` (opendbc's
ford_cgea1_2_ptcan_2011.dbc, the optional ``ford`` extra); give it more than once to decode with
several (the first one that knows an id wins).
"""
from __future__ import annotations

import argparse
import math
import os
import re
import select
import signal
import sys
import time
from collections import Counter, deque
from typing import Any, Callable, Sequence

import can

from .monitor_view import render, sparkline

__all__ = ["BusMonitor", "MessageState", "render", "sparkline", "load_dbcs", "add_subparser", "cmd_monitor",
           "frame_bits"]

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


# --------------------------------------------------------------------------
# DBCs
# --------------------------------------------------------------------------

def load_dbcs(names: Sequence[str] | None) -> list[Any]:
    """cantools databases for ``--dbc`` values (``dct``, ``ford`` or file paths); [dct] if none."""
    from .decode import load_dbc
    from .logs import LogError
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
    from .decode import _decimals as decimals_for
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


# --------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------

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


# --------------------------------------------------------------------------
# the terminal application
# --------------------------------------------------------------------------

class _Keys:
    """Single keys from a terminal stdin (cbreak mode, restored on exit); nothing otherwise."""

    def __init__(self, stream=None) -> None:
        self.stream = sys.stdin if stream is None else stream
        self.fd: int | None = None
        self._saved = None

    def __enter__(self) -> "_Keys":
        try:
            fd = self.stream.fileno()
        except (AttributeError, OSError, ValueError):
            return self
        if not os.isatty(fd):
            return self
        import termios
        import tty
        self._saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        self.fd = fd
        return self

    def read(self) -> str:
        if self.fd is None:
            return ""
        out = ""
        while True:
            r, _, _ = select.select([self.fd], [], [], 0)
            if not r:
                return out
            try:
                chunk = os.read(self.fd, 64)
            except OSError:
                return out
            if not chunk:
                return out
            out += chunk.decode("utf-8", "replace")

    def __exit__(self, *exc) -> None:
        if self.fd is not None and self._saved is not None:
            import termios
            try:
                termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            except termios.error:
                pass
        self.fd = None


class _Terminate(Exception):
    pass


def _frame_time(msg: can.Message, wall: float) -> float:
    """The frame's own timestamp when it is wall-clock time (within 2 s), else its arrival."""
    ts = msg.timestamp
    return ts if ts and abs(ts - wall) < 2.0 else wall


def run_monitor(bus: can.BusABC, mon: BusMonitor, *, refresh_hz: float = 5.0, duration_s: float | None = None,
                title: str = "", feeder=None, console=None, clock: Callable[[], float] = time.time) -> int:
    """Show ``mon`` fed from ``bus`` until ``q`` (0), ``duration_s`` (0), Ctrl-C (130) or SIGTERM (143)."""
    from rich.console import Console
    from rich.live import Live

    console = console or Console()
    interactive = console.is_terminal
    period = 1.0 / max(refresh_hz, 0.5)
    t_start = clock()

    def on_term(signum, frame):          # SIGTERM: leave through the finally blocks
        raise _Terminate()

    old_term = signal.signal(signal.SIGTERM, on_term) if _main_thread() else None
    code = 0
    live = None
    try:
        with _Keys() as keys:
            if interactive:
                live = Live(console=console, screen=True, auto_refresh=False, transient=False,
                            redirect_stdout=False, redirect_stderr=False)
                live.start()
            next_draw = clock()
            while True:
                now = clock()
                if duration_s is not None and now - t_start >= duration_s:
                    break
                k = keys.read()
                if "q" in k or "Q" in k:
                    break
                if feeder is not None and ("f" in k or "F" in k):
                    feeder.toggle()
                if now >= next_draw:
                    if live is not None:
                        w, h = console.size
                        live.update(render(mon, now, w, h, title, _feed_text(feeder)), refresh=True)
                    next_draw = now + period
                # read the bus until the next redraw (short waits: keys stay responsive)
                deadline = min(next_draw, clock() + 0.05)
                while True:
                    wait = deadline - clock()
                    if wait <= 0:
                        break
                    try:
                        msg = bus.recv(timeout=wait)
                    except (can.CanError, OSError, ValueError):
                        continue
                    if msg is None:
                        break
                    wall = clock()
                    mon.feed(msg, _frame_time(msg, wall))
    except KeyboardInterrupt:
        code = 130
    except _Terminate:
        code = 143
    finally:
        if live is not None:
            live.stop()
        if old_term is not None:
            signal.signal(signal.SIGTERM, old_term)
    if not interactive:                  # a pipe or a file: the last screen once, as text
        w = console.size.width if console.size else 160
        console.print(render(mon, clock(), w, 10_000, title, _feed_text(feeder)))
    return code


def _main_thread() -> bool:
    import threading
    return threading.current_thread() is threading.main_thread()


def _feed_text(feeder) -> str:
    return "" if feeder is None else feeder.describe()


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------

HELP = "live terminal view of a CAN bus decoded with the DBC (signals, ages, counters, CRC, timeouts, load)"
DESCRIPTION = __doc__.split("\n", 1)[1].strip()


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("monitor", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--interface", help="python-can interface (virtual, socketcan, udp_multicast, ...)")
    p.add_argument("--channel", help="python-can channel (vcan0, can0, a virtual channel name, ...)")
    p.add_argument("--bitrate", type=int, help="bit rate for the bus load (default: the bus's, the DBC's, 500000)")
    p.add_argument("--allow-network", action="store_true", help="udp_multicast: allow a group routed off this machine")
    p.add_argument("--dbc", action="append", metavar="FILE|dct|ford",
                   help="DBC to decode with (repeatable; default dct, the shipped dct_hscan.dbc)")
    p.add_argument("--refresh", type=float, default=5.0, metavar="HZ", help="screen updates per second (default 5)")
    p.add_argument("--timeout-cycles", type=float, default=3.0, metavar="N",
                   help="a message times out after N cycle times without a frame (default 3)")
    p.add_argument("--duration", type=float, metavar="S", help="quit after S seconds (exit 0)")
    # an in-process feeder (the virtual bus is per process): the lockstep plant + TCM on the channel
    p.add_argument("--feed-scenario", metavar="SCENARIO", help=argparse.SUPPRESS)
    p.add_argument("--feed-profile", choices=("dct", "ford"), default="dct", help=argparse.SUPPRESS)
    p.add_argument("--feed-speed", type=float, default=1.0, help=argparse.SUPPRESS)
    p.add_argument("--feed-duration", type=float, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_monitor)
    return p


def cmd_monitor(args) -> int:
    from .buses import BusError, NodeBus, bus_settings, describe
    from .cli import UsageError
    from .logs import LogError
    try:
        import rich  # noqa: F401 - the screen
    except ImportError:
        raise UsageError("the monitor needs the package rich (pip install 'dct-hil[monitor]')") from None
    if not (args.refresh > 0 and math.isfinite(args.refresh)):
        raise UsageError(f"--refresh {args.refresh}: must be a positive number")
    if not (args.timeout_cycles > 0 and math.isfinite(args.timeout_cycles)):
        raise UsageError(f"--timeout-cycles {args.timeout_cycles}: must be a positive number")
    try:
        dbs = load_dbcs(args.dbc)
    except LogError as e:
        raise UsageError(str(e)) from None
    try:
        cfg = bus_settings(args.interface, args.channel, args.bitrate, allow_network=args.allow_network)
    except BusError as e:
        raise UsageError(str(e)) from None
    feeder = None
    if args.feed_scenario:
        if cfg.get("interface") != "virtual":
            raise UsageError("--feed-scenario feeds python-can's in-process virtual bus: use --interface virtual")
        from .monitor_feed import Feeder
        from .scenario import load_scenario
        feeder = Feeder(load_scenario(args.feed_scenario), str(cfg["channel"]), profile=args.feed_profile,
                        speed=args.feed_speed, duration_s=args.feed_duration)
    try:
        node = NodeBus(cfg, "monitor")
    except BusError as e:
        raise UsageError(str(e)) from None
    bitrate = args.bitrate or cfg.get("bitrate")
    mon = BusMonitor(dbs, bitrate=bitrate, timeout_cycles=args.timeout_cycles)
    try:
        if feeder is not None:
            feeder.start()
        return run_monitor(node.bus, mon, refresh_hz=args.refresh, duration_s=args.duration,
                           title=describe(cfg), feeder=feeder)
    finally:
        if feeder is not None:
            feeder.stop()
        node.shutdown()
