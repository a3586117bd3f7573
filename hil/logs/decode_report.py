"""The report of a decode, for stderr: what was skipped and why, one line per kind, naming the file
and lines; and for a log none of whose frames matches the DBC, the ids seen and the frames of each.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

from hil.logs.decoder import REJECT_KINDS, DecodeResult, load_dbc
from hil.logs.io import FLAG_ERR, FLAG_EXT, FLAG_RTR

_KIND_TEXT = {
    "unknown_id": "unknown id",
    "wrong_dlc": "wrong DLC",
    "checksum": "bad CRC",
    "not_data_frame": "not a data frame",
}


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
