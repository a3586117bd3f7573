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

from dbc.enums import Gear, Lever, DriveMode, RefuseReason, ShiftPhase, ShiftType, TorqueRequestMode

from . import laws, plausibility, thermal
from .calibration import Calibration, load_calibration
from .driver import FORWARD, DriverState, forced_manual_gear, lever_mode, tip_edges, tip_target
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
    sync_force_p1_n: float = 0.0       # shift-fork force per synchronizer (0: the actuator's full force)
    sync_force_p2_n: float = 0.0
    torque_request_mode: TorqueRequestMode = TorqueRequestMode.NONE
    torque_request_nm: float = 0.0
    current_gear: Gear = Gear.PARK
    target_gear: Gear = Gear.PARK
    shift_active: bool = False
    shift_phase: ShiftPhase = ShiftPhase.NONE
    shift_type: ShiftType = ShiftType.NONE
    drive_mode: DriveMode = DriveMode.P
    faults: dict[str, bool] = field(default_factory=dict)
    refused: RefuseReason = RefuseReason.NONE
    clutch_temp_est_c: tuple[float, float] = (20.0, 20.0)
    implausible: tuple[str, ...] = ()  # speed sensors the plausibility monitor has confirmed bad


@dataclass
class TcmState:
    phase: Phase = Phase.NEUTRAL
    gear: int = 0                      # gear whose clutch carries the torque (0: none)
    target: int = 0
    kind: ShiftType = ShiftType.NONE
    t_phase_s: float = 0.0             # time spent in the current phase
    t_shift_s: float = 0.0             # time since the shift was decided
    t_since_shift_s: float = 1e9
    shift_wanted: bool = False         # in DRIVE: the schedule wants another gear (the shift waits)
    force_n: list[float] = field(default_factory=lambda: [0.0, 0.0])   # commanded, C1 and C2
    sync: list[int] = field(default_factory=lambda: [1, 2])            # commanded, P1 and P2
    integ: float = 0.0
    ramp: float = 0.0
    w_ref: float = 0.0
    slip_ref: float = 0.0
    slip_rate: float = 0.0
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
    lock_timer_s: float = 0.0
    force_entry_n: float = 0.0
    shaft_speed_prev: list[float] = field(default_factory=lambda: [0.0, 0.0])
    shaft_accel: list[float] = field(default_factory=lambda: [0.0, 0.0])
    engine_speed_prev: float = 0.0
    engine_accel: float = 0.0
    engine_sample_t_s: float | None = None      # receive time of the samples the derivatives last
    shaft_sample_t_s: float | None = None       #   used (a frame not renewed is no new sample)
    engine_new_at_s: float = 0.0                # the cycle that first used the sample in use
    shaft_new_at_s: float = 0.0
    controlling: int = 0               # gear whose clutch controls the inertia phase
    aborted_shifts: int = 0
    driver: DriverState = field(default_factory=DriverState)
    reverse: bool = False
    manual_target: int = 0             # gear a tip asked for (0: none pending)
    limp: bool = False
    degraded: bool = False             # a cause of limp-home is present now (limp stays for recover_s after)
    engine_valid_s: float = 0.0
    temp_c: list[float] = field(default_factory=lambda: [math.nan, math.nan])
    overheated: bool = False
    request: tuple[TorqueRequestMode, float] = (TorqueRequestMode.NONE, 0.0)
    cut: float = 0.0                   # torque cut in force [N m] (ramped in and out)
    lever_valid_t_s: float = -1e9
    creeping: bool = False
    plaus: plausibility.PlausibilityState = field(default_factory=plausibility.PlausibilityState)
    guard_out_rad_s: float = 0.0       # output speed for the over-speed guards (highest plausible)
    held_s: float = 0.0                # time the gear's clutch has held the engine torque without a break
    limp_limit_nm: float | None = None  # limp-home engine speed limit as a torque limit, while active
    actuator_lag_s: list[float] = field(default_factory=lambda: [0.0, 0.0])   # per clutch: not following
    actuator_expect_n: list[float] = field(default_factory=lambda: [0.0, 0.0])  # what a healthy one reaches


def _sample_time(rx_s: float | None, valid: bool, t_s: float) -> float:
    """When the speed sample in use was taken: its frame's receive time; a lost or substituted
    speed (or inputs without receive times) counts as sampled this cycle."""
    return rx_s if valid and rx_s is not None else t_s


def _sample_gap(t_sample_s: float, t_last_s: float | None, dt: float) -> float:
    """Time from the last sample to a new one (the cycle time for the first)."""
    return dt if t_last_s is None else max(t_sample_s - t_last_s, 1e-4)


