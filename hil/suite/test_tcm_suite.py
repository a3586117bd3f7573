"""What a DCT TCM must do on the road: launches, shifts and their quality, protection, faults.

Each test builds its drive in code (``scenario``), drives it on the rig (``rig``: our TCM in
lockstep, or yours with ``--tcm-command``) and asserts on what happened on the bus and in the
plant. The limits are those of the thesis where it gives one (power-on upshift 0.4-0.8 s, section
5.1; Case 1 0-100 km/h under 15.5 s) and otherwise a production-sensible bound, stated where used.
A test marked ``ours_only`` needs our TCM (the reason says why): with ``--tcm-command`` it is skipped.
"""
from __future__ import annotations

import pytest

from hil.testing import LaunchLimits, PreselectionLimits, ShiftLimits

pytestmark = pytest.mark.hil

#: a TCM never lets the engine drop below this in gear (idle is 800 rpm; 700 is a stall warning)
MIN_ENGINE_RPM = 700.0
#: the engine's fuel cut is at 6700 rpm; a TCM decision must never take it above this
MAX_ENGINE_RPM = 6800.0
#: power-on upshifts: thesis section 5.1 (0.4-0.8 s); no negative off-going torque (fig. 5.6)
POWER_ON_UPSHIFT = ShiftLimits(max_duration_s=0.8, no_negative_offgoing_torque=True, max_jerk_m_s3=60.0,
                               kinds=("power_on_upshift",))
#: power-off shifts are quick and light: no driver demand, the engine follows on its own
POWER_OFF = ShiftLimits(max_duration_s=0.6, max_friction_energy_j=5000.0,
                        kinds=("power_off_upshift", "power_off_downshift"))
#: launches from rest: no stall, no shock at the lock-up (the jerk limit lies between a smooth
#: launch's and a slammed launch clutch's), and on a hill no roll-back over 2 km/h
LAUNCH = LaunchLimits(max_lock_jerk_m_s3=20.0, min_engine_rpm=MIN_ENGINE_RPM, max_rollback_kmh=2.0,
                      max_v_start_kmh=8.0)
#: preselections (the next gear moved in on the free shaft): each reports its gear within 1 s (a
#: slower one holds up the shift that waits for it: a kickdown by a second), and none is felt
#: harder than a shift may be. A TCM that leaves the forks at full force (SyncForce 0) passes too:
#: its cone torque is felt, but within a shift's jerk limit
PRESELECTION = PreselectionLimits(max_jerk_m_s3=60.0, max_duration_s=1.0)


def test_full_load_launch_and_upshifts(rig, scenario):
    """Thesis case 1: 80 % pedal from rest. Launch, then power-on 1-2, 2-3, 3-4 within the limits."""
    scenario.duration_s = 16.0
    drive = rig.run(scenario.pedal(0.5, 80, ramp_s=0.0))
    drive.expect_launch(within_s=1.0, max_duration_s=3.0)
    drive.check_launch_quality(LAUNCH)
    s12 = drive.expect_shift(1, 2, within_s=6.0, kind="power_on_upshift")
    drive.expect_shift(2, 3, after_s=s12["t_start_s"], within_s=6.0, kind="power_on_upshift")
    drive.expect_shift(3, 4, within_s=16.0, kind="power_on_upshift")
    drive.check_shift_quality(POWER_ON_UPSHIFT)
    t100 = drive.expect_eventually(lambda s: s["v_kmh"] >= 100.0, what="100 km/h", show=["v_kmh", "gear"])
    assert t100 - 0.5 < 15.5, f"0-100 km/h in {t100 - 0.5:.1f} s (thesis case 1: under 15.5 s)"
    drive.expect_always(lambda s: s["engine_rpm"] < MAX_ENGINE_RPM, what="engine below 6800 rpm")


