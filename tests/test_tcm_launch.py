"""The launch's rules on the controller itself, cycle by cycle (tcm.launch), where a drive would
need a knife-edge to show them."""
from __future__ import annotations

import math

import numpy as np

import pytest

from dbc.enums import Lever
from tcm import plausibility as P
from tcm.calibration import load_calibration
from tcm.controller import Phase, TcmController
from tcm.inputs import TcmInputs

CAL = load_calibration()
RPM = math.pi / 30.0


def _inputs(t_s, engine_rpm, shaft_rpm, force_n=1500.0):
    w_in = shaft_rpm * RPM
    return TcmInputs(t_s=t_s, omega_engine_rad_s=engine_rpm * RPM, torque_engine_nm=60.0, torque_demand_nm=60.0,
                     app=0.3, lever=Lever.D, omega_in1_rad_s=w_in, omega_in2_rad_s=w_in / 1.9,
                     omega_out_rad_s=w_in / P.input_per_output(1, CAL), v_vehicle_m_s=w_in / P.input_per_output(1, CAL)
                     * CAL.vehicle.output_radius_m_per_rad, force_c1_n=force_n, sync_p1=1, sync_p2=2,
                     engine_valid=True, vehicle_valid=True, lever_valid=True, shafts_valid=True, feedback_valid=True)


def _closing_launch(shaft_rpm):
    """A controller in 1st, its launch's final approach under way, then one cycle with the shaft
    at ``shaft_rpm`` and the engine 150 rpm above it."""
    c = TcmController()
    c.update(_inputs(0.0, 1200.0, 1100.0))           # a first cycle: the TCM is running, in D
    p, s = c.s, c.launch.s
    p.phase, p.gear, p.target, p.reverse = Phase.LAUNCH, 1, 1, False
    s.closing, s.close_t_s, s.close_slip0, s.close_rate0, s.close_duration_s = True, 0.1, 100 * RPM, 0.0, 0.35
    s.w_ref = 1200.0 * RPM
    c.update(_inputs(0.01, shaft_rpm + 150.0, shaft_rpm))
    return c


@pytest.mark.parametrize("shaft_rpm,gives_up", [(CAL.launch.close_abandon_shaft_rpm - 30.0, True),
                                                (CAL.launch.close_abandon_shaft_rpm + 30.0, False)])
def test_a_final_approach_is_given_up_when_its_shaft_slows_below_the_abandon_speed(shaft_rpm, gives_up):
    """The car braked under the final approach (or the approach began on the driveline's ringing):
    the lock would drag the engine below idle. Below close_abandon_shaft_rpm the approach ends and
    the engine-speed reference restarts from the engine; above it the approach goes on."""
    c = _closing_launch(shaft_rpm)
    assert c.s.phase is Phase.LAUNCH
    assert c.launch.s.closing is (not gives_up), (shaft_rpm, c.launch.s.closing)
    if gives_up:
        assert c.launch.s.w_ref >= (shaft_rpm + 150.0) * RPM - 1e-9    # from the engine, rising to its target


# ---- hill starts the pedal cannot carry ---------------------------------------------------------
def _hill_start(app_pct, grade_rad, duration_s=12.0):
    from hil.testing import Rig, ScenarioBuilder
    sb = (ScenarioBuilder("weak_hill_start", duration_s=duration_s).grade(0.0, grade_rad).lever(0.0, "D")
          .brake(0.0, 100.0).brake(1.0, 0.0).pedal(1.2, app_pct, 0.2))
    return Rig().run(sb)


@pytest.mark.parametrize("app_pct, grade_rad, max_back_m", [(25.0, 0.15, 0.2), (10.0, 0.15, 0.2), (25.0, 0.22, 0.8),
                                                          (30.0, 0.20, 0.3)])
def test_a_hill_start_the_pedal_cannot_carry_holds_the_car_without_hunting(app_pct, grade_rad, max_back_m):
    """25 % pedal on a 15 % climb: the engine gives 27 N m at its launch speed, the slope takes ~40.
    The roll-back integral wound up while the floor, capped at the engine's torque, could not use
    it; the idle governor's boost then let it clamp the clutch at once (94 N m), the car surged to
    2 km/h, the floor faded, the car rolled back, and so on every 2.7 s: the clutch force swung
    212-1424 N for as long as the pedal stayed. At 10 % the car rolled back 2.9 m at 0.9 km/h, the
    engine at idle giving just what the floor took. Now the integral stops where the floor stops
    using it, and the floor may take the idle governor's torque above lug_engine_rpm: the car is
    held, the engine at idle, and nothing swings. Nor does it drift: the integral's speed deadband
    ends once the car is rollback_deadband_m behind (the hold had settled just inside it, 0.19 km/h
    back for good: 0.7 m in 13 s on 20 % at 30 % pedal)."""
    d = _hill_start(app_pct, grade_rad)
    tr, t = d.trace, d.t
    late = t >= 5.0
    f = tr["force_c1_set_n"][late]
    assert np.ptp(f) < 30.0, (f.min(), f.max())                       # no hunting
    assert np.max(np.abs(tr["v_kmh"][late])) < 0.3                     # held
    assert -np.min(tr["distance_m"]) < max_back_m                        # little roll-back
    x = tr["distance_m"]
    assert x[-1] - x[np.searchsorted(t, 5.0)] > -0.03                    # and no drift back once held
    assert np.min(tr["engine_rpm"][t >= 1.2]) > CAL.launch.lug_engine_rpm - 25.0      # the lug, no stall
    assert not d.fault_events


