"""The launch's rules on the controller itself, cycle by cycle (tcm.launch), where a drive would
need a knife-edge to show them."""
from __future__ import annotations

import math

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
    s = c.s
    s.phase, s.gear, s.target, s.reverse = Phase.LAUNCH, 1, 1, False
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
    assert c.s.closing is (not gives_up), (shaft_rpm, c.s.closing)
    if gives_up:
        assert c.s.w_ref >= (shaft_rpm + 150.0) * RPM - 1e-9    # from the engine, rising to its target
