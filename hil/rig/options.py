"""Options every command and the test framework share: what a bad one raises, and ``--set``.

:class:`UsageError` is a bad option or argument; the command line prints it as ``dct-hil: error:``
and exits 2, the test framework lets it through as it is.
"""
from __future__ import annotations

from typing import Sequence

__all__ = ["UsageError", "split_overrides"]


class UsageError(Exception):
    """A bad option or argument: the message names it and says what is expected."""


def split_overrides(pairs: Sequence[str]) -> tuple[dict[str, str], dict[str, str]]:
    """--set plant.<section>.<key>=V / tcm.<section>.<key>=V -> (plant overrides, tcm overrides)."""
    plant, tcm = {}, {}
    for item in pairs:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not value.strip():
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. plant.vehicle.mass_kg=1500")
        room, _, name = key.partition(".")
        if room == "plant":
            plant[name] = value
        elif room == "tcm":
            tcm[name] = value
        else:
            raise UsageError(f"--set {key!r}: names start with plant. or tcm. (see `dct-hil params`)")
    return plant, tcm


def positive_seconds(value: float, option: str) -> float:
    """``value`` of a time option, refused unless it is a positive number of seconds."""
    if not value > 0:
        raise UsageError(f"{option} {value:g}: give a positive number of seconds")
    return value
