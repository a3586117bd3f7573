"""``dct-hil mdf``: a run's trace or a CAN log as an ASAM MDF 4 file (.mf4), for MDF viewers.

    dct-hil mdf runs/case1 -o case1.mf4                 # the run's trace.csv (plant truth)
    dct-hil mdf runs/case1 --with-log -o case1.mf4      # ... and its can.log decoded, in one file
    dct-hil mdf runs/case1/can.log -o case1_can.mf4     # a CAN log decoded with the DBC

A trace is one channel group ``trace`` on the trace's time base (``t_s`` is the master channel):
every column a channel of the same name, with the unit its name ends in (``_rpm`` rpm, ``_kmh``
km/h, ``_n`` N, ``_nm`` Nm, ``_m_s2`` m/s^2, ``_c`` degC, ``_pct`` %, ``_rad`` rad, ``_j`` J,
``_m`` m, ``_s`` s); columns without such a suffix (gear, flags, codes) are integers without unit.

A CAN log is decoded with the shipped DBC (or ``--dbc``; the vectorized decoder of ``dct-hil
decode``, frames with a wrong DLC or CRC are left out): one channel group per message, on the
times of that message's own frames (seconds since the first frame of the log), one channel per
signal named as in the DBC, with its DBC unit and comment.  Integer signals keep their raw bus
value with the DBC's factor and offset as a linear conversion (viewers show the physical value),
signals with value tables get them as a value-to-text conversion; E2E signals (``*_CRC``,
``*_Counter``) only with ``--signals``.
"""
from __future__ import annotations

import csv
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

__all__ = ["UNIT_SUFFIXES", "unit_for", "write_mdf", "decoded_log_to_mdf", "read_trace_csv", "trace_to_mdf"]

#: column-name suffix -> unit (the longest matching suffix wins)
UNIT_SUFFIXES: dict[str, str] = {
    "_rpm": "rpm", "_kmh": "km/h", "_n": "N", "_nm": "Nm", "_m_s2": "m/s^2", "_m_s3": "m/s^3",
    "_c": "degC", "_pct": "%", "_rad": "rad", "_j": "J", "_m": "m", "_s": "s",
}
_SUFFIXES_LONGEST_FIRST = sorted(UNIT_SUFFIXES, key=len, reverse=True)
MDF_VERSION = "4.10"


class MdfError(ValueError):
    """Input that cannot be written as MDF (exit 2)."""


def unit_for(column: str) -> str:
    """The unit a trace column's name ends in, "" for none (integers, flags)."""
    if column == "t_s":
        return "s"
    for suf in _SUFFIXES_LONGEST_FIRST:
        if column.endswith(suf):
            return UNIT_SUFFIXES[suf]
    return ""


def _samples(values: np.ndarray) -> np.ndarray:
    a = np.asarray(values)
    if a.dtype == bool:
        return a.astype(np.uint8)
    if a.dtype.kind in "iu":
        return a
    if a.dtype.kind == "f":
        return a.astype(np.float64, copy=False)
    raise MdfError(f"cannot store values of dtype {a.dtype} as an MDF channel")


def _trace_group(trace: Mapping[str, np.ndarray], units: Mapping[str, str] | None):
    from asammdf import Signal
    if "t_s" not in trace:
        raise MdfError("a trace needs a t_s column (its time base)")
    t = np.asarray(trace["t_s"], dtype=np.float64)
    units = dict(units or {})
    signals = []
    for name, values in trace.items():
        if name == "t_s":
            continue
        v = _samples(values)
        if v.shape != t.shape:
            raise MdfError(f"trace column {name!r} has {v.shape[0] if v.ndim else 0} values, t_s has {len(t)}")
        unit = units.get(name, unit_for(name))
        if unit and v.dtype.kind in "iu":       # a physical quantity heard as an integer (4 degC steps)
            v = v.astype(np.float64)
        signals.append(Signal(v, t, name=name, unit=unit))
    return signals


def _new_mdf(comment: str, t0_abs: float | None = None):
    from asammdf import MDF
    mdf = MDF(version=MDF_VERSION)
    if comment:
        mdf.header.comment = comment
    if t0_abs is not None and t0_abs > 1e8:       # a wall-clock log: keep its start time
        mdf.header.start_time = datetime.fromtimestamp(t0_abs, timezone.utc)
    return mdf


def _save(mdf, path) -> Path:
    path = Path(path)
    try:
        out = mdf.save(path, overwrite=True)
    finally:
        mdf.close()
    return Path(out) if out else path


