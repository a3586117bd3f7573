"""``dct-hil replay-tcm``: did my TCM change its behaviour? Process replay for a TCM.

    dct-hil replay-tcm tests/data/ref_case1_launch.log.gz
    dct-hil replay-tcm drive.blf --set tcm.upshift.torque_phase_s=0.3       # a calibration change
    dct-hil replay-tcm drive.blf --tcm-command "./my_tcm" -i socketcan -c vcan0

A recorded drive holds both sides of the bus. The frames of every message the DBC says a
node other than the TCM sends (ECM, ABS, GSM and the HIL sensor frames) are fed, with their
recorded timing, into a TCM; what the TCM sends is recorded and compared with the TCM frames
of the recording:

* **our TCM** (the default) runs in lockstep with the log: it steps at the times the recorded
  TCM sent its frames (every 10 ms from the first frame if the log has none) and hears every
  plant-side frame recorded up to that instant. On a log made by ``dct-hil run`` the replayed
  frames are byte-identical unless the TCM's code or calibration changed.
* **an external TCM** (``--tcm-command``) runs as a process on a bus that crosses processes
  (``udp_multicast`` inside a private network namespace, ``socketcan``); the plant-side
  frames are played onto the bus in real time and the TCM's frames are stamped on arrival.
  Real time cannot be byte-exact: an external TCM is judged with looser defaults
  (:func:`external_tolerances`: 50 ms, 5 % of a signal's range, 5 frames).

The comparison (every signal of the TCM's messages except CRC and counter):

* the **first divergence**: the earliest recorded TCM frame whose signal differs from the
  replayed one by more than the signal's tolerance at every replayed frame within
  ``time_tol_s`` of it (time, message, signal, recorded and replayed values); per signal the
  number of diverging frames and the largest difference;
* **shift events** from TCM_Status as each TCM reported them (a shift starts when TargetGear
  differs from CurrentGear, both gears 1-7, and ends when CurrentGear reaches that target),
  matched one to one in order by gear pair: start-time and duration differences;
* **pass/fail**: pass when no signal diverges, every shift is matched, and every matched
  shift starts and lasts within ``shift_tol_s`` of the recorded one.

Exit status 0 pass, 1 fail, 2 unusable input (a clear message, no traceback).
"""
from __future__ import annotations

import math
import os
import shlex
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Sequence

import can
import numpy as np

from hil.logs.io import FLAG_ERR, FLAG_EXT, FLAG_RTR, Frames, frames_from_messages, read_frames
from hil.rig.rt_stats import SILENCE_CYCLES, silence_episodes, stalls_explaining

__all__ = ["ReplayTcmError", "Tolerances", "ShiftEvent", "ReplayReport", "split_log", "replay_ours",
           "replay_external", "compare", "status_shifts", "replay_tcm"]

TICK_S = 0.01
#: a replayed shift is matched with a recorded one of the same gear pair whose start is this close
MATCH_WINDOW_S = 1.0
#: default tolerance of a scaled signal: this fraction of its DBC range (enums and counts: exact)
DEFAULT_REL_TOL = 0.01
#: an external TCM is heard once before the replay starts; it must answer within this time
EXTERNAL_START_TIMEOUT_S = 30.0
#: an external TCM hears the drive's first frames repeated this long before the replay starts
LEAD_IN_S = 1.5


class ReplayTcmError(Exception):
    """A log or option replay-tcm cannot use; the message names the file or the option."""


@dataclass
class Tolerances:
    #: signal -> largest absolute difference (DBC units) that is not a divergence
    signal_abs: dict[str, float] = field(default_factory=dict)
    #: a recorded frame matches any replayed frame within this time of it
    time_tol_s: float = 0.0
    #: largest start-time and duration difference of a matched shift
    shift_tol_s: float = 0.05
    #: signals are compared from this time (log seconds from the first frame) on
    skip_s: float = 0.0
    #: a signal fails only when more of its frames than this diverge (the first divergence is
    #: reported either way)
    max_frames: int = 0
    #: default tolerance of a signal with a scale: this fraction of its DBC range
    rel_tol: float = DEFAULT_REL_TOL


@dataclass
class ShiftEvent:
    from_gear: int
    to_gear: int
    t_start_s: float
    duration_s: float | None       # None: did not end in the log


