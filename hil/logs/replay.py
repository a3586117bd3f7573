"""``dct-hil replay``: play a CAN log onto a python-can bus with its original timing.

    dct-hil replay runs/case1/can.log --interface virtual --channel hil
    dct-hil replay drive.blf -i socketcan -c can0 --speed 2 --start 10 --end 25 --nodes ECM,ABS
    dct-hil replay two_buses.asc -i socketcan -c can0 --channel-map 1=can1

Frames are sent in file order, each at an absolute deadline: the start of playback plus
its log time since the first frame played, divided by ``--speed`` (``can.MessageSync``
semantics, but deadlines are absolute, so sleep overshoot never accumulates; the last
0.3 ms before a deadline are spun).  ``--start``/``--end`` select a window in seconds from
the log's first frame (the ``t_s`` of ``dct-hil decode``).  ``--ids`` (hex ``0x120`` or
decimal) and ``--nodes`` (DBC senders: every message a node sends) select frames; given
both, a frame is sent when it matches either.  ``--loop N`` plays the selection N times
(0: until Ctrl-C), each pass one typical frame gap after the previous one.  Frames
recorded on another channel go to the bus of ``--channel-map LOG_CHANNEL=BUS_CHANNEL``
(repeatable or comma-separated); all others to ``--channel``.  Error frames cannot be
sent and are skipped.  At the end: frames sent and the timing error, i.e. the actual
time a frame's send returned minus its deadline (median / 99th percentile / max).
"""
from __future__ import annotations

import gc
import threading
import time
from dataclasses import dataclass, field
from typing import IO, Callable, Sequence

import can
import numpy as np

from hil.logs.io import FLAG_ERR, Frames, LogError

__all__ = ["ReplayStats", "select_frames", "replay_frames", "parse_ids", "node_ids"]

_SPIN_S = 0.0003
_MAX_SEND_ERRORS_IN_A_ROW = 200


@dataclass
class ReplayStats:
    sent: int = 0
    send_errors: int = 0
    skipped_error_frames: int = 0
    #: actual send time minus deadline, seconds, one per sent frame
    lateness: np.ndarray = field(default_factory=lambda: np.empty(0))
    wall_s: float = 0.0
    interrupted: bool = False
    #: given up after too many send errors in a row
    aborted: bool = False
    first_send_error: str | None = None

    def summary(self) -> str:
        s = f"{self.sent} frames sent in {self.wall_s:.2f} s"
        if len(self.lateness):
            ms = self.lateness * 1e3
            s += (f"; timing error (sent - scheduled) median {np.median(ms):.3f} ms, "
                  f"p99 {np.percentile(ms, 99):.3f} ms, max {ms.max():.3f} ms")
        if self.send_errors:
            s += f"; {self.send_errors} send errors (first: {self.first_send_error})"
        if self.skipped_error_frames:
            s += f"; {self.skipped_error_frames} error frames not sendable, skipped"
        if self.aborted:
            s += f"; given up after {_MAX_SEND_ERRORS_IN_A_ROW} send errors in a row"
        elif self.interrupted:
            s += "; interrupted"
        return s


def parse_ids(text: str) -> set[int]:
    """``"0x100,0x120,288"`` -> ``{0x100, 0x120, 288}``; :class:`LogError` on a bad entry."""
    ids = set()
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            v = int(part, 0)
        except ValueError:
            try:
                v = int(part, 16)       # bare hex as candump prints it: 1A0
            except ValueError:
                raise LogError(f"--ids: {part!r} is not an identifier (0x1A0, 1A0 or 416)") from None
        if not 0 <= v <= 0x1FFFFFFF:
            raise LogError(f"--ids: {part!r} is outside the 29-bit identifier range")
        ids.add(v)
    if not ids:
        raise LogError("--ids: no identifier given")
    return ids


def node_ids(nodes: Sequence[str], db=None) -> set[int]:
    """Frame ids of every message whose DBC sender is one of ``nodes``."""
    from dbc import load_database
    db = load_database() if db is None else db
    known = sorted({n.name for n in db.nodes} | {s for m in db.messages for s in m.senders})
    ids = set()
    for node in nodes:
        node = node.strip()
        if not node:
            continue
        match = [m.frame_id for m in db.messages if node in m.senders]
        if node not in known:
            raise LogError(f"--nodes: no node {node!r} in the DBC (nodes: {', '.join(known)})")
        ids.update(match)
    return ids


def select_frames(frames: Frames, start: float | None = None, end: float | None = None,
                  ids: set[int] | None = None) -> np.ndarray:
    """Positions of the frames in the window [start, end] (log seconds) with an id in ``ids``."""
    rel = frames.t - frames.t0
    keep = np.ones(len(frames), dtype=bool)
    if start is not None:
        keep &= rel >= start - 1e-9
    if end is not None:
        keep &= rel <= end + 1e-9
    if ids is not None:
        keep &= np.isin(frames.can_id, np.fromiter(ids, dtype=np.uint32, count=len(ids)))
    return np.flatnonzero(keep)


