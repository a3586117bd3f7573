"""A drive's ``summary.json``: the shift, launch and fault figures of the test framework's metrics,
with the frame counts and the plant's energy balance, as ``dct-hil run`` and the test rig write it.
The keys are defined in the document's own ``definitions`` and in docs/metrics.md."""
from __future__ import annotations

from typing import Any

from hil.rig.runner import tcm_adaptation
from hil.testing.metrics import preselection_events, summarize
from hil.testing.production_metrics import (
    clutch_temperature_summary,
    creep_speed_kmh,
    fault_reactions,
    refused_requests,
)
from hil.testing.tcm_report import format_tcm_report, tcm_report
from hil.testing.truth import judge

__all__ = ["run_summary", "frames_summary", "fault_injection_summary", "format_frames_line", "format_adaptation",
           "format_judgement"]


def frames_summary(result) -> dict[str, Any]:
    """Frame counts, the rejected ones by receiver error kind; frames with ids the DBC does not
    have (a flood, foreign traffic) apart, not among the errors."""
    by_kind = dict(getattr(result, "frame_errors_by_kind", None) or {})
    unknown = by_kind.pop("unknown_id", None)
    return {"sent": result.frames_sent, "received": result.frames_received, "errors": result.frame_errors,
            "errors_by_kind": {k: n for k, n in by_kind.items() if n} if by_kind or unknown is not None else None,
            "unknown_id": unknown}


def fault_injection_summary(result) -> dict[str, Any]:
    """What the injector did: per fault (``FaultInjector.summary()``: kind, parameters, start and
    end, frames dropped / delayed / altered / added, first frame affected) and its begin/end events."""
    events = result.fault_events
    per_fault = events.summary() if hasattr(events, "summary") else []
    return {"faults": per_fault,
            "events": [{"t_s": round(e.t_s, 3), "message": e.message, "signal": e.signal, "kind": e.kind,
                        "what": e.what} for e in events]}


def format_frames_line(frames: dict[str, Any]) -> str:
    """``N frame errors (checksum 3, counter_jump 9); M frames with unknown ids`` for the CLI."""
    text = f"{frames['errors']} frame errors"
    kinds = frames.get("errors_by_kind") or {}
    if kinds:
        text += " (" + ", ".join(f"{k} {n}" for k, n in kinds.items()) + ")"
    if frames.get("unknown_id"):
        text += f"; {frames['unknown_id']} frames with unknown ids (not errors of the contract)"
    return text


def format_adaptation(adapt: dict[str, Any] | None) -> str | None:
    """The learned ratios and the --set options that start the next drive from them (a
    production TCM keeps them in non-volatile memory)."""
    if adapt is None:
        return None
    figs = ", ".join(f"{c.upper()} x{a['ratio']:.3f} ({a['learned_s']:.2f} s of slip)" for c, a in adapt.items())
    carry = " ".join(f"--set tcm.adaptation.initial_ratio_{c}={a['ratio']:g}" for c, a in adapt.items())
    return f"friction adaptation: {figs}; to start the next drive from it: {carry}"


def format_judgement(summary: dict[str, Any]) -> str | None:
    """The TCM's faults and TCM_Status's disagreements with the plant, a line each (None: none)."""
    if "tcm_report" not in summary:
        return None
    return format_tcm_report(summary["tcm_report"], summary.get("truth"))


