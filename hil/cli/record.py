"""``dct-hil record``: the command line of :mod:`hil.logs.record`."""
from __future__ import annotations

import argparse
import math
import sys
import threading

import hil.logs.record as lib_record
from hil.logs.io import DEFAULT_BITRATE, LogError, log_suffix, open_writer
from hil.logs.record import (
    CATCH_UP_S,
    HELP,
    RCVBUF_BYTES,
    Recorder,
    bus_config,
    open_bus,
    record,
)
from hil.rig.signals import StopSignals


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("record", help=HELP, description=lib_record.__doc__.split("\n", 1)[1],
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--interface", "-i", help="python-can interface (virtual, socketcan, pcan, ...)")
    p.add_argument("--channel", "-c", help="channel of the interface (can0, vcan0, PCAN_USBBUS1, ...)")
    p.add_argument("--bitrate", "-b", type=int, help="bit rate in bit/s (passed to the bus; bus load)")
    p.add_argument("--allow-network", action="store_true",
                   help="udp_multicast: allow a group whose route leaves this machine")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="log to write (.log, .asc, .blf, ...)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: Ctrl-C / SIGTERM)")
    p.add_argument("--quiet", "-q", action="store_true", help="no live status line")
    p.add_argument("--rcvbuf", type=int, default=RCVBUF_BYTES, metavar="BYTES",
                   help="receive buffer to ask for on the bus socket (SocketCAN, udp_multicast), so that a "
                        f"stalled recorder loses nothing; 0 = the system default (default {RCVBUF_BYTES})")
    p.set_defaults(func=cmd_record)
    return p


def cmd_record(args) -> int:
    try:
        return _cmd_record(args)
    except KeyboardInterrupt:          # Ctrl-C before the recording started
        print("\nrecord: interrupted", file=sys.stderr)
        return 130


def _cmd_record(args) -> int:
    from hil.rig.options import UsageError
    if args.duration is not None and not (args.duration >= 0 and math.isfinite(args.duration)):
        raise UsageError(f"--duration {args.duration}: must be a non-negative number of seconds")
    if args.bitrate is not None and args.bitrate <= 0:
        raise UsageError(f"--bitrate {args.bitrate}: must be positive")
    if args.rcvbuf < 0:
        raise UsageError(f"--rcvbuf {args.rcvbuf}: must be 0 (system default) or a number of bytes")
    suffix, _ = log_suffix(args.output)
    try:
        from can.io.logger import MESSAGE_WRITERS
        if suffix not in MESSAGE_WRITERS or suffix == ".txt":
            open_writer(args.output)        # raises the LogError with the known formats
        cfg = bus_config(args.interface, args.channel, args.bitrate, args.allow_network)
        bus = open_bus(cfg)
    except LogError as e:
        raise UsageError(str(e)) from None
    bitrate = int(cfg.get("bitrate") or DEFAULT_BITRATE)
    stop = threading.Event()
    try:
        try:
            rec = Recorder(bus, args.output, bitrate, args.rcvbuf)
        except LogError as e:
            raise UsageError(str(e)) from None
        buf = ""
        if rec.rcvbuf is not None:
            buf = f"; receive buffer {rec.rcvbuf // 2 // 1024} KiB"
            if args.rcvbuf and rec.rcvbuf // 2 < args.rcvbuf:
                buf += f" (asked for {args.rcvbuf // 1024} KiB; net.core.rmem_max caps it without CAP_NET_ADMIN)"
        with StopSignals(stop) as sigs:
            print(f"record: recording {cfg['interface']} {cfg['channel']} into {args.output} "
                  f"({'for %g s' % args.duration if args.duration is not None else 'Ctrl-C or SIGTERM stops'}"
                  f"{buf})", file=sys.stderr, flush=True)
            reason = record(rec, args.duration, stop, None if args.quiet else sys.stderr)
            if reason == "stop":
                reason = sigs.received or "stop"
    finally:
        bus.shutdown()
    secs = rec.elapsed
    load = rec.load(rec.meter.bits, secs)
    print(("\n" if not args.quiet else "") +
          f"record: {rec.meter.frames} frames in {secs:.1f} s ({rec.meter.frames / secs if secs > 0 else 0:.0f} frames/s, "
          f"mean bus load {100 * load:.1f} %) -> {args.output} (stopped by {reason})", file=sys.stderr)
    if rec.caught_up is False:
        print(f"record: warning: still behind the bus {CATCH_UP_S:g} s after the stop: frames received "
              "before it but still queued were not written", file=sys.stderr)
    if rec._listener_error is not None:
        print(f"dct-hil: error: recording stopped: {type(rec._listener_error).__name__}: "
              f"{rec._listener_error}", file=sys.stderr)
        return 1
    return 0