def test_a_hill_start_the_pedal_can_carry_still_pulls_away():
    """40 % pedal on a 12 % climb: the hold leaves the engine room to rise, the car moves off."""
    tr = _hill_start(40.0, 0.12, duration_s=8.0).trace
    assert tr["distance_m"][-1] > 5.0 and tr["v_kmh"][-1] > 10.0
    assert -np.min(tr["distance_m"]) < 0.15


# ---- the end of an upshift's inertia phase ---------------------------------------------------------
def _inertia_1_2(engine_rpm, shaft2_rpm, force_c2_n=1900.0):
    """A controller in a power-on 1-2's inertia phase, C2 at ``force_c2_n`` pulling the engine
    down, then one cycle with the engine at ``engine_rpm`` and P2 at ``shaft2_rpm``."""
    from dbc.enums import ShiftType
    w2 = shaft2_rpm * RPM
    ratio = P.input_per_output(2, CAL)

    def inputs(t_s, force_n):
        return TcmInputs(t_s=t_s, omega_engine_rad_s=engine_rpm * RPM, torque_engine_nm=110.0,
                         torque_demand_nm=110.0, app=0.8, lever=Lever.D,
                         omega_in1_rad_s=w2 * P.input_per_output(1, CAL) / ratio, omega_in2_rad_s=w2,
                         omega_out_rad_s=w2 / ratio, v_vehicle_m_s=w2 / ratio * CAL.vehicle.output_radius_m_per_rad,
                         force_c1_n=0.0, force_c2_n=force_n, sync_p1=1, sync_p2=2, engine_valid=True,
                         vehicle_valid=True, lever_valid=True, shafts_valid=True, feedback_valid=True)
    c = TcmController()
    c.update(inputs(0.0, 0.0))                      # the same speeds a cycle before: no accelerations
    p, s = c.s, c.shift.s
    p.phase, p.gear, p.target, p.kind, p.controlling = Phase.INERTIA, 1, 2, ShiftType.POWER_ON_UPSHIFT, 2
    c.cmd.force_n = [0.0, force_c2_n]
    s.slip_ref, s.slip_rate, s.inertia_slip_sign = 5.0 * RPM, 2000.0 * RPM, 1.0
    c.signals.s.shaft_accel, c.signals.s.engine_accel = [0.0, 0.0], 0.0
    c.update(inputs(0.01, force_c2_n))
    return c


@pytest.mark.parametrize("past_rpm", [10.0, 44.0, 120.0])
def test_an_upshift_clutch_at_or_past_its_lock_never_lets_go(past_rpm):
    """The engine pulled down by the on-coming clutch reads past the shaft (an overshoot, or the
    shaft's ringing): a slip of the other sign, for which the torque law gives no force. Only
    within the lock band was the force kept: 44 rpm past it, a locked clutch was let go (1900 ->
    0 N) for 40 ms and locked again as the engine flared back up, a second shock."""
    c = _inertia_1_2(4600.0 - past_rpm, 4600.0)
    assert c.cmd.force_n[1] >= 1900.0 - 1e-6, c.cmd.force_n[1]
    far = _inertia_1_2(5600.0, 4600.0)                 # far from the lock: the law's force, not held
    assert far.s.phase is Phase.INERTIA and far.cmd.force_n[1] != pytest.approx(1900.0)


def test_a_launch_given_up_for_another_gear_is_its_own_event():
    """Reversing up a 10 % slope at 25 % pedal, braked to a stop, the lever to D, and a launch in
    1st: two launches. Merged, the R launch ran 10.5 s to the 1st-gear launch's lock, with the D
    drive's 21.9 km/h as its 'roll-back' and a brake stop's 364 m/s^3 as its jerk."""
    from hil.testing.limits import LaunchLimits, describe_launch
    from hil.testing import Rig, ScenarioBuilder
    sb = (ScenarioBuilder("r_then_d", duration_s=16.0).grade(0.0, -0.10).lever(0.0, "D").brake(0.0, 100.0)
          .lever(2.0, "R").brake(3.0, 0.0).pedal(3.2, 25.0, 0.3).pedal(7.0, 0.0).brake(7.2, 80.0)
          .lever(9.0, "D").brake(10.0, 0.0).pedal(10.2, 30.0, 0.3))
    d = Rig().run(sb)
    r, fwd = d.launches
    assert (r["gear"], r["duration_s"], r["interrupted_at_s"]) == (7, None, 9.0)
    assert r["rollback_kmh"] < 1.0 and r["max_abs_jerk_m_s3"] is None
    assert fwd["gear"] == 1 and fwd["t_start_s"] > 10.0 and fwd["duration_s"] < 3.0 and fwd["rollback_kmh"] == 0.0
    strict = LaunchLimits(max_duration_s=3.0, max_rollback_kmh=1.0)
    assert strict.violations(r) == [] and strict.violations(fwd) == []
    assert "given up for another gear at 9.00 s" in describe_launch(r)
