"""The scenario builder of :mod:`hil.testing.drives`: a drive written in code (pedal, brake, grade,
steering, lever, tips and faults against time), checked as a scenario file is, and written as one
(``to_toml``) next to a failing test's trace so ``dct-hil run`` replays it. Re-exported by
:mod:`hil.testing.drives`."""
from __future__ import annotations

import json
import math
from typing import Any


class ScenarioBuilder:
    """A scenario in code. Profiles hold their last value until the next change; each change ramps
    linearly over ``ramp_s`` (0: a step). Times in seconds from the start of the drive.

    >>> b = ScenarioBuilder("kickdown", duration_s=20).pedal(0.5, 30, ramp_s=0.5).pedal(10, 90, ramp_s=0.2)
    >>> b.build().app_pct
    [(0.0, 0.0), (0.5, 0.0), (1.0, 30.0), (10.0, 30.0), (10.2, 90.0)]
    """

    def __init__(self, name: str = "test", duration_s: float = 10.0, description: str = "",
                 lever: str = "D", ambient_c: float = 20.0) -> None:
        self.name = name
        self.duration_s = float(duration_s)
        self.description = description
        self.ambient_c = float(ambient_c)
        self._prof: dict[str, list[list[float]]] = {"app_pct": [[0.0, 0.0]], "brake_pct": [[0.0, 0.0]],
                                                     "grade_rad": [[0.0, 0.0]], "steering_deg": [[0.0, 0.0]]}
        self._lever: list[list[Any]] = [[0.0, lever]]
        self._tips: list[list[Any]] = []
        self._faults: list[dict[str, Any]] = []
        self._end_stopped: float | None = None

    def _ramp(self, key: str, t_s: float, value: float, ramp_s: float) -> ScenarioBuilder:
        pts = self._prof[key]
        t_s, ramp_s = float(t_s), float(ramp_s)
        if t_s < pts[-1][0] - 1e-12:
            raise ValueError(f"{key}: a change at {t_s} s comes before the last one at {pts[-1][0]} s "
                             "(give the changes in time order)")
        if ramp_s < 0:
            raise ValueError(f"{key}: ramp_s must be >= 0")
        last = pts[-1][1]
        if t_s > pts[-1][0]:
            pts.append([t_s, last])
        if ramp_s > 0:
            pts.append([round(t_s + ramp_s, 9), float(value)])
        else:
            pts.append([t_s, float(value)])
        return self

    def pedal(self, t_s: float, pct: float, ramp_s: float = 0.0) -> ScenarioBuilder:
        """Accelerator pedal to ``pct`` % from ``t_s`` over ``ramp_s``."""
        return self._ramp("app_pct", t_s, pct, ramp_s)

    def brake(self, t_s: float, pct: float, ramp_s: float = 0.0) -> ScenarioBuilder:
        return self._ramp("brake_pct", t_s, pct, ramp_s)

    def grade(self, t_s: float, rad: float, ramp_s: float = 0.0) -> ScenarioBuilder:
        """Road grade in rad (positive uphill)."""
        return self._ramp("grade_rad", t_s, rad, ramp_s)

    def steering(self, t_s: float, deg: float, ramp_s: float = 0.0) -> ScenarioBuilder:
        return self._ramp("steering_deg", t_s, deg, ramp_s)

    def lever(self, t_s: float, position: str) -> ScenarioBuilder:
        """Selector lever to one of P R N D S M."""
        self._lever.append([float(t_s), str(position)])
        return self

    def tip(self, t_s: float, direction: str) -> ScenarioBuilder:
        """A momentary tip ``"up"`` or ``"down"`` (held 0.1 s)."""
        self._tips.append([float(t_s), direction])
        return self

    def fault(self, message: str | None, kind: str, start_s: float, end_s: float | None = None,
              **params: Any) -> ScenarioBuilder:
        """A fault injected at the bus boundary (kinds and parameters: ``hil.rig.faults``)."""
        entry: dict[str, Any] = {"kind": kind, "start_s": float(start_s)}
        if message is not None:
            entry["message"] = message
        if end_s is not None:
            entry["end_s"] = float(end_s)
        entry.update(params)
        self._faults.append(entry)
        return self

    def end_when_stopped_after(self, t_s: float) -> ScenarioBuilder:
        self._end_stopped = float(t_s)
        return self

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "description": self.description, "duration_s": self.duration_s,
                             "ambient_c": self.ambient_c}
        d.update({k: [list(p) for p in v] for k, v in self._prof.items()})
        d["lever"] = [list(p) for p in sorted(self._lever, key=lambda p: p[0])]
        if self._tips:
            d["tips"] = [list(p) for p in sorted(self._tips, key=lambda p: p[0])]
        if self._end_stopped is not None:
            d["end_when_stopped_after_s"] = self._end_stopped
        if self._faults:
            d["faults"] = [dict(f) for f in self._faults]
        return d

    def build(self):
        """The :class:`hil.rig.scenario.Scenario` (checked as a scenario file is)."""
        from hil.rig.scenario import scenario_from_dict
        return scenario_from_dict(self.as_dict(), f"<ScenarioBuilder {self.name}>")

    def to_toml(self) -> str:
        """The scenario as a file ``dct-hil run`` takes (written next to a failing test's trace)."""
        def val(v: Any) -> str:
            if isinstance(v, str):
                return json.dumps(v)
            if isinstance(v, bool):
                return "true" if v else "false"
            if isinstance(v, float) and math.isinf(v):
                return "inf"
            if isinstance(v, (list, tuple)):
                return "[" + ", ".join(val(x) for x in v) + "]"
            return repr(v)
        d = self.as_dict()
        faults = d.pop("faults", [])
        lines = [f"{k} = {val(v)}" for k, v in d.items()]
        for f in faults:
            lines += ["", "[[faults]]"] + [f"{k} = {val(v)}" for k, v in f.items()]
        return "\n".join(lines) + "\n"