@dataclass
class ReplayReport:
    path: str
    tcm: str
    frames_fed: int
    recorded_tcm_frames: int
    replayed_tcm_frames: int
    identical_frames: int | None
    first_divergence: dict[str, Any] | None
    divergences: list[dict[str, Any]]
    recorded_shifts: list[ShiftEvent]
    replayed_shifts: list[ShiftEvent]
    shift_matches: list[dict[str, Any]]
    failures: list[str]
    tolerances: Tolerances
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    #: how late the latest plant-side frame went out in a real-time replay [ms] (None in lockstep):
    #: beyond the receivers' timeouts (30 ms) the TCM under test saw a gap that is the machine's
    replay_late_max_ms: float | None = None
    #: a real-time replay's TCM silences (its frames stopped for more than 2.5 cycles), each with
    #: ``t_s``, ``gap_ms``, ``messages`` and ``cause`` (``player late`` or ``tcm``); None in lockstep
    tcm_silences: list[dict[str, Any]] | None = None

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["passed"] = self.passed
        return d


# --------------------------------------------------------------------------
# the log, split by sender
# --------------------------------------------------------------------------

def _db():
    from dbc import load_database
    return load_database()


def tcm_frame_ids(db=None) -> set[int]:
    db = db or _db()
    return {m.frame_id for m in db.messages if "TCM" in m.senders}


def split_log(frames: Frames, db=None) -> tuple[np.ndarray, np.ndarray]:
    """Positions of (plant-side frames, TCM frames): by the DBC sender of each frame's id.

    Frames with an id not in the DBC (and error or remote frames) are plant-side: the TCM
    saw them on the bus too, so it hears them in the replay."""
    ids = np.fromiter(tcm_frame_ids(db), dtype=np.uint32)
    is_tcm = np.isin(frames.can_id, ids) & ((frames.flags & (FLAG_EXT | FLAG_RTR | FLAG_ERR)) == 0)
    return np.flatnonzero(~is_tcm), np.flatnonzero(is_tcm)


# --------------------------------------------------------------------------
# replay into our TCM (lockstep with the log's timing)
# --------------------------------------------------------------------------

def tick_times(frames: Frames, tcm_pos: np.ndarray) -> np.ndarray:
    """When the replayed TCM steps (log seconds): when the recorded TCM sent TCM_ClutchCmd,
    else every 10 ms from the first frame to the last."""
    db = _db()
    cmd_id = db.get_message_by_name("TCM_ClutchCmd").frame_id
    if len(tcm_pos):
        t = frames.t[tcm_pos][frames.can_id[tcm_pos] == cmd_id]
        if len(t):
            return np.sort(t)
    if not len(frames):
        return np.zeros(0)
    n = int(math.floor((frames.t[-1] - frames.t0) / TICK_S + 1e-9)) + 1
    return frames.t0 + TICK_S * np.arange(n)


def replay_ours(frames: Frames, plant_pos: np.ndarray, ticks: np.ndarray, cal=None,
                tcm_pos: np.ndarray | None = None) -> list[can.Message]:
    """Our TCM stepped at ``ticks`` (log seconds), hearing the plant-side frames at or before each.

    The TCM's clock is the tick's 10 ms slot counted from the first tick (the TCM starts then), so a tick
    jittered by a real-time recording still makes exactly one control cycle; a replayed frame
    carries the time its recorded counterpart (same message, same slot; ``tcm_pos``) has, else
    the tick's."""
    from tcm.calibration import load_calibration
    from tcm.node import TcmNode
    tcm = TcmNode(cal or load_calibration())
    stamps: dict[tuple[int, int], float] = {}
    if tcm_pos is not None and len(ticks):
        t_tcm = frames.t[tcm_pos]
        near = np.clip(np.searchsorted(ticks, t_tcm), 1, len(ticks) - 1) if len(ticks) > 1 else np.zeros(len(t_tcm), int)
        if len(ticks) > 1:
            near = np.where(np.abs(ticks[near - 1] - t_tcm) <= np.abs(ticks[near] - t_tcm), near - 1, near)
        for fid, k, t in zip(frames.can_id[tcm_pos].tolist(), near.tolist(), t_tcm.tolist()):
            stamps.setdefault((fid, k), t)
    t_plant = frames.t[plant_pos]
    order = np.argsort(t_plant, kind="stable")
    plant_pos, t_plant = plant_pos[order], t_plant[order]
    ends = np.searchsorted(t_plant, ticks, side="right")
    out: list[can.Message] = []
    a = 0
    last_slot = -1
    for i, (t_tick, b) in enumerate(zip(ticks.tolist(), ends.tolist())):
        slot = int(round((t_tick - ticks[0]) / TICK_S))
        if slot <= last_slot:       # two recorded ticks in one slot (a late tick caught up)
            slot = last_slot + 1
        last_slot = slot
        now = slot * TICK_S
        heard = [frames.message(int(p)) for p in plant_pos[a:b]]
        a = b
        for m in tcm.step(now, heard):
            m.timestamp = stamps.get((m.arbitration_id, i), t_tick)
            out.append(m)
    return out


