"""Pacing of the real-time rig: the clock, absolute-deadline ticks, frame arrival on a node's
clock, scheduling set-up (timer slack, SCHED_FIFO, pinning, idle polling), the paced garbage
collector, and CPU use. :mod:`hil.rig.realtime` explains how the rig uses them.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import resource
import sys
import time
from typing import Any, Callable, Sequence

from hil.rig.runner import TICK_S

#: the last part of a wait to a release time is spun, not slept (a sleep wakes late)
SPIN_S = 0.0003
#: a tick's step starts this long before its release. What fits in it is a step's cost *after a
#: sleep*, not in lockstep: on the 2-vCPU VM this was measured on, a Case 1 tick's work costs
#: 0.16-0.27 ms back to back and 0.6-1.3 ms after sleeping the rest of the tick (``python bench/wake.py``:
#: the idle vCPU comes back with cold caches), and each real-time node's step, its bus drain
#: included, takes 0.7-1.0 ms median. With 1 ms the TCM overran 2800 of 4000 ticks of Case 1,
#: the plant 1700; with 3 ms, 7-14 each (``python bench/realtime.py --lead-ms 1`` / ``3``). The
#: price: frames that arrive in the last 3 ms before a release wait for the next tick.
LEAD_S = 0.003


def lead_s_from_ms(lead_ms: float) -> float:
    """A ``--lead-ms`` option in seconds; ValueError outside [0, one tick)."""
    if not 0.0 <= lead_ms < TICK_S * 1e3:
        raise ValueError(f"--lead-ms {lead_ms}: must be in [0, {TICK_S * 1e3:g})")
    return lead_ms / 1e3

_clock = time.perf_counter           # CLOCK_MONOTONIC on Linux


def clock_pair() -> tuple[float, float]:
    """(monotonic, realtime) read as close together as possible: converts kernel frame times."""
    best = (math.inf, 0.0, 0.0)
    for _ in range(5):
        a = _clock()
        r = time.time()
        b = _clock()
        if b - a < best[0]:
            best = (b - a, (a + b) / 2, r)
    return best[1], best[2]


#: a frame timestamp further than this outside the tick it was drained in is not a clock reading
#: we can use (a fault stage's own stamp, a sender's clock): the frame counts as arrived at the tick
ARRIVAL_SANE_S = 1.0


def arrival_times(frames: Sequence[Any], real_of_node_s: float, prev_s: float, now_s: float,
                  drained_s: float | None = None) -> list[float]:
    """Each drained frame's arrival on the node's clock (``node = realtime - real_of_node_s``).

    A frame's ``timestamp`` is its kernel receive time (socketcan, udp_multicast) or its send time
    (virtual), on the realtime clock. Fed with it, a receiver judges a message's timeout by when its
    frames reached the bus, not by when this node got round to draining them: a node that was
    descheduled for 100 ms finds the frames that arrived meanwhile and times nothing out (as an
    ECU's receive interrupt stamps a frame whatever its task is doing). A sender that was silent
    still times out. Clamped into ``[prev_s, max(now_s, drained_s)]`` (``prev_s`` the node's last
    tick, ``drained_s`` the node time the drain ended: a node stopped in the middle of its drain
    reads frames that arrived after its tick's time); a stamp more than :data:`ARRIVAL_SANE_S`
    outside it counts as ``now_s``. A stamp on another clock (a device's, or the wall clock
    stepped by NTP) is thus clamped to one end: at worst a frame counts as arrived at the drain,
    as without this, or at the previous tick, which only ages it by one period."""
    hi = now_s if drained_s is None or drained_s < now_s else drained_s
    out = []
    for m in frames:
        t = m.timestamp - real_of_node_s
        if not (prev_s - ARRIVAL_SANE_S <= t <= hi + ARRIVAL_SANE_S):     # also NaN
            t = now_s
        out.append(min(hi, max(prev_s, t)))
    return out


class Ticker:
    """Absolute deadlines ``t0 + k * period``; a tick starts ``lead`` before its release time."""

    def __init__(self, period_s: float = TICK_S, lead_s: float = LEAD_S, spin_s: float = SPIN_S,
                 clock: Callable[[], float] = _clock, sleep: Callable[[float], None] = time.sleep):
        if not 0.0 <= lead_s < period_s:
            raise ValueError(f"lead {lead_s} s must be in [0, period {period_s} s)")
        self.period_s = period_s
        self.lead_s = lead_s
        self.spin_s = spin_s
        self.clock = clock
        self.sleep = sleep
        self.t0 = 0.0
        self.k = 0
        self.skipped = 0
        #: the longest a tick was overdue when ticks were skipped (s)
        self.max_behind_s = 0.0

    def start(self, t0: float | None = None) -> None:
        """Tick 0 releases at ``t0`` (default: now plus the lead)."""
        self.t0 = self.clock() + self.lead_s if t0 is None else t0
        self.k = 0

    def release_time(self, k: int) -> float:
        return self.t0 + k * self.period_s

    def wait_tick(self) -> tuple[int, int]:
        """Wait for the start of the next tick; (its index, ticks skipped to get there)."""
        k = self.k
        now = self.clock()
        latest = math.floor((now - self.t0) / self.period_s)    # the last tick whose release passed
        if latest <= k:
            self.sleep_until(self.release_time(k) - self.lead_s)
            # a sleep that ended more than a period late (the process was stopped or descheduled
            # in it) is judged like a late start: else this tick would run with the time of its
            # release while frames that arrived long after it wait in the bus
            now = self.clock()
            latest = math.floor((now - self.t0) / self.period_s)
        skipped = 0
        if latest > k:                      # more than a whole period late: skip, do not burst
            skipped = latest - k
            self.max_behind_s = max(self.max_behind_s, now - self.release_time(k))
            k = latest
        self.skipped += skipped
        self.k = k + 1
        return k, skipped

    def sleep_until(self, t: float) -> None:
        r = t - self.clock()
        if r > 0:
            self.sleep(r)

    def wait_until(self, t: float) -> float:
        """Sleep, then spin the last ``spin_s``, until ``t``; the time it returned."""
        clock = self.clock
        r = t - clock()
        if r > self.spin_s:
            self.sleep(r - self.spin_s)
        now = clock()
        while now < t:
            now = clock()
        return now


_QOS_FD: int | None = None


def realtime_setup(priority: int = 0, cpu: int | None = None, idle_poll: bool = False) -> list[str]:
    """Timer slack 1 ns; optionally CPU pinning, SCHED_FIFO (with mlockall) and idle polling.

    ``idle_poll`` holds a PM QoS request of 0 us on ``/dev/cpu_dma_latency`` for the life of the
    process (what cyclictest does): the CPUs poll instead of entering idle states. In a VM a halted
    vCPU wakes milliseconds late (measured here: p99.9 1.8 ms, max 3.4 ms of a 10 ms sleep with
    SCHED_FIFO; with the request 0.13 / 0.45 ms), but an idle CPU then burns its host core: opt-in.
    Notes on what held."""
    global _QOS_FD
    notes = []
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        if libc.prctl(29, 1, 0, 0, 0) == 0:          # PR_SET_TIMERSLACK
            notes.append("timer slack 1 ns")
    except (OSError, AttributeError):
        libc = None
    if cpu is not None:
        try:
            os.sched_setaffinity(0, {int(cpu)})
            notes.append(f"pinned to CPU {cpu}")
        except (OSError, ValueError) as e:
            notes.append(f"CPU pinning to {cpu} not possible ({e}); running unpinned")
    if priority:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
            notes.append(f"SCHED_FIFO priority {priority}")
            if libc is not None and libc.mlockall(3) == 0:      # MCL_CURRENT | MCL_FUTURE
                notes.append("memory locked")
        except (OSError, ValueError, AttributeError) as e:
            notes.append(f"SCHED_FIFO {priority} not permitted ({e}); running SCHED_OTHER")
    if idle_poll and _QOS_FD is None:
        try:
            fd = os.open("/dev/cpu_dma_latency", os.O_WRONLY)
            os.write(fd, (0).to_bytes(4, sys.byteorder))
            _QOS_FD = fd
            notes.append("idle polling (cpu_dma_latency 0 us)")
        except OSError as e:
            notes.append(f"idle polling not possible ({e}); CPUs may sleep deeply")
    return notes


class GcPacer:
    """The cyclic garbage collector on the loop's terms, in a tick's slack after its frames went out.

    Automatic collection is off during the loop: a full collection scans every object alive, and
    the log of a long run holds hundreds of thousands (tens of ms, seen as overruns). Instead the
    young generation is collected every 10 ticks, the middle one every second, and what survived
    is moved to the permanent generation every 5 s (``gc.freeze``) so that it is never scanned.
    """

    def __init__(self) -> None:
        self.was_enabled = gc.isenabled()

    def __enter__(self) -> GcPacer:
        gc.collect()
        gc.freeze()
        gc.disable()
        return self

    def tick(self, k: int) -> None:
        if k % 10 == 0:
            gc.collect(0)
        if k % 100 == 50:
            gc.collect(1)
        if k % 500 == 250:
            gc.freeze()

    def __exit__(self, *exc) -> None:
        gc.unfreeze()
        if self.was_enabled:
            gc.enable()


class _Cpu:
    def __init__(self) -> None:
        self.t_wall = _clock()
        r = resource.getrusage(resource.RUSAGE_SELF)
        self.t_cpu = r.ru_utime + r.ru_stime

    def pct(self) -> float:
        r = resource.getrusage(resource.RUSAGE_SELF)
        wall = _clock() - self.t_wall
        return round(100.0 * (r.ru_utime + r.ru_stime - self.t_cpu) / wall, 1) if wall > 0 else 0.0
