"""Production behaviour from a run's trace: clutch heat, creep, the TCM's refusals, and how it
reacted to each injected fault (the class of the fault, the reaction its message calls for, the
reaction the TCM status and the plant showed). The shift, launch and preselection metrics are
:mod:`hil.testing.metrics`."""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from hil.testing.metrics import _first

REFUSE_NAMES = {1: "SpeedTooHighForReverse", 2: "SpeedTooHighForPark", 3: "OverRev", 4: "Lug", 5: "ClutchOverTemp"}
LEVER_NAMES = {0: "P", 1: "R", 2: "N", 3: "D", 4: "S", 5: "M"}
#: which TCM_Status flag (trace column) shows that the TCM cannot use a message, and the reaction
#: it must then show when the message is lost
TCM_FAULT_FLAG = {"ECM_EngineData": ("fault_engine", "limp_home"), "HIL_ShaftSpeeds": ("fault_shafts", "limp_home"),
                  "ABS_VehicleData": ("fault_vehicle", "vehicle_speed_from_output_shaft"),
                  "HIL_ActuatorFeedback": ("fault_feedback", "hold_gear")}
#: value faults the TCM's plausibility checks can see (tcm.plausibility), with flag and reaction
VALUE_FAULT_FLAG = {("ECM_EngineData", "EngineSpeed"): ("fault_engine", "limp_home"),
                    # against the driver demand (tcm.plausibility.torque_check): flagged, the demand
                    # stands in; a value within the check's tolerance of the demand is not seen
                    ("ECM_EngineData", "EngineTorqueActual"): ("fault_engine", "engine_fault_flagged"),
                    ("ABS_VehicleData", "VehicleSpeed"): ("fault_vehicle", "vehicle_speed_from_output_shaft"),
                    ("HIL_ShaftSpeeds", "InputShaft1Speed"): ("fault_shafts", "shaft_speed_substituted"),
                    ("HIL_ShaftSpeeds", "InputShaft2Speed"): ("fault_shafts", "shaft_speed_substituted"),
                    ("HIL_ShaftSpeeds", "OutputShaftSpeed"): ("fault_shafts", "shaft_speed_substituted")}
FLAG_COLUMNS = ("fault_engine", "fault_vehicle", "fault_shafts", "fault_feedback", "limp_home")
#: the reaction a raised flag stands for when the TCM does not go limp-home
SUBSTITUTE = {"fault_vehicle": "vehicle_speed_from_output_shaft", "fault_shafts": "shaft_speed_substituted",
              "fault_feedback": "hold_gear", "fault_engine": "engine_fault_flagged"}
#: kinds after which the receiver has no usable message: timed out, or rejected until E2E-invalid
LOSS_KINDS = ("drop", "freeze_counter", "bad_checksum", "skip_counter", "wrong_dlc")
VALUE_KINDS = ("freeze_value", "stuck_at")
#: receiver rules the expectations are derived from (dbc.Receiver defaults)
TIMEOUT_CYCLES = 3
#: a flag raised this long after a fault ended still counts as the fault's (E2E recovery, debounce)
REACTION_TAIL_S = 0.5


def _cycle_s(message: str | None) -> float | None:
    from dbc import load_database
    try:
        ms = load_database().get_message_by_name(message).cycle_time
    except (KeyError, TypeError):
        return None
    return ms / 1000.0 if ms else None