def write_mdf(trace: Mapping[str, np.ndarray], path, units: Mapping[str, str] | None = None,
              comment: str = "") -> Path:
    """Write a trace (``dict`` of equal-length arrays with ``t_s``) as one MDF 4 channel group.

    ``units`` overrides the unit of a column (default: :func:`unit_for` its name).
    Columns with a unit are stored as float64, the others (gear, flags) as integers of their own
    width (booleans as uint8).
    """
    mdf = _new_mdf(comment)
    mdf.append(_trace_group(trace, units), acq_name="trace", comment="run trace, 10 ms (plant truth and TCM status)")
    return _save(mdf, path)


# --------------------------------------------------------------------------
# decoded CAN log
# --------------------------------------------------------------------------

def _int_dtype(length: int, signed: bool) -> np.dtype:
    for bits in (8, 16, 32, 64):
        if length <= bits:
            return np.dtype(f"{'i' if signed else 'u'}{bits // 8}")
    return np.dtype("i8" if signed else "u8")


def _signal_channel(sig, dm, t: np.ndarray):
    """One DBC signal of a decoded message as an asammdf Signal."""
    from asammdf import Signal
    raw = dm.raw[sig.name]
    unit = sig.unit or ""
    comment = sig.comment or ""
    if sig.is_float or raw.dtype.kind == "f":
        return Signal(np.asarray(dm.phys[sig.name], np.float64), t, name=sig.name, unit=unit, comment=comment)
    samples = raw.astype(_int_dtype(sig.length, bool(sig.is_signed)))
    conversion: dict[str, Any] | None = None
    if sig.choices:
        conversion = {}
        for i, (value, text) in enumerate(sorted(sig.choices.items(), key=lambda kv: int(kv[0]))):
            conversion[f"val_{i}"] = int(value)
            conversion[f"text_{i}"] = str(text)
        conversion["default"] = b""
    elif sig.scale != 1 or sig.offset != 0:
        conversion = {"a": float(sig.scale), "b": float(sig.offset)}
    return Signal(samples, t, name=sig.name, unit=unit, comment=comment, conversion=conversion)


def _log_groups(table, db) -> list[tuple[str, str, list]]:
    """(message, comment, signals) per decoded message of a :func:`hil.logs.decode.decode_log` table."""
    from hil.logs.decode import resolve_signals
    res = table.result
    t0 = res.frames.t0
    wanted: dict[str, list[str]] = {}
    for col, msg, sig in resolve_signals(db, [c for c in table if c != "t_s"]):
        wanted.setdefault(msg, []).append(sig)
    groups = []
    for m in db.messages:
        dm = res.messages.get(m.name)
        if m.name not in wanted or dm is None or not len(dm.index):
            continue
        t = np.asarray(dm.t, np.float64) - t0
        order = np.argsort(t, kind="stable")
        if np.any(order != np.arange(len(order))):     # MDF needs a monotonic time base
            t = t[order]
            dm = _reordered(dm, order)
        sigs = {s.name: s for s in m.signals}
        chans = [_signal_channel(sigs[name], dm, t) for name in wanted[m.name]]
        senders = ", ".join(m.senders) if m.senders else "?"
        groups.append((m.name, f"{m.name} (0x{m.frame_id:03X}, sent by {senders}), {len(t)} frames", chans))
    return groups


def _reordered(dm, order):
    from dataclasses import replace
    return replace(dm, index=dm.index[order], t=dm.t[order], raw={k: v[order] for k, v in dm.raw.items()},
                   phys={k: v[order] for k, v in dm.phys.items()})


def _decode(log_path, signals, dbc):
    from hil.logs.decode import decode_log, load_dbc, report_lines
    from hil.logs.io import LogError
    try:
        db = load_dbc(dbc) if (dbc is None or isinstance(dbc, (str, Path))) else dbc
        table = decode_log(log_path, signals, dbc=db)
    except LogError as e:
        raise MdfError(str(e)) from None
    return table, db, report_lines(table.result, prog="mdf")


