"""Replay into an external TCM, in real time on a bus that crosses processes: the TCM started as a
process, woken by a lead-in of the drive's first frames, then the plant-side frames played with
their recorded timing and the TCM's frames stamped on arrival; where the TCM went quiet, and why.
"""
from __future__ import annotations

import shlex
import time
from typing import Any, Callable, Sequence

import can
import numpy as np

from hil.logs.io import Frames
from hil.rig.rt_stats import SILENCE_CYCLES, silence_episodes, stalls_explaining
from hil.testing.replay_log import TICK_S, _db, tcm_frame_ids
from hil.testing.replay_report import ReplayTcmError

#: an external TCM is heard once before the replay starts; it must answer within this time
EXTERNAL_START_TIMEOUT_S = 30.0
#: an external TCM hears the drive's first frames repeated this long before the replay starts
LEAD_IN_S = 1.5


class _LeadIn:
    """The first recorded frame of every plant-side message, repeated at the message's cycle time
    with a running alive counter (and its CRC), so a TCM started before the drive hears a powered-up
    car instead of a silent bus. ``final`` re-bases the counters so the last repeated frame is the
    one before the recording's first."""

    def __init__(self, frames: Frames, plant_pos: np.ndarray) -> None:
        from dbc import with_alive_counter
        self._with_counter = with_alive_counter
        db = _db()
        by_id = {m.frame_id: m for m in db.messages}
        self.items: list[list] = []        # [message, cycle_s, next_s, counter, first counter]
        seen = set()
        for p in plant_pos.tolist():
            fid = int(frames.can_id[p])
            if fid in seen or fid not in by_id or int(frames.length[p]) != 8:
                continue
            seen.add(fid)
            cycle = (by_id[fid].cycle_time or 100) / 1000.0
            msg = frames.message(p)
            c0 = msg.data[1] & 0x0F
            self.items.append([msg, cycle, 0.0, (c0 + 1) & 0x0F, c0])

    def final(self, lead_in_s: float) -> None:
        for it in self.items:
            n = max(1, int(round(lead_in_s / it[1])))
            it[3] = (it[4] - n) & 0x0F

    def send_due(self, bus, t_s: float) -> None:
        for it in self.items:
            msg, cycle, nxt, counter, _ = it
            if t_s + 1e-9 < nxt:
                continue
            data = self._with_counter(msg.arbitration_id, msg.data, counter)
            bus.send(can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data))
            it[2] = nxt + cycle if nxt + cycle > t_s else t_s + cycle
            it[3] = (counter + 1) & 0x0F


def start_tcm(cfg: dict[str, Any], argv: Sequence[str]):
    """The replay's bus and the TCM command started on it, as (NodeBus, _TcmChild);
    ReplayTcmError when either fails (the bus is closed again then)."""
    from hil.rig.buses import BusError, NodeBus
    from hil.rig.rt_options import RealtimeError
    from hil.rig.rt_tcm import _TcmChild
    try:
        bus = NodeBus(cfg, "replay-tcm")
    except BusError as e:
        raise ReplayTcmError(str(e)) from None
    try:
        return bus, _TcmChild(list(argv), cfg, None, None, "external: " + shlex.join(list(argv)))
    except RealtimeError as e:
        bus.shutdown()
        raise ReplayTcmError(str(e)) from None


