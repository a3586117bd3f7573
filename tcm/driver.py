"""Driver requests: lever -> drive mode with refusals, tip shifts with engine-speed limits.

Pure functions of (request, state, calibration). A refused request is returned as a RefuseReason
so the TCM reports it on TCM_Status instead of dropping it silently.
"""
from __future__ import annotations

from dataclasses import dataclass

from dbc.enums import DriveMode, Lever, RefuseReason

from .calibration import Calibration
from .laws import RAD_S_PER_RPM

LEVER_MODE = {Lever.P: DriveMode.P, Lever.R: DriveMode.R, Lever.N: DriveMode.N, Lever.D: DriveMode.D,
              Lever.S: DriveMode.S, Lever.M: DriveMode.M}
FORWARD = (DriveMode.D, DriveMode.S, DriveMode.M)


@dataclass
class DriverState:
    mode: DriveMode = DriveMode.P
    tip_up_prev: bool = False
    tip_down_prev: bool = False
    manual_until_s: float = -1.0       # D/S: temporary manual after a tip, until this time
    refused: RefuseReason = RefuseReason.NONE
    refused_shown_until_s: float = -1.0


def lever_mode(lever: Lever, current: DriveMode, v_forward_m_s: float,
               cal: Calibration) -> tuple[DriveMode, RefuseReason]:
    """Mode the TCM takes for a lever position; refused requests keep the car in N."""
    wanted = LEVER_MODE.get(lever, DriveMode.N)
    if wanted == DriveMode.R and v_forward_m_s * 3.6 > cal.driver.reverse_max_kmh:
        return DriveMode.N, RefuseReason.SPEED_TOO_HIGH_FOR_REVERSE
    if wanted in FORWARD and -v_forward_m_s * 3.6 > cal.driver.reverse_max_kmh:
        return DriveMode.N, RefuseReason.SPEED_TOO_HIGH_FOR_REVERSE   # rolling back fast: no D either
    if wanted == DriveMode.P and abs(v_forward_m_s) * 3.6 > cal.driver.park_max_kmh:
        return DriveMode.N, RefuseReason.SPEED_TOO_HIGH_FOR_PARK
    return wanted, RefuseReason.NONE


def tip_edges(ds: DriverState, tip_up: bool, tip_down: bool) -> int:
    """+1 on a tip-up press, -1 on a tip-down press (rising edges), 0 otherwise."""
    step = 0
    if tip_up and not ds.tip_up_prev:
        step = 1
    elif tip_down and not ds.tip_down_prev:
        step = -1
    ds.tip_up_prev, ds.tip_down_prev = tip_up, tip_down
    return step


def engine_speed_in_gear_rad_s(omega_engine_rad_s: float, gear: int, new_gear: int, cal: Calibration) -> float:
    r = cal.gearbox.overall_ratio
    return omega_engine_rad_s * r[new_gear - 1] / r[gear - 1]


def tip_target(gear: int, step: int, omega_engine_rad_s: float, cal: Calibration) -> tuple[int, RefuseReason]:
    """Gear a tip asks for, or the reason it is refused (no over-rev, no lugging)."""
    new = gear + step
    if not 1 <= new <= 6:
        return gear, RefuseReason.NONE
    w_new = engine_speed_in_gear_rad_s(omega_engine_rad_s, gear, new, cal)
    if step < 0 and w_new > cal.driver.tip_overrev_rpm * RAD_S_PER_RPM:
        return gear, RefuseReason.OVER_REV
    if step > 0 and w_new < cal.driver.tip_lug_rpm * RAD_S_PER_RPM:
        return gear, RefuseReason.LUG
    return new, RefuseReason.NONE


def forced_manual_gear(gear: int, omega_engine_rad_s: float, cal: Calibration) -> int:
    """In manual the TCM still protects the engine: up at the limiter, down when lugging."""
    rpm = omega_engine_rad_s / RAD_S_PER_RPM
    if gear < 6 and rpm > cal.driver.manual_force_up_rpm:
        return gear + 1
    if gear > 1 and rpm < cal.driver.manual_force_down_rpm:
        return gear - 1
    return gear
