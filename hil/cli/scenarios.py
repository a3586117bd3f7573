"""``dct-hil scenarios``: the built-in scenarios, one a line."""
from __future__ import annotations

import argparse

from hil.rig.scenario import builtin_names, load_scenario


def add_subparser(sub) -> argparse.ArgumentParser:
    sc = sub.add_parser("scenarios", help="list the built-in scenarios")
    sc.set_defaults(func=cmd_scenarios)
    return sc


def cmd_scenarios(args) -> int:
    names = builtin_names()
    width = max(map(len, names))
    for name in names:
        s = load_scenario(name)
        print(f"{name:{width}s} {s.duration_s:6.1f} s  {s.description.splitlines()[0] if s.description else ''}")
    return 0
