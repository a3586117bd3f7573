"""Validation of the plant physics kernel (plant/kernel.py, plant/physics.py) against the thesis
equations (chapter 3, eq. 3.1-3.54) and against independent computations.

Every expected value is derived in the test: closed forms (top speed by root finding, coast-down
by the arctan solution), scipy integrations of right-hand sides written here from the thesis
equations and the raw parameter set, or the kernel's own Python source run as plain CPython.
"""
from __future__ import annotations

import math
import os

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from plant import kernel as K
from plant.params import load_params
from plant.physics import Inputs, Powertrain

try:
    from plant_helpers import (KMH_PER_M_S, RPM_PER_RAD_S, assert_states_close, full_load_gross_nm,
                               hand_j_deq, hand_mean_radius_m, hand_mu_dyn, hand_overall_ratio,
                               pure_python_advance, start_locked, static_capacity_per_n)
except ImportError:  # tests/ imported as a package
    from tests.plant_helpers import (KMH_PER_M_S, RPM_PER_RAD_S, assert_states_close,
                                     full_load_gross_nm, hand_j_deq, hand_mean_radius_m, hand_mu_dyn,
                                     hand_overall_ratio, pure_python_advance, start_locked,
                                     static_capacity_per_n)

PS = load_params()
DT = PS["sim.step_s"]


def _step(pt, n=1):
    """n kernel steps on the Powertrain's own arrays (out holds the aggregates of these n steps)."""
    K.advance(pt.x, pt.p, pt.u, n, pt.out, pt.map_w, pt.map_t)


def _residue_j(pt):
    """Engine work minus every sink and the stored-energy change [J] (0 for a closed balance)."""
    e = pt.energy_terms_j()
    return e["engine_work"] - sum(v for k, v in e.items() if k != "engine_work")


def _resistance(ps):
    """(a, b) of F = a + b v^2 on the flat: rolling (3.52, fade not active) and aero (3.51)."""
    a = ps["vehicle.rolling_resistance"] * ps["vehicle.mass_kg"] * ps["vehicle.gravity_m_s2"]
    b = 0.5 * ps["vehicle.drag_coefficient"] * ps["vehicle.frontal_area_m2"] * ps["vehicle.air_density_kg_m3"]
    return a, b


# =================================================================================================
# a. dynamic friction coefficient, eq. 3.27
# =================================================================================================

def test_mu_dyn_is_eq_3_27():
    p = Powertrain().p
    for slip in (0.0, 1e-6, 0.3, 1.0, 5.0, 20.0, 87.3, 250.0, 600.0, -42.0):
        assert K.mu_dyn(p, slip) == pytest.approx(hand_mu_dyn(PS, slip), rel=1e-12), slip


def test_mu_dyn_equals_mu_static_at_zero_slip():
    p = Powertrain().p
    assert K.mu_dyn(p, 0.0) == pytest.approx(PS["clutch.mu_static"], rel=1e-14)


def test_mu_dyn_decreases_monotonically():
    p = Powertrain().p
    slips = np.linspace(0.0, 600.0, 6001)
    mu = np.array([K.mu_dyn(p, s) for s in slips])
    assert np.all(np.diff(mu) < 0.0), "mu_dyn must fall strictly with slip over 0..600 rad/s"
    assert mu[-1] > 0.0
    # and it tends to mu_coulomb + A S: the Stribeck part has decayed by a large factor at 600 rad/s
    assert mu[-1] < PS["clutch.mu_coulomb"] + 0.25 * (PS["clutch.mu_static"] - PS["clutch.mu_coulomb"])
    assert mu[-1] == pytest.approx(hand_mu_dyn(PS, 600.0), rel=1e-12)


def test_mu_dyn_is_even_in_slip():
    p = Powertrain().p
    for s in (0.5, 10.0, 300.0):
        assert K.mu_dyn(p, s) == K.mu_dyn(p, -s)


# =================================================================================================
# b. steady top speed
# =================================================================================================

def _hand_top_speed(ps, gear, other, *, limiter):
    """Steady speed where net crank torque through the overall ratio, minus gear and differential
    drag, balances (rolling + aero) * r_tyre. The other primary shaft is geared (spins) but its
    clutch is open, so it only adds its drag. Returns (v [m/s], engine speed [rad/s])."""
    r = ps["vehicle.tyre_radius_m"]
    i_g = hand_overall_ratio(ps, gear)
    i_o = hand_overall_ratio(ps, other)
    c_e = ps["engine.loss_coeff_nm_s_rad"]
    w_tab = np.asarray(ps["engine.full_load_speed_rpm"], float) / RPM_PER_RAD_S
    t_tab = np.asarray(ps["engine.full_load_brake_torque_nm"], float)
    w_lim = ps["engine.rev_limit_rpm"] / RPM_PER_RAD_S
    band = ps["engine.rev_limit_band_rpm"] / RPM_PER_RAD_S
    c_g, c_d = ps["gearbox.p_drag_nm_s_rad"], ps["gearbox.diff_drag_nm_s_rad"]
    a, b = _resistance(ps)

    def t_net(w):
        t_brake = float(np.interp(w, w_tab, t_tab))
        if limiter and w > w_lim:        # fuel cut fades the gross torque; friction c_e w stays
            cut = max(0.0, 1.0 - (w - w_lim) / band)
            return cut * (t_brake + c_e * w) - c_e * w
        return t_brake

    def surplus(v):
        w_d = v / r
        drag = (c_g * (i_g ** 2 + i_o ** 2) + c_d) * w_d
        return t_net(i_g * w_d) * i_g - drag - (a + b * v * v) * r

    v = brentq(surplus, 5.0, 120.0, xtol=1e-12)
    return v, v / r * i_g


def _run_to_steady(pt, chunk_s=10.0, tol_m_s=2e-4, t_max_s=600.0):
    v_prev = pt.v_vehicle_m_s
    while pt.t_s < t_max_s:
        pt.advance(chunk_s)
        v = pt.v_vehicle_m_s
        if abs(v - v_prev) < tol_m_s:
            return v
        v_prev = v
    raise AssertionError(f"no steady state within {t_max_s} s (v = {v_prev} m/s)")


