"""The vectorized DBC decoder: :func:`decode_frames` groups a log's frames by identifier into
``(n, 8)`` byte arrays and cuts every signal out of all frames of its message at once with 64-bit
integer arithmetic (Intel and Motorola, signed, IEEE float), then scales it. A frame is used only
if its id is in the DBC, its length is the message's and its CRC in byte 0 is right (CRC-8 SAE
J1850, as ``dbc.frame_crc``); the others are counted per kind (:data:`REJECT_KINDS`).
"""
from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from hil.logs.io import FLAG_ERR, FLAG_EXT, FLAG_RTR, Frames, LogError

#: why a frame was not decoded (all are counted; none raises)
REJECT_KINDS = ("unknown_id", "wrong_dlc", "checksum", "not_data_frame")
_CRC_TABLE = None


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
