"""What the rig saw go wrong with the TCM, each with its time and cause (``summary["tcm_report"]``):

- ``command_losses``: every loss of TCM_ClutchCmd the plant acted on (both clutches opened), with
  the frames of the message rejected from its last good frame to its resumption (or the drive's
  end) by kind -- CRC, counter, DLC, out of range, malformed -- and the cycles with no frame at
  all (``silent_cycles``); ``cause`` names the largest (``silence`` when nothing came). Commands
  never heard at all are an entry from 0 s with ``never_heard`` true.
- ``bad_crc``: per TCM message, the frames on the bus whose CRC was wrong, the first one's id,
  time, expected and received CRC, and a ``hint`` when the received one is the CRC over the data
  id's bytes in the other order (high byte first; the DBC says low byte first).
- ``tcm_heard``: a frame of the TCM's passed its CRC at least once (false: the TCM was never
  heard, whatever it sent).
- ``silent_at_end``: the TCM sent nothing from ``last_frame_s`` to the drive's end (a TCM killed
  for good), if that is more than 3 cycles.
- ``invalid_sync_targets``: TCM_ClutchCmd frames with a SyncTarget value the DBC does not allow for
  the shaft (the plant rejects it and keeps the gear): count and the first.
- ``clutch_tie_ups``: the clutches fighting (:func:`tie_ups`).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from dbc import crc8_sae_j1850, e2e_signal_names, frame_crc, load_database, messages_sent_by

#: a clutch tie-up: both clutches transmit torque of opposite signs, the smaller above this [N m]
#: for at least TIE_UP_MIN_S. Opposing torque means one clutch drives the gearbox while the other
#: drags it back against the engine: power circulates through the gears and both clutches heat up.
#: Our TCM's torque phases share the torque with one sign (opposing mean torque 0.0 N m in every
#: bundled scenario); 20 N m is ~8 % of the clutch's 250 N m capacity, above the drag of an open
#: clutch and the synchronizer's reaction, and a fight of 4000 N on both clutches gives ~300 N m.
TIE_UP_TORQUE_NM = 20.0
#: ... lasting at least this long (a 10 ms frame of opposing torque at a lock is the driveline's ringing)
TIE_UP_MIN_S = 0.05
#: the TCM silent for longer than this many of its cycles at the drive's end is reported
SILENT_CYCLES = 3

_KIND_CAUSE = {"checksum": "crc", "counter": "counter", "dlc": "dlc", "range": "out_of_range",
               "malformed": "malformed"}


def _rejected(before, after) -> dict[str, int]:
    """Frames of the message rejected between two MessageStatus counts, by cause."""
    def n(st, name):
        return 0 if st is None else getattr(st, f"{name}_errors" if name != "malformed" else "malformed")
    return {cause: n(after, k) - n(before, k) for k, cause in _KIND_CAUSE.items() if n(after, k) - n(before, k)}


def command_losses(plant, t_end_s: float) -> list[dict[str, Any]]:
    """The plant's losses of TCM_ClutchCmd (plant.command_losses) with their causes."""
    rx = plant.receiver
    cycle = rx.cycle_time_s("TCM_ClutchCmd")
    end_counts = rx.status("TCM_ClutchCmd", t_end_s)
    losses = list(getattr(plant, "command_losses", []))
    out = []
    if rx.last_rx("TCM_ClutchCmd") is None:
        out.append(_loss_entry(0.0, None, None, None, end_counts, t_end_s, cycle, never=True))
    for loss in losses:
        after = loss.counts_after if loss.t_resumed_s is not None else end_counts
        out.append(_loss_entry(loss.t_s, loss.last_good_s, loss.t_resumed_s, loss.counts_before, after,
                               t_end_s, cycle))
    return out


def _loss_entry(t_s, last_good_s, resumed_s, before, after, t_end_s, cycle, never=False) -> dict[str, Any]:
    rejected = _rejected(before, after)
    until = t_end_s if resumed_s is None else resumed_s
    expected = int(round((until - (0.0 if last_good_s is None else last_good_s)) / cycle)) - 1
    silent = max(0, expected - sum(rejected.values()))
    counts = {**rejected, "silence": silent} if silent else rejected
    cause = max(counts, key=counts.get) if counts else "silence"
    entry = {"t_s": round(t_s, 3), "last_good_frame_s": None if last_good_s is None else round(last_good_s, 3),
             "resumed_s": None if resumed_s is None else round(resumed_s, 3), "cause": cause,
             "rejected_frames": rejected, "silent_cycles": silent}
    if never:
        entry["never_heard"] = True
    return entry


def _tcm_messages(db) -> dict[int, str]:
    return {db.get_message_by_name(m).frame_id: m for m in messages_sent_by("TCM", db)
            if e2e_signal_names(db.get_message_by_name(m))[0] is not None}