@pytest.mark.parametrize("gear, other, clutch, v0_kmh", [
    (5, 6, 1, 180.0),    # 5th on P1/S1 behind C1
    (6, 5, 2, 180.0),    # 6th on P2/S1 behind C2
])
def test_top_speed_power_limited(gear, other, clutch, v0_kmh):
    g1, g2 = (gear, other) if clutch == 1 else (other, gear)
    v_hand, w_hand = _hand_top_speed(PS, gear, other, limiter=True)
    # which limit applies: this gear must top out below the fuel cut, or the case is the next test's
    w_lim = PS["engine.rev_limit_rpm"] / RPM_PER_RAD_S
    assert w_hand < w_lim, f"{gear}th reaches the rev limiter: {w_hand * RPM_PER_RAD_S:.0f} rpm"
    v_no_lim, _ = _hand_top_speed(PS, gear, other, limiter=False)
    assert v_no_lim == pytest.approx(v_hand, rel=1e-12)

    pt = Powertrain(gear_p1=g1, gear_p2=g2, v0_m_s=v0_kmh / KMH_PER_M_S)
    start_locked(pt, clutch, 5000.0, app=1.0, gear_p1=g1, gear_p2=g2)
    v_sim = _run_to_steady(pt)
    err = (v_sim - v_hand) / v_hand
    # spec 0.5 %; the steady state is converged to ~1e-5, so 0.1 % is still generous
    assert abs(err) < 0.001, (f"{gear}th top speed {v_sim * 3.6:.2f} km/h vs hand {v_hand * 3.6:.2f} km/h "
                              f"({err * 100:+.4f} %)")
    assert (pt.locked_c1, pt.locked_c2) == ((True, False) if clutch == 1 else (False, True))
    assert pt.omega_engine_rad_s == pytest.approx(w_hand, rel=0.005)
    assert abs(pt.energy_balance_error()) < 0.005


def test_top_speed_rev_limited_in_4th():
    # 4th (S2, i_D2): the power balance alone would need more revs than the fuel cut allows,
    # so the steady state sits inside the limiter band.
    v_free, w_free = _hand_top_speed(PS, 4, 3, limiter=False)
    w_lim = PS["engine.rev_limit_rpm"] / RPM_PER_RAD_S
    band = PS["engine.rev_limit_band_rpm"] / RPM_PER_RAD_S
    assert w_free > w_lim + band, "4th is not rev-limited with this parameter set"
    v_hand, w_hand = _hand_top_speed(PS, 4, 3, limiter=True)
    assert w_lim < w_hand < w_lim + band

    pt = Powertrain(gear_p1=3, gear_p2=4, v0_m_s=150.0 / KMH_PER_M_S)
    start_locked(pt, 2, 5000.0, app=1.0, gear_p1=3, gear_p2=4)
    v_sim = _run_to_steady(pt)
    err = (v_sim - v_hand) / v_hand
    assert abs(err) < 0.001, f"4th rev-limited {v_sim * 3.6:.2f} vs {v_hand * 3.6:.2f} km/h ({err * 100:+.4f} %)"
    assert w_lim < pt.omega_engine_rad_s < w_lim + band


# =================================================================================================
# c. coast-down
# =================================================================================================

def _equivalent_mass_kg(ps, g1, g2):
    """Everything that turns with the wheel, seen as a mass at the tyre radius.

    Vehicle (3.54: m_v + J_non-driven / r^2), the driven wheels J_w / r^2, the differential with
    the transmission reflected to it (J_Deq of eq. 3.44) / r^2, and the two clutch output sides:
    with the clutches open they are carried by their torsion springs at the primary shaft speed
    r_i w_d, so each adds J_CO r_i^2 at the differential."""
    r = ps["vehicle.tyre_radius_m"]
    j_co = ps["clutch.output_inertia_kgm2"]
    j_at_diff = hand_j_deq(ps, g1, g2) + j_co * (hand_overall_ratio(ps, g1) ** 2 + hand_overall_ratio(ps, g2) ** 2)
    return (ps["vehicle.mass_kg"] + ps["driveline.non_driven_inertia_kgm2"] / r ** 2
            + ps["driveline.wheel_inertia_kgm2"] / r ** 2 + j_at_diff / r ** 2)


def _coast_time_s(ps, g1, g2, v0, v1, chunk_s=0.05):
    pt = Powertrain(ps, gear_p1=g1, gear_p2=g2, v0_m_s=v0)
    pt.set_inputs(Inputs(sync_p1=g1, sync_p2=g2))          # clutches open, force 0, APP 0
    v_prev = pt.v_vehicle_m_s
    while pt.t_s < 600.0:
        pt.advance(chunk_s)
        v = pt.v_vehicle_m_s
        if v <= v1:
            assert not (pt.locked_c1 or pt.locked_c2)
            assert pt.force_c1_n == 0.0 and pt.force_c2_n == 0.0
            return pt.t_s - chunk_s + chunk_s * (v_prev - v1) / (v_prev - v), pt
        v_prev = v
    raise AssertionError("never slowed to v1")


def test_coast_down_closed_form():
    ps = PS.with_overrides({"gearbox.p_drag_nm_s_rad": 0.0, "gearbox.diff_drag_nm_s_rad": 0.0})
    g1, g2 = 1, 2               # the heaviest reflected pair (3.03 kg m^2): the most discriminating
    v0, v1 = 100.0 / KMH_PER_M_S, 50.0 / KMH_PER_M_S
    a, b = _resistance(ps)
    m_eq = _equivalent_mass_kg(ps, g1, g2)
    k = math.sqrt(b / a)
    t_hand = m_eq / math.sqrt(a * b) * (math.atan(v0 * k) - math.atan(v1 * k))
    # the test can tell: leaving the transmission out of M_eq would already be a > 1 % error
    m_no_gearbox = m_eq - (hand_j_deq(ps, g1, g2)) / ps["vehicle.tyre_radius_m"] ** 2
    assert abs(m_no_gearbox / m_eq - 1.0) > 0.01

    t_sim, pt = _coast_time_s(ps, g1, g2, v0, v1)
    err = (t_sim - t_hand) / t_hand
    # spec: 1 %. The closed form is exact for this model up to O(dt) and spring transients, so the
    # test holds it to 0.1 % (a 1 % aero error or one missing primary-shaft inertia shows up)
    assert abs(err) < 0.001, f"100-50 km/h coast {t_sim:.3f} s vs closed form {t_hand:.3f} s ({err * 100:+.4f} %)"
    assert pt.omega_engine_rad_s * RPM_PER_RAD_S == pytest.approx(PS["engine.idle_speed_rpm"], abs=10.0)


def test_coast_down_with_drag_against_ode():
    g1, g2 = 1, 2
    v0, v1 = 100.0 / KMH_PER_M_S, 50.0 / KMH_PER_M_S
    a, b = _resistance(PS)
    m_eq = _equivalent_mass_kg(PS, g1, g2)
    r = PS["vehicle.tyre_radius_m"]
    # linear drag at the differential (3.36, 3.38, 3.39): c_D w_d + c_G r_i w_Pi reflected by r_i
    c_lin = (PS["gearbox.diff_drag_nm_s_rad"] + PS["gearbox.p_drag_nm_s_rad"]
             * (hand_overall_ratio(PS, g1) ** 2 + hand_overall_ratio(PS, g2) ** 2)) / r ** 2

    def reach_v1(_t, y):
        return y[0] - v1
    reach_v1.terminal = True
    sol = solve_ivp(lambda _t, y: [-(a + b * y[0] ** 2 + c_lin * y[0]) / m_eq], (0.0, 300.0), [v0],
                    events=reach_v1, rtol=1e-10, atol=1e-10)
    t_ode = float(sol.t_events[0][0])
    # the drag terms matter: the drag-free closed form is far off
    k = math.sqrt(b / a)
    t_no_drag = m_eq / math.sqrt(a * b) * (math.atan(v0 * k) - math.atan(v1 * k))
    assert t_no_drag > 1.2 * t_ode

    t_sim, _ = _coast_time_s(PS, g1, g2, v0, v1)
    err = (t_sim - t_ode) / t_ode
    assert abs(err) < 0.001, f"coast with drag {t_sim:.3f} s vs ODE {t_ode:.3f} s ({err * 100:+.4f} %)"


