"""The kernel's fixed step: ``advance(x, p, u, n_steps, out, tmap_w, tmap_t)``.

Integrator: semi-implicit (symplectic) Euler, made second order: velocities from the forces of the
step, then spring angles from the new velocities. The forces that depend on a speed (dampers,
losses, the friction's Stribeck curve, the full-load curve, the road load) are taken at the speeds'
mid-step estimates, extrapolated from the last two steps' accelerations (_mid_step), and the
engine's torque lag is solved exactly over the step and enters as its mean over the step. On the
bench's smooth stretches (bench/plant_kernel.py) the speed error is 9e-6 rad/s locked in 1st and
1e-3 rad/s in a launch, and halving the step quarters it (tests/test_plant_physics.py); with those
forces at the start-of-step speeds the scheme would be first order (1.5e-3 and 0.11 rad/s).
Every power term is accumulated as the force used times the midpoint velocity of the step, which
makes the kinetic-energy bookkeeping exact; the discrete residue is O(k dphi^2) in the springs (a
synchronizer change is exact too: the torque it books is the one its speed step takes), so the
energy balance is a real check of the equations (~1e-9 of the engine work over the scenarios).

Cost: the step is bound by its floating-point work (bench/plant_kernel.py), so what can be done once
per call is: the power terms are summed as force x (w + nw) through the call and booked as energy
once at its end (dt/2 times the sums: the same midpoint rule, ~20 fewer operations a step); the
divisions by constant inertias are products with their reciprocals; the full-load curve's slope is
kept while the engine speed stays in an interval. Together ~8 % of a step; after Case 1's 40 s
the speeds differ from the division form's by <= 4.4e-16 relative (rounding, nothing else). The
per-call aggregates (clutch torque means, extremes) live in locals through the call and reach
``out`` after it: the same sums in the same order, so the same bits, and ~6 % of a step. The order
of those writes matters (with the extremes written before the means the gain is gone: LLVM's code
layout decides that much), so time any change here on bench/plant_kernel.py.
"""
from __future__ import annotations

import math

from numba import njit

from .kernel_clutch import _engine_side, mu_dyn
from .kernel_engine import _engine_torque_target
from .kernel_layout import (
    JIT, N_OUT, O_LOCK1_T, O_LOCK2_T, O_TC1, O_TC1_MAX, O_TC1_MEAN, O_TC1_MIN, O_TC2, O_TC2_MAX,
    O_TC2_MEAN, O_TC2_MIN, O_TE_MEAN, O_TK3_MEAN, O_UNLOCK1_T, O_UNLOCK2_T, P_BRAKE_MAX, P_C1, P_C3,
    P_CD, P_CDA, P_CE, P_CG, P_COOL, P_DT, P_F, P_F_FALL, P_F_MAX, P_F_RISE, P_G, P_HEAT_C,
    P_HOUSING_OFF, P_JCO, P_JE, P_JFIX, P_JP1, P_JP2, P_K1, P_K3, P_M, P_MEFF, P_MU_ST, P_PARK_T,
    P_PARK_V, P_R, P_RM, P_TAU_E, P_TAU_INT, P_V_FADE, P_W_STALL, P_Z, S_RTO, U_AMBIENT, U_BRAKE,
    U_F1_SET, U_GRADE, U_PARK, U_SYNC1, U_SYNC2, U_SYNC_TQ1, U_SYNC_TQ2, X_ACC, X_ACC_BEFORE,
    X_BLOCK, X_E_ACC, X_E_AERO, X_E_BRAKE, X_E_DAMP, X_E_ENGINE, X_E_FRIC1, X_E_FRIC2, X_E_GRADE,
    X_E_JUMP, X_E_ROLL, X_E_SYNC, X_F1, X_F2, X_IDLE_ACTIVE, X_IDLE_I, X_INTERV_ACTIVE, X_LOCK1,
    X_LOCK2, X_PHI1, X_PHI2, X_PHI3, X_POS, X_R1, X_R2, X_RUNNING, X_STALLED, X_SYN, X_T, X_TE,
    X_TEMP1, X_TEMP2, X_WCO1, X_WCO2, X_WD, X_WE, X_WP1, X_WP2, X_WW,
)
from .kernel_math import _mid_step, _sign, interp_walk
from .kernel_sync import _sync_at_rest, _sync_update