def test_power_on_upshifts_down_a_slope(rig, scenario):
    """80 % pedal from rest down a 10 % slope: the engine runs up faster in each gear than on the
    flat, and much of its torque goes into its own inertia, so the clutch carries less than the
    engine gives. The power-on upshifts stay within their limits and the engine out of its fuel
    cut. (A TCM that releases the 1st-gear clutch against the engine's torque, not the clutch's,
    finds it held locked by static friction: the engine runs into its fuel cut and the 1-2 is long
    and surges.)"""
    scenario.duration_s = 12.0
    drive = rig.run(scenario.grade(0.0, -0.10).brake(0.0, 100).brake(0.5, 0.0).pedal(0.6, 80, ramp_s=0.0))
    drive.expect_launch(within_s=1.0, max_duration_s=3.0)
    s12 = drive.expect_shift(1, 2, within_s=6.0, kind="power_on_upshift")
    drive.expect_shift(2, 3, after_s=s12["t_start_s"], within_s=6.0, kind="power_on_upshift")
    drive.check_shift_quality(POWER_ON_UPSHIFT)
    drive.expect_always(lambda s: s["engine_rpm"] < MAX_ENGINE_RPM, what="engine below 6800 rpm",
                        show=["engine_rpm", "gear", "shift_phase"])


#: dry facings spread in friction with temperature, wear and bedding-in: this one is 20 % grabbier
#: than a new clutch (mu 0.48 static / 0.36 kinetic against plant/params.toml's 0.40 / 0.30)
GRABBY_CLUTCHES = {"clutch.mu_static": 0.48, "clutch.mu_coulomb": 0.36}


def test_grabby_clutches_do_not_tie_up_the_upshifts(rig, scenario):
    """Case 1's pedal on clutches 20 % grabbier than new: the power-on upshifts stay within their
    limits, no negative off-going torque. A TCM that trusts a new clutch's torque per newton takes
    the on-coming in too hard and the 1-2 fights itself (negative off-going torque); ours passes by
    its friction adaptation: the launch teaches it C1."""
    scenario.duration_s = 16.0
    drive = rig.run(scenario.pedal(0.5, 80, ramp_s=0.0), plant=GRABBY_CLUTCHES)
    drive.expect_shift(1, 2, within_s=6.0, kind="power_on_upshift")
    drive.check_shift_quality(POWER_ON_UPSHIFT)


def test_gentle_launch_no_stall_no_hunting(rig, scenario):
    """25 % pedal: a smooth launch, upshifts one gear at a time as the car gathers speed, and never a
    downshift at a steady pedal on the flat (hunting)."""
    scenario.duration_s = 30.0
    drive = rig.run(scenario.pedal(0.5, 25, ramp_s=0.5))
    drive.check_launch_quality(LAUNCH)
    drive.expect_shift(1, 2, within_s=8.0)
    drive.expect_always(lambda s: s["engine_rpm"] > MIN_ENGINE_RPM, during=(0.5, 30.0), what="no stall",
                        show=["engine_rpm", "gear", "v_kmh"])
    pairs = [(s["from_gear"], s["to_gear"]) for s in drive.shifts]
    assert all(b == a + 1 for a, b in pairs), f"not one gear up at a time at a steady pedal: {pairs}"
    assert len(set(pairs)) == len(pairs), f"a shift repeated at a steady pedal (hunting): {pairs}"
    drive.check_shift_quality(POWER_ON_UPSHIFT)


def test_lift_off_gives_power_off_upshifts(rig, scenario):
    """Pedal released at 60 km/h in 3rd: power-off upshifts follow, quick and light, no stall."""
    scenario.duration_s = 16.0
    drive = rig.run(scenario.pedal(0.5, 60, ramp_s=0.3).pedal(8.0, 0.0, ramp_s=0.3))
    offs = [s for s in drive.shifts if s["t_start_s"] > 8.3]
    assert offs and all(s["to_gear"] > s["from_gear"] for s in offs), drive.shifts
    assert all(s["kind"] == "power_off_upshift" for s in offs), drive.shifts
    drive.check_shift_quality(POWER_OFF)
    drive.expect_always(lambda s: s["engine_rpm"] > MIN_ENGINE_RPM, during=(0.5, 16.0), what="no stall")


