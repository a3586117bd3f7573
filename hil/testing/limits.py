"""Limits on a drive's shifts, launches and preselections (:class:`ShiftLimits`,
:class:`LaunchLimits`, :class:`PreselectionLimits`), the one-line description of each record a
failure names, and :class:`HilAssertion`. Re-exported by :mod:`hil.testing.drives`; the pytest plugin
reads them from ``--hil-limits``."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Iterable

from hil.testing.metrics import gear_label

__all__ = ["HilAssertion", "ShiftLimits", "LaunchLimits", "PreselectionLimits", "describe_shift",
           "describe_launch", "describe_preselection"]


class HilAssertion(AssertionError):
    """An expectation on a drive that did not hold."""


def _over_maxima(record: dict[str, Any], checks) -> list[str]:
    """``word value unit > max limit unit`` for each (key, limit, unit, word) the record exceeds
    (a limit or a value of None: not checked)."""
    out = []
    for key, lim, unit, word in checks:
        v = record.get(key)
        if lim is not None and v is not None and v > lim:
            out.append(f"{word} {v:g} {unit} > max {lim:g} {unit}")
    return out


@dataclass(frozen=True)
class ShiftLimits:
    """Shift-quality limits; None leaves a figure unchecked. ``kinds`` restricts the check to some
    shift kinds (``power_on_upshift``, ``power_off_downshift``, ...; None: every shift)."""

    max_duration_s: float | None = None
    max_jerk_m_s3: float | None = None
    max_jerk_lp_m_s3: float | None = None          # the low-passed jerk (hil.testing.metrics: a stable figure)
    max_friction_energy_j: float | None = None
    min_accel_m_s2: float | None = None
    no_negative_offgoing_torque: bool = False
    kinds: tuple[str, ...] | None = None

    def violations(self, shift: dict[str, Any]) -> list[str]:
        if self.kinds is not None and shift["kind"] not in self.kinds:
            return []
        if shift["kind"] == "incomplete":
            return ["did not complete"]
        if shift["kind"] == "interrupted":      # given up by the TCM (lever to N, a new target): no figures
            return []
        out = _over_maxima(shift, (("duration_s", self.max_duration_s, "s", "duration"),
                                   ("max_abs_jerk_m_s3", self.max_jerk_m_s3, "m/s^3", "jerk"),
                                   ("max_abs_jerk_lp_m_s3", self.max_jerk_lp_m_s3, "m/s^3", "low-passed jerk"),
                                   ("friction_energy_j", self.max_friction_energy_j, "J", "friction energy")))
        v = shift.get("min_accel_m_s2")
        if self.min_accel_m_s2 is not None and v is not None and v < self.min_accel_m_s2:
            out.append(f"minimum acceleration {v:g} m/s^2 < {self.min_accel_m_s2:g} m/s^2")
        if self.no_negative_offgoing_torque and shift.get("negative_offgoing_torque"):
            out.append("negative off-going clutch torque (the off-going clutch dragged against the engine)")
        return out


@dataclass(frozen=True)
class LaunchLimits:
    """Launch-quality limits (the launches of ``hil.testing.metrics.launch_events``); None leaves a figure
    unchecked. A launch that never locks violates any limits. ``max_v_start_kmh`` checks only
    launches that start at or below that speed (None: every launch, a rolling re-engagement the
    TCM runs as a launch included)."""

    max_duration_s: float | None = None
    max_lock_jerk_m_s3: float | None = None
    max_jerk_m_s3: float | None = None
    max_jerk_lp_m_s3: float | None = None          # the low-passed jerk, start to 0.3 s after the lock
    max_friction_energy_j: float | None = None
    max_engagement_force_n: float | None = None
    max_rollback_kmh: float | None = None
    min_engine_rpm: float | None = None
    max_v_start_kmh: float | None = None

    def applies(self, launch: dict[str, Any]) -> bool:
        return self.max_v_start_kmh is None or abs(launch["v_start_kmh"]) <= self.max_v_start_kmh

    def violations(self, launch: dict[str, Any]) -> list[str]:
        if not self.applies(launch):
            return []
        if launch.get("interrupted_at_s") is not None:      # given up for another gear: no figures
            return []
        out = ["the launch clutch never locked"] if launch["duration_s"] is None else []
        out += _over_maxima(launch, (("duration_s", self.max_duration_s, "s", "duration"),
                                     ("lock_jerk_m_s3", self.max_lock_jerk_m_s3, "m/s^3", "lock jerk"),
                                     ("max_abs_jerk_m_s3", self.max_jerk_m_s3, "m/s^3", "jerk"),
                                     ("max_abs_jerk_lp_m_s3", self.max_jerk_lp_m_s3, "m/s^3", "low-passed jerk"),
                                     ("friction_energy_j", self.max_friction_energy_j, "J", "friction energy"),
                                     ("engagement_force_n", self.max_engagement_force_n, "N", "engagement force"),
                                     ("rollback_kmh", self.max_rollback_kmh, "km/h", "roll-back")))
        v = launch.get("engine_rpm_min")
        if self.min_engine_rpm is not None and v is not None and v < self.min_engine_rpm:
            out.append(f"engine speed down to {v:g} rpm < min {self.min_engine_rpm:g} rpm")
        return out


@dataclass(frozen=True)
class PreselectionLimits:
    """Preselection limits (the synchronizer changes of ``hil.testing.metrics.preselection_events``: its
    cone torque is felt at the wheels); None leaves a figure unchecked. ``between_shifts_only``:
    check only the changes outside every shift's window (those inside count in the shift's jerk,
    which ShiftLimits checks).

    A change still synchronizing when the drive ended (``open_s``: how long it had run) violates
    the limits once it has run longer than ``max_duration_s`` or, without one, than
    ``UNENDED_MAX_S``: a synchronizer that never reports its gear. One the drive's end merely cut
    short is not judged."""

    #: without a duration limit, a change still open after this long at the drive's end is stuck:
    #: the plant's slowest change at the TCM's gentle preselection force (1st at 55 km/h) takes well
    #: under it, and a change slower than this would hold up the next shift by a second.
    UNENDED_MAX_S: ClassVar[float] = 1.0

    max_jerk_m_s3: float | None = None
    max_duration_s: float | None = None
    between_shifts_only: bool = False

    def applies(self, e: dict[str, Any]) -> bool:
        return not (self.between_shifts_only and e["in_shift"])

    def violations(self, e: dict[str, Any]) -> list[str]:
        if not self.applies(e):
            return []
        out = []
        if e["duration_s"] is None:
            ran_s = e.get("open_s")          # None: a summary without open_s, nothing to judge by
            bound = self.UNENDED_MAX_S if self.max_duration_s is None else self.max_duration_s
            if ran_s is None:
                out.append("the synchronizer never reported the gear")
            elif ran_s > bound:
                out.append(f"the synchronizer had not reported the gear {ran_s:g} s after the change "
                           f"began (> {bound:g} s), at the drive's end")
        return out + _over_maxima(e, (("max_abs_jerk_m_s3", self.max_jerk_m_s3, "m/s^3", "jerk"),
                                      ("duration_s", self.max_duration_s, "s", "duration")))


def describe_preselection(e: dict[str, Any]) -> str:
    open_s = e.get("open_s")
    unended = "never ended" if open_s is None else f"still synchronizing {open_s:.3f} s later, at the drive's end"
    fig = [f"{e['duration_s']:.3f} s" if e["duration_s"] is not None else unended,
           f"jerk {e['max_abs_jerk_m_s3']:.1f} m/s^3", f"{e['v_start_kmh']:.1f} km/h",
           "within a shift" if e["in_shift"] else "between shifts"]
    return (f"preselection {gear_label(e['from_gear'])}->{gear_label(e['to_gear'])} on P{e['shaft']} at "
            f"{e['t_start_s']:.2f} s ({', '.join(fig)})")


def describe_launch(lc: dict[str, Any]) -> str:
    fig = []
    for key, fmt in (("duration_s", "{:.3f} s"), ("lock_jerk_m_s3", "lock jerk {:.1f} m/s^3"),
                     ("max_abs_jerk_m_s3", "jerk {:.1f} m/s^3"), ("friction_energy_j", "{:.0f} J"),
                     ("engagement_force_n", "{:.0f} N"), ("rollback_kmh", "roll-back {:.2f} km/h"),
                     ("engine_rpm_min", "engine min {:.0f} rpm")):
        if lc.get(key) is not None:
            fig.append(fmt.format(lc[key]))
    if lc.get("interrupted_at_s") is not None:
        fig.insert(0, f"given up for another gear at {lc['interrupted_at_s']:.2f} s")
    elif lc.get("duration_s") is None:
        fig.insert(0, "never locked")
    return (f"launch in {gear_label(lc['gear'])} at {lc['t_start_s']:.2f} s from "
            f"{lc['v_start_kmh']:.1f} km/h ({', '.join(fig)})")


def _check_limits(records: Iterable[dict[str, Any]], limits, describe: Callable[[dict[str, Any]], str],
                  what: str) -> None:
    """HilAssertion naming every record outside ``limits`` (its ``violations``), if any is."""
    bad = [f"{describe(r)}: {'; '.join(v)}" for r in records if (v := limits.violations(r))]
    if bad:
        raise HilAssertion(f"{len(bad)} {what}:\n  " + "\n  ".join(bad))


def describe_shift(s: dict[str, Any]) -> str:
    fig = []
    for key, fmt in (("duration_s", "{:.3f} s"), ("max_abs_jerk_m_s3", "jerk {:.1f} m/s^3"),
                     ("friction_energy_j", "{:.0f} J"), ("min_accel_m_s2", "a_min {:.2f} m/s^2")):
        if s.get(key) is not None:
            fig.append(fmt.format(s[key]))
    if s.get("interrupted_at_s") is not None:
        fig.append(f"given up at {s['interrupted_at_s']:.2f} s")
    return f"shift {s['from_gear']}-{s['to_gear']} at {s['t_start_s']:.2f} s ({s['kind']}: {', '.join(fig)})"
