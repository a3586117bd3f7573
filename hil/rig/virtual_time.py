"""Virtual time: any TCM process in lockstep with the plant, over a real bus.

The rule (the DBC's comments on ``HIL_SimClock`` and ``TCM_SimAck`` say the same, for a third
party): in tick ``n`` the rig integrates the plant to ``n x 10 ms``, sends the plant's frames due in
that tick, then ``HIL_SimClock(SimTick = n)``. The TCM runs one 10 ms cycle on what it received
since its last cycle, sends the frames of that cycle, then ``TCM_SimAck(SimTickAck = n)``; the rig
waits for that ack and goes on. Start-up: the rig repeats ``HIL_SimClock(0)`` alone (the same
frame: counter 0, so a receiver that heard one drops the rest as repeats) until the first
``TCM_SimAck(0)``; simulated time 0 is that tick, the plant's frames start in tick 1. A TCM starts
as from power-up on its first clock frame and ignores a SimTick it has already run. What the TCM
sent before its ``TCM_SimAck(0)`` is not part of the drive: the rig cannot tell it from the real-time
traffic of a TCM that ran on its own timer before it heard the clock.

This module holds the protocol (:class:`SimClock`, :func:`ack_tick`) and our TCM's side of it
(:func:`serve_tcm_virtual`, ``dct-hil tcm --virtual-time``); :mod:`hil.rig.vt_run` is the plant's.
"""
from __future__ import annotations

import os
import threading
import time
from typing import Any

import can

from dbc import Encoder, Receiver, load_database
from tcm.calibration import Calibration
from tcm.node import TcmNode

from hil.rig.buses import NodeBus, describe
from hil.rig.runner import TICK_S, adaptation_of

CLOCK = "HIL_SimClock"
ACK = "TCM_SimAck"
#: the wall time a TCM may take to acknowledge a tick before it is marked absent (--tcm-timeout)
TCM_TIMEOUT_S = 2.0
#: the start-up's HIL_SimClock(0) is repeated this often until the first acknowledgement
HANDSHAKE_REPEAT_S = 0.05
#: how long the rig waits for the first acknowledgement (a TCM that imports slowly, under UML)
WAIT_TCM_S = 120.0


class VirtualTimeError(Exception):
    """The virtual-time run cannot start or go on (no TCM acknowledged, a fault on the clock...)."""


def _ids() -> tuple[int, int]:
    db = load_database()
    return db.get_message_by_name(CLOCK).frame_id, db.get_message_by_name(ACK).frame_id


CLOCK_ID, ACK_ID = _ids()


def tick_of(msg: can.Message) -> int | None:
    """SimTick / SimTickAck of a clock or ack frame, read from its bits 16..47 whatever its CRC
    (an E2E error is reported, never a reason to skip or repeat a tick); None for a short frame."""
    data = msg.data
    if data is None or len(data) < 6:
        return None
    return int.from_bytes(bytes(data[2:6]), "little")


def ack_tick(msg: can.Message) -> int | None:
    """The tick a TCM_SimAck acknowledges; None for any other frame."""
    return tick_of(msg) if msg.arbitration_id == ACK_ID and not msg.is_extended_id else None


def clock_mode(msg: can.Message) -> int:
    """SimClockMode of a clock frame (1 = virtual time)."""
    data = msg.data
    return (data[1] >> 4) & 1 if data is not None and len(data) > 1 else 0


class SimClock:
    """The rig's HIL_SimClock frames, CRC and counter as every message."""

    def __init__(self) -> None:
        self.encoder = Encoder(load_database())
        self.sent = 0

    def frame(self, tick: int) -> can.Message:
        self.sent += 1
        return self.encoder.encode(CLOCK, {"SimClockMode": 1, "SimTick": tick}, tick * TICK_S)


class AckCheck:
    """The E2E check of the TCM's acknowledgements (a Receiver of TCM_SimAck) and the protocol's
    own errors: an ack of a tick other than the one awaited, a frame too short to carry a tick."""

    def __init__(self) -> None:
        self.rx = Receiver(load_database(), messages=(ACK,))
        self.stale: list[dict[str, Any]] = []      # acks of a tick already acknowledged or skipped
        self.ahead: list[dict[str, Any]] = []      # acks of a tick not yet sent
        self.short = 0

    def feed(self, msg: can.Message, tick: int) -> int | None:
        """The acknowledged tick of ``msg`` (received while the rig is at ``tick``), E2E-checked."""
        self.rx.feed(msg, tick * TICK_S)
        n = tick_of(msg)
        if n is None:
            self.short += 1
        elif n > tick:
            self.ahead.append({"tick": tick, "acked": n})
        elif n < tick:
            self.stale.append({"tick": tick, "acked": n})
        return n

    def summary(self) -> dict[str, Any]:
        e2e = {k: n for k, n in self.rx.errors.items() if n}
        return {"ack_e2e_errors": e2e, "acks_of_other_ticks": len(self.stale) + len(self.ahead),
                "first_ack_of_other_tick": (self.stale + self.ahead)[0] if self.stale or self.ahead else None,
                "short_acks": self.short}


