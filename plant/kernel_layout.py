"""Layout of the kernel's arrays and the compile options of every kernel function.

The kernel works on plain float arrays: the state ``x`` (``X_*``; the synchronizer of half h at
``X_SYN + 6*h + S_*``), the parameters ``p`` (``P_*``, the gear ratio table from ``P_RATIO``), the
inputs ``u`` (``U_*``, held over an ``advance`` call) and the per-call aggregates ``out``
(``O_*``). The indices are module constants, which numba compiles in as literals.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

import numpy as np

#: Compile options of every kernel function. The kernel allocates nothing (it works in the arrays
#: it is given), so it needs no reference counting, and it is compiled without numba's runtime
#: (NRT; numba would refuse an allocation here at compile time). With NRT, the incref/decref pairs
#: that the helpers' array arguments bring, split across branches, survive numba's refcount pruning
#: (numba issues #2345, #2350, where the maintainers give ``_nrt=False`` as the way out): an atomic
#: call pair in the loop, measured at ~30 % of a step. Same bits either way
#: (tests/test_plant_physics.py). ``error_model="numpy"``: a division is not checked for a zero
#: divisor (plant.params.validate refuses a zero inertia, step or time constant before a run).
#: ``fastmath={"contract"}`` only lets a*b + c become one fused multiply-add (rounded once, not
#: twice); no other fast-math licence (NaN, infinity, reassociation) is given. The two together
#: measured ~10 % of a step (bench/plant_kernel.py).
JIT = {"cache": True, "_nrt": False, "error_model": "numpy", "fastmath": {"contract"}}

_HERE = Path(__file__).resolve().parent
#: the file beside numba's cache entries that holds the digest of the kernel sources they were built from
CACHE_STAMP = "kernel_sources.sha256"


def _kernel_cache_dirs() -> list[Path]:
    """Where numba may keep this package's cache entries: ``__pycache__`` beside the sources; where
    that is not writable, the user-wide cache; under ``NUMBA_CACHE_DIR`` where that is set. The
    last two name the folder as numba's locators do (``get_suitable_cache_subpath``: the source
    folder's name and the SHA-1 of its absolute path)."""
    sub = f"{_HERE.name}_{hashlib.sha1(str(_HERE).encode()).hexdigest()}"
    user = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "numba"
    dirs = [_HERE / "__pycache__", user / sub]
    if os.environ.get("NUMBA_CACHE_DIR"):
        dirs.append(Path(os.environ["NUMBA_CACHE_DIR"]) / sub)
    return dirs


def drop_stale_kernel_cache() -> list[Path]:
    """Remove numba's cached kernel functions when any ``kernel*.py`` source differs from the one
    they were compiled from; returns the files removed.

    numba checks a cache entry only against the file that defines the function (its time stamp and
    size), not against the functions and constants it compiled in from other modules: an edit of
    ``kernel_clutch.py`` would leave ``advance`` (``kernel_step.py``) running the old friction law.
    This runs at the import of this module, which every kernel module imports before numba loads
    any of their functions. A cache that cannot be read or written is left as it is."""
    digest = hashlib.sha256()
    for src in sorted(_HERE.glob("kernel*.py")):
        digest.update(src.name.encode() + b"\0" + src.read_bytes())
    want = digest.hexdigest()
    removed: list[Path] = []
    for d in _kernel_cache_dirs():
        stamp = d / CACHE_STAMP
        try:
            if not d.is_dir() or (stamp.is_file() and stamp.read_text().strip() == want):
                continue
            for f in list(d.glob("kernel*.nbi")) + list(d.glob("kernel*.nbc")):
                f.unlink()
                removed.append(f)
            stamp.write_text(want + "\n")
        except OSError:
            continue
    return removed


drop_stale_kernel_cache()

