"""Fixed-step numba kernel of the 5-DoF dry dual-clutch powertrain (thesis chapter 3).

A pure function of (state, params, inputs): ``advance(x, p, u, n_steps, out)`` integrates
``n_steps`` steps of ``p[P_DT]`` in place and writes per-call aggregates into ``out``.

Degrees of freedom (eq. 3.1-3.13, 3.36-3.46): engine + clutch input side (w_e), the two clutch
output sides (w_co1, w_co2), the differential (w_d, with the primary shafts reflected through the
selected gears, eq. 3.44) and the lumped wheel (w_w, which carries the vehicle mass, eq. 3.53),
coupled by the clutch torsion springs / primary shafts (k1 c1, k2 c2) and the lumped halfshafts
(k3 c3). A locked clutch merges its output side with the engine (4 DoF, eq. 3.9-3.11); its torque
follows eq. 3.21 (generalised to the other clutch slipping or locked) until it exceeds the static
capacity F mu_st Rm Z (3.14, 3.23); a slipping clutch transmits F mu_dyn(S) Rm Z sign(slip)
(3.22, 3.25-3.28) and locks when its slip crosses zero with the required torque within capacity
(3.24).

This module is the kernel's import path (``from plant import kernel as K``); the parts live in

* :mod:`plant.kernel_layout` -- the indices of x, p, u, out, ``JIT`` (the compile options),
  ``new_state``, ``new_out``;
* :mod:`plant.kernel_step` -- ``advance``: the integrator step (its scheme and cost there);
* :mod:`plant.kernel_clutch` -- clutch friction ``mu_dyn``, the engine side with locked clutches;
* :mod:`plant.kernel_sync` -- the synchronizers' friction-cone changes;
* :mod:`plant.kernel_engine` -- the ECM's torque target (demand, limiter, TCM request, idle);
* :mod:`plant.kernel_math` -- ``interp``, ``interp_walk``, the sign and mid-step helpers;
* :mod:`plant.kernel_energy` -- ``kinetic_energy``, ``spring_energy``.

numba's on-disk cache (``cache=True``) checks an entry only against the file that defines the
cached function, not against what it compiled in from the other files; so
:func:`plant.kernel_layout.drop_stale_kernel_cache` drops every kernel entry when any
``kernel*.py`` changed (at the import of the kernel). ``tests/test_plant_physics.py``
(``test_numba_and_pure_python_kernels_agree``) compares the compiled kernel with its Python source.
"""
from .kernel_energy import kinetic_energy, spring_energy
from .kernel_layout import (
    JIT, X_WE, X_WCO1, X_WCO2, X_WP1, X_WP2, X_WD, X_WW, X_PHI1, X_PHI2, X_PHI3, X_F1, X_F2, X_R1,
    X_R2, X_TE, X_IDLE_I, X_TEMP1, X_TEMP2, X_POS, X_LOCK1, X_LOCK2, X_BLOCK, X_SYN, S_ENG, S_TGT,
    S_RFROM, S_RTO, S_EL, S_DUR, X_STALLED, X_RUNNING, X_E_ENGINE, X_E_ACC, X_E_FRIC1, X_E_FRIC2,
    X_E_DAMP, X_E_ROLL, X_E_AERO, X_E_GRADE, X_E_BRAKE, X_E_JUMP, X_T, X_IDLE_ACTIVE,
    X_INTERV_ACTIVE, X_ACC, X_ACC_BEFORE, X_E_SYNC, X_SYNC_TQ, N_STATE, P_DT, P_JE, P_CE, P_W_IDLE,
    P_KP_IDLE, P_KI_IDLE, P_TIDLE_MAX, P_TAU_E, P_TAU_INT, P_W_STALL, P_RM, P_Z, P_MU_ST, P_MU_C,
    P_STRIB_C, P_MU_A, P_MU_B, P_MU_C3, P_JCO, P_K1, P_C1, P_F_RISE, P_F_FALL, P_F_MAX, P_HEAT_C,
    P_COOL, P_HOUSING_OFF, P_JP1, P_JP2, P_JFIX, P_CG, P_CD, P_SYNC_T, P_SYNC_TMIN, P_SYNC_OPEN,
    P_K3, P_C3, P_JW, P_MEFF, P_M, P_R, P_CDA, P_F, P_G, P_V_FADE, P_BRAKE_MAX, P_PARK_T, P_PARK_V,
    P_W_LIMIT, P_W_LIMIT_BAND, N_PARAM, P_RATIO, N_PARAM_TOTAL, U_APP, U_F1_SET, U_F2_SET, U_SYNC1,
    U_SYNC2, U_TRQ_MODE, U_TRQ_NET, U_GRADE, U_BRAKE, U_PARK, U_AMBIENT, U_SYNC_TQ1, U_SYNC_TQ2,
    N_INPUT, O_TC1_MEAN, O_TC2_MEAN, O_TC1_MIN, O_TC2_MIN, O_TC1_MAX, O_TC2_MAX, O_TE_MEAN,
    O_LOCK1_T, O_UNLOCK1_T, O_LOCK2_T, O_UNLOCK2_T, O_TK3_MEAN, O_TC1, O_TC2, N_OUT, new_state,
    new_out,
)
from .kernel_math import interp, interp_walk
from .kernel_clutch import mu_dyn
from .kernel_step import advance

