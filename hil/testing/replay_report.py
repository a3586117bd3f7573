"""What replay-tcm judges with and reports: the tolerances (:class:`Tolerances`, and the looser
defaults of an external TCM in real time), the shifts compared (:class:`ShiftEvent`), the report
(:class:`ReplayReport`, its text in :func:`format_report`), and the error for unusable input.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

#: default tolerance of a scaled signal: this fraction of its DBC range (enums and counts: exact)
DEFAULT_REL_TOL = 0.01


class ReplayTcmError(Exception):
    """A log or option replay-tcm cannot use; the message names the file or the option."""


@dataclass
class Tolerances:
    #: signal -> largest absolute difference (DBC units) that is not a divergence
    signal_abs: dict[str, float] = field(default_factory=dict)
    #: a recorded frame matches any replayed frame within this time of it
    time_tol_s: float = 0.0
    #: largest start-time and duration difference of a matched shift
    shift_tol_s: float = 0.05
    #: signals are compared from this time (log seconds from the first frame) on
    skip_s: float = 0.0
    #: a signal fails only when more of its frames than this diverge (the first divergence is
    #: reported either way)
    max_frames: int = 0
    #: default tolerance of a signal with a scale: this fraction of its DBC range
    rel_tol: float = DEFAULT_REL_TOL


@dataclass
class ShiftEvent:
    from_gear: int
    to_gear: int
    t_start_s: float
    duration_s: float | None       # None: did not end in the log


@dataclass
class ReplayReport:
    path: str
    tcm: str
    frames_fed: int
    recorded_tcm_frames: int
    replayed_tcm_frames: int
    identical_frames: int | None
    first_divergence: dict[str, Any] | None
    divergences: list[dict[str, Any]]
    recorded_shifts: list[ShiftEvent]
    replayed_shifts: list[ShiftEvent]
    shift_matches: list[dict[str, Any]]
    failures: list[str]
    tolerances: Tolerances
    wall_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    #: how late the latest plant-side frame went out in a real-time replay [ms] (None in lockstep):
    #: beyond the receivers' timeouts (30 ms) the TCM under test saw a gap that is the machine's
    replay_late_max_ms: float | None = None
    #: a real-time replay's TCM silences (its frames stopped for more than 2.5 cycles), each with
    #: ``t_s``, ``gap_ms``, ``messages`` and ``cause`` (``player late`` or ``tcm``); None in lockstep
    tcm_silences: list[dict[str, Any]] | None = None

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["passed"] = self.passed
        return d


def external_tolerances() -> Tolerances:
    """Defaults for an external TCM in real time. Its control cycle is not in phase with the
    recording's, so now and then it acts on a frame one cycle older or newer than the recorded TCM
    did; its integrators (launch and slip control) then drift a few per cent from the recording
    while the TCM behaves the same (our own TCM run as the external one stays within these: forces
    within 5 % of their range, states within 50 ms). Its 1.5 s lead-in also starts it warm."""
    return Tolerances(time_tol_s=0.05, skip_s=0.1, max_frames=5, rel_tol=0.05)


def format_report(r: ReplayReport) -> str:
    lines = [f"replay-tcm {r.path}: TCM {r.tcm}",
             f"fed {r.frames_fed} plant-side frames; TCM frames: recorded {r.recorded_tcm_frames}, "
             f"replayed {r.replayed_tcm_frames}" + (f", byte-identical {r.identical_frames}" if r.identical_frames is not None else "")
             + f" ({r.wall_s:.2f} s)",
             f"tolerances: time {r.tolerances.time_tol_s * 1e3:.0f} ms, shifts {r.tolerances.shift_tol_s * 1e3:.0f} ms, "
             + (f"signals from t={r.tolerances.skip_s:g} s, " if r.tolerances.skip_s else "")
             + (f"up to {r.tolerances.max_frames} diverging frames per signal, " if r.tolerances.max_frames else "") +
             f"signals {r.tolerances.rel_tol:.0%} of DBC range unless set (enums exact)"]
    if r.first_divergence:
        e = r.first_divergence
        within = " (within --max-frames)" if e["frames"] <= r.tolerances.max_frames else ""
        lines.append(f"first divergence: t={e['t_s']:.3f} s {e['message']}.{e['signal']}: recorded {e['recorded']:g}, "
                     f"replayed {e['replayed']} {e['unit']}".rstrip() + f", {e['frames']} frames{within}")
    else:
        lines.append("first divergence: none")
    if r.shift_matches or r.replayed_shifts:
        lines.append(f"{'shift':>6} {'rec_start_s':>11} {'rep_start_s':>11} {'d_start_ms':>10} {'rec_dur_s':>9} "
                     f"{'rep_dur_s':>9} {'d_dur_ms':>8}  ok")

        def f(v, fmt, scale=1.0):
            return "-" if v is None else format(v * scale, fmt)
        for m in r.shift_matches:
            lines.append(f"{m['pair']:>6} {f(m['recorded_start_s'], '11.3f')} {f(m['replayed_start_s'], '11.3f')} "
                         f"{f(m['start_diff_s'], '10.0f', 1e3)} {f(m['recorded_duration_s'], '9.3f')} "
                         f"{f(m['replayed_duration_s'], '9.3f')} {f(m['duration_diff_s'], '8.0f', 1e3)}  "
                         f"{'yes' if m['ok'] else 'NO'}")
    for n in r.notes:
        lines.append(f"note: {n}")
    for fl in r.failures[:20]:
        lines.append(f"FAIL: {fl}")
    if len(r.failures) > 20:
        lines.append(f"FAIL: ... {len(r.failures) - 20} more")
    lines.append("PASS" if r.passed else f"FAIL ({len(r.failures)} findings)")
    return "\n".join(lines)
