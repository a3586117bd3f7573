"""``dct-hil run``: a scenario closed loop, in lockstep on the in-process bus (the default) or paced
by the wall clock on a python-can bus (``--realtime``); writes summary.json, trace.csv and can.log."""
from __future__ import annotations

import argparse
import json
import os
import threading
from pathlib import Path

from hil.rig.options import UsageError, positive_seconds, split_overrides
from hil.rig.runner import run_lockstep, write_can_log, write_trace_csv
from hil.rig.scenario import load_scenario
from hil.testing.metrics import (
    format_launch_table,
    format_preselections,
    format_shift_table,
)
from hil.testing.summary import format_adaptation, format_frames_line, format_judgement, run_summary
from plant.params import load_params
from tcm.calibration import load_calibration


def add_subparser(sub) -> argparse.ArgumentParser:
    r = sub.add_parser("run", help="run a scenario closed loop (lockstep on the in-process bus, or --realtime)")
    r.add_argument("scenario", help="a built-in scenario (dct-hil scenarios lists them) or a path to a scenario .toml")
    r.add_argument("--out", help="output directory (default runs/SCENARIO)")
    r.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a plant parameter or TCM calibration by dotted name (repeatable)")
    r.add_argument("--realtime", action="store_true", help="pace by the wall clock on a python-can bus (hil.rig.realtime)")
    r.add_argument("--interface", "-i", help="with --realtime: python-can interface (virtual, udp_multicast, socketcan)")
    r.add_argument("--channel", "-c", help="with --realtime: channel (vcan0, can0, a multicast group)")
    r.add_argument("--bitrate", "-b", type=int, help="with --realtime: bit rate in bit/s")
    r.add_argument("--tcm-command", metavar="CMD", help="with --realtime: start this TCM instead of ours")
    r.add_argument("--lead-ms", type=float, metavar="MS",
                   help="with --realtime: each node's step starts this long before its frames' release (default 3 ms, "
                        "hil.rig.rt_clock.LEAD_S)")
    r.add_argument("--allow-network", action="store_true",
                   help="with --realtime: allow udp_multicast on a group not routed via loopback")
    r.add_argument("--virtual-time", action="store_true",
                   help="the TCM as a process (ours, or --tcm-command) in lockstep with the plant over the bus of "
                        "--interface/--channel: each tick granted by HIL_SimClock, completed by TCM_SimAck")
    r.add_argument("--tcm-timeout", type=float, metavar="S",
                   help="with --virtual-time: a TCM that does not acknowledge a tick within S s of wall time is "
                        "reported and marked absent (default 2)")
    r.set_defaults(func=cmd_run)
    return r


def cmd_run(args) -> int:
    plant_over, tcm_over = split_overrides(args.set or [])
    params = load_params().with_overrides(plant_over)
    cal = load_calibration(tcm_over)
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    if args.virtual_time:
        result = _run_virtual_time(args, scenario, params)      # a TCM process, tick by tick over the bus
    elif args.tcm_timeout is not None:
        raise UsageError("--tcm-timeout goes with --virtual-time")
    elif args.realtime or args.interface or args.channel or args.bitrate or args.tcm_command or args.allow_network \
            or args.lead_ms is not None:
        result = _run_realtime(args, scenario, params, cal)      # wall-clock paced, on a python-can bus
    else:
        result = run_lockstep(scenario, params, cal)
    return write_outputs(result, params, out)


def write_outputs(result, params, out: Path) -> int:
    """summary.json, trace.csv and can.log of a drive in ``out``, and its figures on the console."""
    out.mkdir(parents=True, exist_ok=True)
    scenario = result.scenario
    summary = run_summary(result, params)
    if getattr(result, "realtime", None):
        summary["realtime"] = result.realtime
    if getattr(result, "virtual_time", None):
        summary["virtual_time"] = result.virtual_time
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
    if (judgement := format_judgement(summary)) is not None:
        print(judgement)
    if summary["tcm_adaptation"] is not None:
        print(format_adaptation(summary["tcm_adaptation"]))
    if "realtime" in summary:
        from hil.rig.realtime import format_realtime
        print(format_realtime(summary["realtime"]))
    if "virtual_time" in summary:
        from hil.rig.vt_run import format_virtual_time
        print(format_virtual_time(summary["virtual_time"]))
    print(f"results in {out}/ (summary.json, trace.csv, can.log)")
    return 0