def run_summary(result, plant_params) -> dict[str, Any]:
    m = summarize(result.trace)
    judged = judge(result.trace, m["shifts"], m["launches"])
    if judged["shifts"] != m["shifts"]:          # the plant's shifts: their preselections' windows
        m["preselections"] = preselection_events(result.trace, judged["shifts"])
    pt = result.plant.powertrain
    duration = float(result.trace["t_s"][-1])
    temps, temp_err = clutch_temperature_summary(result.trace)
    return {
        "scenario": result.scenario.name,
        "duration_s": round(duration, 3),
        "wall_s": round(result.wall_s, 3),
        "realtime_factor": round(duration / result.wall_s, 1) if result.wall_s > 0 else None,
        "time_0_100_kmh_s": m["time_0_100_kmh_s"],
        "gear_at_100_kmh": m["gear_at_100_kmh"],
        "v_max_kmh": m["v_max_kmh"],
        "stalled": pt.stalled,
        "engine_rpm_min": m["engine_rpm_min_in_gear"],
        "energy_balance_error": float(f"{pt.energy_balance_error():.3e}"),
        "energy_j": {k: round(v, 1) for k, v in pt.energy_terms_j().items()},
        "launch": judged["launch"],
        "launches": judged["launches"],
        "shifts": judged["shifts"],
        "preselections": m["preselections"],
        "tcm_adaptation": tcm_adaptation(result),
        "frames": frames_summary(result),
        "clutch_temp_max_c": temps,
        "clutch_temp_estimate_error_max_c": temp_err,
        "creep_speed_kmh": creep_speed_kmh(result.trace),
        "refused_requests": refused_requests(result.trace),
        "faults": fault_reactions(result.trace, result.fault_events, result.plant.events),
        "fault_injection": fault_injection_summary(result),
        "invariants": {
            "both_clutches_locked_ticks": int(((result.trace["locked_c1"] == 1) & (result.trace["locked_c2"] == 1)).sum()),
        },
        "truth": judged["truth"],
        "tcm_report": tcm_report(result, judged["shifts"]),
        "plant_events": [{"t_s": round(e.t_s, 3), "kind": e.kind, "detail": e.detail} for e in result.plant.events],
        "definitions": {
            "shift duration": "from the TCM's shift decision (target gear differs from current gear on TCM_Status, "
                              "preselection included) to the lock of the on-coming clutch in the plant",
            "kind": "power-on when the off-going clutch carried more than 10 N m in the first 50 ms",
            "max_abs_jerk_lp_m_s3": "the largest |jerk| over the same span as max_abs_jerk_m_s3, of the acceleration "
                                    "low-passed at 10 Hz (2nd-order Butterworth, forward and back): the jolt felt, "
                                    "without the driveline's ringing at a lock",
            "preselections": "every synchronizer change in the plant, with the largest |jerk| from the frame before "
                             "it to 0.1 s after (its cone torque is reacted at the wheels); in_shift: within a "
                             "shift's window (decision to 0.3 s after lock), whose jerk then holds it too; open_s: "
                             "for a change still synchronizing at the drive's end (to_gear, duration_s null), "
                             "how long it had run",
            "faults": "per injected fault: its class (loss, value, timing, foreign), the reaction expected for "
                      "that message, signal and kind, and the reaction the TCM status and plant showed",
            "fault_injection": "what the injector did to the frames, per fault, with the begin/end times",
            "tcm_adaptation": "our TCM's learned friction per clutch (ratio of its k-factor to the calibrated "
                              "one, learned_s of slip it learned from; tcm.adaptation.initial_ratio_c1/c2 "
                              "start a drive from it; our TCM in a child process reports it at its end); null for "
                              "an external TCM",
            "frames.errors": "frames of the DBC's messages the receivers rejected; unknown ids counted apart",
            "truth": "shifts and launches found from the plant alone (clutch locks in a gear, synchronizers, clutch "
                     "commands; found_by plant, a launch's from_rest false for a rolling re-engagement) and the "
                     "disagreements of TCM_Status with them; shifts, launches and launch keep TCM_Status's event "
                     "where the plant agrees (same gears, same lock) and take the plant's where not",
            "tcm_report": "what went wrong with the TCM, with time and cause: command_losses (TCM_ClutchCmd lost: "
                          "rejected_frames by kind, silent_cycles, cause), bad_crc (per TCM message: first id, "
                          "time, expected_crc, received_crc), tcm_heard, silent_at_end, invalid_sync_targets, "
                          "clutch_tie_ups (opposing clutch torques above 20 N m for 50 ms or more: energy_j of "
                          "friction heat, circulating_energy_j, in_shift)",
        },
    }