# --------------------------------------------------------------------------
# replay into an external TCM (real time on a bus)
# --------------------------------------------------------------------------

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


def replay_external(frames: Frames, plant_pos: np.ndarray, argv: Sequence[str], cfg: dict[str, Any],
                    progress: Callable[[str], None] | None = None,
                    lead_in_s: float = LEAD_IN_S) -> tuple[list[can.Message], list[str], float, list[dict]]:
    """Start ``argv`` as the TCM on ``cfg``'s bus, play the plant-side frames in real time,
    return the TCM's frames stamped with log time (arrival), notes on the run, how late the
    latest plant-side frame went out [s], and where the TCM went quiet (:func:`_tcm_silences`)."""
    from hil.rig.buses import BusError, NodeBus
    from hil.rig.rt_options import RealtimeError
    from hil.rig.rt_tcm import _TcmChild
    ids = tcm_frame_ids()
    notes: list[str] = []
    try:
        bus = NodeBus(cfg, "replay-tcm")
    except BusError as e:
        raise ReplayTcmError(str(e)) from None
    child = None
    out: list[can.Message] = []
    try:
        try:
            child = _TcmChild(list(argv), cfg, None, None, "external: " + shlex.join(list(argv)))
        except RealtimeError as e:
            raise ReplayTcmError(str(e)) from None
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
        if child is not None:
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


# --------------------------------------------------------------------------
# the comparison
# --------------------------------------------------------------------------

def default_tolerance(sig, rel_tol: float = DEFAULT_REL_TOL) -> float:
    """Exact for enums and flags; ``rel_tol`` of the DBC range (at least one step) for a value."""
    if sig.choices or sig.length == 1:
        return 0.0
    lo, hi = sig.minimum, sig.maximum
    if lo is None or hi is None or hi <= lo:
        return float(abs(sig.scale))
    return max(float(abs(sig.scale)), rel_tol * (hi - lo))


def status_shifts(t: np.ndarray, current: np.ndarray, target: np.ndarray) -> list[ShiftEvent]:
    """Shifts as a TCM reports them in TCM_Status (see the module docstring)."""
    out: list[ShiftEvent] = []
    gears = set(range(1, 8))
    n = len(t)
    i = 0
    while i < n:
        g, tg = int(current[i]), int(target[i])
        if g in gears and tg in gears and tg != g:
            j = i
            while j < n and int(current[j]) == g and int(target[j]) == tg:
                j += 1
            if j < n and int(current[j]) == tg:
                out.append(ShiftEvent(g, tg, round(float(t[i]), 4), round(float(t[j] - t[i]), 4)))
            elif j >= n:
                out.append(ShiftEvent(g, tg, round(float(t[i]), 4), None))
            i = max(j, i + 1)
            continue
        i += 1
    return out