# =================================================================================================
# d. slipping stretch against an independent 5-DoF ODE
# =================================================================================================

def _thesis_rhs(ps, g1, g2, f1, f2, app):
    """Right-hand side of eq. 3.1-3.8, 3.22, 3.27, 3.36-3.46, 3.49-3.54 with both clutches slipping,
    plus the first-order engine torque lag. State: w_e, w_co1, w_co2, w_d, w_w,
    phi1 = th21 - th31, phi2 = th22 - th32, phi3 = th5 - thw, T_e (gross)."""
    j_e, j_co = ps["engine.inertia_kgm2"], ps["clutch.output_inertia_kgm2"]
    c_e = ps["engine.loss_coeff_nm_s_rad"]
    rm, z = hand_mean_radius_m(ps), ps["clutch.friction_surfaces"]
    k1 = k2 = ps["clutch.spring_stiffness_nm_rad"]
    c1 = c2 = ps["clutch.spring_damping_nm_s_rad"]
    k3, c3 = ps["driveline.halfshaft_stiffness_nm_rad"], ps["driveline.halfshaft_damping_nm_s_rad"]
    c_g1 = c_g2 = ps["gearbox.p_drag_nm_s_rad"]
    c_d = ps["gearbox.diff_drag_nm_s_rad"]
    i1, i2 = hand_overall_ratio(ps, g1), hand_overall_ratio(ps, g2)     # i_cur * i_D
    j_deq = hand_j_deq(ps, g1, g2)
    r = ps["vehicle.tyre_radius_m"]
    m = ps["vehicle.mass_kg"]
    m_v = m + ps["driveline.non_driven_inertia_kgm2"] / r ** 2
    j_w = ps["driveline.wheel_inertia_kgm2"]
    a_roll, b_aero = _resistance(ps)
    tau = ps["engine.torque_lag_s"]

    def rhs(_t, y):
        w_e, w_co1, w_co2, w_d, w_w, phi1, phi2, phi3, t_e = y
        w_31, w_32 = i1 * w_d, i2 * w_d                                   # 3.29, 3.30
        t_kc1 = k1 * phi1 + c1 * (w_co1 - w_31)                          # 3.7
        t_kc2 = k2 * phi2 + c2 * (w_co2 - w_32)                          # 3.8
        t_kc3 = k3 * phi3 + c3 * (w_d - w_w)
        t_c1 = f1 * hand_mu_dyn(ps, w_e - w_co1) * rm * z * np.sign(w_e - w_co1)   # 3.22
        t_c2 = f2 * hand_mu_dyn(ps, w_e - w_co2) * rm * z * np.sign(w_e - w_co2)
        dw_e = (t_e - w_e * c_e - t_c1 - t_c2) / j_e                      # 3.2
        dw_co1 = (t_c1 - t_kc1) / j_co                                    # 3.4
        dw_co2 = (t_c2 - t_kc2) / j_co                                    # 3.6
        t_deq1 = (t_kc1 - w_31 * c_g1) * i1                               # 3.38
        t_deq2 = (t_kc2 - w_32 * c_g2) * i2                               # 3.39
        dw_d = (t_deq1 + t_deq2 - t_kc3 - w_d * c_d) / j_deq              # 3.37
        v = w_w * r                                                        # 3.47
        # 3.45 with T_res of 3.49: F_Acc = a_v M_v moves to the left-hand side
        dw_w = (t_kc3 - (a_roll + b_aero * v * v) * r) / (j_w + m_v * r * r)
        dt_e = (app * full_load_gross_nm(ps, w_e) - t_e) / tau
        return [dw_e, dw_co1, dw_co2, dw_d, dw_w, w_co1 - w_31, w_co2 - w_32, w_d - w_w, dt_e]

    return rhs


@pytest.mark.parametrize("f2_n, app", [(0.0, 0.45), (400.0, 0.6)])
def test_slipping_stretch_matches_independent_ode(f2_n, app):
    g1, g2 = 1, 2
    f1_n = 1500.0
    w_e0 = 3000.0 / RPM_PER_RAD_S
    w_p1_0 = 150.0                                  # P1 at ~1430 rpm: engine 164 rad/s faster
    v0 = w_p1_0 / hand_overall_ratio(PS, g1) * PS["vehicle.tyre_radius_m"]
    pt = Powertrain(gear_p1=g1, gear_p2=g2, v0_m_s=v0)
    x = pt.x
    x[K.X_WE] = w_e0
    x[K.X_F1], x[K.X_F2] = f1_n, f2_n
    x[K.X_TE] = app * full_load_gross_nm(PS, w_e0)
    pt.e_initial_j = pt.stored_energy_j()
    pt.set_inputs(Inputs(app=app, force_c1_set_n=f1_n, force_c2_set_n=f2_n, sync_p1=g1, sync_p2=g2))
    y0 = [x[K.X_WE], x[K.X_WCO1], x[K.X_WCO2], x[K.X_WD], x[K.X_WW],
          x[K.X_PHI1], x[K.X_PHI2], x[K.X_PHI3], x[K.X_TE]]
    t_samples = [0.1, 0.2, 0.3, 0.4, 0.5]

    def slip1(_t, y):
        return y[0] - y[1]

    def slip2(_t, y):
        return y[0] - y[2]
    slip1.terminal = slip2.terminal = True           # a lock-up would end the slipping-mode ODE
    sol = solve_ivp(_thesis_rhs(PS, g1, g2, f1_n, f2_n, app), (0.0, 0.5), y0, method="LSODA",
                    t_eval=t_samples, events=(slip1, slip2), rtol=1e-8, atol=1e-9)
    assert sol.success and sol.status == 0, "a slip reached zero in the ODE: choose another stretch"

    names = ("engine", "clutch out 1", "clutch out 2", "differential", "wheel")
    idx = (K.X_WE, K.X_WCO1, K.X_WCO2, K.X_WD, K.X_WW)
    worst = 0.0
    for j, _t in enumerate(t_samples):
        pt.advance(0.1)
        # the comparison is only meaningful if neither clutch locked or unlocked on the way
        assert pt.out[K.O_LOCK1_T] < 0 and pt.out[K.O_LOCK2_T] < 0, "a clutch locked in the stretch"
        assert not pt.locked_c1 and not pt.locked_c2
        assert pt.omega_engine_rad_s - pt.omega_co1_rad_s > 1.0
        assert pt.omega_engine_rad_s - pt.omega_co2_rad_s > 1.0
        assert pt.force_c1_n == f1_n and pt.force_c2_n == f2_n
        assert not pt.idle_active
        for name, k, ref in zip(names, idx, sol.y[:5, j]):
            err = abs(pt.x[k] - ref) / abs(ref)
            worst = max(worst, err)
            assert err < 0.002, f"t={_t}: {name} {pt.x[k]:.6f} vs ODE {ref:.6f} rad/s ({err * 100:.4f} %)"
    # the stretch is not trivial: the engine and the car both changed speed noticeably
    assert abs(sol.y[0, -1] - w_e0) > 10.0
    assert sol.y[4, -1] > 1.05 * y0[4]
    print(f"slip stretch F2={f2_n}: worst speed error {worst * 100:.5f} %")


