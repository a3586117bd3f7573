"""dct-hil: the command line of the DCT HIL rig, one thin module per subcommand that parses its
options and calls the library (:mod:`hil.rig`, :mod:`hil.logs`, :mod:`hil.testing`,
:mod:`hil.tools`); this package holds the parser and :func:`main`, which turns the library's errors
into ``dct-hil: error: ...`` and an exit status (2 for a bad option or input, 1 for an OS error,
130 for Ctrl-C).

    dct-hil run case1 [--out DIR] [--set plant.vehicle.mass_kg=1500 --set tcm.shift.torque_phase_s=0.2]
    dct-hil params [--json]
    dct-hil scenarios
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import Sequence

from hil.rig.options import UsageError
from hil.rig.scenario import ScenarioError
from plant.params import ParamError
from tcm.calibration import CalibrationError

#: the subcommands, in the order of ``dct-hil --help``: each module adds one (or two) with
#: ``add_subparser(subparsers)`` and does its work through the library
COMMANDS: tuple[str, ...] = ("hil.cli.run", "hil.cli.params", "hil.cli.scenarios", "hil.cli.decode", "hil.cli.plot",
                             "hil.cli.record", "hil.cli.replay", "hil.cli.replay_tcm", "hil.cli.nodes",
                             "hil.cli.sweep", "hil.cli.mdf", "hil.cli.monitor")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dct-hil", description="DCT HIL emulator: plant and TCM on CAN")
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMANDS:          # one module per subcommand (cantools style)
        importlib.import_module(module).add_subparser(sub)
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
    from hil.cli import main as _main  # UsageError is the one the subcommands raise
    sys.exit(_main())