def match_shifts(rec: list[ShiftEvent], rep: list[ShiftEvent], tol_s: float) -> tuple[list[dict], list[str]]:
    matches, failures = [], []
    used = set()
    for r in rec:
        cand = [k for k, p in enumerate(rep) if k not in used and (p.from_gear, p.to_gear) == (r.from_gear, r.to_gear)
                and abs(p.t_start_s - r.t_start_s) <= MATCH_WINDOW_S]
        pair = f"{r.from_gear}-{r.to_gear}"
        if not cand:
            failures.append(f"shift {pair} at {r.t_start_s:.3f} s: no replayed {pair} shift within {MATCH_WINDOW_S:.1f} s")
            matches.append({"pair": pair, "recorded_start_s": r.t_start_s, "replayed_start_s": None,
                            "start_diff_s": None, "recorded_duration_s": r.duration_s,
                            "replayed_duration_s": None, "duration_diff_s": None, "ok": False})
            continue
        k = min(cand, key=lambda c: abs(rep[c].t_start_s - r.t_start_s))
        used.add(k)
        p = rep[k]
        ds = round(p.t_start_s - r.t_start_s, 4)
        dd = None if p.duration_s is None or r.duration_s is None else round(p.duration_s - r.duration_s, 4)
        ok = abs(ds) <= tol_s + 1e-9 and (dd is None and p.duration_s == r.duration_s or
                                          dd is not None and abs(dd) <= tol_s + 1e-9)
        if not ok:
            failures.append(f"shift {pair} at {r.t_start_s:.3f} s: starts {ds * 1e3:+.0f} ms, lasts "
                            + ("(did not end)" if dd is None else f"{dd * 1e3:+.0f} ms") +
                            f" against the recording (tolerance {tol_s * 1e3:.0f} ms)")
        matches.append({"pair": pair, "recorded_start_s": r.t_start_s, "replayed_start_s": p.t_start_s,
                        "start_diff_s": ds, "recorded_duration_s": r.duration_s,
                        "replayed_duration_s": p.duration_s, "duration_diff_s": dd, "ok": ok})
    for k, p in enumerate(rep):
        if k not in used:
            failures.append(f"extra shift {p.from_gear}-{p.to_gear} at {p.t_start_s:.3f} s in the replay")
    return matches, failures


def _window_diff(t_rec: np.ndarray, v_rec: np.ndarray, t_rep: np.ndarray, v_rep: np.ndarray,
                 time_tol_s: float, continuous: bool) -> np.ndarray:
    """Per recorded frame, how far its value is from the replayed signal.

    Without a time tolerance: from the replayed frame sent last at or before it. With one: the
    replayed frames within ``time_tol_s`` of it count too -- for an enum or flag the distance is
    the smallest over them (the same state a little earlier or later), for a continuous signal it
    is the distance from the band between their smallest and largest value (the replayed curve
    passes through the recorded value within the time tolerance). Inf when nothing was replayed."""
    j = np.searchsorted(t_rep, t_rec, side="right") - 1          # last replayed frame at or before
    best = np.full(len(t_rec), np.inf)
    valid = j >= 0
    best[valid] = np.abs(v_rec[valid] - v_rep[j[valid]])
    if time_tol_s <= 0 or not len(t_rep):
        return best
    lo = np.searchsorted(t_rep, t_rec - time_tol_s - 1e-9, side="left")
    hi = np.searchsorted(t_rep, t_rec + time_tol_s + 1e-9, side="right")
    vmin = np.where(valid, v_rep[np.maximum(j, 0)], np.inf)
    vmax = np.where(valid, v_rep[np.maximum(j, 0)], -np.inf)
    for k in range(int(np.max(hi - lo))):
        idx = lo + k
        ok = idx < hi
        v = v_rep[np.minimum(idx, len(t_rep) - 1)]
        best = np.minimum(best, np.where(ok, np.abs(v_rec - v), np.inf))
        vmin = np.where(ok, np.minimum(vmin, v), vmin)
        vmax = np.where(ok, np.maximum(vmax, v), vmax)
    if continuous:
        band = np.maximum(np.maximum(vmin - v_rec, v_rec - vmax), 0.0)
        best = np.minimum(best, np.where(np.isfinite(vmin), band, np.inf))
    return best


