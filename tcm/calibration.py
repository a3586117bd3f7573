"""TCM calibration: the shipped TOML tables, overridable by dotted name.

>>> cal = load_calibration({"shift.offgoing_slip_rpm": 60})
>>> cal.shift.offgoing_slip_rpm
60.0
"""
from __future__ import annotations

import math
import tomllib
from bisect import bisect_right
from importlib import resources
from types import SimpleNamespace
from typing import Any, Mapping


class CalibrationError(ValueError):
    """A calibration name or value the TCM does not accept."""


class Calibration:
    """Sections as attributes (``cal.launch.engine_accel_rad_s2``) plus a flat dotted view."""

    def __init__(self, flat: Mapping[str, Any]):
        self.flat = dict(flat)
        sections: dict[str, dict[str, Any]] = {}
        for name, value in self.flat.items():
            sec, key = name.split(".", 1)
            sections.setdefault(sec, {})[key] = value
        for sec, values in sections.items():
            setattr(self, sec, SimpleNamespace(**values))

    def as_dict(self) -> dict[str, Any]:
        return dict(sorted(self.flat.items()))


def interp(x: float, xp, fp) -> float:
    """A 1-D calibration table at ``x``: ``numpy.interp`` for one scalar, the same arithmetic
    (ends held, ``slope * (x - xp[j]) + fp[j]`` between), bit for bit, without numpy's per-call
    array set-up -- the TCM looks up its tables every 10 ms cycle. ``xp`` non-decreasing: a
    repeated x is a step, the value after it counts from there on (the rig's scenario profiles)."""
    n = len(xp)
    if not x >= xp[0]:                 # below the table, or NaN (NaN in, NaN out, as numpy)
        return float(fp[0]) if x < xp[0] else math.nan
    if x >= xp[n - 1]:
        return float(fp[n - 1])
    j = bisect_right(xp, x) - 1
    if x == xp[j]:
        return float(fp[j])
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


def _flatten(raw: Mapping[str, Any]) -> dict[str, Any]:
    flat = {}
    for sec, table in raw.items():
        for key, value in table.items():
            flat[f"{sec}.{key}"] = value
    return flat


def _coerce(name: str, old: Any, value: Any) -> Any:
    if isinstance(old, bool):
        if isinstance(value, str):
            low = value.strip().lower()
            if low in ("1", "true", "on", "yes"):
                return True
            if low in ("0", "false", "off", "no"):
                return False
            raise CalibrationError(f"{name}: {value!r} is not a boolean (true/false)")
        return bool(value)
    if isinstance(old, list):
        if isinstance(value, str):
            value = [float(v) for v in value.strip("[] ").split(",") if v.strip()]
        if not isinstance(value, (list, tuple)) or len(value) != len(old):
            raise CalibrationError(f"{name}: expected a list of {len(old)} values")
        return list(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise CalibrationError(f"{name}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise CalibrationError(f"{name}: value must be finite")
    return v


def load_calibration(overrides: Mapping[str, Any] | None = None, text: str | None = None) -> Calibration:
    if text is None:
        text = resources.files("tcm").joinpath("calibration.toml").read_text(encoding="utf-8")
    flat = _flatten(tomllib.loads(text))
    for name, value in (overrides or {}).items():
        if name not in flat:
            raise CalibrationError(f"unknown TCM calibration {name!r}; see `dct-hil params`")
        flat[name] = _coerce(name, flat[name], value)
    for name, value in flat.items():
        if isinstance(value, int) and not isinstance(value, bool):
            flat[name] = float(value)
        if name.endswith("_gear"):                   # a forward gear number
            v = flat[name]
            if not (isinstance(v, float) and v.is_integer() and 1 <= v <= 6):
                raise CalibrationError(f"{name}: a forward gear 1..6, got {v!r}")
            flat[name] = int(v)
        axis = name.endswith("app_pct") and isinstance(value, list)
        if axis and any(not b > a for a, b in zip(value, value[1:])):
            raise CalibrationError(f"{name}: a table axis must be strictly increasing, got {value}")
    _check_friction(flat)
    return Calibration(flat)


def _check_friction(flat: Mapping[str, Any]) -> None:
    """The k-factors and the friction adaptation's figures the controller divides by or filters
    with: a zero k-factor or ratio would be a division by zero in the 10 ms cycle."""
    for name in ("clutch.torque_per_force_slip_nm_n", "clutch.torque_per_force_static_nm_n",
                 "adaptation.window_s", "adaptation.min_window_s", "adaptation.time_constant_s",
                 "adaptation.ratio_min"):
        if not flat[name] > 0.0:
            raise CalibrationError(f"{name}: must be > 0, got {flat[name]!r}")
    lo, hi = flat["adaptation.ratio_min"], flat["adaptation.ratio_max"]
    for name in ("adaptation.initial_ratio_c1", "adaptation.initial_ratio_c2"):
        if not lo <= flat[name] <= hi:
            raise CalibrationError(f"{name}: must be within adaptation.ratio_min..ratio_max ({lo:g}..{hi:g}), "
                                   f"got {flat[name]!r}")
    if flat["adaptation.min_window_s"] > flat["adaptation.window_s"]:
        raise CalibrationError("adaptation.min_window_s: must not exceed adaptation.window_s")
