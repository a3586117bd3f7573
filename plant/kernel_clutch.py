"""Clutch friction and the engine side it couples (thesis eq. 3.21-3.28).

``mu_dyn`` is the dynamic friction coefficient of a slipping clutch; ``_engine_side`` gives the
accelerations of the engine and both clutch output sides, and the torque of a locked clutch from
the merged body. The stick-slip decisions themselves (break-away, lock-up) are taken in
:func:`plant.kernel_step.advance`.
"""
from __future__ import annotations

import math

from numba import njit

from .kernel_layout import JIT, P_JCO, P_MU_A, P_MU_B, P_MU_C, P_MU_C3, P_MU_ST, P_RM, P_STRIB_C


@njit(inline="always", **JIT)
def mu_dyn(p, slip_rad_s):
    """Dynamic friction coefficient of eq. 3.27 at slip speed |slip| (S of eq. 3.28 in m/s)."""
    s = abs(slip_rad_s) * p[P_RM]
    return (p[P_MU_C] + (p[P_MU_ST] - p[P_MU_C]) / math.log(p[P_STRIB_C] * s + math.e)
            + p[P_MU_A] * s + p[P_MU_B] * s * s + p[P_MU_C3] * s * s * s)


@njit(inline="always", **JIT)
def _engine_side(p, inv, drive, tc1, tc2, tk1, tk2, lock1, lock2):
    """Accelerations of engine and clutch output sides, and the clutch torques; ``drive``: the
    engine's torque net of its own losses.

    Slipping clutches keep the torque passed in; a locked clutch's torque follows from the
    merged body (eq. 3.21 and its two-clutch generalisation).
    Returns (a_e, a_co1, a_co2, tc1, tc2).
    """
    jco = p[P_JCO]
    if lock1 and lock2:
        a = (drive - tk1 - tk2) * inv[2]
        return a, a, a, jco * a + tk1, jco * a + tk2
    if lock1:
        a = (drive - tc2 - tk1) * inv[1]
        return a, a, (tc2 - tk2) * inv[3], jco * a + tk1, tc2
    if lock2:
        a = (drive - tc1 - tk2) * inv[1]
        return a, (tc1 - tk1) * inv[3], a, tc1, jco * a + tk2
    a = (drive - tc1 - tc2) * inv[0]
    return a, (tc1 - tk1) * inv[3], (tc2 - tk2) * inv[3], tc1, tc2