def compare(recorded: Frames, replayed: Frames, tol: Tolerances, db=None) -> tuple[dict | None, list[dict], list[str]]:
    """First divergence, per-signal divergences and failure lines of replayed vs recorded TCM frames."""
    from hil.logs.decode import decode_frames
    from hil.logs.signal_table import _is_e2e
    db = db or _db()
    names = [m.name for m in db.messages if "TCM" in m.senders]
    rec = decode_frames(recorded, db, names).messages
    rep = decode_frames(replayed, db, names).messages
    divergences: list[dict] = []
    failures: list[str] = []
    first = None
    for name in names:
        if name not in rec:
            continue
        if name not in rep:
            failures.append(f"{name}: the recording has {len(rec[name].t)} frames, the replayed TCM sent none")
            continue
        r, p = rec[name], rep[name]
        order = np.argsort(p.t, kind="stable")
        for sig in db.get_message_by_name(name).signals:
            if _is_e2e(sig.name):
                continue
            tol_v = tol.signal_abs.get(sig.name, default_tolerance(sig, tol.rel_tol))
            d = _window_diff(r.t, r.phys[sig.name], p.t[order], p.phys[sig.name][order], tol.time_tol_s,
                             continuous=not (sig.choices or sig.length == 1))
            bad = np.flatnonzero((d > tol_v + 1e-9) & (r.t - recorded.t0 >= tol.skip_s - 1e-9))
            if not len(bad):
                continue
            i = int(bad[0])
            j = int(np.searchsorted(p.t[order], r.t[i], side="right")) - 1
            finite = d[np.isfinite(d)]
            entry = {"message": name, "signal": sig.name, "t_s": round(float(r.t[i] - recorded.t0), 4),
                     "recorded": float(r.phys[sig.name][i]),
                     "replayed": None if j < 0 else float(p.phys[sig.name][order][j]),
                     "tolerance": tol_v, "frames": int(len(bad)), "of_frames": int(len(r.t)),
                     "max_abs_diff": float(np.max(finite)) if len(finite) else None, "unit": sig.unit or ""}
            divergences.append(entry)
            if first is None or entry["t_s"] < first["t_s"]:
                first = entry
    divergences.sort(key=lambda e: e["t_s"])
    for e in divergences:
        if e["frames"] <= tol.max_frames:
            continue
        failures.append(f"{e['message']}.{e['signal']} diverges in {e['frames']} of {e['of_frames']} frames from "
                        f"t={e['t_s']:.3f} s (recorded {e['recorded']:g}, replayed {e['replayed']}; "
                        f"tolerance {e['tolerance']:g} {e['unit']})".rstrip())
    return first, divergences, failures


def external_tolerances() -> Tolerances:
    """Defaults for an external TCM in real time. Its control cycle is not in phase with the
    recording's, so now and then it acts on a frame one cycle older or newer than the recorded TCM
    did; its integrators (launch and slip control) then drift a few per cent from the recording
    while the TCM behaves the same (measured with our own TCM as the external one: forces within
    5 % of their range, states within 50 ms). Its 1.5 s lead-in also starts it warm."""
    return Tolerances(time_tol_s=0.05, skip_s=0.1, max_frames=5, rel_tol=0.05)


def _status_shifts_of(frames: Frames, t0: float, db) -> list[ShiftEvent]:
    from hil.logs.decode import decode_frames
    st = decode_frames(frames, db, ["TCM_Status"]).messages.get("TCM_Status")
    if st is None:
        return []
    order = np.argsort(st.t, kind="stable")
    return status_shifts(st.t[order] - t0, st.phys["CurrentGear"][order], st.phys["TargetGear"][order])


