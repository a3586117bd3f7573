"""``dct-hil monitor``: the command line of :mod:`hil.tools.monitor`."""
from __future__ import annotations

import argparse
import math

from hil.tools.monitor import DESCRIPTION, HELP, BusMonitor, load_dbcs, run_monitor


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("monitor", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--interface", "-i", help="python-can interface (virtual, socketcan, udp_multicast, ...)")
    p.add_argument("--channel", "-c", help="python-can channel (vcan0, can0, a virtual channel name, ...)")
    p.add_argument("--bitrate", "-b", type=int, help="bit rate for the bus load (default: the bus's, the DBC's, 500000)")
    p.add_argument("--allow-network", action="store_true", help="udp_multicast: allow a group routed off this machine")
    p.add_argument("--dbc", action="append", metavar="FILE|dct|ford",
                   help="DBC to decode with (repeatable; default dct, the shipped dct_hscan.dbc)")
    p.add_argument("--refresh", type=float, default=5.0, metavar="HZ", help="screen updates per second (default 5)")
    p.add_argument("--timeout-cycles", type=float, default=3.0, metavar="N",
                   help="a message times out after N cycle times without a frame (default 3)")
    p.add_argument("--duration", type=float, metavar="S", help="quit after S seconds (exit 0)")
    # an in-process feeder (the virtual bus is per process): the lockstep plant + TCM on the channel
    p.add_argument("--feed-scenario", metavar="SCENARIO", help=argparse.SUPPRESS)
    p.add_argument("--feed-profile", choices=("dct", "ford"), default="dct", help=argparse.SUPPRESS)
    p.add_argument("--feed-speed", type=float, default=1.0, help=argparse.SUPPRESS)
    p.add_argument("--feed-duration", type=float, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_monitor)
    return p


def cmd_monitor(args) -> int:
    from hil.logs.io import LogError
    from hil.rig.buses import BusError, NodeBus, bus_settings, describe
    from hil.rig.options import UsageError
    try:
        import rich  # noqa: F401 - the screen
    except ImportError:
        raise UsageError("the monitor needs the package rich (pip install 'dct-hil[monitor]')") from None
    if not (args.refresh > 0 and math.isfinite(args.refresh)):
        raise UsageError(f"--refresh {args.refresh}: must be a positive number")
    if not (args.timeout_cycles > 0 and math.isfinite(args.timeout_cycles)):
        raise UsageError(f"--timeout-cycles {args.timeout_cycles}: must be a positive number")
    try:
        dbs = load_dbcs(args.dbc)
    except LogError as e:
        raise UsageError(str(e)) from None
    try:
        cfg = bus_settings(args.interface, args.channel, args.bitrate, allow_network=args.allow_network)
    except BusError as e:
        raise UsageError(str(e)) from None
    feeder = None
    if args.feed_scenario:
        if cfg.get("interface") != "virtual":
            raise UsageError("--feed-scenario feeds python-can's in-process virtual bus: use --interface virtual")
        from hil.rig.scenario import load_scenario
        from hil.tools.monitor_feed import Feeder
        feeder = Feeder(load_scenario(args.feed_scenario), str(cfg["channel"]), profile=args.feed_profile,
                        speed=args.feed_speed, duration_s=args.feed_duration)
    try:
        node = NodeBus(cfg, "monitor")
    except BusError as e:
        raise UsageError(str(e)) from None
    bitrate = args.bitrate or cfg.get("bitrate")
    mon = BusMonitor(dbs, bitrate=bitrate, timeout_cycles=args.timeout_cycles)
    try:
        if feeder is not None:
            feeder.start()
        return run_monitor(node.bus, mon, refresh_hz=args.refresh, duration_s=args.duration,
                           title=describe(cfg), feeder=feeder)
    finally:
        if feeder is not None:
            feeder.stop()
        node.shutdown()
