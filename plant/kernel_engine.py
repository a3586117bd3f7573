"""The ECM of the kernel: the engine's gross torque target (driver demand, rev limiter, TCM
torque request, idle governor)."""
from __future__ import annotations

from numba import njit

from .kernel_layout import (JIT, P_CE, P_KI_IDLE, P_KP_IDLE, P_TIDLE_MAX, P_W_IDLE, P_W_LIMIT,
                            P_W_LIMIT_BAND, U_APP, U_TRQ_MODE, U_TRQ_NET)


@njit(inline="always", **JIT)
def _engine_torque_target(w, stalled, idle_i, p, u, dt, t_full):
    """ECM: driver demand APP * full load, idle governor, TCM torque request. Gross torque.
    ``t_full``: the full-load torque at ``w``. Returns (target, 1 if the fast spark path acts
    else 0, idle integrator, idle active, intervention active)."""
    if stalled:
        return 0.0, 0, idle_i, 0.0, 0.0
    loss = p[P_CE] * w
    target = u[U_APP] * t_full
    cut = 1.0
    if w > p[P_W_LIMIT]:                     # rev limiter: fuel cut fades the torque out
        cut = 1.0 - (w - p[P_W_LIMIT]) / p[P_W_LIMIT_BAND]
        if cut < 0.0:
            cut = 0.0
        target *= cut
    fast = 0                                 # 0: the engine's own lag P_TAU_E, 1: spark (P_TAU_INT)
    interv = 0.0
    mode = u[U_TRQ_MODE]
    if mode == 1.0:                          # limit: at most the requested net crank torque
        lim = u[U_TRQ_NET] + loss
        if lim < target:
            target = lim if lim > 0.0 else 0.0
            fast = 1
            interv = 1.0
    elif mode == 2.0:                        # raise: at least the requested net crank torque
        rai = u[U_TRQ_NET] + loss
        if rai > t_full:
            rai = t_full
        # the fuel cut fades a TCM's raise too: an ECM protects its engine first (a raise taken at
        # face value above the limiter would let a downshift's blip drive a free engine past it)
        rai *= cut
        if rai > target:
            target = rai
            fast = 1
            interv = 1.0
    # idle governor (PI on engine speed, integrator kept in [0, max], priority over a limit)
    err = p[P_W_IDLE] - w
    idle_i += p[P_KI_IDLE] * err * dt
    if idle_i < 0.0:
        idle_i = 0.0
    elif idle_i > p[P_TIDLE_MAX]:
        idle_i = p[P_TIDLE_MAX]
    gov = p[P_KP_IDLE] * err + idle_i
    if gov > t_full:
        gov = t_full
    idle_active = 0.0
    if gov > target:
        target = gov
        fast = 1                             # governor acts on spark as well as air
        idle_active = 1.0
        interv = 0.0
    return target, fast, idle_i, idle_active, interv
