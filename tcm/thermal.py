"""Clutch temperature estimate (thesis section 2.2): the TCM cannot measure it, so it integrates
the friction power it believes each clutch dissipates (its own clutch-torque estimate times the
measured slip) into a one-mass thermal model with convective cooling."""
from __future__ import annotations

from .calibration import Calibration


def clutch_torque_estimate_nm(force_n: float, cal: Calibration, friction_ratio: float = 1.0) -> float:
    return cal.clutch.torque_per_force_slip_nm_n * friction_ratio * max(force_n, 0.0)


def temperature_step_c(temp_c: float, force_n: float, slip_rad_s: float, ambient_c: float, dt_s: float,
                       cal: Calibration, friction_ratio: float = 1.0) -> float:
    """One step of dT/dt = (T_c |slip| - h (T - T_housing)) / C; T_c from the clutch's k-factor
    times ``friction_ratio`` (its learned friction, 1 without adaptation)."""
    th = cal.thermal
    power_w = clutch_torque_estimate_nm(force_n, cal, friction_ratio) * abs(slip_rad_s)
    if abs(slip_rad_s) < cal.clutch.lock_slip_rpm * 2.0 * 3.141592653589793 / 60.0:
        power_w = 0.0                      # locked: no slip power (the sensor sees damper ripple)
    t_housing = ambient_c + th.housing_offset_k
    return temp_c + (power_w - th.cooling_w_k * (temp_c - t_housing)) * dt_s / th.heat_capacity_j_k
