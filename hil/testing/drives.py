"""TCM tests in code: a scenario builder, a rig, and assertions on what happened on the bus.

The pytest plugin (:mod:`hil.testing.plugin`) hands these out as fixtures; they work without
pytest too::

    from hil.testing import Rig, ScenarioBuilder, ShiftLimits

    drive = Rig().run(ScenarioBuilder("launch", duration_s=12).pedal(0.5, 80, ramp_s=0.5))
    s12 = drive.expect_shift(1, 2, within_s=6)
    drive.check_shift_quality(ShiftLimits(max_duration_s=0.8, no_negative_offgoing_torque=True))
    drive.expect_always(lambda s: s["engine_rpm"] > 700, what="no stall")

    with Rig().live(ScenarioBuilder("kickdown")) as live:     # wait on the bus, then act
        live.pedal(30, ramp_s=0.3)
        live.run_until(lambda s: s["CurrentGear"] == 4, timeout_s=40, what="4th gear")
        live.pedal(95, ramp_s=0.1)
        live.run_for(3.0)
    live.drive.expect_shift(4, 3, after_s=live.drive.t[-1] - 3.0, within_s=0.4)

A :class:`Drive` (:mod:`hil.testing.drive_result`) holds the trace (plant truth and the TCM_Status
the rig heard, 10 ms rows, see ``hil.rig.runner.TRACE_COLUMNS``), the CAN log, the shift and
launch metrics of ``hil.testing.metrics`` and the injected fault events. Signals are looked up by
trace column (``engine_rpm``, ``v_kmh``, ``gear``, ...) or by DBC signal name (``EngineSpeed``,
``ClutchForceC1Setpoint``, ...: decoded from the CAN log, sampled on the trace's time grid, last
value held).

Every failed expectation raises :class:`HilAssertion` (an ``AssertionError``) whose message names
the shift or signal, the times and the figures, and what was seen instead.
"""
from __future__ import annotations

import math
import shlex
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from hil.rig.builder import ScenarioBuilder
from hil.testing.drive_result import Drive, Signals, _names_in, _unknown_signal
from hil.testing.limits import (HilAssertion, LaunchLimits, PreselectionLimits, ShiftLimits, describe_launch,
                                describe_preselection, describe_shift)

# the rig and its live drives are here; a finished drive and its expectations in .drive_result,
# the limits in .limits
__all__ = ["HilAssertion", "ScenarioBuilder", "ShiftLimits", "LaunchLimits", "PreselectionLimits", "Drive",
           "LiveDrive", "Rig", "Signals", "describe_shift", "describe_launch", "describe_preselection"]


# --------------------------------------------------------------------------
# live drives: wait on the bus, then act
# --------------------------------------------------------------------------

class _LiveSignals:
    """The newest values: trace columns of the last tick, DBC signals of the last frame heard."""

    def __init__(self, live: LiveDrive) -> None:
        self._live = live

    def __getitem__(self, name: str) -> float:
        return self._live.value(name)


