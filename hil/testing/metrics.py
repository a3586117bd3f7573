"""Shift and launch metrics from a run's trace (10 ms) — the plant's truth, not the TCM's word.

Definitions:
- A shift starts when the TCM status shows a target gear different from the current gear (the
  TCM's decision, preselection included) and ends when the on-coming clutch locks in the plant.
  ``duration_s`` is the time between the two.
- ``kind``: upshift or downshift from the gears; power-on when the off-going clutch carried more than
  POWER_ON_CLUTCH_TORQUE_NM (mean over the first 50 ms after the decision), power-off otherwise.
- ``max_abs_jerk_m_s3`` and ``min_accel_m_s2``: over the shift and the JERK_TAIL_S after lock, from
  the vehicle acceleration averaged over each 10 ms frame; a car that comes to rest within that
  tail ends it there, as a shift that ends at rest does (below): the stop is the brakes'.
- ``max_abs_jerk_lp_m_s3``: the same span's largest |jerk| of the acceleration low-passed at
  JERK_LOWPASS_HZ (:mod:`.lowpass`: 2nd-order Butterworth, run forward and back, no phase lag),
  filtered over the span alone (with JERK_LOWPASS_LEAD_S before it) so that a stop at its end is
  not smeared into it. The 10 ms jerk holds the driveline's ringing at a lock, which is chaotic: a
  small change of the drive throws it about, the low-passed figure hardly moves. Set limits on this
  one where the figure must be stable; the 10 ms one is the worst instant.
- ``friction_energy_j``: friction work of both clutches from start to lock (plant accumulators).
- launch ``lock_jerk_m_s3``: the largest |jerk| from LOCK_LEAD_S before the launch clutch locks to
  JERK_TAIL_S after: the engagement's shock, apart from the pull-away at the launch's start.
  A launch's ``max_abs_jerk_lp_m_s3`` is its ``max_abs_jerk_m_s3`` (start to JERK_TAIL_S after the
  lock) low-passed, as a shift's.
- ``interrupted``: the TCM gave the shift up before the on-coming clutch locked (the lever to N or P,
  or a new target gear: TCM_Status no longer shows the pair): the shift has no figures, only
  ``interrupted_at_s``, and the next shift is looked for from there.
- ``ended_at_rest``: the car came to rest (|v| <= REST_KMH) before the on-coming clutch locked (a
  downshift while braking to a stop, the TCM waiting in the new gear with its clutches open). Such a
  shift ends at rest: ``duration_s`` and the friction energy run to the first frame at rest, the
  minimum acceleration is taken over the frames before it, and the jerk over the frames before the
  last one before it (whose central difference holds half the stop). The stop itself (the brakes
  take the car to rest within a frame: a jerk far above any shift's) is the brakes', not the shift's.
- ``preselections``: every synchronizer change (the plant's sync state SYNCHRONIZING to the gear),
  with the largest |jerk| from the frame before it to PRESELECT_TAIL_S after: the cone's torque,
  reacted through the new gear at the wheels, starts and ends in a step. One that starts in a
  shift's window is in that shift's jerk too (``in_shift``).
- ``negative_offgoing_torque``: the off-going clutch transmitted less than -NEG_TORQUE_TOL_NM while
  it still had force and the on-coming clutch carried more than the engine's positive torque (by
  NEG_TORQUE_TOL_NM), in the overlap: from the on-coming clutch's first force to the moment the
  off-going clutch's actual force reached zero (a tie-up; fig. 5.6 of the thesis). An off-going
  clutch that carries the engine's drag after a tip-out, the on-coming one not engaged, is none.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from dbc.enums import SYNCHRONIZING   # the synchronizer's state on the bus (trace sync_p1/p2) while a change runs
from hil.testing.lowpass import FILTFILT_EDGE, filtfilt_lowpass

POWER_ON_CLUTCH_TORQUE_NM = 10.0
NEG_TORQUE_TOL_NM = 1.0
JERK_TAIL_S = 0.3
#: the low-passed jerk's corner [Hz]: a jolt a passenger feels lies below it (the driveline's first
#: shuffle mode, 2-8 Hz, included), the lock's ringing on the shafts (15-40 Hz here) above it
JERK_LOWPASS_HZ = 10.0
#: the acceleration filtered for it starts this long before the span (the filter's settling, ~3/f_c)
JERK_LOWPASS_LEAD_S = 0.3
LOCK_LEAD_S = 0.3
LAUNCH_PHASE = 5
#: the car counts as at rest at or below this speed [km/h] (the plant holds a stopped car at 0)
REST_KMH = 0.05
GEARS = range(1, 8)


def gear_label(gear: int | None) -> str:
    """A gear code as the tables and messages print it: 1..6, R (7), N (0); ? for none known."""
    return "?" if gear is None else "N" if gear == 0 else "R" if gear == 7 else str(gear)


def _shaft(gear: int) -> int:
    return 1 if gear in (1, 3, 5) else 2


def _first(mask: np.ndarray, start: int = 0) -> int | None:
    idx = np.flatnonzero(mask[start:])
    return int(idx[0]) + start if idx.size else None


def _jerk(accel: np.ndarray, dt: float) -> np.ndarray:
    """Vehicle jerk from the frame-averaged acceleration (zero for a trace too short to tell)."""
    return np.gradient(accel, dt) if len(accel) > 2 else np.zeros_like(accel)


def _lowpass_jerk_max(accel: np.ndarray, dt: float, lo: int, hi: int) -> float | None:
    """Largest |jerk| over frames lo..hi-1 of the acceleration low-passed at JERK_LOWPASS_HZ, the
    filter run over that span and JERK_LOWPASS_LEAD_S before it only (None: too short a span)."""
    start = max(0, lo - int(round(JERK_LOWPASS_LEAD_S / dt)))
    seg = accel[start:hi]
    if hi <= lo or len(seg) <= FILTFILT_EDGE:
        return None
    jerk = np.gradient(filtfilt_lowpass(seg, JERK_LOWPASS_HZ, 1.0 / dt), dt)
    return round(float(np.max(np.abs(jerk[lo - start:]))), 3)


def shift_figures(tr: dict[str, np.ndarray], i: int, end: int, g_from: int, g_to: int, at_rest: bool,
                  jerk: np.ndarray | None = None) -> dict[str, Any]:
    """A shift's entry from its start (frame ``i``) to the on-coming clutch's lock (or the stop, if
    ``at_rest``) at frame ``end``: the figures of the module's definitions."""
    t = tr["t_s"]
    n = len(t)
    dt = float(t[1] - t[0]) if n > 1 else 0.01
    accel = tr["accel_m_s2"]
    if jerk is None:
        jerk = _jerk(accel, dt)
    on = _shaft(g_to)
    off = _shaft(g_from)
    w0 = slice(i, min(i + 5, n))
    t_off = float(np.mean(tr[f"torque_c{off}_nm"][w0]))
    up = g_to > g_from
    power_on = t_off > POWER_ON_CLUTCH_TORQUE_NM
    kind = ("power_on_" if power_on else "power_off_") + ("upshift" if up else "downshift")
    tail = end if at_rest else min(n, end + int(round(JERK_TAIL_S / dt)) + 1)
    # the stopping frame's mean acceleration is partly the stop: its neighbours' central
    # differences (np.gradient) carry half of it
    jerk_end = end - 1 if at_rest else tail
    if not at_rest and abs(tr["v_kmh"][end]) > REST_KMH:
        # locked, then the car stopped within the tail: the tail ends at the stop, as above
        # (the stop's jerk is the brakes')
        stop = _first(np.abs(tr["v_kmh"][:tail]) <= REST_KMH, end)
        if stop is not None:
            tail, jerk_end = stop, stop - 1
    free = _first(tr[f"force_c{off}_n"] <= 0.0, i)
    free = end if free is None else min(free, end)
    # the overlap: from the on-coming clutch's first force to the off-going one's release
    # (a locked clutch can carry a moment of negative torque from the synchronizer's reaction
    # while the free shaft is preselected; that is no tie-up and is not counted)
    grip = _first(tr[f"force_c{on}_n"] > 0.0, i)
    grip = free if grip is None else grip
    # a tie-up: the two clutches fight, the on-coming one carrying more than the engine gives
    # (an off-going clutch that carries the engine's own drag after a tip-out, the on-coming
    # one not yet engaged, is no tie-up)
    w = slice(grip, free + 1)
    neg = bool(np.any((tr[f"torque_c{off}_min_nm"][w] < -NEG_TORQUE_TOL_NM)
                      & (tr[f"force_c{off}_n"][w] > 0.0)
                      & (tr[f"torque_c{on}_nm"][w] > np.maximum(tr["engine_torque_nm"][w], 0.0)
                         + NEG_TORQUE_TOL_NM))) if free >= grip else False
    e = tr["friction_energy_c1_j"] + tr["friction_energy_c2_j"]
    return {
        "from_gear": g_from, "to_gear": g_to, "kind": kind, "t_start_s": round(float(t[i]), 3),
        "duration_s": round(float(t[end] - t[i]), 3),
        "max_abs_jerk_m_s3": round(float(np.max(np.abs(jerk[i:jerk_end]))), 3) if jerk_end > i else None,
        # filtered up to the stop's frame, not across it: the brakes' shock stays out
        "max_abs_jerk_lp_m_s3": _lowpass_jerk_max(accel, dt, i, tail),
        "friction_energy_j": round(float(e[end] - e[i]), 1),
        "min_accel_m_s2": round(float(np.min(accel[i:tail])), 3),
        "negative_offgoing_torque": neg,
        "ended_at_rest": at_rest,
    }