def test_kernel_is_second_order_against_the_independent_ode():
    """Halving the step quarters the kernel's error on a slipping stretch (engine and both clutch
    output sides free, the driveline on its springs) against the thesis ODE written out again
    above: the mid-step speeds and the torque lag's mean make the step second order (plant.kernel).
    A first-order step (forces at the speeds at the start of the step) halves it only."""
    g1, g2, f1_n, f2_n, app = 1, 2, 1500.0, 400.0, 0.6
    w_e0 = 3000.0 / RPM_PER_RAD_S
    sol = None
    errors = []
    for dt in (DT, DT / 2):
        ps = PS.with_overrides({"sim.step_s": dt})
        v0 = 150.0 / hand_overall_ratio(ps, g1) * ps["vehicle.tyre_radius_m"]
        pt = Powertrain(ps, gear_p1=g1, gear_p2=g2, v0_m_s=v0)
        x = pt.x
        x[K.X_WE] = w_e0
        x[K.X_F1], x[K.X_F2] = f1_n, f2_n
        x[K.X_TE] = app * full_load_gross_nm(ps, w_e0)
        pt.set_inputs(Inputs(app=app, force_c1_set_n=f1_n, force_c2_set_n=f2_n, sync_p1=g1, sync_p2=g2))
        if sol is None:
            y0 = [x[K.X_WE], x[K.X_WCO1], x[K.X_WCO2], x[K.X_WD], x[K.X_WW],
                  x[K.X_PHI1], x[K.X_PHI2], x[K.X_PHI3], x[K.X_TE]]
            sol = solve_ivp(_thesis_rhs(ps, g1, g2, f1_n, f2_n, app), (0.0, 0.3), y0,
                            method="DOP853", t_eval=[0.1, 0.2, 0.3], rtol=1e-12, atol=1e-12)
        worst = 0.0
        for j in range(3):
            pt.advance(0.1)
            assert not pt.locked_c1 and not pt.locked_c2 and not pt.idle_active
            got = pt.x[[K.X_WE, K.X_WCO1, K.X_WCO2, K.X_WD, K.X_WW]]
            worst = max(worst, float(np.max(np.abs(got - sol.y[:5, j]))))
        errors.append(worst)
    ratio = errors[0] / errors[1]
    print(f"speed error at {DT * 1e3} ms: {errors[0]:.2e} rad/s, at half: {errors[1]:.2e} (ratio {ratio:.2f})")
    assert errors[0] < 0.01, "the kernel drifted from the thesis ODE"
    assert 3.0 < ratio < 5.0, f"halving the step divided the error by {ratio:.2f}, not ~4"


# =================================================================================================
# e. energy balance over an open-loop drive
# =================================================================================================

def _ramp(pt, duration_s, chunk_s=0.01, **fields):
    """Hold Inputs for duration_s; callable fields get the ramp fraction s in (0, 1]."""
    n = int(round(duration_s / chunk_s))
    for i in range(n):
        s = (i + 1) / n
        pt.set_inputs(Inputs(**{k: (v(s) if callable(v) else v) for k, v in fields.items()}))
        pt.advance(chunk_s)


def test_energy_balance_over_open_loop_drive():
    pt = Powertrain(gear_p1=1, gear_p2=0)                 # P2 starts in neutral
    grade = 0.05
    m_g = PS["vehicle.mass_kg"] * PS["vehicle.gravity_m_s2"]
    seen = {"c1_locked": False, "c2_locked": False}

    def checkpoint(phase):
        # the kernel books every power term at midpoint velocities (exact kinetic bookkeeping, an
        # O(k dphi^2) spring residue): mid-drive, with the car moving, each phase closes far
        # tighter than the 0.5 % spec
        err = pt.energy_balance_error()
        assert abs(err) < 1e-4, f"after {phase}: energy balance error {err:.3e}"

    _ramp(pt, 0.5, app=0.0, sync_p2=0)                                # idle in 1st/N
    # manual launch: C1 force ramp
    _ramp(pt, 2.0, app=0.35, force_c1_set_n=lambda s: 2500.0 * s, sync_p2=0)
    _ramp(pt, 1.0, app=0.35, force_c1_set_n=2500.0, sync_p2=0)
    seen["c1_locked"] = pt.locked_c1
    # then preselect 2nd from neutral on the free shaft (dog-in + synchronizer ramp)
    _ramp(pt, 2.0, app=0.35, force_c1_set_n=2500.0, sync_p2=2)
    assert pt.sync_engaged(2) == 2
    assert pt.omega_p2_rad_s == pytest.approx(hand_overall_ratio(PS, 2) * pt.omega_diff_rad_s, rel=1e-9)
    checkpoint("launch")
    assert pt.v_vehicle_m_s > 3.0
    # 1-2 crossover: C1 down, C2 up
    _ramp(pt, 0.4, app=0.35, force_c1_set_n=lambda s: 2500.0 * (1 - s), force_c2_set_n=lambda s: 2500.0 * s)
    _ramp(pt, 1.5, app=0.35, force_c2_set_n=2500.0)
    seen["c2_locked"] = pt.locked_c2
    checkpoint("1-2 crossover")
    # preselect 3rd on the free shaft, then up a grade
    e_grade0, e_roll0, pos0 = pt.x[K.X_E_GRADE], pt.x[K.X_E_ROLL], pt.distance_m
    _ramp(pt, 2.0, app=0.5, force_c2_set_n=2500.0, sync_p1=3, grade_rad=grade)
    d_grade = pt.distance_m - pos0
    assert d_grade > 10.0
    # grade work m g sin(alpha) (3.50) and rolling work m g f cos(alpha) (3.52) times the distance
    assert pt.x[K.X_E_GRADE] - e_grade0 == pytest.approx(m_g * math.sin(grade) * d_grade, rel=1e-6)
    f_roll = PS["vehicle.rolling_resistance"] * m_g * math.cos(grade)
    assert pt.x[K.X_E_ROLL] - e_roll0 == pytest.approx(f_roll * d_grade, rel=1e-6)
    assert pt.sync_engaged(1) == 3
    checkpoint("grade with 3rd preselected")
    # release and brake to a stop on the flat
    _ramp(pt, 0.3, app=0.0, force_c2_set_n=lambda s: 2500.0 * (1 - s), sync_p1=3, grade_rad=grade)
    _ramp(pt, 8.0, app=0.0, brake=0.4, sync_p1=3)
    assert pt.v_vehicle_m_s == 0.0, "the car did not come to a stop"
    assert seen == {"c1_locked": True, "c2_locked": True}, seen

    e = pt.energy_terms_j()
    for term in ("clutch_friction_c1", "clutch_friction_c2", "damping", "rolling", "aero", "brake",
                 "engine_losses"):
        assert e[term] >= 0.0, f"{term} = {e[term]} J must be a sink"
    for term in ("clutch_friction_c1", "clutch_friction_c2", "rolling", "aero", "brake"):
        assert e[term] > 0.0, f"{term} never acted: the drive does not exercise it"
    assert e["engine_work"] > 0.0
    err = pt.energy_balance_error()
    assert abs(err) < 0.005, f"energy balance error {err:.3e} ({err * 100:.5f} %), terms {e}"
    checkpoint("braking to a stop")
    print(f"energy balance error over the drive: {err:.3e}")


