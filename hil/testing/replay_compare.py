"""The comparison of replayed with recorded TCM frames (see :mod:`hil.testing.replay_tcm`): every
signal within its tolerance and time window (the first divergence, per-signal counts), and the
shifts of TCM_Status matched one to one by gear pair.
"""
from __future__ import annotations

import numpy as np

from hil.logs.io import Frames
from hil.testing.replay_log import _db
from hil.testing.replay_report import DEFAULT_REL_TOL, ShiftEvent, Tolerances

#: a replayed shift is matched with a recorded one of the same gear pair whose start is this close
MATCH_WINDOW_S = 1.0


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


def _status_shifts_of(frames: Frames, t0: float, db) -> list[ShiftEvent]:
    from hil.logs.decode import decode_frames
    st = decode_frames(frames, db, ["TCM_Status"]).messages.get("TCM_Status")
    if st is None:
        return []
    order = np.argsort(st.t, kind="stable")
    return status_shifts(st.t[order] - t0, st.phys["CurrentGear"][order], st.phys["TargetGear"][order])
