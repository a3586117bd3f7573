"""``dct-hil decode``: a CAN log turned into signal columns with the DBC, vectorized.

    dct-hil decode runs/case1/can.log --signals EngineSpeed,VehicleSpeed -o case1.csv

Any log python-can reads (.log candump -L, .asc, .blf, ...; bad lines are skipped and named).  Frames are grouped by identifier into
``(n, 8)`` byte arrays and every signal is cut out of all frames of its message at once
with 64-bit integer arithmetic (Intel and Motorola, signed, IEEE float), then scaled.  A
frame is used only if its id is in the DBC, its length is the message's length and its
CRC in byte 0 is right (CRC-8 SAE J1850, as dbc.frame_crc); the others are counted per kind
(wrong DLCs per message, with the DLC seen).  A log none of whose frames matches the DBC says
so, with the ids seen and the frames of each.  A file that is no log at all (missing, a
directory, an unknown suffix, binary data under a text suffix, garbage) or has no frame is a
one-line error and exit status 2; a damaged log keeps its good frames and names the damage.

Layout of the table (:func:`decode_log`, the CSV): a ``t_s`` column -- seconds since the
first frame of the log -- then one column per signal, named as in the DBC.  By default
there is one row per used frame of every message that carries one of the chosen signals,
in file order; each row holds the last value of every signal so far (NaN, an empty CSV
cell, before its message was first seen).  With ``--period P`` there is instead one row
every P seconds from t_s = 0, holding the last value at or before that time.
"""
from __future__ import annotations

import difflib
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import IO, Iterable, Sequence

import numpy as np

from hil.logs.io import FLAG_ERR, FLAG_EXT, FLAG_RTR, Frames, LogError, read_frames

__all__ = [
    "REJECT_KINDS", "DecodedMessage", "DecodeResult", "SignalTable", "decode_frames",
    "decode_log", "resolve_signals", "signal_table", "load_dbc",
]

#: why a frame was not decoded (all are counted; none raises)
REJECT_KINDS = ("unknown_id", "wrong_dlc", "checksum", "not_data_frame")
_KIND_TEXT = {
    "unknown_id": "unknown id",
    "wrong_dlc": "wrong DLC",
    "checksum": "bad CRC",
    "not_data_frame": "not a data frame",
}
_CRC_TABLE = None
_CHUNK_ROWS = 50_000


# --------------------------------------------------------------------------
# DBC plan
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class _Sig:
    name: str
    #: left shift that puts the signal's MSB at bit 63, then a right shift by 64 - length
    lshift: int
    length: int
    big_endian: bool
    signed: bool
    is_float: bool
    scale: float
    offset: float


@dataclass
class _Plan:
    name: str
    frame_id: int
    extended: bool
    length: int
    signals: list[_Sig]
    message: object                      # the cantools Message
    crc_seed: int | None                 # CRC register after the data ID, None if no CRC
    has_counter: bool
    vectorized: bool


def load_dbc(path: str | None = None):
    """The shipped DBC (``path`` None) or a DBC file; :class:`LogError` naming it on failure."""
    from dbc import load_database
    if path is None:
        return load_database()
    import cantools
    try:
        return cantools.database.load_file(path, strict=True)
    except FileNotFoundError:
        raise LogError(f"{path}: no such DBC file") from None
    except Exception as e:  # noqa: BLE001 - cantools raises many kinds
        raise LogError(f"{path}: not a usable DBC: {type(e).__name__}: {e}") from None