# =================================================================================================
# f. numba vs plain Python
# =================================================================================================

def test_numba_and_pure_python_kernels_agree():
    adv_py = pure_python_advance()
    pt = Powertrain(gear_p1=1, gear_p2=2)
    pt.set_inputs(Inputs(app=0.35, force_c1_set_n=1800.0, sync_p2=4))   # launch + 2-4 preselect
    history = []
    while not pt.locked_c1:
        history.append(pt.x.copy())
        pt.advance(0.01)
        assert pt.t_s < 10.0, "C1 never locked"
    x0 = history[-10] if len(history) >= 10 else history[0]    # ~0.1 s before the lock-up
    u = pt.u.copy()
    u[K.U_SYNC2] = 6.0                                           # and a 4-6 change inside the window
    u[K.U_F1_SET] = 2500.0
    x_nb, x_py = x0.copy(), x0.copy()
    o_nb, o_py = K.new_out(), K.new_out()
    n = int(round(0.2 / DT))
    K.advance(x_nb, pt.p.copy(), u.copy(), n, o_nb, pt.map_w.copy(), pt.map_t.copy())
    adv_py(x_py, pt.p.copy(), u.copy(), n, o_py, pt.map_w.copy(), pt.map_t.copy())
    # the window exercises slip, lock-up, a force change and a synchronizer ramp
    assert o_nb[K.O_LOCK1_T] > 0.0 and x_nb[K.X_LOCK1] == 1.0
    assert x_nb[K.X_SYN + 6 + K.S_ENG] in (6.0, 8.0) and x_nb[K.X_R2] != x0[K.X_R2]
    assert_states_close(x_nb, x_py, 1e-9)
    assert_states_close(o_nb, o_py, 1e-9)


def test_kernel_without_numba_runtime_gives_the_bits_of_the_default_compile():
    """The kernel is compiled without numba's reference counting (plant.kernel.JIT, ~30 % of a
    step). The same source compiled with it (the other options the same) gives the very same
    bits, through slip, lock-up, a force change and a synchronizer ramp (the Case 1 replay in
    bench/plant_kernel.py checks 40 s of it)."""
    from numba import njit
    assert K.advance.targetoptions.get("_nrt") is False
    adv_nrt = njit(**{k: v for k, v in K.JIT.items() if k != "_nrt"})(K.advance.py_func)
    pt = Powertrain(gear_p1=1, gear_p2=2)
    pt.set_inputs(Inputs(app=0.35, force_c1_set_n=1800.0, sync_p2=4))
    x_a, x_b = pt.x.copy(), pt.x.copy()
    o_a, o_b = K.new_out(), K.new_out()
    for k in range(300):
        if k == 200:
            pt.set_inputs(Inputs(app=0.35, force_c1_set_n=2500.0, sync_p2=6))
        K.advance(x_a, pt.p, pt.u, 100, o_a, pt.map_w, pt.map_t)
        adv_nrt(x_b, pt.p, pt.u, 100, o_b, pt.map_w, pt.map_t)
        assert x_a.tobytes() == x_b.tobytes() and o_a.tobytes() == o_b.tobytes(), k
    assert x_a[K.X_LOCK1] == 1.0 and x_a[K.X_R2] == pt.p[K.P_RATIO + 6]      # it did lock and shift


def test_interp_walk_is_interp_from_any_start_and_any_kept_slope():
    """The kernel looks up the full-load curve from the interval it found the step before and
    keeps that interval's slope (interp_walk); it must give np.interp's value (to rounding: a
    multiply by the slope instead of a division) wherever it starts and whatever slope it kept,
    at knots, exactly on them, and beyond the ends."""
    pt = Powertrain()
    xs, ys = pt.map_w, pt.map_t
    rnd = np.random.default_rng(7)
    probes = np.concatenate([rnd.uniform(xs[0] - 50.0, xs[-1] + 50.0, 3000), xs,
                             np.nextafter(xs, -np.inf), np.nextafter(xs, np.inf)])
    scale = float(np.max(np.abs(ys)))

    def slope_of(k):
        return (ys[k + 1] - ys[k]) / (xs[k + 1] - xs[k]) if k >= 0 else 0.0

    j, j_slope, slope = 0, -1, 0.0
    for w in probes:
        want = float(np.interp(w, xs, ys))
        assert abs(K.interp(w, xs, ys) - want) <= 1e-13 * scale  # the bisection (ECM's reports)
        for start, kept in ((j, j_slope), (0, -1), (len(xs) - 2, 0), (int(rnd.integers(0, len(xs) - 1)), j)):
            kept_slope = slope if kept == j_slope else slope_of(kept)
            got, j_found, js, sl = K.interp_walk(w, xs, ys, start, kept, kept_slope)
            assert abs(got - want) <= 1e-13 * scale, (w, start, kept)
            if w in xs:
                assert got == want, (w, start)                  # a knot is hit exactly
            assert 0 <= j_found <= len(xs) - 2
            if xs[0] < w < xs[-1]:
                # the slope handed back is its interval's own, for the next call to keep
                assert js == j_found and sl == pytest.approx(slope_of(js), rel=1e-15)
        j, j_slope, slope = j_found, js, sl
    # a slow sweep as the engine makes it: the interval found is the one the value lies in, and
    # the slope is computed again only when the interval changes
    j, j_slope, slope, changes = 0, -1, 0.0, 0
    for w in np.linspace(xs[0] + 1e-9, xs[-1] - 1e-9, 500):
        before = j_slope
        _, j, j_slope, slope = K.interp_walk(w, xs, ys, j, j_slope, slope)
        assert xs[j] <= w < xs[j + 1]
        changes += j_slope != before
    assert changes == len(xs) - 1


# =================================================================================================
# g. stick-slip invariants
# =================================================================================================

