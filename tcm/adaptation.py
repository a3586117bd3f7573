"""Adaptation: the clutches' friction, learned while one clutch slips alone (calibration
[adaptation]), as a ratio of the learned k-factor to the calibrated one, and the forces the control
takes from it.

:class:`FrictionAdaptation` owns :class:`AdaptationState`. ``update`` runs once per cycle on the
validated inputs; the launch and shift control ask it for forces (``force_for_torque``) and the
locked clutch's capacity (``static_ratio``). What it learned counts from the next phase on
(``take_in_use``, called by the controller at each phase's entry): a k-factor that moved under a
launch's or a shift's closed loop would move its force for the same torque mid-way.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from . import laws
from .calibration import Calibration
from .inputs import TcmInputs
from .plausibility import PlausibilityState
from .schedule import shaft_of
from .state import Phase

RAD_S_PER_RPM = laws.RAD_S_PER_RPM
_ADAPT_PHASES = frozenset({Phase.LAUNCH, Phase.INERTIA})   # one clutch slips alone under control


@dataclass
class AdaptWindow:
    """A clutch's open adaptation window: the slip's sign, how long it has run, the engine speed at
    its start and at its last cycle, the engine torque and the actual force at that cycle, and
    their integrals over the window."""
    sign: float
    omega_start_rad_s: float
    omega_last_rad_s: float
    torque_last_nm: float
    force_last_n: float
    duration_s: float = 0.0
    torque_int_nm_s: float = 0.0
    force_int_n_s: float = 0.0

    def add(self, omega_rad_s: float, torque_nm: float, force_n: float, dt_s: float) -> None:
        """One more cycle (trapezoids between this cycle's samples and the last's)."""
        self.duration_s += dt_s
        self.torque_int_nm_s += 0.5 * (self.torque_last_nm + torque_nm) * dt_s
        self.force_int_n_s += 0.5 * (self.force_last_n + force_n) * dt_s
        self.omega_last_rad_s, self.torque_last_nm, self.force_last_n = omega_rad_s, torque_nm, force_n


@dataclass
class AdaptationState:
    friction_ratio: list[float] = field(default_factory=lambda: [1.0, 1.0])  # per clutch: learned k / calibrated k
    ratio_in_use: list[float] = field(default_factory=lambda: [1.0, 1.0])    # ... as the control uses it
    adapted_s: list[float] = field(default_factory=lambda: [0.0, 0.0])       # per clutch: time learned from
    adapt_window: list[AdaptWindow | None] = field(default_factory=lambda: [None, None])  # per clutch: open window


class FrictionAdaptation:
    """Learns each clutch's friction; gives the control its forces at the friction in use."""

    def __init__(self, cal: Calibration):
        self.cal = cal
        self.s = AdaptationState()
        self.s.friction_ratio = [cal.adaptation.initial_ratio_c1, cal.adaptation.initial_ratio_c2]
        self.s.ratio_in_use = list(self.s.friction_ratio)

    def update(self, inp: TcmInputs, phase: Phase, limp: bool, plaus: PlausibilityState, dt: float) -> None:
        """While one clutch slips alone in a launch or an inertia phase (``phase``), not in
        limp-home, with every speed, the engine torque and the actuator feedback at hand and
        plausible (``plaus``), the engine torque and the clutch's actual force are integrated over
        a window of adaptation.window_s; at its end (or when the slip ends, after min_window_s) the
        clutch's k-factor over it is what the engine gave less what sped it up, over the force
        (laws.friction_ratio_step)."""
        s, cal = self.s, self.cal
        a = cal.adaptation
        if not a.enabled:
            return
        if plaus.torque.fail_s > 0.0 or plaus.torque.failed:
            s.adapt_window = [None, None]     # the torque signal under suspicion: learn nothing from it
            return
        usable = (phase in _ADAPT_PHASES and not limp and inp.engine_valid
                  and inp.shafts_valid and inp.feedback_valid and not plaus.failed_set())
        if not usable and s.adapt_window[0] is None and s.adapt_window[1] is None:
            return                       # the common case, driving: nothing to learn, no window to close
        w_e, t_e = inp.omega_engine_rad_s, inp.torque_engine_nm
        for h in (0, 1):
            force = inp.force(h + 1)
            slip = w_e - inp.omega_in(h + 1)
            win = s.adapt_window[h]
            alone = (usable and force >= a.min_force_n and abs(slip) >= a.min_slip_rpm * RAD_S_PER_RPM
                     and inp.force(2 - h) <= a.max_other_force_n)
            sign = math.copysign(1.0, slip)
            if alone and win is not None and sign == win.sign:
                win.add(w_e, t_e, force, dt)
                if win.duration_s < a.window_s - 1e-9:
                    continue
            if win is not None and win.duration_s >= a.min_window_s - 1e-9:
                self._learn(h, win)
            s.adapt_window[h] = AdaptWindow(sign, w_e, w_e, t_e, force) if alone else None

    def _learn(self, h: int, win: AdaptWindow) -> None:
        """Learn clutch ``h``'s friction from a closed window."""
        s, cal = self.s, self.cal
        torque_impulse = win.sign * (win.torque_int_nm_s
                                     - cal.model.engine_inertia_kgm2 * (win.omega_last_rad_s - win.omega_start_rad_s))
        if torque_impulse <= 0.0 or win.force_int_n_s <= 0.0:
            return                       # torque against the slip: the estimate went wrong, learn nothing
        s.friction_ratio[h] = laws.friction_ratio_step(s.friction_ratio[h], torque_impulse, win.force_int_n_s,
                                                       win.duration_s, cal)
        s.adapted_s[h] += win.duration_s

    def take_in_use(self) -> None:
        """What was learned counts from now on (a phase's entry)."""
        self.s.ratio_in_use = list(self.s.friction_ratio)

    def ratio(self, gear: int) -> float:
        """``gear``'s clutch's learned friction against the calibrated k-factors (1: as calibrated)."""
        return self.s.ratio_in_use[shaft_of(gear) - 1]

    def static_ratio(self, gear: int) -> float:
        """The learned friction as a locked clutch's capacity counts it (its clamp force, the lock
        the plausibility checks trust): the lower of it and the calibration's. An adaptation misled
        upwards (an engine-torque signal reading high) must not let a locked clutch slip."""
        return min(self.ratio(gear), 1.0)

    def force_for_torque(self, gear: int, torque_nm: float, slip_rad_s: float) -> float:
        """Force for ``gear``'s clutch to transmit ``torque_nm`` slipping (laws.force_for_torque_n at
        its learned friction)."""
        return laws.force_for_torque_n(torque_nm, slip_rad_s, self.cal, self.ratio(gear))
