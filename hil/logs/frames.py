"""The frames of one CAN log as numpy arrays (:class:`Frames`), what of a log could not be used
(:class:`Problem`), the error for a log that cannot be read at all (:class:`LogError`), and the
builder that checks frames one by one into those arrays (:class:`_Builder`; for python-can
messages: :func:`frames_from_messages`).
"""
from __future__ import annotations

import math
import zlib
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, Iterable, Iterator

import can
import numpy as np

# the bits of Frames.flags
FLAG_EXT = 0x01
FLAG_RTR = 0x02
FLAG_ERR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
FLAG_RX = 0x40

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


#: what reading a damaged file (a .gz cut short or corrupt) raises from the file object
_READ_ERRORS = (OSError, EOFError, zlib.error)


def _exc_name(e: BaseException) -> str:
    """An exception's type as a problem's reason names it: ``ValueError``, ``zlib.error``."""
    t = type(e)
    return t.__name__ if t.__module__ == "builtins" else f"{t.__module__}.{t.__name__}"


def frames_from_messages(messages: Iterable[can.Message], label: str = "<messages>") -> Frames:
    """python-can messages (a run's log, frames heard on a bus) as :class:`Frames`, checked as a
    log's frames are (a bad one becomes a problem); ``label`` stands for the file name."""
    b = _Builder(label, "frame")
    for i, m in enumerate(messages, 1):
        b.add_message(m, i)
    return b.build()