def test_locked_clutch_breaks_away_when_force_drops_below_carried_torque():
    cap_per_n = static_capacity_per_n(PS)
    j_e, j_co = PS["engine.inertia_kgm2"], PS["clutch.output_inertia_kgm2"]
    k1, c1, c_e = (PS["clutch.spring_stiffness_nm_rad"], PS["clutch.spring_damping_nm_s_rad"],
                   PS["engine.loss_coeff_nm_s_rad"])
    pt = Powertrain(gear_p1=1, gear_p2=2, v0_m_s=5.0)
    start_locked(pt, 1, 2500.0, app=0.5, gear_p1=1, gear_p2=2)
    pt.advance(1.0)
    assert pt.locked_c1
    f_set = 2500.0
    broke_at = None
    carried_before = None
    for _ in range(20000):
        f_set -= 0.2                                  # 2000 N/s, slower than the actuator
        pt.u[K.U_F1_SET] = f_set
        x0 = pt.x.copy()
        _step(pt)
        tc1, f1 = pt.out[K.O_TC1], pt.x[K.X_F1]
        assert abs(tc1) <= f1 * cap_per_n * (1 + 1e-12) + 1e-12, f"|T_C1| {tc1} above F mu_st Rm Z at F={f1}"
        if x0[K.X_LOCK1] and pt.x[K.X_LOCK1]:
            # engaged-clutch torque of eq. 3.21 (other clutch open: T_C,dis = 0), from the state:
            # speed terms at the mid-step speeds, the engine torque as its mean over the step
            def mid(i):
                a, a_before = x0[K.X_ACC + i], x0[K.X_ACC_BEFORE + i]
                return x0[i] + DT / 2 * a + 3 * DT / 8 * (a - a_before)
            t_kc1 = k1 * x0[K.X_PHI1] + c1 * (mid(K.X_WCO1) - mid(K.X_WP1))
            drive = 0.5 * (x0[K.X_TE] + pt.x[K.X_TE]) - c_e * mid(K.X_WE)
            assert tc1 == pytest.approx((drive * j_co + t_kc1 * j_e) / (j_co + j_e), rel=1e-9, abs=1e-9)
            carried_before = tc1
        if broke_at is None and not pt.x[K.X_LOCK1]:
            broke_at = f1
            assert carried_before is not None
            # it broke where the capacity fell to the torque it carried
            assert f1 * cap_per_n == pytest.approx(abs(carried_before), rel=0.01)
            assert abs(tc1) == pytest.approx(f1 * cap_per_n, rel=1e-9)
        if broke_at is not None:
            assert not pt.x[K.X_LOCK1], "the clutch re-locked while its force kept falling"
            if f1 < 0.5 * broke_at:
                break
    assert broke_at is not None, "the clutch never broke away"
    assert pt.omega_engine_rad_s - pt.omega_co1_rad_s > 1.0, "no slip developed after break-away"


def test_slipping_clutch_locks_when_slip_crosses_zero():
    cap_per_n = static_capacity_per_n(PS)
    pt = Powertrain(gear_p1=1, gear_p2=2)
    pt.set_inputs(Inputs(app=0.35))
    rate, f_end = 1000.0, 2500.0                     # launch with a C1 force ramp of 1000 N/s
    slip_prev = None
    locked_step = None
    for i in range(80000):
        pt.u[K.U_F1_SET] = min(f_end, rate * pt.t_s)
        _step(pt)
        assert abs(pt.out[K.O_TC1]) <= pt.x[K.X_F1] * cap_per_n * (1 + 1e-12) + 1e-12
        slip = pt.omega_engine_rad_s - pt.omega_co1_rad_s
        if pt.locked_c1:
            locked_step = i
            assert slip_prev is not None and slip_prev > 0.0, "locked without positive slip before"
            break
        slip_prev = slip
    assert locked_step is not None, "C1 never locked"
    assert not pt.stalled
    for _ in range(3000):
        pt.u[K.U_F1_SET] = min(f_end, rate * pt.t_s)
        _step(pt)
        assert pt.locked_c1, "C1 let go though its capacity is far above the engine torque"
        assert pt.omega_engine_rad_s == pt.omega_co1_rad_s
    assert not pt.stalled and pt.v_vehicle_m_s > 0.1


# =================================================================================================
# h. synchronizer
# =================================================================================================

def test_synchronizer_change_1_to_3():
    v0 = 50.0 / KMH_PER_M_S
    pt = Powertrain(gear_p1=1, gear_p2=2, v0_m_s=v0)
    r1, r3 = hand_overall_ratio(PS, 1), hand_overall_ratio(PS, 3)
    f_open = PS["gearbox.sync_open_force_n"]

    # C1 held above the open threshold: the change must not start
    pt.set_inputs(Inputs(sync_p1=1, force_c1_set_n=3.0 * f_open))
    pt.advance(0.05)
    assert pt.force_c1_n == 3.0 * f_open
    pt.set_inputs(Inputs(sync_p1=3, force_c1_set_n=3.0 * f_open))
    for _ in range(300):
        pt.advance(0.001)
        assert pt.sync_engaged(1) == 1, "synchronizer moved with C1 force above the open threshold"
        assert pt.x[K.X_R1] == r1 or pt.x[K.X_R1] == pytest.approx(r1, rel=1e-12)
        assert pt.omega_p1_rad_s == pytest.approx(r1 * pt.omega_diff_rad_s, rel=1e-12)
    assert pt.force_c1_n > f_open

    # release C1: the change starts in the very step the force falls to the threshold
    pt.set_inputs(Inputs(sync_p1=3, force_c1_set_n=0.0))
    started = False
    for _ in range(2000):
        f_before = pt.force_c1_n
        _step(pt)
        if pt.sync_engaged(1) == 8:
            assert pt.force_c1_n <= f_open < f_before
            started = True
            break
        assert pt.force_c1_n > f_open
    assert started
    t_start = pt.t_s - DT
    residue_start = _residue_j(pt)
    w_d_start = pt.omega_diff_rad_s
    # a constant cone torque T_sync decelerates the free half (P1 + clutch output) from the 1st-gear
    # to the 3rd-gear speed: t = J dw / T
    j_free = PS["gearbox.p1_inertia_kgm2"] + PS["clutch.output_inertia_kgm2"]
    t_expect = max(j_free * (r1 - r3) * abs(w_d_start) / PS["gearbox.sync_torque_nm"],
                   PS["gearbox.sync_time_min_s"])

    w_prev = pt.omega_p1_rad_s
    while pt.sync_engaged(1) == 8:
        _step(pt, 10)
        assert pt.omega_p1_rad_s <= w_prev + 1e-9, "P1 speed not monotone during the 1-3 change"
        w_prev = pt.omega_p1_rad_s
        assert pt.t_s - t_start < 1.0, "synchronizer never finished"
    assert pt.sync_engaged(1) == 3
    duration = pt.t_s - t_start
    assert 0.05 <= duration <= 0.3, f"1-3 change took {duration:.3f} s"
    assert duration == pytest.approx(t_expect, abs=0.002)
    # the shaft now runs at the 3rd-gear speed
    assert pt.omega_p1_rad_s == pytest.approx(r3 * pt.omega_diff_rad_s, rel=1e-9)
    assert pt.omega_p1_rad_s == pytest.approx(r3 * w_d_start, rel=0.02)
    pt.advance(0.2)
    assert pt.sync_engaged(1) == 3
    assert pt.omega_p1_rad_s == pytest.approx(r3 * pt.omega_diff_rad_s, rel=1e-9)
    # the change is a friction cone's: its heat is booked, and whatever the balance misses over the
    # change must be small against the kinetic energy the change moved
    moved = 0.5 * PS["gearbox.p1_inertia_kgm2"] * (r1 ** 2 - r3 ** 2) * w_d_start ** 2
    miss = _residue_j(pt) - residue_start
    assert abs(miss) < 0.005 * moved, f"ramp energy residue {miss:.3f} J of {moved:.0f} J moved"


