"""The TCM's cycle: validated inputs -> driver intent -> strategy -> launch or shift control ->
protection -> outputs. ``TcmController(cal).update(inputs) -> TcmOutputs``, no I/O.

Components, each owning its state (``.s``, a small dataclass) and called with what it needs:

- ``signals`` (tcm.signals.SignalValidation): plausibility, substitutes, sample ages, shaft
  accelerations; returns the validated inputs the rest of the cycle uses.
- ``adaptation`` (tcm.adaptation.FrictionAdaptation): the clutches' learned friction.
- ``strategy`` (tcm.strategy.Strategy) with its ``road`` load estimate (tcm.roadload): schedule,
  preselection, target gear.
- ``protection`` (tcm.protection.Protection): heat, limp-home, actuator watch, torque limits.
- ``driver`` (tcm.driver.DriverIntent): lever, mode, tips, refusals.
- ``launch`` (tcm.launch.LaunchControl, with tcm.coast): STANDSTILL, LAUNCH, the stall guard.
- ``shift`` (tcm.shifting.ShiftControl, with tcm.guards): DRIVE and a shift's phases.

What they share is owned here and passed explicitly: the phase state ``s``
(tcm.state.TcmState: phase, gear, target, timers), written by launch and shift control in their
phase transitions and by this controller when the drive mode changes; and the actuator command
``cmd`` (tcm.state.ActuatorCommand: clutch forces, synchronizer targets, torque request, torque
cut). Each cycle ``cmd.request`` is cleared, the one phase that runs (or the stall guard, or a
shift's actuator guard, which pre-empt it) writes the forces, synchronizers and maybe a request,
and protection's limits (``limit_torque``) come last; ``cmd`` as it stands then is sent. The
running phase is chosen by an explicit match over :class:`~tcm.state.Phase`
(``_step_phase``). Control laws are small pure functions in tcm.laws; calibration is data
(tcm.calibration).
"""
from __future__ import annotations

from dbc.enums import Gear, DriveMode, ShiftType, TorqueRequestMode

from . import laws
from .adaptation import FrictionAdaptation
from .calibration import Calibration, load_calibration
from .driver import DRIVING, FORWARD, DriverIntent
from .inputs import TcmInputs
from .launch import LaunchControl
from .phase import enter_phase
from .protection import Protection
from .schedule import shaft_of
from .shifting import ShiftControl
from .signals import SignalValidation
from .state import BUS_PHASE, SHIFTING, ActuatorCommand, Phase, TcmOutputs, TcmState
from .strategy import Strategy

__all__ = ["BUS_PHASE", "SHIFTING", "Phase", "TcmController", "TcmOutputs", "TcmState"]

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