def decoded_log_to_mdf(log_path, mdf_path, signals: Sequence[str] | None = None, dbc=None,
                       comment: str | None = None) -> dict[str, Any]:
    """Decode a CAN log with the DBC and write its signals (DBC names and units) to ``mdf_path``.

    ``signals``: as for ``dct-hil decode`` (``Signal`` or ``Message.Signal``; default all but
    CRC and counter). ``dbc``: a path, a cantools database or None (the shipped one).
    Returns a summary: path, messages, channels, frames, the decoder's report lines.
    """
    table, db, report = _decode(log_path, signals, dbc)
    groups = _log_groups(table, db)
    if not groups:
        raise MdfError(f"{log_path}: no frame of the DBC's messages decoded")
    mdf = _new_mdf(comment if comment is not None else f"CAN log {Path(log_path).name} decoded with the DBC",
                   t0_abs=float(table.result.frames.t0) if len(table.result.frames) else None)
    for name, gcomment, chans in groups:
        mdf.append(chans, acq_name=name, comment=gcomment)
    out = _save(mdf, mdf_path)
    return {"path": out, "messages": [g[0] for g in groups], "channels": sum(len(g[2]) for g in groups),
            "frames": table.result.n_decoded, "report": report}


# --------------------------------------------------------------------------
# a run's trace.csv
# --------------------------------------------------------------------------

def read_trace_csv(path) -> dict[str, np.ndarray]:
    """A trace.csv as written by :func:`hil.rig.runner.write_trace_csv`: columns without a unit whose
    cells are all integers become int64, every other column float64."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8", newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if not header or "t_s" not in header:
                raise MdfError(f"{path}: not a run trace (no t_s column)")
            cells = [row for row in reader if row]
    except OSError as e:
        raise MdfError(f"{path}: cannot read: {e.strerror or e}") from None
    bad = [i + 2 for i, r in enumerate(cells) if len(r) != len(header)]
    if bad:
        raise MdfError(f"{path}: line {bad[0]} has a different number of cells than the header")
    cols = list(zip(*cells)) if cells else [()] * len(header)
    out: dict[str, np.ndarray] = {}
    for name, col in zip(header, cols):
        if not unit_for(name):
            try:
                out[name] = np.array([int(c) for c in col], dtype=np.int64)
                continue
            except ValueError:
                pass
        try:
            out[name] = np.array([float(c) for c in col], dtype=np.float64)
        except ValueError:
            raise MdfError(f"{path}: column {name!r} is not numeric") from None
    return out


def _run_comment(run_dir: Path) -> str:
    import json
    s = run_dir / "summary.json"
    if not s.is_file():
        return f"dct-hil run {run_dir.name}"
    try:
        d = json.loads(s.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return f"dct-hil run {run_dir.name}"
    return (f"dct-hil run of scenario {d.get('scenario')}: {d.get('duration_s')} s, "
            f"0-100 km/h {d.get('time_0_100_kmh_s')} s, v_max {d.get('v_max_kmh')} km/h, "
            f"{len(d.get('shifts') or [])} shifts, energy balance error {d.get('energy_balance_error')}")


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------

HELP = "write a run's trace (and CAN log) or a decoded CAN log as ASAM MDF 4 (.mf4)"
DESCRIPTION = __doc__.split("\n", 1)[1].lstrip("\n").rstrip()
_LOG_NAMES = ("can.log", "can.asc", "can.blf")


def trace_to_mdf(src: Path, output: str | None, with_log: bool, signals: list[str] | None, dbc: str | None,
                 report: Callable[[str], None]) -> tuple[Path, str]:
    """A run directory's trace.csv (``src`` the directory or the CSV) as MDF 4, with the run's CAN log
    decoded beside it when ``with_log``; the decode report's lines go to ``report``. Returns the
    file written and a line saying what it holds. :class:`MdfError` for what cannot be read."""
    run_dir = src if src.is_dir() else src.parent
    trace_csv = src / "trace.csv" if src.is_dir() else src
    if not trace_csv.is_file():
        raise MdfError(f"{src}: no trace.csv (is this a run directory of `dct-hil run`?)")
    out = Path(output) if output else trace_csv.with_suffix(".mf4")
    trace = read_trace_csv(trace_csv)
    mdf = _new_mdf(_run_comment(run_dir))
    mdf.append(_trace_group(trace, None), acq_name="trace",
               comment="run trace, 10 ms (plant truth and TCM status)")
    what = f"trace {len(trace['t_s'])} rows x {len(trace)} columns"
    if with_log:
        log = next((run_dir / n for n in _LOG_NAMES if (run_dir / n).is_file()), None)
        if log is None:
            mdf.close()
            raise MdfError(f"{run_dir}: --with-log: no {' / '.join(_LOG_NAMES)}")
        table, db, decode_report = _decode(log, signals, dbc)
        for line in decode_report:
            report(line)
        groups = _log_groups(table, db)
        for name, gcomment, chans in groups:
            mdf.append(chans, acq_name=name, comment=gcomment)
        what += f" + {log.name}: {sum(len(g[2]) for g in groups)} signals of {len(groups)} messages"
    return _save(mdf, out), what
