"""python-can's readers, made robust: text logs (``.asc``, ``.csv``) through a line source that lets
the reader resume after a line it raised on; binary logs (``.blf``, ...) up to the damage of a
corrupt or truncated file; and what the readers only log (a TRC line they drop, an ASC line whose
DLC and data length disagree, a BLF container in an unknown compression) caught as a problem of
that line or frame instead of printed.
"""
from __future__ import annotations

import gzip
import logging
import os
import re
import threading

from hil.logs.formats import _format_name
from hil.logs.frames import Frames, LogError, _Builder, _READ_ERRORS, _exc_name


#: a reader that keeps failing is given up after this many resumptions
_MAX_RESUMES = 100_000


class _ReaderLog(logging.Filter):
    """Turns what python-can's reader of one format logs while reading into problems.

    python-can's readers log a warning and go on where they drop a line (TRC), keep a frame
    whose DLC and data length disagree (ASC) or skip a container (BLF).  This filter sits on
    the reader module's logger while the file is read: it keeps the warnings of this thread
    (with the line or frame it was at) and stops them, so they reach neither stderr nor a
    handler of the application; other threads' records pass.
    """

    def __init__(self, cls) -> None:
        super().__init__()
        self.logger = logging.getLogger(getattr(cls, "__module__", "can.io"))
        self.thread = threading.get_ident()
        #: (where, message) in the order logged
        self.records: list[tuple[int, str]] = []
        #: where the reader is: the current line (text) or frame number (binary)
        self.position = lambda: 0

    def filter(self, record: logging.LogRecord) -> bool:
        if record.thread != self.thread or record.levelno < logging.WARNING:
            return True
        try:
            message = record.getMessage()
        except Exception:  # noqa: BLE001 - a bad format string of the reader's
            message = str(record.msg)
        self.records.append((self.position(), message))
        return False

    def take(self) -> list[tuple[int, str]]:
        out, self.records = self.records, []
        return out

    def __enter__(self) -> _ReaderLog:
        self.logger.addFilter(self)
        return self

    def __exit__(self, *exc) -> None:
        self.logger.removeFilter(self)


class _LineSource:
    """File-like line iterator that counts lines and can be primed with extra lines.

    python-can's text readers iterate over ``self.file``; when one raises on a bad line its
    generator is finished, but the same reader (with its header state: base, start time)
    can be iterated again from the next line.  ``ASCReader.__iter__`` first consumes one
    line looking for a header; a primed blank line feeds it.  The lines read since the
    last :meth:`take` are kept so that lines the reader skipped silently can be checked.
    """

    def __init__(self, f) -> None:
        self._f = f
        self.lineno = 0
        self.primed: list[str] = []
        self.pending: list[tuple[int, str]] = []
        #: what the file raised (a .gz cut short or corrupt); the source ends there
        self.error: BaseException | None = None

    def __iter__(self):
        return self

    def __next__(self) -> str:
        if self.primed:
            return self.primed.pop()
        if self.error is not None:
            raise StopIteration
        try:
            line = next(self._f)
        except _READ_ERRORS as e:
            self.error = e
            raise StopIteration from None
        self.lineno += 1
        self.pending.append((self.lineno, line))
        return line

    def readline(self) -> str:
        try:
            return next(self)
        except StopIteration:
            return ""

    def take(self) -> list[tuple[int, str]]:
        out, self.pending = self.pending, []
        return out

    def close(self) -> None:          # the caller closes the real file
        pass


# ASC lines a reader may skip without losing a frame: header, comments, blocks, events
_ASC_KNOWN = re.compile(
    r"\s*($|//|date\s|base\s|(no\s+)?internal\s+events|begin\s+triggerblock|end\s+triggerblock"
    r"|\d+\.\d+\s)", re.IGNORECASE)
# ... but a timestamped line with a numeric channel and a hex id is a frame line
_ASC_FRAME = re.compile(r"\s*\d+\.\d+\s+\d+\s+[0-9A-Fa-f]+x?(\s|$)")
_ASC_EVENT_WORDS = re.compile(r"\s*\d+\.\d+\s+\d+\s+(statistic|errorframe|status|chip)", re.IGNORECASE)
# ... and a line of a time stamp, perhaps a channel, and nothing else was cut short
_ASC_CUT = re.compile(r"\s*\d+\.\d+(\s+\d+)?\s*$")