class TcmController:
    """The TCM's cycle (:meth:`update`): the components, the phase state and the actuator command
    they share, and the arbitration between them."""

    def __init__(self, cal: Calibration | None = None):
        cal = self.cal = cal or load_calibration()
        self.adaptation = FrictionAdaptation(cal)
        self.signals = SignalValidation(cal, self.adaptation)
        self.driver = DriverIntent(cal, self.signals)
        self.protection = Protection(cal)
        self.strategy = Strategy(cal, self.signals, self.driver, self.protection)
        self.s = TcmState()
        self.cmd = ActuatorCommand()
        parts = (cal, self.s, self.cmd, self.signals, self.adaptation, self.protection, self.strategy, self.driver)
        self.launch = LaunchControl(*parts)
        self.shift = ShiftControl(*parts, launch=self.launch)
        self._t_last: float | None = None
        #: until the first cycle with every input valid: a TCM (re)started on a moving car may
        #: take over a clutch that is locked (:meth:`_resume`)
        self._fresh = True

    # ------------------------------------------------------------------------------------------
    def update(self, inp: TcmInputs) -> TcmOutputs:
        s, cal, cmd = self.s, self.cal, self.cmd
        dt = 0.01 if self._t_last is None else max(inp.t_s - self._t_last, 1e-4)
        self._t_last = inp.t_s
        s.t_phase_s += dt
        s.t_shift_s += dt
        s.t_since_shift_s += dt
        # validated inputs, and what is estimated from them
        inp = self.signals.update(inp, dt, s.phase, s.gear, cmd.request)
        sig = self.signals.s
        plaus = sig.plaus
        prot = self.protection
        self.adaptation.update(inp, s.phase, prot.s.limp, plaus, dt)
        self.strategy.road.update(inp, sig.gear_locked, s.phase, s.gear, s.reverse, prot.s.limp, dt)
        # protection's judgement of the actuators, the heat and whether slip control is possible
        prot.watch_actuators(inp, cmd.force_n, dt)
        prot.thermal(inp, cmd.force_n, self.adaptation.s.friction_ratio, plaus, dt)
        degraded_changed, limp_begins = prot.update_limp(inp, self.signals.engine_speed_ok(inp), plaus, dt)
        if degraded_changed and s.phase is Phase.STANDSTILL and not s.reverse:
            s.gear = self.strategy.start_gear(0.0, inp, s.reverse)     # waiting to launch: limp's gear, or back
        if limp_begins:
            if s.phase is Phase.LAUNCH:
                self.launch.limp_begins(inp)
            elif s.phase in SHIFTING:
                self.shift.limp_begins(inp)
        cmd.request = (TorqueRequestMode.NONE, 0.0)
        # the driver's intent
        v_fwd = inp.omega_out_rad_s * cal.vehicle.output_radius_m_per_rad if inp.shafts_valid \
            else inp.v_vehicle_m_s
        mode, step = self.driver.update(inp, v_fwd)
        if self._fresh and inp.engine_valid and inp.shafts_valid and inp.feedback_valid and inp.lever_valid:
            self._fresh = False
            if mode in FORWARD:
                self._resume(inp)
        # the phase that runs
        if mode not in DRIVING:
            if s.phase is not Phase.NEUTRAL:
                enter_phase(s, Phase.NEUTRAL, self.adaptation)
                s.gear = 0
            self._neutral(inp, dt)
        else:
            reverse = mode == DriveMode.R
            if s.phase is Phase.NEUTRAL or reverse != s.reverse:
                s.reverse = reverse
                s.gear = Gear.REVERSE if reverse else self.strategy.start_gear(inp.app, inp, s.reverse)
                s.target = s.gear
                cmd.force_n = [min(cmd.force_n[0], 0.0), min(cmd.force_n[1], 0.0)]
                enter_phase(s, Phase.STANDSTILL, self.adaptation)
            if step and not reverse and 1 <= s.gear <= 6:
                self.driver.tip(inp, mode, step, s.gear)
            if not self.launch.stall_guard(inp) and not self.shift.actuator_lost(inp):
                self._step_phase(inp, dt)
        self.driver.take_mode(mode)
        # protection's torque limits on the request the phase left
        prot.limit_torque(inp, s.phase, s.gear, cmd, plaus, dt)
        return self._outputs(inp, mode)

    def _step_phase(self, inp: TcmInputs, dt: float) -> None:
        """The running phase's step: which component runs in which phase. A match, not a table of
        bound methods: a table of the controller's own would be a reference cycle, which a run must
        not leave behind (the lockstep runner freezes the heap; tests/test_runner_heap.py)."""
        launch, shift = self.launch, self.shift
        match self.s.phase:
            case Phase.DRIVE:
                shift.step_drive(inp, dt)
            case Phase.PRESELECT:
                shift.step_preselect(inp, dt)
            case Phase.RELEASE:
                shift.step_release(inp, dt)
            case Phase.TORQUE:
                shift.step_torque(inp, dt)
            case Phase.INERTIA:
                shift.step_inertia(inp, dt)
            case Phase.FINISH:
                shift.step_finish(inp, dt)
            case Phase.STANDSTILL:
                launch.step_standstill(inp, dt)
            case Phase.LAUNCH:
                launch.step_launch(inp, dt)
            case Phase.NEUTRAL:
                self._neutral(inp, dt)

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
                enter_phase(s, Phase.DRIVE, self.adaptation)
                return

    # ---- the phase the controller runs itself ---------------------------------------------------
    def _neutral(self, inp: TcmInputs, dt: float) -> None:
        """P or N: both clutches open at the release rate; then the gear that fits the speed and
        its neighbour are selected, ready for D (1st and 2nd at rest)."""
        cmd = self.cmd
        rate = self.cal.shift.release_rate_n_s
        for h in (0, 1):
            cmd.force_n[h] = laws.rate_limit(cmd.force_n[h], 0.0, rate, rate, dt)
        if max(cmd.force_n) == 0.0:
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
        # pedal off (a coast engagement waits, unhurried): the synchronizers move gently there
        rolling = s.phase is Phase.STANDSTILL and inp.v_vehicle_m_s * 3.6 > cal.creep.max_kmh \
            and inp.app * 100.0 <= cal.launch.app_min_pct
        fork_n = laws.sync_fork_force_n((s.phase is Phase.DRIVE and not self.shift.s.shift_wanted) or rolling, cal)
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
