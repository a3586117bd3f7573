"""Real-time health statistics of the rig: period errors, the bus monitor's view of a periodic
message, each node's send log (:class:`TxLog`) and tick log (:class:`TickLog`), and the comparison
of two runs' shifts. :mod:`hil.rig.realtime` lists what the counters mean.
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from dbc import load_database

from hil.rig.rt_clock import _clock

#: a frame sent more than this after its ideal time counts as late
LATE_FRAME_S = 0.001
#: a node off the CPU for longer than this misses enough slots that its receivers' 3-cycle
#: timeouts (30 ms for the 10 ms messages) may fire: the run is then no longer comparable with
#: lockstep (``descheduled`` in the summary says so)
DESCHED_BREAKS_S = 0.02
#: a sender silent for longer than this (or 20 cycles) is "absent", not losing frames
ABSENT_GAP_S = 0.5
#: a sender silent for longer than this many cycles (two slots or more without a frame) went quiet:
#: an external TCM that stalls, restarts or is held off its CPU (``tcm_silences`` of the summary)
SILENCE_CYCLES = 2.5
HIST_EDGES_MS = (0.0, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, math.inf)


def error_stats(errors_s) -> dict[str, Any]:
    """{n, p50, p99, p999, max} in ms of an array of seconds."""
    a = np.asarray(errors_s, dtype=float) * 1e3
    if a.size == 0:
        return {"n": 0, "p50": None, "p99": None, "p999": None, "max": None}
    p50, p99, p999 = np.percentile(a, [50, 99, 99.9])
    return {"n": int(a.size), "p50": round(float(p50), 4), "p99": round(float(p99), 4),
            "p999": round(float(p999), 4), "max": round(float(a.max()), 4)}


def histogram(errors_s) -> dict[str, Any]:
    a = np.asarray(errors_s, dtype=float) * 1e3
    counts, _ = np.histogram(a, bins=np.array(HIST_EDGES_MS))
    below = int((a < 0).sum())
    return {"edges_ms": [e if math.isfinite(e) else "inf" for e in HIST_EDGES_MS], "counts": counts.tolist(),
            "below_0": below}


def slots_missing(ideal_s, cycle_s: float) -> int:
    """Schedule slots skipped between consecutive ideal send times."""
    t = np.asarray(ideal_s, dtype=float)
    if t.size < 2:
        return 0
    gaps = np.rint(np.diff(t) / cycle_s).astype(int) - 1
    return int(gaps[gaps > 0].sum())


def analyse_arrivals(t_s, cycle_s: float) -> dict[str, Any]:
    """A periodic message as the bus monitor saw it: jitter against a fitted schedule, lost slots.

    The arrivals are split where the sender was silent for more than ``max(ABSENT_GAP_S, 20
    cycles)`` (absent: stopped, restarting); in each segment the schedule ``a + n * cycle * (1 +
    drift)`` is fitted (least squares over the slot numbers ``n``, then shifted to the earliest
    frame): ``jitter`` is each frame's lateness against it, ``lost`` the slots without a frame.
    """
    t = np.sort(np.asarray(t_s, dtype=float))
    out: dict[str, Any] = {"frames": int(t.size), "lost": 0, "absent": 0, "absent_s": 0.0,
                           "max_gap_ms": None, "jitter_ms": error_stats([])}
    if t.size < 2:
        return out
    gaps = np.diff(t)
    out["max_gap_ms"] = round(float(gaps.max()) * 1e3, 3)
    split = np.nonzero(gaps > max(ABSENT_GAP_S, 20 * cycle_s))[0]
    out["absent"] = int(split.size)
    out["absent_s"] = round(float(gaps[split].sum()), 3)
    jit = []
    lost = 0
    for seg in np.split(t, split + 1):
        if seg.size < 2:
            continue
        # slots: first to the nearest cycle, then again against the fitted schedule's early edge,
        # so that a frame up to 0.9 cycle late keeps its own slot (frames are late, never early)
        n = np.rint((seg - seg[0]) / cycle_s)
        for _ in range(2):
            if n[-1] > 0:
                slope, icpt = np.polyfit(n, seg, 1)
            else:
                slope, icpt = cycle_s, seg[0]
            r = seg - (icpt + slope * n)
            base = float(np.percentile(r, 1))
            n = np.floor((seg - icpt - base) / slope + 0.1)
            n -= n[0]
        r = seg - (icpt + slope * n)
        r = r - r.min()
        jit.append(r)
        lost += int(n[-1] + 1 - np.unique(n).size)
    out["lost"] = lost
    if jit:
        out["jitter_ms"] = error_stats(np.concatenate(jit))
    return out


def silences(t_s, cycle_s: float, min_cycles: float = SILENCE_CYCLES) -> list[tuple[float, float]]:
    """Where a periodic sender went quiet: ``(t_last_s, gap_s)`` for each gap between consecutive
    frames longer than ``min_cycles`` cycles, ``t_last_s`` being the last frame before it."""
    t = np.sort(np.asarray(t_s, dtype=float))
    if t.size < 2 or cycle_s <= 0:
        return []
    gaps = np.diff(t)
    idx = np.flatnonzero(gaps > min_cycles * cycle_s)
    return [(float(t[i]), float(gaps[i])) for i in idx]


def merge_silences(per_message: dict[str, list[tuple[float, float]]]) -> list[dict[str, Any]]:
    """One episode per time the sender went quiet, over all its messages (a stalled node silences
    them together): ``t_s`` (first message's last frame), ``gap_ms`` (the longest message gap),
    ``messages`` (those that went quiet), in time order; intervals that overlap are one episode."""
    spans = sorted((t, t + g, name) for name, lst in per_message.items() for t, g in lst)
    out: list[dict[str, Any]] = []
    end = -math.inf
    for lo, hi, name in spans:
        if out and lo <= end:
            ep = out[-1]
            ep["gap_ms"] = max(ep["gap_ms"], round((hi - lo) * 1e3, 1))
            if name not in ep["messages"]:
                ep["messages"].append(name)
            end = max(end, hi)
        else:
            out.append({"t_s": round(lo, 3), "gap_ms": round((hi - lo) * 1e3, 1), "messages": [name]})
            end = hi
    return out


def silence_episodes(arrivals: dict[str, tuple[Sequence[float], float]]) -> list[dict[str, Any]]:
    """:func:`merge_silences` of one sender's messages, ``{name: (arrival times, cycle_s)}``."""
    return merge_silences({name: silences(ts, cyc) for name, (ts, cyc) in arrivals.items()})


def stalls_explaining(episode: dict[str, Any], stalls: Iterable[tuple[float, float, str]],
                      slack_s: float) -> list[str]:
    """Who, of ``stalls`` ``(t_s, stall_ms, who)``, explains a silence ``episode``: a stall within
    it (``slack_s`` either side) for half its gap or more. A shorter one is no cause (a new
    process's start-up holding the plant off for 25 ms is no cause of a 3 s silence)."""
    lo, hi = episode["t_s"], episode["t_s"] + episode["gap_ms"] * 1e-3
    return [who for t, ms, who in stalls if lo - slack_s <= t <= hi + slack_s and ms >= 0.5 * episode["gap_ms"]]


class TxLog:
    """Send times of one node's periodic frames against their ideal absolute schedule."""

    def __init__(self, db=None) -> None:
        db = db or load_database()
        self.by_id = {m.frame_id: (m.name, (m.cycle_time or 0) / 1000.0) for m in db.messages}
        self.ideal: dict[str, list[float]] = {}
        self.err: dict[str, list[float]] = {}

    def add(self, arbitration_id: int, ideal: float, actual: float) -> None:
        name, cycle = self.by_id.get(arbitration_id, (hex(arbitration_id), 0.0))
        if not cycle:
            return
        self.ideal.setdefault(name, []).append(ideal)
        self.err.setdefault(name, []).append(actual - ideal)

    def window(self, lo: float, hi: float) -> TxLog:
        """The frames whose ideal time lies in [lo, hi]."""
        w = TxLog.__new__(TxLog)
        w.by_id, w.ideal, w.err = self.by_id, {}, {}
        for name, ts in self.ideal.items():
            t = np.asarray(ts)
            sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
            w.ideal[name] = t[sel].tolist()
            w.err[name] = np.asarray(self.err[name])[sel].tolist()
        return w

    def cycle(self, name: str) -> float:
        return next((c for n, c in self.by_id.values() if n == name), 0.0)

    def per_message(self) -> dict[str, dict[str, Any]]:
        res = {}
        for name in sorted(self.err):
            e = self.err[name]
            d = error_stats(e)
            d["late"] = int((np.asarray(e) > LATE_FRAME_S).sum())
            d["skipped_slots"] = slots_missing(self.ideal[name], self.cycle(name))
            res[name] = d
        return res

    def to_json(self, t_offset: float = 0.0) -> dict[str, Any]:
        return {name: {"ideal": [round(t + t_offset, 6) for t in self.ideal[name]],
                       "err_us": [round(e * 1e6, 2) for e in self.err[name]]} for name in self.err}

    @classmethod
    def from_json(cls, doc: dict[str, Any], t_offset: float = 0.0) -> TxLog:
        w = cls()
        for name, d in doc.items():
            w.ideal[name] = [t + t_offset for t in d["ideal"]]
            w.err[name] = [e * 1e-6 for e in d["err_us"]]
        return w


class TickLog:
    """Per tick: release time, wake latency, step time, overrun (ready after the release time),
    ticks skipped before it, how far behind its schedule the loop was then, and how much of its
    lateness was spent off the CPU (``desched``).

    ``desched``: the tick's lateness (step done after its first missed release time) minus the CPU
    time the thread used since the previous tick (``time.thread_time``). A step that is slow on
    the CPU is late with CPU to show for it (desched 0: our code); a process that was not running
    (descheduled by a busy or stalled machine, stopped, a timer that fired late) is late without
    (desched ~ the lateness: the machine, not our code). A lower bound: the spin and the step
    count as CPU even when they were not what made the tick late.
    """

    FIELDS = ("t", "wake_late", "step", "over", "skipped", "behind", "late", "desched")

    def __init__(self, cpu_clock: Callable[[], float] = time.thread_time, clock: Callable[[], float] = _clock) -> None:
        self.t: list[float] = []
        self.wake_late: list[float] = []
        self.step: list[float] = []
        self.over: list[float] = []
        self.skipped_: list[int] = []
        self.behind: list[float] = []
        self.desched: list[float] = []
        self.late: list[float] = []
        self.cpu_clock = cpu_clock
        self.clock = clock
        self._cpu_last: float | None = None
        self._end_last: float | None = None

    @property
    def skipped(self) -> int:
        return sum(self.skipped_)

    def add(self, release: float, wake_late: float, step: float, over: float, skipped: int, behind: float) -> None:
        """Called when the tick's frames are out (its CPU time and end are read here)."""
        cpu, end = self.cpu_clock(), self.clock()
        used = 0.0 if self._cpu_last is None else cpu - self._cpu_last
        ready = release + over
        first = ready - step - behind if skipped else release      # the first release it missed
        # lateness that built up since the previous tick ended (a stall that made the previous
        # tick late is that tick's, not counted again in the ticks it skipped)
        late = ready - (first if self._end_last is None else max(first, self._end_last))
        self._cpu_last, self._end_last = cpu, end
        self.t.append(release)
        self.wake_late.append(wake_late)
        self.step.append(step)
        self.over.append(over)
        self.skipped_.append(skipped)
        self.behind.append(behind)
        self.late.append(late)
        self.desched.append(max(0.0, late - used))

    def episodes(self, min_s: float, t_offset: float = 0.0) -> list[dict[str, float]]:
        """Ticks that were late by more than ``min_s`` off the CPU: {t_s, desched_ms, late_ms}."""
        return [{"t_s": round(t + t_offset, 3), "desched_ms": round(d * 1e3, 1), "late_ms": round(lt * 1e3, 1)}
                for t, d, lt in zip(self.t, self.desched, self.late) if d > min_s]

    def summary(self, physics_step_s: float, lo: float = -math.inf, hi: float = math.inf) -> dict[str, Any]:
        t = np.asarray(self.t)
        sel = (t >= lo - 1e-9) & (t <= hi + 1e-9)
        over = np.asarray(self.over)[sel]
        pos = over[over > 0]
        behind = np.asarray(self.behind)[sel]
        desched = np.asarray(self.desched)[sel]
        return {"ticks": int(sel.sum()), "overruns": int(pos.size),
                "overruns_over_physics_step": int((over > physics_step_s).sum()),
                "overrun_max_ms": round(float(pos.max()) * 1e3, 4) if pos.size else 0.0,
                "skipped_ticks": int(np.asarray(self.skipped_, dtype=int)[sel].sum()) if sel.any() else 0,
                "max_behind_ms": round(float(behind.max()) * 1e3, 3) if behind.size else 0.0,
                "descheduled_max_ms": round(float(desched.max()) * 1e3, 3) if desched.size else 0.0,
                "descheduled_over_timeout": int((desched > DESCHED_BREAKS_S).sum()),
                "wake_latency_ms": error_stats(np.asarray(self.wake_late)[sel]),
                "step_ms": error_stats(np.asarray(self.step)[sel])}

    def to_json(self, t_offset: float = 0.0) -> dict[str, list]:
        return {"t": [round(x + t_offset, 6) for x in self.t],
                **{f: [round(x, 7) for x in getattr(self, f)] for f in ("wake_late", "step", "over", "behind", "late", "desched")},
                "skipped": self.skipped_}

    @classmethod
    def from_json(cls, doc: dict[str, list], t_offset: float = 0.0) -> TickLog:
        tl = cls()
        tl.t = [x + t_offset for x in doc["t"]]
        for f in ("wake_late", "step", "over", "behind"):
            setattr(tl, f, list(doc[f]))
        tl.desched = list(doc.get("desched", [0.0] * len(tl.t)))
        tl.late = list(doc.get("late", [0.0] * len(tl.t)))
        tl.skipped_ = list(doc["skipped"])
        return tl


def shift_agreement(shifts, reference, tolerance: float = 0.10) -> list[str]:
    """What differs between two runs' shift tables (``summary["shifts"]``): the sequence of
    (from, to, kind), and each shift's start time and duration beyond ``tolerance`` (relative)
    of the reference's. Empty when they agree."""
    seq = [(s["from_gear"], s["to_gear"], s["kind"]) for s in shifts]
    ref = [(s["from_gear"], s["to_gear"], s["kind"]) for s in reference]
    if seq != ref:
        return [f"shift sequence {seq} differs from the reference {ref}"]
    out = []
    for s, r in zip(shifts, reference):
        for key in ("t_start_s", "duration_s"):
            a, b = s.get(key), r.get(key)
            if a is None or b is None:
                if a != b:
                    out.append(f"{r['from_gear']}-{r['to_gear']} {key}: {a} vs reference {b}")
            elif abs(a - b) > tolerance * abs(b):
                out.append(f"{r['from_gear']}-{r['to_gear']} {key}: {a} vs reference {b} "
                           f"({100 * (a - b) / b:+.1f} %, tolerance {100 * tolerance:.0f} %)")
    return out
