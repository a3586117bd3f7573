"""TCM state machine: inputs -> shift schedule, preselection, launch and clutch control -> outputs.

Phases are an Enum; each phase's clutch law is a small function in `tcm.laws`. The controller holds
no I/O: ``update(inputs) -> TcmOutputs``.

Strategies (thesis chapter 4):
- Launch (4.1, 4.2): C1 torque closed-loop on engine speed; the reference rises at `a` to an
  APP-dependent speed, holds, then follows the input shaft with a decaying slip.
- Power-on upshift: RELEASE the off-going clutch until it slips positively; TORQUE phase: the
  on-coming takes the engine torque while a slip controller keeps the off-going slip positive (no
  negative off-going torque), then the off-going opens; INERTIA phase: the on-coming pulls the
  engine down along a slip ramp with limited force, eased before lock (fig. 5.6).
- Power-on downshift: INERTIA phase first (the off-going lets the engine flare to the on-coming
  shaft speed plus a small overshoot), then TORQUE phase (handover), then the on-coming closes.
- Power-off up/downshifts: the clutches cross over without slip control, then the on-coming
  clutch brings the engine to its shaft speed (pulls it down, or drags it up).
- Preselection per table 4.1; synchronizers are commanded only on the shaft whose clutch is open.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, auto

from dbc.enums import Gear, Lever, DriveMode, ShiftPhase, ShiftType, TorqueRequestMode

from . import laws
from .calibration import Calibration, load_calibration
from .inputs import TcmInputs
from .schedule import desired_gear, preselect_while_driving, shaft_of, start_gear

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


class Phase(Enum):
    NEUTRAL = auto()      # P / N: both clutches open
    STANDSTILL = auto()   # D, a gear selected, clutch open, waiting for the pedal
    LAUNCH = auto()
    DRIVE = auto()        # one clutch locked and clamped
    PRESELECT = auto()    # synchronizer moving the target gear in on the free shaft
    RELEASE = auto()      # power-on upshift: off-going released until it slips
    TORQUE = auto()       # torque handover (or power-off crossover)
    INERTIA = auto()      # speed synchronisation
    FINISH = auto()       # on-coming locked, rising to clamp force


BUS_PHASE = {
    Phase.NEUTRAL: ShiftPhase.NONE, Phase.STANDSTILL: ShiftPhase.NONE, Phase.DRIVE: ShiftPhase.NONE,
    Phase.LAUNCH: ShiftPhase.LAUNCH, Phase.PRESELECT: ShiftPhase.PRESELECT, Phase.RELEASE: ShiftPhase.TORQUE,
    Phase.TORQUE: ShiftPhase.TORQUE, Phase.INERTIA: ShiftPhase.INERTIA, Phase.FINISH: ShiftPhase.FINISH,
}
SHIFTING = {Phase.PRESELECT, Phase.RELEASE, Phase.TORQUE, Phase.INERTIA, Phase.FINISH}


@dataclass
class TcmOutputs:
    force_c1_n: float = 0.0
    force_c2_n: float = 0.0
    sync_p1: int = 1
    sync_p2: int = 2
    torque_request_mode: TorqueRequestMode = TorqueRequestMode.NONE
    torque_request_nm: float = 0.0
    current_gear: Gear = Gear.PARK
    target_gear: Gear = Gear.PARK
    shift_active: bool = False
    shift_phase: ShiftPhase = ShiftPhase.NONE
    shift_type: ShiftType = ShiftType.NONE
    drive_mode: DriveMode = DriveMode.P
    faults: dict[str, bool] = field(default_factory=dict)


@dataclass
class TcmState:
    phase: Phase = Phase.NEUTRAL
    gear: int = 0                      # gear whose clutch carries the torque (0: none)
    target: int = 0
    kind: ShiftType = ShiftType.NONE
    t_phase_s: float = 0.0             # time spent in the current phase
    t_shift_s: float = 0.0             # time since the shift was decided
    t_since_shift_s: float = 1e9
    force_n: list[float] = field(default_factory=lambda: [0.0, 0.0])   # commanded, C1 and C2
    sync: list[int] = field(default_factory=lambda: [1, 2])            # commanded, P1 and P2
    integ: float = 0.0
    ramp: float = 0.0
    w_ref: float = 0.0
    slip_ref: float = 0.0
    slip_rate: float = 0.0
    lock_timer_s: float = 0.0
    force_entry_n: float = 0.0
    shaft_speed_prev: list[float] = field(default_factory=lambda: [0.0, 0.0])
    shaft_accel: list[float] = field(default_factory=lambda: [0.0, 0.0])
    engine_speed_prev: float = 0.0
    engine_accel: float = 0.0
    controlling: int = 0               # gear whose clutch controls the inertia phase
    aborted_shifts: int = 0


class TcmController:
    def __init__(self, cal: Calibration | None = None):
        self.cal = cal or load_calibration()
        self.s = TcmState()
        self._t_last: float | None = None

    # ------------------------------------------------------------------------------------------
    def update(self, inp: TcmInputs) -> TcmOutputs:
        s, cal = self.s, self.cal
        dt = 0.01 if self._t_last is None else max(inp.t_s - self._t_last, 1e-4)
        self._t_last = inp.t_s
        s.t_phase_s += dt
        s.t_shift_s += dt
        s.t_since_shift_s += dt
        self._estimate_shaft_accel(inp, dt)

        lever = inp.lever if inp.lever_valid else Lever.N
        drive_lever = lever in (Lever.D, Lever.S, Lever.M)
        if not drive_lever:
            if s.phase is not Phase.NEUTRAL:
                self._enter(Phase.NEUTRAL)
                s.gear = 0
            self._neutral(inp, dt)
        else:
            if s.phase is Phase.NEUTRAL:
                g = start_gear(cal, inp.app, inp.v_vehicle_m_s)
                s.gear = g
                self._enter(Phase.STANDSTILL)
            if self._stall_guard(inp):
                return self._outputs(inp, lever)
            handler = getattr(self, "_" + s.phase.name.lower())
            handler(inp, dt)
        return self._outputs(inp, lever)

    def _stall_guard(self, inp: TcmInputs) -> bool:
        """Pedal off and the engine pulled toward idle (hard braking, coasting to a stop): open
        every clutch at once, whatever the phase, and wait in the gear that fits the speed."""
        s, cal = self.s, self.cal
        if s.phase in (Phase.STANDSTILL, Phase.LAUNCH) or not inp.engine_valid:
            return False
        if inp.app * 100.0 > cal.launch.app_min_pct or \
                inp.omega_engine_rad_s >= cal.launch.disengage_engine_rpm * RAD_S_PER_RPM:
            return False
        s.force_n = [0.0, 0.0]
        s.gear = start_gear(cal, 0.0, inp.v_vehicle_m_s)
        s.target = s.gear
        s.kind = ShiftType.NONE
        self._enter(Phase.STANDSTILL)
        return True

    # ---- helpers -----------------------------------------------------------------------------
    def _enter(self, phase: Phase) -> None:
        self.s.phase = phase
        self.s.t_phase_s = 0.0
        self.s.integ = 0.0
        self.s.lock_timer_s = 0.0

    def _estimate_shaft_accel(self, inp: TcmInputs, dt: float) -> None:
        s = self.s
        a = dt / (self.cal.model.shaft_accel_filter_s + dt)
        raw_e = (inp.omega_engine_rad_s - s.engine_speed_prev) / dt
        s.engine_accel += a * (raw_e - s.engine_accel)
        s.engine_speed_prev = inp.omega_engine_rad_s
        for h in (0, 1):
            w = inp.omega_in(h + 1)
            raw = (w - s.shaft_speed_prev[h]) / dt
            s.shaft_accel[h] += a * (raw - s.shaft_accel[h])
            s.shaft_speed_prev[h] = w

    def _slip(self, inp: TcmInputs, gear: int) -> float:
        return inp.omega_engine_rad_s - inp.omega_in(shaft_of(gear))

    def _locked(self, slip: float, dt: float) -> bool:
        s = self.s
        if abs(slip) < self.cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            s.lock_timer_s += dt
        else:
            s.lock_timer_s = 0.0
        return s.lock_timer_s >= self.cal.clutch.lock_confirm_s

    def _set_force(self, gear: int, force: float) -> None:
        self.s.force_n[shaft_of(gear) - 1] = min(max(force, 0.0), self.cal.clutch.clamp_force_max_n)

    def _force(self, gear: int) -> float:
        return self.s.force_n[shaft_of(gear) - 1]

    def _select(self, gear: int) -> None:
        self.s.sync[shaft_of(gear) - 1] = gear

    def _clamp_target(self, inp: TcmInputs) -> float:
        return laws.clamp_force_n(max(inp.torque_engine_nm, inp.torque_demand_nm), self.cal)

    def _ramp_force(self, gear: int, target: float, dt: float, rate_down: float | None = None) -> None:
        rate = self.cal.clutch.clamp_ramp_n_s
        self._set_force(gear, laws.rate_limit(self._force(gear), target, rate, rate_down or rate, dt))

    # ---- phases ------------------------------------------------------------------------------
    def _neutral(self, inp: TcmInputs, dt: float) -> None:
        s = self.s
        rate = self.cal.shift.release_rate_n_s
        for h in (0, 1):
            s.force_n[h] = laws.rate_limit(s.force_n[h], 0.0, rate, rate, dt)
        if max(s.force_n) == 0.0:
            # ready for D: the gear that fits the speed and its neighbour (1st and 2nd at rest)
            g = start_gear(self.cal, 0.0, inp.v_vehicle_m_s)
            other = preselect_while_driving(g, self.cal, inp.omega_in(shaft_of(g)))
            s.sync[shaft_of(g) - 1] = g
            s.sync[shaft_of(other) - 1] = other

    def _standstill(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        g = s.gear
        other = preselect_while_driving(g)
        self._ramp_force(g, 0.0, dt, cal.shift.release_rate_n_s)
        self._set_force(other, 0.0)
        self._select(g)
        self._select(other)
        if inp.sync(shaft_of(g)) != g:
            return                                   # wait for the synchronizer
        if inp.app * 100.0 > cal.launch.app_min_pct and inp.engine_valid and inp.engine_running:
            s.w_ref = inp.omega_engine_rad_s
            s.slip_ref = 0.0
            self._enter(Phase.LAUNCH)

    def _launch(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        g = s.gear
        if inp.app * 100.0 <= cal.launch.app_min_pct or not inp.engine_valid:
            self._enter(Phase.STANDSTILL)
            return
        slip = self._slip(inp, g)
        w_ref_prev = s.w_ref
        s.w_ref, s.slip_ref, closing = laws.launch_speed_reference(s.w_ref, slip, inp.app, s.slip_ref, dt, cal)
        if closing:
            s.w_ref = inp.omega_in(shaft_of(g)) + s.slip_ref
        accel_ref = (s.w_ref - w_ref_prev) / dt if not closing else s.shaft_accel[shaft_of(g) - 1]
        err = inp.omega_engine_rad_s - s.w_ref
        _, s.integ = laws.pi_step(err, s.integ, 0.0, cal.launch.ki_nm_rad, dt, 150.0)
        torque = (inp.torque_engine_nm - cal.model.engine_inertia_kgm2 * accel_ref
                  + cal.launch.kp_nm_s_rad * err + s.integ)
        force = laws.force_for_torque_n(torque, slip, cal)
        if closing and abs(slip) < cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            force = max(force, self._force(g))           # at lock: never let go again
        self._set_force(g, force)
        if self._locked(slip, dt) and closing:
            self._enter(Phase.FINISH)
            s.target = g
            s.kind = ShiftType.NONE

    def _drive(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        g = s.gear
        self._ramp_force(g, self._clamp_target(inp), dt)
        other = preselect_while_driving(g, cal, inp.omega_in(shaft_of(g)))
        if g < 6 and desired_gear(cal, g, inp.app, inp.v_vehicle_m_s) > g:
            other = g + 1             # the schedule already wants the next gear: preselect it now
        if inp.sync(shaft_of(other)) == other or self._force(other) == 0.0:
            self._set_force(other, 0.0)
            self._select(other)
        if not (inp.engine_valid and inp.vehicle_valid and inp.shafts_valid):
            return                                        # no shift decisions on missing data
        if s.t_since_shift_s < cal.schedule.min_time_in_gear_s:
            return
        want = desired_gear(cal, g, inp.app, inp.v_vehicle_m_s)
        if want != g:
            self._start_shift(inp, want)

    def _start_shift(self, inp: TcmInputs, target: int) -> None:
        s, cal = self.s, self.cal
        s.target = target
        s.t_shift_s = 0.0
        clutch_torque = inp.torque_engine_nm - cal.model.engine_inertia_kgm2 * s.engine_accel
        # power-on needs the driver on the pedal: braking also makes the clutch carry engine inertia
        power_on = clutch_torque > cal.shift.power_on_torque_nm and inp.app * 100.0 > cal.launch.app_min_pct
        up = target > s.gear
        s.kind = (ShiftType.POWER_ON_UPSHIFT if up else ShiftType.POWER_ON_DOWNSHIFT) if power_on else \
            (ShiftType.POWER_OFF_UPSHIFT if up else ShiftType.POWER_OFF_DOWNSHIFT)
        self._select(target)
        self._enter(Phase.PRESELECT)

    def _preselect(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        self._ramp_force(s.gear, self._clamp_target(inp), dt)
        self._set_force(s.target, 0.0)
        self._select(s.target)
        if inp.sync(shaft_of(s.target)) != s.target:
            if s.t_phase_s > cal.shift.preselect_timeout_s:
                self._abort()
            return
        s.force_entry_n = self._force(s.gear)
        s.ramp = 0.0
        if s.kind is ShiftType.POWER_ON_UPSHIFT:
            self._enter(Phase.RELEASE)
        elif s.kind is ShiftType.POWER_ON_DOWNSHIFT:
            self._begin_inertia(inp, controlling=s.gear)
        else:
            self._enter(Phase.TORQUE)

    def _release(self, inp: TcmInputs, dt: float) -> None:
        """Power-on upshift, first part: off-going force down until the off-going clutch slips."""
        s, cal = self.s, self.cal
        if self._lost_power(inp):
            return
        slip_off = self._slip(inp, s.gear)
        floor = 0.6 * laws.force_for_torque_n(inp.torque_engine_nm, 1.0, cal)
        self._set_force(s.gear, max(floor, self._force(s.gear) - cal.shift.release_rate_n_s * dt))
        if slip_off > 0.5 * cal.shift.offgoing_slip_rpm * RAD_S_PER_RPM or s.t_phase_s > 0.5:
            s.ramp = 0.0
            self._enter(Phase.TORQUE)

    def _torque(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        s.ramp = min(1.0, s.ramp + dt / (cal.shift.torque_phase_s if s.kind in
                                         (ShiftType.POWER_ON_UPSHIFT, ShiftType.POWER_ON_DOWNSHIFT)
                                         else cal.shift.crossover_s))
        t_e = inp.torque_engine_nm
        if s.kind is ShiftType.POWER_ON_UPSHIFT and self._lost_power(inp):
            return
        if s.kind is ShiftType.POWER_ON_UPSHIFT:
            # on-coming takes the torque; off-going slip held positive by a slip controller
            t_on = s.ramp * max(t_e, 0.0)
            self._set_force(s.target, laws.force_for_torque_n(t_on, 1.0, cal))
            slip_off = self._slip(inp, s.gear)
            err = slip_off - cal.shift.offgoing_slip_rpm * RAD_S_PER_RPM
            corr, s.integ = laws.pi_step(-err, s.integ, cal.shift.slip_kp_nm_s_rad, cal.shift.slip_ki_nm_rad,
                                         dt, 60.0)
            # feed-forward: the rest of the engine torque; correction: less force when slip is high
            t_off = (t_e - t_on) * (1.0 - s.ramp) + corr * (1.0 - s.ramp)
            self._set_force(s.gear, laws.force_for_torque_n(t_off, slip_off, cal) if s.ramp < 1.0 else 0.0)
            if s.ramp >= 1.0:
                self._begin_inertia(inp, controlling=s.target)
        elif s.kind is ShiftType.POWER_ON_DOWNSHIFT:
            # the engine is at the on-coming speed (+ overshoot): hand the torque over
            t_on = s.ramp * max(t_e, 0.0)
            self._set_force(s.target, laws.force_for_torque_n(t_on, 1.0, cal))
            self._set_force(s.gear, (1.0 - s.ramp) * s.force_entry_n)
            if s.ramp >= 1.0:
                self._set_force(s.gear, 0.0)
                self._begin_inertia(inp, controlling=s.target)
        else:
            # power-off: cross over without slip control (section 4.4.2)
            self._set_force(s.gear, (1.0 - s.ramp) * s.force_entry_n)
            if s.ramp >= 1.0:
                self._set_force(s.gear, 0.0)
                self._begin_inertia(inp, controlling=s.target)
            else:
                self._set_force(s.target, 0.0)

    def _lost_power(self, inp: TcmInputs) -> bool:
        """Pedal dropped during a power-on upshift: continue as a power-off crossover."""
        s = self.s
        if inp.torque_engine_nm >= self.cal.shift.power_on_torque_nm:
            return False
        s.kind = ShiftType.POWER_OFF_UPSHIFT
        s.force_entry_n = self._force(s.gear)
        s.ramp = 0.0
        self._enter(Phase.TORQUE)
        return True

    def _begin_inertia(self, inp: TcmInputs, controlling: int) -> None:
        s, cal = self.s, self.cal
        slip_on = self._slip(inp, s.target)
        if s.kind is ShiftType.POWER_ON_DOWNSHIFT and controlling == s.gear:
            # flare: slip of the on-coming goes from negative up to +overshoot
            s.slip_ref = slip_on
            goal = cal.shift.downshift_overshoot_rpm * RAD_S_PER_RPM
            s.slip_rate = max(goal - slip_on, 0.0) / laws.inertia_time_s(inp.app, cal)
        else:
            s.slip_ref = slip_on
            t_ip = laws.inertia_time_s(inp.app, cal)
            if s.kind in (ShiftType.POWER_OFF_UPSHIFT, ShiftType.POWER_OFF_DOWNSHIFT):
                t_ip = cal.shift.inertia_time_poweroff_s
            s.slip_rate = abs(slip_on) / t_ip
        self._enter(Phase.INERTIA)
        s.controlling = controlling

    def _inertia(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        slip_on = self._slip(inp, s.target)
        h_on = shaft_of(s.target) - 1
        t_e = inp.torque_engine_nm
        if s.controlling == s.gear:
            # power-on downshift, inertia phase first: off-going holds the flaring engine back
            goal = cal.shift.downshift_overshoot_rpm * RAD_S_PER_RPM
            prev = s.slip_ref
            s.slip_ref = min(goal, s.slip_ref + s.slip_rate * dt)
            accel_ref = (s.slip_ref - prev) / dt + s.shaft_accel[h_on]
            err = slip_on - s.slip_ref
            _, s.integ = laws.pi_step(err, s.integ, 0.0, cal.shift.slip_ki_nm_rad, dt, 40.0)
            t_off = laws.controlling_clutch_torque_nm(t_e, accel_ref, err, s.integ, cal)
            slip_off = self._slip(inp, s.gear)
            self._set_force(s.gear, laws.force_for_torque_n(t_off, slip_off, cal))
            self._set_force(s.target, 0.0)
            if slip_on >= 0.5 * goal:
                s.force_entry_n = self._force(s.gear)
                s.ramp = 0.0
                self._enter(Phase.TORQUE)
            elif s.t_shift_s > cal.shift.max_shift_time_s:
                self._abort()
            return
        # the on-coming clutch brings the engine to its shaft speed
        s.slip_ref, dslip = laws.slip_reference_step(s.slip_ref, s.slip_rate, dt, cal)
        accel_ref = dslip + s.shaft_accel[h_on]
        err = slip_on - s.slip_ref
        _, s.integ = laws.pi_step(err, s.integ, 0.0, cal.shift.slip_ki_nm_rad, dt, 40.0)
        t_on = laws.controlling_clutch_torque_nm(t_e, accel_ref, err, s.integ, cal)
        f_on = min(laws.force_for_torque_n(t_on, slip_on, cal), cal.shift.oncoming_force_limit_n)
        if abs(slip_on) < cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            f_on = max(f_on, self._force(s.target))      # at lock: never let go again
        self._set_force(s.target, f_on)
        self._set_force(s.gear, 0.0)
        if self._locked(slip_on, dt):
            self._enter(Phase.FINISH)
        elif s.t_shift_s > cal.shift.max_shift_time_s:
            self._abort()

    def _finish(self, inp: TcmInputs, dt: float) -> None:
        s = self.s
        if s.gear != s.target:
            self._set_force(s.gear, 0.0)
        self._ramp_force(s.target, self._clamp_target(inp), dt)
        if s.t_phase_s >= 0.05 or self._force(s.target) >= self._clamp_target(inp):
            s.gear = s.target
            s.kind = ShiftType.NONE
            s.t_since_shift_s = 0.0
            self._enter(Phase.DRIVE)

    def _abort(self) -> None:
        s = self.s
        s.aborted_shifts += 1
        s.target = s.gear
        s.kind = ShiftType.NONE
        s.t_since_shift_s = 0.0
        self._enter(Phase.DRIVE)

    # ---- outputs -----------------------------------------------------------------------------
    def _outputs(self, inp: TcmInputs, lever: Lever) -> TcmOutputs:
        s = self.s
        shifting = s.phase in SHIFTING and s.target != s.gear
        if s.phase is Phase.NEUTRAL:
            cur = Gear.PARK if lever == Lever.P else Gear.NEUTRAL
            tgt = cur
        else:
            cur = Gear(s.gear)
            tgt = Gear(s.target) if shifting else cur
        mode = {Lever.P: DriveMode.P, Lever.R: DriveMode.R, Lever.N: DriveMode.N, Lever.D: DriveMode.D,
                Lever.S: DriveMode.S, Lever.M: DriveMode.M}.get(lever, DriveMode.N)
        return TcmOutputs(
            force_c1_n=s.force_n[0], force_c2_n=s.force_n[1], sync_p1=s.sync[0], sync_p2=s.sync[1],
            current_gear=cur, target_gear=tgt, shift_active=shifting,
            shift_phase=BUS_PHASE[s.phase], shift_type=s.kind if shifting else ShiftType.NONE,
            drive_mode=mode,
            faults={"FaultEngineData": not inp.engine_valid, "FaultVehicleSpeed": not inp.vehicle_valid,
                    "FaultShaftSpeeds": not inp.shafts_valid, "FaultActuatorFeedback": not inp.feedback_valid,
                    "FaultLever": not inp.lever_valid},
        )
