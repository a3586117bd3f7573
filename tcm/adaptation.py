"""The TCM's friction adaptation (calibration [adaptation]): each clutch's k-factor learned while
it slips alone, as a ratio to the calibrated one, and the forces the control takes from it.

A part of :class:`tcm.controller.TcmController`, split out to be read on its own: the methods use
the controller's state (``self.s``) and calibration (``self.cal``).
"""
from __future__ import annotations

import math

from . import laws
from .inputs import TcmInputs
from .schedule import shaft_of
from .state import AdaptWindow, Phase

RAD_S_PER_RPM = laws.RAD_S_PER_RPM
_ADAPT_PHASES = frozenset({Phase.LAUNCH, Phase.INERTIA})   # one clutch slips alone under control


class FrictionAdaptation:
    """Learning the clutches' friction, and the k-factors the control uses (a mixin of TcmController)."""

    def _adapt_friction(self, inp: TcmInputs, dt: float) -> None:
        """Friction adaptation (calibration [adaptation]): while one clutch slips alone in a launch
        or an inertia phase, with every speed, the engine torque and the actuator feedback at
        hand and plausible, the engine torque and the clutch's actual force are integrated over a
        window of adaptation.window_s; at its end (or when the slip ends, after min_window_s) the
        clutch's k-factor over it is what the engine gave less what sped it up, over the force
        (laws.friction_ratio_step)."""
        s, cal = self.s, self.cal
        a = cal.adaptation
        if not a.enabled:
            return
        if s.plaus.torque.fail_s > 0.0 or s.plaus.torque.failed:
            s.adapt_window = [None, None]     # the torque signal under suspicion: learn nothing from it
            return
        usable = (s.phase in _ADAPT_PHASES and not s.limp and inp.engine_valid
                  and inp.shafts_valid and inp.feedback_valid and not s.plaus.failed_set())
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
                self._learn_friction(h, win)
            s.adapt_window[h] = AdaptWindow(sign, w_e, w_e, t_e, force) if alone else None

    def _learn_friction(self, h: int, win: AdaptWindow) -> None:
        """Learn clutch ``h``'s friction from a closed window."""
        s, cal = self.s, self.cal
        torque_impulse = win.sign * (win.torque_int_nm_s
                                     - cal.model.engine_inertia_kgm2 * (win.omega_last_rad_s - win.omega_start_rad_s))
        if torque_impulse <= 0.0 or win.force_int_n_s <= 0.0:
            return                       # torque against the slip: the estimate went wrong, learn nothing
        s.friction_ratio[h] = laws.friction_ratio_step(s.friction_ratio[h], torque_impulse, win.force_int_n_s,
                                                       win.duration_s, cal)
        s.adapted_s[h] += win.duration_s

    def _ratio(self, gear: int) -> float:
        """``gear``'s clutch's learned friction against the calibrated k-factors (1: as calibrated)."""
        return self.s.ratio_in_use[shaft_of(gear) - 1]

    def _static_ratio(self, gear: int) -> float:
        """The learned friction as a locked clutch's capacity counts it (its clamp force, the lock
        the plausibility checks trust): the lower of it and the calibration's. An adaptation misled
        upwards (an engine-torque signal reading high) must not let a locked clutch slip."""
        return min(self._ratio(gear), 1.0)

    def _force_for_torque(self, gear: int, torque_nm: float, slip_rad_s: float) -> float:
        """Force for ``gear``'s clutch to transmit ``torque_nm`` slipping (laws.force_for_torque_n at
        its learned friction)."""
        return laws.force_for_torque_n(torque_nm, slip_rad_s, self.cal, self._ratio(gear))
