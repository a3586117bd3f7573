"""The TCM's road-load estimate (calibration [roadload]) and the upshift it holds back on a climb.

On a climb a light pedal's upshift loses the pull the lower gear had: the car slows to the down
line and shifts back, and again, hunting between two gears. A production TCM estimates the road
load beyond the flat road's from the car's longitudinal balance and keeps the gear an upshift
would not pull in.

The balance, with the gear's clutch locked (eq. 3.1 and 3.45-3.52 lumped onto the car):

    m_eq(i) a = (T_net - c_in w_e) i / r - F_flat(v) - F_extra
    m_eq(i) = m + (J_wheels + J_in i^2) / r^2,   F_flat(v) = f0 + f1 v + f2 v^2

``F_extra`` is the grade's m g sin(theta), and any load the calibrated mass and coast-down
coefficients do not know (a trailer, a head wind). The acceleration is never differentiated from
the quantized speeds: both sides go through the same first-order low-pass (time constant
``filter_s``), and the low-passed m a is m (v - v_lp) / filter_s exactly; the estimate follows the
settled residual with ``estimate_s``. It is held (not updated, not forgotten) while the balance
does not hold: in a shift or a launch, braking, slipping, below ``min_kmh``, in limp-home, with
the speeds, the engine torque or the ABS data lost, and its window starts again after each break.

Part of the strategy: :class:`RoadLoad` owns :class:`RoadLoadState` and the gears' equivalent
masses; ``update`` runs once per cycle on the validated inputs, and the shift schedule asks
``climb_holds_gear`` before an automatic upshift.
"""
from __future__ import annotations

from dataclasses import dataclass

from .calibration import Calibration
from .inputs import TcmInputs
from .laws import RAD_S_PER_RPM, low_pass
from .state import Phase

GRAVITY_M_S2 = 9.81


@dataclass
class RoadLoadState:
    """The balance's low-passed speed and force in the current window, how long the window has
    lasted, and the estimate."""
    v_lp_m_s: float = 0.0
    f_lp_n: float = 0.0
    window_s: float = 0.0
    extra_n: float = 0.0               # road load beyond the flat road's (a climb: m g sin theta) [N]
    known: bool = False                # a window has settled since the start


def equivalent_mass_kg(ratio: float, cal) -> float:
    """The car's mass with the wheels' and the engine side's inertia referred to it, in a gear of
    overall ``ratio`` (the engine side turns at ``ratio`` x the wheels)."""
    rl = cal.roadload
    return rl.mass_kg + (rl.wheel_inertia_kgm2 + rl.input_inertia_kgm2 * ratio * ratio) / (rl.tyre_radius_m ** 2)


def flat_road_force_n(v_m_s: float, cal) -> float:
    """Road load on the flat at ``v_m_s`` forward (coast-down coefficients f0 + f1 v + f2 v^2)."""
    rl = cal.roadload
    v = max(v_m_s, 0.0)
    return rl.f0_n + rl.f1_n_s_m * v + rl.f2_n_s2_m2 * v * v


def drive_force_n(torque_net_nm: float, omega_engine_rad_s: float, ratio: float, cal) -> float:
    """Force at the tyres from the engine's net torque through a locked clutch and ``ratio``,
    less the primary shafts' drag."""
    rl = cal.roadload
    return (torque_net_nm - rl.input_drag_nm_s_rad * omega_engine_rad_s) * ratio / rl.tyre_radius_m


def road_load_step(st: RoadLoadState, v_m_s: float, force_n: float, mass_kg: float, dt: float, cal) -> None:
    """One cycle of a window: ``force_n`` (drive less flat-road load) and the speed through the
    low-pass; once the window has settled, the estimate follows the residual."""
    rl = cal.roadload
    if st.window_s <= 0.0:
        # a new window starts its filters where they agree with the estimate so far (0 before the
        # first); with the speed's filter started at the speed itself (no acceleration) the
        # low-passed m a would lag the force by m a e^(-t / filter_s), a hard acceleration on the
        # flat read as a climb
        st.f_lp_n = force_n
        st.v_lp_m_s = v_m_s - (force_n - st.extra_n) * rl.filter_s / mass_kg
    st.v_lp_m_s = low_pass(st.v_lp_m_s, v_m_s, dt, rl.filter_s)
    st.f_lp_n = low_pass(st.f_lp_n, force_n, dt, rl.filter_s)
    st.window_s += dt
    if st.window_s < rl.settle_s - 1e-9:
        return
    residual_n = st.f_lp_n - mass_kg * (v_m_s - st.v_lp_m_s) / rl.filter_s
    if not st.known:
        st.extra_n, st.known = residual_n, True
    else:
        st.extra_n = low_pass(st.extra_n, residual_n, dt, rl.estimate_s)


