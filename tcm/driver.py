"""Driver intent: lever -> drive mode with refusals, tip shifts with engine-speed limits.

:class:`DriverIntent` owns :class:`DriverState`. ``update(inp, v_forward)`` once per cycle gives
the drive mode the TCM takes for the lever and a tip's step (+1, -1, 0); ``tip`` turns a tip into
a pending manual target gear (``manual_target``), which the shift control takes
(``take_manual_target``) when it starts the shift. The mode in force is taken at the cycle's end
(``take_mode``): the phase of this cycle still runs in the mode of the last. A refused request is
kept as a RefuseReason, shown for a while on TCM_Status, instead of being dropped silently. The
rules themselves are the pure functions below.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from dbc.enums import DriveMode, Lever, RefuseReason

from .calibration import Calibration
from .inputs import TcmInputs
from .laws import RAD_S_PER_RPM
from .schedule import shaft_of

if TYPE_CHECKING:
    from .signals import SignalValidation

LEVER_MODE = {Lever.P: DriveMode.P, Lever.R: DriveMode.R, Lever.N: DriveMode.N, Lever.D: DriveMode.D,
              Lever.S: DriveMode.S, Lever.M: DriveMode.M}
FORWARD = (DriveMode.D, DriveMode.S, DriveMode.M)
DRIVING = (*FORWARD, DriveMode.R)


@dataclass
class DriverState:
    mode: DriveMode = DriveMode.P
    tip_up_prev: bool = False
    tip_down_prev: bool = False
    manual_until_s: float = -1.0       # D/S: temporary manual after a tip, until this time
    refused: RefuseReason = RefuseReason.NONE
    refused_shown_until_s: float = -1.0
    lever_valid_t_s: float = -1e9      # when GSM_Lever was last valid
    manual_target: int = 0             # gear a tip asked for (0: none pending)


def lever_mode(lever: Lever, current: DriveMode, v_forward_m_s: float,
               cal: Calibration) -> tuple[DriveMode, RefuseReason]:
    """Mode the TCM takes for a lever position; refused requests keep the car in N."""
    wanted = LEVER_MODE.get(lever, DriveMode.N)
    if wanted == DriveMode.R and v_forward_m_s * 3.6 > cal.driver.reverse_max_kmh:
        return DriveMode.N, RefuseReason.SPEED_TOO_HIGH_FOR_REVERSE
    if wanted in FORWARD and -v_forward_m_s * 3.6 > cal.driver.reverse_max_kmh:
        return DriveMode.N, RefuseReason.SPEED_TOO_HIGH_FOR_REVERSE   # rolling back fast: no D either
    if wanted == DriveMode.P and abs(v_forward_m_s) * 3.6 > cal.driver.park_max_kmh:
        return DriveMode.N, RefuseReason.SPEED_TOO_HIGH_FOR_PARK
    return wanted, RefuseReason.NONE


def tip_edges(ds: DriverState, tip_up: bool, tip_down: bool) -> int:
    """+1 on a tip-up press, -1 on a tip-down press (rising edges), 0 otherwise."""
    step = 0
    if tip_up and not ds.tip_up_prev:
        step = 1
    elif tip_down and not ds.tip_down_prev:
        step = -1
    ds.tip_up_prev, ds.tip_down_prev = tip_up, tip_down
    return step


def engine_speed_in_gear_rad_s(omega_engine_rad_s: float, gear: int, new_gear: int, cal: Calibration) -> float:
    r = cal.gearbox.overall_ratio
    return omega_engine_rad_s * r[new_gear - 1] / r[gear - 1]


def tip_target(gear: int, step: int, omega_engine_rad_s: float, cal: Calibration) -> tuple[int, RefuseReason]:
    """Gear a tip asks for, or the reason it is refused (no over-rev, no lugging)."""
    new = gear + step
    if not 1 <= new <= 6:
        return gear, RefuseReason.NONE
    w_new = engine_speed_in_gear_rad_s(omega_engine_rad_s, gear, new, cal)
    if step < 0 and w_new > cal.driver.tip_overrev_rpm * RAD_S_PER_RPM:
        return gear, RefuseReason.OVER_REV
    if step > 0 and w_new < cal.driver.tip_lug_rpm * RAD_S_PER_RPM:
        return gear, RefuseReason.LUG
    return new, RefuseReason.NONE


def forced_manual_gear(gear: int, omega_engine_rad_s: float, cal: Calibration) -> int:
    """In manual the TCM still protects the engine: up at the limiter, down when lugging."""
    rpm = omega_engine_rad_s / RAD_S_PER_RPM
    if gear < 6 and rpm > cal.driver.manual_force_up_rpm:
        return gear + 1
    if gear > 1 and rpm < cal.driver.manual_force_down_rpm:
        return gear - 1
    return gear


class DriverIntent:
    """Lever, mode, tips and refusals."""

    def __init__(self, cal: Calibration, signals: SignalValidation):
        self.cal = cal
        self.signals = signals               # read only: the guard's shaft speeds for a tip
        self.s = DriverState()

    def update(self, inp: TcmInputs, v_fwd_m_s: float) -> tuple[DriveMode, int]:
        """The mode the TCM takes for the lever (a refused one is N, its reason shown) and a tip's
        step this cycle, at ``v_fwd_m_s`` (signed: forward > 0)."""
        lever = inp.lever if self._lever_held(inp, v_fwd_m_s) else Lever.N
        mode, refused = lever_mode(lever, self.s.mode, v_fwd_m_s, self.cal)
        self.refuse(refused, inp.t_s)
        return mode, tip_edges(self.s, inp.tip_up, inp.tip_down)

    def _lever_held(self, inp: TcmInputs, v_fwd_m_s: float) -> bool:
        """Whether the lever position the TCM acts on is the last valid one (``inp.lever``), else N.
        A lost GSM_Lever keeps it for driver.lever_hold_s (a short gap must not throw the car into
        neutral); past that a drive mode is kept while the car moves faster than
        driver.lever_lost_rest_kmh (losing the drive at speed, with no way for the driver to select
        it again, is the greater hazard), N once it is at rest (no creep nobody can cancel).
        TCM_Status.FaultLever reports the loss throughout."""
        s, cal = self.s, self.cal
        if inp.lever_valid:
            s.lever_valid_t_s = inp.t_s
            return True
        if inp.t_s - s.lever_valid_t_s <= cal.driver.lever_hold_s:
            return True
        return s.mode in DRIVING and abs(v_fwd_m_s) * 3.6 > cal.driver.lever_lost_rest_kmh

    def refuse(self, reason: RefuseReason, t_s: float) -> None:
        """Show ``reason`` for 0.5 s (NONE: let a shown one expire)."""
        d = self.s
        if reason is not RefuseReason.NONE:
            d.refused = reason
            d.refused_shown_until_s = t_s + 0.5
        elif t_s > d.refused_shown_until_s:
            d.refused = RefuseReason.NONE

    def tip(self, inp: TcmInputs, mode: DriveMode, step: int, gear: int) -> None:
        """A tip of ``step`` in ``gear`` (1..6): the next manual target from the one pending (or
        ``gear``), refused if it would over-rev or lug. In D or S it begins a temporary manual."""
        s, cal = self.s, self.cal
        if mode != DriveMode.M:
            s.manual_until_s = inp.t_s + cal.driver.manual_timeout_s
        base = s.manual_target or gear
        # engine speed in the base gear from the shaft the current gear turns (not the engine, which
        # may be slipping): what the engine will run at after the shift
        w_base = max(inp.omega_in(shaft_of(gear)) * cal.gearbox.overall_ratio[base - 1] / cal.gearbox.overall_ratio[gear - 1],
                     self.signals.guard_shaft_speed(base))
        target, reason = tip_target(base, step, w_base, cal)
        self.refuse(reason, inp.t_s)
        if reason is RefuseReason.NONE and target != gear:
            s.manual_target = target

    def manual(self, inp: TcmInputs) -> bool:
        """Gears by the driver's tips: M, or D/S within the temporary manual after a tip."""
        return self.s.mode == DriveMode.M or inp.t_s < self.s.manual_until_s

    def take_manual_target(self) -> None:
        """The shift to the pending manual target has begun."""
        self.s.manual_target = 0

    def take_mode(self, mode: DriveMode) -> None:
        """``mode`` is the one in force from the next cycle on."""
        self.s.mode = mode
