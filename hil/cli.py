"""dct-hil: the command line of the DCT HIL rig.

    dct-hil run case1 [--out DIR] [--set plant.vehicle.mass_kg=1500 --set tcm.shift.torque_phase_s=0.2]
    dct-hil params [--json]
    dct-hil scenarios
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
from pathlib import Path
from typing import Any, Sequence

from plant.params import ParamError, derived_figures, load_params
from tcm.calibration import CalibrationError, load_calibration

from .metrics import format_launch_table, format_preselections, format_shift_table, summarize
from .production_metrics import clutch_temperature_summary, creep_speed_kmh, fault_reactions, refused_requests
from .runner import run_lockstep, tcm_adaptation, write_can_log, write_trace_csv
from .scenario import ScenarioError, builtin_names, load_scenario


#: modules of hil that each add one subcommand with ``add_subparser(subparsers)``
EXTRA_COMMANDS: tuple[str, ...] = ("decode", "plot", "record", "replay", "replay_tcm", "nodes_cli", "sweep", "mdf", "monitor")


class UsageError(Exception):
    pass


def split_overrides(pairs: Sequence[str]) -> tuple[dict[str, str], dict[str, str]]:
    """--set plant.<section>.<key>=V / tcm.<section>.<key>=V -> (plant overrides, tcm overrides)."""
    plant, tcm = {}, {}
    for item in pairs:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not value.strip():
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. plant.vehicle.mass_kg=1500")
        room, _, name = key.partition(".")
        if room == "plant":
            plant[name] = value
        elif room == "tcm":
            tcm[name] = value
        else:
            raise UsageError(f"--set {key!r}: names start with plant. or tcm. (see `dct-hil params`)")
    return plant, tcm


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


def run_summary(result, plant_params) -> dict[str, Any]:
    m = summarize(result.trace)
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
        "launch": m["launch"],
        "launches": m["launches"],
        "shifts": m["shifts"],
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
                              "start a drive from it); null when the TCM ran in another process",
            "frames.errors": "frames of the DBC's messages the receivers rejected; unknown ids counted apart",
        },
    }


def cmd_run(args) -> int:
    plant_over, tcm_over = split_overrides(args.set or [])
    params = load_params().with_overrides(plant_over)
    cal = load_calibration(tcm_over)
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    if args.realtime or args.interface or args.channel or args.bitrate or args.tcm_command or args.allow_network \
            or args.lead_ms is not None:
        from .realtime import run_from_args          # wall-clock paced, on a python-can bus
        result = run_from_args(args, scenario, params, cal)
    else:
        result = run_lockstep(scenario, params, cal)
    summary = run_summary(result, params)
    if getattr(result, "realtime", None):
        summary["realtime"] = result.realtime
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    write_trace_csv(result.trace, out / "trace.csv")
    write_can_log(result.log, out / "can.log")
    print(f"{scenario.name}: {summary['duration_s']} s simulated in {summary['wall_s']} s "
          f"({summary['realtime_factor']}x real time), {summary['frames']['sent']} frames, "
          f"{format_frames_line(summary['frames'])}")
    launch = summary["launch"] or {}
    print(f"launch: {launch.get('duration_s')} s, engagement force {launch.get('engagement_force_n')} N, "
          f"lock jerk {launch.get('lock_jerk_m_s3')} m/s^3; "
          f"0-100 km/h: {summary['time_0_100_kmh_s']} s (gear {summary['gear_at_100_kmh']}); "
          f"v_max {summary['v_max_kmh']} km/h; stalled: {summary['stalled']}; "
          f"energy balance error {summary['energy_balance_error']:.2e}")
    if len(summary["launches"]) > 1:
        print(format_launch_table(summary["launches"]))
    print(format_shift_table(summary["shifts"]))
    print(format_preselections(summary["preselections"]))
    if summary["tcm_adaptation"] is not None:
        print(format_adaptation(summary["tcm_adaptation"]))
    if "realtime" in summary:
        from .realtime import format_realtime
        print(format_realtime(summary["realtime"]))
    print(f"results in {out}/ (summary.json, trace.csv, can.log)")
    return 0


def cmd_params(args) -> int:
    ps = load_params()
    cal = load_calibration()
    derived = derived_figures(ps)
    doc = {"plant": {f"plant.{k}": v for k, v in ps.as_dict().items()},
           "tcm": {f"tcm.{k}": v for k, v in cal.as_dict().items()},
           "derived": derived,
           "reflected_inertia_kgm2": derived["reflected_inertia_kgm2"]}
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print("# plant parameters (override with --set plant.NAME=VALUE)")
    for k, v in doc["plant"].items():
        print(f"{k} = {v['value']} [{v['unit']}]  -- {v['source']}")
    print("\n# TCM calibration (override with --set tcm.NAME=VALUE)")
    for k, v in doc["tcm"].items():
        print(f"{k} = {v}")
    print("\n# derived figures")
    print(json.dumps(derived, indent=2))
    return 0


def cmd_scenarios(args) -> int:
    for name in builtin_names():
        s = load_scenario(name)
        print(f"{name:10s} {s.duration_s:6.1f} s  {s.description.splitlines()[0] if s.description else ''}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dct-hil", description="DCT HIL emulator: plant and TCM on CAN")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run a scenario closed loop (lockstep, virtual bus)")
    r.add_argument("scenario", help="built-in name (case1, case2, case3) or a path to a scenario .toml")
    r.add_argument("--out", help="output directory (default runs/SCENARIO)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a plant parameter or TCM calibration by dotted name (repeatable)")
    r.add_argument("--realtime", action="store_true", help="pace by the wall clock on a python-can bus (hil.realtime)")
    r.add_argument("--interface", "-i", help="with --realtime: python-can interface (virtual, udp_multicast, socketcan)")
    r.add_argument("--channel", "-c", help="with --realtime: channel (vcan0, can0, a multicast group)")
    r.add_argument("--bitrate", "-b", type=int, help="with --realtime: bit rate in bit/s")
    r.add_argument("--tcm-command", metavar="CMD", help="with --realtime: start this TCM instead of ours")
    r.add_argument("--lead-ms", type=float, metavar="MS",
                   help="with --realtime: each node's step starts this long before its frames' release (default 3 ms, "
                        "hil.rt_clock.LEAD_S)")
    r.add_argument("--allow-network", action="store_true",
                   help="with --realtime: allow udp_multicast on a group not routed via loopback")
    r.set_defaults(func=cmd_run)
    pa = sub.add_parser("params", help="print the plant parameters, TCM calibration and derived figures")
    pa.add_argument("--json", action="store_true")
    pa.set_defaults(func=cmd_params)
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=cmd_scenarios)
    for module in EXTRA_COMMANDS:          # one module per further subcommand (cantools style)
        importlib.import_module(f"hil.{module}").add_subparser(sub)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (UsageError, ScenarioError, ParamError, CalibrationError) as e:
        print(f"dct-hil: error: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:           # `dct-hil ... | head`: the reader has gone, nothing to say
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())   # the interpreter's final flush goes nowhere
        except OSError:
            pass
        return 0
    except OSError as e:
        print(f"dct-hil: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("dct-hil: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":       # `python -m hil.cli`: run the imported module's main, whose
    from hil.cli import main as _main   # UsageError is the one the subcommands raise
    sys.exit(_main())
