"""Replay into a TCM process in virtual time (``replay-tcm FILE --tcm-command CMD --virtual-time``):
the rig makes its own clock (the recording's HIL_SimClock / TCM_SimAck are not replayed), one
tick per recorded TCM cycle. Tick ``n``: the recorded plant-side frames up to that cycle, then
``HIL_SimClock(n)``; the TCM's frames until its ``TCM_SimAck(n)`` are the replayed cycle, stamped
with the times of their recorded counterparts. Nothing depends on the wall clock, so the
comparison's tolerances are zero, as for ours in lockstep.

A recording made in virtual time replays exactly: its TCM's first cycle (the start-up tick, on no
plant frame) is the replay's too. A recording made in lockstep or real time has its TCM's first
cycle on the plant's frames of time 0; in virtual time that cycle is the start-up tick and hears
nothing, so those frames come with tick 1's, and the first cycles may differ (our TCM: its C1
kiss-point ramp one cycle late at 10 and 20 ms, 20 N, within the default tolerance); the report
says so.
"""
from __future__ import annotations

import shlex
import threading
import time
from typing import Any, Callable, Sequence

import can
import numpy as np

from hil.logs.io import Frames
from hil.testing.replay_log import TICK_S, plant_frames_by_tick, recorded_stamps, tcm_frame_ids
from hil.testing.replay_report import ReplayTcmError


def replay_virtual(frames: Frames, plant_pos: np.ndarray, tcm_pos: np.ndarray, ticks: np.ndarray,
                   argv: Sequence[str], cfg: dict[str, Any], progress: Callable[[str], None] | None = None,
                   tcm_timeout_s: float = 2.0) -> tuple[list[can.Message], list[str], bool]:
    """The TCM's frames of every replayed cycle, stamped in log time, notes on the run, and whether
    the recording's first cycle was the start-up tick's (a recording made in lockstep or real time:
    its frames at time 0 have no replayed counterpart)."""
    from hil.rig.virtual_time import ACK_ID, AckCheck, SimClock, VirtualTimeError, ack_tick, handshake
    from hil.testing.replay_external import start_tcm
    ids = tcm_frame_ids() - {ACK_ID}
    notes: list[str] = []
    bus, child = start_tcm(cfg, argv)
    out: list[can.Message] = []
    try:
        clock, acks = SimClock(), AckCheck()
        try:
            wall, _, dropped = handshake(bus, clock, acks, child.poll, threading.Event(), 60.0)
        except VirtualTimeError as e:
            raise ReplayTcmError(f"{e} (TCM {shlex.join(list(argv))})") from None
        if progress:
            progress(f"TCM acknowledged the start-up tick after {wall:.2f} s; replaying {len(ticks)} cycles "
                     "in virtual time")
        first = int(round((ticks[0] - frames.t0) / TICK_S)) if len(ticks) else 1
        startup_cycle = first < 1
        if startup_cycle:
            notes.append("a recording made in lockstep or real time: its TCM's first cycle heard the plant's "
                         "frames of time 0; in virtual time that cycle is the start-up tick, which hears none, "
                         "so those frames come with tick 1's and the first cycles may differ (within tolerance)")
        stamps = recorded_stamps(frames, tcm_pos, ticks)
        plant_pos, ends = plant_frames_by_tick(frames, plant_pos, ticks)
        a = 0
        last = 0
        missed = 0
        for i, (t_tick, b) in enumerate(zip(ticks.tolist(), ends)):
            n = int(round((t_tick - frames.t0) / TICK_S))
            if n < 1 and i == 0:
                continue            # the start-up tick ran it: its frames go with the next tick's
            n = max(n, last + 1)
            last = n
            for p in plant_pos[a:b].tolist():
                bus.send(frames.message(int(p)))
            a = b
            bus.send(clock.frame(n))
            end = time.perf_counter() + tcm_timeout_s
            while True:
                m = bus.recv(min(0.1, max(0.0, end - time.perf_counter())))
                if m is None:
                    if time.perf_counter() >= end or child.poll() is not None:
                        missed += 1
                        break
                    continue
                if ack_tick(m) is not None:
                    if acks.feed(m, n) == n:
                        break
                    continue
                if m.arbitration_id in ids:
                    m.timestamp = stamps.get((m.arbitration_id, i), t_tick)
                    m.channel = None
                    out.append(m)
        summary = acks.summary()
        notes.append(f"virtual time: {len(ticks)} ticks, {missed} not acknowledged within {tcm_timeout_s:g} s, "
                     f"{dropped} frames of the TCM before its first acknowledgement not replayed, TCM_SimAck E2E errors "
                     f"{summary['ack_e2e_errors'] or 'none'}, acks of another tick {summary['acks_of_other_ticks']}")
    finally:
        child.stop(timeout_s=5.0)
        bus.shutdown()
    return out, notes, startup_cycle