def replay_tcm(path: str | os.PathLike, *, tcm_command: Sequence[str] | None = None, cfg: dict | None = None,
               cal=None, tol: Tolerances | None = None, replayed_log: str | None = None,
               progress: Callable[[str], None] | None = None) -> ReplayReport:
    frames = read_frames(path)
    db = _db()
    if not len(frames):
        raise ReplayTcmError(f"{path}: no CAN frames in the log")
    plant_pos, tcm_pos = split_log(frames, db)
    if not len(tcm_pos):
        raise ReplayTcmError(f"{path}: the log has no TCM frames (TCM_ClutchCmd, TCM_TorqueRequest, TCM_Status) "
                             "to compare with: record the TCM's side of the bus too")
    if not len(plant_pos):
        raise ReplayTcmError(f"{path}: the log has only TCM frames: nothing to feed the TCM")
    notes = [f"{p}" for p in frames.problems[:5]]
    if frames.n_problems > 5:
        notes.append(f"... {frames.n_problems - 5} more unreadable lines/frames skipped")
    t_wall = time.perf_counter()
    if tcm_command:
        tol = tol or external_tolerances()
        got, more, late_s, quiet = replay_external(frames, plant_pos, tcm_command, cfg or {}, progress)
        notes += more
        label = "external: " + shlex.join(list(tcm_command))
    else:
        tol = tol or Tolerances()
        got = replay_ours(frames, plant_pos, tick_times(frames, tcm_pos), cal, tcm_pos)
        label = "ours (lockstep with the log)"
        late_s, quiet = None, None
    wall = time.perf_counter() - t_wall
    recorded = frames.select(tcm_pos)
    replayed = frames_from_messages(got, f"{path} (replayed)")
    if replayed_log:
        from hil.logs.io import write_frames
        write_frames(got, replayed_log)
    identical = None
    if not tcm_command:
        identical = 0
        for fid in np.unique(recorded.can_id).tolist():     # per message, in time order
            a = recorded.data[np.flatnonzero(recorded.can_id == fid)[np.argsort(recorded.t[recorded.can_id == fid], kind="stable")], :8]
            b = replayed.data[np.flatnonzero(replayed.can_id == fid)[np.argsort(replayed.t[replayed.can_id == fid], kind="stable")], :8]
            n = min(len(a), len(b))
            identical += int(np.count_nonzero(np.all(a[:n] == b[:n], axis=1)))
    first, divs, failures = compare(recorded, replayed, tol, db)
    rec_sh = _status_shifts_of(recorded, frames.t0, db)
    rep_sh = _status_shifts_of(replayed, frames.t0, db)
    matches, shift_fail = match_shifts(rec_sh, rep_sh, tol.shift_tol_s)
    if not got:
        failures.insert(0, "the replayed TCM sent no frames")
    return ReplayReport(str(path), label, int(len(plant_pos)), int(len(tcm_pos)), len(got), identical, first,
                        divs, rec_sh, rep_sh, matches, failures + shift_fail, tol, round(wall, 3), notes,
                        None if late_s is None else round(late_s * 1e3, 2), quiet)


def format_report(r: ReplayReport) -> str:
    lines = [f"replay-tcm {r.path}: TCM {r.tcm}",
             f"fed {r.frames_fed} plant-side frames; TCM frames: recorded {r.recorded_tcm_frames}, "
             f"replayed {r.replayed_tcm_frames}" + (f", byte-identical {r.identical_frames}" if r.identical_frames is not None else "")
             + f" ({r.wall_s:.2f} s)",
             f"tolerances: time {r.tolerances.time_tol_s * 1e3:.0f} ms, shifts {r.tolerances.shift_tol_s * 1e3:.0f} ms, "
             + (f"signals from t={r.tolerances.skip_s:g} s, " if r.tolerances.skip_s else "")
             + (f"up to {r.tolerances.max_frames} diverging frames per signal, " if r.tolerances.max_frames else "") +
             f"signals {r.tolerances.rel_tol:.0%} of DBC range unless set (enums exact)"]
    if r.first_divergence:
        e = r.first_divergence
        within = " (within --max-frames)" if e["frames"] <= r.tolerances.max_frames else ""
        lines.append(f"first divergence: t={e['t_s']:.3f} s {e['message']}.{e['signal']}: recorded {e['recorded']:g}, "
                     f"replayed {e['replayed']} {e['unit']}".rstrip() + f", {e['frames']} frames{within}")
    else:
        lines.append("first divergence: none")
    if r.shift_matches or r.replayed_shifts:
        lines.append(f"{'shift':>6} {'rec_start_s':>11} {'rep_start_s':>11} {'d_start_ms':>10} {'rec_dur_s':>9} "
                     f"{'rep_dur_s':>9} {'d_dur_ms':>8}  ok")

        def f(v, fmt, scale=1.0):
            return "-" if v is None else format(v * scale, fmt)
        for m in r.shift_matches:
            lines.append(f"{m['pair']:>6} {f(m['recorded_start_s'], '11.3f')} {f(m['replayed_start_s'], '11.3f')} "
                         f"{f(m['start_diff_s'], '10.0f', 1e3)} {f(m['recorded_duration_s'], '9.3f')} "
                         f"{f(m['replayed_duration_s'], '9.3f')} {f(m['duration_diff_s'], '8.0f', 1e3)}  "
                         f"{'yes' if m['ok'] else 'NO'}")
    for n in r.notes:
        lines.append(f"note: {n}")
    for fl in r.failures[:20]:
        lines.append(f"FAIL: {fl}")
    if len(r.failures) > 20:
        lines.append(f"FAIL: ... {len(r.failures) - 20} more")
    lines.append("PASS" if r.passed else f"FAIL ({len(r.failures)} findings)")
    return "\n".join(lines)


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
