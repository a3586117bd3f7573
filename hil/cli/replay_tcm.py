"""``dct-hil replay-tcm``: the command line of :mod:`hil.testing.replay_tcm`."""
from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import sys
from pathlib import Path

import hil.testing.replay_tcm as lib_replay_tcm
from hil.logs.io import LogError
from hil.testing.replay_tcm import (
    ReplayTcmError,
    Tolerances,
    _db,
    external_tolerances,
    format_report,
    replay_tcm,
)


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("replay-tcm", help="feed a recorded drive's plant-side frames into a TCM and compare "
                              "what it sends with the recording",
                              description=lib_replay_tcm.__doc__.split("\n\n")[0])
    p.add_argument("file", help="a recorded drive (.log, .asc, .blf, ... as `dct-hil run` or `record` write them)")
    p.add_argument("--tcm-command", metavar="CMD", help="an external TCM to start (default: ours, in lockstep)")
    p.add_argument("--interface", "-i", help="with --tcm-command: python-can interface (udp_multicast, socketcan)")
    p.add_argument("--channel", "-c", help="with --tcm-command: channel")
    p.add_argument("--bitrate", "-b", type=int)
    p.add_argument("--virtual-time", action="store_true",
                   help="with --tcm-command: run it tick by tick off the rig's HIL_SimClock (zero tolerances)")
    p.add_argument("--allow-network", action="store_true", help="let udp_multicast use a route off this machine")
    p.add_argument("--set", action="append", metavar="tcm.KEY=VALUE", default=[],
                   help="calibration override for our TCM (repeatable)")
    p.add_argument("--tol", action="append", metavar="SIGNAL=VALUE", default=[],
                   help="absolute tolerance of one TCM signal in DBC units (repeatable)")
    p.add_argument("--time-tol-s", type=float, help="time tolerance (default 0 for ours, 0.05 for an external TCM)")
    p.add_argument("--rel-tol", type=float, help="default signal tolerance as a fraction of its DBC range "
                   "(default 0.01 for ours, 0.05 for an external TCM)")
    p.add_argument("--shift-tol-s", type=float, default=0.05, help="shift start/duration tolerance (default 0.05)")
    p.add_argument("--skip-s", type=float, help="compare signals from this time on (default 0 for ours; 0.1 for an "
                   "external TCM, which the lead-in has running already at t=0)")
    p.add_argument("--max-frames", type=int, help="frames of one signal allowed to diverge (default 0 for ours; "
                   "5 for an external TCM: its control cycle is not in phase with the recording's)")
    p.add_argument("--json", metavar="OUT", help="write the report as JSON")
    p.add_argument("-o", "--out-log", metavar="FILE", help="write the replayed TCM frames to a log")
    p.set_defaults(func=cmd_replay_tcm)
    return p


def _tolerances(args) -> Tolerances:
    db = _db()
    sigs = {s.name for m in db.messages if "TCM" in m.senders for s in m.signals}
    tol = {}
    for item in args.tol:
        name, sep, val = item.partition("=")
        name = name.strip()
        if not sep or name not in sigs:
            raise ReplayTcmError(f"--tol {item!r}: give SIGNAL=VALUE with a TCM signal ({', '.join(sorted(sigs))})")
        try:
            v = float(val)
        except ValueError:
            v = float("nan")
        if not math.isfinite(v) or v < 0:
            raise ReplayTcmError(f"--tol {item!r}: the tolerance must be a number >= 0")
        tol[name] = v
    for name, v in (("--time-tol-s", args.time_tol_s), ("--shift-tol-s", args.shift_tol_s), ("--skip-s", args.skip_s)):
        if v is not None and (not math.isfinite(v) or v < 0):
            raise ReplayTcmError(f"{name} must be >= 0")
    if args.max_frames is not None and args.max_frames < 0:
        raise ReplayTcmError("--max-frames must be >= 0")
    if args.rel_tol is not None and not (math.isfinite(args.rel_tol) and 0 <= args.rel_tol <= 1):
        raise ReplayTcmError("--rel-tol must be between 0 and 1")
    base = external_tolerances() if args.tcm_command and not args.virtual_time else Tolerances()
    return Tolerances(tol, base.time_tol_s if args.time_tol_s is None else args.time_tol_s, args.shift_tol_s,
                      base.skip_s if args.skip_s is None else args.skip_s,
                      base.max_frames if args.max_frames is None else args.max_frames,
                      base.rel_tol if args.rel_tol is None else args.rel_tol)


def cmd_replay_tcm(args) -> int:
    from hil.rig.options import UsageError
    try:
        tol = _tolerances(args)
        cal = None
        sets = list(args.set or [])
        if sets:
            if args.tcm_command:
                raise ReplayTcmError("--set changes our TCM's calibration; it cannot change an external TCM")
            from hil.rig.options import split_overrides
            plant_over, tcm_over = split_overrides(sets)
            if plant_over:
                raise ReplayTcmError(f"--set {', '.join(plant_over)}: replay-tcm has no plant; give tcm.KEY=VALUE")
            from tcm.calibration import load_calibration
            cal = load_calibration(tcm_over)
        cfg = None
        cmd = None
        if args.tcm_command:
            from hil.rig.buses import BusError, bus_settings
            cmd = shlex.split(args.tcm_command)
            if not cmd:
                raise ReplayTcmError("--tcm-command is empty")
            if not args.interface and not os.environ.get("CAN_INTERFACE"):
                raise ReplayTcmError("--tcm-command needs --interface: one that crosses processes (udp_multicast "
                                     "inside a private network namespace, socketcan)")
            try:
                cfg = bus_settings(args.interface, args.channel, args.bitrate, allow_network=bool(args.allow_network))
            except BusError as e:
                raise ReplayTcmError(str(e)) from None
            if cfg["interface"] == "virtual":
                raise ReplayTcmError("--tcm-command needs an interface that crosses processes (udp_multicast, socketcan)")
        elif args.virtual_time:
            raise ReplayTcmError("--virtual-time goes with --tcm-command: ours replays in lockstep with the log already")
        elif args.interface or args.channel or args.bitrate or args.allow_network:
            raise ReplayTcmError("--interface, --channel, --bitrate and --allow-network are for an external TCM "
                                 "(--tcm-command); ours replays in lockstep without a bus")
        report = replay_tcm(args.file, tcm_command=cmd, cfg=cfg, cal=cal, tol=tol, replayed_log=args.out_log,
                            progress=lambda s: print(s, file=sys.stderr), virtual_time=args.virtual_time)
    except (ReplayTcmError, LogError) as e:
        raise UsageError(str(e)) from None
    except ValueError as e:          # a calibration override that does not parse
        raise UsageError(f"replay-tcm: {e}") from None
    print(format_report(report))
    if args.json:
        Path(args.json).write_text(json.dumps(report.to_json(), indent=2) + "\n", encoding="utf-8")
    return 0 if report.passed else 1
