"""The powertrain as an object: parameter packing, initial state, named readings, energy balance.

`Powertrain` wraps the numba kernel (`plant.kernel.advance`) with SI-named inputs and outputs; it
knows nothing of CAN. The CAN node around it is `plant.node.PlantNode`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import kernel as K
from .params import (NEUTRAL, P1_GEARS, P2_GEARS, REVERSE, ParamSet, load_params,
                     mean_clutch_radius_m, overall_ratio)

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)


def pack_params(ps: ParamSet) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parameter vector and the engine's gross full-load map (omega [rad/s], torque [N m])."""
    p = np.zeros(K.N_PARAM_TOTAL)
    r = ps["vehicle.tyre_radius_m"]
    id1, id2 = ps["gearbox.final_drive_s1"], ps["gearbox.final_drive_s2"]
    p[K.P_DT] = ps["sim.step_s"]
    p[K.P_JE] = ps["engine.inertia_kgm2"]
    p[K.P_CE] = ps["engine.loss_coeff_nm_s_rad"]
    p[K.P_W_IDLE] = ps["engine.idle_speed_rpm"] / RPM_PER_RAD_S
    p[K.P_KP_IDLE] = ps["engine.idle_kp_nm_s_rad"]
    p[K.P_KI_IDLE] = ps["engine.idle_ki_nm_rad"]
    p[K.P_TIDLE_MAX] = ps["engine.idle_torque_max_nm"]
    p[K.P_TAU_E] = ps["engine.torque_lag_s"]
    p[K.P_TAU_INT] = ps["engine.intervention_lag_s"]
    p[K.P_W_STALL] = ps["engine.stall_speed_rpm"] / RPM_PER_RAD_S
    p[K.P_RM] = mean_clutch_radius_m(ps)
    p[K.P_Z] = ps["clutch.friction_surfaces"]
    p[K.P_MU_ST] = ps["clutch.mu_static"]
    p[K.P_MU_C] = ps["clutch.mu_coulomb"]
    p[K.P_STRIB_C] = ps["clutch.stribeck_c_s_m"]
    p[K.P_MU_A] = ps["clutch.mu_poly_a_s_m"]
    p[K.P_MU_B] = ps["clutch.mu_poly_b_s2_m2"]
    p[K.P_MU_C3] = ps["clutch.mu_poly_c_s3_m3"]
    p[K.P_JCO] = ps["clutch.output_inertia_kgm2"]
    p[K.P_K1] = ps["clutch.spring_stiffness_nm_rad"]
    p[K.P_C1] = ps["clutch.spring_damping_nm_s_rad"]
    p[K.P_F_RISE] = ps["clutch.actuator_rise_rate_n_s"]
    p[K.P_F_FALL] = ps["clutch.actuator_fall_rate_n_s"]
    p[K.P_F_MAX] = ps["clutch.actuator_force_max_n"]
    p[K.P_HEAT_C] = ps["clutch.heat_capacity_j_k"]
    p[K.P_COOL] = ps["clutch.cooling_w_k"]
    p[K.P_HOUSING_OFF] = ps["clutch.housing_offset_k"]
    p[K.P_JP1] = ps["gearbox.p1_inertia_kgm2"]
    p[K.P_JP2] = ps["gearbox.p2_inertia_kgm2"]
    p[K.P_JFIX] = (ps["gearbox.diff_inertia_kgm2"] + ps["gearbox.s1_inertia_kgm2"] * id1**2
                   + ps["gearbox.s2_inertia_kgm2"] * id2**2)
    p[K.P_CG] = ps["gearbox.p_drag_nm_s_rad"]
    p[K.P_CD] = ps["gearbox.diff_drag_nm_s_rad"]
    p[K.P_SYNC_T] = ps["gearbox.sync_torque_nm"]
    p[K.P_SYNC_TMIN] = ps["gearbox.sync_time_min_s"]
    p[K.P_SYNC_OPEN] = ps["gearbox.sync_open_force_n"]
    p[K.P_K3] = ps["driveline.halfshaft_stiffness_nm_rad"]
    p[K.P_C3] = ps["driveline.halfshaft_damping_nm_s_rad"]
    p[K.P_JW] = ps["driveline.wheel_inertia_kgm2"]
    m_v = ps["vehicle.mass_kg"] + ps["driveline.non_driven_inertia_kgm2"] / r**2   # eq. 3.54
    p[K.P_MEFF] = p[K.P_JW] + m_v * r**2
    p[K.P_M] = ps["vehicle.mass_kg"]
    p[K.P_R] = r
    p[K.P_CDA] = ps["vehicle.drag_coefficient"] * ps["vehicle.frontal_area_m2"] * ps["vehicle.air_density_kg_m3"]
    p[K.P_F] = ps["vehicle.rolling_resistance"]
    p[K.P_G] = ps["vehicle.gravity_m_s2"]
    p[K.P_V_FADE] = ps["vehicle.rolling_fade_speed_m_s"]
    p[K.P_BRAKE_MAX] = ps["driveline.brake_torque_max_nm"]
    p[K.P_PARK_T] = ps["driveline.park_torque_nm"]
    p[K.P_PARK_V] = ps["driveline.park_engage_speed_m_s"]
    p[K.P_W_LIMIT] = ps["engine.rev_limit_rpm"] / RPM_PER_RAD_S
    p[K.P_W_LIMIT_BAND] = ps["engine.rev_limit_band_rpm"] / RPM_PER_RAD_S
    for g in (1, 2, 3, 4, 5, 6, REVERSE):
        p[K.P_RATIO + g] = overall_ratio(ps, g)
    w_tab = np.asarray(ps["engine.full_load_speed_rpm"], dtype=float) / RPM_PER_RAD_S
    t_tab = np.asarray(ps["engine.full_load_brake_torque_nm"], dtype=float) + p[K.P_CE] * w_tab
    if np.any(np.diff(w_tab) <= 0):
        raise ValueError("engine.full_load_speed_rpm must be strictly increasing")
    return p, w_tab, t_tab


