"""What launch control and shift control share: the phase they hand each other, and the helpers
both use on it and on the actuator command.

The phase state (:class:`~tcm.state.TcmState`: phase, gear, target, shift type, phase timers,
the running phase's PI integral and lock timer) is owned by the controller; the launch and shift
control each write it only through their own phase transitions (:func:`enter_phase`), and write
the clutch forces and synchronizer targets of the :class:`~tcm.state.ActuatorCommand` only in the
step the controller gives them.
"""
from __future__ import annotations

from . import laws
from .adaptation import FrictionAdaptation
from .calibration import Calibration
from .driver import DriverIntent
from .inputs import TcmInputs
from .protection import Protection
from .schedule import shaft_of
from .signals import SignalValidation, locked_torque_nm
from .state import ActuatorCommand, Phase, TcmState
from .strategy import Strategy

RAD_S_PER_RPM = laws.RAD_S_PER_RPM


def enter_phase(p: TcmState, phase: Phase, adaptation: FrictionAdaptation) -> None:
    """Enter ``phase``: its timer, PI integral and lock timer start at zero, and what is scoped to
    a phase ends (creep, a coast engagement, limp-home's open-loop inertia phase outside DRIVE)."""
    p.phase = phase
    # what the adaptation learned counts from the next phase on: a k-factor that moved under
    # the launch's or a shift's closed loop would move its force for the same torque mid-way
    adaptation.take_in_use()
    p.t_phase_s = 0.0
    p.integ = 0.0
    p.lock_timer_s = 0.0
    p.creeping = False
    p.coast_engage = False          # set again by _begin_coast_engage after its entry
    if phase is not Phase.DRIVE:
        p.limp_hold_s = 0.0       # limp's open-loop inertia phase (_limp_inertia_hold) is DRIVE's


class PhaseControl:
    """Base of :class:`~tcm.launch.LaunchControl` and :class:`~tcm.shifting.ShiftControl`: the
    phase state ``p`` and actuator command ``cmd`` they write, the components they ask (read
    only), and the helpers on them."""

    def __init__(self, cal: Calibration, p: TcmState, cmd: ActuatorCommand, signals: SignalValidation,
                 adaptation: FrictionAdaptation, protection: Protection, strategy: Strategy,
                 driver: DriverIntent):
        self.cal = cal
        self.p = p
        self.cmd = cmd
        self.signals = signals
        self.adaptation = adaptation
        self.protection = protection
        self.strategy = strategy
        self.driver = driver

    def _enter(self, phase: Phase) -> None:
        enter_phase(self.p, phase, self.adaptation)

    def _slip(self, inp: TcmInputs, gear: int) -> float:
        return inp.omega_engine_rad_s - inp.omega_in(shaft_of(gear))

    def _locked(self, slip: float, dt: float) -> bool:
        """The slip has stayed within clutch.lock_slip_rpm for clutch.lock_confirm_s."""
        p = self.p
        if abs(slip) < self.cal.clutch.lock_slip_rpm * RAD_S_PER_RPM:
            p.lock_timer_s += dt
        else:
            p.lock_timer_s = 0.0
        return p.lock_timer_s >= self.cal.clutch.lock_confirm_s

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