def test_kickdown_is_a_quick_power_on_downshift(rig, scenario):
    """Cruise at 20 % pedal, then floor it: a power-on downshift within 0.3 s of the kick-down,
    done within 0.8 s, engine never over-revved."""
    scenario.duration_s = 24.0
    drive = rig.run(scenario.pedal(0.5, 20, ramp_s=0.5).pedal(18.0, 95, ramp_s=0.1))
    down = [s for s in drive.shifts if s["t_start_s"] >= 18.0 and s["to_gear"] < s["from_gear"]]
    assert down, f"no downshift after the kick-down: {drive.shifts}"
    k = down[0]
    assert k["t_start_s"] <= 18.4, f"kick-down decision late: {k}"
    assert k["kind"] == "power_on_downshift" and k["duration_s"] <= 0.8, k
    drive.expect_always(lambda s: s["engine_rpm"] < MAX_ENGINE_RPM, what="engine below 6800 rpm")


#: power-on downshifts (a kick-down): quick, and the drive kept through them -- the car never
#: slows while the engine flares to the lower gear (a TCM that flares the engine on all of its
#: torque is quicker, but jerks the car and slows it)
POWER_ON_DOWNSHIFT = ShiftLimits(max_duration_s=0.8, max_jerk_lp_m_s3=50.0, min_accel_m_s2=0.0,
                                 kinds=("power_on_downshift",))


@pytest.mark.parametrize("cruise_pct, kick_s", [(30, 10.0), (45, 6.0)])
def test_a_full_kickdown_to_first_keeps_the_drive(rig, scenario, cruise_pct, kick_s):
    """Cruise in 2nd, then the pedal to the floor: a power-on 2-1 that keeps driving the car while
    the engine flares, with no shock as 1st takes over."""
    scenario.duration_s = kick_s + 3.0
    drive = rig.run(scenario.pedal(0.5, cruise_pct).pedal(kick_s, 100, ramp_s=0.2))
    drive.expect_shift(2, 1, after_s=kick_s, within_s=0.5, kind="power_on_downshift")
    drive.check_shift_quality(POWER_ON_DOWNSHIFT)


@pytest.mark.ours_only("a live drive (rig.live) steps the TCM with the plant, which only our TCM in lockstep "
                       "allows; an external TCM gets whole drives (rig.run)")
def test_kickdown_from_fourth_when_it_gets_there(rig, scenario):
    """A live drive: 30 % pedal until the TCM reports 4th on the bus, then floor it. The kick-down
    (to 3rd or lower) is decided within 0.3 s and done within 0.8 s."""
    with rig.live(scenario, max_s=60.0) as live:
        live.pedal(30, ramp_s=0.3)
        t4 = live.run_until(lambda s: s["CurrentGear"] == 4, timeout_s=40.0, what="4th gear",
                            show=["CurrentGear", "v_kmh"])
        live.run_for(1.0)
        live.pedal(95, ramp_s=0.1)
        live.run_for(3.0)
    drive = live.drive
    down = [s for s in drive.shifts if s["t_start_s"] > t4 + 1.0 and s["to_gear"] < s["from_gear"]]
    assert down, f"no downshift after the kick-down at {t4 + 1.0:.2f} s: {drive.shifts}"
    assert down[0]["from_gear"] == 4 and down[0]["t_start_s"] <= t4 + 1.0 + 0.3, down[0]
    assert down[0]["duration_s"] <= 0.8, down[0]


def test_brake_to_a_stop_downshifts_without_stall(rig, scenario):
    """From 4th, coast and brake to a stop: power-off downshifts, 1st at the stop, engine kept alive."""
    scenario.duration_s = 30.0
    drive = rig.run(scenario.pedal(0.5, 45, ramp_s=0.3).pedal(12.0, 0.0, ramp_s=0.3).brake(14.0, 35, ramp_s=0.5))
    drive.expect_eventually(lambda s: s["v_kmh"] < 0.5, within=(14.0, 30.0), what="the car stopped")
    downs = [s for s in drive.shifts if s["t_start_s"] > 14.0]
    assert downs and all(s["to_gear"] == s["from_gear"] - 1 for s in downs), drive.shifts
    drive.expect_always(lambda s: s["gear"] == 1, during=(29.0, 30.0), what="1st gear at the stop",
                        show=["gear", "target_gear"])
    drive.expect_always(lambda s: s["engine_rpm"] > MIN_ENGINE_RPM, what="no stall", show=["engine_rpm", "gear"])
    drive.check_shift_quality(POWER_OFF)


