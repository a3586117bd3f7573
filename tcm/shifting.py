"""Shift control: DRIVE (the clamped gear, the preselection, the shift decision), then the
phases of a shift -- PRESELECT, RELEASE, TORQUE, INERTIA, FINISH -- for power-on and power-off up-
and downshifts (thesis chapter 4.3-4.4, fig. 5.6), skip downshifts and a kickdown taken deeper.

- Power-on upshift: RELEASE the off-going clutch until it slips positively; TORQUE phase: the
  on-coming takes the engine torque while a slip controller keeps the off-going slip positive (no
  negative off-going torque), then the off-going opens; INERTIA phase: the on-coming pulls the
  engine down along a slip ramp with limited force, eased before lock (fig. 5.6).
- Power-on downshift: INERTIA phase first (the off-going lets the engine flare to the on-coming
  shaft speed plus a small overshoot), then TORQUE phase (handover), then the on-coming closes.
- Power-off up/downshifts: the clutches cross over without slip control, then the on-coming
  clutch brings the engine to its shaft speed (pulls it down, or drags it up).
- Preselection per table 4.1; synchronizers are commanded only on the shaft whose clutch is open.

:class:`ShiftControl` owns :class:`ShiftState` (the references of the shift under way). The
controller calls ``actuator_lost`` every cycle in a drive mode, ``limp_begins`` when limp-home
begins in a shift, and the ``step_*`` of the phase that runs. A clutch that slips in DRIVE is
handed to launch control (``launch.restart_reference``). It writes the phase state and the
actuator command (tcm.phase); tcm.guards has its guards.
"""
from __future__ import annotations

from dataclasses import dataclass

from dbc.enums import ShiftType, TorqueRequestMode

from . import laws
from .adaptation import FrictionAdaptation
from .calibration import Calibration
from .driver import DriverIntent
from .guards import ShiftGuards
from .inputs import TcmInputs
from .launch import LaunchControl
from .protection import Protection
from .signals import SignalValidation
from .strategy import Strategy
from .schedule import shaft_of
from .state import ActuatorCommand, Phase, TcmState

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


@dataclass
class ShiftState:
    shift_wanted: bool = False         # in DRIVE: the schedule wants another gear (the shift waits)
    ramp: float = 0.0                  # the torque phase's hand-over, 0..1
    slip_ref: float = 0.0              # the inertia phase's slip reference [rad/s]
    slip_rate: float = 0.0             # ... and its rate [rad/s^2]
    inertia_slip_sign: float = 1.0     # the on-coming slip's sign as the inertia phase began
    force_entry_n: float = 0.0         # the off-going's force as the torque phase began
    limp_hold_nm: float = 0.0          # limp-home's open-loop inertia phase: the PI integral kept [N m]
    limp_shaft_accel: float = 0.0      # ... and its on-coming shaft's acceleration, low-passed [rad/s^2]
    kickdown_deepened: bool = False    # the shift's target was taken deeper in its flare (_deepen_kickdown)


