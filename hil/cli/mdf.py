"""``dct-hil mdf``: the command line of :mod:`hil.logs.mdf`."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hil.logs.mdf import DESCRIPTION, HELP, MdfError, decoded_log_to_mdf, trace_to_mdf


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("mdf", help=HELP, description=DESCRIPTION,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input", metavar="RUN_DIR|TRACE.csv|LOG",
                   help="a run directory (its trace.csv), a trace.csv, or a CAN log (.log .asc .blf ...)")
    p.add_argument("-o", "--output", metavar="OUT.mf4", help="MDF file (default: next to the input, .mf4)")
    p.add_argument("--with-log", action="store_true",
                   help="run directory: add the run's CAN log, decoded, as one group per message")
    p.add_argument("--signals", metavar="S1,S2,...", help="CAN log: only these signals (as for decode)")
    p.add_argument("--dbc", metavar="FILE.dbc", help="CAN log: decode with this DBC instead of the shipped one")
    p.set_defaults(func=cmd_mdf)
    return p


def cmd_mdf(args) -> int:
    from hil.rig.options import UsageError
    try:
        import asammdf  # noqa: F401
    except ImportError:
        raise UsageError("mdf needs asammdf: pip install -e .[mdf]") from None
    src = Path(args.input)
    if not src.exists():
        raise UsageError(f"{src}: no such file or directory")
    signals = None if args.signals is None else args.signals.split(",")
    try:
        if src.is_dir() or src.suffix.lower() == ".csv":
            path, what = trace_to_mdf(src, args.output, args.with_log, signals, args.dbc,
                                      report=lambda line: print(line, file=sys.stderr))
        else:
            out = Path(args.output) if args.output else src.with_suffix(".mf4")
            info = decoded_log_to_mdf(src, out, signals, args.dbc)
            for line in info["report"]:
                print(line, file=sys.stderr)
            path = info["path"]
            what = f"{info['channels']} signals of {len(info['messages'])} messages, {info['frames']} frames"
    except MdfError as e:
        raise UsageError(str(e)) from None
    print(f"mdf: {what} -> {path}", file=sys.stderr)
    return 0
