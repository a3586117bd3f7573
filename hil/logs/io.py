"""CAN log files as numpy arrays: robust reading, writing, and the bus-load estimate.

Shared by the ``decode``, ``plot``, ``record`` and ``replay`` subcommands.

* :func:`read_frames` reads any log python-can reads (candump ``-L`` ``.log``, ``.asc``,
  ``.blf``, ``.csv``, ``.trc``, ...; ``.gz`` compressed too) into a :class:`Frames`
  (struct of arrays: time, id, flags, length, zero-padded payload, source line).
  It never raises on bad content: a bad line is skipped and recorded in
  :attr:`Frames.problems` with the file and line, and the rest of the file is read.
  It raises :class:`LogError` (one line naming the file) only for a file that yields no
  frame at all because it is not a log: missing, a directory, an unknown suffix, an empty
  binary log, a binary file with a text suffix, garbage from the first line to the last.

  - ``.log`` is parsed here line by line (python-can's ``CanutilsLogReader`` stops at the
    first bad line, and silently accepts an odd number of hex digits).
  - ``.asc`` and ``.csv`` use python-can's readers through a line source that lets the
    reader resume after a line it raised on.
  - binary formats (``.blf``, ...) use python-can's readers; a corrupt or truncated
    file keeps the frames read before the damage and records where it stopped.
  - a ``.gz`` that is cut short or corrupt keeps the frames before the damage, likewise.
  - what python-can's readers only log (a TRC line they drop, an ASC line whose DLC and
    data length disagree, a BLF container in an unknown compression) is recorded as a
    problem of that line or frame, not printed; such an ASC line is skipped too.

* :func:`write_frames` writes frames with python-can's writer for the suffix.
* :func:`frame_bits` -- bits on the wire of one classic CAN frame, stuffing included
  (worst case), for the bus load.

>>> bits = frame_bits(8)            # 11-bit id, 8 data bytes, worst-case stuffing
>>> bits
135
>>> frame_bits(0), frame_bits(8, extended=True)
(55, 160)
"""
from __future__ import annotations

import gzip
import logging
import math
import os
import re
import pathlib
import threading
import zlib
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator

import can
import numpy as np

__all__ = [
    "FLAG_EXT", "FLAG_RTR", "FLAG_ERR", "FLAG_FD", "FLAG_BRS", "FLAG_ESI", "FLAG_RX",
    "LogError", "Problem", "Frames", "read_frames", "frames_from_messages", "write_frames", "frame_bits",
    "readable_suffixes", "writable_suffixes", "log_suffix", "DEFAULT_BITRATE",
]

FLAG_EXT = 0x01
FLAG_RTR = 0x02
FLAG_ERR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
FLAG_RX = 0x40

#: bit rate of the HS-CAN contract (``BA_ "Baudrate"`` of the DBC)
DEFAULT_BITRATE = 500_000

_CAN_ERR_FLAG = 0x20000000
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))
#: a reader that keeps failing is given up after this many resumptions
_MAX_RESUMES = 100_000
#: problems kept in detail (all are counted)
_MAX_PROBLEMS_KEPT = 1000


class LogError(Exception):
    """A log that cannot be read or written at all (missing, unknown format, ...).

    The message names the file."""


@dataclass(frozen=True)
class Problem:
    """One piece of a log that could not be used."""

    path: str
    #: "line 17", "frame 1234", ...
    where: str
    #: "bad_line", "bad_frame" or "read_error"
    kind: str
    reason: str

    def __str__(self) -> str:
        return f"{self.path}: {self.where}: {self.reason}"