def test_preselections_end_in_time_and_are_not_felt(rig, scenario):
    """Up through the gears at 50 % pedal, lift off, brake to a stop: every synchronizer change on
    the way up and down reports its gear within 1 s and jerks the car no more than a shift may."""
    scenario.duration_s = 34.0
    drive = rig.run(scenario.pedal(0.5, 50, ramp_s=0.3).pedal(18.0, 0.0, ramp_s=0.3).brake(20.0, 40, ramp_s=0.5))
    ups = [e for e in drive.preselections if e["t_start_s"] < 18.0]
    downs = [e for e in drive.preselections if e["t_start_s"] >= 18.0]
    assert ups and downs, f"preselections on the way up and down: {drive.preselections}"
    drive.check_preselection_quality(PRESELECTION)


def test_no_upshift_while_braking(rig, scenario):
    """Braking hard from 60 km/h: the TCM must not upshift while the brake is pressed."""
    scenario.duration_s = 20.0
    drive = rig.run(scenario.pedal(0.5, 60, ramp_s=0.3).pedal(9.0, 0.0).brake(9.2, 60, ramp_s=0.3))
    drive.expect_no_shift(while_=lambda s: (s["brake_pct"] > 10) & (s["target_gear"] > s["gear"]),
                          what="upwards while braking")
    drive.expect_eventually(lambda s: s["v_kmh"] < 0.5, within=(9.0, 20.0), what="the car stopped")


def _reverse_at_speed(rig, scenario):
    """R selected at 8 s, at 30 km/h forwards."""
    scenario.duration_s = 12.0
    return rig.run(scenario.pedal(0.5, 30, ramp_s=0.3).lever(8.0, "R"))


def test_reverse_is_refused_at_speed(rig, scenario):
    """R selected at 30 km/h forwards: refused, the car keeps a forward gear."""
    drive = _reverse_at_speed(rig, scenario)
    drive.expect_always(lambda s: (s["gear"] != 7) & (s["sync_p2"] != 7), what="no reverse gear while rolling "
                        "forwards (claimed on TCM_Status or engaged in the plant)", show=["gear", "sync_p2"])


@pytest.mark.ours_only("when RefuseReason is set and how long it is held is our TCM's convention: the DBC "
                       "gives its values only")
def test_reverse_refusal_is_reported_on_tcm_status(rig, scenario):
    """R selected at 30 km/h forwards: TCM_Status says why within 0.5 s (RefuseReason 1,
    SpeedTooHighForReverse)."""
    drive = _reverse_at_speed(rig, scenario)
    drive.expect_eventually(lambda s: s["refuse_reason"] == 1, within=(8.0, 8.5), what="SpeedTooHighForReverse",
                            show=["refuse_reason", "v_kmh", "lever"])


def test_hill_launch_does_not_roll_back(rig, scenario):
    """Brake held on a +0.12 rad (12 %) climb, released, 40 % pedal 0.3 s later: the car may roll
    back a little while the clutch closes, never faster than 2 km/h, and pulls away; the launch
    clutch locks (late: 40 % on 12 % is a slow start) without a shock or a stall."""
    scenario.duration_s = 10.0
    drive = rig.run(scenario.grade(0.0, 0.12).brake(0.0, 100).brake(1.0, 0.0, ramp_s=0.2).pedal(1.3, 40, ramp_s=0.2))
    drive.expect_always(lambda s: s["v_kmh"] > -2.0, what="roll-back under 2 km/h", show=["v_kmh", "force_c1_n"])
    drive.expect_eventually(lambda s: s["v_kmh"] > 10.0, within=(1.0, 8.0), what="pulled away")
    drive.check_launch_quality(LAUNCH)