def replay_external(frames: Frames, plant_pos: np.ndarray, argv: Sequence[str], cfg: dict[str, Any],
                    progress: Callable[[str], None] | None = None,
                    lead_in_s: float = LEAD_IN_S) -> tuple[list[can.Message], list[str], float, list[dict]]:
    """Start ``argv`` as the TCM on ``cfg``'s bus, play the plant-side frames in real time,
    return the TCM's frames stamped with log time (arrival), notes on the run, how late the
    latest plant-side frame went out [s], and where the TCM went quiet (:func:`_tcm_silences`)."""
    ids = tcm_frame_ids()
    notes: list[str] = []
    bus, child = start_tcm(cfg, argv)
    out: list[can.Message] = []
    try:
        t_log = (frames.t[plant_pos] - frames.t0).tolist()
        msgs = [frames.message(int(p)) for p in plant_pos]
        lead = _LeadIn(frames, plant_pos)
        t_wait = time.monotonic()
        heard = False
        while time.monotonic() - t_wait < EXTERNAL_START_TIMEOUT_S:
            if child.poll() is not None:
                raise ReplayTcmError(f"the TCM command {shlex.join(list(argv))} exited with status "
                                     f"{child.rc} before sending a frame")
            lead.send_due(bus, time.monotonic() - t_wait)
            if any(m.arbitration_id in ids for m in bus.drain()):
                heard = True
                break
            time.sleep(0.001)
        if not heard:
            raise ReplayTcmError(f"no TCM frame heard on {cfg['interface']} {cfg['channel']} within "
                                 f"{EXTERNAL_START_TIMEOUT_S:.0f} s of starting {shlex.join(list(argv))}")
        if progress:
            progress(f"TCM up after {time.monotonic() - t_wait:.2f} s; {lead_in_s:.1f} s lead-in, "
                     f"then replaying {len(plant_pos)} frames")
        lead.final(lead_in_s)
        t_lead = time.monotonic()
        while time.monotonic() - t_lead < lead_in_s:
            lead.send_due(bus, time.monotonic() - t_wait)
            bus.drain()
            time.sleep(0.001)
        notes.append(f"lead-in: the first recorded frame of each plant-side message repeated at its cycle time "
                     f"from the TCM's start until {lead_in_s:.1f} s before the replay (counters continuing "
                     "into the recording), as a rig powered up before the drive")
        start = time.monotonic()
        late = 0.0

        def collect() -> None:
            now_log = time.monotonic() - start
            for m in bus.drain():
                if m.arbitration_id in ids:
                    m.timestamp = frames.t0 + now_log
                    m.channel = None
                    out.append(m)

        held: list[tuple[float, float]] = []           # (log time sent, lateness) of frames > 20 ms late
        for t_rel, m in zip(t_log, msgs):
            target = start + t_rel
            while True:
                d = target - time.monotonic()
                if d <= 0:
                    late = max(late, -d)
                    if -d > 0.02:
                        held.append((t_rel - d, -d))
                    break
                collect()
                if d > 0.002:
                    time.sleep(min(d - 0.001, 0.002))
            bus.send(m)
        end = time.monotonic() + 2 * TICK_S
        while time.monotonic() < end:
            collect()
            time.sleep(0.001)
        notes.append(f"real time: latest frame sent {late * 1e3:.2f} ms after its recorded time; "
                     f"{bus.send_errors} send errors")
        quiet = _tcm_silences(out, frames.t0, held)
        own = [q for q in quiet if q["cause"] == "tcm"]
        if own:
            worst = max(own, key=lambda q: q["gap_ms"])
            notes.append(f"the TCM went quiet {len(own)} time(s) for more than {SILENCE_CYCLES:g} cycles while the "
                         f"player ran on time (worst: {worst['gap_ms']:.0f} ms after t={worst['t_s']:.2f} s)")
    finally:
        child.stop(timeout_s=5.0)
        bus.shutdown()
    return out, notes, late, quiet


def _tcm_silences(out: list[can.Message], t0: float, held: list[tuple[float, float]]) -> list[dict[str, Any]]:
    """Where the TCM's frames stopped for more than SILENCE_CYCLES cycles, as the player collected
    them (``hil.rig.rt_stats.merge_silences``), each with its cause: ``player late`` (the player was
    held off the CPU for half the silence or more then: it could not collect) or ``tcm``."""
    by_id = {m.frame_id: m for m in _db().messages}
    arrivals: dict[str, tuple[list[float], float]] = {}
    for m in out:
        dm = by_id.get(m.arbitration_id)
        if dm is not None and dm.cycle_time:
            arrivals.setdefault(dm.name, ([], dm.cycle_time / 1000.0))[0].append(m.timestamp - t0)
    eps = silence_episodes(arrivals)
    stalls = [(t, late_s * 1e3, "player") for t, late_s in held]
    for ep in eps:
        ep["cause"] = "player late" if stalls_explaining(ep, stalls, TICK_S) else "tcm"
    return eps