def _plans(db) -> dict[int, _Plan]:
    from dbc.crc import _crc_seed
    from dbc.database import e2e_signal_names
    plans = {}
    for m in db.messages:
        try:
            crc_name, counter_name = e2e_signal_names(m)
        except ValueError:
            crc_name = counter_name = None
        sigs = []
        vectorized = not m.is_multiplexed() and m.length <= 8
        for s in m.signals:
            if s.byte_order == "little_endian":
                lsb = s.start
                big = False
            else:   # DBC start bit of a Motorola signal is its MSB, sawtooth-numbered
                msb_linear = 8 * (s.start // 8) + (7 - s.start % 8)
                lsb = 64 - msb_linear - s.length          # bit of the LSB in the big-endian u64
                big = True
            if s.is_float and s.length not in (32, 64):
                vectorized = False
            if lsb < 0 or lsb + s.length > 64:
                vectorized = False
            sigs.append(_Sig(s.name, 64 - lsb - s.length, s.length, big, bool(s.is_signed),
                             bool(s.is_float), s.scale, s.offset))
        seed = None
        if crc_name is not None and not m.is_extended_frame and m.length >= 8:
            seed = _crc_seed(m.frame_id)
        key = m.frame_id | (1 << 32 if m.is_extended_frame else 0)
        plans[key] = _Plan(m.name, m.frame_id, m.is_extended_frame, m.length, sigs, m, seed,
                           counter_name is not None, vectorized)
    return plans


# --------------------------------------------------------------------------
# decoding
# --------------------------------------------------------------------------

@dataclass
class DecodedMessage:
    """All used frames of one message: positions in the log, times, raw and physical values."""

    name: str
    frame_id: int
    #: positions of the frames in the :class:`~hil.logs.io.Frames` (file order, ascending)
    index: np.ndarray
    #: timestamps as in the file
    t: np.ndarray
    #: signal -> raw value (int64, uint64 for unsigned 64-bit, float for float signals;
    #: float64 with NaN for a multiplexed signal absent from a frame)
    raw: dict[str, np.ndarray]
    #: signal -> raw * scale + offset (float64)
    phys: dict[str, np.ndarray]
    #: frames whose alive counter did not advance by exactly 1 (frames kept)
    counter_gaps: int = 0


@dataclass
class DecodeResult:
    frames: Frames
    messages: dict[str, DecodedMessage]
    #: kind -> frames not decoded for it (every kind of :data:`REJECT_KINDS` present)
    rejected: dict[str, int]
    #: kind -> position of the first such frame
    first_rejected: dict[str, int]
    #: kind -> Counter of message name (unknown ids: of ``"0x123"``)
    rejected_by: dict[str, Counter]
    #: frames that passed the checks (of all messages, extracted or not)
    n_valid: int = 0
    decode_s: float = 0.0
    #: message -> Counter of the data lengths of its frames rejected for a wrong DLC
    wrong_lengths: dict[str, Counter] = field(default_factory=dict)

    @property
    def n_decoded(self) -> int:
        return sum(len(m.index) for m in self.messages.values())

    @property
    def n_rejected(self) -> int:
        return sum(self.rejected.values())


def _crc_table() -> np.ndarray:
    global _CRC_TABLE
    if _CRC_TABLE is None:
        from dbc.crc import CRC8_TABLE
        _CRC_TABLE = np.asarray(CRC8_TABLE, dtype=np.uint8)
    return _CRC_TABLE


def _crc_ok(data: np.ndarray, seed: int) -> np.ndarray:
    """CRC-8 SAE J1850 over data ID + bytes 1..7 of every row, compared with byte 0."""
    from dbc.crc import CRC8_XOR_OUT
    table = _crc_table()
    c = table[np.uint8(seed) ^ data[:, 1]]
    for k in range(2, 8):
        c = table[c ^ data[:, k]]
    return (c ^ np.uint8(CRC8_XOR_OUT)) == data[:, 0]


def _extract(plan: _Plan, data8: np.ndarray) -> tuple[dict, dict]:
    """Raw and physical values of every signal of ``plan`` from ``(n, 8)`` uint8 rows."""
    raw, phys = {}, {}
    le = data8.view("<u8").reshape(-1)
    be = None
    for s in plan.signals:
        if s.big_endian:
            if be is None:
                be = data8.view(">u8").reshape(-1).astype(np.uint64)
            word = be
        else:
            word = le
        top = word << np.uint64(s.lshift) if s.lshift else word    # MSB of the signal at bit 63
        down = np.uint64(64 - s.length)
        if s.is_float:
            bits = top >> down
            with np.errstate(invalid="ignore"):          # signalling NaNs become quiet ones
                r = (bits.astype(np.uint32).view(np.float32) if s.length == 32
                     else bits.view(np.float64)).astype(np.float64)
        elif s.signed:
            r = top.view(np.int64) >> np.int64(64 - s.length)    # arithmetic shift: sign-extends
        else:
            r = top >> down
            if s.length < 64:
                r = r.astype(np.int64)
        raw[s.name] = r
        p = r.astype(np.float64)
        if not (s.scale == 1 and s.offset == 0):
            p = p * s.scale + s.offset
        phys[s.name] = p
    return raw, phys


def _extract_cantools(plan: _Plan, frames: Frames, idx: np.ndarray) -> tuple[dict, dict]:
    """Per-frame fallback (multiplexed messages, frames longer than 8 bytes)."""
    n = len(idx)
    raw = {s.name: np.full(n, np.nan) for s in plan.signals}
    phys = {s.name: np.full(n, np.nan) for s in plan.signals}
    msg = plan.message
    for j, i in enumerate(idx):
        payload = frames.data[i, :frames.length[i]].tobytes()
        try:
            r = msg.decode(payload, decode_choices=False, scaling=False)
        except Exception:  # noqa: BLE001 - left NaN
            continue
        for s in msg.signals:
            if s.name in r:
                raw[s.name][j] = r[s.name]
                phys[s.name][j] = s.conversion.raw_to_scaled(r[s.name], decode_choices=False)
    return raw, phys


def decode_frames(frames: Frames, db=None, messages: Iterable[str] | None = None) -> DecodeResult:
    """Decode every frame of ``frames`` with ``db`` (the shipped DBC if None).

    ``messages``: names of the messages to extract signals of (all if None); frames of
    the others are still checked and counted but not extracted.
    """
    if db is None:
        db = load_dbc()
    t_start = time.perf_counter()
    plans = _plans(db)
    wanted = None if messages is None else set(messages)
    n = len(frames)
    rejected = dict.fromkeys(REJECT_KINDS, 0)
    first: dict[str, int] = {}
    by: dict[str, Counter] = {k: Counter() for k in REJECT_KINDS}
    out: dict[str, DecodedMessage] = {}
    wrong_lengths: dict[str, Counter] = {}
    n_valid = 0

    def reject(kind: str, positions: np.ndarray, label: str) -> None:
        if len(positions):
            rejected[kind] += len(positions)
            by[kind][label] += len(positions)
            p = int(positions[0])
            first[kind] = p if kind not in first else min(first[kind], p)

    if n:
        nondata = (frames.flags & (FLAG_ERR | FLAG_RTR)) != 0
        if nondata.any():
            pos = np.flatnonzero(nondata)
            err = (frames.flags[pos] & FLAG_ERR) != 0
            reject("not_data_frame", pos[err], "error frame")
            for fid in np.unique(frames.can_id[pos[~err]]).tolist():
                p = pos[~err][frames.can_id[pos[~err]] == fid]
                reject("not_data_frame", p, f"remote 0x{fid:03X}")
        key = frames.can_id.astype(np.int64) | ((frames.flags & FLAG_EXT).astype(np.int64) << 32)
        key[nondata] = -1
        order = np.argsort(key, kind="stable")
        sk = key[order]
        bounds = np.flatnonzero(sk[1:] != sk[:-1]) + 1
        starts = np.concatenate(([0], bounds))
        ends = np.concatenate((bounds, [n]))
        for a, b in zip(starts.tolist(), ends.tolist()):
            k = int(sk[a])
            if k < 0:
                continue
            idx = order[a:b]
            plan = plans.get(k)
            if plan is None:
                ext = k >> 32
                fid = k & 0xFFFFFFFF
                reject("unknown_id", idx, f"0x{fid:08X}" if ext else f"0x{fid:03X}")
                continue
            good = frames.length[idx] == plan.length
            if not good.all():
                reject("wrong_dlc", idx[~good], plan.name)
                wrong_lengths.setdefault(plan.name, Counter()).update(frames.length[idx[~good]].tolist())
                idx = idx[good]
            if plan.crc_seed is not None and len(idx):
                ok = _crc_ok(frames.data[idx, :8], plan.crc_seed)
                if not ok.all():
                    reject("checksum", idx[~ok], plan.name)
                    idx = idx[ok]
            n_valid += len(idx)
            if wanted is not None and plan.name not in wanted:
                continue
            if plan.vectorized:
                data8 = np.ascontiguousarray(frames.data[idx, :8])
                raw, phys = _extract(plan, data8)
            else:
                raw, phys = _extract_cantools(plan, frames, idx)
            gaps = 0
            if plan.has_counter and len(idx) > 1:
                c = frames.data[idx, 1] & 0x0F
                gaps = int(np.count_nonzero(((c[1:].astype(np.int16) - c[:-1]) & 0x0F) != 1))
            out[plan.name] = DecodedMessage(plan.name, plan.frame_id, idx, frames.t[idx], raw, phys, gaps)
    # DBC order
    names = [m.name for m in db.messages if m.name in out]
    return DecodeResult(frames, {nm: out[nm] for nm in names}, rejected, first, by, n_valid,
                        time.perf_counter() - t_start, wrong_lengths)


# --------------------------------------------------------------------------
# signal selection and the table
# --------------------------------------------------------------------------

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
    """The whole last-value table (see the module docstring)."""
    keys, grid = _rows(res, columns, period)
    return _fill(res, columns, np.arange(len(keys)) if grid is not None else keys, grid)


def decode_log(path, signals: Sequence[str] | None = None, *, period: float | None = None,
               dbc=None) -> SignalTable:
    """Decode the log at ``path`` into ``{"t_s": ..., "<Signal>": ...}`` (see the module doc).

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


# --------------------------------------------------------------------------
# report and CSV
# --------------------------------------------------------------------------

def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def report_lines(res: DecodeResult, prog: str = "decode", db=None) -> list[str]:
    """What was skipped and why, for stderr: one line per kind, naming the file and lines.

    ``db`` (the DBC decoded with; the shipped one if None) names the messages of known ids
    when no frame of the log matches it at all.
    """
    fr = res.frames
    name = fr.path
    part = "line" if fr.where_unit == "line" else "part"
    unreadable = f", {_plural(fr.n_problems, 'unreadable ' + part)}" if fr.n_problems else ""
    lines = [f"{prog}: {name}: {len(fr)} frames read{unreadable}, {res.n_valid} valid, "
             f"{res.n_rejected} skipped; {res.n_decoded} frames of {len(res.messages)} messages decoded"]
    for kind in ("bad_line", "bad_frame", "read_error"):
        cnt = fr.problem_counts.get(kind, 0)
        if not cnt:
            continue
        ps = [p for p in fr.problems if p.kind == kind]
        what = {"bad_line": ("bad line", "skipped"), "bad_frame": ("unusable frame", "skipped"),
                "read_error": ("read error", "")}[kind]
        first = f" (first: {ps[0].where}: {ps[0].reason})" if ps else ""
        lines.append(f"{prog}: {name}: {_plural(cnt, what[0])}{' ' + what[1] if what[1] else ''}{first}")
        if kind == "bad_line" and cnt > 1 and len(ps) > 1:
            lines.append(f"{prog}: {name}:   at " + ", ".join(p.where for p in ps[:10]) +
                         (", ..." if cnt > 10 else ""))
    for kind in REJECT_KINDS:
        cnt = res.rejected[kind]
        if not cnt:
            continue
        by = res.rejected_by[kind]
        if kind == "wrong_dlc":
            detail = ", ".join(_wrong_dlc_detail(res, m, v, db) for m, v in by.most_common(8))
        else:
            detail = ", ".join(f"{k}: {v}" for k, v in by.most_common(8))
        more = ", ..." if len(by) > 8 else ""
        lines.append(f"{prog}: {name}: {cnt} frame{'s' if cnt != 1 else ''} skipped: {_KIND_TEXT[kind]} "
                     f"({detail}{more}; first at {fr.location(res.first_rejected[kind])})")
    gaps = {m: d.counter_gaps for m, d in res.messages.items() if d.counter_gaps}
    if gaps:
        lines.append(f"{prog}: {name}: alive counter gaps (frames lost or repeated, kept): " +
                     ", ".join(f"{m}: {g}" for m, g in gaps.items()))
    n_data = len(fr) - res.rejected["not_data_frame"]
    if n_data and not res.n_valid:
        lines.append(_mismatch_line(res, n_data, prog, db))
    elif n_data and res.rejected["unknown_id"] > n_data / 2:
        lines.append(f"{prog}: {name}: warning: most frames have ids the DBC does not know -- "
                     "is this a log of this bus (or give the right --dbc)?")
    return lines


def _wrong_dlc_detail(res: DecodeResult, message: str, count: int, db) -> str:
    lengths = res.wrong_lengths.get(message, Counter())
    seen = ", ".join(f"{n} ({c})" if len(lengths) > 1 else f"{n}" for n, c in sorted(lengths.items()))
    try:
        expected = f" instead of {(load_dbc() if db is None else db).get_message_by_name(message).length}"
    except KeyError:
        expected = ""
    return f"{message}: {count} with DLC {seen}{expected}" if seen else f"{message}: {count}"


def _mismatch_line(res: DecodeResult, n_data: int, prog: str, db) -> str:
    """No data frame of the log passed the checks: the ids seen, how many frames each."""
    fr = res.frames
    data = (fr.flags & (FLAG_ERR | FLAG_RTR)) == 0
    ext = (fr.flags[data] & FLAG_EXT) != 0
    keys = fr.can_id[data].astype(np.int64) | (ext.astype(np.int64) << 32)
    uniq, counts = np.unique(keys, return_counts=True)
    order = np.argsort(-counts, kind="stable")
    names = {}
    try:
        for m in (load_dbc() if db is None else db).messages:
            names[m.frame_id | (1 << 32 if m.is_extended_frame else 0)] = m.name
    except Exception:  # noqa: BLE001 - a report never fails
        pass
    shown = []
    for k, c in zip(uniq[order][:10].tolist(), counts[order][:10].tolist()):
        label = f"0x{k & 0xFFFFFFFF:08X}" if k >> 32 else f"0x{k:03X}"
        if k in names:
            label += f" {names[k]}"
        shown.append(f"{label}: {c}")
    more = f", ... ({len(uniq)} ids in all)" if len(uniq) > 10 else ""
    why = []
    for kind, text in (("unknown_id", "with an id not in the DBC"), ("wrong_dlc", "with a wrong DLC"),
                       ("checksum", "with a bad CRC")):
        if res.rejected[kind]:
            why.append(f"{res.rejected[kind]} {text}")
    return (f"{prog}: none of the {n_data} frames in {fr.path} match the DBC "
            f"(ids seen, frames each: {', '.join(shown)}{more}; {', '.join(why)}) -- "
            "is this a log of this bus, or give the right --dbc")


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


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------

HELP = "decode a CAN log (.log .asc .blf ...) into signal columns (CSV) with the DBC"
DESCRIPTION = __doc__.split("\n", 1)[1].strip()