class ShiftControl(ShiftGuards):
    """DRIVE and the phases of a shift, and their guards."""

    def __init__(self, cal: Calibration, p: TcmState, cmd: ActuatorCommand, signals: SignalValidation,
                 adaptation: FrictionAdaptation, protection: Protection, strategy: Strategy, driver: DriverIntent,
                 launch: LaunchControl):
        super().__init__(cal, p, cmd, signals, adaptation, protection, strategy, driver)
        self.s = ShiftState()
        self.launch = launch               # a clutch slipping in DRIVE is re-engaged as a launch

    def step_drive(self, inp: TcmInputs, dt: float) -> None:
        s, p, cal = self.s, self.p, self.cal
        g = p.gear
        # a clutch that should be locked but slips (actuator lost its power and came back, the
        # torque outgrew the clamp): re-engage it under engine-speed control, as at launch. A clutch
        # whose actual force holds the torque with margin cannot slip: a speed difference then is a
        # sensor error, for the plausibility monitor
        slipping = abs(self._slip(inp, g)) > cal.clutch.unlock_slip_rpm * RAD_S_PER_RPM and inp.shafts_valid \
            and not self.signals.clutch_holds(inp, p.phase, p.gear)
        p.lock_timer_s = p.lock_timer_s + dt if slipping else 0.0
        if p.lock_timer_s >= cal.clutch.unlock_confirm_s and not self.protection.s.limp and inp.engine_valid:
            if inp.app * 100.0 > cal.launch.app_min_pct:
                self.launch.restart_reference(inp, g)
                self._enter(Phase.LAUNCH)
            else:
                self._enter(Phase.STANDSTILL)
            return
        if self.protection.s.limp and p.limp_hold_s > 0.0:
            self._limp_inertia_step(inp, g, dt)              # limp took a shift mid-way: its inertia phase ends first
        else:
            p.limp_hold_s = 0.0                              # (limp over meanwhile: no open loop left for later)
            self._ramp_force(g, cal.limp.clamp_force_n if self.protection.s.limp else self._clamp_target(inp, g), dt)
        other = self.strategy.preselect_beside(g)
        want = self.strategy.wanted_gear(inp, g, p.reverse)
        s.shift_wanted = want != g    # a preselection now is for a shift that waits: at the shift's force
        if 1 <= g < 6 and want > g:
            other = g + 1             # the schedule already wants the next gear: preselect it now
        if inp.sync(shaft_of(other)) == other or self._force(other) == 0.0:
            self._set_force(other, 0.0)
            self._select(other)
        if not self._decisions_allowed(inp):
            return
        if self.protection.not_following(g) or self.protection.s.actuator_limit_nm is not None:
            # no shift decisions either while the gear's clutch does not follow, or the engine
            # torque it took away is coming back: a shift begun then would be given up at once
            # (actuator_lost), and begun again a few cycles later
            return
        if p.t_since_shift_s < cal.schedule.min_time_in_gear_s:
            return
        if want < g and self.signals.overrevs(g - 1):
            return                     # over-rev guard: whatever asked for it, no such downshift
        if want != g:
            self.driver.take_manual_target()
            self._start_shift(inp, g + 1 if want > g else self.strategy.downshift_target(inp, g, p.reverse))

    def _decisions_allowed(self, inp: TcmInputs) -> bool:
        """A shift may be decided (or a kickdown taken deeper): not in limp-home, not on missing
        data, not while the speed signals disagree (plausibility pending)."""
        return not self.protection.s.limp and inp.engine_valid and inp.shafts_valid and inp.feedback_valid \
            and not self.signals.s.plaus.pending()

    def _start_shift(self, inp: TcmInputs, target: int) -> None:
        s, p, cal = self.s, self.p, self.cal
        p.target = target
        p.t_shift_s = 0.0
        s.kickdown_deepened = False
        s.shift_wanted = False        # back in DRIVE after it, the next preselection is gentle again
        clutch_torque = inp.torque_engine_nm - cal.model.engine_inertia_kgm2 * self.signals.s.engine_accel
        # power-on needs the driver on the pedal: braking also makes the clutch carry engine inertia
        power_on = clutch_torque > cal.shift.power_on_torque_nm and inp.app * 100.0 > cal.launch.app_min_pct
        up = target > p.gear
        p.kind = (ShiftType.POWER_ON_UPSHIFT if up else ShiftType.POWER_ON_DOWNSHIFT) if power_on else \
            (ShiftType.POWER_OFF_UPSHIFT if up else ShiftType.POWER_OFF_DOWNSHIFT)
        self._select(target)
        self._enter(Phase.PRESELECT)

    def step_preselect(self, inp: TcmInputs, dt: float) -> None:
        s, p, cal = self.s, self.p, self.cal
        self._ramp_force(p.gear, self._clamp_target(inp, p.gear), dt)
        self._set_force(p.target, 0.0)
        self._select(p.target)
        if inp.sync(shaft_of(p.target)) != p.target:
            if p.t_phase_s > cal.shift.preselect_timeout_s:
                self._abort()
            return
        s.force_entry_n = self._force(p.gear)
        s.ramp = 0.0
        if p.kind is ShiftType.POWER_ON_UPSHIFT:
            self._enter(Phase.RELEASE)
        elif p.kind is ShiftType.POWER_ON_DOWNSHIFT:
            self._begin_inertia(inp, controlling=p.gear)
        else:
            self._enter(Phase.TORQUE)

    def step_release(self, inp: TcmInputs, dt: float) -> None:
        """Power-on upshift, first part: off-going force down until the off-going clutch slips."""
        s, p, cal = self.s, self.p, self.cal
        if self._lost_power(inp):
            return
        slip_off = self._slip(inp, p.gear)
        # the floor keeps 60 % of what the clutch carries: the engine's torque less what speeds
        # up its own inertia (a floor from the engine's torque alone would hold the clutch locked
        # where the engine accelerates fast, static friction holding more than slipping, and the
        # engine would run into its fuel cut while the release waits)
        carried = inp.torque_engine_nm - cal.model.engine_inertia_kgm2 * max(self.signals.s.engine_accel, 0.0)
        floor = 0.6 * self.adaptation.force_for_torque(p.gear, carried, 1.0)
        self._set_force(p.gear, max(floor, self._force(p.gear) - cal.shift.release_rate_n_s * dt))
        if slip_off > 0.5 * cal.shift.offgoing_slip_rpm * RAD_S_PER_RPM or p.t_phase_s > 0.5:
            s.ramp = 0.0
            s.force_entry_n = self._force(p.gear)    # where it broke loose: the torque phase's ceiling
            self._enter(Phase.TORQUE)

    def step_torque(self, inp: TcmInputs, dt: float) -> None:
        s, p, cal = self.s, self.p, self.cal
        s.ramp = min(1.0, s.ramp + dt / (cal.shift.torque_phase_s if p.kind in
                                         (ShiftType.POWER_ON_UPSHIFT, ShiftType.POWER_ON_DOWNSHIFT)
                                         else cal.shift.crossover_s))
        t_e = inp.torque_engine_nm
        if p.kind is ShiftType.POWER_ON_UPSHIFT and self._lost_power(inp):
            return
        if p.kind is ShiftType.POWER_ON_UPSHIFT:
            # on-coming takes the torque; off-going slip held positive by a slip controller
            t_on = s.ramp * max(t_e, 0.0)
            self._set_force(p.target, self.adaptation.force_for_torque(p.target, t_on, 1.0))
            slip_off = self._slip(inp, p.gear)
            err = slip_off - cal.shift.offgoing_slip_rpm * RAD_S_PER_RPM
            corr, p.integ = laws.pi_step(err, p.integ, cal.shift.slip_kp_nm_s_rad, cal.shift.slip_ki_nm_rad,
                                         dt, 60.0)
            # feed-forward: the rest of the engine torque, faded with the ramp once more, so the
            # off-going gives its torque up faster than the on-coming takes it and the engine
            # stays ahead of the off-going's shaft (with the rest alone, t_e - t_on, static
            # friction would hold the off-going locked through most of the torque phase).
            # Correction: more force when the slip runs above its target, less when below. Two
            # bounds against chatter: the force never goes back above the one the clutch broke
            # loose at (the feed-forward's k-factor would ask for more, which re-locks it), and it
            # is a forward torque's force whatever the slip reads (the off-going slips forwards by
            # design; a slip read backwards is the input shaft ringing after the break-away)
            t_off = (t_e - t_on) * (1.0 - s.ramp) + corr * (1.0 - s.ramp)
            f_off = min(self.adaptation.force_for_torque(p.gear, t_off, 1.0), s.force_entry_n)
            self._set_force(p.gear, f_off if s.ramp < 1.0 else 0.0)
            if s.ramp >= 1.0:
                self._begin_inertia(inp, controlling=p.target)
        elif p.kind is ShiftType.POWER_ON_DOWNSHIFT:
            # the engine is at the on-coming speed (+ overshoot): hand the torque over
            t_on = s.ramp * max(t_e, 0.0)
            self._set_force(p.target, self.adaptation.force_for_torque(p.target, t_on, 1.0))
            self._set_force(p.gear, (1.0 - s.ramp) * s.force_entry_n)
            if s.ramp >= 1.0:
                self._set_force(p.gear, 0.0)
                self._begin_inertia(inp, controlling=p.target)
        else:
            # power-off: cross over without slip control (section 4.4.2)
            self._set_force(p.gear, (1.0 - s.ramp) * s.force_entry_n)
            if s.ramp >= 1.0:
                self._set_force(p.gear, 0.0)
                self._begin_inertia(inp, controlling=p.target)
            else:
                self._set_force(p.target, 0.0)

    def _lost_power(self, inp: TcmInputs) -> bool:
        """Pedal dropped during a power-on upshift: continue as a power-off crossover."""
        s, p = self.s, self.p
        if inp.torque_engine_nm >= self.cal.shift.power_on_torque_nm:
            return False
        p.kind = ShiftType.POWER_OFF_UPSHIFT
        s.force_entry_n = self._force(p.gear)
        s.ramp = 0.0
        self._enter(Phase.TORQUE)
        return True

    def _begin_inertia(self, inp: TcmInputs, controlling: int) -> None:
        s, p, cal = self.s, self.p, self.cal
        slip_on = self._slip(inp, p.target)
        if p.kind is ShiftType.POWER_ON_DOWNSHIFT and controlling == p.gear:
            # flare: slip of the on-coming goes from negative up to +overshoot
            s.slip_ref = slip_on
            goal = cal.shift.downshift_overshoot_rpm * RAD_S_PER_RPM
            s.slip_rate = max(goal - slip_on, 0.0) / laws.downshift_flare_time_s(inp.app, cal)
        else:
            s.slip_ref = slip_on
            if p.kind in (ShiftType.POWER_OFF_UPSHIFT, ShiftType.POWER_OFF_DOWNSHIFT):
                t_ip = cal.shift.inertia_time_poweroff_s
            else:
                t_ip = laws.power_on_inertia_time_s(inp.app, cal)
            if self.protection.warm():
                t_ip *= cal.thermal.warning_inertia_time_factor      # hot clutch: shorter slip phases
            s.slip_rate = abs(slip_on) / t_ip
        s.inertia_slip_sign = -1.0 if slip_on < 0.0 else 1.0
        self._enter(Phase.INERTIA)
        p.controlling = controlling

    def step_inertia(self, inp: TcmInputs, dt: float) -> None:
        s, p, cal = self.s, self.p, self.cal
        slip_on = self._slip(inp, p.target)
        h_on = shaft_of(p.target) - 1
        t_e = inp.torque_engine_nm
        if p.controlling == p.gear:
            # power-on downshift, inertia phase first: off-going holds the flaring engine back
            self._deepen_kickdown(inp)
            synced = inp.sync(shaft_of(p.target)) == p.target
            if not synced:
                # the free shaft's synchronizer moves a deeper target in (_deepen_kickdown): its
                # speed and acceleration are the gear's from the output's, the shaft measured
                # meanwhile turns with neither gear. One that never arrives: given up, as in PRESELECT
                if p.t_phase_s > cal.shift.preselect_timeout_s:
                    self._abort()
                    return
                slip_on = inp.omega_engine_rad_s - self.signals.guard_shaft_speed(p.target)
            goal = cal.shift.downshift_overshoot_rpm * RAD_S_PER_RPM
            prev = s.slip_ref
            # the flare no faster than takes at most shift.downshift_drive_drop_max_nm of the
            # driver's torque (as it is now: the pedal may still be coming in) off the wheels; the
            # blip above it is all for the flare (the whole of the engine's torque flaring it would
            # empty the drive until the on-coming comes in)
            kept = max(min(inp.torque_demand_nm, t_e) - cal.shift.downshift_drive_drop_max_nm, 0.0)
            spare = max(t_e - kept, 0.0) / cal.model.engine_inertia_kgm2
            h_off = shaft_of(p.gear) - 1
            # the on-coming shaft's acceleration: measured, or for a deepened target the off-going
            # shaft's through the two ratios (both turn with the wheels), after its synchronizer
            # too: the estimate of a shaft the synchronizer has just brought up runs far high for a
            # while, and the reference with it
            shaft_accel = self.signals.s.shaft_accel[h_on] if synced and not s.kickdown_deepened else \
                self.signals.s.shaft_accel[h_off] * cal.gearbox.overall_ratio[p.target - 1] / cal.gearbox.overall_ratio[p.gear - 1]
            rate = min(s.slip_rate, max(spare - shaft_accel, 0.0))
            s.slip_ref = min(goal, s.slip_ref + rate * dt)
            accel_ref = (s.slip_ref - prev) / dt + shaft_accel
            err = slip_on - s.slip_ref
            _, p.integ = laws.pi_step(err, p.integ, 0.0, cal.shift.slip_ki_nm_rad, dt, 40.0)
            if not synced and slip_on >= 0.5 * goal:
                # the engine at the deeper gear's speed, its synchronizer not there yet: held there by
                # a torque limit, not blipped past it (with its clutch commands lost the off-going
                # could not hold it, and the engine would run into its fuel cut while the shift waits)
                w_max_rpm = (self.signals.guard_shaft_speed(p.target) + goal) / RAD_S_PER_RPM
                self.cmd.request = (TorqueRequestMode.LIMIT, laws.speed_limit_torque_nm(inp.omega_engine_rad_s, cal, w_max_rpm))
            elif cal.intervention.enabled:    # blip: the engine flares faster, the off-going slips less
                self.cmd.request = (TorqueRequestMode.RAISE, max(inp.torque_demand_nm, 0.0) + cal.intervention.downshift_blip_nm)
            t_off = laws.controlling_clutch_torque_nm(t_e, accel_ref, err, p.integ, cal)
            slip_off = self._slip(inp, p.gear)
            self._set_force(p.gear, self.adaptation.force_for_torque(p.gear, t_off, slip_off))
            self._set_force(p.target, 0.0)
            if slip_on >= 0.5 * goal and synced:
                s.force_entry_n = self._force(p.gear)
                s.ramp = 0.0
                self._enter(Phase.TORQUE)
            elif p.t_shift_s > cal.shift.max_shift_time_s:
                self._abort()
            return
        # the on-coming clutch brings the engine to its shaft speed
        s.slip_ref, dslip = laws.slip_reference_step(s.slip_ref, s.slip_rate, dt, cal)
        accel_ref = dslip + self.signals.s.shaft_accel[h_on]
        if (cal.intervention.enabled or self.protection.warm()) and p.kind is ShiftType.POWER_ON_UPSHIFT:
            # torque cut (Goetz 2005), also forced on when the clutch is hot: the engine gives up
            # exactly the torque that decelerates its own inertia, so the on-coming clutch keeps
            # carrying the driver's torque: no hump in the inertia phase, no dip at lock; ramped in
            # here, ramped out after lock by Protection.torque_cut
            demand = max(inp.torque_demand_nm, 0.0)
            want = min(cal.model.engine_inertia_kgm2 * max(-accel_ref, 0.0), cal.intervention.upshift_cut_fraction * demand)
            step = cal.intervention.upshift_cut_fraction * demand * dt / cal.intervention.cut_ramp_s
            self.cmd.cut = min(want, self.cmd.cut + step) if want > self.cmd.cut else want
        elif cal.intervention.enabled and p.kind is ShiftType.POWER_OFF_DOWNSHIFT and slip_on < 0.0:
            self.cmd.request = (TorqueRequestMode.RAISE, cal.intervention.poweroff_blip_nm)
        err = slip_on - s.slip_ref
        _, p.integ = laws.pi_step(err, p.integ, 0.0, cal.shift.slip_ki_nm_rad, dt, 40.0)
        t_on = laws.controlling_clutch_torque_nm(t_e, accel_ref, err, p.integ, cal)
        f_on = min(self.adaptation.force_for_torque(p.target, t_on, slip_on), cal.shift.oncoming_force_limit_n)
        if slip_on * s.inertia_slip_sign < cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            # at lock, or past it (the engine overshot the shaft, or the shaft's ringing reads so):
            # never let go again (past the lock the slip has the other sign, for which the torque
            # law gives no force: the locked clutch would let go and lock again)
            f_on = max(f_on, self._force(p.target))
        self._set_force(p.target, f_on)
        self._set_force(p.gear, 0.0)
        if self._locked(slip_on, dt):
            self._enter(Phase.FINISH)
        elif p.t_shift_s > cal.shift.max_shift_time_s:
            self._abort()

    def _deepen_kickdown(self, inp: TcmInputs) -> None:
        """A power-on downshift whose pedal was still coming in as it began (a kickdown: the schedule
        wanted the next gear partway on the pedal's way down) takes the deeper target the
        schedule wants now (Strategy.downshift_target) while the engine flares in its first
        shift.skip_retarget_s, the on-coming still open: the free shaft's synchronizer moves it in
        meanwhile, the flare's reference moves by the slip the new target adds, and its rate is
        set for that slip over the phase's time again."""
        s, p, cal = self.s, self.p, self.cal
        if p.t_phase_s > cal.shift.skip_retarget_s or p.kind is not ShiftType.POWER_ON_DOWNSHIFT:
            return
        if not self._decisions_allowed(inp):
            return
        new = self.strategy.downshift_target(inp, p.gear, p.reverse)
        if new >= p.target or shaft_of(new) != shaft_of(p.target):
            return
        added = self.signals.guard_shaft_speed(new) - self.signals.guard_shaft_speed(p.target)
        p.target = new
        s.kickdown_deepened = True
        self._select(new)
        s.slip_ref -= added
        goal = cal.shift.downshift_overshoot_rpm * RAD_S_PER_RPM
        s.slip_rate = max(goal - s.slip_ref, 0.0) / laws.downshift_flare_time_s(inp.app, cal)

    def step_finish(self, inp: TcmInputs, dt: float) -> None:
        """On-coming locked: raise it to the clamp force at the actuator's pace, then drive on.
        A torque cut stays until the clamp is there (released by Protection.torque_cut afterwards)."""
        p, cal = self.p, self.cal
        if p.gear != p.target:
            self._set_force(p.gear, 0.0)
        target = self._clamp_target(inp, p.target)
        rate = cal.clutch.finish_ramp_n_s
        self._set_force(p.target, laws.rate_limit(self._force(p.target), target, rate, rate, dt))
        if self._force(p.target) >= target or p.t_phase_s >= 0.3:
            p.gear = p.target
            p.kind = ShiftType.NONE
            p.t_since_shift_s = 0.0
            self._enter(Phase.DRIVE)

