"""Shifts and launches found from the plant's truth, for any TCM: what the clutches and the
synchronizers did (trace columns locked_c*, sync_p*, force_c*_set_n), not what TCM_Status says.

- A *lock* is a stretch of frames with a clutch locked while its shaft's synchronizer holds a gear
  (1..6, R); locks of the same clutch in the same gear follow one another (a slip in between) as
  one drive in that gear.
- A *launch*: the drive's first lock; a lock after the car was at rest (FROM_REST_KMH) since the
  lock before (``from_rest`` True); a lock after both clutch set forces were zero for more than
  OPEN_LAUNCH_S; a lock in the gear of the lock before, both clutches open for OPEN_REENGAGE_S or
  more between (a rolling re-engagement, ``from_rest`` False). It starts at the first clutch
  command after both clutches were open (the plant's first evidence) and ends at the lock.
- A *shift*: a lock in another gear than the lock before it, not a launch: the torque went to the
  on-coming clutch (of the other shaft, or of the same shaft through neutral) and ended in its lock.
  It starts at the plant's first evidence (:func:`plant_start`): the off-going clutch's command
  beginning its release, the on-coming clutch's first force, or the on-coming shaft's synchronizer
  starting the new gear, whichever is first.

:func:`judge` keeps each TCM_Status-based event (:mod:`.metrics`) that ends in a lock of the plant's
(same time, same gear; its start is the TCM's decision) and takes the plant's event where none
does, reporting every disagreement (:func:`merge`), the TCM's claims against the locked gear
(:func:`gear_claims`) included.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from dbc.enums import SYNCHRONIZING
from hil.testing.metrics import (
    LAUNCH_KEYS,
    _first,
    _jerk,
    launch_entry,
    launch_figures,
    shift_figures,
)

#: both clutches open longer than this before a lock: the lock is an engagement (a launch), not the
#: end of a shift (our TCM's longest open stretch within a shift, a power-on 3-2's flare: 0.35 s)
OPEN_LAUNCH_S = 1.0
#: in the gear of the lock before, both clutches open this long: a rolling re-engagement
OPEN_REENGAGE_S = 0.1
#: at or below this speed [km/h] at its start a launch is from rest (a car rolling back on a hill
#: or forward on the creep before the launch is still at rest for the driver)
FROM_REST_KMH = 2.0
#: a synchronizer change to the new gear that ended this long before the clutches moved belongs
#: to the shift (a preselection made long before it is the previous shift's doing)
SYNC_LEAD_S = 0.3
#: a clutch command's release: falls of more than this per frame [N] (our TCM: 75-150 N a frame;
#: a locked clutch's clamp force drifts by ~10 N a frame with the engine torque)
RELEASE_FALL_N = 25.0
#: ... with holds of up to this many frames between them (our TCM's at the slip point: 5)
RELEASE_PAUSE_FRAMES = 10
#: short re-locks of the off-going clutch while it is released (our TCM: 2 frames) [frames]
RELOCK_FRAMES = 10
#: TCM_Status's CurrentGear may lag a lock by this long (our TCM: 0.07 s after the lock) before it
#: counts as a claim against the locked gear
CLAIM_LAG_S = 0.3
#: TCM_Status codes that claim no gear: neutral, park, none heard (8 after the rig's initial status)
NO_CLAIM = (0, 8)


@dataclass(frozen=True)
class Lock:
    clutch: int
    gear: int
    i0: int          # first locked frame
    i1: int          # last locked frame


def _longest_run(mask: np.ndarray) -> int:
    edges = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    return int(np.max(edges[1::2] - edges[::2])) if edges.size else 0


def _both_open(tr: dict[str, np.ndarray]) -> np.ndarray:
    return (tr["force_c1_set_n"] <= 0.0) & (tr["force_c2_set_n"] <= 0.0)


def locks(tr: dict[str, np.ndarray]) -> list[Lock]:
    """Every lock of either clutch in a gear, in time order; locks of the same clutch in the same
    gear with no open driveline (OPEN_REENGAGE_S) between them merged."""
    t = tr["t_s"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.01
    open_ = _both_open(tr)
    raw = []
    for c in (1, 2):
        on = np.concatenate(([0], tr[f"locked_c{c}"].astype(int), [0]))
        edges = np.flatnonzero(np.diff(on))
        for a, b in zip(edges[::2], edges[1::2]):
            g = int(tr[f"sync_p{c}"][a])
            if 1 <= g <= 7:
                raw.append(Lock(c, g, int(a), int(b) - 1))
    raw.sort(key=lambda k: k.i0)
    out: list[Lock] = []
    for k in raw:
        last = out[-1] if out else None
        if last is not None and (last.clutch, last.gear) == (k.clutch, k.gear) \
                and _longest_run(open_[last.i1 + 1:k.i0]) * dt < OPEN_REENGAGE_S - 1e-9:
            out[-1] = Lock(k.clutch, k.gear, last.i0, max(last.i1, k.i1))
        else:
            out.append(k)
    return out


def _engagement_start(open_: np.ndarray, until: int, lo: int) -> int:
    """The first frame of clutch command after the last frame both clutches were open in
    ``lo..until-1``; ``lo`` if they were not open there."""
    idx = np.flatnonzero(open_[lo:until])
    return min(lo + int(idx[-1]) + 1, until) if idx.size else lo


def _release(set_n: np.ndarray, lo: int, free: int) -> int:
    """The start of a clutch command's release that ends at frame ``free``: walking back, the
    earliest frame that fell by more than RELEASE_FALL_N on its predecessor, pauses of up to
    RELEASE_PAUSE_FRAMES frames between falls allowed (a hold at the slip point)."""
    k, first, pause = free, free, 0
    while k > lo and pause <= RELEASE_PAUSE_FRAMES:
        if set_n[k - 1] - set_n[k] > RELEASE_FALL_N:
            first, pause = k, 0
        else:
            pause += 1
        k -= 1
    return first


def _unlock(tr: dict[str, np.ndarray], prev: Lock, lock: Lock) -> int:
    """The frame the off-going clutch began to slip for the shift: its first unlocked frame after
    which it was locked for no more than RELOCK_FRAMES frames in all before the on-coming lock."""
    held = (tr[f"locked_c{prev.clutch}"][prev.i0:lock.i0] == 1).astype(int)
    after = np.cumsum(held[::-1])[::-1]                 # locked frames from each frame on
    k = np.flatnonzero((held == 0) & (after <= RELOCK_FRAMES))
    return prev.i0 + int(k[0]) if k.size else lock.i0


def plant_start(tr: dict[str, np.ndarray], prev: Lock, lock: Lock) -> int:
    """The plant's first evidence of the shift from ``prev`` to ``lock``: the earliest of the
    off-going clutch command's release (:func:`_release`, before that clutch went free or the
    on-coming one locked), the off-going clutch's first slip (:func:`_unlock`), the on-coming clutch's first force of its rise to the lock, and the
    start of the on-coming shaft's synchronizer change to the new gear if that ended less than
    SYNC_LEAD_S before."""
    t = tr["t_s"]
    lo = prev.i0
    on_set = tr[f"force_c{lock.clutch}_set_n"]
    zero = np.flatnonzero(on_set[lo:lock.i0] <= 0.0)
    start = lo + int(zero[-1]) + 1 if zero.size else lo
    off_set = tr[f"force_c{prev.clutch}_set_n"]
    free = _first(off_set[:lock.i0 + 1] <= 0.0, prev.i1)
    start = min(start, _release(off_set, lo, lock.i0 if free is None else free), _unlock(tr, prev, lock))
    sync = tr[f"sync_p{1 if lock.gear in (1, 3, 5) else 2}"]
    moving = np.flatnonzero(sync[lo:lock.i0] == SYNCHRONIZING)
    if moving.size:
        s1 = lo + int(moving[-1])
        s0 = s1
        while s0 > lo and sync[s0 - 1] == SYNCHRONIZING:
            s0 -= 1
        if sync[s1 + 1] == lock.gear and t[start] - t[s1] <= SYNC_LEAD_S + 1e-9:
            start = min(start, s0)
    return max(lo, min(start, lock.i0))


def _launch(tr, open_, lock: Lock, lo: int, jerk: np.ndarray) -> dict[str, Any]:
    """A launch ending in ``lock``, looked for from frame ``lo``: from rest if the car was at rest
    (FROM_REST_KMH) after ``lo``, from the first clutch command of the engagement it rested in."""
    at_rest = np.flatnonzero(np.abs(tr["v_kmh"][lo:lock.i0]) <= FROM_REST_KMH)
    until = lock.i0 if not at_rest.size else lo + int(at_rest[-1]) + 1
    start = _engagement_start(open_, until, lo)
    ev = launch_entry(tr, start, slice(start, lock.i0 + 1), lock.gear)
    ev.update(launch_figures(tr, start, lock.i0, lock.clutch, jerk))
    ev.update(from_rest=bool(at_rest.size), found_by="plant")
    return ev


def truth_events(tr: dict[str, np.ndarray]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(shifts, launches) found from the plant's truth (the module's definitions), each with the
    figures of :mod:`.metrics` and ``found_by`` "plant"; a launch also with ``from_rest``."""
    t = tr["t_s"]
    if len(t) < 3:
        return [], []
    dt = float(t[1] - t[0])
    open_ = _both_open(tr)
    jerk = _jerk(tr["accel_m_s2"], dt)
    shifts, launches = [], []
    prev: Lock | None = None
    for lock in locks(tr):
        lo = 0 if prev is None else prev.i1 + 1
        gap_s = _longest_run(open_[lo:lock.i0]) * dt
        rested = bool(np.any(np.abs(tr["v_kmh"][lo:lock.i0]) <= FROM_REST_KMH))
        if prev is None or gap_s > OPEN_LAUNCH_S or rested or lock.gear == prev.gear:
            launches.append(_launch(tr, open_, lock, lo, jerk))
        else:
            ev = shift_figures(tr, plant_start(tr, prev, lock), lock.i0, prev.gear, lock.gear, False, jerk)
            ev["found_by"] = "plant"
            shifts.append(ev)
        prev = lock
    return shifts, launches