class LiveDrive:
    """A lockstep drive run tick by tick: wait until something happens on the bus, then change
    what the driver does (``with rig.live(scenario) as live: ...``). The changes start at the
    current time and ramp like the builder's; the finished drive is :attr:`drive` (a
    :class:`Drive` with every expectation), also when the block ends early or by an exception."""

    def __init__(self, rig: Rig, builder: ScenarioBuilder, params, cal, max_s: float,
                 overrides: Sequence[str] = ()) -> None:
        from hil.rig.runner import COLUMN_INDEX, LockstepSession
        self._overrides = list(overrides)
        self._columns = COLUMN_INDEX
        self._rig = rig
        self.builder = builder
        self._scn = builder.build()
        self._session = LockstepSession(self._scn, params, cal, driver=self._driver)
        self._session.n_ticks = int(round(max_s / 0.01))
        self._params = self._session.params
        self.drive: Drive | None = None
        self.s = _LiveSignals(self)
        self._dbc: dict[str, Any] | None = None

    def _driver(self, t: float):
        return self._scn(t)

    @property
    def t_s(self) -> float:
        return max(0.0, self._session.t_s)

    # ---- the bus now
    def value(self, name: str) -> float:
        """A trace column of the last tick, or a DBC signal of the last frame heard (NaN before)."""
        rows = self._session.rows
        i = self._columns.get(name)
        if i is not None:
            return float(rows[-1][i]) if rows else math.nan
        if self._dbc is None:
            from dbc import load_database
            db = load_database()
            self._dbc = {sig.name: msg for msg in db.messages for sig in msg.signals}
        msg = self._dbc.get(name)
        if msg is None:
            raise _unknown_signal(name, list(self._columns) + list(self._dbc))
        frame = self._session.last_frames.get(msg.frame_id)
        if frame is None:
            return math.nan
        return float(msg.decode(frame.data, decode_choices=False)[name])

    # ---- time
    def run_for(self, seconds: float) -> float:
        """Drive on for ``seconds``; the time reached."""
        end = self.t_s + seconds
        while self._session.t_s < end - 1e-9 and self._session.step():
            pass
        return self.t_s

    def run_until(self, pred: Callable[[_LiveSignals], Any], timeout_s: float, what: str = "",
                  show: Sequence[str] = ()) -> float:
        """Drive on until ``pred`` holds on a tick (checked every 10 ms); its time. Fails with the
        values at the deadline when it does not hold within ``timeout_s``."""
        end = self.t_s + timeout_s
        start = self.t_s
        while True:
            if self._session.rows:
                with np.errstate(invalid="ignore"):
                    if bool(pred(self.s)):
                        return self.t_s
            if self._session.t_s >= end - 1e-9 or not self._session.step():
                break
        names = list(show) or _names_in(pred)
        vals = ", ".join(f"{n}={self.value(n):g}" for n in names if self._known(n))
        raise HilAssertion(f"waited from {start:.2f} s for {what or 'the condition'}: not within {timeout_s:g} s"
                           + (f"; at {self.t_s:.2f} s: {vals}" if vals else ""))

    def _known(self, name: str) -> bool:
        try:
            self.value(name)
        except KeyError:
            return False
        return True

    # ---- the driver, from now on
    def _change(self, fn: str, *args: Any, **kw: Any) -> LiveDrive:
        getattr(self.builder, fn)(round(self.t_s + 0.01, 9) if self._session.rows else 0.0, *args, **kw)
        self._scn = self.builder.build()
        return self

    def pedal(self, pct: float, ramp_s: float = 0.0) -> LiveDrive:
        return self._change("pedal", pct, ramp_s=ramp_s)

    def brake(self, pct: float, ramp_s: float = 0.0) -> LiveDrive:
        return self._change("brake", pct, ramp_s=ramp_s)

    def grade(self, rad: float, ramp_s: float = 0.0) -> LiveDrive:
        return self._change("grade", rad, ramp_s=ramp_s)

    def steering(self, deg: float, ramp_s: float = 0.0) -> LiveDrive:
        return self._change("steering", deg, ramp_s=ramp_s)

    def lever(self, position: str) -> LiveDrive:
        return self._change("lever", position)

    def tip(self, direction: str) -> LiveDrive:
        return self._change("tip", direction)

    # ---- the end
    def finish(self) -> Drive:
        """End the drive now: the :class:`Drive` of what ran (also set by leaving the ``with``)."""
        if self.drive is None:
            from hil.testing.summary import run_summary
            self._session.close()
            self.builder.duration_s = max(self.t_s, 0.01)
            result = self._session.result()
            result.scenario = self.builder.build()
            summary = run_summary(result, self._params)
            self.drive = Drive(result.scenario, self.builder, result, summary, self._rig.mode + ", live",
                               self._overrides)
            self._rig.drives.append(self.drive)
        return self.drive

    def __enter__(self) -> LiveDrive:
        return self

    def __exit__(self, *exc) -> None:
        self.finish()


# --------------------------------------------------------------------------
# the rig
# --------------------------------------------------------------------------

