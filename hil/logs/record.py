"""``dct-hil record``: write what a python-can bus carries into a log file.

    dct-hil record --interface socketcan --channel can0 -o drive.blf --duration 60
    dct-hil record -o drive.log          # interface/channel from python-can's config

The writer comes from the suffix (``.log`` candump -L, ``.asc``, ``.blf``, ...: python-can's
``can.Logger``), fed by a ``can.Notifier``.  While recording, one stderr line, rewritten
about twice a second, shows the frame count, the frame rate and the bus load (bits per
frame of classic CAN with worst-case bit stuffing, at ``--bitrate``, default 500 kbit/s).
Recording stops after ``--duration`` seconds, on Ctrl-C (SIGINT) or SIGTERM; the file is
always closed so that it is complete and readable, and it holds the frames the kernel had
received before the stop (those still queued for a recorder that is behind are written first,
for up to 10 s).  The bus socket (SocketCAN, udp_multicast) gets a ``--rcvbuf`` receive buffer
(16 MiB, as ``candump -r`` sets one): seconds of a full bus, so that a recorder the machine stalls
for a while catches up instead of losing frames in the kernel.

``--interface``, ``--channel`` and ``--bitrate`` not given are taken from python-can's
configuration (``can.util.load_config``: ``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``,
``~/.canrc``, ``/etc/can.conf``), as python-can's own tools do.
"""
from __future__ import annotations

import math
import os
import socket
import sys
import threading
import time
from typing import IO, Any

import can

from hil.logs.io import DEFAULT_BITRATE, LogError, message_bits, open_writer
from hil.rig.signals import StopSignals, wait_polling

__all__ = ["BusLoadMeter", "Recorder", "open_bus", "StopSignals", "enlarge_receive_buffer",
           "RCVBUF_BYTES"]

#: receive buffer asked of the kernel for the bus's socket (SocketCAN, udp_multicast). The default
#: (net.core.rmem_default, 208 KiB) holds about 250 udp_multicast datagrams (~830 bytes each in the
#: kernel): 60 ms of a 4000 frames/s bus. A recorder the loaded machine stalls for longer loses
#: frames there, in the kernel (bench/record.py measures it). 16 MiB (the kernel doubles it for its
#: bookkeeping) is seconds of full load; memory is taken only while the recorder is behind.
RCVBUF_BYTES = 16 * 1024 * 1024
_SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)
#: on a stop, at most this long to write the frames the socket received before it (a full buffer,
#: ~40000 udp_multicast frames, takes ~1.5 s at the ~30000 frames/s one core of this machine writes)
CATCH_UP_S = 10.0


def enlarge_receive_buffer(bus: can.BusABC, size: int = RCVBUF_BYTES) -> int | None:
    """Ask for a ``size``-byte receive buffer on the bus's socket, as ``candump -r`` does:
    SO_RCVBUFFORCE where permitted (CAP_NET_ADMIN), else SO_RCVBUF (capped by net.core.rmem_max).
    ``size`` 0 leaves the buffer as it is.  Returns the size the kernel reports afterwards (twice
    the usable size, as it counts its own bookkeeping), or None for a bus without a socket
    (virtual, most vendor interfaces)."""
    try:
        fd = bus.fileno()
    except Exception:  # noqa: BLE001 - NotImplementedError, or whatever a backend raises
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        sock = socket.socket(fileno=os.dup(fd))       # a second handle on the same socket
    except OSError:                                    # ENOTSOCK: an fd that is no socket
        return None
    with sock:
        for opt in (_SO_RCVBUFFORCE, socket.SO_RCVBUF) if size > 0 else ():
            try:
                sock.setsockopt(socket.SOL_SOCKET, opt, size)
                break
            except OSError:
                continue
        try:
            return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        except OSError:
            return None


class BusLoadMeter(can.Listener):
    """Counts frames and wire bits as they arrive (thread-safe enough: ints, one writer)."""

    def __init__(self) -> None:
        self.frames = 0
        self.bits = 0
        self.error_frames = 0
        #: timestamp of the latest frame (the bus's clock: wall-clock for SocketCAN and udp_multicast)
        self.last_timestamp = -math.inf

    def on_message_received(self, msg: can.Message) -> None:
        self.last_timestamp = msg.timestamp
        self.frames += 1
        if msg.is_error_frame:
            self.error_frames += 1
        self.bits += message_bits(msg)


