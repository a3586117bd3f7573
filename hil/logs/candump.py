"""The candump ``-L`` parser (``.log``), line by line: python-can's ``CanutilsLogReader`` stops at
the first bad line and silently accepts an odd number of hex digits; this one records a bad line as
a problem and reads on, and a ``.gz`` cut short keeps the frames before the damage.
"""
from __future__ import annotations

import math
from typing import Any

from hil.logs.frames import (FLAG_BRS, FLAG_ERR, FLAG_ESI, FLAG_EXT, FLAG_FD, FLAG_RTR, FLAG_RX, Frames, _Builder,
                             _READ_ERRORS, _exc_name)

#: the error-frame bit of a SocketCAN identifier
_CAN_ERR_FLAG = 0x20000000
#: the data lengths a CAN FD frame can have
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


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