@dataclass
class Frames:
    """CAN frames of one log, in file order, as arrays (one entry per frame).

    ``t`` is the timestamp as stored in the file (seconds), ``length`` the number of data
    bytes (not the DLC code; for a remote frame the requested length), ``data`` the payload
    zero-padded to ``data.shape[1] >= 8`` bytes, ``where`` the 1-based line of a text log
    (the frame's index for a binary one), ``channel`` an index into ``channels``.
    """

    path: str
    t: np.ndarray
    can_id: np.ndarray
    flags: np.ndarray
    length: np.ndarray
    data: np.ndarray
    where: np.ndarray
    channel: np.ndarray
    channels: list = field(default_factory=list)
    #: "line" for text logs, "frame" for binary ones (how ``where`` reads)
    where_unit: str = "line"
    problems: list[Problem] = field(default_factory=list)
    #: problems by kind, all of them (``problems`` keeps the first ones only)
    problem_counts: Counter = field(default_factory=Counter)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def location(self, i: int) -> str:
        """Where frame ``i`` is in the file: ``"line 17"`` or ``"frame 17"``."""
        return f"{self.where_unit} {int(self.where[i])}"

    @property
    def t0(self) -> float:
        """Timestamp of the first frame (0.0 for an empty log)."""
        return float(self.t[0]) if len(self) else 0.0

    @property
    def n_problems(self) -> int:
        return sum(self.problem_counts.values())

    def select(self, index: np.ndarray) -> Frames:
        """The frames at ``index`` (positions or a boolean mask), problems kept."""
        return Frames(self.path, self.t[index], self.can_id[index], self.flags[index],
                      self.length[index], self.data[index], self.where[index], self.channel[index],
                      list(self.channels), self.where_unit, list(self.problems),
                      Counter(self.problem_counts))

    def channel_name(self, i: int) -> Any:
        return self.channels[int(self.channel[i])]

    def message(self, i: int) -> can.Message:
        """Frame ``i`` as a :class:`can.Message`."""
        f = int(self.flags[i])
        n = int(self.length[i])
        remote = bool(f & FLAG_RTR)
        err = bool(f & FLAG_ERR)
        return can.Message(
            timestamp=float(self.t[i]), arbitration_id=int(self.can_id[i]),
            is_extended_id=bool(f & FLAG_EXT), is_remote_frame=remote, is_error_frame=err,
            is_fd=bool(f & FLAG_FD), bitrate_switch=bool(f & FLAG_BRS),
            error_state_indicator=bool(f & FLAG_ESI), is_rx=bool(f & FLAG_RX),
            dlc=n, data=None if remote or err else self.data[i, :n].tobytes(),
            channel=self.channel_name(i), check=False)

    def messages(self) -> Iterator[can.Message]:
        for i in range(len(self)):
            yield self.message(i)


class _Builder:
    """Collects frames one by one, then builds the arrays."""

    def __init__(self, path: str, where_unit: str) -> None:
        self.path = path
        self.where_unit = where_unit
        self.t: list[float] = []
        self.ids: list[int] = []
        self.flags: list[int] = []
        self.lengths: list[int] = []
        self.datas: list[bytes] = []
        self.where: list[int] = []
        self.chan: list[int] = []
        self._chan_index: dict[Any, int] = {}
        self.channels: list = []
        self.problems: list[Problem] = []
        self.counts: Counter = Counter()

    def channel_index(self, name: Any) -> int:
        idx = self._chan_index.get(name)
        if idx is None:
            idx = self._chan_index[name] = len(self.channels)
            self.channels.append(name)
        return idx

    def problem(self, where: str, kind: str, reason: str) -> None:
        self.counts[kind] += 1
        if len(self.problems) < _MAX_PROBLEMS_KEPT:
            self.problems.append(Problem(self.path, where, kind, reason))

    def add_message(self, msg: can.Message, where: int) -> None:
        """Append a python-can message after sanity checks; a bad one becomes a problem."""
        try:
            t = float(msg.timestamp)
            if not math.isfinite(t):
                raise ValueError(f"timestamp {msg.timestamp!r} is not finite")
            can_id = int(msg.arbitration_id)
            f = FLAG_RX if msg.is_rx else 0
            if msg.is_error_frame:
                f |= FLAG_ERR
                data = b""
                n = 0
                if not 0 <= can_id <= 0xFFFFFFFF:
                    raise ValueError(f"error frame identifier {can_id} out of range")
            else:
                if msg.is_extended_id:
                    f |= FLAG_EXT
                if not 0 <= can_id <= (0x1FFFFFFF if msg.is_extended_id else 0x7FF):
                    raise ValueError(f"identifier 0x{can_id:X} out of range")
                if msg.is_fd:
                    f |= FLAG_FD | (FLAG_BRS if msg.bitrate_switch else 0) | (
                        FLAG_ESI if msg.error_state_indicator else 0)
                if msg.is_remote_frame:
                    f |= FLAG_RTR
                    data = b""
                    n = int(msg.dlc)
                    if not 0 <= n <= 8:
                        raise ValueError(f"remote frame with DLC {n} (0..8)")
                else:
                    data = bytes(msg.data or b"")
                    n = len(data)
                    if n != msg.dlc:
                        raise ValueError(f"DLC {msg.dlc} but {n} data bytes (truncated?)")
                    if n > (64 if msg.is_fd else 8):
                        raise ValueError(f"{n} data bytes is too long")
        except (TypeError, ValueError, OverflowError) as e:
            self.problem(f"{self.where_unit} {where}", "bad_frame", str(e))
            return
        self.t.append(t)
        self.ids.append(can_id)
        self.flags.append(f)
        self.lengths.append(n)
        self.datas.append(data)
        self.where.append(where)
        self.chan.append(self.channel_index(msg.channel))

    def build(self) -> Frames:
        n = len(self.t)
        lengths = np.asarray(self.lengths, dtype=np.uint8).reshape(n)
        width = max(8, max((len(d) for d in self.datas), default=0))
        if n and all(len(d) == width for d in self.datas):
            buf = b"".join(self.datas)
        else:
            buf = b"".join(d if len(d) == width else d.ljust(width, b"\0") for d in self.datas)
        data = np.frombuffer(buf, dtype=np.uint8).reshape(n, width).copy()
        if not self.channels:
            self.channels.append(None)
        return Frames(
            path=self.path,
            t=np.asarray(self.t, dtype=np.float64).reshape(n),
            can_id=np.asarray(self.ids, dtype=np.uint32).reshape(n),
            flags=np.asarray(self.flags, dtype=np.uint8).reshape(n),
            length=lengths, data=data,
            where=np.asarray(self.where, dtype=np.int64).reshape(n),
            channel=np.asarray(self.chan, dtype=np.int32).reshape(n),
            channels=self.channels, where_unit=self.where_unit,
            problems=self.problems, problem_counts=self.counts)


