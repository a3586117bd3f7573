"""``dct-hil plot``: the first figures of a run or a CAN log, in the style of thesis figs. 5.2-5.15.

    dct-hil plot runs/case1 -o case1.png                # the run's trace.csv
    dct-hil plot runs/case1/can.log -o case1_can.png    # decoded CAN signals
    dct-hil plot runs/case1 -o shift12.png --start 3.5 --end 5.5

One figure, stacked panels sharing the time axis: engine and input shaft speeds [rpm];
current and target gear; clutch normal forces C1/C2 [N]; vehicle speed [km/h];
vehicle acceleration [m/s^2].  Shift phases (``ShiftPhase`` != 0 of TCM_Status, or
``shift_phase`` of a trace) are shaded, one colour per phase.

From a run directory (or a ``trace.csv``) the plant-side trace is plotted (engine speed,
|input shaft speeds|, actual forces, vehicle speed and acceleration of the plant, the
TCM's gears); from a log, the DBC signals EngineSpeed, InputShaft1Speed,
InputShaft2Speed, CurrentGear, TargetGear, ClutchForceC1Actual, ClutchForceC2Actual,
VehicleSpeed, VehicleAccelLong and ShiftPhase.  Needs matplotlib (``pip install -e .[plot]``).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from hil.logs.io import LogError

__all__ = ["load_plot_data", "plot_data", "LOG_SIGNALS", "TRACE_COLUMNS"]

#: plot quantity -> DBC signal (log input)
LOG_SIGNALS = {
    "engine_rpm": "EngineSpeed", "input1_rpm": "InputShaft1Speed", "input2_rpm": "InputShaft2Speed",
    "gear": "CurrentGear", "target_gear": "TargetGear",
    "force_c1_n": "ClutchForceC1Actual", "force_c2_n": "ClutchForceC2Actual",
    "v_kmh": "VehicleSpeed", "accel_m_s2": "VehicleAccelLong", "shift_phase": "ShiftPhase",
}
#: plot quantity -> trace.csv column (run input); the same names
TRACE_COLUMNS = {k: k for k in LOG_SIGNALS}

_PHASE_NAMES = {1: "preselect", 2: "torque phase", 3: "inertia phase", 4: "finish", 5: "launch"}
_PHASE_COLOURS = {1: "#d9d9d9", 2: "#fdd49e", 3: "#c6dbef", 4: "#d9f0d3", 5: "#f2d0e4"}
_GEAR_TICKS = {0: "N", 1: "1", 2: "2", 3: "3", 4: "4", 5: "5", 6: "6", 7: "R", 8: "P"}
_LOG_FILES = ("can.log", "can.asc", "can.blf")


def _read_trace(path: Path) -> dict[str, np.ndarray]:
    """The plotted columns (and t_s) of a run's trace.csv; unreadable rows are skipped."""
    names = ["t_s"] + list(TRACE_COLUMNS.values())
    rows, bad, first_bad = [], 0, None
    try:
        with open(path, encoding="utf-8") as f:
            header = f.readline().strip().split(",")
            missing = [c for c in names if c not in header]
            if missing:
                raise LogError(f"{path}: not a run trace: no column(s) {', '.join(missing)}")
            cols = [header.index(c) for c in names]
            for lineno, line in enumerate(f, 2):
                parts = line.rstrip("\n").split(",")
                try:
                    rows.append([float(parts[i]) for i in cols])
                except (ValueError, IndexError):
                    bad += 1
                    first_bad = first_bad or lineno
    except OSError as e:
        raise LogError(f"{path}: cannot read: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise LogError(f"{path}: not a text file") from None
    if bad:
        print(f"plot: {path}: {bad} unreadable rows skipped (first at line {first_bad})", file=sys.stderr)
    arr = np.asarray(rows, dtype=float).reshape(-1, len(names))
    out = {"t_s": arr[:, 0]}
    out.update({k: arr[:, j + 1] for j, k in enumerate(TRACE_COLUMNS)})
    return out


def _is_trace_csv(path: Path) -> bool:
    try:
        with open(path, encoding="utf-8") as f:
            head = f.readline()
    except (OSError, UnicodeDecodeError):
        return False
    return head.startswith("t_s,") and "engine_rpm" in head


def load_plot_data(source: str | Path) -> tuple[dict[str, np.ndarray], str]:
    """``(data, description)``: the plot quantities from a run directory, trace.csv or log."""
    from hil.logs.decode import decode_log
    p = Path(source)
    if p.is_dir():
        if (p / "trace.csv").is_file():
            return _read_trace(p / "trace.csv"), f"{p / 'trace.csv'} (plant trace)"
        for name in _LOG_FILES:
            if (p / name).is_file():
                p = p / name
                break
        else:
            raise LogError(f"{source}: no trace.csv or can.log in this directory")
    elif not p.exists():
        raise LogError(f"{source}: no such file or directory")
    if p.suffix.lower() == ".csv" and _is_trace_csv(p):
        return _read_trace(p), f"{p} (plant trace)"
    table = decode_log(p, list(LOG_SIGNALS.values()))
    from hil.logs.decode import report_lines
    res = table.result
    if res.n_rejected or table.frames.n_problems:
        for line in report_lines(res, "plot"):
            print(line, file=sys.stderr)
    if not len(table["t_s"]):
        raise LogError(f"{p}: no frame of the plotted messages could be decoded")
    data = {k: np.asarray(table[sig], dtype=float) for k, sig in LOG_SIGNALS.items()}
    data["t_s"] = np.asarray(table["t_s"], dtype=float)
    return data, f"{p} (CAN signals)"


def _phase_spans(t: np.ndarray, phase: np.ndarray) -> list[tuple[float, float, int]]:
    """Contiguous runs of the same nonzero phase: ``(t_start, t_end, phase)``."""
    ph = np.nan_to_num(phase, nan=0.0).astype(int)
    if not len(ph):
        return []
    change = np.flatnonzero(np.diff(ph)) + 1
    starts = np.concatenate(([0], change))
    ends = np.concatenate((change, [len(ph)]))
    spans = []
    for a, b in zip(starts, ends):
        if ph[a] != 0:
            t_end = t[b] if b < len(t) else t[-1]
            spans.append((float(t[a]), float(t_end), int(ph[a])))
    return spans


def plot_data(data: dict[str, np.ndarray], out: str | Path, title: str = "",
              start: float | None = None, end: float | None = None) -> Path:
    """Draw the stacked figure into ``out`` (PNG, or any suffix matplotlib writes)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    t = data["t_s"]
    keep = np.ones(len(t), dtype=bool)
    if start is not None:
        keep &= t >= start
    if end is not None:
        keep &= t <= end
    if not keep.any():
        raise LogError(f"nothing to plot between --start {start} and --end {end} "
                       f"(data covers {t.min():.2f} .. {t.max():.2f} s)" if len(t) else "no data")
    d = {k: v[keep] for k, v in data.items()}
    t = d["t_s"]

    fig, axes = plt.subplots(5, 1, sharex=True, figsize=(11, 12.5), constrained_layout=True,
                             gridspec_kw={"height_ratios": [1.4, 0.8, 1.2, 1.0, 1.0]})
    ax = axes[0]
    ax.plot(t, d["engine_rpm"], color="black", lw=1.2, label="engine")
    ax.plot(t, d["input1_rpm"], color="tab:blue", lw=1.0, label="input shaft 1 (C1: 1, 3, 5)")
    ax.plot(t, d["input2_rpm"], color="tab:red", lw=1.0, label="input shaft 2 (C2: 2, 4, 6, R)")
    ax.set_ylabel("speed [rpm]")
    ax.set_title("engine and input shaft speeds", fontsize=10, loc="left")

    ax = axes[1]
    ax.step(t, d["gear"], where="post", color="black", lw=1.4, label="current gear")
    ax.step(t, d["target_gear"], where="post", color="tab:orange", lw=1.0, ls="--", label="target gear")
    gears = np.concatenate((d["gear"], d["target_gear"]))
    gears = gears[np.isfinite(gears)].astype(int)
    ticks = sorted(set(gears.tolist())) or [0]
    ax.set_yticks(ticks, [_GEAR_TICKS.get(g, str(g)) for g in ticks])
    ax.set_ylim(min(ticks) - 0.5, max(ticks) + 0.5)
    ax.set_ylabel("gear")
    ax.set_title("current and target gear", fontsize=10, loc="left")

    ax = axes[2]
    ax.plot(t, d["force_c1_n"], color="tab:blue", lw=1.0, label="C1")
    ax.plot(t, d["force_c2_n"], color="tab:red", lw=1.0, label="C2")
    ax.set_ylabel("normal force [N]")
    ax.set_title("clutch normal forces", fontsize=10, loc="left")

    ax = axes[3]
    ax.plot(t, d["v_kmh"], color="tab:green", lw=1.2, label="vehicle speed")
    ax.set_ylabel("speed [km/h]")
    ax.set_title("vehicle speed", fontsize=10, loc="left")

    ax = axes[4]
    ax.plot(t, d["accel_m_s2"], color="tab:purple", lw=0.9, label="acceleration")
    ax.axhline(0.0, color="grey", lw=0.6)
    ax.set_ylabel("accel. [m/s$^2$]")
    ax.set_title("vehicle longitudinal acceleration", fontsize=10, loc="left")
    ax.set_xlabel("time [s]")
    ax.set_xlim(float(t[0]), float(t[-1]) if t[-1] > t[0] else float(t[0]) + 1.0)

    spans = _phase_spans(t, d["shift_phase"])
    seen = set()
    for a in axes:
        a.grid(True, lw=0.4, alpha=0.6)
        for t0, t1, ph in spans:
            a.axvspan(t0, t1, color=_PHASE_COLOURS.get(ph, "#eeeeee"), alpha=0.8, lw=0, zorder=0)
    for _, _, ph in spans:
        seen.add(ph)
    for a in axes[:4]:
        a.legend(loc="upper left", fontsize=8, framealpha=0.85)
    if seen:
        patches = [Patch(color=_PHASE_COLOURS.get(p, "#eeeeee"), label=_PHASE_NAMES.get(p, f"phase {p}"))
                   for p in sorted(seen)]
        axes[4].legend(handles=patches, loc="upper right", fontsize=8, ncol=len(patches),
                       title="shift phase (shaded)", title_fontsize=8, framealpha=0.85)
    if title:
        fig.suptitle(title, fontsize=11)
    out = Path(out)
    try:
        fig.savefig(out, dpi=110)
    except (OSError, ValueError) as e:
        raise LogError(f"{out}: cannot write the figure: {getattr(e, 'strerror', None) or e}") from None
    finally:
        plt.close(fig)
    return out


HELP = "plot speeds, gears, clutch forces, vehicle speed/acceleration and shift phases of a run or log"
