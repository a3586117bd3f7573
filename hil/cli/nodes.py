"""``dct-hil plant`` and ``dct-hil tcm``: one node each, in real or virtual time, on a python-can bus.

    dct-hil tcm   --interface socketcan --channel vcan0
    dct-hil plant --interface socketcan --channel vcan0 --scenario case1 --out runs/case1-rt
    dct-hil plant -i socketcan -c vcan0 --duration 60          # held at defaults: lever D, standing

``plant`` plays the powertrain and the rest of the bus (ECM, ABS, gear lever, HIL I/O). With
``--scenario`` it waits for any TCM on the bus (TCM_ClutchCmd heard, TCM_Status without
limp-home), then drives the scenario in real time and writes summary.json (with ``realtime``),
trace.csv and can.log like ``dct-hil run``; without, it holds the driver inputs at their defaults
until ``--duration`` or Ctrl-C. ``tcm`` runs our TCM until ``--duration``, Ctrl-C or SIGTERM.
Both report on stderr when the other side appears, goes and comes back, and a status line with
their real-time health every ``--status-interval`` seconds; ``--stats-out FILE`` writes their
counters as JSON at the end.

``--virtual-time``: instead of the wall clock, both run off ``HIL_SimClock``: the plant grants each
10 ms tick and waits for the TCM's ``TCM_SimAck`` (``--tcm-timeout``, default 2 s of wall time,
before it reports the TCM absent and goes on without waiting); timestamps are simulated time and a
deterministic TCM gives the same bytes every run (``hil.rig.virtual_time`` states the rule).

``--interface``/``--channel``/``--bitrate`` not given come from python-can's configuration
(``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``~/.canrc``). ``udp_multicast`` is refused
unless its group's route is via loopback (``--allow-network`` overrides): see ``hil.rig.buses``.
``--rt-priority N`` asks for SCHED_FIFO priority N and ``--cpu N`` pins the process (also from
``DCT_HIL_RT_PRIORITY``, ``DCT_HIL_PLANT_CPU``/``DCT_HIL_TCM_CPU``), ``--idle-poll`` holds
``/dev/cpu_dma_latency`` at 0 (``DCT_HIL_IDLE_POLL=1``); when not permitted the node runs on with a
note. ``dct-hil run --realtime`` takes the same settings from those environment variables.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import threading
from pathlib import Path

from hil.rig.buses import BusError, bus_settings
from hil.rig.rt_clock import LEAD_S, lead_s_from_ms

__all__ = ["add_subparser", "cmd_plant", "cmd_tcm"]


def _bus_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--interface", "-i", help="python-can interface (virtual, udp_multicast, socketcan, ...)")
    p.add_argument("--channel", "-c", help="channel (vcan0, can0, a multicast group such as 239.74.163.2)")
    p.add_argument("--bitrate", "-b", type=int, help="bit rate in bit/s (passed to the bus)")
    p.add_argument("--allow-network", action="store_true",
                   help="let udp_multicast send on a group whose route is not via loopback (leaves the machine)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter by dotted name")
    p.add_argument("--stats-out", metavar="FILE", help="write the node's counters as JSON at the end")
    p.add_argument("--status-interval", type=float, default=2.0, metavar="S",
                   help="live status line every S seconds (0: events only; default 2)")
    p.add_argument("--lead-ms", type=float, default=LEAD_S * 1e3, metavar="MS",
                   help=f"a tick's step starts this long before its frames' release time (default {LEAD_S * 1e3:g} ms)")
    p.add_argument("--rt-priority", type=int, metavar="N", help="SCHED_FIFO priority N (when permitted)")
    p.add_argument("--cpu", type=int, metavar="N", help="pin the process to CPU N (when permitted)")
    p.add_argument("--idle-poll", action="store_true",
                   help="hold cpu_dma_latency at 0: CPUs poll instead of idling (fewer late wake-ups in a VM; "
                        "burns the cores)")
    p.add_argument("--quiet", "-q", action="store_true", help="events only, no status lines")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--virtual-time", action="store_true",
                   help="run off HIL_SimClock instead of the wall clock (the rule: hil.rig.virtual_time, the DBC's "
                        "comments on HIL_SimClock and TCM_SimAck)")


def add_subparser(subparsers) -> None:
    doc = __doc__.split("\n", 1)[1]
    p = subparsers.add_parser("plant", help="run only the plant and its rest of the bus, in real time, on a CAN bus",
                              description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    _bus_options(p)
    p.add_argument("--scenario", "-s", help="drive this scenario once a TCM is heard (default: hold the defaults)")
    p.add_argument("--out", help="output directory with --scenario (default runs/SCENARIO)")
    p.add_argument("--no-wait", action="store_true", help="start the scenario at once, TCM or not")
    p.add_argument("--wait-timeout", type=float, metavar="S",
                   help="give up when no TCM is heard within S seconds (default: wait for ever; virtual time: 120 s)")
    p.add_argument("--tcm-timeout", type=float, metavar="S",
                   help="with --virtual-time: a TCM that does not acknowledge a tick within S s of wall time is "
                        "reported and marked absent (default 2)")
    p.set_defaults(func=cmd_plant)
    t = subparsers.add_parser("tcm", help="run only our TCM, in real time, on a CAN bus",
                              description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    _bus_options(t)
    t.set_defaults(func=cmd_tcm)


def _cfg(args):
    from hil.rig.options import UsageError
    try:
        return bus_settings(args.interface, args.channel, args.bitrate, allow_network=args.allow_network)
    except BusError as e:
        raise UsageError(str(e)) from None


def _opts(args, cpu_env: str):
    from hil.rig.options import UsageError
    from hil.rig.realtime import RtOptions
    try:
        lead_s = lead_s_from_ms(args.lead_ms)
    except ValueError as e:
        raise UsageError(str(e)) from None
    cpu = args.cpu if args.cpu is not None else (int(os.environ[cpu_env]) if os.environ.get(cpu_env) else None)
    return RtOptions.from_env(lead_s=lead_s, status_interval_s=args.status_interval, quiet=args.quiet,
                              rt_priority=args.rt_priority, cpu=cpu, idle_poll=args.idle_poll or None)


def _write_json(path: str, doc) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    Path(tmp).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def cmd_tcm(args) -> int:
    from hil.rig.options import UsageError, split_overrides
    from hil.rig.realtime import serve_tcm
    from hil.rig.signals import StopSignals
    from hil.testing.summary import format_adaptation
    from tcm.calibration import load_calibration
    plant_over, tcm_over = split_overrides(args.set or [])
    if plant_over:
        raise UsageError("dct-hil tcm takes only tcm.* overrides")
    cal = load_calibration(tcm_over)
    cfg = _cfg(args)
    if args.virtual_time:
        return _tcm_virtual(args, cfg, cal)
    opts = _opts(args, "DCT_HIL_TCM_CPU")
    stop = threading.Event()
    try:
        with StopSignals(stop):
            stats = serve_tcm(cfg, cal, opts, duration_s=args.duration, stop=stop)
    except BusError as e:
        raise UsageError(str(e)) from None
    if args.stats_out:
        _write_json(args.stats_out, stats)
    t = stats["ticks"]
    print(f"tcm: {t['ticks']} ticks, {stats['frames_sent']} frames sent, {stats['frames_received']} received, "
          f"{stats['errors_total']} rejected, overruns {t['overruns']}, skipped ticks {t['skipped_ticks']}, "
          f"cpu {stats['cpu_pct']} %", file=sys.stderr)
    print(format_adaptation(stats["tcm_adaptation"]), file=sys.stderr)
    return 0


def _tcm_virtual(args, cfg, cal) -> int:
    from hil.rig.options import UsageError
    from hil.rig.signals import StopSignals
    from hil.rig.virtual_time import serve_tcm_virtual
    from hil.testing.summary import format_adaptation
    if cfg["interface"] == "virtual":
        raise UsageError("--virtual-time: the TCM is a process of its own, on a bus that crosses processes "
                         "(udp_multicast, socketcan)")
    stop = threading.Event()
    try:
        with StopSignals(stop):
            stats = serve_tcm_virtual(cfg, cal, duration_s=args.duration, stop=stop,
                                      out=None if args.quiet else sys.stderr)
    except BusError as e:
        raise UsageError(str(e)) from None
    if args.stats_out:
        _write_json(args.stats_out, stats)
    print(f"tcm: virtual time, {stats['ticks']} ticks (last {stats['last_tick']}), {stats['frames_sent']} frames sent, "
          f"{stats['frames_received']} received, {stats['errors_total']} rejected, "
          f"{stats['clock_repeats_ignored']} clock repeats ignored", file=sys.stderr)
    print(format_adaptation(stats["tcm_adaptation"]), file=sys.stderr)
    return 0


def _plant_virtual(args, params, scenario, cfg) -> int:
    from hil.rig.options import UsageError, positive_seconds
    from hil.rig.signals import StopSignals
    from hil.rig.virtual_time import VirtualTimeError
    from hil.rig.vt_run import VtOptions, format_virtual_time, run_virtual_time
    if args.no_wait:
        raise UsageError("--no-wait: in virtual time the plant waits for the TCM's first acknowledgement")
    opts = VtOptions(out=sys.stderr)
    if args.tcm_timeout is not None:
        opts.tcm_timeout_s = positive_seconds(args.tcm_timeout, "--tcm-timeout")
    if args.wait_timeout is not None:
        opts.wait_tcm_s = positive_seconds(args.wait_timeout, "--wait-timeout")
    stop = threading.Event()
    try:
        with StopSignals(stop):
            result = run_virtual_time(scenario, params, cfg, tcm=None, opts=opts, stop=stop, duration_s=args.duration)
    except (BusError, VirtualTimeError) as e:
        raise UsageError(str(e)) from None
    vt = result.virtual_time
    if args.stats_out:
        _write_json(args.stats_out, _plant_stats(result, "virtual_time", vt))
    if scenario is not None:
        from hil.cli.run import write_outputs
        write_outputs(result, params, Path(args.out) if args.out else Path("runs") / scenario.name)
    else:
        print(format_virtual_time(vt))
    return 0


def _plant_stats(result, key: str, report) -> dict:
    """The plant's counters for --stats-out, with the run's real-time or virtual-time report."""
    return {"node": "plant", "frames_sent": result.frames_sent, "frames_received": result.frames_received,
            "errors_total": result.frame_errors, "plant_events": [vars(e) for e in result.plant.events], key: report}


def cmd_plant(args) -> int:
    from hil.rig.options import UsageError, split_overrides
    from hil.rig.realtime import RealtimeError, format_realtime, run_realtime
    from hil.rig.runner import write_can_log, write_trace_csv
    from hil.rig.scenario import load_scenario
    from hil.rig.signals import StopSignals
    from hil.testing.summary import run_summary
    from plant.params import load_params
    plant_over, tcm_over = split_overrides(args.set or [])
    if tcm_over:
        raise UsageError("dct-hil plant takes only plant.* overrides")
    params = load_params().with_overrides(plant_over)
    scenario = load_scenario(args.scenario) if args.scenario else None
    if scenario is None and (args.out or args.no_wait):
        raise UsageError("--out and --no-wait go with --scenario")
    cfg = _cfg(args)
    if args.virtual_time:
        return _plant_virtual(args, params, scenario, cfg)
    if args.tcm_timeout is not None:
        raise UsageError("--tcm-timeout goes with --virtual-time")
    opts = _opts(args, "DCT_HIL_PLANT_CPU")
    opts.wait_tcm_s = args.wait_timeout
    if scenario is not None and args.duration is not None:
        scenario.duration_s = min(scenario.duration_s, args.duration)
    stop = threading.Event()
    try:
        with StopSignals(stop):
            result = run_realtime(scenario, params, None, cfg, tcm=None, opts=opts, stop=stop,
                                  duration_s=args.duration, wait_for_tcm=not args.no_wait if scenario else False)
    except (BusError, RealtimeError) as e:
        raise UsageError(str(e)) from None
    rt = result.realtime
    if args.stats_out:
        _write_json(args.stats_out, _plant_stats(result, "realtime", rt))
    if scenario is None:
        print(format_realtime(rt))
        return 0
    out = Path(args.out) if args.out else Path("runs") / scenario.name
    out.mkdir(parents=True, exist_ok=True)
    summary = run_summary(result, params)
    summary["realtime"] = rt
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    write_trace_csv(result.trace, out / "trace.csv")
    write_can_log(result.log, out / "can.log")
    from hil.testing.metrics import format_preselections, format_shift_table
    print(f"{scenario.name}: {summary['duration_s']} s in real time on {rt['interface']} {rt['channel']}, "
          f"{summary['frames']['sent']} frames sent by the plant, {summary['frames']['errors']} frame errors")
    print(format_shift_table(summary["shifts"]))
    print(format_preselections(summary["preselections"]))
    print(format_realtime(rt))
    print(f"results in {out}/ (summary.json, trace.csv, can.log)")
    return 0