@dataclass
class Rig:
    """The plant and a TCM: ours in lockstep (default), or a TCM process on a bus in virtual or
    real time.

    ``tcm_command``: an external TCM (argv string or list), started for each drive on ``interface``
    / ``channel`` (a bus that crosses processes), in virtual time unless ``realtime``;
    ``virtual_time``: ours as a process in virtual time; ``realtime``: ours (or the external TCM)
    in real time. ``params`` / ``calibration``: overrides (``{"vehicle.mass_kg": "1600"}``)."""

    tcm_command: str | Sequence[str] | None = None
    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    realtime: bool = False
    virtual_time: bool = False
    allow_network: bool = False
    params: dict[str, str] = field(default_factory=dict)
    calibration: dict[str, str] = field(default_factory=dict)
    drives: list[Drive] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.realtime and self.virtual_time:
            raise ValueError("a rig runs in real time or in virtual time, not both")

    @property
    def in_virtual_time(self) -> bool:
        """A TCM process in virtual time: asked for, or an external TCM not asked to run in real time."""
        return self.virtual_time or (bool(self.tcm_command) and not self.realtime)

    @property
    def mode(self) -> str:
        where = f"on {self.interface or 'the configured interface'}" + (f" {self.channel}" if self.channel else "")
        clock = "virtual time" if self.in_virtual_time else "real time"
        if self.tcm_command:
            cmd = self.tcm_command if isinstance(self.tcm_command, str) else shlex.join(self.tcm_command)
            return f"{clock}, external TCM {cmd!r} {where}"
        if self.virtual_time:
            return f"virtual time, our TCM as a process {where}"
        if self.realtime:
            return f"real time, our TCM on {self.interface or 'virtual'}"
        return "lockstep, our TCM"

    def live(self, scenario: ScenarioBuilder | None = None, max_s: float = 600.0, **calibration: str) -> LiveDrive:
        """A live drive (see :class:`LiveDrive`) from ``scenario``'s start (lever, grade, faults);
        ours in lockstep only: an external TCM runs in real time, give it the whole drive with
        :meth:`run`. ``max_s``: the drive ends there whatever the waits say."""
        if self.tcm_command or self.realtime or self.virtual_time:
            raise ValueError("live drives step the TCM with the plant (lockstep, our TCM); a TCM process "
                             "gets the whole drive as a scenario: rig.run(scenario)")
        builder = scenario or ScenarioBuilder("live")
        params, cal, sets = self._setup(calibration)
        builder.duration_s = max_s
        return LiveDrive(self, builder, params, cal, max_s, sets)

    def _setup(self, calibration: dict[str, str], plant: Mapping[str, Any] | None = None):
        """Plant parameters and TCM calibration of one drive: the rig's overrides, then the drive's
        (``plant``: parameter names as in plant/params.toml; ``shift__torque_phase_s`` for
        ``shift.torque_phase_s``)."""
        from plant.params import load_params
        from tcm.calibration import load_calibration
        cal_over = dict(self.calibration)
        cal_over.update({k.replace("__", "."): str(v) for k, v in calibration.items()})
        if cal_over and self.tcm_command:
            raise ValueError("calibration overrides change our TCM; an external TCM has its own calibration")
        params = dict(self.params)
        params.update({k: str(v) for k, v in (plant or {}).items()})
        sets = [f"plant.{k}={v}" for k, v in params.items()] + [f"tcm.{k}={v}" for k, v in cal_over.items()]
        return load_params().with_overrides(params), load_calibration(cal_over), sets

    def run(self, scenario, plant: Mapping[str, Any] | None = None, **calibration: str) -> Drive:
        """Drive ``scenario`` (a :class:`ScenarioBuilder`, a ``Scenario``, a built-in name or a .toml
        path); ``plant``: plant parameter overrides for this drive (``{"clutch.mu_static": 0.48}``,
        on top of the rig's); other keyword arguments are calibration overrides of our TCM for this
        drive (``shift__torque_phase_s`` for ``shift.torque_phase_s``)."""
        from hil.testing.summary import run_summary
        from hil.rig.scenario import Scenario, load_scenario
        builder = scenario if isinstance(scenario, ScenarioBuilder) else None
        if builder is not None:
            scn = builder.build()
        elif isinstance(scenario, Scenario):
            scn = scenario
        else:
            scn = load_scenario(str(scenario))
        params, cal, sets = self._setup(calibration, plant)
        if self.in_virtual_time:
            from hil.rig.buses import bus_settings
            from hil.rig.vt_run import VtOptions, run_virtual_time
            cfg = bus_settings(self.interface, self.channel, self.bitrate, allow_network=self.allow_network)
            tcm = self.tcm_command if self.tcm_command else "process"
            result = run_virtual_time(scn, params, cfg, tcm=tcm, opts=VtOptions(),
                                      tcm_sets=[x for x in sets if x.startswith("tcm.")])
        elif self.tcm_command or self.realtime:
            from hil.rig.buses import bus_settings
            from hil.rig.realtime import RtOptions, run_realtime
            cfg = bus_settings(self.interface or ("virtual" if not self.tcm_command else None), self.channel,
                               self.bitrate, allow_network=self.allow_network)
            tcm = self.tcm_command if self.tcm_command else "auto"
            if isinstance(tcm, str) and tcm != "auto":
                tcm = shlex.split(tcm)
            result = run_realtime(scn, params, cal, cfg, tcm=tcm, opts=RtOptions.from_env())
        else:
            from hil.rig.runner import run_lockstep
            result = run_lockstep(scn, params, cal)
        summary = run_summary(result, params)
        if getattr(result, "realtime", None):
            summary["realtime"] = result.realtime
        if getattr(result, "virtual_time", None):
            summary["virtual_time"] = result.virtual_time
        drive = Drive(scn, builder, result, summary, self.mode, sets)
        self.drives.append(drive)
        return drive