# ---- state vector x -------------------------------------------------------------------------
X_WE, X_WCO1, X_WCO2, X_WP1, X_WP2, X_WD, X_WW = 0, 1, 2, 3, 4, 5, 6
X_PHI1, X_PHI2, X_PHI3 = 7, 8, 9
X_F1, X_F2 = 10, 11            # actual clutch normal forces [N]
X_R1, X_R2 = 12, 13            # effective ratio primary shaft / differential (0 in neutral)
X_TE = 14                      # engine torque produced (gross, before c_e losses) [N m]
X_IDLE_I = 15                  # idle governor integrator [N m]
X_TEMP1, X_TEMP2 = 16, 17      # clutch temperatures [degC]
X_POS = 18                     # distance travelled [m]
X_LOCK1, X_LOCK2, X_BLOCK = 19, 20, 21   # clutch 1, clutch 2, wheel brake stuck (0/1)
# synchronizer per half h (0: P1, 1: P2): base + 6*h
X_SYN = 22
S_ENG, S_TGT, S_RFROM, S_RTO, S_EL, S_DUR = 0, 1, 2, 3, 4, 5
X_STALLED, X_RUNNING = 34, 35
# energy accumulators [J]
X_E_ENGINE, X_E_ACC, X_E_FRIC1, X_E_FRIC2, X_E_DAMP = 36, 37, 38, 39, 40
X_E_ROLL, X_E_AERO, X_E_GRADE, X_E_BRAKE, X_E_JUMP = 41, 42, 43, 44, 45
X_T = 46                       # plant time [s]
X_IDLE_ACTIVE, X_INTERV_ACTIVE = 47, 48
# each speed's mean acceleration over the last step and over the step before [rad/s^2], in the
# order X_WE..X_WW: they extrapolate the speed to the middle of the next step (_mid_step)
X_ACC, X_ACC_BEFORE = 49, 56
X_E_SYNC = 63                  # friction heat of the synchronizer cones [J]
X_SYNC_TQ = 64                 # cone torque of the change running per half (+h) [N m]
N_STATE = 66

# ---- parameter vector p ---------------------------------------------------------------------
(P_DT, P_JE, P_CE, P_W_IDLE, P_KP_IDLE, P_KI_IDLE, P_TIDLE_MAX, P_TAU_E, P_TAU_INT, P_W_STALL,
 P_RM, P_Z, P_MU_ST, P_MU_C, P_STRIB_C, P_MU_A, P_MU_B, P_MU_C3, P_JCO, P_K1, P_C1,
 P_F_RISE, P_F_FALL, P_F_MAX, P_HEAT_C, P_COOL, P_HOUSING_OFF,
 P_JP1, P_JP2, P_JFIX, P_CG, P_CD, P_SYNC_T, P_SYNC_TMIN, P_SYNC_OPEN,
 P_K3, P_C3, P_JW, P_MEFF, P_M, P_R, P_CDA, P_F, P_G, P_V_FADE,
 P_BRAKE_MAX, P_PARK_T, P_PARK_V, P_W_LIMIT, P_W_LIMIT_BAND) = range(50)
N_PARAM = 50
# gear ratio table: overall ratio of gear code g at p[P_RATIO + g] (0 for neutral)
P_RATIO = N_PARAM
N_PARAM_TOTAL = N_PARAM + 8

# ---- inputs u -------------------------------------------------------------------------------
# U_SYNC_TQ1/2: the cone torque the shift fork's force gives each synchronizer [N m] (<= 0: the
# full-force torque P_SYNC_T)
(U_APP, U_F1_SET, U_F2_SET, U_SYNC1, U_SYNC2, U_TRQ_MODE, U_TRQ_NET, U_GRADE, U_BRAKE, U_PARK,
 U_AMBIENT, U_SYNC_TQ1, U_SYNC_TQ2) = range(13)
N_INPUT = 13

# ---- aggregates over one advance() call -----------------------------------------------------
(O_TC1_MEAN, O_TC2_MEAN, O_TC1_MIN, O_TC2_MIN, O_TC1_MAX, O_TC2_MAX, O_TE_MEAN, O_LOCK1_T,
 O_UNLOCK1_T, O_LOCK2_T, O_UNLOCK2_T, O_TK3_MEAN, O_TC1, O_TC2) = range(14)
N_OUT = 14


def new_state() -> np.ndarray:
    return np.zeros(N_STATE)


def new_out() -> np.ndarray:
    return np.zeros(N_OUT)