def predicted_accel_m_s2(st: RoadLoadState, torque_net_nm: float, omega_engine_rad_s: float, ratio: float,
                         mass_kg: float, v_m_s: float, cal) -> float:
    """The car's acceleration in a gear of overall ``ratio`` (equivalent mass ``mass_kg``) at
    ``omega_engine_rad_s`` there, the engine giving ``torque_net_nm``, against the flat road and
    the estimated extra load."""
    f = drive_force_n(torque_net_nm, omega_engine_rad_s, ratio, cal) - flat_road_force_n(v_m_s, cal) - st.extra_n
    return f / mass_kg


class RoadLoad:
    """The road-load estimate and the climb's upshift hold."""

    def __init__(self, cal: Calibration):
        self.cal = cal
        self.s = RoadLoadState()
        self.mass_kg = [equivalent_mass_kg(r, cal) for r in cal.gearbox.overall_ratio]

    def update(self, inp: TcmInputs, gear_locked: int | None, phase: Phase, g: int, reverse: bool, limp: bool,
               dt: float) -> None:
        """One cycle: a window runs while gear ``g``'s clutch is surely locked (``gear_locked``) in
        DRIVE and the balance holds; anything else ends it."""
        cal = self.cal
        rl, st = cal.roadload, self.s
        if not (gear_locked == g and phase is Phase.DRIVE and rl.enabled and 1 <= g <= 6
                and not reverse and not limp and inp.engine_valid
                and inp.shafts_valid and inp.vehicle_valid and not inp.brake_pressed
                and inp.v_vehicle_m_s * 3.6 >= rl.min_kmh):
            st.window_s = 0.0
            return
        ratio = cal.gearbox.overall_ratio[g - 1]
        v = inp.v_vehicle_m_s
        force = drive_force_n(inp.torque_engine_nm, inp.omega_engine_rad_s, ratio, cal) - flat_road_force_n(v, cal)
        road_load_step(st, v, force, self.mass_kg[g - 1], dt, cal)

    def climb_pct(self) -> float:
        """The estimated extra road load as a climb [%] (100 x sin of the grade that would make it;
        0 until a window has settled)."""
        st, rl = self.s, self.cal.roadload
        return 100.0 * st.extra_n / (rl.mass_kg * GRAVITY_M_S2) if st.known else 0.0

    def climb_holds_gear(self, inp: TcmInputs, g: int, want: int) -> bool:
        """An automatic upshift from ``g`` to ``want`` the climb would not let pull: the estimated
        climb above roadload.climb_min_pct, the car in ``want`` at the pedal's torque accelerating
        less than roadload.upshift_min_accel_m_s2, and ``g`` pulling at least
        roadload.hold_min_pull_loss_m_s2 more (a pedal lifted pulls in neither: the lift-off
        upshift goes, as the thesis's case 2 drops 4-5-6 on its 5 % crest). Never above
        roadload.hold_max_engine_rpm."""
        cal = self.cal
        rl = cal.roadload
        if not (rl.enabled and self.s.known and 1 <= g < want <= 6) or self.climb_pct() < rl.climb_min_pct:
            return False
        if inp.omega_engine_rad_s > rl.hold_max_engine_rpm * RAD_S_PER_RPM:
            return False
        r = cal.gearbox.overall_ratio
        ratio = r[want - 1]
        omega_new = inp.omega_engine_rad_s * ratio / r[g - 1]
        torque, v = max(inp.torque_demand_nm, 0.0), inp.v_vehicle_m_s
        mass = self.mass_kg
        a_new = predicted_accel_m_s2(self.s, torque, omega_new, ratio, mass[want - 1], v, cal)
        if a_new >= rl.upshift_min_accel_m_s2:
            return False
        a_now = predicted_accel_m_s2(self.s, torque, inp.omega_engine_rad_s, r[g - 1], mass[g - 1], v, cal)
        return a_now - a_new >= rl.hold_min_pull_loss_m_s2


__all__ = ["RoadLoad", "RoadLoadState", "equivalent_mass_kg", "flat_road_force_n", "drive_force_n", "road_load_step",
           "predicted_accel_m_s2"]