class Recorder:
    """A bus, a writer and a notifier; :meth:`start`, :meth:`stop` (idempotent, closes the file).

    ``bus`` is owned by the caller (not shut down here).
    """

    def __init__(self, bus: can.BusABC, path: str, bitrate: int = DEFAULT_BITRATE,
                 rcvbuf: int = RCVBUF_BYTES) -> None:
        self.bus = bus
        self.path = str(path)
        self.bitrate = bitrate
        self.meter = BusLoadMeter()
        self.writer = open_writer(self.path)
        self.notifier: can.Notifier | None = None
        #: on stop: True when the frames queued before it were written, False when CATCH_UP_S cut
        #: that short, None when the bus has no socket to look at
        self.caught_up: bool | None = None
        self.t_start = 0.0
        self.t_stop: float | None = None
        self._listener_error: Exception | None = None
        #: the bus socket's receive buffer as the kernel reports it (None: no socket); 0 = left alone
        self.rcvbuf = enlarge_receive_buffer(bus, max(0, rcvbuf))

    def start(self) -> Recorder:
        self.t_start = time.monotonic()
        self.notifier = can.Notifier(self.bus, [self.writer, self.meter], timeout=0.05)
        self.notifier.add_listener(_ErrorCatcher(self))
        return self

    def stop(self) -> None:
        """Write what the bus socket still holds from before this call, stop receiving and close
        the file (``Notifier.stop`` stops its listeners)."""
        if self.t_stop is not None:
            return
        self.t_stop = time.monotonic()
        try:
            if self.notifier is not None:
                self.caught_up = self._catch_up(time.time(), self.t_stop + CATCH_UP_S)
                self.notifier.stop(timeout=5.0)      # joins the thread, then writer.stop()
        finally:
            if not _closed(self.writer):
                self.writer.stop()                   # never started, or the notifier failed

    def _catch_up(self, t_wall: float, until: float) -> bool | None:
        """Let the notifier read on until the frames the kernel received before ``t_wall`` are
        through: a frame stamped at or after it was read, or the socket holds nothing more.
        A recorder behind the bus (a stall, a slow machine) has up to its receive buffer queued
        there, which stopping at once would lose.  False when ``until`` (monotonic) cut it short,
        None for a bus without a socket to look at (it stops at once)."""
        try:
            fd = self.bus.fileno()
        except Exception:  # noqa: BLE001 - NotImplementedError or a backend's own
            return None
        if not isinstance(fd, int) or fd < 0:
            return None
        import select
        while time.monotonic() < until:
            if self.meter.last_timestamp >= t_wall or self._listener_error is not None:
                return True
            if self.notifier is not None and getattr(self.notifier, "exception", None) is not None:
                return True
            try:
                pending, _, _ = select.select([fd], [], [], 0)
            except (OSError, ValueError):
                return True
            if not pending:
                return True
            time.sleep(0.005)
        return False

    @property
    def elapsed(self) -> float:
        end = self.t_stop if self.t_stop is not None else time.monotonic()
        return end - self.t_start

    def load(self, bits: int, seconds: float) -> float:
        return bits / (self.bitrate * seconds) if seconds > 0 else 0.0


def _closed(writer) -> bool:
    f = getattr(writer, "file", None)
    return f is None or bool(getattr(f, "closed", False))


class _ErrorCatcher(can.Listener):
    def __init__(self, rec: Recorder) -> None:
        self.rec = rec

    def on_message_received(self, msg: can.Message) -> None:
        pass

    def on_error(self, exc: Exception) -> None:
        self.rec._listener_error = exc


def bus_config(interface: str | None, channel: str | None, bitrate: int | None,
               allow_network: bool = False) -> dict[str, Any]:
    """The bus configuration: the options given, then python-can's config for what is missing,
    checked as every node's is (hil.rig.buses.bus_settings: udp_multicast only via loopback)."""
    from hil.rig.buses import BusError, bus_settings
    try:
        return bus_settings(interface, channel, bitrate, allow_network=allow_network)
    except BusError as e:
        raise LogError(str(e)) from None


def open_bus(cfg: dict[str, Any]) -> can.BusABC:
    """``can.Bus(**cfg)``; :class:`LogError` naming the interface and channel on failure.
    A udp_multicast channel (also a remapped one) is checked to route via loopback first."""
    from hil.rig.buses import BusError, check_multicast_local
    cfg = dict(cfg)
    allow = bool(cfg.pop("allow_network", False))
    if cfg.get("interface") == "udp_multicast":
        try:
            check_multicast_local(str(cfg.get("channel")), allow)
        except BusError as e:
            raise LogError(str(e)) from None
    try:
        return can.Bus(**cfg)
    except Exception as e:  # noqa: BLE001 - python-can backends raise anything (ImportError, OSError, ...)
        raise LogError(f"cannot open CAN interface {cfg.get('interface')!r} channel "
                       f"{cfg.get('channel')!r}: {type(e).__name__}: {e}") from None


def _status(rec: Recorder, last: tuple[float, int, int], out: IO[str], final: bool = False) -> tuple[float, int, int]:
    now = time.monotonic()
    frames, bits = rec.meter.frames, rec.meter.bits
    t0, f0, b0 = last
    dt = now - t0
    rate = (frames - f0) / dt if dt > 0 else 0.0
    load = rec.load(bits - b0, dt)
    line = (f"record: {rec.path}: {frames} frames, {rate:7.0f} frames/s, bus load {100 * load:5.1f} % "
            f"at {rec.bitrate // 1000} kbit/s, {rec.elapsed:6.1f} s")
    out.write("\r" + line + "\x1b[K" if out.isatty() else "\r" + line)
    out.flush()
    return now, frames, bits




def record(rec: Recorder, duration: float | None, stop: threading.Event,
           status: IO[str] | None = sys.stderr, interval: float = 0.5) -> str:
    """Record until ``duration`` passes or ``stop`` is set; why it stopped. Always stops ``rec``."""
    reason = "duration"
    try:
        rec.start()
        last = (time.monotonic(), 0, 0)
        deadline = None if duration is None else rec.t_start + duration
        while True:
            timeout = interval
            if deadline is not None:
                timeout = min(timeout, max(0.0, deadline - time.monotonic()))
            if wait_polling(stop, timeout):
                reason = "stop"
                break
            if rec._listener_error is not None:
                reason = "error"
                break
            if status is not None:
                last = _status(rec, last, status)
            if deadline is not None and time.monotonic() >= deadline:
                break
    except KeyboardInterrupt:
        reason = "SIGINT"
    finally:
        rec.stop()
    return reason


HELP = "record a python-can bus into a log file (.log .asc .blf) with live frame count and bus load"
