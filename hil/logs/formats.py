"""Which log format a path is: its suffix (``.gz`` seen through), python-can's reader for it,
the suffixes python-can reads and writes, and a format's name for messages.
"""
from __future__ import annotations

import pathlib

from hil.logs.frames import LogError


def readable_suffixes() -> list[str]:
    from can.io.player import MESSAGE_READERS
    return sorted(MESSAGE_READERS)


def writable_suffixes() -> list[str]:
    from can.io.logger import MESSAGE_WRITERS
    return sorted(MESSAGE_WRITERS)


def log_suffix(path: str | pathlib.Path) -> tuple[str, bool]:
    """``(suffix, gzipped)`` of a log path, the suffix lower-case with its dot."""
    p = pathlib.PurePath(path)
    suffixes = [s.lower() for s in p.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        return (suffixes[-2] if len(suffixes) >= 2 else ""), True
    return (suffixes[-1] if suffixes else ""), False


def _reader_class(path: str):
    from can.io.player import MESSAGE_READERS
    suffix, _ = log_suffix(path)
    try:
        return MESSAGE_READERS[suffix]
    except KeyError:
        known = ", ".join(readable_suffixes())
        what = f"suffix {suffix!r}" if suffix else "no suffix"
        raise LogError(f"{path}: unknown log format ({what}); python-can reads {known} "
                       "(optionally .gz compressed)") from None


def _format_name(cls, suffix: str) -> str:
    if suffix == ".log":
        return "candump -L"
    name = cls.__name__
    return name[:-6] if name.endswith("Reader") else name
