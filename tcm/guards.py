"""The TCM's guards: a part of :class:`tcm.controller.TcmController`, split out to be read on its
own -- the upshift's torque cut, limp-home (its gear and its engine-speed limit), the clutches'
temperature estimate and their protection, and the actuator watch (a clutch whose actual force
does not follow its command, and the engine torque limit while it does not). The methods use the
controller's state (``self.s``), calibration (``self.cal``) and helpers, which live in
controller.py.
"""
from __future__ import annotations

import math

from dbc.enums import ShiftType, TorqueRequestMode

from . import laws, thermal
from .inputs import TcmInputs
from .schedule import shaft_of
from .state import SHIFTING, Phase


class Guards:
    """Torque cut, limp-home, the neutral speed limit, thermal protection, actuator watch (a mixin
    of TcmController)."""

    def _torque_cut(self, inp: TcmInputs, dt: float) -> None:
        """Apply the power-on upshift torque cut [N m]; outside the inertia phase ramp it out."""
        s, cal = self.s, self.cal
        if s.cut <= 0.0:
            return
        demand = max(inp.torque_demand_nm, 0.0)
        if s.phase is not Phase.INERTIA:
            s.cut = max(0.0, s.cut - cal.intervention.upshift_cut_fraction * demand * dt / cal.intervention.cut_release_s)
        if s.request[0] is TorqueRequestMode.NONE and s.cut > 0.0:
            s.request = (TorqueRequestMode.LIMIT, demand - s.cut)

    def _limp_speed_limit(self, inp: TcmInputs, dt: float) -> None:
        """Limp-home holds one gear: keep the engine below limp.engine_speed_max_rpm by a torque
        limit request, on the engine speed the TCM trusts (the locked input shaft if need be).
        DRIVE with the actuator feedback lost holds its gear too (no shift decisions): there the
        limit is limp.hold_engine_speed_max_rpm, below the fuel cut. Without it the engine ran into
        its fuel cut in 1st (6851 rpm at 80 % pedal), and the 1-2 once the feedback was back began
        with no engine torque: the car pushed shaft 1 past the governed engine, negative torque on
        the off-going clutch and a 1.05 s shift. The limit moves at limp.speed_limit_ramp_nm_s from
        the torque the engine gives, in and out: a step would set the driveline shuffling."""
        s, cal = self.s, self.cal
        demand = max(inp.torque_demand_nm, 0.0)
        if not s.plaus.engine_known or s.request[0] is not TorqueRequestMode.NONE:
            s.limp_limit_nm = None
            return
        held = not inp.feedback_valid and s.phase is Phase.DRIVE
        rate = cal.limp.speed_limit_ramp_nm_s
        if s.limp or held:
            max_rpm = None if s.limp else cal.limp.hold_engine_speed_max_rpm
            target = laws.speed_limit_torque_nm(inp.omega_engine_rad_s, cal, max_rpm)
            if s.limp_limit_nm is None:
                if target >= demand:
                    return
                s.limp_limit_nm = max(min(inp.torque_engine_nm, demand), 0.0)
        elif s.limp_limit_nm is None:
            return
        else:
            target = demand                            # the gear is free again: ramp out
        s.limp_limit_nm = laws.rate_limit(s.limp_limit_nm, target, rate, rate, dt)
        if s.limp_limit_nm >= demand:
            s.limp_limit_nm = None                     # the driver asks for less: no limit
            return
        s.request = (TorqueRequestMode.LIMIT, s.limp_limit_nm)

    def _neutral_speed_limit(self, inp: TcmInputs) -> None:
        """P or N (both clutches open): keep a free-revving engine below
        driver.neutral_engine_speed_max_rpm by a torque limit request. Without it the pedal took
        the engine to its fuel cut, 6936 rpm (the lever frame lost at 80 % pedal in 1st, when that
        still meant N after driver.lever_hold_s; now at rest). No ramp: nothing is coupled to the
        wheels."""
        s, cal = self.s, self.cal
        if s.phase is not Phase.NEUTRAL or not s.plaus.engine_known or s.request[0] is not TorqueRequestMode.NONE:
            return
        # below zero above the limit: a free engine held at zero net torque keeps its speed (it
        # stayed at 4772 rpm), one asked for less than its friction is cut and comes down
        target = laws.speed_limit_torque_nm(inp.omega_engine_rad_s, cal, cal.driver.neutral_engine_speed_max_rpm,
                                            cal.driver.neutral_limit_min_nm)
        if target < max(inp.torque_demand_nm, 0.0):
            s.request = (TorqueRequestMode.LIMIT, target)

    def _thermal(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        ratio = self.adaptation.s.friction_ratio
        for h in (0, 1):
            if math.isnan(s.temp_c[h]):
                s.temp_c[h] = inp.ambient_c + cal.thermal.housing_offset_k
            force = inp.force(h + 1)
            if not inp.feedback_valid:
                force = s.force_n[h]
            # without engine or shaft speeds the slip is unknown: only the cooling is modelled then
            known = s.plaus.engine_known and (inp.shafts_valid or s.plaus.output_known)
            slip = inp.omega_engine_rad_s - inp.omega_in(h + 1) if known else 0.0
            s.temp_c[h] = thermal.temperature_step_c(s.temp_c[h], force, slip, inp.ambient_c, dt, cal,
                                                     ratio[h])
        hottest = max(s.temp_c)
        if hottest > cal.thermal.critical_c:
            s.overheated = True
        elif hottest < cal.thermal.recover_c:
            s.overheated = False

    def _warm(self) -> bool:
        return max(self.s.temp_c) > self.cal.thermal.warning_c

    def _limp(self, inp: TcmInputs, dt: float) -> None:
        """Engine speed/torque or shaft speeds lost: hold a safe gear, no slip control."""
        s, cal = self.s, self.cal
        bad = s.plaus.failed_set()
        # an implausible engine speed has a substitute only while a clutch is locked: no slip
        # control, so limp-home; one bad shaft sensor has one, two have not
        ok = self._engine_speed_ok(inp) and inp.shafts_valid and len(bad & {"input1", "input2", "output"}) < 2
        s.engine_valid_s = s.engine_valid_s + dt if ok else 0.0
        changed = s.degraded == ok
        s.degraded = not ok
        if changed and s.phase is Phase.STANDSTILL and not s.reverse:
            s.gear = self._start_gear(0.0, inp)          # waiting to launch: limp's gear, or back
        if not ok:
            if not s.limp and s.phase in (SHIFTING | {Phase.LAUNCH}):
                if s.phase is Phase.LAUNCH:
                    if not self._slip_known(inp, s.gear):
                        self._enter(Phase.STANDSTILL)    # else the launch goes on (substitutes)
                elif s.target != s.gear and inp.sync(shaft_of(s.target)) == s.target and (
                        (s.phase in (Phase.INERTIA, Phase.FINISH) and self._carrying_gear() == s.target)
                        or self._overrevs(s.gear)
                        or (inp.engine_valid and inp.shafts_valid and self._limp_overrevs_upshift())):
                    # the on-coming carries the drive already, or the gear the shift leaves would
                    # over-rev: limp holds the target. Sent back to the off-going, a 1-2 whose
                    # engine speed froze in its inertia phase clamped C1 onto a shaft 1400 rpm
                    # faster than the engine (-177 N m, -6.3 -> +5.8 m/s^2), and one caught in
                    # its release held 1st at 6500 rpm, 1.7 s in the fuel cut
                    self._limp_inertia_hold(inp)
                    self._hold_target()
                else:
                    self._abort()
            s.limp = True
        elif s.limp and s.engine_valid_s >= cal.limp.recover_s:
            s.limp = False

    def _watch_actuators(self, inp: TcmInputs, dt: float) -> None:
        """Time each clutch's actual force (feedback) has stayed well below what the TCM commanded
        (its commands lost on the way, the actuator without power). Once it counts as not
        following, it does until the feedback meets the command again: a small command that the
        open clutch happens to be near must not end it."""
        s, c = self.s, self.cal.clutch
        for h in (0, 1):
            actual = inp.force(h + 1)
            # a healthy actuator rises at its rate: a command step is judged against where it
            # could be by now, not against the step (else a healthy clutch would count as lost),
            # and as of a cycle ago (the feedback comes a cycle or two after the command)
            cmd = s.actuator_expect_n[h]
            want = s.force_n[h]
            s.actuator_expect_n[h] = want if want <= cmd else min(want, cmd + c.actuator_rise_rate_n_s * dt)
            if not inp.feedback_valid:
                s.actuator_lag_s[h] = 0.0
            elif self._not_following_h(h):
                meets = abs(actual - cmd) <= c.actuator_back_margin_n + c.actuator_back_fraction * cmd
                s.actuator_lag_s[h] = 0.0 if meets else s.actuator_lag_s[h] + dt
            else:
                lagging = actual < c.actuator_lag_fraction * cmd - c.actuator_lag_margin_n
                s.actuator_lag_s[h] = s.actuator_lag_s[h] + dt if lagging else 0.0

    def _actuator_torque_limit(self, inp: TcmInputs, dt: float) -> None:
        """While the clutch of the gear that should carry the drive does not follow, or while the
        car waits in a gear with its engine speed unknown (engine frame lost: no launch can be
        controlled), ask the engine for no more than clutch.actuator_lost_torque_nm: it would
        flare to the fuel cut against an open clutch, and the clutch would have that much more
        to pull down once it can act again. (The TCM's requests still reach the ECM when only
        the ECM's frames to the TCM are lost.)"""
        s = self.s
        if s.request[0] is TorqueRequestMode.RAISE or not 1 <= s.gear <= 7:
            return                       # a shift's blip is its own (a power-on downshift's flare goes on)
        c = self.cal.clutch
        driving = s.phase in (Phase.LAUNCH, Phase.DRIVE, Phase.FINISH) and self._not_following(s.gear)
        waiting_blind = s.phase is Phase.STANDSTILL and not s.plaus.engine_known
        if driving or waiting_blind:
            s.actuator_limit_nm = c.actuator_lost_torque_nm
        elif s.actuator_limit_nm is not None:
            # the clutch follows again: the limit goes out at clutch.actuator_back_ramp_nm_s. A step
            # gave the re-engaging clutch the driver's whole torque at once (a kickdown with the
            # commands lost 2 s: 0 -> 189 N m in 0.15 s, the car -1.2 -> +7 m/s^2)
            s.actuator_limit_nm += c.actuator_back_ramp_nm_s * dt
            if s.actuator_limit_nm >= max(inp.torque_demand_nm, 0.0):
                s.actuator_limit_nm = None
                return
        else:
            return
        # with another limit asked for (a given-up upshift's torque cut ramping out) the lower one
        # holds: the cut's ramp-out used to win, the engine flared into its fuel cut against the
        # open clutches (100 % pedal, the commands lost in the 2-3's torque phase: 6967 rpm)
        if s.request[0] is TorqueRequestMode.NONE or s.actuator_limit_nm < s.request[1]:
            s.request = (TorqueRequestMode.LIMIT, s.actuator_limit_nm)

    def _shift_actuator_lost(self, inp: TcmInputs) -> bool:
        """The clutch a shift under way hangs on does not follow (its commands lost, the actuator
        without power): the shift cannot be controlled. Before the off-going lets go (PRESELECT)
        the shift is given up and DRIVE re-engages the gear once its clutch slips; from RELEASE on
        (the next gear preselected) the target gear is re-engaged under engine-speed control, as
        after a stall guard's hand-over -- except in a power-on downshift's flare, which goes on.
        The shift went on blind before: the on-coming's slip controller wound up to its force
        limit while the free engine ran into its fuel cut, and took the engine down from 6832 rpm
        at once when the commands came back (1-2 at 80 % pedal, the clutch commands lost 2 s: the
        shift took 2.46 s and jerked 76 m/s^3 low-passed)."""
        s = self.s
        if s.phase not in SHIFTING or s.target == s.gear:
            return False
        # an off-going clutch let go early only flares the engine, which the shift's slip control
        # takes care of
        synced = inp.sync(shaft_of(s.target)) == s.target
        if s.phase is Phase.INERTIA and s.controlling == s.gear and synced:
            # a power-on downshift's flare: the off-going letting go only flares the engine
            # sooner towards the on-coming's speed, which the shift waits for anyway. Handed
            # over here, the launch's final approach met an engine flaring through the shaft
            # speed and clamped the on-coming at 5500 N (a 3-2 kickdown: 91 m/s^3)
            return False
        carrying = self._carrying_gear()
        if not self._not_following(carrying):
            return False
        if s.phase is Phase.PRESELECT:
            self._abort()
            return True
        s.aborted_shifts += 1
        s.t_since_shift_s = 0.0
        g = s.target
        if not synced:
            # a deepened kickdown whose synchronizer never got its gear in (its commands lost with
            # the clutches'): the gear that is in on that shaft, if one fits the speed, else the
            # off-going's
            engaged = inp.sync(shaft_of(g))
            g = engaged if 1 <= engaged <= 6 and shaft_of(engaged) == shaft_of(g) and not self._overrevs(engaged) \
                else s.gear
        self._reengage(inp, g)
        return True

    def _carrying_gear(self) -> int:
        """The gear whose clutch the drive hangs on in a shift: the off-going until it slips, the
        clutch bringing the engine to its new speed in an inertia phase, else the on-coming."""
        s = self.s
        if s.phase in (Phase.PRESELECT, Phase.RELEASE):
            return s.gear
        if s.phase is Phase.INERTIA:
            return s.controlling
        return s.target

    def _limp_overrevs_upshift(self) -> bool:
        """An upshift whose gear left already turns its shaft above limp.engine_speed_max_rpm:
        held there (limp-home makes no shifts), the limp's own speed limit would take the car down
        to it. Caught in the torque phase of a 1-2 at 80 % pedal, 1st was kept at 6160 rpm: the
        engine ran at the fuel cut's 6800 and the car ended 26 km/h slower. Only for an engine
        speed in doubt with its frame and the shafts' in order (the open-loop inertia phase needs
        the engine's torque and the shafts' speeds): with the engine frame or the shaft frame lost
        in the torque phase, going back to the gear left stayed the gentler way (42-46 against
        56-62 m/s^3 low-passed, 10 kJ less)."""
        s = self.s
        return s.target > s.gear and self._guard_shaft_speed(s.gear) > self.cal.limp.engine_speed_max_rpm * laws.RAD_S_PER_RPM

    def _limp_inertia_hold(self, inp: TcmInputs) -> None:
        """Limp-home takes a shift's target before the on-coming has brought the engine to its
        shaft: the rest of the inertia phase runs open loop (the engine speed is no longer
        trusted, _limp_inertia_step), along the slip reference the phase had, or, from a torque
        phase whose gear left over-revs, along a new one: the engine still turns with the
        off-going's shaft there, so the slip is the two shafts' difference, taken out over
        limp.inertia_time_factor times the inertia phase's time for the pedal. Ramped at once to
        the limp clamp instead, the on-coming yanked the engine down 900 rpm in a 1-2 at 40 %
        pedal (230 N m, 79 m/s^3 low-passed); held at a constant force, it locked at full
        deceleration (214 N m, 80 m/s^3)."""
        s, cal = self.s, self.cal
        if not (inp.engine_valid and inp.shafts_valid):
            return               # the open loop needs the engine's torque and the shafts' speeds
        if s.phase in (Phase.RELEASE, Phase.TORQUE):
            slip = inp.omega_in(shaft_of(s.gear)) - inp.omega_in(shaft_of(s.target))
            if slip <= 0.0:
                return
            s.slip_ref = slip
            s.slip_rate = slip / (laws.inertia_time_s(inp.app, cal) * cal.limp.inertia_time_factor)
            s.limp_hold_nm = 0.0
        elif s.phase is not Phase.INERTIA or s.slip_rate <= 0.0 or s.slip_ref * s.inertia_slip_sign <= 0.0:
            return
        else:
            s.limp_hold_nm = s.integ           # what the phase's PI had learned stays (without it: -507 N)
        s.limp_hold_s = abs(s.slip_ref) / s.slip_rate + 5.0 * cal.shift.ease_time_s   # at most
        s.limp_shaft_accel = s.shaft_accel[shaft_of(s.target) - 1]

    def _limp_inertia_step(self, inp: TcmInputs, gear: int, dt: float) -> None:
        """One cycle of the open-loop inertia phase (_limp_inertia_hold): the on-coming's torque
        is what takes the engine along the slip reference (eq. 3.1 with the reference's
        acceleration, no feedback), until the reference has crossed zero."""
        s, cal = self.s, self.cal
        prev = s.slip_ref
        s.slip_ref, dslip = laws.slip_reference_step(s.slip_ref, s.slip_rate, dt, cal)
        s.limp_hold_s = max(s.limp_hold_s - dt, 0.0)
        if prev * s.slip_ref <= 0.0:
            s.limp_hold_s = 0.0                          # the reference is through: clamp from here
        # the shaft's acceleration through the launch's final-approach filter: its ringing fed
        # straight into an open-loop force stepped it by 630 N
        s.limp_shaft_accel = laws.low_pass(s.limp_shaft_accel, s.shaft_accel[shaft_of(gear) - 1], dt,
                                           cal.launch.close_accel_filter_s)
        accel_ref = dslip + s.limp_shaft_accel
        t_on = laws.controlling_clutch_torque_nm(inp.torque_engine_nm, accel_ref, 0.0, s.limp_hold_nm, cal)
        self._set_force(gear, min(self.adaptation.force_for_torque(gear, t_on, 1.0), cal.shift.oncoming_force_limit_n))

    def _hold_target(self) -> None:
        """A shift handed over to its target without slip control: the target is the gear, DRIVE
        clamps its clutch and opens the off-going."""
        s = self.s
        s.gear = s.target
        s.kind = ShiftType.NONE
        s.t_since_shift_s = 0.0
        s.aborted_shifts += 1
        self._enter(Phase.DRIVE)

    def _not_following(self, gear: int) -> bool:
        return self._not_following_h(shaft_of(gear) - 1)

    def _not_following_h(self, h: int) -> bool:
        return self.s.actuator_lag_s[h] >= self.cal.clutch.actuator_lost_s - 1e-9