def _end_s(ev: dict[str, Any]) -> float | None:
    d = ev.get("duration_s")
    return None if d is None or ev.get("ended_at_rest") else round(ev["t_start_s"] + d, 3)


def _lock_key(ev: dict[str, Any]) -> tuple[float, int] | None:
    """(end time, gear locked) of a shift or launch that ended in a lock; None for one that did not."""
    end = _end_s(ev)
    return None if end is None else (end, int(ev.get("to_gear", ev.get("gear"))))


def _pair(ev: dict[str, Any]) -> dict[str, Any]:
    return {"from_gear": ev["from_gear"], "to_gear": ev["to_gear"]} if "to_gear" in ev else {"gear": ev["gear"]}


def merge(claimed: dict[str, list[dict[str, Any]]], found: dict[str, list[dict[str, Any]]]):
    """({"shift": [...], "launch": [...]}, disagreements) from the TCM_Status-based ``claimed`` and
    the plant's ``found`` events by kind. A claimed event that ends in the lock of a plant event
    (same time, same gear) is kept, in its own list (the TCM's decision is its start); if the
    plant made it another kind of event, or a shift from another gear, that is a disagreement. A
    plant event no claimed one ends with is taken, and is a disagreement. A claimed event whose
    end is no plant lock is dropped and is a disagreement; one that ended in no lock (interrupted,
    incomplete, at rest) is kept as it is."""
    out: dict[str, list[dict[str, Any]]] = {"shift": [], "launch": []}
    disagree: list[dict[str, Any]] = []
    pool = [(kind, ev) for kind in ("shift", "launch") for ev in claimed[kind]]
    used: set[int] = set()
    for kind in ("shift", "launch"):
        for ev in found[kind]:
            key = _lock_key(ev)
            k = next((j for j, (_, c) in enumerate(pool) if j not in used and _lock_key(c) is not None
                      and abs(_lock_key(c)[0] - key[0]) < 0.005 and _lock_key(c)[1] == key[1]), None)
            if k is None:
                out[kind].append(ev)
                disagree.append({"kind": f"{kind}_not_on_tcm_status", "t_s": ev["t_start_s"], **_pair(ev)})
                continue
            used.add(k)
            ckind, c = pool[k]
            out[ckind].append(c)
            if ckind != kind or _pair(c) != _pair(ev):
                disagree.append({"kind": f"{ckind}_claimed_plant_made_{kind}", "t_s": c["t_start_s"],
                                 "claimed": _pair(c), "plant": _pair(ev)})
    for j, (kind, c) in enumerate(pool):
        if j in used:
            continue
        if _lock_key(c) is None:
            out[kind].append(c)
        else:
            disagree.append({"kind": f"{kind}_claimed_not_in_plant", "t_s": c["t_start_s"], **_pair(c)})
    for evs in out.values():
        evs.sort(key=lambda e: e["t_start_s"])
    return out, disagree


