"""Launch control: STANDSTILL and LAUNCH (thesis 4.1, 4.2) -- creep, the launch's engine-speed
control and its final approach to lock, a re-engagement on a rolling car, the coast engagement
(tcm.coast) -- and the stall guard that hands a moving car back to them. The launch closes the
clutch's torque loop on the engine speed: the reference rises at ``a`` to an APP-dependent speed,
holds, then follows the input shaft with a decaying slip.

:class:`LaunchControl` owns :class:`LaunchState` (the references of the launch under way). The
controller calls ``stall_guard`` every cycle in a drive mode (it may take over whatever the
phase) and ``step_standstill`` or ``step_launch`` when that phase runs; shift control calls
``reengage`` and ``restart_reference`` when it hands the car over to a launch. It writes the phase
state and the actuator command (tcm.phase).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.enums import RefuseReason, ShiftType, TorqueRequestMode

from . import laws
from .adaptation import FrictionAdaptation
from .calibration import Calibration
from .coast import CoastEngagement
from .driver import DriverIntent
from .inputs import TcmInputs
from .protection import Protection
from .schedule import shaft_of
from .signals import SignalValidation
from .state import ActuatorCommand, Phase, TcmState
from .strategy import Strategy

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


@dataclass
class LaunchState:
    w_ref: float = 0.0                 # the engine-speed reference [rad/s]
    slip_ref: float = 0.0              # the final approach's (or coast engagement's) slip reference [rad/s]
    launch_accel: float = 0.0          # engine acceleration reference of the launch [rad/s^2]
    launch_shaft_accel: float = 0.0    # the launch clutch's shaft acceleration, low-passed [rad/s^2]
    closing: bool = False              # the launch's final approach has begun (eq. 4.2)
    close_t_s: float = 0.0             # ... this long ago,
    close_slip0: float = 0.0           # at this slip [rad/s]
    close_rate0: float = 0.0           # falling at this rate [rad/s^2]
    close_duration_s: float = 0.0      # and is to bring it to launch.close_near_rpm in this time
    launch_app: float = 0.0            # the pedal (0..1) the launch saw the cycle before
    tip_out: bool = False              # the pedal fell in this launch and the reference is above its target
    tip_in: bool = False               # the pedal rose with the reference at its target, the PI not caught up yet
    launch_factor: float = 1.0         # launch target speed factor now (thermal warning: towards its factor)
    rollback_nm: float = 0.0           # the launch's roll-back correction, integral part [N m]
    launch_behind_m: float = 0.0       # how far the car is behind where the launch began (>= 0) [m]
    launch_on_shaft: bool = False      # a re-engagement: the clutch's shaft turned above launch.close_min_shaft_rpm
    launch_descent: float = 0.0        # ... with the engine above its shaft: the reference's descent rate then [rad/s^2]
    launch_descent_s: float = 0.0      # ... which it has been ramping in to for this long [s]


class LaunchControl(CoastEngagement):
    """STANDSTILL and LAUNCH, the coast engagement, and the stall guard."""

    def __init__(self, cal: Calibration, p: TcmState, cmd: ActuatorCommand, signals: SignalValidation,
                 adaptation: FrictionAdaptation, protection: Protection, strategy: Strategy, driver: DriverIntent):
        super().__init__(cal, p, cmd, signals, adaptation, protection, strategy, driver)
        self.s = LaunchState()

    def limp_begins(self, inp: TcmInputs) -> None:
        """Limp-home begins in LAUNCH: the launch goes on if its slip is known (substitutes), else
        the car waits in STANDSTILL."""
        p = self.p
        if not self.signals.slip_known(inp, p.gear):
            self._enter(Phase.STANDSTILL)

    def step_standstill(self, inp: TcmInputs, dt: float) -> None:
        """Gear selected, clutch open or creeping; launch when the pedal asks for it."""
        p, cal = self.p, self.cal
        g = p.gear = p.target = self.strategy.rolling_gear(inp, p.gear, p.reverse, self.cmd.force_n)
        other = self.strategy.preselect_beside(g)       # rolling (a TCM restart, the stall guard) too
        self._set_force(other, 0.0)
        self._select(g)
        self._select(other)
        if inp.sync(shaft_of(g)) != g:
            self._ramp_force(g, 0.0, dt, cal.shift.release_rate_n_s)
            return                                   # wait for the synchronizer
        pedal = inp.app * 100.0 > cal.launch.app_min_pct
        if pedal and self.protection.s.overheated:
            self.driver.refuse(RefuseReason.CLUTCH_OVER_TEMP, inp.t_s)
        if pedal and inp.engine_valid and inp.engine_running and not self.protection.s.overheated \
                and (not self.protection.s.limp or self.signals.slip_known(inp, g)):
            self.restart_reference(inp, g)
            self._enter(Phase.LAUNCH)
            return
        if not pedal and self._coast_engage_wanted(inp, g):
            self._begin_coast_engage(inp, g)
            return
        # creep: brake released, pedal off, slow: a small clutch torque moves the car at walking
        # pace. The speed limit has a hysteresis (a car rolling at max_kmh must not switch the creep
        # force on and off), and a creep that ends by speed alone ramps out as gently as it came
        # in; braking or the pedal release it at once
        slow = inp.v_vehicle_m_s * 3.6 < cal.creep.max_kmh + (cal.creep.hysteresis_kmh if p.creeping else 0.0)
        allowed = (not pedal and not inp.brake_pressed and slow
                   and not self.protection.s.limp and not self.protection.s.overheated and inp.engine_running)
        # start only while the shaft is well below the engine (never drag a locked engine below
        # idle), then hold the creep force, locked or not, until the driver brakes or accelerates
        p.creeping = allowed and (p.creeping or self._slip(inp, g) > cal.creep.start_slip_rpm * RAD_S_PER_RPM)
        target = self.adaptation.force_for_torque(g, cal.creep.torque_nm, 1.0) if p.creeping else 0.0
        by_speed = not slow and not pedal and not inp.brake_pressed
        self._set_force(g, laws.rate_limit(self._force(g), target, cal.creep.ramp_n_s,
                                           cal.creep.ramp_n_s if by_speed else cal.shift.release_rate_n_s, dt))

    def restart_reference(self, inp: TcmInputs, gear: int) -> None:
        """The launch's engine-speed reference starts at the engine, its acceleration at the shaft's
        (what a final approach begun at once would follow)."""
        s = self.s
        s.w_ref = inp.omega_engine_rad_s
        s.slip_ref = 0.0
        s.launch_on_shaft = inp.omega_in(shaft_of(gear)) >= self.cal.launch.close_min_shaft_rpm * RAD_S_PER_RPM
        s.launch_descent, s.launch_descent_s = self._reengage_descent(inp, gear), 0.0
        s.launch_accel = s.launch_shaft_accel = self.signals.s.shaft_accel[shaft_of(gear) - 1]
        s.launch_app = inp.app
        s.tip_out = False
        s.tip_in = False
        s.launch_factor = self.cal.thermal.warning_launch_speed_factor if self.protection.warm() else 1.0
        s.rollback_nm = 0.0
        s.launch_behind_m = 0.0
        s.closing = False

    def _reengage_descent(self, inp: TcmInputs, gear: int) -> float:
        """How fast a re-engagement brings a flared engine down onto its clutch's shaft [rad/s^2]:
        the slip over a power-on upshift's inertia time for the pedal (with intervention, its
        shorter one), as that phase takes the engine down, with the same torque cut
        (:meth:`_reengage_cut`); eq. 4.1's own rate would slip the clutch far longer from a high
        engine speed. 0 for a launch from rest, or with the engine at or below the shaft."""
        s, cal = self.s, self.cal
        if not s.launch_on_shaft or not cal.intervention.enabled:
            return 0.0
        slip = inp.omega_engine_rad_s - inp.omega_in(shaft_of(gear))
        return max(slip, 0.0) / laws.power_on_inertia_time_s(inp.app, cal)

    def _reengage_allowed_nm(self, inp: TcmInputs) -> float:
        """The clutch torque a re-engagement may give the wheels now: the driver's demand, or the
        actuator watch's limit while it ramps back in after the clutch followed again (its
        drivability ramp, Protection.actuator_torque_limit)."""
        demand = max(inp.torque_demand_nm, 0.0)
        lim = self.protection.s.actuator_limit_nm
        return demand if lim is None else min(demand, lim)

    def _reengage_cut(self, inp: TcmInputs, decel: float) -> None:
        """A re-engagement bringing a flared engine down (:meth:`_reengage_descent`) at ``decel``
        [rad/s^2]: the engine gives up the torque that decelerates its own inertia, J_e x decel, so
        the clutch carries what the wheels may have (:meth:`_reengage_allowed_nm`) and no more (as an
        upshift's inertia phase does with its cut: no surge). The cut is taken from what the wheels
        may have, not from the driver's demand: with the actuator watch's limit ramping back in,
        the engine's torque is near zero already, and its inertia would go to the wheels."""
        s = self.s
        if s.launch_descent <= 0.0 or decel <= 0.0 or self.cmd.request[0] is not TorqueRequestMode.NONE:
            return
        want = max(0.0, self._reengage_allowed_nm(inp) - self.cal.model.engine_inertia_kgm2 * decel)
        if want < max(inp.torque_demand_nm, 0.0):
            self.cmd.request = (TorqueRequestMode.LIMIT, want)

    def step_launch(self, inp: TcmInputs, dt: float) -> None:
        """LAUNCH: the clutch's torque closed-loop on the engine speed (eq. 4.1's reference, then
        eq. 4.2's final approach to lock), or the coast engagement; back to STANDSTILL without the
        pedal or the slip."""
        s, p, cal = self.s, self.p, self.cal
        g = p.gear
        if p.coast_engage:
            self._coast_engage_step(inp, dt)        # the pedal too: _coast_engage_step says why
            return
        if inp.app * 100.0 <= cal.launch.app_min_pct or not self.signals.slip_known(inp, g):
            self._enter(Phase.STANDSTILL)
            return
        other = self.strategy.preselect_beside(g)
        if self._force(other) > 0.0:              # the stall guard's hand-over: the other clutch out
            self._ramp_force(other, 0.0, dt, cal.shift.release_rate_n_s)
        # the free shaft holds the gear beside the launch's, never one that over-spins it (a
        # re-engagement on a moving car may begin with a lower gear in beside it)
        self._select(other)
        if self.protection.not_following(g):
            # the clutch does not follow (commands lost, actuator without power): the engine flares
            # meanwhile. Restart the reference from it, as at a launch's start, so that the engine
            # is brought down along the reference when the actuator is back, not by a wound-up PI
            # slamming the clutch shut
            self.restart_reference(inp, g)
            p.integ = 0.0
        elif s.closing and inp.omega_in(shaft_of(g)) < cal.launch.close_abandon_shaft_rpm * RAD_S_PER_RPM:
            # the shaft slows under the final approach (the car braked; a stall guard's hand-over
            # that caught the driveline's ringing above close_min_shaft_rpm for a cycle): a lock now
            # would drag the engine below idle and stall it. Back to the launch's engine-speed
            # control; the approach begins again once the shaft turns
            self.restart_reference(inp, g)
            p.integ = 0.0
        slip = self._slip(inp, g)
        w_ref_prev = s.w_ref
        warm = self.protection.warm()
        app_eff = inp.app
        # the thermal warning lowers the target speed; coming on mid-launch it does so gradually (a
        # step would take the reference down at eq. 4.1's rate at once, the feed-forward's J_e x a
        # with it: a jolt of clutch force)
        rate = cal.thermal.warning_factor_rate_per_s
        s.launch_factor = laws.rate_limit(s.launch_factor, cal.thermal.warning_launch_speed_factor if warm else 1.0,
                                          rate, rate, dt)
        factor = s.launch_factor
        target = laws.launch_target_speed_rad_s(app_eff, cal) * factor
        h = shaft_of(g)
        if s.launch_on_shaft:
            # a re-engagement on a moving car closes onto the turning shaft, or onto
            # launch.reengage_shaft_rpm below it: never up at eq. 4.1's target for the pedal, which
            # would slip the clutch for seconds waiting for the car
            target = min(target, max(inp.omega_in(h), cal.launch.reengage_shaft_rpm * RAD_S_PER_RPM))
        # the shaft's mean acceleration, not the ringing of the driveline (which the clutch command
        # would feed back through the final approach's references)
        s.launch_shaft_accel = laws.low_pass(s.launch_shaft_accel, self.signals.s.shaft_accel[h - 1], dt,
                                             cal.launch.close_accel_filter_s)
        # ABS speed is a magnitude; the output shaft's sign says which way the car rolls
        v_signed = math.copysign(inp.v_vehicle_m_s, inp.omega_out_rad_s) if inp.omega_out_rad_s else inp.v_vehicle_m_s
        cap = laws.launch_torque_cap_nm(inp.omega_engine_rad_s, inp.torque_engine_nm, cal)
        v_fwd = -v_signed if p.reverse else v_signed
        s.launch_behind_m = max(0.0, s.launch_behind_m - v_fwd * dt)
        s.rollback_nm = laws.rollback_hold_step(s.rollback_nm, v_signed, p.reverse, dt, cal, cap, s.launch_behind_m)
        floor = laws.launch_min_torque_nm(v_signed, p.reverse, cal, s.rollback_nm, cap)
        # the final approach only where a lock leaves the engine turning (not on a shaft at a
        # crawl, as after the stall guard's hand-over)
        close_slip = cal.launch.close_slip_rpm * RAD_S_PER_RPM
        if s.launch_descent > 0.0:
            # a flared engine coming down fast begins its final approach where the approach, over
            # launch.reengage_close_s, can take that rate out (from close_slip_rpm it would be too
            # short for the engine's torque, coming back as the cut goes out, to follow the clutch's)
            close_slip = max(close_slip, 0.5 * s.launch_descent * cal.launch.reengage_close_s)
        closing = s.closing or (slip <= close_slip
                                and inp.omega_in(h) >= cal.launch.close_min_shaft_rpm * RAD_S_PER_RPM)
        if closing:
            # eq. 4.2, the final approach: the engine's acceleration reference goes from what it
            # was to the shaft's along a minimum-jerk slip path, and the speed reference integrates
            # it, drawn towards shaft + slip reference only over close_track_s: a reference that
            # followed the measured shaft speed cycle by cycle would feed the driveline's ringing
            # back to the clutch through the PI, and with a cycle of loop delay the loop rings up
            if not s.closing:
                s.closing, s.close_t_s = True, 0.0
                s.close_slip0 = slip
                s.close_rate0 = s.launch_accel - s.launch_shaft_accel
                s.close_duration_s = laws.final_approach_duration_s(slip, s.close_rate0, cal)
            s.close_t_s += dt
            s.slip_ref, rate = laws.final_approach_reference(
                s.close_t_s, s.close_slip0, s.close_rate0, s.close_duration_s, cal)
            accel_ref = s.launch_accel = s.launch_shaft_accel + rate
            s.w_ref = laws.low_pass(w_ref_prev + accel_ref * dt, inp.omega_in(h) + s.slip_ref,
                                    dt, cal.launch.close_track_s)
        else:
            # eq. 4.1's rise no faster than the engine can follow with the clutch at its floor: a
            # reference running ahead (the engine's torque still building as the pedal comes in,
            # or too little of it at a low pedal) leaves the engine lagging, and the PI then takes
            # it in a rush
            accel_max = max(0.0, inp.torque_engine_nm - floor) / cal.model.engine_inertia_kgm2
            descent = 0.0
            if s.launch_descent > 0.0 and s.w_ref > target:
                # the engine asked to give up J_e x the descent wanted (ramped in over the cut's ramp
                # time); the reference falls as fast as the engine's torque has made room for under
                # what the wheels may have, never slower than eq. 4.1
                s.launch_descent_s += dt
                a = cal.launch.engine_accel_rad_s2
                wanted = a + (s.launch_descent - a) * min(1.0, s.launch_descent_s / cal.intervention.cut_ramp_s)
                self._reengage_cut(inp, wanted)
                room = (self._reengage_allowed_nm(inp) - inp.torque_engine_nm) / cal.model.engine_inertia_kgm2
                descent = min(wanted, max(a, room))
            s.w_ref = laws.launch_speed_reference(s.w_ref, target, dt, cal, accel_max, descent)
            if descent > 0.0:
                # never more than launch.reengage_lead_rpm ahead of the engine: as fast as the clutch
                # can take it (its actuator's rise, the engine's torque coming back), no faster, or
                # the PI winds up
                s.w_ref = max(s.w_ref, inp.omega_engine_rad_s - cal.launch.reengage_lead_rpm * RAD_S_PER_RPM)
        # a tip-out: the pedal fell and eq. 4.1 brings the reference down to the lower target. The
        # engine comes down by its own falling torque; the reference follows it (not ahead of it,
        # which the PI and the feed-forward would answer by clamping the clutch harder: a surge as
        # the driver lifts off). Not after a restart: a flared engine is brought down along the
        # reference, by the clutch.
        if inp.app < s.launch_app:
            s.tip_out = True
            s.tip_in = False
        elif inp.app > s.launch_app and not closing \
                and w_ref_prev >= laws.launch_target_speed_rad_s(s.launch_app, cal) * factor \
                - cal.launch.tip_in_settled_rpm * RAD_S_PER_RPM:
            # a tip-in once the reference holds its target: it starts to rise again, at once at
            # eq. 4.1's rate (while it still rises, a higher target changes nothing of its rate)
            s.tip_in = True
        s.launch_app = inp.app
        if closing or w_ref_prev <= target:
            s.tip_out = False
        tip_out = s.tip_out and s.w_ref < w_ref_prev
        if tip_out:
            s.w_ref = min(w_ref_prev, max(s.w_ref, inp.omega_engine_rad_s))
        if not closing:
            accel_ref = s.launch_accel = (s.w_ref - w_ref_prev) / dt
        if closing:
            self._reengage_cut(inp, min(-accel_ref, s.launch_descent))   # the final approach: it fades
        integ_prev = p.integ
        err = inp.omega_engine_rad_s - s.w_ref
        _, p.integ = laws.pi_step(err, p.integ, 0.0, cal.launch.ki_nm_rad, dt, 150.0)
        torque = (inp.torque_engine_nm - cal.model.engine_inertia_kgm2 * accel_ref
                  + cal.launch.kp_nm_s_rad * err + p.integ)
        if torque < floor:
            torque = floor
            if err < 0.0:
                # the floor holds the clutch, not the PI: its integral must not wind up below it
                # (on a hill, with the engine lagging its reference, it would let the engine flare
                # past its target, and then the clutch would take it at once: a lurch)
                p.integ = integ_prev
        force = self.adaptation.force_for_torque(g, torque, slip)
        if tip_out and force > self._force(g):
            force = self._force(g)                       # the clutch never clamps harder in a tip-out
            p.integ = integ_prev
        if s.tip_in and not closing:
            # a tip-in: eq. 4.1's reference speeds up towards the higher target and its feed-forward
            # J_e x a would ask the clutch to let go for the engine to follow (the car would slow
            # before it surges). The clutch keeps what it has: the engine's extra torque speeds it
            # up, until the PI asks for more than that
            if force < self._force(g):
                force = self._force(g)
                p.integ = integ_prev
            else:
                s.tip_in = False
        if closing and abs(slip) < cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            force = max(force, self._force(g))           # at lock: never let go again
        self._set_force(g, force)
        if self._locked(slip, dt) and closing:
            self._enter(Phase.FINISH)
            p.target = g
            p.kind = ShiftType.NONE

    def reengage(self, inp: TcmInputs, g: int, ramp_other: bool = False) -> None:
        """``g`` re-engaged on a rolling car under engine-speed control, as in a launch: the other
        clutch opens (at once, or with ``ramp_other`` at the release rate in LAUNCH: the stall
        guard's hand-over, where the other clutch may still carry torque from a shift's torque
        phase; a shift given up for a clutch that does not follow drops it at once), g's keeps its
        force, and g is the gear, no shift pending. Without the pedal, or with g's slip unknown,
        the car waits in STANDSTILL instead."""
        p = self.p
        if not ramp_other:
            self.cmd.force_n[2 - shaft_of(g)] = 0.0
        p.gear = p.target = g
        p.kind = ShiftType.NONE
        # g's own synchronizer held in g: a deepened kickdown given up may have asked it for the
        # deeper gear, which must not move in under the re-engaging clutch
        self._select(g)
        if inp.app * 100.0 > self.cal.launch.app_min_pct and self.signals.slip_known(inp, g):
            self.restart_reference(inp, g)
            self._enter(Phase.LAUNCH)
        else:
            self._enter(Phase.STANDSTILL)

    def _oncoming_below_idle(self, inp: TcmInputs) -> bool:
        """A shift whose on-coming clutch is to bring the engine to a shaft turning below
        launch.close_min_shaft_rpm: the lock would drag the engine under idle."""
        p = self.p
        if p.phase not in (Phase.TORQUE, Phase.INERTIA) or p.target == p.gear:
            return False
        if p.phase is Phase.INERTIA and p.controlling != p.target:
            return False
        return inp.omega_in(shaft_of(p.target)) < self.cal.launch.close_min_shaft_rpm * RAD_S_PER_RPM

    def stall_guard(self, inp: TcmInputs) -> bool:
        """Pedal off and the engine pulled toward idle (hard braking, coasting to a stop): open
        every clutch at once, whatever the phase, and wait in the gear that fits the speed. Pedal
        pressed at a crawl, with the engine pulled toward idle or a shift's on-coming about to pull
        it to a shaft below launch.close_min_shaft_rpm: the start gear slips under engine-speed
        control, as in a launch."""
        p, cal = self.p, self.cal
        if p.phase in (Phase.STANDSTILL, Phase.LAUNCH) or not self.signals.s.plaus.engine_known:
            return False
        # the pedal comes with the engine frame: without it (engine speed from the locked shaft)
        # the speed alone decides, else the last pedal seen would hold the clutch into a stall
        pedal = inp.engine_valid and inp.app * 100.0 > cal.launch.app_min_pct
        # with the pedal, a shift's on-coming about to lock onto a shaft below idle is not waited
        # for (its inertia phase would clamp against the engine, then let go once it is down)
        if inp.omega_engine_rad_s >= cal.launch.disengage_engine_rpm * RAD_S_PER_RPM \
                and not (pedal and self._oncoming_below_idle(inp)):
            return False
        if pedal:
            # pedal pressed, the engine pulled below the disengage speed at a crawl (both feet at
            # a stop: a shift's lock would stall the engine): the start gear's clutch slips under
            # engine-speed control, as in a launch
            g = self.strategy.start_gear(inp.app, inp, p.reverse)
            if inp.v_vehicle_m_s * 3.6 >= cal.creep.max_kmh or inp.sync(shaft_of(g)) != g \
                    or not self.signals.slip_known(inp, g):
                return False
            self.reengage(inp, g, ramp_other=True)
            return True
        self.cmd.force_n = [0.0, 0.0]
        p.gear = self.strategy.start_gear(0.0, inp, p.reverse)
        p.target = p.gear
        p.kind = ShiftType.NONE
        self._enter(Phase.STANDSTILL)
        return True