def fault_class(kind: str, message: str | None, params: dict[str, Any] | None = None) -> str:
    """What a fault does to the TCM's view of the message:

    - ``loss``: the receiver loses the message (timeout or E2E-invalid): drop, a frozen or skipping
      counter, bad CRC, wrong DLC; a burst loss whose bursts outlast the timeout or put more E2E
      errors in a window than it allows; a delay or jitter longer than the timeout's slack;
    - ``value``: frames intact, a value wrong (freeze_value, stuck_at): only a plausibility check sees it;
    - ``timing``: frames late or some lost, but always within the timeout and the E2E window;
    - ``foreign``: frames with ids the DBC does not have (unknown_id_flood): nothing to react to.
    """
    from dbc import E2E_MAX_ERRORS, E2E_WINDOW_FRAMES

    from hil.rig.runner import TICK_S
    params = params or {}
    if kind in LOSS_KINDS:
        return "loss"
    if kind in VALUE_KINDS:
        return "value"
    if kind == "unknown_id_flood":
        return "foreign"
    cycle = _cycle_s(message) or TICK_S
    slack = (TIMEOUT_CYCLES - 1) * cycle            # a frame this much late still beats the timeout
    if kind in ("delay", "jitter"):
        hold = params.get("delay_s") if kind == "delay" else params.get("jitter_s")
        if hold is None:
            return "timing"
        held = math.ceil(hold / TICK_S - 1e-9) * TICK_S     # the lockstep releases on a tick
        return "loss" if held > slack + 1e-9 else "timing"
    if kind == "burst_loss":
        n, period = params.get("burst_frames"), params.get("period_s")
        if n is None or period is None:
            return "timing"
        if n >= TIMEOUT_CYCLES:
            return "loss"
        between = round(period / cycle) - n                  # good frames between two bursts
        # each burst costs one counter jump: more than E2E_MAX_ERRORS in a window is invalid
        return "loss" if between <= 0 or math.ceil(E2E_WINDOW_FRAMES / between) > E2E_MAX_ERRORS else "timing"
    return "timing"


def expected_reaction(message: str | None, kind: str, signal: str | None, cls: str) -> tuple[str | None, str | None]:
    """(flag column, reaction) the rig expects of the TCM (or the plant, for its commands), or
    (None, None) where nothing must happen or the rig cannot see it."""
    if cls == "loss":
        if message in TCM_FAULT_FLAG:
            return TCM_FAULT_FLAG[message]
        if message == "TCM_ClutchCmd":
            return None, "clutches_open"
        return None, None
    if cls == "value":
        return VALUE_FAULT_FLAG.get((message, signal), (None, None))
    return None, None


def _end_time(ev, fault_events) -> float:
    for e in fault_events:
        if e.what == "end" and e.message == ev.message and e.kind == ev.kind and e.signal == ev.signal \
                and e.t_s > ev.t_s:
            return e.t_s
    return math.inf


