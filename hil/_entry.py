"""The ``dct-hil`` console script: imports the command line inside a guard, so a Ctrl-C during the
start-up imports (numba, python-can: about a second) ends with exit 130 and a line, not a traceback."""
from __future__ import annotations

import sys


def main() -> int:
    try:
        from hil.cli import main as cli_main
    except KeyboardInterrupt:
        print("dct-hil: interrupted", file=sys.stderr)
        return 130
    return cli_main()