@dataclass
class Inputs:
    """What acts on the powertrain during one interval (held constant), SI units."""

    app: float = 0.0                  # accelerator pedal, 0..1
    force_c1_set_n: float = 0.0
    force_c2_set_n: float = 0.0
    sync_p1: int = 1                  # gear code wanted on P1 (0, 1, 3, 5)
    sync_p2: int = 2                  # gear code wanted on P2 (0, 2, 4, 6, 7)
    sync_force_p1_n: float = 0.0      # shift-fork force on P1's synchronizer (<= 0: full force)
    sync_force_p2_n: float = 0.0
    torque_request_mode: int = 0      # 0 none, 1 limit, 2 raise
    torque_request_nm: float = 0.0    # net crank torque
    grade_rad: float = 0.0
    brake: float = 0.0                # brake pedal, 0..1
    park: bool = False
    ambient_c: float = 20.0


class Powertrain:
    """The 5-DoF DCT powertrain at a fixed internal step."""

    def __init__(self, params: ParamSet | None = None, *, gear_p1: int = 1, gear_p2: int = 2,
                 ambient_c: float = 20.0, v0_m_s: float = 0.0):
        self.params = params or load_params()
        self.p, self.map_w, self.map_t = pack_params(self.params)
        self.dt_s = float(self.p[K.P_DT])
        self.x = K.new_state()
        self.out = K.new_out()
        self.u = np.zeros(K.N_INPUT)
        self._sync_force_max_n = float(self.params["gearbox.sync_force_max_n"])
        self._reset(gear_p1, gear_p2, ambient_c, v0_m_s)
        self.e_initial_j = self.stored_energy_j()
        # load the kernel now (zero steps on scratch copies), not in the first step: by then a
        # real-time rig's clock runs, and a cold numba cache compiles for seconds
        K.advance(self.x.copy(), self.p, self.u.copy(), 0, K.new_out(), self.map_w, self.map_t)

    def _reset(self, g1: int, g2: int, ambient_c: float, v0: float) -> None:
        if g1 not in (NEUTRAL, *P1_GEARS) or g2 not in (NEUTRAL, *P2_GEARS):
            raise ValueError(f"gears {g1}/{g2} are not on P1/P2")
        x, p = self.x, self.p
        w_w = v0 / p[K.P_R]
        x[K.X_WW] = w_w
        x[K.X_WD] = w_w
        for h, g in enumerate((g1, g2)):
            r = p[K.P_RATIO + g] if g else 0.0
            x[K.X_R1 + h] = r
            x[K.X_WP1 + h] = r * w_w
            x[K.X_WCO1 + h] = r * w_w
            x[K.X_SYN + 6 * h + K.S_ENG] = g
        x[K.X_WE] = p[K.P_W_IDLE]
        x[K.X_RUNNING] = 1.0
        x[K.X_IDLE_I] = p[K.P_CE] * p[K.P_W_IDLE]      # governor already holding idle
        x[K.X_TE] = x[K.X_IDLE_I]
        t0 = ambient_c + p[K.P_HOUSING_OFF]
        x[K.X_TEMP1] = t0
        x[K.X_TEMP2] = t0
        self.u[K.U_AMBIENT] = ambient_c
        self.u[K.U_SYNC1] = g1
        self.u[K.U_SYNC2] = g2
        self.u[K.U_SYNC_TQ1] = self.u[K.U_SYNC_TQ2] = self.p[K.P_SYNC_T]

    # ----------------------------------------------------------------------------------------
    def set_inputs(self, i: Inputs) -> None:
        u = self.u
        u[K.U_APP] = min(max(i.app, 0.0), 1.0)
        u[K.U_F1_SET] = i.force_c1_set_n
        u[K.U_F2_SET] = i.force_c2_set_n
        u[K.U_SYNC1] = i.sync_p1 if i.sync_p1 in (NEUTRAL, *P1_GEARS) else u[K.U_SYNC1]
        u[K.U_SYNC2] = i.sync_p2 if i.sync_p2 in (NEUTRAL, *P2_GEARS) else u[K.U_SYNC2]
        u[K.U_SYNC_TQ1] = self.sync_torque_nm(i.sync_force_p1_n)
        u[K.U_SYNC_TQ2] = self.sync_torque_nm(i.sync_force_p2_n)
        u[K.U_TRQ_MODE] = i.torque_request_mode if i.torque_request_mode in (0, 1, 2) else 0
        u[K.U_TRQ_NET] = i.torque_request_nm
        u[K.U_GRADE] = i.grade_rad
        u[K.U_BRAKE] = min(max(i.brake, 0.0), 1.0)
        u[K.U_PARK] = 1.0 if i.park else 0.0
        u[K.U_AMBIENT] = i.ambient_c

    def sync_torque_nm(self, force_n: float) -> float:
        """Cone torque of a synchronizer under a shift-fork force: proportional to it, up to the
        full force gearbox.sync_force_max_n (which gives gearbox.sync_torque_nm); a force <= 0 or
        not a number is the full force (a TCM that does not command it)."""
        full = self._sync_force_max_n
        if not force_n > 0.0:
            return self.p[K.P_SYNC_T]
        return self.p[K.P_SYNC_T] * (force_n / full if force_n < full else 1.0)

    def advance(self, duration_s: float) -> None:
        n = int(round(duration_s / self.dt_s))
        K.advance(self.x, self.p, self.u, n, self.out, self.map_w, self.map_t)

    # ---- readings (SI) ---------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return float(self.x[K.X_T])

    @property
    def omega_engine_rad_s(self) -> float:
        return float(self.x[K.X_WE])

    @property
    def omega_p1_rad_s(self) -> float:
        return float(self.x[K.X_WP1])

    @property
    def omega_p2_rad_s(self) -> float:
        return float(self.x[K.X_WP2])

    @property
    def omega_co1_rad_s(self) -> float:
        return float(self.x[K.X_WCO1])

    @property
    def omega_co2_rad_s(self) -> float:
        return float(self.x[K.X_WCO2])

    @property
    def omega_diff_rad_s(self) -> float:
        return float(self.x[K.X_WD])

    @property
    def omega_output_s1_rad_s(self) -> float:
        return float(self.x[K.X_WD] * self.params["gearbox.final_drive_s1"])

    @property
    def v_vehicle_m_s(self) -> float:
        return float(self.x[K.X_WW] * self.p[K.P_R])

    @property
    def distance_m(self) -> float:
        return float(self.x[K.X_POS])

    @property
    def force_c1_n(self) -> float:
        return float(self.x[K.X_F1])

    @property
    def force_c2_n(self) -> float:
        return float(self.x[K.X_F2])

    @property
    def locked_c1(self) -> bool:
        return bool(self.x[K.X_LOCK1] > 0)

    @property
    def locked_c2(self) -> bool:
        return bool(self.x[K.X_LOCK2] > 0)

    @property
    def engine_torque_net_nm(self) -> float:
        """Crank torque delivered to the clutch input (gross minus c_e losses), last step."""
        return float(self.x[K.X_TE] * (self.x[K.X_RUNNING] > 0) - self.p[K.P_CE] * self.x[K.X_WE])

    def driver_demand_net_nm(self) -> float:
        """Net crank torque the pedal asks for now: APP x the full-load curve (the kernel's own
        table lookup, as its engine torque target uses) minus the c_e losses."""
        w = float(self.x[K.X_WE])
        return float(self.u[K.U_APP] * K.interp(w, self.map_w, self.map_t) - self.p[K.P_CE] * w)

    @property
    def stalled(self) -> bool:
        return bool(self.x[K.X_STALLED] > 0)

    @property
    def idle_active(self) -> bool:
        return bool(self.x[K.X_IDLE_ACTIVE] > 0)

    @property
    def intervention_active(self) -> bool:
        return bool(self.x[K.X_INTERV_ACTIVE] > 0)

    def sync_engaged(self, shaft: int) -> int:
        """Gear code engaged on P1 (shaft=1) or P2 (shaft=2); 8 while synchronizing."""
        return int(self.x[K.X_SYN + 6 * (shaft - 1) + K.S_ENG])

    @property
    def clutch_temp_c1_c(self) -> float:
        return float(self.x[K.X_TEMP1])

    @property
    def clutch_temp_c2_c(self) -> float:
        return float(self.x[K.X_TEMP2])

    # ---- energy ----------------------------------------------------------------------------
    def stored_energy_j(self) -> float:
        return float(K.kinetic_energy(self.x, self.p) + K.spring_energy(self.x, self.p))

    def energy_terms_j(self) -> dict[str, float]:
        x = self.x
        return {
            "engine_work": float(x[K.X_E_ENGINE]),
            "stored_change": self.stored_energy_j() - self.e_initial_j,
            "grade_potential": float(x[K.X_E_GRADE]),
            "rolling": float(x[K.X_E_ROLL]),
            "aero": float(x[K.X_E_AERO]),
            "brake": float(x[K.X_E_BRAKE]),
            "clutch_friction_c1": float(x[K.X_E_FRIC1]),
            "clutch_friction_c2": float(x[K.X_E_FRIC2]),
            "engine_losses": float(x[K.X_E_ACC]),
            "damping": float(x[K.X_E_DAMP]),
            "shaft_jumps": float(x[K.X_E_JUMP]),
            "synchronizer_friction": float(x[K.X_E_SYNC]),
        }

    def energy_balance_error(self) -> float:
        """(engine work - every sink) / engine work; 0 for a perfect balance."""
        e = self.energy_terms_j()
        sinks = sum(v for k, v in e.items() if k != "engine_work")
        return (e["engine_work"] - sinks) / max(abs(e["engine_work"]), 1e-9)