def fault_reactions(tr: dict[str, np.ndarray], fault_events, plant_events,
                    summaries: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """For each injected fault: its class (loss, value, timing, foreign), the reaction the rig
    expects for that message, signal and kind, and what the TCM (and the plant, for lost TCM
    commands) actually did, from the bus-decoded TCM status and the plant state: the flags raised
    while the fault was on (or within REACTION_TAIL_S after), how long after the injection, the
    reaction they stand for (``"none"`` if nothing), and whether that is the expected one.

    ``summaries`` (``FaultInjector.summary()``) gives the kinds' parameters; by default they are
    taken from ``fault_events.summary()`` when it has one."""
    t = tr["t_s"]
    if summaries is None:
        summaries = fault_events.summary() if hasattr(fault_events, "summary") else []
    params = {}
    for sm in summaries:
        params.setdefault((sm["message"], sm["kind"], sm.get("signal"), sm["start_s"]), sm.get("params") or {})
    out = []
    for ev in fault_events:
        if ev.what != "begin":
            continue
        signal = getattr(ev, "signal", None)
        i0 = int(np.searchsorted(t, ev.t_s - 1e-9))
        t_end = _end_time(ev, fault_events) + REACTION_TAIL_S
        i1 = int(np.searchsorted(t, t_end + 1e-9)) if math.isfinite(t_end) else len(t)
        p = next((v for (m, k, sg, st), v in params.items() if m == ev.message and k == ev.kind and sg == signal
                  and abs(st - ev.t_s) < 0.0051), {})
        cls = fault_class(ev.kind, ev.message, p)
        flag, expected = expected_reaction(ev.message, ev.kind, signal, cls)
        entry = {"message": ev.message, "signal": signal, "kind": ev.kind, "fault_class": cls,
                 "injected_at_s": round(ev.t_s, 3), "expected_reaction": expected,
                 "detected_after_s": None, "reaction": "none", "reaction_after_s": None, "flags": {}}
        # flags that rose during the fault (already set before it: not this fault's doing)
        for col in FLAG_COLUMNS:
            if col not in tr:
                continue
            before = bool(i0 > 0 and tr[col][i0 - 1] == 1)
            r = _first(tr[col][:i1] == 1, i0)
            if r is not None and not before:
                entry["flags"][col] = round(float(t[r] - ev.t_s), 3)
        flags = entry["flags"]
        if ev.message == "TCM_ClutchCmd":
            lost = [e for e in plant_events if e.kind == "tcm_commands_lost" and ev.t_s - 1e-9 <= e.t_s <= t_end]
            if lost:
                # the plant unpowers the actuators: both clutches open at their fall rate (a short loss
                # may end before they are fully open: then reaction_after_s stays None)
                entry["detected_after_s"] = round(lost[0].t_s - ev.t_s, 3)
                entry["reaction"] = "clutches_open"
                d = int(np.searchsorted(t, lost[0].t_s - 1e-9))
                r = _first(((tr["force_c1_n"] <= 0.0) & (tr["force_c2_n"] <= 0.0))[:i1], d)
                if r is not None:
                    entry["reaction_after_s"] = round(float(t[r] - ev.t_s), 3)
        elif flags:
            own = flag if flag in flags else next((c for c in FLAG_COLUMNS if c in flags and c != "limp_home"), None)
            if own is not None:
                entry["detected_after_s"] = flags[own]
            if "limp_home" in flags:
                entry["reaction"], entry["reaction_after_s"] = "limp_home", flags["limp_home"]
            elif own is not None:
                entry["reaction"], entry["reaction_after_s"] = SUBSTITUTE[own], flags[own]
        entry["as_expected"] = entry["reaction"] == (expected or "none")
        out.append(entry)
    return out


def clutch_temperature_summary(tr: dict[str, np.ndarray]) -> tuple[dict[str, float], float]:
    """Plant clutch temperature maxima and the worst |TCM estimate - plant| over the run."""
    tmax = {"c1": round(float(np.max(tr["clutch_temp_c1_c"])), 1), "c2": round(float(np.max(tr["clutch_temp_c2_c"])), 1)}
    err = max(float(np.max(np.abs(tr["clutch_temp_est_c1_c"] - tr["clutch_temp_c1_c"]))),
              float(np.max(np.abs(tr["clutch_temp_est_c2_c"] - tr["clutch_temp_c2_c"]))))
    return tmax, round(err, 1)


def creep_speed_kmh(tr: dict[str, np.ndarray], min_len_s: float = 5.0) -> float | None:
    """Steady speed in the longest stretch with the lever in D or R, pedal and brake released."""
    t = tr["t_s"]
    mask = (tr["app_pct"] == 0) & (tr["brake_pct"] == 0) & np.isin(tr["lever"], (1, 3))
    best = None
    i, n = 0, len(t)
    while i < n:
        if not mask[i]:
            i += 1
            continue
        j = i
        while j < n and mask[j]:
            j += 1
        if t[j - 1] - t[i] >= min_len_s and (best is None or j - i > best[1] - best[0]):
            best = (i, j)
        i = j
    if best is None:
        return None
    i, j = best
    tail = t[i:j] >= t[j - 1] - 2.0
    return round(float(np.mean(tr["v_kmh"][i:j][tail])), 2)


def refused_requests(tr: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    r = tr["refuse_reason"]
    out = []
    for i in np.flatnonzero((r != 0) & (np.concatenate(([0], r[:-1])) != r)):
        out.append({"t_s": round(float(tr["t_s"][i]), 3), "reason": REFUSE_NAMES.get(int(r[i]), str(int(r[i]))),
                    "lever": LEVER_NAMES.get(int(tr["lever"][i]), "?")})
    return out
