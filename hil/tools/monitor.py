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

import os
import select
import signal
import sys
import time
from typing import Callable

import can

from hil.tools.monitor_view import render, sparkline
from hil.tools.monitor_state import BusMonitor, MessageState, frame_bits, load_dbcs

__all__ = ["BusMonitor", "MessageState", "render", "sparkline", "load_dbcs",
           "frame_bits"]

# --------------------------------------------------------------------------
# DBCs
# --------------------------------------------------------------------------

# --------------------------------------------------------------------------
# the model
# --------------------------------------------------------------------------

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