def _check_skipped_asc(b: _Builder, lines: list[tuple[int, str]]) -> None:
    """Report lines python-can's ASCReader skipped without a word that would have been frames."""
    for lineno, line in lines:
        text = line.strip()
        if not _ASC_KNOWN.match(text):
            reason = "not an ASC line"
        elif (_ASC_FRAME.match(text) and not _ASC_EVENT_WORDS.match(text)) or _ASC_CUT.match(text):
            reason = "frame line without direction, DLC or data (truncated?)"
        else:
            continue
        excerpt = text if len(text) <= 60 else text[:57] + "..."
        b.problem(f"line {lineno}", "bad_line", f"{reason}: {excerpt!r}")


def _read_text(cls, f, path: str, resumable: bool, log: _ReaderLog) -> Frames:
    b = _Builder(path, "line")
    src = _LineSource(f)
    log.position = lambda: src.lineno
    asc = cls.__name__ == "ASCReader"
    fmt = _format_name(cls, "")
    try:
        reader = cls(src)
    except Exception as e:  # noqa: BLE001 - any reader failure is a problem of the file
        raise LogError(f"{path}: not a readable {fmt} log: {_exc_name(e)}: {e}") from None

    def logged() -> set[int]:
        """Lines python-can warned about since the last call, each a bad line."""
        lines = set()
        for lineno, message in log.take():
            b.problem(f"line {lineno}", "bad_line", f"python-can: {message}")
            lines.add(lineno)
        return lines

    it = iter(reader)
    resumes = 0
    while True:
        try:
            msg = next(it)
        except StopIteration:
            logged()
            if asc:
                _check_skipped_asc(b, src.take())
            break
        except Exception as e:  # noqa: BLE001
            logged()
            lines = src.take()
            if asc:
                _check_skipped_asc(b, lines[:-1])
            b.problem(f"line {src.lineno}", "bad_line", f"{_exc_name(e)}: {e}")
            if not resumable or resumes >= _MAX_RESUMES:
                b.problem(f"line {src.lineno}", "read_error",
                          f"{cls.__name__} cannot go on after this line: the rest of the file is skipped")
                break
            resumes += 1
            src.primed.append("\n")
            it = iter(reader)
            continue
        lines = src.take()
        if asc:
            _check_skipped_asc(b, lines[:-1])
        if src.lineno in logged():      # e.g. an ASC line whose DLC and data length disagree
            continue
        b.add_message(msg, src.lineno)
    if src.error is not None:
        e = src.error
        b.problem(f"line {src.lineno + 1}", "read_error",
                  f"{_exc_name(e)}: {e}: the rest of the file is unreadable (cut short or corrupt?); "
                  f"{len(b.t)} frames read before")
    return b.build()


def _read_binary(cls, f, path: str, fmt: str, log: _ReaderLog) -> Frames:
    b = _Builder(path, "frame")
    k = 0
    log.position = lambda: k + 1
    try:
        reader = cls(f)
        it = iter(reader)
    except Exception as e:  # noqa: BLE001
        raise LogError(f"{path}: not a readable {fmt} log: {_exc_name(e)}: {e}") from None

    def logged() -> None:
        for where, message in log.take():
            b.problem(f"frame {where}", "bad_frame", f"python-can: {message}: that part of the file is skipped")

    while True:
        try:
            msg = next(it)
        except StopIteration:
            break
        except Exception as e:  # noqa: BLE001
            logged()
            b.problem(f"frame {k + 1}", "read_error",
                      f"{_exc_name(e)}: {e or 'corrupt data'}: the rest of the file is unreadable "
                      f"({k} frames read before)")
            break
        logged()
        k += 1
        b.add_message(msg, k)
    logged()
    declared = getattr(reader, "file_size", None)       # BLF: the size its writer wrote on close
    if isinstance(declared, int) and not isinstance(f, gzip.GzipFile):
        actual = os.path.getsize(path)
        if declared != actual:
            what = ("the header has no size: the writer never closed the file"
                    if declared == 0 else f"the header says {declared} bytes")
            b.problem(f"frame {k + 1}", "read_error",
                      f"file is {actual} bytes but {what} (truncated or not closed?); "
                      f"{k} frames read")
    return b.build()