# --------------------------------------------------------------------------
# formats
# --------------------------------------------------------------------------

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


#: what reading a damaged file (a .gz cut short or corrupt) raises from the file object
_READ_ERRORS = (OSError, EOFError, zlib.error)


def _file_size(p: pathlib.Path) -> int:
    try:
        return p.stat().st_size
    except OSError:
        return -1


def _format_name(cls, suffix: str) -> str:
    if suffix == ".log":
        return "candump -L"
    name = cls.__name__
    return name[:-6] if name.endswith("Reader") else name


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


# -- candump -L ---------------------------------------------------------------

class _BadLine(ValueError):
    pass


def _parse_candump_line(s: str) -> tuple[float, Any, int, int, bytes, int]:
    """``(t, channel, id, flags, data, length)`` of one stripped candump ``-L`` line."""
    parts = s.split()
    if len(parts) == 4:
        d = parts[3]
        if d not in ("R", "T", "r", "t"):
            raise _BadLine(f"unexpected 4th field {d!r} (expected R or T)")
        flags = FLAG_RX if d in ("R", "r") else 0
    elif len(parts) == 3:
        flags = FLAG_RX
    else:
        raise _BadLine(f"expected '(time) channel id#data [R|T]', got {len(parts)} fields")
    ts, chan, frame = parts[0], parts[1], parts[2]
    if len(ts) < 3 or ts[0] != "(" or ts[-1] != ")":
        raise _BadLine(f"timestamp {ts!r} is not '(seconds)'")
    try:
        t = float(ts[1:-1])
    except ValueError:
        raise _BadLine(f"timestamp {ts!r} is not a number") from None
    if not math.isfinite(t):
        raise _BadLine(f"timestamp {ts!r} is not finite")
    id_str, sep, rest = frame.partition("#")
    if not sep or not id_str:
        raise _BadLine(f"frame {frame!r} is not 'id#data'")
    try:
        if not (id_str.isascii() and id_str.isalnum()):
            raise ValueError
        can_id = int(id_str, 16)
    except ValueError:
        raise _BadLine(f"identifier {id_str!r} is not hexadecimal") from None
    if len(id_str) <= 3 and can_id > 0x7FF:
        raise _BadLine(f"identifier {id_str!r} is beyond 11 bits (0x7FF)")
    if len(id_str) > 3:
        if len(id_str) != 8:
            raise _BadLine(f"identifier {id_str!r}: 3 hex digits (11-bit) or 8 (29-bit)")
        if can_id & _CAN_ERR_FLAG:
            return t, chan, can_id & 0x1FFFFFFF, flags | FLAG_ERR, b"", 0
        flags |= FLAG_EXT
        if can_id > 0x1FFFFFFF:
            raise _BadLine(f"identifier {id_str!r} beyond 29 bits")
    if rest[:1] == "#":                       # CAN FD: id##<flags><data>
        if len(rest) < 2:
            raise _BadLine("CAN FD frame without its flags nibble")
        try:
            fd = int(rest[1], 16)
        except ValueError:
            raise _BadLine(f"CAN FD flags {rest[1]!r} are not hexadecimal") from None
        flags |= FLAG_FD | (FLAG_BRS if fd & 1 else 0) | (FLAG_ESI if fd & 2 else 0)
        hexdata = rest[2:]
        maxlen = 64
    elif rest[:1] in ("R", "r"):               # remote frame: id#R[len]
        n = 0
        if len(rest) > 1:
            try:
                n = int(rest[1:], 16)
            except ValueError:
                raise _BadLine(f"remote frame length {rest[1:]!r} is not a number") from None
            if n > 8:
                raise _BadLine(f"remote frame length {n} > 8")
        return t, chan, can_id, flags | FLAG_RTR, b"", n
    else:
        hexdata = rest
        maxlen = 8
    if len(hexdata) % 2:
        raise _BadLine(f"odd number of hex digits in data {hexdata!r} (truncated line?)")
    try:
        data = bytes.fromhex(hexdata)
    except ValueError:
        raise _BadLine(f"data {hexdata!r} is not hexadecimal") from None
    n = len(data)
    if n > maxlen or (maxlen == 64 and n not in _FD_LENGTHS):
        raise _BadLine(f"{n} data bytes is not a valid {'CAN FD' if maxlen == 64 else 'CAN'} length")
    return t, chan, can_id, flags, data, n


