"""Writing CAN logs: python-can's writer for a path's suffix, and :func:`write_frames` for a
:class:`~hil.logs.frames.Frames` or messages.
"""
from __future__ import annotations

import pathlib
from typing import Any, Iterable

import can

from hil.logs.formats import log_suffix, writable_suffixes
from hil.logs.frames import Frames, LogError


def open_writer(path: str | pathlib.Path, **kwargs: Any) -> can.io.generic.MessageWriter:
    """python-can's writer for the suffix of ``path``; :class:`LogError` on an unknown one."""
    path = str(path)
    from can.io.logger import MESSAGE_WRITERS
    suffix, _ = log_suffix(path)
    if suffix not in MESSAGE_WRITERS or suffix == ".txt":
        known = ", ".join(s for s in writable_suffixes() if s != ".txt")
        raise LogError(f"{path}: cannot write log format {suffix or '(no suffix)'!r}; "
                       f"python-can writes {known}")
    try:
        return can.Logger(path, **kwargs)
    except (OSError, ValueError) as e:
        raise LogError(f"{path}: cannot write: {getattr(e, 'strerror', None) or e}") from None


def write_frames(frames: Frames | Iterable[can.Message], path: str | pathlib.Path) -> int:
    """Write frames (a :class:`Frames` or messages) with python-can's writer; frames written."""
    msgs = frames.messages() if isinstance(frames, Frames) else frames
    n = 0
    w = open_writer(path)
    try:
        for m in msgs:
            w.on_message_received(m)
            n += 1
    finally:
        w.stop()
    return n
