"""Signal validation: the raw inputs made fit for control, once per cycle, before anything acts.

:class:`SignalValidation` owns :class:`SignalState`. ``update(inp, dt, phase, gear, request)``
returns the validated inputs: the speed sensors checked against each other and the engine torque
against the driver demand (tcm.plausibility), every failed or lost value replaced by its
substitute (tcm.substitutes), the engine's and input shafts' filtered accelerations estimated over
the samples as they came, and a late frame's speeds brought forward to this cycle. It needs the
phase and gear (a clutch kept clamped ties the engine to its shaft), the adaptation's friction in
use (the clutch's capacity), and the torque request of the cycle before (what the engine was
asked for). The rest of the TCM reads its state (``plaus``, ``guard_out_rad_s``, the
accelerations) and asks it ``slip_known``, ``overrevs`` and the like; only it writes that state.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from dbc.enums import TorqueRequestMode

from . import laws, plausibility, substitutes
from .adaptation import FrictionAdaptation
from .calibration import Calibration
from .inputs import TcmInputs
from .schedule import shaft_of
from .state import Phase

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


@dataclass
class SignalState:
    plaus: plausibility.PlausibilityState = field(default_factory=plausibility.PlausibilityState)
    guard_out_rad_s: float = 0.0       # output speed for the over-speed guards (highest plausible)
    held_s: float = 0.0                # time the gear's clutch has held the engine torque without a break
    gear_locked: int | None = None     # the gear found surely locked this cycle
    request_free_s: float = 1e9        # time since the TCM last sent a torque request
    shaft_speed_prev: list[float] = field(default_factory=lambda: [0.0, 0.0])
    shaft_accel: list[float] = field(default_factory=lambda: [0.0, 0.0])
    engine_speed_prev: float = 0.0
    engine_accel: float = 0.0
    engine_sample_t_s: float | None = None      # receive time of the samples the derivatives last
    shaft_sample_t_s: float | None = None       #   used (a frame not renewed is no new sample)
    engine_new_at_s: float = 0.0                # the cycle that first used the sample in use
    shaft_new_at_s: float = 0.0


def _sample_time(rx_s: float | None, valid: bool, t_s: float) -> float:
    """When the speed sample in use was taken: its frame's receive time; a lost or substituted
    speed (or inputs without receive times) counts as sampled this cycle."""
    return rx_s if valid and rx_s is not None else t_s


def _sample_gap(t_sample_s: float, t_last_s: float | None, dt: float) -> float:
    """Time from the last sample to a new one (the cycle time for the first)."""
    return dt if t_last_s is None else max(t_sample_s - t_last_s, 1e-4)


def locked_torque_nm(inp: TcmInputs, gear: int, cal: Calibration) -> float:
    """The torque ``gear``'s clutch carries locked: the engine's, less what accelerates the
    engine with the car (J_e x the car's acceleration through the gear), the larger in magnitude
    of that and the engine's own. Braking hard in a low gear the engine side's inertia
    (roadload.input_inertia_kgm2: engine, driven plate, primary shaft) is most of it. The car's
    acceleration (ABS), not the shaft's: the driveline's shuffle after a shift is no load to clamp
    against."""
    t_e = inp.torque_engine_nm
    if not (1 <= gear <= 6 and inp.vehicle_valid):
        return abs(t_e)
    alpha = inp.accel_vehicle_m_s2 * cal.gearbox.overall_ratio[gear - 1] / cal.roadload.tyre_radius_m
    return max(abs(t_e), abs(t_e - cal.roadload.input_inertia_kgm2 * alpha))


class SignalValidation:
    """Plausibility, substitutes, sample ages, shaft-acceleration estimates."""

    def __init__(self, cal: Calibration, adaptation: FrictionAdaptation):
        self.cal = cal
        self.adaptation = adaptation         # read only: the friction in use
        self.s = SignalState()

    def update(self, inp: TcmInputs, dt: float, phase: Phase, gear: int,
               request: tuple[TorqueRequestMode, float]) -> TcmInputs:
        """The validated inputs of this cycle (``request``: the TCM's torque request of the cycle
        before)."""
        inp = self._plausibility(inp, dt, phase, gear, request)
        self._estimate_accel(inp, dt)
        return self._age_compensated(inp)

    # ---- what the rest of the TCM asks -------------------------------------------------------
    def clutch_holds(self, inp: TcmInputs, phase: Phase, gear: int) -> bool:
        """``gear``'s clutch, kept clamped in ``phase``, holds the engine torque with margin by
        its actual force (plausibility.clutch_holds): it cannot slip."""
        if phase not in (Phase.DRIVE, Phase.PRESELECT) or not 1 <= gear <= 7 or not inp.feedback_valid:
            return False
        force = inp.force(shaft_of(gear))
        return plausibility.clutch_holds(force, locked_torque_nm(inp, gear, self.cal), self.cal,
                                         self.adaptation.static_ratio(gear))

    def engine_speed_ok(self, inp: TcmInputs) -> bool:
        return inp.engine_valid and not self.s.plaus.failed("engine")

    def slip_known(self, inp: TcmInputs, gear: int) -> bool:
        """The slip of ``gear``'s clutch is known: the engine speed is measured and plausible, and
        the gear's input shaft is measured or follows from the output speed through the engaged
        gear (the ABS speed when the shaft-speed frame is lost). Then a launch can be controlled,
        in limp-home too."""
        if not self.engine_speed_ok(inp) or not 1 <= gear <= 7:
            return False
        h = shaft_of(gear)
        if inp.shafts_valid and not self.s.plaus.failed(f"input{h}"):
            return True
        return self.s.plaus.output_known and inp.feedback_valid and inp.sync(h) == gear

    def overrevs(self, gear: int) -> bool:
        """Over-rev guard: the engine would run above downshift_max_engine_rpm in ``gear``."""
        w = substitutes.engine_speed_in_gear_rad_s(self.s.guard_out_rad_s, gear, self.cal)
        return w > self.cal.gearbox.downshift_max_engine_rpm * RAD_S_PER_RPM

    def guard_shaft_speed(self, gear: int) -> float:
        """Input-shaft speed of ``gear`` from the guard's output speed (highest plausible)."""
        return substitutes.engine_speed_in_gear_rad_s(self.s.guard_out_rad_s, gear, self.cal)

    # ---- the cycle's steps ------------------------------------------------------------------
    def _locked_gear(self, inp: TcmInputs, phase: Phase, gear: int, dt: float) -> int | None:
        """The gear whose clutch is surely locked now: in a phase where the TCM keeps it clamped,
        its actual force has held the engine torque with margin for plausibility.lock_settle_s
        (the driven plate rings on its damper for a while after a lock), else None. Advances the
        hold timer."""
        s = self.s
        holds = self.clutch_holds(inp, phase, gear)
        if dt > 0.0:
            s.held_s = s.held_s + dt if holds else 0.0
        return gear if holds and s.held_s >= self.cal.plausibility.lock_settle_s - 1e-9 else None

    def _plausibility(self, inp: TcmInputs, dt: float, phase: Phase, gear: int,
                      request: tuple[TorqueRequestMode, float]) -> TcmInputs:
        """Check the speed sensors against each other, then replace every failed or lost speed
        by its substitute (tcm.plausibility): lost or implausible ABS speed from the output shaft,
        an input shaft from output x ratio, the engine from the locked input shaft. The engine's
        torque signal against the driver demand of the same frame; failed, the demand stands in."""
        s = self.s
        locked = s.gear_locked = self._locked_gear(inp, phase, gear, dt)
        plausibility.monitor_step(s.plaus, inp, locked, dt, self.cal, (self.adaptation.ratio(1), self.adaptation.ratio(2)))
        # the request of the cycle before (this cycle's is decided later)
        s.request_free_s = 0.0 if request[0] is not TorqueRequestMode.NONE else s.request_free_s + dt
        plausibility.torque_step(s.plaus, inp, s.request_free_s, dt, self.cal)
        sub = substitutes.substitute_speeds(s.plaus, inp, locked, self.cal)
        if s.plaus.torque.failed:
            # the demand, as the TCM's own request of the cycle before shapes it (a torque cut in
            # the inertia phase, a blip): what the engine is asked to give
            mode, value = request
            t_sub = inp.torque_demand_nm
            if mode is TorqueRequestMode.LIMIT:
                t_sub = min(t_sub, value)
            elif mode is TorqueRequestMode.RAISE:
                t_sub = max(t_sub, value)
            sub["torque_engine_nm"] = t_sub
        if sub:
            inp = inp._replace(**sub)
        s.guard_out_rad_s = substitutes.guard_output_speed_rad_s(s.plaus, inp, self.cal)
        return inp

    def _estimate_accel(self, inp: TcmInputs, dt: float) -> None:
        """Filtered derivatives of the engine and input-shaft speeds, over the samples as they
        came: a frame that was not renewed this cycle (late, jittered on the bus) is no new sample,
        and the next one counts over the time since the last (a stale repeat would read as zero
        acceleration, then a double step). A substituted or lost speed counts as sampled every
        cycle."""
        s = self.s
        f = self.cal.model.shaft_accel_filter_s
        t_e = _sample_time(inp.engine_rx_s, inp.engine_valid, inp.t_s)
        if t_e != s.engine_sample_t_s:
            gap = _sample_gap(t_e, s.engine_sample_t_s, dt)
            s.engine_sample_t_s, s.engine_new_at_s = t_e, inp.t_s
            s.engine_accel = laws.filtered_derivative(s.engine_accel, inp.omega_engine_rad_s,
                                                      s.engine_speed_prev, gap, f)
            s.engine_speed_prev = inp.omega_engine_rad_s
        t_sh = _sample_time(inp.shafts_rx_s, inp.shafts_valid, inp.t_s)
        if t_sh != s.shaft_sample_t_s:
            gap = _sample_gap(t_sh, s.shaft_sample_t_s, dt)
            s.shaft_sample_t_s, s.shaft_new_at_s = t_sh, inp.t_s
            for h in (0, 1):
                w = inp.omega_in(h + 1)
                s.shaft_accel[h] = laws.filtered_derivative(s.shaft_accel[h], w, s.shaft_speed_prev[h], gap, f)
                s.shaft_speed_prev[h] = w

    def _age_compensated(self, inp: TcmInputs) -> TcmInputs:
        """The engine and input-shaft speeds of a frame that was not renewed this cycle (late,
        jittered on the bus) brought forward by their filtered acceleration x the cycles it
        missed, at most model.max_sample_age_s: the two speeds whose difference is the slip then
        belong to the same instant, whichever frame came late. A frame renewed every cycle is
        used as it is, whatever the phase of its sender (as in lockstep)."""
        s, cap = self.s, self.cal.model.max_sample_age_s
        age_e = inp.t_s - s.engine_new_at_s if inp.engine_valid else 0.0
        age_sh = inp.t_s - s.shaft_new_at_s if inp.shafts_valid else 0.0
        if age_e <= 0.0 and age_sh <= 0.0:
            return inp
        kw = {}
        if age_e > 0.0:
            kw["omega_engine_rad_s"] = inp.omega_engine_rad_s + s.engine_accel * min(age_e, cap)
        if age_sh > 0.0:
            kw["omega_in1_rad_s"] = inp.omega_in1_rad_s + s.shaft_accel[0] * min(age_sh, cap)
            kw["omega_in2_rad_s"] = inp.omega_in2_rad_s + s.shaft_accel[1] * min(age_sh, cap)
        return inp._replace(**kw)