@njit(**JIT)
def advance(x, p, u, n_steps, out, tmap_w, tmap_t):
    """Integrate n_steps fixed steps in place. Inputs u are held constant (zero-order hold)."""
    dt = p[P_DT]
    je = p[P_JE]
    jco = p[P_JCO]
    cap_per_n_st = p[P_MU_ST] * p[P_RM] * p[P_Z]
    grade = u[U_GRADE]
    sin_a = math.sin(grade)
    cos_a = math.cos(grade)
    r_t = p[P_R]
    for k in range(N_OUT):
        out[k] = 0.0
    out[O_LOCK1_T] = -1.0
    out[O_UNLOCK1_T] = -1.0
    out[O_LOCK2_T] = -1.0
    out[O_UNLOCK2_T] = -1.0
    t_cool = u[U_AMBIENT] + p[P_HOUSING_OFF]
    # first-order engine torque lag, solved exactly over a step for the target held: the torque
    # keeps exp(-dt/tau) of its distance to the target, for both time constants (0: no lag)
    keep_e = math.exp(-dt / p[P_TAU_E]) if p[P_TAU_E] > 0.0 else 0.0
    keep_int = math.exp(-dt / p[P_TAU_INT]) if p[P_TAU_INT] > 0.0 else 0.0
    j_map = 0                          # interval of the full-load curve the engine speed was in
    j_slope = -1                       # ... and the one whose slope is in slope
    slope = 0.0
    inv_dt = 1.0 / dt
    half_dt = 0.5 * dt
    # reciprocals of the inertias the engine side divides by: engine alone, with one clutch
    # output locked to it, with both; a clutch output alone
    inv_j = (1.0 / je, 1.0 / (je + jco), 1.0 / (je + 2.0 * jco), 1.0 / jco)
    inv_meff = 1.0 / p[P_MEFF]
    inv_jp1 = 1.0 / p[P_JP1]
    inv_jp2 = 1.0 / p[P_JP2]
    f_roll_full = p[P_F] * p[P_M] * p[P_G] * cos_a
    f_grade = p[P_M] * p[P_G] * sin_a
    half_cda = 0.5 * p[P_CDA]
    heat_per_j = 1.0 / p[P_HEAT_C]
    heat_per_pf = half_dt * heat_per_j            # temperature rise per unit of pf (below)
    cool_per_step = p[P_COOL] * dt * heat_per_j
    # power sums over the call, each term a power times twice the step's mean speed (w + nw):
    # the energies are half_dt times these, booked once after the loop
    se_engine = 0.0
    se_acc = 0.0
    se_fric1 = 0.0
    se_fric2 = 0.0
    se_damp = 0.0
    se_roll = 0.0
    se_aero = 0.0
    se_brake = 0.0
    se_sync = 0.0
    s_w_sum = 0.0
    # the aggregates, kept in locals through the call and written to out after it (in out, every
    # step's sum and comparison would be a load and a store the compiler must keep: out may share
    # memory with x, for all it knows)
    sum_tc1 = 0.0
    sum_tc2 = 0.0
    sum_te = 0.0
    sum_tk3 = 0.0
    min_tc1 = 1e300
    min_tc2 = 1e300
    max_tc1 = -1e300
    max_tc2 = -1e300
    tc1 = 0.0
    tc2 = 0.0

    for _ in range(n_steps):
        # --- actuators: clutch forces follow the set-points at limited rates
        for h in range(2):
            f = x[X_F1 + h]
            fset = u[U_F1_SET + h]
            if fset < 0.0:
                fset = 0.0
            elif fset > p[P_F_MAX]:
                fset = p[P_F_MAX]
            if fset > f:
                f = min(fset, f + p[P_F_RISE] * dt)
            else:
                f = max(fset, f - p[P_F_FALL] * dt)
            x[X_F1 + h] = f

        # --- synchronizers (kinematic ratio ramps)
        r1_prev = x[X_R1]
        r2_prev = x[X_R2]
        # a synchronizer at rest on its target: nothing to do, and no call (it costs ~25 ns)
        r1, q1 = (r1_prev, 0.0) if _sync_at_rest(x, 0, u[U_SYNC1]) else _sync_update(x, p, 0, u[U_SYNC1], dt, u[U_SYNC_TQ1])
        r2, q2 = (r2_prev, 0.0) if _sync_at_rest(x, 1, u[U_SYNC2]) else _sync_update(x, p, 1, u[U_SYNC2], dt, u[U_SYNC_TQ2])
        if r1_prev == 0.0 and r1 != 0.0 and q1 == 0.0:   # dog into a free shaft with no change:
            w_new = r1 * x[X_WD]
            x[X_E_JUMP] += 0.5 * p[P_JP1] * (x[X_WP1] ** 2 - w_new ** 2)
            x[X_WP1] = w_new
        if r2_prev == 0.0 and r2 != 0.0 and q2 == 0.0:     # it takes the geared speed at once
            w_new = r2 * x[X_WD]
            x[X_E_JUMP] += 0.5 * p[P_JP2] * (x[X_WP2] ** 2 - w_new ** 2)
            x[X_WP2] = w_new
        x[X_R1] = r1
        x[X_R2] = r2

        # --- speeds, and their mid-step estimates: every force that depends on a speed (dampers,
        # bearing and engine losses, the friction's Stribeck curve, the full-load curve, the road
        # load) is taken there, which makes the step second order (see the module docstring)
        w_e = x[X_WE]
        w_co1 = x[X_WCO1]
        w_co2 = x[X_WCO2]
        w_p1 = x[X_WP1]
        w_p2 = x[X_WP2]
        w_d = x[X_WD]
        w_w = x[X_WW]
        h_e = _mid_step(w_e, x[X_ACC + 0], x[X_ACC_BEFORE + 0], dt)
        h_co1 = _mid_step(w_co1, x[X_ACC + 1], x[X_ACC_BEFORE + 1], dt)
        h_co2 = _mid_step(w_co2, x[X_ACC + 2], x[X_ACC_BEFORE + 2], dt)
        h_p1 = _mid_step(w_p1, x[X_ACC + 3], x[X_ACC_BEFORE + 3], dt)
        h_p2 = _mid_step(w_p2, x[X_ACC + 4], x[X_ACC_BEFORE + 4], dt)
        h_d = _mid_step(w_d, x[X_ACC + 5], x[X_ACC_BEFORE + 5], dt)
        h_w = _mid_step(w_w, x[X_ACC + 6], x[X_ACC_BEFORE + 6], dt)

        # --- engine torque (first-order lag toward the ECM target), its mean over the step
        t_full, j_map, j_slope, slope = interp_walk(h_e, tmap_w, tmap_t, j_map, j_slope, slope)
        t_target, fast, x[X_IDLE_I], x[X_IDLE_ACTIVE], x[X_INTERV_ACTIVE] = _engine_torque_target(
            h_e, x[X_STALLED] > 0.0, x[X_IDLE_I], p, u, dt, t_full)
        t_e_start = x[X_TE]
        x[X_TE] = t_target + (t_e_start - t_target) * (keep_int if fast else keep_e)
        t_e = 0.5 * (t_e_start + x[X_TE]) if x[X_RUNNING] > 0.0 else 0.0
        loss_e = p[P_CE] * h_e

        # --- spring torques
        dh1 = h_co1 - h_p1
        dh2 = h_co2 - h_p2
        dh3 = h_d - h_w
        tk1 = p[P_K1] * x[X_PHI1] + p[P_C1] * dh1
        tk2 = p[P_K1] * x[X_PHI2] + p[P_C1] * dh2
        tk3 = p[P_K3] * x[X_PHI3] + p[P_C3] * dh3

        # --- clutch torques with stick-slip (eq. 3.21-3.24)
        f1 = x[X_F1]
        f2 = x[X_F2]
        cap1 = f1 * cap_per_n_st
        cap2 = f2 * cap_per_n_st
        s1 = w_e - w_co1
        s2 = w_e - w_co2
        lock1 = x[X_LOCK1] > 0.0
        lock2 = x[X_LOCK2] > 0.0
        # the friction's direction is the slip's now (a lock-up is judged on its sign change)
        tc1 = 0.0 if (lock1 or f1 == 0.0) else f1 * mu_dyn(p, h_e - h_co1) * p[P_RM] * p[P_Z] * _sign(s1)
        tc2 = 0.0 if (lock2 or f2 == 0.0) else f2 * mu_dyn(p, h_e - h_co2) * p[P_RM] * p[P_Z] * _sign(s2)
        a_e, a_co1, a_co2, tc1, tc2 = _engine_side(p, inv_j, t_e - loss_e, tc1, tc2, tk1, tk2, lock1, lock2)
        for _it in range(2):           # break-away of a locked clutch (eq. 3.23)
            broke = False
            if lock1 and abs(tc1) > cap1:
                lock1 = False
                tc1 = cap1 * _sign(tc1)
                broke = True
                x[X_LOCK1] = 0.0
                out[O_UNLOCK1_T] = x[X_T]
            if lock2 and abs(tc2) > cap2:
                lock2 = False
                tc2 = cap2 * _sign(tc2)
                broke = True
                x[X_LOCK2] = 0.0
                out[O_UNLOCK2_T] = x[X_T]
            if not broke:
                break
            a_e, a_co1, a_co2, tc1, tc2 = _engine_side(p, inv_j, t_e - loss_e, tc1, tc2, tk1, tk2, lock1, lock2)

        # --- primary shafts, differential (eq. 3.36-3.44 with the ramp reaction)
        jd = p[P_JFIX]
        td = -tk3 - p[P_CD] * h_d
        a_p1 = 0.0
        a_p2 = 0.0
        # a synchronizing shaft: its speed closes the share q of its gap to g w_d this step
        # (nw_p = w_p + q (g nw_d - w_p)); the torque that takes, tk - c_G w - J_P dw/dt, reaches
        # the differential times g = r_to (the cone), its q g^2 J_P part implicit through nw_d
        g1 = x[X_SYN + S_RTO]
        g2 = x[X_SYN + 6 + S_RTO]
        if q1 > 0.0:
            jd += p[P_JP1] * q1 * g1 * g1
            td += g1 * (tk1 - p[P_CG] * h_p1 - p[P_JP1] * q1 * inv_dt * (g1 * w_d - w_p1))
        elif r1 != 0.0:
            jd += p[P_JP1] * r1 * r1
            td += r1 * (tk1 - p[P_CG] * h_p1)
        else:
            a_p1 = (tk1 - p[P_CG] * h_p1) * inv_jp1
        if q2 > 0.0:
            jd += p[P_JP2] * q2 * g2 * g2
            td += g2 * (tk2 - p[P_CG] * h_p2 - p[P_JP2] * q2 * inv_dt * (g2 * w_d - w_p2))
        elif r2 != 0.0:
            jd += p[P_JP2] * r2 * r2
            td += r2 * (tk2 - p[P_CG] * h_p2)
        else:
            a_p2 = (tk2 - p[P_CG] * h_p2) * inv_jp2
        a_d = td / jd

        # --- wheel and vehicle (eq. 3.45-3.54), wheel brake and park pawl with stiction
        v = h_w * r_t
        fade = v / p[P_V_FADE]
        if fade > 1.0:
            fade = 1.0
        elif fade < -1.0:
            fade = -1.0
        f_roll = f_roll_full * fade
        f_aero = half_cda * v * abs(v)
        t_brake_cap = u[U_BRAKE] * p[P_BRAKE_MAX]
        if u[U_PARK] > 0.0 and abs(v) < p[P_PARK_V]:
            t_brake_cap += p[P_PARK_T]
        t_drive_w = tk3 - (f_roll + f_aero + f_grade) * r_t
        t_brake = 0.0
        if x[X_BLOCK] > 0.0:
            if abs(t_drive_w) <= t_brake_cap:
                t_brake = t_drive_w           # stuck: the brake holds the wheel
            else:
                x[X_BLOCK] = 0.0
                t_brake = t_brake_cap * _sign(t_drive_w)
        else:
            sw = _sign(w_w)
            if sw == 0.0:
                sw = _sign(t_drive_w)
            t_brake = t_brake_cap * sw
        a_w = (t_drive_w - t_brake) * inv_meff

        # --- velocity update
        nw_e = w_e + a_e * dt
        nw_co1 = w_co1 + a_co1 * dt
        nw_co2 = w_co2 + a_co2 * dt
        nw_d = w_d + a_d * dt
        nw_w = w_w + a_w * dt
        # One-way stops (a brake sticking at zero speed, an engine that cannot turn backwards) add
        # an impulse J*delta to the step; its work J*delta*w_mid is booked to the sink it belongs to,
        # so the midpoint bookkeeping stays exact.
        if x[X_BLOCK] > 0.0:
            nw_w = 0.0
        elif t_brake_cap > 0.0 and (nw_w * w_w <= 0.0) and abs(t_drive_w) <= t_brake_cap:
            x[X_E_BRAKE] -= p[P_MEFF] * (-nw_w) * 0.5 * w_w
            nw_w = 0.0
            x[X_BLOCK] = 1.0
        if nw_e < 0.0:
            j_eng = je + jco * ((1.0 if lock1 else 0.0) + (1.0 if lock2 else 0.0))
            x[X_E_JUMP] -= j_eng * (-nw_e) * 0.5 * w_e
            nw_e = 0.0
            if lock1:
                nw_co1 = 0.0
            if lock2:
                nw_co2 = 0.0
        if q1 > 0.0:
            nw_p1 = w_p1 + q1 * (g1 * nw_d - w_p1)
        else:
            nw_p1 = r1 * nw_d if r1 != 0.0 else w_p1 + a_p1 * dt
        if q2 > 0.0:
            nw_p2 = w_p2 + q2 * (g2 * nw_d - w_p2)
        else:
            nw_p2 = r2 * nw_d if r2 != 0.0 else w_p2 + a_p2 * dt
        # the step's accelerations, stops included (a speed held at zero has none)
        for i in range(7):
            x[X_ACC_BEFORE + i] = x[X_ACC + i]
        x[X_ACC] = (nw_e - w_e) * inv_dt
        x[X_ACC + 1] = (nw_co1 - w_co1) * inv_dt
        x[X_ACC + 2] = (nw_co2 - w_co2) * inv_dt
        x[X_ACC + 3] = (nw_p1 - w_p1) * inv_dt
        x[X_ACC + 4] = (nw_p2 - w_p2) * inv_dt
        x[X_ACC + 5] = (nw_d - w_d) * inv_dt
        x[X_ACC + 6] = (nw_w - w_w) * inv_dt

        # --- power accounting with midpoint velocities (s_*: twice the step's mean speed)
        s_e = w_e + nw_e
        s_co1 = w_co1 + nw_co1
        s_co2 = w_co2 + nw_co2
        s_p1 = w_p1 + nw_p1
        s_p2 = w_p2 + nw_p2
        s_d = w_d + nw_d
        s_w = w_w + nw_w
        se_engine += t_e * s_e
        se_acc += loss_e * s_e
        pf1 = tc1 * (s_e - s_co1)
        pf2 = tc2 * (s_e - s_co2)
        se_fric1 += pf1
        se_fric2 += pf2
        se_damp += (p[P_C1] * (dh1 * (s_co1 - s_p1) + dh2 * (s_co2 - s_p2))
                    + p[P_C3] * dh3 * (s_d - s_w)
                    + p[P_CG] * (h_p1 * s_p1 + h_p2 * s_p2) + p[P_CD] * h_d * s_d)
        se_roll += f_roll * s_w
        se_aero += f_aero * s_w
        se_brake += t_brake * s_w
        s_w_sum += s_w
        if q1 > 0.0:                   # cone heat: the torque the shaft took x the cone's slip
            se_sync += (tk1 - p[P_CG] * h_p1 - p[P_JP1] * (nw_p1 - w_p1) * inv_dt) * (s_p1 - g1 * s_d)
        if q2 > 0.0:
            se_sync += (tk2 - p[P_CG] * h_p2 - p[P_JP2] * (nw_p2 - w_p2) * inv_dt) * (s_p2 - g2 * s_d)

        # --- clutch heat: friction power in, convection to the bell-housing air out
        x[X_TEMP1] += pf1 * heat_per_pf - (x[X_TEMP1] - t_cool) * cool_per_step
        x[X_TEMP2] += pf2 * heat_per_pf - (x[X_TEMP2] - t_cool) * cool_per_step

        # --- commit velocities, then spring angles from the new velocities
        x[X_WE] = nw_e
        x[X_WCO1] = nw_co1
        x[X_WCO2] = nw_co2
        x[X_WP1] = nw_p1
        x[X_WP2] = nw_p2
        x[X_WD] = nw_d
        x[X_WW] = nw_w
        x[X_PHI1] += (nw_co1 - nw_p1) * dt
        x[X_PHI2] += (nw_co2 - nw_p2) * dt
        x[X_PHI3] += (nw_d - nw_w) * dt
        x[X_T] += dt

        # --- lock-up when a slipping clutch's slip crosses zero within capacity (eq. 3.24)
        for h in range(2):
            locked = x[X_LOCK1 + h] > 0.0
            f_h = x[X_F1 + h]
            if locked or f_h <= 0.0:
                continue
            s_old = s1 if h == 0 else s2
            wco_new = x[X_WCO1 + h]
            s_new = x[X_WE] - wco_new
            if s_old * s_new > 0.0:
                continue
            other_locked = x[X_LOCK1 + (1 - h)] > 0.0
            j_eng = je + (jco if other_locked else 0.0)
            w_m = (j_eng * x[X_WE] + jco * wco_new) / (j_eng + jco)
            # required torque if locked, at the new state
            tk_h = (p[P_K1] * x[X_PHI1 + h] + p[P_C1] * (w_m - x[X_WP1 + h]))
            tk_o = (p[P_K1] * x[X_PHI1 + 1 - h] + p[P_C1] * (x[X_WCO1 + 1 - h] - x[X_WP1 + 1 - h]))
            s_o = x[X_WE] - x[X_WCO1 + 1 - h]
            f_o = x[X_F1 + 1 - h]
            tc_o = 0.0 if other_locked else f_o * mu_dyn(p, s_o) * p[P_RM] * p[P_Z] * _sign(s_o)
            drive = t_e - p[P_CE] * w_m
            if other_locked:
                a = (drive - tk_h - tk_o) / (je + 2.0 * jco)
            else:
                a = (drive - tc_o - tk_h) / (je + jco)
            t_req = jco * a + tk_h
            if abs(t_req) <= f_h * cap_per_n_st:
                ke_before = 0.5 * (j_eng * x[X_WE] ** 2 + jco * wco_new ** 2)
                ke_after = 0.5 * (j_eng + jco) * w_m * w_m
                if h == 0:
                    x[X_E_FRIC1] += ke_before - ke_after
                else:
                    x[X_E_FRIC2] += ke_before - ke_after
                x[X_WE] = w_m
                x[X_WCO1 + h] = w_m
                if other_locked:
                    x[X_WCO1 + 1 - h] = w_m
                x[X_LOCK1 + h] = 1.0
                if h == 0:
                    out[O_LOCK1_T] = x[X_T]
                else:
                    out[O_LOCK2_T] = x[X_T]

        # --- engine stall
        if x[X_RUNNING] > 0.0 and x[X_WE] < p[P_W_STALL]:
            x[X_RUNNING] = 0.0
            x[X_STALLED] = 1.0
            x[X_TE] = 0.0

        # --- aggregates
        sum_tc1 += tc1
        sum_tc2 += tc2
        sum_te += t_e - loss_e
        sum_tk3 += tk3
        if tc1 < min_tc1:
            min_tc1 = tc1
        if tc2 < min_tc2:
            min_tc2 = tc2
        if tc1 > max_tc1:
            max_tc1 = tc1
        if tc2 > max_tc2:
            max_tc2 = tc2

    if n_steps > 0:
        out[O_TC1_MEAN] = sum_tc1 / n_steps
        out[O_TC2_MEAN] = sum_tc2 / n_steps
        out[O_TE_MEAN] = sum_te / n_steps
        out[O_TK3_MEAN] = sum_tk3 / n_steps
        out[O_TC1] = tc1
        out[O_TC2] = tc2
    out[O_TC1_MIN] = min_tc1
    out[O_TC2_MIN] = min_tc2
    out[O_TC1_MAX] = max_tc1
    out[O_TC2_MAX] = max_tc2
    x[X_E_ENGINE] += half_dt * se_engine
    x[X_E_ACC] += half_dt * se_acc
    x[X_E_FRIC1] += half_dt * se_fric1
    x[X_E_FRIC2] += half_dt * se_fric2
    x[X_E_DAMP] += half_dt * se_damp
    x[X_E_ROLL] += half_dt * r_t * se_roll
    x[X_E_AERO] += half_dt * r_t * se_aero
    x[X_E_BRAKE] += half_dt * se_brake
    x[X_E_SYNC] += half_dt * se_sync
    dist = half_dt * r_t * s_w_sum
    x[X_POS] += dist
    x[X_E_GRADE] += f_grade * dist
