"""The table a ``dct-hil sweep`` writes: its columns (the parameters, the status, the per-run
:data:`METRICS`), the CSV / Parquet files (:func:`write_results`, :func:`read_results`) and the plot
of a metric over the swept parameters (:func:`plot_results`). Split out of :mod:`hil.tools.sweep`, which
runs the sweep."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence
from hil.tools.sweep_spec import METRICS

if TYPE_CHECKING:
    from hil.tools.sweep_spec import SweepSpec

__all__ = ["METRICS", "OUTPUT_SUFFIXES", "columns_for", "csv_value", "write_results", "read_results",
           "plot_results"]

FIXED_HEAD = ("run_id",)
STATUS_COLS = ("status", "pass", "failed_limits")
TAIL_COLS = ("error", "worker", "wall_s")
OUTPUT_SUFFIXES = (".csv", ".parquet", ".pq")
INT_COLS = frozenset({"run_id", "n_shifts", "n_incomplete_shifts", "negative_offgoing_torque_shifts", "frame_errors"})
BOOL_COLS = frozenset({"stalled", "pass"})
TEXT_COLS = frozenset({"status", "failed_limits", "error", "worker"})


def columns_for(keys: Sequence[str]) -> list[str]:
    return [*FIXED_HEAD, *keys, *STATUS_COLS, *METRICS, *TAIL_COLS]


def csv_value(v: Any) -> Any:
    if v is None:
        return ""
    if isinstance(v, float):
        return repr(v)
    return v


def _typed_params(rows: list[dict], keys: Sequence[str]) -> dict[str, list]:
    """Parameter columns as floats when every value is a number, else as text."""
    out = {}
    for k in keys:
        vals = [r.get(k) for r in rows]
        try:
            out[k] = [None if v is None else float(v) for v in vals]
        except (TypeError, ValueError):
            out[k] = [None if v is None else str(v) for v in vals]
    return out


def write_results(rows: list[dict[str, Any]], keys: Sequence[str], path: Path) -> None:
    """CSV or Parquet (by the suffix); written to a temporary name, then renamed."""
    path = Path(path)
    cols = columns_for(keys)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix.lower() == ".csv":
        with open(tmp, "w", encoding="utf-8", newline="") as f:
            w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: csv_value(r.get(k)) for k in cols})
    else:
        import pyarrow as pa
        import pyarrow.parquet as pq
        params = _typed_params(rows, keys)
        data = {}
        for c in cols:
            if c in params:
                text = any(isinstance(v, str) for v in params[c])
                data[c] = pa.array(params[c], pa.string() if text else pa.float64())
                continue
            vals = [r.get(c) for r in rows]
            if c in INT_COLS:
                data[c] = pa.array(vals, pa.int64())
            elif c in BOOL_COLS:
                data[c] = pa.array(vals, pa.bool_())
            elif c in TEXT_COLS:
                data[c] = pa.array([None if v is None else str(v) for v in vals], pa.string())
            else:
                data[c] = pa.array([None if v is None else float(v) for v in vals], pa.float64())
        pq.write_table(pa.table(data), tmp)
    os.replace(tmp, path)


def read_results(path: Path) -> list[dict[str, Any]]:
    """Rows of a results file (CSV: numbers, booleans and empty cells as None decoded)."""
    path = Path(path)
    if path.suffix.lower() != ".csv":
        import pyarrow.parquet as pq
        return pq.read_table(path).to_pylist()
    out = []
    with open(path, encoding="utf-8", newline="") as f:
        for r in csv.DictReader(f):
            out.append({k: _parse_cell(k, v) for k, v in r.items()})
    return out


def _parse_cell(key: str, v: str) -> Any:
    if v == "":
        return None
    if v in ("True", "False"):
        return v == "True"
    if key in TEXT_COLS:
        return v
    try:
        return int(v)
    except ValueError:
        pass
    try:
        return float(v)
    except ValueError:
        return v


# --------------------------------------------------------------------------
# plot
# --------------------------------------------------------------------------

def _axis(values: list) -> tuple[list, bool]:
    """Distinct values in first-seen order and whether they are all numbers."""
    uniq = list(dict.fromkeys(values))
    try:
        nums = [float(v) for v in uniq]
        return [u for _, u in sorted(zip(nums, uniq))], True
    except (TypeError, ValueError):
        return uniq, False


def plot_results(rows: list[dict[str, Any]], spec: SweepSpec, metric: str, out: Path, title: str = "") -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    def val(r):
        v = r.get(metric)
        return math.nan if v is None else float(v)

    varied = [k for k in spec.grid if len(spec.grid[k]) > 1] or list(spec.grid)
    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    label = metric
    if spec.random:
        rk = list(spec.random)
        xs = np.array([float(r[rk[0]]) for r in rows])
        ys = np.array([val(r) for r in rows])
        if len(rk) == 1:
            ax.scatter(xs, ys, s=18)
            ax.set_xlabel(rk[0])
            ax.set_ylabel(label)
        else:
            sc = ax.scatter(xs, [float(r[rk[1]]) for r in rows], c=ys, cmap="viridis", s=30)
            fig.colorbar(sc, ax=ax, label=label)
            ax.set_xlabel(rk[0])
            ax.set_ylabel(rk[1])
        failed = [r for r in rows if r.get("status") != "ok"]
        if failed:
            ax.scatter([float(r[rk[0]]) for r in failed],
                       [ax.get_ylim()[0]] * len(failed) if len(rk) == 1 else [float(r[rk[1]]) for r in failed],
                       marker="x", color="red", label="error")
            ax.legend()
    elif len(varied) == 1:
        k = varied[0]
        xs, numeric = _axis([r[k] for r in rows])
        ys = [max((val(r) for r in rows if r[k] == x and not math.isnan(val(r))), default=math.nan) for x in xs]
        pos = [float(x) for x in xs] if numeric else list(range(len(xs)))
        ax.plot(pos, ys, "o-")
        if not numeric:
            ax.set_xticks(pos, [str(x) for x in xs], rotation=30, ha="right")
        ax.set_xlabel(k)
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    else:
        kx, ky = varied[-1], varied[-2]
        xs, _ = _axis([r[kx] for r in rows])
        ys, _ = _axis([r[ky] for r in rows])
        z = np.full((len(ys), len(xs)), np.nan)
        for r in rows:
            v = val(r)
            if math.isnan(v):
                continue
            i, j = ys.index(r[ky]), xs.index(r[kx])
            z[i, j] = v if math.isnan(z[i, j]) else max(z[i, j], v)
        cmap = matplotlib.colormaps["viridis"].with_extremes(bad="#bbbbbb")
        im = ax.imshow(np.ma.masked_invalid(z), origin="lower", aspect="auto", cmap=cmap)
        ax.set_xticks(range(len(xs)), [str(x) for x in xs], rotation=30, ha="right")
        ax.set_yticks(range(len(ys)), [str(y) for y in ys])
        ax.set_xlabel(kx)
        ax.set_ylabel(ky)
        fig.colorbar(im, ax=ax, label=label)
        if z.size <= 120:
            finite = z[np.isfinite(z)]
            mid = (finite.min() + finite.max()) / 2 if finite.size else 0.0
            for i in range(len(ys)):
                for j in range(len(xs)):
                    text = "err" if math.isnan(z[i, j]) else f"{z[i, j]:.3g}"
                    ax.text(j, i, text, ha="center", va="center", fontsize=8,
                            color="black" if math.isnan(z[i, j]) or z[i, j] > mid else "white")
        if len(varied) > 2:
            title = (title + "\n" if title else "") + f"worst over {', '.join(varied[:-2])}"
    ax.set_title(title or metric)
    fig.tight_layout()
    out = Path(out)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