class _Progress:
    """tqdm when installed, else a stderr percentage rewritten with \\r."""

    def __init__(self, total: int | None, out: IO[str] | None) -> None:
        self.total = total
        self.out = out
        self.done = 0
        self.bar = None
        self.t_next = 0.0
        if out is None:
            return
        try:
            from tqdm import tqdm
            self.bar = tqdm(total=total, unit="frame", file=out, smoothing=0.1, mininterval=0.5)
        except ImportError:
            pass

    def update(self, done: int, now: float) -> None:
        if self.out is None or now < self.t_next:
            return
        self.t_next = now + 0.5
        if self.bar is not None:
            self.bar.update(done - self.done)
        else:
            if self.total:
                self.out.write(f"\rreplay: {100.0 * done / self.total:5.1f} % ({done}/{self.total} frames)")
            else:
                self.out.write(f"\rreplay: {done} frames")
            self.out.flush()
        self.done = done

    def close(self, done: int | None = None) -> None:
        if self.out is None:
            return
        if done is not None:
            self.t_next = 0.0
            self.update(done, time.perf_counter())
        if self.bar is not None:
            self.bar.close()
        else:
            self.out.write("\n")
            self.out.flush()


def replay_frames(frames: Frames, positions: np.ndarray, send: Callable[[int, can.Message], None],
                  speed: float = 1.0, loops: int = 1, stop: threading.Event | None = None,
                  progress: IO[str] | None = None) -> ReplayStats:
    """Send ``frames[positions]`` through ``send(position, message)`` at their deadlines.

    ``loops`` 0 means until ``stop`` is set.  ``send`` may raise ``can.CanError``: counted.
    """
    stats = ReplayStats()
    sendable = (frames.flags[positions] & FLAG_ERR) == 0
    stats.skipped_error_frames = int(len(positions) - sendable.sum())
    positions = positions[sendable]
    n = len(positions)
    if n == 0:
        return stats
    t = frames.t[positions]
    rel = (t - t[0]) / speed
    gaps = np.diff(t)
    gaps = gaps[gaps > 0]
    period = (t[-1] - t[0] + (float(np.median(gaps)) if len(gaps) else 0.01)) / speed
    # Each message is built when it is sent (~3 us) and dropped after: none is kept, because an
    # object per frame held (a long log has hundreds of thousands) makes Python's full collections
    # long enough to stall the playback. The heap of the start-up (numba, cantools) is frozen out of
    # the collector while playing, for the same reason.
    message = frames.message
    frozen = hasattr(gc, "freeze") and gc.get_freeze_count() == 0
    if frozen:
        gc.collect()
        gc.freeze()
    lateness = []
    prog = _Progress(n * loops if loops else None, progress)
    perf = time.perf_counter
    sleep = time.sleep
    errors_in_a_row = 0
    t_begin = perf()
    loop = 0
    try:
        while loops == 0 or loop < loops:
            base = t_begin + loop * period
            for j in range(n):
                deadline = base + rel[j]
                now = perf()
                while now < deadline:
                    if stop is not None and stop.is_set():
                        raise _Stopped
                    wait = deadline - now
                    if wait > _SPIN_S:
                        sleep(min(wait - _SPIN_S, 0.2))
                    now = perf()
                if stop is not None and stop.is_set():
                    raise _Stopped
                m = message(int(positions[j]))
                try:
                    send(int(positions[j]), m)
                except (can.CanError, OSError, ValueError, TypeError) as e:
                    stats.send_errors += 1
                    errors_in_a_row += 1
                    if stats.first_send_error is None:
                        stats.first_send_error = f"{type(e).__name__}: {e} ({frames.location(int(positions[j]))})"
                    if errors_in_a_row >= _MAX_SEND_ERRORS_IN_A_ROW:
                        stats.aborted = True
                        break
                    continue
                done = perf()
                errors_in_a_row = 0
                lateness.append(done - deadline)
                stats.sent += 1
                prog.update(loop * n + j + 1, done)
            if stats.aborted:
                break
            loop += 1
    except _Stopped:
        stats.interrupted = True
    finally:
        stats.wall_s = perf() - t_begin
        if frozen:
            gc.unfreeze()
        prog.close(stats.sent)
        stats.lateness = np.asarray(lateness)
    return stats


class _Stopped(Exception):
    pass


def parse_channel_map(items: Sequence[str] | None) -> dict[str, str]:
    out = {}
    for item in items or []:
        for pair in item.split(","):
            pair = pair.strip()
            if not pair:
                continue
            a, sep, b = pair.partition("=")
            if not sep or not a.strip() or not b.strip():
                raise LogError(f"--channel-map {pair!r}: expected LOG_CHANNEL=BUS_CHANNEL, e.g. can0=vcan1")
            out[a.strip()] = b.strip()
    return out


HELP = "play a CAN log onto a bus with its timing (speed, window, id/node filters, loops)"
