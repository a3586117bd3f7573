"""CAN log files as numpy arrays: the reading and writing API, gathered from the modules that hold
it (``from hil.logs import ...`` re-exports :data:`__all__`).

* :func:`read_frames` (:mod:`.read`) reads any log python-can reads (candump ``-L`` ``.log``,
  ``.asc``, ``.blf``, ``.csv``, ``.trc``, ...; ``.gz`` compressed too) into a :class:`Frames`
  (:mod:`.frames`: struct of arrays: time, id, flags, length, zero-padded payload, source line).
  A bad line is skipped and recorded in :attr:`Frames.problems`; :class:`LogError` only for a
  file that is not a log at all. The parsers: :mod:`.candump` (``.log``), :mod:`.pycan_readers`
  (python-can's readers, made robust).
* :func:`write_frames` and :func:`open_writer` (:mod:`.write`): python-can's writer for the suffix.
* :func:`log_suffix`, :func:`readable_suffixes`, :func:`writable_suffixes` (:mod:`.formats`).
* :func:`frame_bits`, :func:`message_bits` (:mod:`.busload`): bits on the wire of one classic CAN
  frame, stuffing included (worst case), for the bus load.
"""
from __future__ import annotations

from hil.logs.busload import DEFAULT_BITRATE, frame_bits, message_bits  # noqa: F401  (message_bits: not in __all__)
from hil.logs.formats import log_suffix, readable_suffixes, writable_suffixes
from hil.logs.frames import (FLAG_BRS, FLAG_ERR, FLAG_ESI, FLAG_EXT, FLAG_FD, FLAG_RTR, FLAG_RX, Frames, LogError,
                             Problem, frames_from_messages)
from hil.logs.read import read_frames
from hil.logs.write import open_writer, write_frames  # noqa: F401  (open_writer: not in __all__)

__all__ = [
    "FLAG_EXT", "FLAG_RTR", "FLAG_ERR", "FLAG_FD", "FLAG_BRS", "FLAG_ESI", "FLAG_RX",
    "LogError", "Problem", "Frames", "read_frames", "frames_from_messages", "write_frames", "frame_bits",
    "readable_suffixes", "writable_suffixes", "log_suffix", "DEFAULT_BITRATE",
]