def handshake(bus: NodeBus, clock: SimClock, acks: AckCheck, child_rc, stop: threading.Event,
              wait_s: float | None) -> tuple[float, tuple[can.Message, can.Message], int]:
    """The start-up: HIL_SimClock(0) repeated (the same frame every time: counter 0, so a TCM that
    heard one drops the rest as repeats) until TCM_SimAck(0). ``child_rc()``: the TCM process's
    exit status, None while it runs. Returns the wall time it took, (the clock frame, the ack) and
    how many other frames were dropped meanwhile (traffic of a TCM before it heard the clock)."""
    clock0 = clock.frame(0)
    data0 = bytes(clock0.data)
    t0 = time.perf_counter()
    next_send = t0
    dropped = 0
    while True:
        now = time.perf_counter()
        if stop.is_set():
            raise VirtualTimeError("stopped before a TCM acknowledged the first tick")
        if now >= next_send:
            bus.send(can.Message(arbitration_id=CLOCK_ID, is_extended_id=False, data=data0))
            next_send = now + HANDSHAKE_REPEAT_S
        m = bus.recv(max(0.0, next_send - time.perf_counter()))
        if m is not None:
            if ack_tick(m) == 0:
                acks.feed(m, 0)
                return time.perf_counter() - t0, (clock0, m), dropped
            dropped += 1
            continue
        rc = child_rc()
        if rc is not None:
            raise VirtualTimeError(f"the TCM process exited with code {rc} before it acknowledged HIL_SimClock(0)")
        if wait_s is not None and time.perf_counter() - t0 > wait_s:
            raise VirtualTimeError(f"no TCM acknowledged HIL_SimClock(0) on {describe(bus_cfg(bus))} within "
                                   f"{wait_s:g} s (a TCM in virtual time answers every HIL_SimClock with "
                                   "TCM_SimAck: see the DBC's comments on both)")


def bus_cfg(bus: NodeBus) -> dict[str, Any]:
    return {"interface": bus.interface, "channel": bus.channel}


# ---------------------------------------------------------------------------------------------
# our TCM in virtual time (its own process: `dct-hil tcm --virtual-time`)
# ---------------------------------------------------------------------------------------------
def serve_tcm_virtual(cfg: dict[str, Any], cal: Calibration | None = None, duration_s: float | None = None,
                      stop: threading.Event | None = None, out=None) -> dict[str, Any]:
    """Run our TCM off HIL_SimClock on the bus until ``duration_s`` of simulated time or ``stop``;
    its counters (JSON-able). It waits for the clock as long as it takes: no wall-clock timeout."""
    stop = stop or threading.Event()
    bus = NodeBus(cfg, "tcm")
    db = load_database()
    tcm = TcmNode(cal)
    acks = Encoder(db)
    clock_rx = Receiver(db, messages=(CLOCK,))
    pending: list[can.Message] = []
    last = -1
    ticks = repeats = real_time_clocks = 0
    split = [0.0, 0.0]          # wall time summed over the ticks: our TCM's step, sending its frames and ack
    wall0 = time.perf_counter()
    if out is not None:
        print(f"tcm: virtual time on {describe(cfg)}; waiting for {CLOCK}", file=out, flush=True)
    try:
        while not stop.is_set():
            m = bus.recv(0.2)
            if m is None:
                continue
            if m.arbitration_id != CLOCK_ID or m.is_extended_id:
                pending.append(m)
                continue
            n = tick_of(m)
            clock_rx.feed(m, max(last, 0) * TICK_S)
            if n is None:
                continue
            if clock_mode(m) != 1:
                real_time_clocks += 1
                continue
            if n <= last:
                repeats += 1
                continue
            now = n * TICK_S
            w0 = time.perf_counter()
            frames = tcm.step(now, pending)
            pending = []
            w1 = time.perf_counter()
            for f in frames:
                bus.send(f)
            bus.send(acks.encode(ACK, {"SimTickAck": n}, now))
            split[0] += w1 - w0
            split[1] += time.perf_counter() - w1
            last = n
            ticks += 1
            if duration_s is not None and now >= duration_s - 1e-9:
                break
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    rx = tcm.receiver
    return {"node": "tcm", "mode": "virtual_time", "pid": os.getpid(), "ticks": ticks, "last_tick": last,
            "clock_repeats_ignored": repeats, "real_time_clocks_ignored": real_time_clocks,
            "clock_e2e_errors": {k: n for k, n in clock_rx.errors.items() if n},
            "frames_sent": bus.sent, "frames_received": tcm.frames_received, "errors_total": rx.errors_total,
            "receiver_errors": dict(rx.errors), "bus": bus.counters(),
            "tcm_adaptation": adaptation_of(tcm.controller), "wall_s": round(time.perf_counter() - wall0, 3),
            "split_ms": {k: round(1e3 * v / max(ticks, 1), 4) for k, v in zip(("tcm_step", "send"), split)}}