class TcmController:
    def __init__(self, cal: Calibration | None = None):
        self.cal = cal or load_calibration()
        self.s = TcmState()
        self._t_last: float | None = None
        #: until the first cycle with every input valid: a TCM (re)started on a moving car may
        #: take over a clutch that is locked (:meth:`_resume`)
        self._fresh = True

    # ------------------------------------------------------------------------------------------
    def update(self, inp: TcmInputs) -> TcmOutputs:
        s, cal = self.s, self.cal
        dt = 0.01 if self._t_last is None else max(inp.t_s - self._t_last, 1e-4)
        self._t_last = inp.t_s
        s.t_phase_s += dt
        s.t_shift_s += dt
        s.t_since_shift_s += dt
        inp = self._plausibility(inp, dt)
        self._estimate_shaft_accel(inp, dt)
        inp = self._age_compensated(inp)
        self._watch_actuators(inp, dt)
        self._thermal(inp, dt)
        self._limp(inp, dt)
        s.request = (TorqueRequestMode.NONE, 0.0)

        # a lost lever frame keeps the last valid position for a while (a short gap must not throw
        # the car into neutral), then the TCM assumes N
        if inp.lever_valid:
            s.lever_valid_t_s = inp.t_s
        held = inp.t_s - s.lever_valid_t_s <= cal.driver.lever_hold_s
        lever = inp.lever if (inp.lever_valid or held) else Lever.N
        v_fwd = inp.omega_out_rad_s * cal.vehicle.output_radius_m_per_rad if inp.shafts_valid \
            else inp.v_vehicle_m_s
        mode, refused = lever_mode(lever, s.driver.mode, v_fwd, cal)
        self._refuse(refused, inp.t_s)
        if self._fresh and inp.engine_valid and inp.shafts_valid and inp.feedback_valid and inp.lever_valid:
            self._fresh = False
            if mode in FORWARD:
                self._resume(inp)
        step = tip_edges(s.driver, inp.tip_up, inp.tip_down)
        if mode not in (*FORWARD, DriveMode.R):
            if s.phase is not Phase.NEUTRAL:
                self._enter(Phase.NEUTRAL)
                s.gear = 0
            self._neutral(inp, dt)
        else:
            reverse = mode == DriveMode.R
            if s.phase is Phase.NEUTRAL or reverse != s.reverse:
                s.reverse = reverse
                s.gear = Gear.REVERSE if reverse else self._start_gear(inp.app, inp)
                s.target = s.gear
                s.force_n = [min(s.force_n[0], 0.0), min(s.force_n[1], 0.0)]
                self._enter(Phase.STANDSTILL)
            if step and not reverse and 1 <= s.gear <= 6:
                self._tip(inp, mode, step)
            if not self._stall_guard(inp):
                handler = getattr(self, "_" + s.phase.name.lower())
                handler(inp, dt)
        s.driver.mode = mode
        self._torque_cut(inp, dt)
        self._limp_speed_limit(inp, dt)
        self._actuator_torque_limit(inp)
        return self._outputs(inp, mode)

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
        limit request, on the engine speed the TCM trusts (the locked input shaft if need be). The
        limit moves at limp.speed_limit_ramp_nm_s from the torque the engine gives: a step would
        set the driveline shuffling."""
        s, cal = self.s, self.cal
        demand = max(inp.torque_demand_nm, 0.0)
        if not s.limp or not s.plaus.engine_known or s.request[0] is not TorqueRequestMode.NONE:
            s.limp_limit_nm = None
            return
        target = laws.speed_limit_torque_nm(inp.omega_engine_rad_s, cal)
        if s.limp_limit_nm is None:
            if target >= demand:
                return
            s.limp_limit_nm = max(min(inp.torque_engine_nm, demand), 0.0)
        rate = cal.limp.speed_limit_ramp_nm_s
        s.limp_limit_nm = laws.rate_limit(s.limp_limit_nm, target, rate, rate, dt)
        if s.limp_limit_nm >= demand:
            s.limp_limit_nm = None                     # the driver asks for less: no limit
            return
        s.request = (TorqueRequestMode.LIMIT, s.limp_limit_nm)

    # ---- driver, signals, heat ---------------------------------------------------------------
    def _clutch_holds(self, inp: TcmInputs) -> bool:
        """The gear's clutch, kept clamped in this phase, holds the engine torque with margin by
        its actual force (plausibility.clutch_holds): it cannot slip."""
        s = self.s
        if s.phase not in (Phase.DRIVE, Phase.PRESELECT) or not 1 <= s.gear <= 7 or not inp.feedback_valid:
            return False
        force = inp.force(shaft_of(s.gear))
        return plausibility.clutch_holds(force, inp.torque_engine_nm, self.cal)

    def _locked_gear(self, inp: TcmInputs, dt: float = 0.0) -> int | None:
        """The gear whose clutch is surely locked now: in a phase where the TCM keeps it clamped,
        its actual force has held the engine torque with margin for plausibility.lock_settle_s
        (the driven plate rings on its damper for a while after a lock), else None. ``dt`` > 0
        advances the hold timer (once per cycle)."""
        s = self.s
        holds = self._clutch_holds(inp)
        if dt > 0.0:
            s.held_s = s.held_s + dt if holds else 0.0
        return s.gear if holds and s.held_s >= self.cal.plausibility.lock_settle_s - 1e-9 else None

    def _plausibility(self, inp: TcmInputs, dt: float) -> TcmInputs:
        """Check the speed sensors against each other, then replace every failed or lost speed
        by its substitute (tcm.plausibility): lost or implausible ABS speed from the output shaft,
        an input shaft from output x ratio, the engine from the locked input shaft."""
        s = self.s
        locked = self._locked_gear(inp, dt)
        plausibility.monitor_step(s.plaus, inp, locked, dt, self.cal)
        sub = plausibility.substitute_speeds(s.plaus, inp, locked, self.cal)
        if sub:
            inp = inp._replace(**sub)
        s.guard_out_rad_s = plausibility.guard_output_speed_rad_s(s.plaus, inp, self.cal)
        return inp

    def _engine_speed_ok(self, inp: TcmInputs) -> bool:
        return inp.engine_valid and not self.s.plaus.failed("engine")

    def _slip_known(self, inp: TcmInputs, gear: int) -> bool:
        """The slip of ``gear``'s clutch is known: the engine speed is measured and plausible, and
        the gear's input shaft is measured or follows from the output speed through the engaged
        gear (the ABS speed when the shaft-speed frame is lost). Then a launch can be controlled,
        in limp-home too."""
        if not self._engine_speed_ok(inp) or not 1 <= gear <= 7:
            return False
        h = shaft_of(gear)
        if inp.shafts_valid and not self.s.plaus.failed(f"input{h}"):
            return True
        return self.s.plaus.output_known and inp.feedback_valid and inp.sync(h) == gear

    def _overrevs(self, gear: int) -> bool:
        """Over-rev guard: the engine would run above downshift_max_engine_rpm in ``gear``."""
        w = plausibility.engine_speed_in_gear_rad_s(self.s.guard_out_rad_s, gear, self.cal)
        return w > self.cal.gearbox.downshift_max_engine_rpm * RAD_S_PER_RPM

    def _guard_shaft_speed(self, gear: int) -> float:
        """Input-shaft speed of ``gear`` from the guard's output speed (highest plausible)."""
        return plausibility.engine_speed_in_gear_rad_s(self.s.guard_out_rad_s, gear, self.cal)

    def _preselect_beside(self, gear: int) -> int:
        """Gear for the free shaft with ``gear`` engaged (table 4.1), never one that would spin
        that shaft past preselect_max_shaft_rpm at the guard's output speed."""
        return preselect_while_driving(gear, self.cal, self._guard_shaft_speed(gear))

    def _start_gear(self, app: float, inp: TcmInputs) -> int:
        """Gear to engage while rolling: by the schedule, but never one that over-revs."""
        g = start_gear(self.cal, app, inp.v_vehicle_m_s)
        if self.s.degraded and not self.s.reverse:
            g = max(g, self.cal.limp.launch_gear)    # limp-home holds the gear it starts in
        while g < 6 and self._overrevs(g):
            g += 1
        return g

    def _refuse(self, reason: RefuseReason, t_s: float) -> None:
        d = self.s.driver
        if reason is not RefuseReason.NONE:
            d.refused = reason
            d.refused_shown_until_s = t_s + 0.5
        elif t_s > d.refused_shown_until_s:
            d.refused = RefuseReason.NONE

    def _tip(self, inp: TcmInputs, mode: DriveMode, step: int) -> None:
        s, cal = self.s, self.cal
        if mode != DriveMode.M:
            s.driver.manual_until_s = inp.t_s + cal.driver.manual_timeout_s
        base = s.manual_target or s.gear
        # engine speed in the base gear from the shaft the current gear turns (not the engine, which
        # may be slipping): what the engine will run at after the shift
        w_base = max(inp.omega_in(shaft_of(s.gear)) * cal.gearbox.overall_ratio[base - 1] / cal.gearbox.overall_ratio[s.gear - 1],
                     self._guard_shaft_speed(base))
        target, reason = tip_target(base, step, w_base, cal)
        self._refuse(reason, inp.t_s)
        if reason is RefuseReason.NONE and target != s.gear:
            s.manual_target = target

    def _manual(self, inp: TcmInputs) -> bool:
        return self.s.driver.mode == DriveMode.M or inp.t_s < self.s.driver.manual_until_s

    def _thermal(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        for h in (0, 1):
            if math.isnan(s.temp_c[h]):
                s.temp_c[h] = inp.ambient_c + cal.thermal.housing_offset_k
            force = inp.force(h + 1)
            if not inp.feedback_valid:
                force = s.force_n[h]
            # without engine or shaft speeds the slip is unknown: only the cooling is modelled then
            known = s.plaus.engine_known and (inp.shafts_valid or s.plaus.output_known)
            slip = inp.omega_engine_rad_s - inp.omega_in(h + 1) if known else 0.0
            s.temp_c[h] = thermal.temperature_step_c(s.temp_c[h], force, slip, inp.ambient_c, dt, cal)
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
                if s.phase is not Phase.LAUNCH:
                    self._abort()
                elif not self._slip_known(inp, s.gear):
                    self._enter(Phase.STANDSTILL)        # else the launch goes on (substitutes)
            s.limp = True
        elif s.limp and s.engine_valid_s >= cal.limp.recover_s:
            s.limp = False

    def _stall_guard(self, inp: TcmInputs) -> bool:
        """Pedal off and the engine pulled toward idle (hard braking, coasting to a stop): open
        every clutch at once, whatever the phase, and wait in the gear that fits the speed."""
        s, cal = self.s, self.cal
        if s.phase in (Phase.STANDSTILL, Phase.LAUNCH) or not s.plaus.engine_known:
            return False
        # the pedal comes with the engine frame: without it (engine speed from the locked shaft)
        # the speed alone decides, else the last pedal seen would hold the clutch into a stall
        pedal = inp.engine_valid and inp.app * 100.0 > cal.launch.app_min_pct
        if inp.omega_engine_rad_s >= cal.launch.disengage_engine_rpm * RAD_S_PER_RPM:
            return False
        if pedal:
            # pedal pressed, the engine pulled below the disengage speed at a crawl (both feet at
            # a stop: a power-on 2-1 locked C1 at 2443 N at 2 km/h against 60 % brake and stalled
            # the engine): the start gear's clutch slips under engine-speed control, as in a launch
            g = self._start_gear(inp.app, inp)
            if inp.v_vehicle_m_s * 3.6 >= cal.creep.max_kmh or inp.sync(shaft_of(g)) != g \
                    or not self._slip_known(inp, g):
                return False
            s.force_n[2 - shaft_of(g)] = 0.0       # the other clutch opens; g's keeps its force
            s.gear = s.target = g
            s.kind = ShiftType.NONE
            self._restart_launch_reference(inp, g)
            self._enter(Phase.LAUNCH)
            return True
        s.force_n = [0.0, 0.0]
        s.gear = self._start_gear(0.0, inp)
        s.target = s.gear
        s.kind = ShiftType.NONE
        self._enter(Phase.STANDSTILL)
        return True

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

    def _actuator_torque_limit(self, inp: TcmInputs) -> None:
        """While the clutch of the gear that should carry the drive does not follow, or while the
        car waits in a gear with its engine speed unknown (engine frame lost: no launch can be
        controlled), ask the engine for no more than clutch.actuator_lost_torque_nm: it would
        flare to the fuel cut against an open clutch, and the clutch would have that much more
        to pull down once it can act again. (The TCM's requests still reach the ECM when only
        the ECM's frames to the TCM are lost.)"""
        s = self.s
        if s.request[0] is not TorqueRequestMode.NONE or not 1 <= s.gear <= 7:
            return
        driving = s.phase in (Phase.LAUNCH, Phase.DRIVE, Phase.FINISH) and self._not_following(s.gear)
        waiting_blind = s.phase is Phase.STANDSTILL and not s.plaus.engine_known
        if driving or waiting_blind:
            s.request = (TorqueRequestMode.LIMIT, self.cal.clutch.actuator_lost_torque_nm)

    def _not_following(self, gear: int) -> bool:
        return self._not_following_h(shaft_of(gear) - 1)

    def _not_following_h(self, h: int) -> bool:
        return self.s.actuator_lag_s[h] >= self.cal.clutch.actuator_lost_s - 1e-9

    def _resume(self, inp: TcmInputs) -> None:
        """Warm start: a TCM (re)started on a moving car (a watchdog reset) whose actuator
        feedback shows a clutch clamped on an engaged forward gear, the engine turning with that
        shaft, takes over there -- DRIVE in that gear, the clutch held at its actual force -- instead
        of opening it and launching again (a flare of a few hundred rpm and a dip in the pull)."""
        s, cal = self.s, self.cal
        for h in (1, 2):
            g = inp.sync(h)
            force = inp.force(h)
            slip = inp.omega_engine_rad_s - inp.omega_in(h)
            if 1 <= g <= 6 and shaft_of(g) == h and force >= cal.clutch.clamp_force_min_n \
                    and abs(slip) < cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
                s.gear = s.target = g
                s.reverse = False
                s.force_n[h - 1] = force
                s.sync = [inp.sync_p1, inp.sync_p2]
                self._enter(Phase.DRIVE)
                return

    # ---- helpers -----------------------------------------------------------------------------
    def _enter(self, phase: Phase) -> None:
        self.s.phase = phase
        self.s.t_phase_s = 0.0
        self.s.integ = 0.0
        self.s.lock_timer_s = 0.0
        self.s.creeping = False

    def _estimate_shaft_accel(self, inp: TcmInputs, dt: float) -> None:
        """Filtered derivatives of the engine and input-shaft speeds, over the samples as they
        came: a frame that was not renewed this cycle (late, jittered on the bus) is no new sample,
        and the next one counts over the time since the last (a stale repeat read as zero
        acceleration, then a double step, used to jolt the launch control near lock-up). A
        substituted or lost speed counts as sampled every cycle."""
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
            g = self._start_gear(0.0, inp)
            other = self._preselect_beside(g)
            s.sync[shaft_of(g) - 1] = g
            s.sync[shaft_of(other) - 1] = other

    def _standstill(self, inp: TcmInputs, dt: float) -> None:
        """Gear selected, clutch open or creeping; launch when the pedal asks for it."""
        s, cal = self.s, self.cal
        g = s.gear
        other = self._preselect_beside(g)       # rolling (a TCM restart, the stall guard) too
        self._set_force(other, 0.0)
        self._select(g)
        self._select(other)
        if inp.sync(shaft_of(g)) != g:
            self._ramp_force(g, 0.0, dt, cal.shift.release_rate_n_s)
            return                                   # wait for the synchronizer
        pedal = inp.app * 100.0 > cal.launch.app_min_pct
        if pedal and s.overheated:
            self._refuse(RefuseReason.CLUTCH_OVER_TEMP, inp.t_s)
        if pedal and inp.engine_valid and inp.engine_running and not s.overheated \
                and (not s.limp or self._slip_known(inp, g)):
            self._restart_launch_reference(inp, g)
            self._enter(Phase.LAUNCH)
            return
        # creep: brake released, pedal off, slow: a small clutch torque moves the car at walking pace
        # the speed limit has a hysteresis (a car rolling at max_kmh made the creep force chatter on
        # and off, 0-180 N every 0.18 s), and a creep that ends by speed alone ramps out as gently
        # as it came in; braking or the pedal release it at once
        slow = inp.v_vehicle_m_s * 3.6 < cal.creep.max_kmh + (cal.creep.hysteresis_kmh if s.creeping else 0.0)
        allowed = (not pedal and not inp.brake_pressed and slow
                   and not s.limp and not s.overheated and inp.engine_running)
        # start only while the shaft is well below the engine (never drag a locked engine below
        # idle), then hold the creep force, locked or not, until the driver brakes or accelerates
        s.creeping = allowed and (s.creeping or self._slip(inp, g) > cal.creep.start_slip_rpm * RAD_S_PER_RPM)
        target = cal.creep.torque_nm / cal.clutch.torque_per_force_slip_nm_n if s.creeping else 0.0
        by_speed = not slow and not pedal and not inp.brake_pressed
        self._set_force(g, laws.rate_limit(self._force(g), target, cal.creep.ramp_n_s,
                                           cal.creep.ramp_n_s if by_speed else cal.shift.release_rate_n_s, dt))

    def _restart_launch_reference(self, inp: TcmInputs, gear: int) -> None:
        """The launch's engine-speed reference starts at the engine, its acceleration at the shaft's
        (what a final approach begun at once would follow)."""
        s = self.s
        s.w_ref = inp.omega_engine_rad_s
        s.slip_ref = 0.0
        s.launch_accel = s.launch_shaft_accel = s.shaft_accel[shaft_of(gear) - 1]
        s.launch_app = inp.app
        s.tip_out = False
        s.tip_in = False
        s.launch_factor = self.cal.thermal.warning_launch_speed_factor if self._warm() else 1.0
        s.rollback_nm = 0.0
        s.closing = False

    def _launch(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        g = s.gear
        if inp.app * 100.0 <= cal.launch.app_min_pct or not self._slip_known(inp, g):
            self._enter(Phase.STANDSTILL)
            return
        if self._not_following(g):
            # the clutch does not follow (commands lost, actuator without power): the engine flares
            # meanwhile. Restart the reference from it, as at a launch's start, so that the engine
            # is brought down along the reference when the actuator is back, not by a wound-up PI
            # slamming the clutch shut (measured: +10.8 m/s^2 on a hill launch)
            self._restart_launch_reference(inp, g)
            s.integ = 0.0
        slip = self._slip(inp, g)
        w_ref_prev = s.w_ref
        warm = self._warm()
        app_eff = inp.app
        # the thermal warning lowers the target speed; coming on mid-launch it does so gradually: a
        # step took the reference down at eq. 4.1's rate at once, the feed-forward's J_e x a with it
        # (hill_launches' 9th launch: +550 N in a cycle, 45 m/s^3)
        rate = cal.thermal.warning_factor_rate_per_s
        s.launch_factor = laws.rate_limit(s.launch_factor, cal.thermal.warning_launch_speed_factor if warm else 1.0,
                                          rate, rate, dt)
        factor = s.launch_factor
        target = laws.launch_target_speed_rad_s(app_eff, cal) * factor
        h = shaft_of(g)
        # the shaft's mean acceleration, not the ringing of the driveline (which the clutch command
        # would feed back through the final approach's references)
        s.launch_shaft_accel = laws.low_pass(s.launch_shaft_accel, s.shaft_accel[h - 1], dt,
                                             cal.launch.close_accel_filter_s)
        # ABS speed is a magnitude; the output shaft's sign says which way the car rolls
        v_signed = math.copysign(inp.v_vehicle_m_s, inp.omega_out_rad_s) if inp.omega_out_rad_s else inp.v_vehicle_m_s
        s.rollback_nm = laws.rollback_hold_step(s.rollback_nm, v_signed, s.reverse, dt, cal)
        floor = laws.launch_min_torque_nm(v_signed, s.reverse, cal, s.rollback_nm, inp.torque_engine_nm)
        # the final approach only where a lock leaves the engine turning: a launch begun at a crawl
        # with the engine pulled low (the stall guard's hand-over) closed its 250 rpm at once
        closing = s.closing or (slip <= cal.launch.close_slip_rpm * RAD_S_PER_RPM
                                and inp.omega_in(h) >= cal.launch.close_min_shaft_rpm * RAD_S_PER_RPM)
        if closing:
            # eq. 4.2, the final approach: the engine's acceleration reference goes from what it
            # was to the shaft's along a minimum-jerk slip path, and the speed reference integrates
            # it, drawn towards shaft + slip reference only over close_track_s. A reference that
            # followed the measured shaft speed cycle by cycle fed its ringing on the driveline
            # (+-40 rpm near the lock) back to the clutch through the PI, and one cycle of loop
            # delay made that loop ring up (the lock at 54.7 m/s^3)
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
            # reference that ran ahead (the engine's torque still building as the pedal comes in,
            # or too little of it at a low pedal) left the engine lagging and the PI then took it
            # in a rush (Case 1's pull-away: 31.8 m/s^3, now 17.5, its launch heat 22.3 -> 18.5 kJ)
            accel_max = max(0.0, inp.torque_engine_nm - floor) / cal.model.engine_inertia_kgm2
            s.w_ref = laws.launch_speed_reference(s.w_ref, target, dt, cal, accel_max)
        # a tip-out: the pedal fell and eq. 4.1 brings the reference down to the lower target. The
        # engine comes down by its own falling torque; the reference follows it (not ahead of it,
        # which the PI and the feed-forward would answer by clamping the clutch harder: the car
        # surged as the driver lifted off, +1.6 m/s^2 in 40 ms in the reverse launch). Not after a
        # restart: a flared engine is brought down along the reference, by the clutch.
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
        integ_prev = s.integ
        err = inp.omega_engine_rad_s - s.w_ref
        _, s.integ = laws.pi_step(err, s.integ, 0.0, cal.launch.ki_nm_rad, dt, 150.0)
        torque = (inp.torque_engine_nm - cal.model.engine_inertia_kgm2 * accel_ref
                  + cal.launch.kp_nm_s_rad * err + s.integ)
        if torque < floor:
            torque = floor
            if err < 0.0:
                # the floor holds the clutch, not the PI: its integral must not wind up below it
                # (on a 12 % hill at 40 % pedal it reached -150 N m in the 1.6 s the engine lagged
                # its reference, so the engine flared 300 rpm past its target before the clutch
                # took it, and then the clutch took it at once: 33 -> 85 N m in 0.1 s, a lurch)
                s.integ = integ_prev
        force = laws.force_for_torque_n(torque, slip, cal)
        if tip_out and force > self._force(g):
            force = self._force(g)                       # the clutch never clamps harder in a tip-out
            s.integ = integ_prev
        if s.tip_in and not closing:
            # a tip-in: eq. 4.1's reference speeds up towards the higher target and its feed-forward
            # J_e x a asked the clutch to let go for the engine to follow (30 -> 70 % at 1.5 s: 640
            # -> 245 N, the car slowed before it surged, 45 m/s^3). The clutch keeps what it has:
            # the engine's extra torque speeds it up, until the PI asks for more than that
            if force < self._force(g):
                force = self._force(g)
                s.integ = integ_prev
            else:
                s.tip_in = False
        if closing and abs(slip) < cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            force = max(force, self._force(g))           # at lock: never let go again
        self._set_force(g, force)
        if self._locked(slip, dt) and closing:
            self._enter(Phase.FINISH)
            s.target = g
            s.kind = ShiftType.NONE

    def _wanted_gear(self, inp: TcmInputs) -> int:
        s, cal = self.s, self.cal
        g = s.gear
        if s.reverse or not 1 <= g <= 6:
            return g
        if self._manual(inp):
            return s.manual_target or forced_manual_gear(g, inp.omega_engine_rad_s, cal)
        table = cal.schedule_sport if s.driver.mode == DriveMode.S else cal.schedule
        want = desired_gear(cal, g, inp.app, inp.v_vehicle_m_s, table)
        if want > g and inp.brake_pressed and cal.schedule.inhibit_upshift_braking:
            return g              # braking: the car slows, an upshift now would be undone at once
        return want

    def _drive(self, inp: TcmInputs, dt: float) -> None:
        s, cal = self.s, self.cal
        g = s.gear
        # a clutch that should be locked but slips (actuator lost its power and came back, the
        # torque outgrew the clamp): re-engage it under engine-speed control, as at launch. A clutch
        # whose actual force holds the torque with margin cannot slip: a speed difference then is a
        # sensor error, for the plausibility monitor
        slipping = abs(self._slip(inp, g)) > cal.clutch.unlock_slip_rpm * RAD_S_PER_RPM and inp.shafts_valid \
            and not self._clutch_holds(inp)
        s.lock_timer_s = s.lock_timer_s + dt if slipping else 0.0
        if s.lock_timer_s >= cal.clutch.unlock_confirm_s and not s.limp and inp.engine_valid:
            if inp.app * 100.0 > cal.launch.app_min_pct:
                self._restart_launch_reference(inp, g)
                self._enter(Phase.LAUNCH)
            else:
                self._enter(Phase.STANDSTILL)
            return
        self._ramp_force(g, cal.limp.clamp_force_n if s.limp else self._clamp_target(inp), dt)
        other = self._preselect_beside(g)
        want = self._wanted_gear(inp)
        s.shift_wanted = want != g    # a preselection now is for a shift that waits: at the shift's force
        if 1 <= g < 6 and want > g:
            other = g + 1             # the schedule already wants the next gear: preselect it now
        if inp.sync(shaft_of(other)) == other or self._force(other) == 0.0:
            self._set_force(other, 0.0)
            self._select(other)
        if s.limp or not (inp.engine_valid and inp.shafts_valid and inp.feedback_valid):
            return                                        # no shift decisions on missing data
        if s.plaus.pending():
            return                                        # nor while the speed signals disagree
        if s.t_since_shift_s < cal.schedule.min_time_in_gear_s:
            return
        if want < g and self._overrevs(g - 1):
            return                     # over-rev guard: whatever asked for it, no such downshift
        if want != g:
            s.manual_target = 0
            self._start_shift(inp, g + (1 if want > g else -1))

    def _start_shift(self, inp: TcmInputs, target: int) -> None:
        s, cal = self.s, self.cal
        s.target = target
        s.t_shift_s = 0.0
        s.shift_wanted = False        # back in DRIVE after it, the next preselection is gentle again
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
            corr, s.integ = laws.pi_step(err, s.integ, cal.shift.slip_kp_nm_s_rad, cal.shift.slip_ki_nm_rad,
                                         dt, 60.0)
            # feed-forward: the rest of the engine torque; correction: more force when the slip runs
            # above its target, less when below (it must stay positive: no negative torque)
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
            t_ip = laws.inertia_time_s(inp.app, cal)
            if cal.intervention.enabled:      # the blip lets the engine flare faster
                t_ip *= cal.intervention.downshift_inertia_time_factor
            s.slip_rate = max(goal - slip_on, 0.0) / t_ip
        else:
            s.slip_ref = slip_on
            t_ip = laws.inertia_time_s(inp.app, cal)
            if s.kind in (ShiftType.POWER_OFF_UPSHIFT, ShiftType.POWER_OFF_DOWNSHIFT):
                t_ip = cal.shift.inertia_time_poweroff_s
            elif cal.intervention.enabled:
                t_ip *= cal.intervention.inertia_time_factor
            if self._warm():
                t_ip *= cal.thermal.warning_inertia_time_factor      # hot clutch: shorter slip phases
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
            if cal.intervention.enabled:      # blip: the engine flares faster, the off-going slips less
                s.request = (TorqueRequestMode.RAISE, max(inp.torque_demand_nm, 0.0) + cal.intervention.downshift_blip_nm)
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
        if (cal.intervention.enabled or self._warm()) and s.kind is ShiftType.POWER_ON_UPSHIFT:
            # torque cut (Goetz 2005), also forced on when the clutch is hot: the engine gives up exactly the torque that decelerates its own
            # inertia, so the on-coming clutch keeps carrying the driver's torque: no hump in the
            # inertia phase, no dip at lock; ramped in here, ramped out after lock in _torque_cut()
            demand = max(inp.torque_demand_nm, 0.0)
            want = min(cal.model.engine_inertia_kgm2 * max(-accel_ref, 0.0), cal.intervention.upshift_cut_fraction * demand)
            step = cal.intervention.upshift_cut_fraction * demand * dt / cal.intervention.cut_ramp_s
            s.cut = min(want, s.cut + step) if want > s.cut else want
        elif cal.intervention.enabled and s.kind is ShiftType.POWER_OFF_DOWNSHIFT and slip_on < 0.0:
            s.request = (TorqueRequestMode.RAISE, cal.intervention.poweroff_blip_nm)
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
        """On-coming locked: raise it to the clamp force at the actuator's pace, then drive on.
        A torque cut stays until the clamp is there (released in _torque_cut afterwards)."""
        s, cal = self.s, self.cal
        if s.gear != s.target:
            self._set_force(s.gear, 0.0)
        target = self._clamp_target(inp)
        rate = cal.clutch.finish_ramp_n_s
        self._set_force(s.target, laws.rate_limit(self._force(s.target), target, rate, rate, dt))
        if self._force(s.target) >= target or s.t_phase_s >= 0.3:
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
    def _outputs(self, inp: TcmInputs, mode: DriveMode) -> TcmOutputs:
        s, cal = self.s, self.cal
        shifting = s.phase in SHIFTING and s.target != s.gear
        if s.phase is Phase.NEUTRAL:
            cur = Gear.PARK if mode == DriveMode.P else Gear.NEUTRAL
            tgt = cur
        else:
            cur = Gear(s.gear)
            tgt = Gear(s.target) if shifting else cur
        hot = max(s.temp_c)
        bad = s.plaus.failed_set()
        fork_n = laws.sync_fork_force_n(s.phase is Phase.DRIVE and not s.shift_wanted, cal)
        return TcmOutputs(
            force_c1_n=s.force_n[0], force_c2_n=s.force_n[1], sync_p1=s.sync[0], sync_p2=s.sync[1],
            sync_force_p1_n=fork_n, sync_force_p2_n=fork_n,
            torque_request_mode=s.request[0], torque_request_nm=s.request[1],
            current_gear=cur, target_gear=tgt, shift_active=shifting,
            shift_phase=BUS_PHASE[s.phase], shift_type=s.kind if shifting else ShiftType.NONE,
            drive_mode=DriveMode.LIMP_HOME if s.limp else mode,
            # a flag means the data is unusable: its message lost (E2E or timeout) or, for the
            # speeds, the value implausible (tcm.plausibility)
            faults={"FaultEngineData": not inp.engine_valid or "engine" in bad,
                    "FaultVehicleSpeed": not inp.vehicle_valid or "vehicle" in bad,
                    "FaultShaftSpeeds": not inp.shafts_valid or bool(bad & {"input1", "input2", "output"}),
                    "FaultActuatorFeedback": not inp.feedback_valid,
                    "FaultLever": not inp.lever_valid, "LimpHome": s.limp,
                    "FaultClutchTempWarning": hot > cal.thermal.warning_c,
                    "FaultClutchTempCritical": s.overheated},
            refused=s.driver.refused,
            clutch_temp_est_c=(s.temp_c[0], s.temp_c[1]),
            implausible=tuple(sorted(bad)),
        )