def bad_crc(log, db=None) -> tuple[list[dict[str, Any]], bool]:
    """(per TCM message with bad-CRC frames on the bus: the first one's figures, whether any TCM
    frame passed its CRC)."""
    db = db or load_database()
    ids = _tcm_messages(db)
    bad: dict[int, dict[str, Any]] = {}
    heard = False
    for m in log:
        name = ids.get(m.arbitration_id)
        data = bytes(m.data) if m.data is not None else b""
        if name is None or len(data) != 8:
            continue
        want = frame_crc(m.arbitration_id, data)
        if want == data[0]:
            heard = True
            continue
        ev = bad.get(m.arbitration_id)
        if ev is None:
            fid = m.arbitration_id
            swapped = crc8_sae_j1850(bytes((fid >> 8, fid & 0xFF)) + data[1:8])
            ev = bad[fid] = {"message": name, "id": f"0x{fid:03X}", "frames": 0,
                             "first_t_s": round(float(m.timestamp), 3),
                             "expected_crc": f"0x{want:02X}", "received_crc": f"0x{data[0]:02X}",
                             "hint": "the received CRC covers the data id high byte first (the DBC: low byte "
                                     "first)" if swapped == data[0] else None}
        ev["frames"] += 1
    return sorted(bad.values(), key=lambda e: e["first_t_s"]), heard


def silent_at_end(log, t_end_s: float, db=None) -> dict[str, Any] | None:
    """The TCM's last frame and how long it was silent before the drive's end, if more than
    SILENT_CYCLES of its cycles (None: it was heard to the end, or never: see ``tcm_heard``)."""
    db = db or load_database()
    ids = {db.get_message_by_name(m).frame_id: m for m in messages_sent_by("TCM", db)}
    last = {}
    for m in log:
        if m.arbitration_id in ids:
            last[ids[m.arbitration_id]] = float(m.timestamp)
    if not last:
        return None
    t_last = max(last.values())
    cycle = min(db.get_message_by_name(n).cycle_time or 10 for n in last) / 1000.0
    if t_end_s - t_last <= SILENT_CYCLES * cycle + 1e-9:
        return None
    return {"last_frame_s": round(t_last, 3), "silent_s": round(t_end_s - t_last, 3),
            "messages": sorted(last)}


def invalid_sync_targets(plant) -> dict[str, Any] | None:
    n = getattr(plant, "invalid_commands", 0)
    first = getattr(plant, "first_invalid_command", None)
    if not n:
        return None
    t, shaft, value = first if first is not None else (None, None, None)
    return {"count": n, "first_t_s": None if t is None else round(t, 3),
            "first_signal": None if shaft is None else f"SyncTargetP{shaft}", "first_value": value}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    e = np.flatnonzero(np.diff(np.concatenate(([0], mask.astype(int), [0]))))
    return list(zip(e[::2].tolist(), e[1::2].tolist()))