@pytest.mark.parametrize("gear_from, gear_to", [(1, 3), (3, 1)])
def test_synchronizer_is_a_friction_cone_half_the_relative_energy_is_heat(gear_from, gear_to):
    """A cone synchronizer brings the free shaft (P1 + clutch output, J) from w0 to the target
    gear's speed w1 = r_to w_d as a slipping clutch does: at w_d nearly constant its torque T
    works on the output at r_to w_d for J |w0 - w1| / T, so the output gets J (w0 - w1) w1 and
    the cone turns the rest of the shaft's energy change, J (w0 - w1)^2 / 2, into heat -- either
    way, up or down. (An ideal variator would give the output all of the change and heat none:
    what the plant did before, the car pushed by 1.9x the cone's torque in a 1-3.) The shafts'
    bearing drag is set to 0 here: it would share the cone's work (0.004 N m s/rad x ~470 rad/s
    is ~5 % of it), and it is booked as damping."""
    v0 = 50.0 / KMH_PER_M_S
    pt = Powertrain(gear_p1=gear_from, gear_p2=2, v0_m_s=v0)
    pt.p[K.P_CG] = 0.0
    pt.set_inputs(Inputs(sync_p1=gear_from))
    pt.advance(0.05)
    j_free = PS["gearbox.p1_inertia_kgm2"] + PS["clutch.output_inertia_kgm2"]
    w0 = pt.omega_p1_rad_s
    heat0 = pt.energy_terms_j()["synchronizer_friction"]
    pt.set_inputs(Inputs(sync_p1=gear_to))
    _step(pt)
    assert pt.sync_engaged(1) == 8
    while pt.sync_engaged(1) == 8:
        _step(pt)
    w1 = pt.omega_p1_rad_s
    assert w1 == pytest.approx(hand_overall_ratio(PS, gear_to) * pt.omega_diff_rad_s, rel=1e-9)
    heat = pt.energy_terms_j()["synchronizer_friction"] - heat0
    expected = 0.5 * j_free * (w0 - w1) ** 2
    assert heat > 0.0
    assert heat == pytest.approx(expected, rel=0.025), (heat, expected)     # w_d moves 0.5-1.8 %
    assert _residue_j(pt) == pytest.approx(0.0, abs=1e-3 * expected)


def _change_1_to_3(force_n, switch_after_s=None, force_after_n=None):
    """A 1-3 on P1 at 50 km/h (C1 open) under a shift-fork force: (duration, P1 speed at the
    start, P1 speed at the switch or None, the cone's heat, the balance residue over the change).
    The shafts' bearing drag is 0 here: over a slow change it takes a growing share of the cone's
    work (it is booked as damping)."""
    v0 = 50.0 / KMH_PER_M_S
    pt = Powertrain(gear_p1=1, gear_p2=2, v0_m_s=v0)
    pt.p[K.P_CG] = 0.0
    pt.set_inputs(Inputs(sync_p1=1))
    pt.advance(0.05)
    heat0, residue0 = pt.energy_terms_j()["synchronizer_friction"], _residue_j(pt)
    w0 = pt.omega_p1_rad_s
    pt.set_inputs(Inputs(sync_p1=3, sync_force_p1_n=force_n))
    t0 = pt.t_s
    _step(pt)
    assert pt.sync_engaged(1) == 8
    w_switch = None
    while pt.sync_engaged(1) == 8:
        if switch_after_s is not None and w_switch is None and pt.t_s - t0 >= switch_after_s - 1e-9:
            w_switch = pt.omega_p1_rad_s
            pt.set_inputs(Inputs(sync_p1=3, sync_force_p1_n=force_after_n))
        _step(pt)
        assert pt.t_s - t0 < 3.0, "synchronizer never finished"
    return (pt.t_s - t0, w0, w_switch, pt.energy_terms_j()["synchronizer_friction"] - heat0,
            _residue_j(pt) - residue0, pt)


@pytest.mark.parametrize("force_n", [0.0, 700.0, 350.0, 5000.0])
def test_synchronizer_torque_follows_the_shift_fork_force(force_n):
    """The cone torque is proportional to the fork's force up to its full force
    (gearbox.sync_force_max_n gives gearbox.sync_torque_nm; 0, what a TCM that does not command
    the force sends, and anything above are the full force): a 1-3 at half the force takes twice
    as long, and the cone's heat is the same J dw^2 / 2 whatever the torque."""
    full_n, full_nm = PS["gearbox.sync_force_max_n"], PS["gearbox.sync_torque_nm"]
    torque = full_nm * (min(force_n, full_n) / full_n if force_n > 0 else 1.0)
    duration, w0, _, heat, residue, pt = _change_1_to_3(force_n)
    j_free = PS["gearbox.p1_inertia_kgm2"] + PS["clutch.output_inertia_kgm2"]
    w1 = pt.omega_p1_rad_s
    assert w1 == pytest.approx(hand_overall_ratio(PS, 3) * pt.omega_diff_rad_s, rel=1e-9)
    assert duration == pytest.approx(max(j_free * abs(w0 - w1) / torque, PS["gearbox.sync_time_min_s"]),
                                     rel=0.03), (duration, torque)          # w_d moves ~1 % meanwhile
    assert heat == pytest.approx(0.5 * j_free * (w0 - w1) ** 2, rel=0.025), heat
    assert abs(residue) < 1e-3 * heat


def test_a_new_fork_force_mid_change_closes_the_gap_left_at_the_new_torque():
    """A change begun gently (350 N: a quarter of the cone torque) and pushed to the full force
    after 0.2 s (a shift now waits on it): the rest of the gap closes at the full torque, so the
    change ends J |gap left| / T_full after the switch, and the energy books still close."""
    j_free = PS["gearbox.p1_inertia_kgm2"] + PS["clutch.output_inertia_kgm2"]
    gentle, _, _, _, _, _ = _change_1_to_3(350.0)
    duration, w0, w_switch, heat, residue, pt = _change_1_to_3(350.0, switch_after_s=0.2, force_after_n=0.0)
    w1 = pt.omega_p1_rad_s
    left_s = j_free * abs(w_switch - w1) / PS["gearbox.sync_torque_nm"]
    assert duration == pytest.approx(0.2 + left_s, abs=0.003), (duration, left_s)
    assert duration < gentle - 0.3, (duration, gentle)
    assert w1 == pytest.approx(hand_overall_ratio(PS, 3) * pt.omega_diff_rad_s, rel=1e-9)
    assert heat == pytest.approx(0.5 * j_free * (w0 - w1) ** 2, rel=0.025)
    assert abs(residue) < 1e-3 * heat


# =================================================================================================
# i. idle governor and stall
# =================================================================================================

