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

Layout: this module runs the cycle and holds the helpers; the phases' handlers are in
`tcm.launch` (STANDSTILL, LAUNCH, the stall guard), `tcm.coast` (the coast engagement, run as
LAUNCH) and `tcm.shifting` (DRIVE and a shift's phases, skip downshifts), the friction adaptation in `tcm.adaptation`, the torque cut, limp-home, thermal
protection and actuator watch in `tcm.guards`; `tcm.state` has the phases, the state and the
outputs.
"""
from __future__ import annotations

from dbc.enums import Gear, DriveMode, ShiftType, TorqueRequestMode

from . import laws
from .calibration import Calibration, load_calibration
from .coast import CoastEngagement
from .driver import DRIVING, FORWARD, DriverIntent
from .guards import Guards
from .inputs import TcmInputs
from .signals import SignalValidation, locked_torque_nm
from .strategy import Strategy
from .protection import Protection
from .adaptation import FrictionAdaptation
from .launch import LaunchPhases
from .schedule import shaft_of
from .shifting import ShiftPhases
from .state import BUS_PHASE, SHIFTING, ActuatorCommand, Phase, TcmOutputs, TcmState

_LIMP_TAKES_OVER = SHIFTING | {Phase.LAUNCH}      # the phases limp-home's beginning acts on

__all__ = ["BUS_PHASE", "SHIFTING", "Phase", "TcmController", "TcmOutputs", "TcmState"]

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


class TcmController(LaunchPhases, CoastEngagement, ShiftPhases, Guards):
    """The TCM's cycle (:meth:`update`), its signal handling and helpers; the phases of
    standstill and launch are in tcm/launch.py, those of driving and shifting in tcm/shifting.py,
    the friction adaptation in tcm/adaptation.py, the guards (torque cut, limp-home, heat,
    actuator watch) in tcm/guards.py."""

    def __init__(self, cal: Calibration | None = None):
        self.cal = cal or load_calibration()
        self.adaptation = FrictionAdaptation(self.cal)
        self.signals = SignalValidation(self.cal, self.adaptation)
        self.driver = DriverIntent(self.cal, self.signals)
        self.s = TcmState(adaptation=self.adaptation.s)
        self.cmd = ActuatorCommand()
        self.protection = Protection(self.cal)
        self.strategy = Strategy(self.cal, self.signals, self.driver, self.protection)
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
        inp = self.signals.update(inp, dt, s.phase, s.gear, self.cmd.request)
        sig = self.signals.s
        plaus = sig.plaus
        prot = self.protection
        self.adaptation.update(inp, s.phase, prot.s.limp, plaus, dt)
        self.strategy.road.update(inp, sig.gear_locked, s.phase, s.gear, s.reverse, prot.s.limp, dt)
        prot.watch_actuators(inp, self.cmd.force_n, dt)
        prot.thermal(inp, self.cmd.force_n, self.adaptation.s.friction_ratio, plaus, dt)
        degraded_changed, limp_begins = prot.update_limp(inp, self.signals.engine_speed_ok(inp), plaus, dt)
        if degraded_changed and s.phase is Phase.STANDSTILL and not s.reverse:
            s.gear = self.strategy.start_gear(0.0, inp, s.reverse)          # waiting to launch: limp's gear, or back
        if limp_begins and s.phase in _LIMP_TAKES_OVER:
            self._limp_takes_over(inp)
        self.cmd.request = (TorqueRequestMode.NONE, 0.0)

        v_fwd = inp.omega_out_rad_s * cal.vehicle.output_radius_m_per_rad if inp.shafts_valid \
            else inp.v_vehicle_m_s
        mode, step = self.driver.update(inp, v_fwd)
        if self._fresh and inp.engine_valid and inp.shafts_valid and inp.feedback_valid and inp.lever_valid:
            self._fresh = False
            if mode in FORWARD:
                self._resume(inp)
        if mode not in DRIVING:
            if s.phase is not Phase.NEUTRAL:
                self._enter(Phase.NEUTRAL)
                s.gear = 0
            self._neutral(inp, dt)
        else:
            reverse = mode == DriveMode.R
            if s.phase is Phase.NEUTRAL or reverse != s.reverse:
                s.reverse = reverse
                s.gear = Gear.REVERSE if reverse else self.strategy.start_gear(inp.app, inp, s.reverse)
                s.target = s.gear
                self.cmd.force_n = [min(self.cmd.force_n[0], 0.0), min(self.cmd.force_n[1], 0.0)]
                self._enter(Phase.STANDSTILL)
            if step and not reverse and 1 <= s.gear <= 6:
                self.driver.tip(inp, mode, step, s.gear)
            if not self._stall_guard(inp) and not self._shift_actuator_lost(inp):
                handler = getattr(self, "_" + s.phase.name.lower())
                handler(inp, dt)
        self.driver.take_mode(mode)
        prot.limit_torque(inp, s.phase, s.gear, self.cmd, plaus, dt)
        return self._outputs(inp, mode)

    # ---- driver, signals, heat ---------------------------------------------------------------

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
                self.cmd.force_n[h - 1] = force
                self.cmd.sync = [inp.sync_p1, inp.sync_p2]
                self._enter(Phase.DRIVE)
                return

    # ---- helpers -----------------------------------------------------------------------------
    def _enter(self, phase: Phase) -> None:
        self.s.phase = phase
        # what the adaptation learned counts from the next phase on: a k-factor that moved under
        # the launch's or a shift's closed loop would move its force for the same torque mid-way
        self.adaptation.take_in_use()
        self.s.t_phase_s = 0.0
        self.s.integ = 0.0
        self.s.lock_timer_s = 0.0
        self.s.creeping = False
        self.s.coast_engage = False          # set again by _begin_coast_engage after its _enter
        if phase is not Phase.DRIVE:
            self.s.limp_hold_s = 0.0       # limp's open-loop inertia phase (_limp_inertia_hold) is DRIVE's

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
        self.cmd.force_n[shaft_of(gear) - 1] = min(max(force, 0.0), self.cal.clutch.clamp_force_max_n)

    def _force(self, gear: int) -> float:
        return self.cmd.force_n[shaft_of(gear) - 1]

    def _select(self, gear: int) -> None:
        self.cmd.sync[shaft_of(gear) - 1] = gear

    def _clamp_target(self, inp: TcmInputs, gear: int) -> float:
        return laws.clamp_force_n(max(locked_torque_nm(inp, gear, self.cal), inp.torque_demand_nm), self.cal,
                                  self.adaptation.static_ratio(gear))

    def _ramp_force(self, gear: int, target: float, dt: float, rate_down: float | None = None) -> None:
        rate = self.cal.clutch.clamp_ramp_n_s
        self._set_force(gear, laws.rate_limit(self._force(gear), target, rate, rate_down or rate, dt))

    # ---- phases ------------------------------------------------------------------------------
    def _neutral(self, inp: TcmInputs, dt: float) -> None:
        cmd = self.cmd
        rate = self.cal.shift.release_rate_n_s
        for h in (0, 1):
            cmd.force_n[h] = laws.rate_limit(cmd.force_n[h], 0.0, rate, rate, dt)
        if max(cmd.force_n) == 0.0:
            # ready for D: the gear that fits the speed and its neighbour (1st and 2nd at rest)
            g = self.strategy.start_gear(0.0, inp, self.s.reverse)
            other = self.strategy.preselect_beside(g)
            cmd.sync[shaft_of(g) - 1] = g
            cmd.sync[shaft_of(other) - 1] = other

    # ---- outputs -----------------------------------------------------------------------------
    def _outputs(self, inp: TcmInputs, mode: DriveMode) -> TcmOutputs:
        s, cal, cmd, prot = self.s, self.cal, self.cmd, self.protection.s
        shifting = s.phase in SHIFTING and s.target != s.gear
        if s.phase is Phase.NEUTRAL:
            cur = Gear.PARK if mode == DriveMode.P else Gear.NEUTRAL
            tgt = cur
        else:
            cur = Gear(s.gear)
            tgt = Gear(s.target) if shifting else cur
        hot = max(prot.temp_c)
        bad = self.signals.s.plaus.failed_set()
        # nothing waits for a gear in DRIVE with no shift wanted, nor in STANDSTILL rolling with the
        # pedal off (a coast engagement waits, unhurried): there a gear changed at the full force as
        # the rolling gear stepped down gave -0.83 m/s^2 for a few cycles at 53 km/h
        rolling = s.phase is Phase.STANDSTILL and inp.v_vehicle_m_s * 3.6 > cal.creep.max_kmh \
            and inp.app * 100.0 <= cal.launch.app_min_pct
        fork_n = laws.sync_fork_force_n((s.phase is Phase.DRIVE and not s.shift_wanted) or rolling, cal)
        return TcmOutputs(
            force_c1_n=cmd.force_n[0], force_c2_n=cmd.force_n[1], sync_p1=cmd.sync[0], sync_p2=cmd.sync[1],
            sync_force_p1_n=fork_n, sync_force_p2_n=fork_n,
            torque_request_mode=cmd.request[0], torque_request_nm=cmd.request[1],
            current_gear=cur, target_gear=tgt, shift_active=shifting,
            shift_phase=BUS_PHASE[s.phase], shift_type=s.kind if shifting else ShiftType.NONE,
            drive_mode=DriveMode.LIMP_HOME if prot.limp else mode,
            # a flag means the data is unusable: its message lost (E2E or timeout) or, for the
            # speeds, the value implausible (tcm.plausibility)
            faults={"FaultEngineData": not inp.engine_valid or bool(bad & {"engine", "engine_torque"}),
                    "FaultVehicleSpeed": not inp.vehicle_valid or "vehicle" in bad,
                    "FaultShaftSpeeds": not inp.shafts_valid or bool(bad & {"input1", "input2", "output"}),
                    "FaultActuatorFeedback": not inp.feedback_valid,
                    "FaultLever": not inp.lever_valid, "LimpHome": prot.limp,
                    "FaultClutchTempWarning": hot > cal.thermal.warning_c,
                    "FaultClutchTempCritical": prot.overheated},
            refused=self.driver.s.refused,
            clutch_temp_est_c=(prot.temp_c[0], prot.temp_c[1]),
            implausible=tuple(sorted(bad)),
        )