def _run_realtime(args, scenario, params, cal):
    """The real-time branch of :func:`cmd_run`: checks the options, runs, returns the result (with
    ``.realtime``). The real-time modules are imported here: a lockstep run does not load them."""
    from hil.rig.buses import BusError, bus_settings
    from hil.rig.realtime import run_realtime
    from hil.rig.rt_clock import lead_s_from_ms
    from hil.rig.rt_options import RealtimeError, RtOptions
    from hil.rig.signals import StopSignals
    if not getattr(args, "realtime", False):
        raise UsageError("--interface, --channel, --bitrate, --tcm-command, --lead-ms and --allow-network need "
                         "--realtime (the lockstep run uses its own virtual bus)")
    try:
        lead_s = None if args.lead_ms is None else lead_s_from_ms(args.lead_ms)
    except ValueError as e:
        raise UsageError(str(e)) from None
    try:
        cfg = bus_settings(args.interface or ("virtual" if not os.environ.get("CAN_INTERFACE") else None),
                           args.channel, args.bitrate, allow_network=bool(args.allow_network))
    except BusError as e:
        raise UsageError(str(e)) from None
    if cfg["interface"] == "virtual" and args.tcm_command:
        raise UsageError("--tcm-command needs an interface that crosses processes (udp_multicast, socketcan)")
    tcm = args.tcm_command if args.tcm_command else "auto"
    tcm_sets = [s for s in (args.set or []) if s.strip().startswith("tcm.")]
    stop = threading.Event()
    try:
        with StopSignals(stop):
            return run_realtime(scenario, params, cal, cfg, tcm=tcm, tcm_sets=tcm_sets,
                                opts=RtOptions.from_env(lead_s=lead_s), stop=stop)
    except (BusError, RealtimeError) as e:
        raise UsageError(str(e)) from None


def _run_virtual_time(args, scenario, params):
    """The virtual-time branch of :func:`cmd_run`: our TCM (``dct-hil tcm --virtual-time``) or
    ``--tcm-command`` as a process, on ``--interface``/``--channel``."""
    from hil.rig.buses import BusError, bus_settings
    from hil.rig.signals import StopSignals
    from hil.rig.virtual_time import VirtualTimeError
    from hil.rig.vt_run import VtOptions, run_virtual_time
    if args.realtime or args.lead_ms is not None:
        raise UsageError("--virtual-time and --realtime/--lead-ms exclude each other")
    try:
        cfg = bus_settings(args.interface, args.channel, args.bitrate, allow_network=bool(args.allow_network))
    except BusError as e:
        raise UsageError(str(e)) from None
    if cfg["interface"] == "virtual":
        raise UsageError("--virtual-time runs the TCM as a process: give an interface that crosses processes "
                         "(-i udp_multicast in a private network namespace, -i socketcan -c vcan0)")
    opts = VtOptions()
    if args.tcm_timeout is not None:
        opts.tcm_timeout_s = positive_seconds(args.tcm_timeout, "--tcm-timeout")
    tcm_sets = [s for s in (args.set or []) if s.strip().startswith("tcm.")]
    if args.tcm_command and tcm_sets:
        raise UsageError("--set tcm.* calibrates our TCM, not the one of --tcm-command")
    stop = threading.Event()
    try:
        with StopSignals(stop):
            return run_virtual_time(scenario, params, cfg, tcm=args.tcm_command or "process", tcm_sets=tcm_sets,
                                    opts=opts, stop=stop)
    except (BusError, VirtualTimeError) as e:
        raise UsageError(str(e)) from None
