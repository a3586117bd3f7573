"""Shared helpers of the plant validation tests: hand formulas from the thesis (chapter 3) written
from the raw parameter set, and state set-ups for the kernel.

Nothing here calls the plant's own derived-figure functions (`plant.params.overall_ratio`,
`mean_clutch_radius_m`, `reflected_inertia_kgm2`, `pack_params` values): every expected value in
the tests comes from these independent transcriptions of the equations.
"""
from __future__ import annotations

import math
import types

import numpy as np
from numba.core.registry import CPUDispatcher

from plant import kernel as K

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
KMH_PER_M_S = 3.6

#: gear codes (bus convention): 1..6 forward, 7 reverse
REVERSE = 7
#: the 6DCT250 layout of thesis section 3.4 / fig. 3.6, written out independently of plant.params
ON_P1 = (1, 3, 5)
ON_P2 = (2, 4, 6, REVERSE)
ON_S1 = (1, 2, 5, 6)
ON_S2 = (3, 4, REVERSE)


def hand_mean_radius_m(ps) -> float:
    """R_m, eq. 3.15."""
    ro, ri = ps["clutch.outer_radius_m"], ps["clutch.inner_radius_m"]
    return 2.0 * (ro ** 3 - ri ** 3) / (3.0 * (ro ** 2 - ri ** 2))


def hand_overall_ratio(ps, gear: int) -> float:
    """Primary shaft speed / differential speed: gear ratio x final drive of the gear's output
    shaft (eq. 3.29/3.30); reverse turns the output backwards."""
    if gear == REVERSE:
        i_gear = -ps["gearbox.ratio_reverse"]
    else:
        i_gear = ps["gearbox.ratio_gear"][gear - 1]
    if gear in ON_S1:
        i_d = ps["gearbox.final_drive_s1"]
    elif gear in ON_S2:
        i_d = ps["gearbox.final_drive_s2"]
    else:
        raise ValueError(gear)
    return i_gear * i_d


def hand_j_deq(ps, gear_p1: int, gear_p2: int) -> float:
    """J_Deq of eq. 3.44 (J_P1eq, J_P2eq, J_GO1, J_GO2 are the lumped parameters of 3.40-3.43)."""
    i_d1, i_d2 = ps["gearbox.final_drive_s1"], ps["gearbox.final_drive_s2"]
    j = (ps["gearbox.diff_inertia_kgm2"] + ps["gearbox.s1_inertia_kgm2"] * i_d1 ** 2
         + ps["gearbox.s2_inertia_kgm2"] * i_d2 ** 2)
    # J_P1eq i_cur1^2 i_D1^2: i_cur * i_D is the overall ratio of the selected gear (its own shaft)
    if gear_p1:
        j += ps["gearbox.p1_inertia_kgm2"] * hand_overall_ratio(ps, gear_p1) ** 2
    if gear_p2:
        j += ps["gearbox.p2_inertia_kgm2"] * hand_overall_ratio(ps, gear_p2) ** 2
    return j


def hand_mu_dyn(ps, slip_rad_s: float) -> float:
    """mu_dyn of eq. 3.27 with S of eq. 3.28 (m/s)."""
    s = abs(slip_rad_s) * hand_mean_radius_m(ps)
    mu_st, mu_c = ps["clutch.mu_static"], ps["clutch.mu_coulomb"]
    c = ps["clutch.stribeck_c_s_m"]
    a, b, c3 = ps["clutch.mu_poly_a_s_m"], ps["clutch.mu_poly_b_s2_m2"], ps["clutch.mu_poly_c_s3_m3"]
    return mu_c + (mu_st - mu_c) / math.log(c * s + math.e) + a * s + b * s ** 2 + c3 * s ** 3


def static_capacity_per_n(ps) -> float:
    """F mu_st R_m Z per newton of normal force, eq. 3.14."""
    return ps["clutch.mu_static"] * hand_mean_radius_m(ps) * ps["clutch.friction_surfaces"]


def full_load_gross_nm(ps, w_rad_s: float) -> float:
    """What the kernel's map holds: full-load brake torque + c_e * omega (gross torque)."""
    w_tab = np.asarray(ps["engine.full_load_speed_rpm"], float) / RPM_PER_RAD_S
    t_tab = np.asarray(ps["engine.full_load_brake_torque_nm"], float)
    return float(np.interp(w_rad_s, w_tab, t_tab)) + ps["engine.loss_coeff_nm_s_rad"] * w_rad_s


def start_locked(pt, clutch: int, force_n: float, *, app: float = 0.0, gear_p1: int, gear_p2: int,
                 te_nm: float | None = None) -> None:
    """Put clutch `clutch` (1 or 2) locked at the speed of its geared primary shaft.

    Sets engine speed, that clutch's output speed, the lock flag, the actual force and the
    matching force set-point, the engine torque state, and re-takes the initial stored energy.
    """
    x = pt.x
    h = clutch - 1
    w = float(x[K.X_WP1 + h])
    x[K.X_WE] = w
    x[K.X_WCO1 + h] = w
    x[K.X_LOCK1 + h] = 1.0
    x[K.X_F1 + h] = force_n
    x[K.X_TE] = app * full_load_gross_nm(pt.params, w) if te_nm is None else te_nm
    x[K.X_IDLE_I] = 0.0
    pt.e_initial_j = pt.stored_energy_j()
    from plant.physics import Inputs  # local: keeps the helper importable on its own
    forces = [0.0, 0.0]
    forces[h] = force_n
    pt.set_inputs(Inputs(app=app, force_c1_set_n=forces[0], force_c2_set_n=forces[1],
                         sync_p1=gear_p1, sync_p2=gear_p2))


def pure_python_advance():
    """kernel.advance as plain CPython: its py_func, with every numba helper it calls (directly or
    through other helpers, in whichever kernel module they are defined) replaced by that helper's
    own py_func; each module's globals are copied into a private dict, the real ones untouched."""
    private: dict[int, dict] = {}

    def globals_of(module_globals: dict) -> dict:
        key = id(module_globals)
        if key not in private:
            g = private[key] = dict(module_globals)
            for name, obj in list(g.items()):
                if isinstance(obj, CPUDispatcher):
                    f = obj.py_func
                    g[name] = types.FunctionType(f.__code__, globals_of(f.__globals__), f.__name__,
                                                 f.__defaults__, f.__closure__)
        return private[key]

    adv = globals_of(K.advance.py_func.__globals__)["advance"]
    assert not isinstance(adv, CPUDispatcher)
    return adv


def assert_states_close(a: np.ndarray, b: np.ndarray, rel: float) -> None:
    scale = np.maximum(np.maximum(np.abs(a), np.abs(b)), 1.0)
    err = np.abs(a - b) / scale
    worst = int(np.argmax(err))
    assert err[worst] <= rel, f"state {worst}: {a[worst]!r} vs {b[worst]!r} (rel {err[worst]:.3e})"