@pytest.mark.parametrize("start_rpm", [1500.0, 600.0])
def test_idle_settles_at_set_point(start_rpm):
    pt = Powertrain()
    pt.x[K.X_WE] = start_rpm / RPM_PER_RAD_S
    pt.e_initial_j = pt.stored_energy_j()
    pt.set_inputs(Inputs(app=0.0))
    pt.advance(5.0)
    rpm = pt.omega_engine_rad_s * RPM_PER_RAD_S
    assert rpm == pytest.approx(PS["engine.idle_speed_rpm"], abs=10.0), f"idle at {rpm:.1f} rpm"
    assert not pt.stalled


def _free_engine_peak_rpm(**inputs) -> float:
    pt = Powertrain()
    pt.set_inputs(Inputs(app=1.0, **inputs))
    w_max = 0.0
    for _ in range(300):
        pt.advance(0.01)
        w_max = max(w_max, pt.omega_engine_rad_s)
    return w_max * RPM_PER_RAD_S


def test_rev_limiter_holds_a_free_engine_whatever_the_tcm_asks():
    """Clutches open, full pedal: the fuel cut holds the engine just past its limiter (the torque
    fades over the band, the engine's torque lag overshoots it by ~100 rpm), and a TCM's torque
    raise of 150 N m on top changes nothing there: an ECM protects its engine first (with the
    raise applied after the cut, a downshift's blip on a free-flaring engine reached 9373 rpm)."""
    plain = _free_engine_peak_rpm()
    raised = _free_engine_peak_rpm(torque_request_mode=2, torque_request_nm=150.0)
    lim, band = PS["engine.rev_limit_rpm"], PS["engine.rev_limit_band_rpm"]
    assert lim < plain < lim + 2.0 * band, plain
    assert raised < plain + 20.0, (raised, plain)


def _apply_clutch_at_standstill(force_n, rate_n_s=1000.0, hold_s=3.0):
    pt = Powertrain(gear_p1=1, gear_p2=2)
    n = int(math.ceil(force_n / rate_n_s / 0.01))
    w_min = pt.omega_engine_rad_s
    for i in range(n + int(hold_s / 0.01)):
        f = min(force_n, (i + 1) * 0.01 * rate_n_s)
        pt.set_inputs(Inputs(app=0.0, force_c1_set_n=f, brake=1.0))
        pt.advance(0.01)
        w_min = min(w_min, pt.omega_engine_rad_s)
        assert pt.v_vehicle_m_s == 0.0, "the held brake let the car move"
    return pt, w_min


def test_governor_holds_idle_against_moderate_clutch_load():
    w_idle = PS["engine.idle_speed_rpm"] / RPM_PER_RAD_S
    c_e = PS["engine.loss_coeff_nm_s_rad"]
    slip_torque_per_n = hand_mu_dyn(PS, w_idle) * hand_mean_radius_m(PS) * PS["clutch.friction_surfaces"]
    # moderate: clutch drag + losses use 60 % of the governor's integral authority
    f_mod = (0.6 * PS["engine.idle_torque_max_nm"] - c_e * w_idle) / slip_torque_per_n
    pt, w_min = _apply_clutch_at_standstill(f_mod)
    assert not pt.stalled
    assert w_min * RPM_PER_RAD_S > PS["engine.stall_speed_rpm"]
    assert pt.omega_engine_rad_s * RPM_PER_RAD_S == pytest.approx(PS["engine.idle_speed_rpm"], abs=10.0)
    assert pt.force_c1_n == pytest.approx(f_mod)
    assert pt.idle_active


def test_large_clutch_force_stalls_the_engine():
    w_idle = PS["engine.idle_speed_rpm"] / RPM_PER_RAD_S
    slip_torque_per_n = hand_mu_dyn(PS, w_idle) * hand_mean_radius_m(PS) * PS["clutch.friction_surfaces"]
    t_max = max(full_load_gross_nm(PS, w) for w in np.linspace(0.0, w_idle, 50))
    # large: even at the idle slip the clutch takes 1.5x the most the engine can make there
    f_big = min(1.5 * t_max / slip_torque_per_n, PS["clutch.actuator_force_max_n"])
    pt, _ = _apply_clutch_at_standstill(f_big)
    assert pt.stalled
    assert pt.omega_engine_rad_s == 0.0
    assert pt.engine_torque_net_nm <= 0.0


def test_energy_balance_holds_while_stalled_in_gear():
    w_idle = PS["engine.idle_speed_rpm"] / RPM_PER_RAD_S
    slip_torque_per_n = hand_mu_dyn(PS, w_idle) * hand_mean_radius_m(PS) * PS["clutch.friction_surfaces"]
    t_max = max(full_load_gross_nm(PS, w) for w in np.linspace(0.0, w_idle, 50))
    pt, _ = _apply_clutch_at_standstill(min(1.5 * t_max / slip_torque_per_n, 6000.0), hold_s=1.0)
    assert pt.stalled

    r0 = _residue_j(pt)
    phi0 = pt.x[K.X_PHI1]
    pt.advance(1.0)                         # nothing moves: engine stalled, brake holding
    drift = _residue_j(pt) - r0
    # the kernel doc allows an O(k dphi^2) spring residue; 10 mJ over a second is far above that
    assert abs(drift) < 0.01, f"balance drifted by {drift:.3f} J in 1 s stalled"
    assert pt.x[K.X_PHI1] == pytest.approx(phi0, abs=1e-3)


def test_an_edit_of_any_kernel_module_drops_every_cached_kernel_function(tmp_path):
    """numba checks a cache entry only against the file that defines the function; the kernel's
    own check (plant.kernel_layout.drop_stale_kernel_cache) drops all kernel entries when any
    kernel*.py changed, and keeps them while none did."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path
    src = Path(__file__).resolve().parents[1] / "plant"
    pkg = tmp_path / "plant"
    pkg.mkdir()
    for f in src.glob("*.py"):
        shutil.copy2(f, pkg / f.name)
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    env.pop("NUMBA_CACHE_DIR", None)

    def load():
        subprocess.run([sys.executable, "-c", "import plant.kernel_layout"], cwd=tmp_path, env=env, check=True)

    cache = pkg / "__pycache__"
    cache.mkdir(exist_ok=True)
    load()
    entries = [cache / "kernel_step.advance-12.py311.nbi", cache / "kernel_step.advance-12.py311.1.nbc",
               cache / "kernel_clutch.mu_dyn-9.py311.nbi"]
    for e in entries:
        e.write_bytes(b"compiled")
    load()
    assert all(e.exists() for e in entries)                 # sources unchanged: the cache stays
    (cache / "kernel_sources.sha256").unlink()
    load()
    assert not any(e.exists() for e in entries)             # built from sources nobody recorded: gone
    for e in entries:
        e.write_bytes(b"compiled")
    with open(pkg / "kernel_clutch.py", "a") as f:
        f.write("\n# an edit\n")
    load()
    assert not any(e.exists() for e in entries)             # one module edited: every kernel entry goes
    assert (cache / "kernel_sources.sha256").is_file()
