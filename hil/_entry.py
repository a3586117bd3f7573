"""The ``dct-hil`` console script: imports the command line inside a guard, so a Ctrl-C during the
start-up imports (numba, python-can: about a second) ends with exit 130 and a line, not a traceback.

It also keeps python-can from importing asammdf when the command has no use for it. ``import can``
imports ``can.io.mf4``, which imports asammdf (and with it pandas, pyarrow and canmatrix) whenever
it is installed (python-can issue #935, open): 0.8-1.2 s of every start in an environment with the
``mdf`` or ``test`` extras, for a log format the command never touches. A command that names an MDF
file or the ``mdf`` command (any argument containing "mf4" or "mdf") keeps it; for the others, the
asammdf import fails as if it were not installed, which python-can handles (its MF4 reader and
writer then refuse with a clear error, and our ``dct-hil mdf`` is never among those commands).
"""
from __future__ import annotations

import sys
from typing import Sequence

#: Modules python-can imports at ``import can`` only to offer the MF4 format.
MDF_MODULES = ("asammdf",)


def needs_mdf(argv: Sequence[str]) -> bool:
    """Whether a command line may read or write an MDF file (or run ``dct-hil mdf``)."""
    return any("mf4" in a.lower() or "mdf" in a.lower() for a in argv)


def skip_unused_mdf_import(argv: Sequence[str]) -> bool:
    """Hide asammdf from this process unless ``argv`` may need it; only before python-can is
    imported (afterwards it is loaded or not, and hiding it would change nothing but our own
    ``dct-hil mdf``'s check). Returns whether it was hidden."""
    if needs_mdf(argv) or "can" in sys.modules:
        return False
    for name in MDF_MODULES:
        sys.modules.setdefault(name, None)      # None: "import asammdf" raises ImportError
    return all(sys.modules.get(name) is None for name in MDF_MODULES)


def main() -> int:
    try:
        skip_unused_mdf_import(sys.argv[1:])
        from hil.cli import main as cli_main
    except KeyboardInterrupt:
        print("dct-hil: interrupted", file=sys.stderr)
        return 130
    return cli_main()
