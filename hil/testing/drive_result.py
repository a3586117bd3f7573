"""A finished drive and the expectations on it: :class:`Drive` (trace, CAN log, metrics, fault
events; ``expect_*`` and ``check_*_quality``, each failure a :class:`HilAssertion` naming what was
seen; the artifacts of a run) and :class:`Signals`, its signals by name.
"""
from __future__ import annotations

import json
import math
import re
import shlex
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from hil.rig.builder import ScenarioBuilder
from hil.testing.limits import (HilAssertion, LaunchLimits, PreselectionLimits, ShiftLimits, _check_limits,
                                describe_launch, describe_preselection, describe_shift)


class Signals:
    """Trace columns and DBC signals of a drive by name, as arrays on the trace's time grid."""

    def __init__(self, drive: Drive) -> None:
        self._drive = drive

    def __getitem__(self, name: str) -> np.ndarray:
        return self._drive.signal(name)

    def __contains__(self, name: str) -> bool:
        try:
            self._drive.signal(name)
        except KeyError:
            return False
        return True


class Drive:
    """One run of a scenario on the rig: trace, CAN log, metrics, faults, and the expectations."""

    def __init__(self, scenario, builder: ScenarioBuilder | None, result, summary: dict[str, Any], mode: str,
                 overrides: Sequence[str] = ()) -> None:
        self.scenario = scenario
        #: the drive's plant and TCM overrides as ``dct-hil run --set`` takes them (``plant.X=V``, ``tcm.Y=V``)
        self.overrides = list(overrides)
        self.builder = builder
        self.result = result
        self.trace: dict[str, np.ndarray] = result.trace
        self.log = result.log
        self.summary = summary
        self.shifts: list[dict[str, Any]] = summary["shifts"]
        self.launch = summary.get("launch")
        #: every launch (``hil.testing.metrics.launch_events``): from rest, or rolling re-engagements
        self.launches: list[dict[str, Any]] = summary.get("launches") or []
        #: every synchronizer change (``hil.testing.metrics.preselection_events``) and the jerk it made
        self.preselections: list[dict[str, Any]] = summary.get("preselections") or []
        self.fault_events = list(result.fault_events)
        self.mode = mode
        self._bus: dict[str, np.ndarray] | None = None
        self.s = Signals(self)

    # ---- signals
    @property
    def t(self) -> np.ndarray:
        return self.trace["t_s"]

    def _bus_signals(self) -> dict[str, np.ndarray]:
        if self._bus is None:
            from hil.logs.decode import decode_frames
            from hil.logs.io import frames_from_messages
            fr = frames_from_messages(self.log, f"<{self.scenario.name} CAN log>")
            res = decode_frames(fr)
            self._bus = {}
            t = self.t
            for msg in res.messages.values():
                order = np.argsort(msg.t, kind="stable")
                tm = msg.t[order]
                j = np.searchsorted(tm, t + 1e-9, side="right") - 1
                for name, v in msg.phys.items():
                    col = np.full(len(t), np.nan)
                    ok = j >= 0
                    col[ok] = v[order][j[ok]]
                    self._bus[name] = col
        return self._bus

    def signal(self, name: str) -> np.ndarray:
        """A trace column, else a DBC signal decoded from the CAN log (NaN before it was first sent)."""
        if name in self.trace:
            return self.trace[name]
        bus = self._bus_signals()
        if name in bus:
            return bus[name]
        raise _unknown_signal(name, list(self.trace) + list(bus))

    def at(self, name: str, t_s: float) -> float:
        """The value of a signal at ``t_s`` (the last 10 ms row at or before it)."""
        i = max(0, int(np.searchsorted(self.t, t_s + 1e-9, side="right")) - 1)
        return float(self.signal(name)[i])

    def _window(self, during: tuple[float, float] | None) -> np.ndarray:
        t = self.t
        if during is None:
            return np.ones(len(t), dtype=bool)
        lo, hi = during
        return (t >= lo - 1e-9) & (t <= hi + 1e-9)

    def _mask(self, pred: Callable[[Signals], Any] | str) -> np.ndarray:
        if isinstance(pred, str):
            raise TypeError("give the predicate as a function of the signals: lambda s: s['v_kmh'] > 50")
        with np.errstate(invalid="ignore"):
            m = np.asarray(pred(self.s))
        if m.shape == ():
            m = np.full(len(self.t), bool(m))
        if m.shape != self.t.shape:
            raise ValueError(f"the predicate gave shape {m.shape}, the trace has {self.t.shape}")
        return m.astype(bool)

    # ---- expectations on shifts
    def _shift_list(self) -> str:
        return "; ".join(describe_shift(s) for s in self.shifts) or "none"

    def expect_shift(self, from_gear: int, to_gear: int, within_s: float | None = None, after_s: float = 0.0,
                     kind: str | None = None, max_duration_s: float | None = None) -> dict[str, Any]:
        """The first completed shift ``from_gear``-``to_gear`` starting at or after ``after_s`` (and
        within ``within_s`` of it); optionally of ``kind`` and not longer than ``max_duration_s``."""
        hi = math.inf if within_s is None else after_s + within_s
        when = f"between {after_s:g} s and {hi:g} s" if within_s is not None else f"after {after_s:g} s"
        for s in self.shifts:
            if (s["from_gear"], s["to_gear"]) != (from_gear, to_gear) or s["t_start_s"] < after_s - 1e-9:
                continue
            if s["t_start_s"] > hi + 1e-9:
                break
            if s["kind"] == "interrupted":      # given up before the lock; a later one may be it
                continue
            if s["kind"] == "incomplete":
                raise HilAssertion(f"expected shift {from_gear}-{to_gear} {when}: it started at {s['t_start_s']:.2f} s "
                                   f"but the on-coming clutch never locked")
            if kind is not None and s["kind"] != kind:
                raise HilAssertion(f"expected a {kind} {from_gear}-{to_gear} {when}: {describe_shift(s)}")
            if max_duration_s is not None and s["duration_s"] > max_duration_s:
                raise HilAssertion(f"expected shift {from_gear}-{to_gear} {when} within {max_duration_s:g} s: "
                                   f"{describe_shift(s)}")
            return s
        raise HilAssertion(f"expected shift {from_gear}-{to_gear} {when}; shifts seen: {self._shift_list()}")

    def expect_shifts(self, pairs: Sequence[tuple[int, int]]) -> list[dict[str, Any]]:
        """Exactly this sequence of shifts (gear pairs) over the drive."""
        seen = [(s["from_gear"], s["to_gear"]) for s in self.shifts]
        if seen != [tuple(p) for p in pairs]:
            raise HilAssertion(f"expected shifts {' '.join(f'{a}-{b}' for a, b in pairs)}, saw "
                               f"{' '.join(f'{a}-{b}' for a, b in seen) or 'none'}: {self._shift_list()}")
        return self.shifts

    def expect_no_shift(self, during: tuple[float, float] | None = None,
                        while_: Callable[[Signals], Any] | None = None, what: str = "") -> None:
        """No shift starts in ``during`` and/or while ``while_`` holds (e.g. the brake is pressed)."""
        win = self._window(during)
        if while_ is not None:
            win &= self._mask(while_)
        t = self.t
        for s in self.shifts:
            i = min(len(t) - 1, int(np.searchsorted(t, s["t_start_s"] - 1e-9)))
            if win[i]:
                cond = what or ("while the condition held" if while_ else "")
                span = f" in {during[0]:g}-{during[1]:g} s" if during else ""
                raise HilAssertion(f"expected no shift{span} {cond}".rstrip() + f": {describe_shift(s)}")

    def check_shift_quality(self, limits: ShiftLimits, shifts: Iterable[dict[str, Any]] | None = None) -> None:
        """Every shift (or those given) within ``limits``; the message names each offending shift."""
        _check_limits(self.shifts if shifts is None else shifts, limits, describe_shift,
                      "shift(s) outside the shift-quality limits")

    # ---- expectations on launches
    def expect_launch(self, within_s: float | None = None, after_s: float = 0.0,
                      max_duration_s: float | None = None) -> dict[str, Any]:
        """The first launch starting at or after ``after_s`` (and within ``within_s`` of it) whose
        clutch locked, optionally within ``max_duration_s``."""
        hi = math.inf if within_s is None else after_s + within_s
        when = f"between {after_s:g} s and {hi:g} s" if within_s is not None else f"after {after_s:g} s"
        seen = "; ".join(describe_launch(lc) for lc in self.launches) or "none"
        for lc in self.launches:
            if lc["t_start_s"] < after_s - 1e-9:
                continue
            if lc["t_start_s"] > hi + 1e-9:
                break
            if lc["duration_s"] is None:
                raise HilAssertion(f"expected a launch {when}: {describe_launch(lc)}")
            if max_duration_s is not None and lc["duration_s"] > max_duration_s:
                raise HilAssertion(f"expected a launch {when} within {max_duration_s:g} s: {describe_launch(lc)}")
            return lc
        raise HilAssertion(f"expected a launch {when}; launches seen: {seen}")

    def check_launch_quality(self, limits: LaunchLimits, launches: Iterable[dict[str, Any]] | None = None) -> None:
        """Every launch (or those given) within ``limits``; the message names each offending one.
        A drive with no launch at all among those the limits apply to fails too: a limit that
        checked nothing would pass a TCM that never pulled away."""
        todo = [lc for lc in (self.launches if launches is None else launches) if limits.applies(lc)]
        if not todo:
            raise HilAssertion(f"no launch to check the launch-quality limits on; launches seen: "
                               f"{'; '.join(describe_launch(lc) for lc in self.launches) or 'none'}")
        _check_limits(todo, limits, describe_launch, "launch(es) outside the launch-quality limits")

    # ---- expectations on preselections
    def check_preselection_quality(self, limits: PreselectionLimits,
                                   preselections: Iterable[dict[str, Any]] | None = None) -> None:
        """Every synchronizer change (or those given) within ``limits``; the message names each
        offending one. No change to check is no failure: a drive may hold its gears."""
        _check_limits(self.preselections if preselections is None else preselections, limits,
                      describe_preselection, "preselection(s) outside the limits")

    # ---- expectations on signals
    def _first_bad(self, mask: np.ndarray, win: np.ndarray) -> int | None:
        idx = np.flatnonzero(win & ~mask)
        return int(idx[0]) if idx.size else None

    def _values_at(self, i: int, pred_names: Sequence[str]) -> str:
        vals = []
        for n in pred_names:
            try:
                vals.append(f"{n}={self.signal(n)[i]:g}")
            except KeyError:
                pass
        return ", ".join(vals)

    def expect_always(self, pred: Callable[[Signals], Any], during: tuple[float, float] | None = None,
                      what: str = "", show: Sequence[str] = ()) -> None:
        """``pred`` holds on every 10 ms row in ``during`` (default: the whole drive)."""
        win = self._window(during)
        i = self._first_bad(self._mask(pred), win)
        if i is not None:
            n_bad = int(np.count_nonzero(win & ~self._mask(pred)))
            extra = self._values_at(i, show or _names_in(pred))
            raise HilAssertion(f"expected {what or 'the condition'} to hold" +
                               (f" during {during[0]:g}-{during[1]:g} s" if during else "") +
                               f": false first at t={self.t[i]:.2f} s ({n_bad} rows)" + (f"; {extra}" if extra else ""))

    def expect_eventually(self, pred: Callable[[Signals], Any], within: tuple[float, float] | None = None,
                          what: str = "", show: Sequence[str] = ()) -> float:
        """``pred`` holds on some row in ``within``; returns the first time it does."""
        win = self._window(within)
        idx = np.flatnonzero(win & self._mask(pred))
        if not idx.size:
            last = int(np.flatnonzero(win)[-1]) if win.any() else len(self.t) - 1
            extra = self._values_at(last, show or _names_in(pred))
            raise HilAssertion(f"expected {what or 'the condition'}" +
                               (f" within {within[0]:g}-{within[1]:g} s" if within else "") +
                               ": it never held" + (f"; at the end: {extra}" if extra else ""))
        return float(self.t[idx[0]])

    # ---- artifacts
    def write_artifacts(self, out: Path) -> list[Path]:
        """trace.csv, can.log, summary.json, scenario.toml, plot.png (when matplotlib is there) and,
        for a drive with plant or TCM overrides, run.txt: the dct-hil command that drives it again."""
        from hil.rig.runner import write_can_log, write_trace_csv
        out.mkdir(parents=True, exist_ok=True)
        written = []
        write_trace_csv(self.trace, out / "trace.csv")
        write_can_log(self.log, out / "can.log")
        (out / "summary.json").write_text(json.dumps(self.summary, indent=2, default=str) + "\n", encoding="utf-8")
        written += [out / "trace.csv", out / "can.log", out / "summary.json"]
        if self.builder is not None:
            (out / "scenario.toml").write_text(self.builder.to_toml(), encoding="utf-8")
            written.append(out / "scenario.toml")
        if self.overrides:
            # a drive built in code has its scenario.toml here; one run by name is a built-in's
            target = "scenario.toml" if self.builder is not None else shlex.quote(self.scenario.name)
            sets = " ".join(f"--set {shlex.quote(o)}" for o in self.overrides)
            (out / "run.txt").write_text(f"dct-hil run {target} {sets}\n", encoding="utf-8")
            written.append(out / "run.txt")
        try:
            from hil.logs.plot import plot_data
            plot_data(self.trace, out / "plot.png", title=f"{self.scenario.name} ({self.mode})")
            written.append(out / "plot.png")
        except ImportError:
            pass
        return written


def _unknown_signal(name: str, known: list[str]) -> KeyError:
    import difflib
    close = difflib.get_close_matches(name, known, n=3)
    return KeyError(f"no signal {name!r} in the trace or the DBC" + (f" (did you mean {', '.join(close)}?)" if close else ""))


def _names_in(pred: Callable) -> list[str]:
    """The names a predicate reads (``s["v_kmh"]``), from its source when it is available."""
    import inspect
    try:
        src = inspect.getsource(pred)
    except (OSError, TypeError):
        return []
    return list(dict.fromkeys(re.findall(r"""\[\s*["']([A-Za-z_][A-Za-z0-9_]*)["']\s*\]""", src)))