def gear_claims(tr: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Stretches longer than CLAIM_LAG_S where TCM_Status's CurrentGear claims a gear other than the
    one a clutch is locked in: ``t_s``, ``duration_s``, ``claimed_gear``, ``locked_gear``."""
    t = tr["t_s"]
    if len(t) < 2:
        return []
    dt = float(t[1] - t[0])
    locked = np.zeros(len(t), dtype=int)
    for c in (1, 2):
        g = tr[f"sync_p{c}"].astype(int)
        on = (tr[f"locked_c{c}"] == 1) & (g >= 1) & (g <= 7)
        locked = np.where(on & (locked == 0), g, locked)
    claim = tr["gear"].astype(int)
    bad = (locked > 0) & ~np.isin(claim, NO_CLAIM) & (claim != locked)
    out = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], bad.astype(int), [0]))))
    for a, b in zip(edges[::2], edges[1::2]):
        if (b - a) * dt > CLAIM_LAG_S + 1e-9:
            out.append({"kind": "claimed_gear_not_locked", "t_s": round(float(t[a]), 3),
                        "duration_s": round(float((b - a) * dt), 3),
                        "claimed_gear": int(claim[a]), "locked_gear": int(locked[a])})
    return out


def judge(tr: dict[str, np.ndarray], shifts: list[dict[str, Any]],
          launches: list[dict[str, Any]]) -> dict[str, Any]:
    """The TCM_Status-based ``shifts`` and ``launches`` (:mod:`.metrics`) against the plant's truth:
    ``shifts`` and ``launches`` (each claimed one the plant agrees with, the plant's where not),
    ``launch`` (the first launch, LAUNCH_KEYS), and ``truth``: the plant's own lists and the
    ``disagreements`` (in time order)."""
    found_s, found_l = truth_events(tr)
    merged, disagree = merge({"shift": shifts, "launch": launches}, {"shift": found_s, "launch": found_l})
    m_shifts, m_launches = merged["shift"], merged["launch"]
    disagreements = sorted(disagree + gear_claims(tr), key=lambda d: d["t_s"])
    return {"shifts": m_shifts, "launches": m_launches,
            "launch": {k: m_launches[0][k] for k in LAUNCH_KEYS} if m_launches else None,
            "truth": {"shifts": found_s, "launches": found_l, "disagreements": disagreements}}