__all__ = [
    "JIT", "X_WE", "X_WCO1", "X_WCO2", "X_WP1", "X_WP2", "X_WD", "X_WW", "X_PHI1", "X_PHI2",
    "X_PHI3", "X_F1", "X_F2", "X_R1", "X_R2", "X_TE", "X_IDLE_I", "X_TEMP1", "X_TEMP2", "X_POS",
    "X_LOCK1", "X_LOCK2", "X_BLOCK", "X_SYN", "S_ENG", "S_TGT", "S_RFROM", "S_RTO", "S_EL",
    "S_DUR", "X_STALLED", "X_RUNNING", "X_E_ENGINE", "X_E_ACC", "X_E_FRIC1", "X_E_FRIC2",
    "X_E_DAMP", "X_E_ROLL", "X_E_AERO", "X_E_GRADE", "X_E_BRAKE", "X_E_JUMP", "X_T",
    "X_IDLE_ACTIVE", "X_INTERV_ACTIVE", "X_ACC", "X_ACC_BEFORE", "X_E_SYNC", "X_SYNC_TQ",
    "N_STATE", "P_DT", "P_JE", "P_CE", "P_W_IDLE", "P_KP_IDLE", "P_KI_IDLE", "P_TIDLE_MAX",
    "P_TAU_E", "P_TAU_INT", "P_W_STALL", "P_RM", "P_Z", "P_MU_ST", "P_MU_C", "P_STRIB_C", "P_MU_A",
    "P_MU_B", "P_MU_C3", "P_JCO", "P_K1", "P_C1", "P_F_RISE", "P_F_FALL", "P_F_MAX", "P_HEAT_C",
    "P_COOL", "P_HOUSING_OFF", "P_JP1", "P_JP2", "P_JFIX", "P_CG", "P_CD", "P_SYNC_T",
    "P_SYNC_TMIN", "P_SYNC_OPEN", "P_K3", "P_C3", "P_JW", "P_MEFF", "P_M", "P_R", "P_CDA", "P_F",
    "P_G", "P_V_FADE", "P_BRAKE_MAX", "P_PARK_T", "P_PARK_V", "P_W_LIMIT", "P_W_LIMIT_BAND",
    "N_PARAM", "P_RATIO", "N_PARAM_TOTAL", "U_APP", "U_F1_SET", "U_F2_SET", "U_SYNC1", "U_SYNC2",
    "U_TRQ_MODE", "U_TRQ_NET", "U_GRADE", "U_BRAKE", "U_PARK", "U_AMBIENT", "U_SYNC_TQ1",
    "U_SYNC_TQ2", "N_INPUT", "O_TC1_MEAN", "O_TC2_MEAN", "O_TC1_MIN", "O_TC2_MIN", "O_TC1_MAX",
    "O_TC2_MAX", "O_TE_MEAN", "O_LOCK1_T", "O_UNLOCK1_T", "O_LOCK2_T", "O_UNLOCK2_T", "O_TK3_MEAN",
    "O_TC1", "O_TC2", "N_OUT", "new_state", "new_out", "advance", "interp", "interp_walk",
    "kinetic_energy", "mu_dyn", "spring_energy",
]