def shift_events(tr: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    t, gear, tgt = tr["t_s"], tr["gear"], tr["target_gear"]
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.01
    accel = tr["accel_m_s2"]
    jerk = _jerk(accel, dt)
    shifts = []
    i = 1
    n = len(t)
    while i < n:
        start_cond = tgt[i] != gear[i] and gear[i] in GEARS and tgt[i] in GEARS and \
            not (tgt[i - 1] != gear[i - 1] and tgt[i - 1] == tgt[i])
        if not start_cond:
            i += 1
            continue
        g_from, g_to = int(gear[i]), int(tgt[i])
        on = _shaft(g_to)
        locked_on = tr[f"locked_c{on}"]
        # the on-coming clutch must first be open (it is, on the free shaft), then lock
        open_idx = _first(locked_on == 0, i)
        end = _first(locked_on == 1, open_idx) if open_idx is not None else None
        # a downshift's target taken deeper on the same free shaft before the on-coming locked (a
        # kickdown's 6-5 begun as the pedal still came in, made a 6-3 in its flare) is the same
        # shift: one off-going clutch slipping from its start, one lock. (Any other new target
        # gives the shift up: below)
        deep = i
        while (j := _first(tgt != g_to, deep)) is not None:
            nxt = int(tgt[j])
            deeper = nxt < g_to < g_from                        # a downshift's, further down
            if gear[j] != g_from or nxt not in GEARS or not deeper or _shaft(nxt) != on \
                    or (end is not None and end <= j):
                break
            g_to, deep = nxt, j
        done = _first(gear == g_to, i)
        stop = n if end is None else end
        # the car stopped before the on-coming clutch locked (or it never locks: the TCM waits at
        # rest in the new gear with its clutches open): the shift ends at rest
        rest = _first(np.abs(tr["v_kmh"][:stop]) <= REST_KMH, i) if abs(tr["v_kmh"][i]) > REST_KMH else None
        # the TCM gave the shift up before either: the lever to N or P, or a new target gear
        limit = stop if rest is None else rest
        given_up = _first((tgt[deep:limit] != g_to) | ((gear[deep:limit] != g_from) & (gear[deep:limit] != g_to)))
        if given_up is not None:
            k = deep + given_up
            shifts.append({"from_gear": g_from, "to_gear": g_to, "kind": "interrupted", "t_start_s": round(float(t[i]), 3),
                           "duration_s": None, "max_abs_jerk_m_s3": None, "max_abs_jerk_lp_m_s3": None,
                           "friction_energy_j": None, "min_accel_m_s2": None, "negative_offgoing_torque": None,
                           "ended_at_rest": None, "interrupted_at_s": round(float(t[k]), 3)})
            i = k
            continue
        if end is None and rest is None:
            shifts.append({"from_gear": g_from, "to_gear": g_to, "kind": "incomplete", "t_start_s": float(t[i]),
                           "duration_s": None, "max_abs_jerk_m_s3": None, "max_abs_jerk_lp_m_s3": None,
                           "friction_energy_j": None, "min_accel_m_s2": None, "negative_offgoing_torque": None,
                           "ended_at_rest": None})
            break
        at_rest = rest is not None
        if at_rest:
            end = rest
        shifts.append(shift_figures(tr, i, end, g_from, g_to, at_rest, jerk))
        i = end + 1 if at_rest else max(end, done or end) + 1
    return shifts


def launch_entry(tr: dict[str, np.ndarray], start: int, span: slice, gear: int) -> dict[str, Any]:
    """A launch's entry from frame ``start`` in ``gear``, its figures None (:func:`launch_figures`
    gives them), its roll-back and lowest engine speed over the frames of ``span``."""
    v = tr["v_kmh"][span]
    back = v if gear == 7 else -v            # in reverse a roll-back is forward
    return {"t_start_s": round(float(tr["t_s"][start]), 3), "gear": gear,
            "v_start_kmh": round(float(tr["v_kmh"][start]), 3),
            "duration_s": None, "engagement_force_n": None, "friction_energy_j": None,
            "lock_jerk_m_s3": None, "max_abs_jerk_m_s3": None, "max_abs_jerk_lp_m_s3": None,
            "rollback_kmh": round(max(0.0, float(np.max(back))), 3),
            "engine_rpm_min": round(float(np.min(tr["engine_rpm"][span])), 1)}


def launch_figures(tr: dict[str, np.ndarray], start: int, end: int, c: int,
                   jerk: np.ndarray | None = None) -> dict[str, Any]:
    """A launch's figures from frame ``start`` to the lock of clutch ``c`` at frame ``end``."""
    t = tr["t_s"]
    n = len(t)
    dt = float(t[1] - t[0])
    if jerk is None:
        jerk = _jerk(tr["accel_m_s2"], dt)
    after = min(n, end + int(round(0.5 / dt)) + 1)
    e = tr[f"friction_energy_c{c}_j"]
    lead = max(start, end - int(round(LOCK_LEAD_S / dt)))
    tail = min(n, end + int(round(JERK_TAIL_S / dt)) + 1)
    return dict(duration_s=round(float(t[end] - t[start]), 3),
                engagement_force_n=round(float(np.max(tr[f"force_c{c}_n"][end:after])), 1),
                friction_energy_j=round(float(e[end] - e[start]), 1),
                lock_jerk_m_s3=round(float(np.max(np.abs(jerk[lead:tail]))), 3),
                max_abs_jerk_m_s3=round(float(np.max(np.abs(jerk[start:tail]))), 3),
                max_abs_jerk_lp_m_s3=_lowpass_jerk_max(tr["accel_m_s2"], dt, start, tail))


def launch_events(tr: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """Every launch of the drive, in order: from the TCM's entry into its launch phase (the status's
    ShiftPhase) to the lock of the launch clutch in the plant; a launch that never locks ends the
    list (its figures None). A new entry into the launch phase before the lock is the same launch.

    Keys: ``t_start_s``; ``gear``; ``v_start_kmh`` (a launch from rest, or a rolling re-engagement
    the TCM runs as a launch: lever N to D while rolling, actuators back); the spine's
    ``duration_s``, ``engagement_force_n``, ``friction_energy_j`` and ``lock_jerk_m_s3`` (see the
    module's definitions); ``max_abs_jerk_m_s3`` (the largest |jerk| from the start to JERK_TAIL_S
    after the lock: the pull-away and any lurch on the way); ``rollback_kmh`` (the largest speed
    against the gear's direction from the start to the lock, 0 if none: a hill start) and
    ``engine_rpm_min`` (the lowest engine speed over that span: the stall margin). A launch given
    up for another gear before its lock (the lever from R to D) ends there, without figures but
    ``rollback_kmh`` and ``engine_rpm_min``, and with ``interrupted_at_s``; the next is looked for
    from there."""
    t = tr["t_s"]
    n = len(t)
    if n < 2:
        return []
    dt = float(t[1] - t[0])
    in_launch = tr["shift_phase"] == LAUNCH_PHASE
    jerk = None
    out: list[dict[str, Any]] = []
    i = 0
    while True:
        start = _first(in_launch, i)
        if start is None:
            return out
        gear_code = tr["gear"][start]
        gear = int(gear_code) or 1
        c = _shaft(gear)
        end = _first(tr[f"locked_c{c}"] == 1, start)
        # the driver gave it up: another gear before the lock (the lever from R to D at a stop).
        # Kept apart: merged, the D launch's lock would end the R one and lend it the D drive's
        # roll-back and jerk
        other = _first(tr["gear"] != gear_code, start)
        given_up = other if other is not None and (end is None or other < end) else None
        if given_up is not None:
            span = slice(start, given_up)
        else:
            span = slice(start, n if end is None else end + 1)
        ev = launch_entry(tr, start, span, gear)
        if given_up is not None:
            ev["interrupted_at_s"] = round(float(t[given_up]), 3)
            out.append(ev)
            i = given_up
            continue
        out.append(ev)
        if end is None:
            return out
        if jerk is None:
            jerk = _jerk(tr["accel_m_s2"], dt)
        ev.update(launch_figures(tr, start, end, c, jerk))
        # the next launch begins after this one locked and its launch phase ended
        nxt = _first(~in_launch, end)
        if nxt is None:
            return out
        i = nxt


#: a preselection's jerk is taken to this long after its synchronizer reports the gear: the cone's
#: torque ends in a step there, and the driveline's first swing after it is within ~0.1 s
PRESELECT_TAIL_S = 0.1


def preselection_events(tr: dict[str, np.ndarray],
                        shifts: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Every synchronizer change of the drive, both shafts, in order of start: the plant's
    synchronizer (trace sync_p1/sync_p2) reporting SYNCHRONIZING, to the frame it reports the gear.

    The cone torque that spins the free shaft to its new gear's speed is reacted through that gear
    at the wheels, so a preselection is felt: ``max_abs_jerk_m_s3`` is the largest |jerk| from the
    frame before the change to PRESELECT_TAIL_S after it (the cone's torque starts and ends in a
    step). ``in_shift``: it overlapped a shift's window (:func:`shift_events`, ``shifts`` if given:
    from the decision to JERK_TAIL_S after the lock, where that shift's ``max_abs_jerk_m_s3``
    holds it too), as the first phase of a shift to a gear not yet preselected or as the next
    preselection right after a shift; or ran while the TCM had any other shift pending (TCM_Status
    target gear != gear).

    Keys: ``shaft`` (1: P1, 2: P2), ``from_gear`` (0: neutral, None: the trace began
    synchronizing), ``to_gear`` (None if the change had not ended by the end of the trace),
    ``t_start_s``, ``duration_s``, ``v_start_kmh``, ``max_abs_jerk_m_s3``, ``in_shift``, ``open_s``
    (None for a change that ended; for one still synchronizing at the trace's end, the time from
    its start to the last frame: how long it ran, at least)."""
    t = tr["t_s"]
    n = len(t)
    if n < 2:
        return []
    dt = float(t[1] - t[0])
    jerk = _jerk(tr["accel_m_s2"], dt)
    in_window = tr["target_gear"] != tr["gear"]
    for s in shift_events(tr) if shifts is None else shifts:
        if s.get("duration_s") is not None:
            lo, hi = np.searchsorted(t, [s["t_start_s"] - 1e-9, s["t_start_s"] + s["duration_s"] + JERK_TAIL_S + 1e-9])
            in_window[lo:hi] = True
    out: list[dict[str, Any]] = []
    for shaft in (1, 2):
        sync = tr[f"sync_p{shaft}"]
        on = sync == SYNCHRONIZING
        starts = np.flatnonzero(on & ~np.concatenate(([False], on[:-1])))
        for i0 in starts:
            i1 = _first(~on, int(i0))
            end = n - 1 if i1 is None else i1
            lo = max(0, int(i0) - 1)
            hi = min(n, end + int(round(PRESELECT_TAIL_S / dt)) + 1)
            out.append({"shaft": shaft,
                        "from_gear": int(sync[i0 - 1]) if i0 > 0 else None,
                        "to_gear": None if i1 is None else int(sync[i1]),
                        "t_start_s": round(float(t[i0]), 3),
                        "duration_s": None if i1 is None else round(float(t[i1] - t[i0]), 3),
                        "v_start_kmh": round(float(tr["v_kmh"][i0]), 3),
                        "max_abs_jerk_m_s3": round(float(np.max(np.abs(jerk[lo:hi]))), 3),
                        "in_shift": bool(np.any(in_window[i0:end + 1])),
                        "open_s": None if i1 is not None else round(float(t[-1] - t[i0]), 3)})
    out.sort(key=lambda e: (e["t_start_s"], e["shaft"]))
    return out


def format_preselections(events: list[dict[str, Any]]) -> str:
    """One line: how many preselections, and the one felt most (the largest jerk), for the CLI."""
    if not events:
        return "preselections: none"
    worst = max(events, key=lambda e: e["max_abs_jerk_m_s3"])
    gear = gear_label(worst["to_gear"])
    where = "within a shift" if worst["in_shift"] else "between shifts"
    return (f"preselections: {len(events)}, largest jerk {worst['max_abs_jerk_m_s3']:.1f} m/s^3 "
            f"(gear {gear} on P{worst['shaft']} at {worst['t_start_s']:.2f} s, "
            f"{worst['v_start_kmh']:.0f} km/h, {where})")


#: the keys of summary["launch"] (the first launch), as the spine's summary.json gives them
LAUNCH_KEYS = ("duration_s", "engagement_force_n", "friction_energy_j", "lock_jerk_m_s3")


def launch_event(tr: dict[str, np.ndarray]) -> dict[str, Any] | None:
    """The first launch (:func:`launch_events`) with the keys of LAUNCH_KEYS, None if none."""
    evs = launch_events(tr)
    return {k: evs[0][k] for k in LAUNCH_KEYS} if evs else None


def summarize(tr: dict[str, np.ndarray]) -> dict[str, Any]:
    t, v = tr["t_s"], tr["v_kmh"]
    pedal = _first(tr["app_pct"] > 0.0)
    hit = _first(v >= 100.0)
    launches = launch_events(tr)
    shifts = shift_events(tr)
    return {
        "time_0_100_kmh_s": None if hit is None or pedal is None else round(float(t[hit] - t[pedal]), 3),
        "gear_at_100_kmh": None if hit is None else int(tr["gear"][hit]),
        "v_max_kmh": round(float(np.max(v)), 3),
        "engine_rpm_min_in_gear": round(float(np.min(tr["engine_rpm"])), 1),
        "launch": {k: launches[0][k] for k in LAUNCH_KEYS} if launches else None,
        "launches": launches,
        "shifts": shifts,
        "preselections": preselection_events(tr, shifts),
    }


def format_shift_table(shifts: list[dict[str, Any]]) -> str:
    head = (f"{'shift':>6} {'kind':<23} {'t_start_s':>9} {'dur_s':>6} {'jerk_m_s3':>9} {'lp_jerk':>7} {'E_fric_kJ':>9} "
            f"{'a_min':>6} {'neg_T':>5}")
    lines = [head, "-" * len(head)]
    for s in shifts:
        def f(key, fmt, scale=1.0):
            val = s.get(key)
            width = int(fmt.split(".")[0])
            return format(val * scale, fmt) if isinstance(val, (int, float)) else "-".rjust(width)
        kind = s["kind"] + (" rest" if s.get("ended_at_rest") else "")
        lines.append(f"{s['from_gear']}-{s['to_gear']:<4} {kind:<23} {f('t_start_s', '9.2f')} "
                     f"{f('duration_s', '6.2f')} {f('max_abs_jerk_m_s3', '9.1f')} {f('max_abs_jerk_lp_m_s3', '7.1f')} "
                     f"{f('friction_energy_j', '9.2f', 1e-3)} {f('min_accel_m_s2', '6.2f')} "
                     f"{'yes' if s.get('negative_offgoing_torque') else 'no' if s.get('negative_offgoing_torque') is False else '-':>5}")
    return "\n".join(lines)


def format_launch_table(launches: list[dict[str, Any]]) -> str:
    head = (f"{'launch':>6} {'t_start_s':>9} {'v0_kmh':>6} {'dur_s':>6} {'jerk_m_s3':>9} {'E_fric_kJ':>9} "
            f"{'F_eng_N':>7} {'back_kmh':>8} {'rpm_min':>7}")
    lines = [head, "-" * len(head)]
    for lc in launches:
        def f(key, fmt, scale=1.0):
            val = lc.get(key)
            return format(val * scale, fmt) if isinstance(val, (int, float)) else "-"
        lines.append(f"{gear_label(lc['gear']):>6} {f('t_start_s', '9.2f')} {f('v_start_kmh', '6.1f')} {f('duration_s', '6.2f')} "
                     f"{f('lock_jerk_m_s3', '9.1f')} {f('friction_energy_j', '9.2f', 1e-3)} "
                     f"{f('engagement_force_n', '7.0f')} {f('rollback_kmh', '8.2f')} {f('engine_rpm_min', '7.0f')}")
    return "\n".join(lines)
