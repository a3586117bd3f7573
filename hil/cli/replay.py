"""``dct-hil replay``: the command line of :mod:`hil.logs.replay`."""
from __future__ import annotations

import argparse
import math
import sys
import threading

import can

import hil.logs.replay as lib_replay
from hil.logs.io import LogError, read_frames
from hil.logs.record import bus_config, open_bus
from hil.logs.replay import (
    HELP,
    node_ids,
    parse_channel_map,
    parse_ids,
    replay_frames,
    select_frames,
)
from hil.rig.signals import StopSignals


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("replay", help=HELP, description=lib_replay.__doc__.split("\n", 1)[1],
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="CAN log (.log, .asc, .blf, ...)")
    p.add_argument("--interface", "-i", help="python-can interface (default: python-can's config)")
    p.add_argument("--channel", "-c", help="bus channel (default: python-can's config)")
    p.add_argument("--bitrate", "-b", type=int, help="bit rate in bit/s, passed to the bus")
    p.add_argument("--allow-network", action="store_true",
                   help="udp_multicast: allow a group whose route leaves this machine")
    p.add_argument("--speed", type=float, default=1.0, help="time factor: 2 plays twice as fast (default 1)")
    p.add_argument("--loop", type=int, default=1, metavar="N", help="play N times; 0 = until Ctrl-C (default 1)")
    p.add_argument("--start", type=float, metavar="S", help="first log second to play (from the first frame)")
    p.add_argument("--end", type=float, metavar="S", help="last log second to play")
    p.add_argument("--ids", metavar="0x100,0x120", help="only these identifiers")
    p.add_argument("--nodes", metavar="ECM,ABS", help="only the messages these DBC nodes send")
    p.add_argument("--channel-map", action="append", metavar="LOG=BUS",
                   help="send frames logged on channel LOG to bus channel BUS (repeatable)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress display")
    p.set_defaults(func=cmd_replay)
    return p


def cmd_replay(args) -> int:
    try:
        return _cmd_replay(args)
    except KeyboardInterrupt:          # Ctrl-C before playback started
        print("\nreplay: interrupted", file=sys.stderr)
        return 130


def _cmd_replay(args) -> int:
    from hil.rig.options import UsageError
    if not (args.speed > 0 and math.isfinite(args.speed)):
        raise UsageError(f"--speed {args.speed}: must be a positive number")
    if args.loop < 0:
        raise UsageError(f"--loop {args.loop}: must be 0 (forever) or more")
    for name in ("start", "end"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise UsageError(f"--{name} {v}: not a finite number of seconds")
    if args.start is not None and args.end is not None and args.end < args.start:
        raise UsageError(f"--end {args.end} is before --start {args.start}")
    try:
        ids = None
        if args.ids or args.nodes:
            ids = set()
            if args.ids:
                ids |= parse_ids(args.ids)
            if args.nodes:
                ids |= node_ids(args.nodes.split(","))
        cmap = parse_channel_map(args.channel_map)
        frames = read_frames(args.file)
        for p in frames.problems[:5]:
            print(f"replay: {p}", file=sys.stderr)
        if frames.n_problems:
            print(f"replay: {args.file}: {frames.n_problems} unreadable lines/parts skipped", file=sys.stderr)
        positions = select_frames(frames, args.start, args.end, ids)
        if not len(frames):
            raise LogError(f"{args.file}: no frames in the log")
        if not len(positions):
            span = frames.t.max() - frames.t0
            raise LogError(f"{args.file}: no frame matches the selection (the log spans 0 .. {span:.3f} s)")
        cfg = bus_config(args.interface, args.channel, args.bitrate, args.allow_network)
    except LogError as e:
        raise UsageError(str(e)) from None

    # one bus per target channel
    targets: dict[int, str] = {}
    for ci, name in enumerate(frames.channels):
        targets[ci] = cmap.get(str(name), cfg["channel"]) if name is not None else cfg["channel"]
    unknown = set(cmap) - {str(c) for c in frames.channels}
    if unknown:
        print(f"replay: warning: --channel-map for channel(s) {', '.join(sorted(unknown))} not in the log "
              f"(log channels: {', '.join(str(c) for c in frames.channels)})", file=sys.stderr)
    buses: dict[str, can.BusABC] = {}
    try:
        for chan in dict.fromkeys(targets.values()):
            buses[chan] = open_bus({**cfg, "channel": chan})
    except LogError as e:
        for b in buses.values():
            b.shutdown()
        raise UsageError(str(e)) from None
    bus_of = {ci: buses[ch] for ci, ch in targets.items()}
    chan_arr = frames.channel

    def send(pos: int, msg: can.Message) -> None:
        msg.channel = None
        bus_of[int(chan_arr[pos])].send(msg)

    span = (frames.t[positions[-1]] - frames.t[positions[0]]) / args.speed
    show = not args.quiet and (span > 2.0 or args.loop != 1)
    print(f"replay: {args.file}: {len(positions)} frames over {span:.2f} s"
          f"{'' if args.loop == 1 else ', loop %s' % (args.loop or 'forever')} -> "
          f"{cfg['interface']} {', '.join(buses)}", file=sys.stderr, flush=True)
    stop = threading.Event()
    try:
        with StopSignals(stop):
            stats = replay_frames(frames, positions, send, args.speed, args.loop, stop,
                                  sys.stderr if show else None)
    finally:
        for b in buses.values():
            b.shutdown()
    print(f"replay: {stats.summary()}", file=sys.stderr)
    if stats.aborted or (stats.send_errors and not stats.sent):
        return 1
    return 130 if stats.interrupted else 0