def tie_ups(tr: dict[str, np.ndarray], shifts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Every clutch tie-up (TIE_UP_TORQUE_NM, TIE_UP_MIN_S): ``t_s``, ``duration_s``, the largest
    opposing torque, ``energy_j`` (the friction heat of both clutches over it, from the plant's
    accumulators), ``circulating_energy_j`` (the opposing torque times the engine speed,
    integrated: the power that went round through the gears), the lowest acceleration and largest
    |jerk| over it, and ``in_shift`` (the shift's "from-to" whose window it overlaps, or None)."""
    t = tr["t_s"]
    if len(t) < 3:
        return []
    dt = float(t[1] - t[0])
    a, b = tr["torque_c1_nm"], tr["torque_c2_nm"]
    opp = np.where(a * b < 0.0, np.minimum(np.abs(a), np.abs(b)), 0.0)
    jerk = np.gradient(tr["accel_m_s2"], dt)
    heat = tr["friction_energy_c1_j"] + tr["friction_energy_c2_j"]
    out = []
    for i0, i1 in _runs(opp > TIE_UP_TORQUE_NM):
        if (i1 - i0) * dt < TIE_UP_MIN_S - 1e-9:
            continue
        w = slice(i0, i1)
        circ = float(np.sum(opp[w] * tr["engine_rpm"][w] * np.pi / 30.0) * dt)
        out.append({"t_s": round(float(t[i0]), 3), "duration_s": round((i1 - i0) * dt, 3),
                    "max_opposing_torque_nm": round(float(np.max(opp[w])), 1),
                    "energy_j": round(float(heat[min(i1, len(t) - 1)] - heat[max(i0 - 1, 0)]), 1),
                    "circulating_energy_j": round(circ, 1),
                    "min_accel_m_s2": round(float(np.min(tr["accel_m_s2"][w])), 3),
                    "max_abs_jerk_m_s3": round(float(np.max(np.abs(jerk[max(i0 - 1, 0):i1 + 1]))), 3),
                    "in_shift": _shift_at(shifts, float(t[i0]), float(t[i1 - 1]))})
    return out


def _shift_at(shifts, t0: float, t1: float) -> str | None:
    for s in shifts:
        end = s["t_start_s"] + (s.get("duration_s") or 0.0)
        if s["t_start_s"] - 1e-9 <= t1 and t0 <= end + 1e-9:
            return f"{s['from_gear']}-{s['to_gear']}"
    return None


def tcm_report(result, shifts: list[dict[str, Any]]) -> dict[str, Any]:
    """``summary["tcm_report"]`` of a run (the module's keys)."""
    tr = result.trace
    t_end = float(tr["t_s"][-1]) if len(tr["t_s"]) else 0.0
    log = getattr(result, "log", None) or []
    crc, heard = bad_crc(log)
    return {"command_losses": command_losses(result.plant, t_end),
            "bad_crc": crc, "tcm_heard": heard if log else None,
            "silent_at_end": silent_at_end(log, t_end),
            "invalid_sync_targets": invalid_sync_targets(result.plant),
            "clutch_tie_ups": tie_ups(tr, shifts)}


def format_tcm_report(report: dict[str, Any], truth: dict[str, Any] | None = None) -> str | None:
    """The warnings of :func:`tcm_report` (and the TCM_Status disagreements of ``truth``), one
    line each, for the CLI; None if there is nothing to say."""
    lines = []
    if report.get("tcm_heard") is False:
        lines.append("TCM never heard: no frame of the TCM's passed its CRC")
    for c in report.get("bad_crc", []):
        lines.append(f"bad CRC: {c['frames']} frames of {c['message']} ({c['id']}), the first at {c['first_t_s']:.2f} s: "
                     f"expected {c['expected_crc']}, received {c['received_crc']}" + (f" ({c['hint']})" if c["hint"] else ""))
    for q in report.get("command_losses", []):
        why = ", ".join(f"{k} {n}" for k, n in {**q["rejected_frames"], "silence": q["silent_cycles"]}.items() if n)
        back = f"resumed at {q['resumed_s']:.2f} s" if q["resumed_s"] is not None else "never resumed"
        head = "TCM commands never received" if q.get("never_heard") else f"TCM commands lost at {q['t_s']:.2f} s ({back})"
        lines.append(f"{head}: {q['cause']}" + (f" ({why})" if why else ""))
    if report.get("silent_at_end"):
        s = report["silent_at_end"]
        lines.append(f"TCM silent from {s['last_frame_s']:.2f} s to the end ({s['silent_s']:.2f} s)")
    if report.get("invalid_sync_targets"):
        v = report["invalid_sync_targets"]
        lines.append(f"invalid synchronizer targets: {v['count']}, the first at {v['first_t_s']:.2f} s "
                     f"({v['first_signal']} = {v['first_value']}), rejected by the plant")
    for k in report.get("clutch_tie_ups", []):
        where = f"in the {k['in_shift']} shift" if k["in_shift"] else "outside any shift"
        lines.append(f"clutch tie-up at {k['t_s']:.2f} s for {k['duration_s']:.2f} s {where}: up to "
                     f"{k['max_opposing_torque_nm']:.0f} N m against each other, {k['energy_j']:.0f} J of heat, "
                     f"a_min {k['min_accel_m_s2']:.2f} m/s^2, jerk {k['max_abs_jerk_m_s3']:.0f} m/s^3")
    lines.extend(format_disagreement(d) for d in (truth or {}).get("disagreements", []))
    return "\n".join(lines) if lines else None


def format_disagreement(d: dict[str, Any]) -> str:
    """One of ``truth["disagreements"]`` (:func:`hil.testing.truth.judge`) as a sentence."""
    what, at = d["kind"], f"{d['t_s']:.2f} s"
    pair = f"{d['from_gear']}-{d['to_gear']}" if "from_gear" in d else None
    if what == "shift_not_on_tcm_status":
        return f"TCM_Status: the {pair} shift the plant made at {at} was not shown (TargetGear, CurrentGear)"
    if what == "shift_claimed_not_in_plant":
        return f"TCM_Status: the {pair} shift claimed at {at} has no torque transfer to a lock in the plant"
    if what == "launch_not_on_tcm_status":
        return f"TCM_Status: the launch in gear {d['gear']} the plant made at {at} was not shown (ShiftPhase 5)"
    if what == "launch_claimed_not_in_plant":
        return f"TCM_Status: the launch in gear {d['gear']} claimed at {at} has no clutch lock in the plant"
    if "_claimed_plant_made_" in what:
        claimed, made = what.split("_claimed_plant_made_")
        return (f"TCM_Status: the {claimed} {d['claimed']} claimed at {at} ended in a lock the plant reached "
                f"as a {made} {d['plant']}")
    if what == "claimed_gear_not_locked":
        return (f"TCM_Status: CurrentGear {d['claimed_gear']} from {at} for {d['duration_s']:.2f} s while the "
                f"plant was locked in gear {d['locked_gear']}")
    return f"TCM_Status against the plant: {d}"