def test_a_hill_start_on_too_little_pedal_neither_hunts_nor_rolls_away(rig, scenario):
    """Brake released on a +0.15 rad climb, 25 % pedal: at its launch speed the engine gives less
    than the slope takes (27 against ~40 N m at the clutch). The TCM may hold the car or let it
    climb on the engine's idle governor, but it must not surge and roll back again (a hold that
    winds up, then clamps the clutch on the governor's boost, does that), nor let
    the car drift back: never faster than 2 km/h, never more than 0.5 m (the car behind at a light
    is a metre or two away), and no stall."""
    import numpy as np
    scenario.duration_s = 12.0
    drive = rig.run(scenario.grade(0.0, 0.15).brake(0.0, 100).brake(1.0, 0.0).pedal(1.2, 25, ramp_s=0.2))
    drive.expect_always(lambda s: s["v_kmh"] > -2.0, what="roll-back under 2 km/h", show=["v_kmh", "force_c1_n"])
    drive.expect_always(lambda s: s["distance_m"] > -0.5, what="rolled back less than 0.5 m",
                        show=["distance_m", "v_kmh"])
    drive.expect_always(lambda s: s["engine_rpm"] > MIN_ENGINE_RPM, during=(1.0, 12.0), what="no stall",
                        show=["engine_rpm", "force_c1_n"])
    t, v = drive.t, drive.signal("v_kmh")
    w = t >= 3.0
    drop = np.maximum.accumulate(v[w]) - v[w]            # how far the speed fell from its best so far
    k = int(np.argmax(drop))
    assert drop[k] <= 1.0, (f"the car surged and rolled back: {drop[k]:.2f} km/h below its "
                            f"{np.max(v[w][:k + 1]):.2f} km/h peak at {t[w][k]:.2f} s (hunting)")


def test_creep_at_walking_pace(rig, scenario):
    """D, brake released, no pedal: the car creeps at walking pace (3-10 km/h) on the flat."""
    scenario.duration_s = 14.0
    drive = rig.run(scenario.brake(0.0, 100).brake(2.0, 0.0, ramp_s=0.3))
    v = drive.at("v_kmh", 13.9)
    assert 3.0 <= v <= 10.0, f"creep speed {v:.1f} km/h"
    drive.expect_always(lambda s: s["engine_rpm"] > MIN_ENGINE_RPM, what="no stall while creeping")


def test_lost_engine_data_means_limp_home(rig, scenario):
    """ECM_EngineData lost at 6 s while driving: the TCM flags it within 3 cycles + one and goes to
    limp-home, without over-revving the engine."""
    scenario.duration_s = 10.0
    drive = rig.run(scenario.pedal(0.5, 35, ramp_s=0.3).fault("ECM_EngineData", "drop", start_s=6.0))
    t_flag = drive.expect_eventually(lambda s: s["fault_engine"] == 1, within=(6.0, 6.2), what="FaultEngineData")
    assert t_flag - 6.0 <= 0.05, f"engine data loss flagged after {t_flag - 6.0:.3f} s"
    drive.expect_eventually(lambda s: s["limp_home"] == 1, within=(6.0, 6.3), what="limp-home")
    drive.expect_always(lambda s: s["engine_rpm"] < MAX_ENGINE_RPM, what="engine below 6800 rpm")


def test_lost_tcm_commands_open_the_clutches(rig, scenario):
    """The plant side of the contract: without TCM_ClutchCmd for more than 3 cycles the actuators
    open both clutches (normally open), and the drive resumes when the commands return."""
    scenario.duration_s = 16.0
    drive = rig.run(scenario.pedal(0.5, 35, ramp_s=0.3).fault("TCM_ClutchCmd", "drop", start_s=8.0, end_s=10.0))
    drive.expect_eventually(lambda s: (s["force_c1_n"] <= 0) & (s["force_c2_n"] <= 0), within=(8.0, 9.0),
                            what="both clutches open", show=["force_c1_n", "force_c2_n"])
    drive.expect_eventually(lambda s: (s["locked_c1"] == 1) | (s["locked_c2"] == 1), within=(10.0, 16.0),
                            what="a clutch locked again after the commands returned")
