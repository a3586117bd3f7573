"""Scenarios: driver and road profiles over time, as data files.

A scenario file (TOML) gives piecewise-linear profiles ``[[t_s, value], ...]`` for the pedal
(``app_pct``), brake (``brake_pct``), road grade (``grade_rad``) and steering (``steering_deg``),
a step profile for the lever (``lever = [[0.0, "D"], [12.0, "N"]]``), momentary tips
(``tips = [[t_s, "up"], ...]``, held 0.1 s), ``duration_s``, and optionally
``end_when_stopped_after_s`` (end the run once the car stands still after that time) and
``ambient_c``, and ``[[faults]]`` tables (``message``, ``kind``, ``start_s``, optional ``end_s`` and
the kind's parameters, e.g. ``signal`` and ``value`` for ``stuck_at``) injected at the bus boundary
(``hil.rig.faults`` lists the kinds).
Built-in names: ``dct-hil scenarios``; any path to a .toml file works too.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

from dbc.enums import Lever
from plant.node import DriverInputs
from tcm.calibration import interp

from hil.rig.faults import Fault, FaultError, parse_faults

TIP_HOLD_S = 0.1


class ScenarioError(ValueError):
    """A scenario file that cannot be used, with the file and the reason."""


@dataclass
class Scenario:
    name: str
    duration_s: float
    description: str = ""
    app_pct: list[tuple[float, float]] = field(default_factory=lambda: [(0.0, 0.0)])
    brake_pct: list[tuple[float, float]] = field(default_factory=lambda: [(0.0, 0.0)])
    grade_rad: list[tuple[float, float]] = field(default_factory=lambda: [(0.0, 0.0)])
    steering_deg: list[tuple[float, float]] = field(default_factory=lambda: [(0.0, 0.0)])
    lever: list[tuple[float, Lever]] = field(default_factory=lambda: [(0.0, Lever.D)])
    tips: list[tuple[float, str]] = field(default_factory=list)
    ambient_c: float = 20.0
    end_when_stopped_after_s: float | None = None
    faults: list[Fault] = field(default_factory=list)

    def __post_init__(self):
        self._prof = {k: ([float(p[0]) for p in v], [float(p[1]) for p in v])
                      for k, v in (("app", self.app_pct), ("brake", self.brake_pct),
                                   ("grade", self.grade_rad), ("steer", self.steering_deg))}

    def _at(self, key: str, t: float) -> float:
        """Piecewise-linear value at t, held before the first and after the last point (a step is
        two points at one time): the TCM's scalar table lookup, np.interp's bits for one scalar."""
        ts, vs = self._prof[key]
        return interp(t, ts, vs)

    def lever_at(self, t: float) -> Lever:
        cur = self.lever[0][1]
        for ts, lv in self.lever:
            if t >= ts:
                cur = lv
        return cur

    def __call__(self, t: float) -> DriverInputs:
        up = any(ts <= t < ts + TIP_HOLD_S for ts, d in self.tips if d == "up")
        down = any(ts <= t < ts + TIP_HOLD_S for ts, d in self.tips if d == "down")
        return DriverInputs(app=self._at("app", t) / 100.0, brake=self._at("brake", t) / 100.0,
                            lever=self.lever_at(t), tip_up=up, tip_down=down,
                            grade_rad=self._at("grade", t), steering_rad=math.radians(self._at("steer", t)),
                            ambient_c=self.ambient_c)


def _profile(src: str, data: dict, key: str, default, lo: float, hi: float):
    raw = data.get(key, default)
    try:
        pts = [(float(t), float(v)) for t, v in raw]
    except (TypeError, ValueError):
        raise ScenarioError(f"{src}: {key} must be a list of [t_s, value] pairs") from None
    if not pts:
        raise ScenarioError(f"{src}: {key} is empty")
    ts = [p[0] for p in pts]
    if any(b < a for a, b in zip(ts, ts[1:])):
        raise ScenarioError(f"{src}: {key} times must not decrease")
    for t, v in pts:
        if not lo <= v <= hi:
            raise ScenarioError(f"{src}: {key} value {v} at t={t} s is outside [{lo}, {hi}]")
    return pts


def parse_scenario(text: str, src: str = "<scenario>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"{src}: not valid TOML: {e}") from None
    return scenario_from_dict(data, src)


def scenario_from_dict(data: dict, src: str = "<scenario>") -> Scenario:
    """A scenario from the tables of a scenario file (as ``tomllib`` gives them), same checks."""
    try:
        duration = float(data["duration_s"])
    except (KeyError, TypeError, ValueError):
        raise ScenarioError(f"{src}: needs a numeric duration_s") from None
    if not 0.0 < duration <= 24 * 3600:
        raise ScenarioError(f"{src}: duration_s must be in (0, 86400]")
    levers = []
    for item in data.get("lever", [[0.0, "D"]]):
        try:
            t, name = item
            levers.append((float(t), Lever[str(name).upper()]))
        except (KeyError, TypeError, ValueError):
            raise ScenarioError(f"{src}: lever entries are [t_s, one of P R N D S M], got {item!r}") from None
    tips = []
    for item in data.get("tips", []):
        try:
            t, d = item
            if d not in ("up", "down"):
                raise ValueError
            tips.append((float(t), d))
        except (TypeError, ValueError):
            raise ScenarioError(f"{src}: tips entries are [t_s, 'up' or 'down'], got {item!r}") from None
    end = data.get("end_when_stopped_after_s")
    try:
        faults = parse_faults(data.get("faults", []), src)
    except FaultError as e:
        raise ScenarioError(str(e)) from None
    return Scenario(
        name=str(data.get("name", Path(src).stem)), duration_s=duration,
        description=str(data.get("description", "")).strip(),
        app_pct=_profile(src, data, "app_pct", [[0, 0]], 0.0, 100.0),
        brake_pct=_profile(src, data, "brake_pct", [[0, 0]], 0.0, 100.0),
        grade_rad=_profile(src, data, "grade_rad", [[0, 0]], -0.5, 0.5),
        steering_deg=_profile(src, data, "steering_deg", [[0, 0]], -780.0, 780.0),
        lever=levers, tips=tips, ambient_c=float(data.get("ambient_c", 20.0)),
        end_when_stopped_after_s=None if end is None else float(end), faults=faults)


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("hil.scenarios").iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in scenario by name, or a scenario file by path."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as e:
            raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
        return parse_scenario(text, str(path))
    res = resources.files("hil.scenarios").joinpath(f"{name_or_path}.toml")
    if not res.is_file():
        raise ScenarioError(f"no scenario {name_or_path!r}: built-in ones are {', '.join(builtin_names())}, "
                            "or give a path to a .toml file")
    return parse_scenario(res.read_text(encoding="utf-8"), f"{name_or_path}.toml")
