"""Shift schedule (thesis section 4.1) and preselection (table 4.1): pure functions of data."""
from __future__ import annotations

import math

from .calibration import Calibration, interp

TOP_GEAR = 6


def upshift_speed_m_s(cal: Calibration, gear: int, app: float, table=None) -> float:
    """Vehicle speed above which gear -> gear+1 is requested at this pedal (0..1)."""
    table = table or cal.schedule
    return interp(100.0 * app, table.app_pct, table.up_kmh[gear - 1]) / 3.6


def downshift_speed_m_s(cal: Calibration, gear: int, app: float, table=None) -> float:
    """Vehicle speed below which gear -> gear-1 is requested at this pedal (0..1)."""
    table = table or cal.schedule
    return interp(100.0 * app, table.app_pct, table.down_kmh[gear - 2]) / 3.6


def desired_gear(cal: Calibration, gear: int, app: float, v_m_s: float, table=None) -> int:
    """Next gear to shift to from `gear` (one step at a time; multiple shifts are sequential).
    `table` is a schedule section of the calibration (D: cal.schedule, S: cal.schedule_sport)."""
    if gear < TOP_GEAR and v_m_s > upshift_speed_m_s(cal, gear, app, table):
        return gear + 1
    if gear > 1 and v_m_s < downshift_speed_m_s(cal, gear, app, table):
        return gear - 1
    return gear


def start_gear(cal: Calibration, app: float, v_m_s: float) -> int:
    """Gear to engage when driving off or re-engaging while rolling."""
    g = 1
    while g < TOP_GEAR and v_m_s > upshift_speed_m_s(cal, g, app):
        g += 1
    return g


def shaft_of(gear: int) -> int:
    """Primary shaft (1: P1 behind C1, 2: P2 behind C2) that carries a gear code."""
    return 1 if gear in (1, 3, 5) else 2


def preselect_while_driving(gear: int, cal: Calibration | None = None, omega_in_rad_s: float = 0.0) -> int:
    """Gear kept on the torque-free shaft in `gear` (table 4.1: the next lower, 2 in 1st).

    With the calibration and the speed of the engaged gear's input shaft, a next lower gear that
    would spin its shaft above preselect_max_shaft_rpm is not selected: the next higher one is.
    """
    if gear == 1:
        return 2
    if gear == 7:
        return 1                  # reverse on P2: 1st waits on P1
    lower = gear - 1
    if cal is not None and gear < TOP_GEAR:
        ratios = cal.gearbox.overall_ratio
        w_lower = omega_in_rad_s * ratios[lower - 1] / ratios[gear - 1]
        if w_lower * 60.0 / (2.0 * math.pi) > cal.gearbox.preselect_max_shaft_rpm:
            return gear + 1
    return lower
