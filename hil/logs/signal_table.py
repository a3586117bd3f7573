"""A decoded log as a table of signal columns: which signals (:func:`resolve_signals`), the
last-value table (:func:`signal_table`, :func:`decode_log`; layout in :mod:`hil.logs.decode`) and
its CSV (:func:`write_csv`), each value printed with the decimals of its signal's resolution.
"""
from __future__ import annotations

import difflib
import math
from typing import IO, Sequence

import numpy as np

from hil.logs.decoder import DecodeResult, decode_frames, load_dbc
from hil.logs.io import Frames, LogError, read_frames

#: CSV rows formatted at a time
_CHUNK_ROWS = 50_000


def _is_e2e(name: str) -> bool:
    return name.endswith("_CRC") or name.endswith("_Counter")


def resolve_signals(db, signals: Sequence[str] | None = None) -> list[tuple[str, str, str]]:
    """``[(column, message, signal), ...]`` for the requested names.

    ``None``: every signal of every message except the end-to-end protection (``*_CRC``,
    ``*_Counter``), in DBC order.  A name is ``Signal`` or ``Message.Signal``; a column is
    named as the signal, or ``Message.Signal`` when two messages have a signal of that name.
    Unknown names raise :class:`LogError` with the closest matches.
    """
    owners: dict[str, list[str]] = {}
    for m in db.messages:
        for s in m.signals:
            owners.setdefault(s.name, []).append(m.name)

    def column(msg: str, sig: str) -> str:
        return sig if len(owners[sig]) == 1 else f"{msg}.{sig}"

    if signals is None:
        return [(column(m.name, s.name), m.name, s.name)
                for m in db.messages for s in m.signals if not _is_e2e(s.name)]
    out, seen = [], set()
    for name in signals:
        name = name.strip()
        if not name:
            continue
        msg, dot, sig = name.rpartition(".")
        if dot and msg:
            try:
                m = db.get_message_by_name(msg)
            except KeyError:
                raise LogError(f"--signals: no message {msg!r} in the DBC" + _hint(msg, [x.name for x in db.messages])) from None
            if sig not in [s.name for s in m.signals]:
                raise LogError(f"--signals: message {msg} has no signal {sig!r}" + _hint(sig, [s.name for s in m.signals]))
            pairs = [(msg, sig)]
        elif name in owners:
            pairs = [(mm, name) for mm in owners[name]]
        else:
            raise LogError(f"--signals: no signal {name!r} in the DBC" + _hint(name, list(owners)))
        for msg, sig in pairs:
            if (msg, sig) not in seen:
                seen.add((msg, sig))
                out.append((column(msg, sig), msg, sig))
    if not out:
        raise LogError("--signals: no signal given")
    return out


def _hint(name: str, choices: list[str]) -> str:
    close = difflib.get_close_matches(name, choices, n=3, cutoff=0.5)
    return f" (did you mean {', '.join(close)}?)" if close else ""


class SignalTable(dict):
    """``dict[str, np.ndarray]`` of the table (``t_s`` first), with the decode report.

    Attributes: ``result`` (:class:`DecodeResult`), ``frames`` (:class:`hil.logs.io.Frames`).
    """

    result: DecodeResult
    frames: Frames


