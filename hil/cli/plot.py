"""``dct-hil plot``: the command line of :mod:`hil.logs.plot`."""
from __future__ import annotations

import argparse
import math
import sys

import hil.logs.plot as lib_plot
from hil.logs.io import LogError
from hil.logs.plot import HELP, load_plot_data, plot_data


def add_subparser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("plot", help=HELP, description=lib_plot.__doc__.split("\n", 1)[1],
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", metavar="FILE|RUN_DIR",
                   help="a run directory (uses trace.csv, else can.log), a trace.csv, or a CAN log")
    p.add_argument("-o", "--output", required=True, metavar="OUT.png", help="image to write")
    p.add_argument("--start", type=float, metavar="S", help="first second to show")
    p.add_argument("--end", type=float, metavar="S", help="last second to show")
    p.add_argument("--title", help="figure title (default: the source)")
    p.set_defaults(func=cmd_plot)
    return p


def cmd_plot(args) -> int:
    from hil.rig.options import UsageError
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        print("dct-hil: error: plot needs matplotlib: pip install -e .[plot]", file=sys.stderr)
        return 2
    for name in ("start", "end"):
        v = getattr(args, name)
        if v is not None and not math.isfinite(v):
            raise UsageError(f"--{name} {v}: not a finite number of seconds")
    if args.start is not None and args.end is not None and args.end <= args.start:
        raise UsageError(f"--end {args.end} must be after --start {args.start}")
    try:
        data, what = load_plot_data(args.source)
        out = plot_data(data, args.output, args.title or what, args.start, args.end)
    except LogError as e:
        raise UsageError(str(e)) from None
    print(f"plot: {what} -> {out}", file=sys.stderr)
    return 0
