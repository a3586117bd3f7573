"""``dct-hil decode``: the command line of :mod:`hil.logs.decode`."""
from __future__ import annotations

import argparse
import math
import os
import sys
import time

from hil.logs.decode import (
    DESCRIPTION,
    HELP,
    decode_frames,
    load_dbc,
    report_lines,
    resolve_signals,
    write_csv,
)
from hil.logs.io import LogError, read_frames


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("decode", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", metavar="FILE", help="CAN log; the format comes from the suffix")
    p.add_argument("--signals", metavar="S1,S2,...",
                   help="signals to decode (Signal or Message.Signal); default all but *_CRC and *_Counter")
    p.add_argument("-o", "--output", metavar="OUT.csv", help="write the CSV here (default stdout)")
    p.add_argument("--period", type=float, metavar="S",
                   help="one row every S seconds (last values) instead of one row per frame")
    p.add_argument("--dbc", metavar="FILE.dbc", help="decode with this DBC instead of the shipped dct_hscan.dbc")
    p.add_argument("--stats", action="store_true", help="print read and decode throughput to stderr")
    p.set_defaults(func=cmd_decode)
    return p


def _no_frames_reason(path: str) -> str:
    try:
        size = os.path.getsize(path)
    except OSError:
        size = -1
    if size == 0:
        return f"{path}: empty file (0 bytes): no frames to decode"
    return f"{path}: no CAN frames in the log (only headers or comments): nothing to decode"


def cmd_decode(args) -> int:
    from hil.rig.options import UsageError
    if args.period is not None and not (args.period > 0 and math.isfinite(args.period)):
        raise UsageError(f"--period {args.period}: must be a positive number of seconds")
    try:
        db = load_dbc(args.dbc)
        names = None if args.signals is None else args.signals.split(",")
        columns = resolve_signals(db, names)
        t = time.perf_counter()
        frames = read_frames(args.file)
        t_read = time.perf_counter() - t
    except LogError as e:
        raise UsageError(str(e)) from None
    if not len(frames):
        raise UsageError(_no_frames_reason(args.file))
    res = decode_frames(frames, db, messages={m for _, m, _ in columns})
    for line in report_lines(res, db=db):
        print(line, file=sys.stderr)
    if res.n_valid == 0:            # a DBC mismatch: nothing to tabulate (the report said why)
        return 2
    t = time.perf_counter()
    try:
        if args.output:
            try:
                out = open(args.output, "w", encoding="utf-8", newline="")
            except OSError as e:
                raise UsageError(f"{args.output}: cannot write: {e.strerror or e}") from None
            with out:
                rows = write_csv(res, columns, out, args.period, db)
        else:
            rows = write_csv(res, columns, sys.stdout, args.period, db)
            sys.stdout.flush()
    except BrokenPipeError:        # `dct-hil decode x.log | head`
        try:
            sys.stdout = open("/dev/null", "w")  # noqa: SIM115 - swallow the final flush
        except OSError:
            pass
        return 0
    t_csv = time.perf_counter() - t
    if args.output:
        print(f"decode: {rows} rows x {len(columns) + 1} columns -> {args.output}", file=sys.stderr)
    if args.stats:
        n = len(frames)
        print(f"decode: read {n} frames in {t_read:.3f} s ({n / max(t_read, 1e-9):,.0f} frames/s); "
              f"decode (check + extract) {res.decode_s:.4f} s ({n / max(res.decode_s, 1e-9):,.0f} frames/s); "
              f"table + CSV {t_csv:.3f} s", file=sys.stderr)
    return 0