def _rows(res: DecodeResult, columns, period: float | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Row keys: file positions of the used frames (``period`` None) or the time grid."""
    msgs = list(dict.fromkeys(m for _, m, _ in columns))
    present = [res.messages[m].index for m in msgs if m in res.messages]
    if period is None:
        pos = np.unique(np.concatenate(present)) if present else np.empty(0, np.int64)
        return pos, None
    if not present:
        return np.empty(0, np.int64), np.empty(0)
    t0 = res.frames.t0
    t_last = max(float(res.messages[m].t.max()) for m in msgs if m in res.messages) - t0
    n = int(math.floor(t_last / period + 1e-9)) + 1
    return np.arange(n), np.arange(n) * period


def _fill(res: DecodeResult, columns, keys: np.ndarray, grid: np.ndarray | None) -> dict[str, np.ndarray]:
    """The table rows at ``keys`` (file positions, or grid times when ``grid`` is given)."""
    t0 = res.frames.t0
    out = {"t_s": (res.frames.t[keys] - t0) if grid is None else grid[keys]}
    cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for col, msg, sig in columns:
        dm = res.messages.get(msg)
        if dm is None or not len(dm.index):
            out[col] = np.full(len(keys), np.nan)
            continue
        if msg not in cache:
            if grid is None:
                k = np.searchsorted(dm.index, keys, side="right") - 1
                order = None
            else:
                order = np.argsort(dm.t, kind="stable")
                k = np.searchsorted(dm.t[order] - t0, grid[keys] + 1e-9, side="right") - 1
            cache[msg] = (k, order)
        k, order = cache[msg]
        v = dm.phys[sig] if order is None else dm.phys[sig][order]
        col_v = v[np.maximum(k, 0)]
        if (k < 0).any():
            col_v = col_v.copy()
            col_v[k < 0] = np.nan
        out[col] = col_v
    return out


def signal_table(res: DecodeResult, columns, period: float | None = None) -> dict[str, np.ndarray]:
    """The whole last-value table (layout: :mod:`hil.logs.decode`)."""
    keys, grid = _rows(res, columns, period)
    return _fill(res, columns, np.arange(len(keys)) if grid is not None else keys, grid)


def decode_log(path, signals: Sequence[str] | None = None, *, period: float | None = None,
               dbc=None) -> SignalTable:
    """Decode the log at ``path`` into ``{"t_s": ..., "<Signal>": ...}`` (layout:
    :mod:`hil.logs.decode`).

    ``signals``: names (``Signal`` or ``Message.Signal``); all but CRC/counter if None.
    ``dbc``: a cantools database, or None for the shipped contract.  Bad lines and rejected
    frames are in ``table.frames.problems`` and ``table.result.rejected``; raises
    :class:`hil.logs.io.LogError` only for a file that cannot be read at all or unknown names.
    """
    db = load_dbc() if dbc is None else dbc
    columns = resolve_signals(db, signals)
    frames = read_frames(path)
    res = decode_frames(frames, db, messages={m for _, m, _ in columns})
    table = SignalTable(signal_table(res, columns, period))
    table.result = res
    table.frames = frames
    return table


def _decimals(scale: float, offset: float, max_places: int = 9) -> int | None:
    """Decimal places that represent every value raw * scale + offset exactly (None: more than
    max_places)."""
    for d in range(0, max_places + 1):
        f = 10.0 ** d
        if abs(scale * f - round(scale * f)) < 1e-9 * max(1.0, abs(scale * f)) and \
                abs(offset * f - round(offset * f)) < 1e-9 * max(1.0, abs(offset * f)):
            return d
    return None


def _format_column(values: np.ndarray, decimals: int | None) -> list[str]:
    nan = np.isnan(values)
    if decimals == 0 and not np.isinf(values).any():
        s = np.where(nan, 0, values).astype(np.int64).astype(str)
    elif decimals is not None:
        s = np.round(values, decimals).astype(str)
    else:
        s = np.char.mod("%.12g", values)
    if nan.any():
        s = s.astype(object)
        s[nan] = ""
    return s.tolist()


def write_csv(res: DecodeResult, columns, out: IO[str], period: float | None = None, db=None) -> int:
    """The table as CSV (empty cell = no value yet), written in chunks; rows written.

    Values are printed with the decimals of their signal's resolution (``db``, the
    shipped DBC if None), so ``0.1 * 3`` is ``0.3``; floats and odd scales with 12 digits.
    """
    db = load_dbc() if db is None else db
    decimals = {}
    for m in db.messages:
        for s in m.signals:
            decimals[(m.name, s.name)] = None if s.is_float else _decimals(s.scale, s.offset)
    keys, grid = _rows(res, columns, period)
    out.write(",".join(["t_s"] + [c for c, _, _ in columns]) + "\n")
    n = len(keys)
    for a in range(0, n, _CHUNK_ROWS):
        sl = keys[a:a + _CHUNK_ROWS] if grid is None else np.arange(a, min(n, a + _CHUNK_ROWS))
        tab = _fill(res, columns, sl, grid)
        cols = [np.char.mod("%.6f", tab["t_s"]).tolist()]
        for col, msg, sig in columns:
            cols.append(_format_column(tab[col], decimals.get((msg, sig))))
        out.write("\n".join(map(",".join, zip(*cols))))
        out.write("\n")
    return n