def _read_candump(f, path: str) -> Frames:
    b = _Builder(path, "line")
    t_l, id_l, fl_l, len_l, d_l, w_l, ch_l = b.t, b.ids, b.flags, b.lengths, b.datas, b.where, b.chan
    chan_cache: dict[str, int] = {}
    fromhex = bytes.fromhex
    lineno = 0
    try:
        for lineno, line in enumerate(f, 1):
            s = line.strip()
            if not s or s[0] == "#":
                continue
            # fast path: "(t) chan iii#<16 hex> R" -- the layout python-can and candump -L write
            parts = s.split()
            try:
                if (len(parts) == 4 and parts[3] == "R" and len(parts[2]) == 20 and parts[2][3] == "#"
                        and parts[0][0] == "(" and parts[0][-1] == ")"):
                    frame = parts[2]
                    t = float(parts[0][1:-1])
                    can_id = int(frame[:3], 16)
                    data = fromhex(frame[4:])
                    if (len(data) != 8 or can_id > 0x7FF or not math.isfinite(t)
                            or not (frame[:3].isascii() and frame[:3].isalnum())):
                        raise ValueError
                    fl, n, chan = FLAG_RX, 8, parts[1]
                else:
                    raise ValueError
            except ValueError:
                try:
                    t, chan, can_id, fl, data, n = _parse_candump_line(s)
                except _BadLine as e:
                    excerpt = s if len(s) <= 60 else s[:57] + "..."
                    b.problem(f"line {lineno}", "bad_line", f"{e}: {excerpt!r}")
                    continue
            ci = chan_cache.get(chan)
            if ci is None:
                ci = chan_cache[chan] = b.channel_index(chan)
            t_l.append(t)
            id_l.append(can_id)
            fl_l.append(fl)
            len_l.append(n)
            d_l.append(data)
            w_l.append(lineno)
            ch_l.append(ci)
    except _READ_ERRORS as e:           # a .gz cut short or corrupt: keep what came before
        b.problem(f"line {lineno + 1}", "read_error",
                  f"{_exc_name(e)}: {e}: the rest of the file is unreadable (cut short or corrupt?); "
                  f"{len(t_l)} frames read before")
    return b.build()


# -- python-can text readers, resumable -------------------------------------------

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


def _exc_name(e: BaseException) -> str:
    t = type(e)
    return t.__name__ if t.__module__ == "builtins" else f"{t.__module__}.{t.__name__}"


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


# --------------------------------------------------------------------------
# writing
# --------------------------------------------------------------------------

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


def frames_from_messages(messages: Iterable[can.Message], label: str = "<messages>") -> Frames:
    """python-can messages (a run's log, frames heard on a bus) as :class:`Frames`, checked as a
    log's frames are (a bad one becomes a problem); ``label`` stands for the file name."""
    b = _Builder(label, "frame")
    for i, m in enumerate(messages, 1):
        b.add_message(m, i)
    return b.build()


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


# --------------------------------------------------------------------------
# bus load
# --------------------------------------------------------------------------

def frame_bits(n_bytes: int, extended: bool = False, worst_case_stuffing: bool = True) -> int:
    """Bits on the wire of one classic CAN data frame with ``n_bytes`` data bytes.

    SOF, arbitration, control, data, CRC and delimiters, ACK, EOF and the 3-bit
    intermission; plus the stuff bits of the stuffed part (SOF to the end of the CRC):
    at most one per 4 bits after the first (worst case, the usual bus-load estimate).
    11-bit: 47 + 8n fixed bits, 34 + 8n of them stuffed; 29-bit: 67 + 8n, 54 + 8n.
    """
    n = max(0, min(int(n_bytes), 8))
    fixed, stuffed = (67, 54) if extended else (47, 34)
    bits = fixed + 8 * n
    if worst_case_stuffing:
        bits += (stuffed + 8 * n - 1) // 4
    return bits


def message_bits(msg: can.Message) -> int:
    """:func:`frame_bits` of a received message (error frames count 0, CAN FD roughly)."""
    if msg.is_error_frame:
        return 0
    n = 0 if msg.is_remote_frame else len(msg.data)
    if msg.is_fd:   # arbitration at nominal rate, data counted as if at nominal rate too
        return frame_bits(8, msg.is_extended_id) + 8 * max(0, n - 8)
    return frame_bits(n, msg.is_extended_id)
