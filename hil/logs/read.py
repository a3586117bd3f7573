"""Reading any CAN log: :func:`read_frames` opens the file (``.gz`` too), hands it to the parser of
its format (:mod:`.candump` for ``.log``, python-can's readers through :mod:`.pycan_readers` for
the others) and says in one line why a file that yields no frame is not a log.

It never raises on bad content: a bad line is skipped and recorded in :attr:`Frames.problems` with
the file and line, and the rest of the file is read. It raises :class:`LogError` (one line naming
the file) only for a file that yields no frame at all because it is not a log: missing, a
directory, an unknown suffix, an empty binary log, a binary file with a text suffix, garbage from
the first line to the last.
"""
from __future__ import annotations

import gzip
import pathlib

from hil.logs.candump import _read_candump
from hil.logs.formats import _format_name, _reader_class, log_suffix
from hil.logs.frames import Frames, LogError, _READ_ERRORS, _exc_name
from hil.logs.pycan_readers import _ReaderLog, _read_binary, _read_text


def read_frames(path: str | pathlib.Path) -> Frames:
    """Every usable frame of the log at ``path``; bad lines go to ``problems``.

    Raises :class:`LogError` (naming the file) only when the file cannot be read at all:
    missing, a directory, an unknown suffix, an empty binary log, or not a log of its
    format from the start (no frame in it and unreadable content: a binary file named
    ``.log``, random text, a foreign binary format).  A text log without any line
    (``candump`` of a silent bus) is an empty :class:`Frames`, not an error.
    """
    path = str(path)
    p = pathlib.Path(path)
    if not p.exists():
        raise LogError(f"{path}: no such file")
    if p.is_dir():
        raise LogError(f"{path}: is a directory, not a log file")
    cls = _reader_class(path)
    suffix, gz = log_suffix(path)
    from can.io.generic import TextIOMessageReader
    text = issubclass(cls, TextIOMessageReader)
    fmt = _format_name(cls, suffix)
    if not text and not gz and _file_size(p) == 0:
        raise LogError(f"{path}: empty file (0 bytes), not a {fmt} log")
    try:
        if text:
            f = gzip.open(path, "rt", encoding="utf-8", errors="replace") if gz else \
                open(path, encoding="utf-8", errors="replace", newline=None)
        else:
            f = gzip.open(path, "rb") if gz else open(path, "rb")
    except OSError as e:
        raise LogError(f"{path}: cannot open: {e.strerror or e}") from None
    with f, _ReaderLog(cls) as log:
        try:
            if suffix == ".log":
                fr = _read_candump(f, path)
            elif text:
                fr = _read_text(cls, f, path, resumable=suffix in (".asc", ".csv"), log=log)
            else:
                fr = _read_binary(cls, f, path, fmt, log=log)
        except _READ_ERRORS as e:   # e.g. a broken .gz stream where a reader cannot go on
            raise LogError(f"{path}: cannot read: {_exc_name(e)}: {e}") from None
    if not len(fr) and fr.n_problems:
        raise LogError(_no_frame_message(path, p, gz, fmt, fr))
    return fr


def _file_size(p: pathlib.Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return -1


def _binary_hint(p: pathlib.Path, gz: bool) -> str:
    """``"binary data (a NUL byte at offset 12)"`` if the start of the file is not text, else ""."""
    try:
        with (gzip.open(p, "rb") if gz else open(p, "rb")) as f:
            head = f.read(8192)
    except (*_READ_ERRORS, ValueError):
        return ""
    nul = head.find(b"\0")
    if nul >= 0:
        return f"binary data (a NUL byte at offset {nul})"
    txt = head.decode("utf-8", errors="replace")
    odd = sum(1 for c in txt if (c < " " and c not in "\t\n\r\f\v") or c == "\ufffd")
    if txt and odd > len(txt) // 10:
        return f"binary data ({odd} of its first {len(txt)} characters are not text)"
    return ""


def _no_frame_message(path: str, p: pathlib.Path, gz: bool, fmt: str, fr: Frames) -> str:
    """One line: why a file that yielded problems and no frame is not a log of its format."""
    first = fr.problems[0] if fr.problems else None
    if fr.where_unit != "line":
        return f"{path}: not a readable {fmt} log: {first.reason if first else 'no frame in it'}"
    hint = _binary_hint(p, gz)
    if hint:
        detail = hint
    elif first is None:
        detail = "nothing readable"
    elif first.kind == "read_error":
        detail = f"{first.where}: {first.reason}"
    else:
        bad = fr.problem_counts.get("bad_line", 0)
        detail = f"{bad} unreadable line{'s' if bad != 1 else ''}, the first: {first.where}: {first.reason}"
    return f"{path}: not a readable {fmt} log: no frame in it; {detail}"
