"""Synchronizers of the kernel (thesis section 4.5): a change is a friction cone's.

A primary shaft with a gear selected turns at r * w_d, r being gear ratio times the final drive of
the output shaft that carries the gear. In a change the shaft's speed ramps to the target gear's
r_to * w_d over the change's duration (the gap to it closes evenly in time, as under a constant
cone torque), and the torque that takes reaches the differential through the target gear, times
r_to; the cone's slip turns the rest into heat (X_E_SYNC). The cone torque is an input
(U_SYNC_TQ1/2: the shift fork's force, converted by plant.physics; <= 0 is the full-force
P_SYNC_T), and a new torque while a change runs sets the time left anew from the speed gap left.
Passing the ramp of r on like an ideal variator's would be lossless: it would give the car the
free shaft's whole kinetic energy (~2 m/s^2 for 0.1 s in a 1-3 preselection at 6900 rpm, 1.9x what
the cone's torque can). A shaft in neutral is a free rotor on its spring.
"""
from __future__ import annotations

from numba import njit

from .kernel_layout import (JIT, P_JCO, P_JP1, P_JP2, P_RATIO, P_SYNC_OPEN, P_SYNC_T, P_SYNC_TMIN,
                            S_DUR, S_EL, S_ENG, S_RFROM, S_RTO, S_TGT, X_F1, X_R1, X_SYN,
                            X_SYNC_TQ, X_WD, X_WP1)


@njit(inline="always", **JIT)
def _sync_at_rest(x, h, target):
    """Synchronizer of half h engaged on ``target`` with no ramp running: nothing to move."""
    b = X_SYN + 6 * h
    return x[b + S_DUR] <= 0.0 and target == x[b + S_ENG]


@njit(inline="always", **JIT)
def _j_sync(p, h):
    """Inertia a synchronizer of half h spins: its primary shaft and clutch output side."""
    return (p[P_JP1] if h == 0 else p[P_JP2]) + p[P_JCO]


@njit(**JIT)
def _sync_update(x, p, h, target, dt, tq):
    """Synchronizer of half h (0: P1/C1, 1: P2/C2): a change toward target, one step, at cone
    torque ``tq`` (the shift fork's force; <= 0: the full-force P_SYNC_T).

    Returns (r, q): the effective ratio (ramping from r_from to r_to over the change) and the share
    of the shaft's speed gap to r_to * w_d that this step closes (dt over the time left; 1 in the
    change's last step, 0 when no change runs). Moves only while the half's clutch is open
    (section 4.5). A new torque while a change runs sets the time left anew: the shaft's speed
    gap left, closed at the new torque.
    """
    b = X_SYN + 6 * h
    f_act = x[X_F1 + h]
    w_d = x[X_WD]
    if tq <= 0.0:
        tq = p[P_SYNC_T]
    if x[b + S_DUR] > 0.0:                      # ramp in progress
        if tq != x[X_SYNC_TQ + h]:
            left = _j_sync(p, h) * abs(x[b + S_RTO] * w_d - x[X_WP1 + h]) / tq
            x[b + S_DUR] = x[b + S_EL] + (left if left > dt else dt)
            x[X_SYNC_TQ + h] = tq
        left = x[b + S_DUR] - x[b + S_EL]
        x[b + S_EL] += dt
        frac = x[b + S_EL] / x[b + S_DUR]
        if frac >= 1.0 - 1e-12:
            x[b + S_ENG] = x[b + S_TGT]
            x[b + S_DUR] = 0.0
            x[b + S_EL] = 0.0
            return x[b + S_RTO], 1.0
        return x[b + S_RFROM] + frac * (x[b + S_RTO] - x[b + S_RFROM]), dt / left
    r_now = x[X_R1 + h]
    if _sync_at_rest(x, h, target) or f_act > p[P_SYNC_OPEN]:
        return r_now, 0.0
    if target == 0.0:                           # dog out: the shaft is free from now on
        x[b + S_ENG] = 0.0
        return 0.0, 0.0
    r_to = p[P_RATIO + int(target)]
    if x[b + S_ENG] == 0.0:                     # from neutral: start at the free shaft's speed
        r_from = x[X_WP1 + h] / w_d if abs(w_d) > 1.0 else r_to
    else:
        r_from = r_now
    dur = _j_sync(p, h) * abs(r_to - r_from) * abs(w_d) / tq
    if dur < p[P_SYNC_TMIN]:
        dur = p[P_SYNC_TMIN]
    x[X_SYNC_TQ + h] = tq
    x[b + S_TGT] = target
    x[b + S_RFROM] = r_from
    x[b + S_RTO] = r_to
    x[b + S_EL] = dt
    x[b + S_DUR] = dur
    x[b + S_ENG] = 8.0                          # "synchronizing" on the bus
    return r_from + (r_to - r_from) * dt / dur, dt / dur
