"""Production TCM behaviour through the bus: lever modes, reverse, creep, tips, clutch heat,
torque intervention, lost and bad signals. Every figure comes from the bus-decoded TCM status or
the plant state in the trace, so the same tests hold for a TCM someone else wrote."""
from __future__ import annotations

import numpy as np
import pytest

from hil.testing.summary import run_summary
from hil.rig.runner import run_lockstep
from hil.rig.scenario import load_scenario, parse_scenario
from tcm.calibration import load_calibration

CAL = load_calibration()


@pytest.fixture(scope="module")
def run():
    cache = {}

    def get(name, text=None, **cal_over):
        key = (name, text, tuple(sorted(cal_over.items())))
        if key not in cache:
            sc = parse_scenario(text, name) if text else load_scenario(name)
            r = run_lockstep(sc, cal=load_calibration(cal_over) if cal_over else None)
            cache[key] = (r, run_summary(r, None))
        return cache[key]
    return get


def window(tr, name, t0, t1):
    t = tr["t_s"]
    return tr[name][(t >= t0) & (t < t1)]


def test_creep_walking_pace_and_hold_with_open_clutch(run):
    r, s = run("creep")
    assert s["creep_speed_kmh"] is not None and 4.0 <= s["creep_speed_kmh"] <= 9.0, s["creep_speed_kmh"]
    tr = r.trace
    # brake pressed from 24.5 s: standing still, both clutches open, no heat build-up
    assert np.max(window(tr, "v_kmh", 27.0, 35.0)) < 0.05
    assert np.all(window(tr, "force_c1_n", 26.0, 35.0) == 0) and np.all(window(tr, "force_c2_n", 26.0, 35.0) == 0)
    temp = window(tr, "clutch_temp_c1_c", 26.0, 35.0)
    assert temp[-1] <= temp[0] + 0.01
    assert not s["stalled"]


def test_reverse_launch_refusal_and_forward_again(run):
    r, s = run("reverse")
    tr = r.trace
    assert np.all(window(tr, "gear", 2.0, 6.9) == 7)                       # Reverse on TCM_Status
    assert np.all(window(tr, "sync_p2", 2.5, 6.9) == 7)                     # R engaged on P2
    assert float(window(tr, "distance_m", 8.9, 9.0)[0]) < -3.0              # it went backwards
    assert float(np.min(window(tr, "v_kmh", 3.0, 7.0))) < -3.0
    refused = [x for x in s["refused_requests"] if x["reason"] == "SpeedTooHighForReverse"]
    assert refused and 6.9 <= refused[0]["t_s"] <= 7.1 and refused[0]["lever"] == "D"
    assert np.all(window(tr, "gear", 7.1, 7.9) == 0)                        # refused: neutral, not D
    d = tr["distance_m"]
    assert d[-1] - float(window(tr, "distance_m", 13.9, 14.0)[0]) > 5.0     # then forwards in D
    assert not s["stalled"]


def test_manual_tips_and_refusals(run):
    r, s = run("manual_tips")
    reasons = [x["reason"] for x in s["refused_requests"]]
    assert "Lug" in reasons and "OverRev" in reasons, s["refused_requests"]
    tr = r.trace
    assert float(np.max(tr["engine_rpm"])) < 6700.0
    # tip-ups during the launch would lug (the car is still slow): refused, it stays in 1st until
    # the TCM's own forced upshift near the fuel cut
    lugs = [x["t_s"] for x in s["refused_requests"] if x["reason"] == "Lug"]
    assert any(abs(t - 1.5) < 0.05 for t in lugs) and any(abs(t - 2.5) < 0.05 for t in lugs)
    assert np.all(window(tr, "gear", 1.5, 2.9) == 1)
    # accepted tips shift within a second
    starts = {round(x["t_start_s"], 1) for x in s["shifts"]}
    for t_tip in (7.0, 10.0, 16.0, 18.0):
        assert any(abs(t - t_tip) < 1.0 for t in starts), (t_tip, starts)
    # D after M: a tip-down gives temporary manual, then the schedule takes over again (8 s)
    late = [x for x in s["shifts"] if x["t_start_s"] > 31.5]
    assert late and late[0]["from_gear"] < late[0]["to_gear"] and late[0]["t_start_s"] >= 31.0 + CAL.driver.manual_timeout_s - 0.1


def test_park_refused_while_rolling(run):
    text = """duration_s = 12.0
app_pct = [[0.0, 0.0], [0.5, 30.0], [5.0, 30.0], [5.2, 0.0]]
brake_pct = [[0.0, 0.0], [7.0, 0.0], [7.2, 80.0]]
lever = [[0.0, "D"], [6.0, "P"]]
"""
    r, s = run("park_refused", text)
    park = [x for x in s["refused_requests"] if x["reason"] == "SpeedTooHighForPark"]
    assert park and park[0]["t_s"] == pytest.approx(6.0, abs=0.02)
    assert np.all(window(r.trace, "gear", 6.0, 6.9) == 0)
    assert np.all(window(r.trace, "gear", 11.0, 12.0) == 8)                # P once standing


def test_sport_shifts_later_than_drive(run):
    def text(lever):
        return f"""duration_s = 12.0
app_pct = [[0.0, 0.0], [0.5, 50.0]]
lever = [[0.0, "{lever}"]]
"""
    _, d = run("d50", text("D"))
    _, sp = run("s50", text("S"))
    d12 = next(x for x in d["shifts"] if x["from_gear"] == 1)
    s12 = next(x for x in sp["shifts"] if x["from_gear"] == 1)
    assert s12["t_start_s"] > d12["t_start_s"] + 0.3


def test_hill_launches_heat_estimate_and_protection(run):
    r, s = run("hill_launches")
    assert s["clutch_temp_estimate_error_max_c"] <= 10.0
    tr = r.trace
    assert np.any(tr["clutch_temp_warning"] == 1)                           # protection engaged
    assert s["clutch_temp_max_c"]["c1"] < CAL.thermal.critical_c             # before damage
    t, e = tr["t_s"], tr["friction_energy_c1_j"]

    def launch_energy(k):
        i0, i1 = np.searchsorted(t, 1.0 + 12 * k), np.searchsorted(t, 12.9 + 12 * k)
        return e[i1] - e[i0]
    assert launch_energy(9) < 0.8 * launch_energy(0)                       # the hot launch slips less
    assert s["clutch_temp_max_c"]["c1"] > s["clutch_temp_max_c"]["c2"] + 50  # C1 does the launching


def test_the_thermal_warning_coming_in_a_launch_lowers_its_target_gradually(run):
    """hill_launches: the clutch-temperature warning comes on during the 9th launch. Its lower
    target speed (thermal.warning_launch_speed_factor) used to apply in a step: the reference fell
    at eq. 4.1's rate at once and its feed-forward put +550 N on the clutch in a cycle (45 m/s^3).
    It is reached at thermal.warning_factor_rate_per_s now."""
    r, s = run("hill_launches")
    tr = r.trace
    t, warn = tr["t_s"], tr["clutch_temp_warning"]
    on = int(np.argmax(warn == 1))
    hot = next(lc for lc in s["launches"] if lc["t_start_s"] <= t[on] <= lc["t_start_s"] + lc["duration_s"])
    assert hot["max_abs_jerk_m_s3"] < 20.0, hot
    w = slice(on - 5, on + 100)
    assert np.max(np.abs(np.diff(tr["force_c1_set_n"][w]))) < 150.0
    assert np.max(tr["engine_rpm"][on:on + 100]) <= tr["engine_rpm"][on] + 1.0      # and it comes down


def test_torque_intervention_shortens_and_cools_the_1_2(run):
    _, on = run("case1")
    _, off = run("case1", None, **{"intervention.enabled": False})
    a = next(x for x in on["shifts"] if (x["from_gear"], x["to_gear"]) == (1, 2))
    b = next(x for x in off["shifts"] if (x["from_gear"], x["to_gear"]) == (1, 2))
    assert a["friction_energy_j"] < 0.9 * b["friction_energy_j"], (a, b)
    assert a["duration_s"] <= b["duration_s"]
    assert not a["negative_offgoing_torque"]
    assert on["time_0_100_kmh_s"] <= 15.5


def _fault_run(run, kind, message="ECM_EngineData", start=12.0):
    text = f"""duration_s = 16.0
app_pct = [[0.0, 0.0], [0.5, 60.0]]
lever = [[0.0, "D"]]
[[faults]]
message = "{message}"
kind = "{kind}"
start_s = {start}
"""
    return run(f"{message}-{kind}", text)


@pytest.mark.parametrize("kind", ["drop", "freeze_counter", "bad_checksum"])
def test_lost_engine_data_limp_home_in_time(run, kind):
    r, s = _fault_run(run, kind)
    f = s["faults"][0]
    assert f["message"] == "ECM_EngineData" and f["reaction"] == "limp_home"
    assert f["detected_after_s"] is not None and f["detected_after_s"] <= 0.04 + 1e-9   # within 3 cycles
    assert f["reaction_after_s"] is not None and f["reaction_after_s"] <= 0.1            # limp within 100 ms
    tr = r.trace
    gear_at = int(window(tr, "gear", 12.1, 12.2)[0])
    assert np.all(window(tr, "gear", 12.2, 16.0) == gear_at)               # holds its gear
    assert np.all(window(tr, "drive_mode", 12.2, 16.0) == 6)               # LimpHome on the bus
    assert not s["stalled"]


# the drive of the built-in scenario lost_shaft_speeds, with a lost frame of one's choosing
STOP_AND_GO = """duration_s = 30.0
app_pct = [[0.0, 0.0], [0.5, 40.0], [9.0, 40.0], [9.3, 0.0], [17.0, 0.0], [17.3, 40.0]]
brake_pct = [[0.0, 0.0], [9.5, 0.0], [9.8, 50.0], [16.8, 50.0], [17.0, 0.0]]
lever = [[0.0, "D"]]
[[faults]]
message = "{message}"
kind = "drop"
start_s = 6.0
"""


def test_lost_shaft_speeds_limp_home_stops_and_drives_off_again(run):
    """Limp-home must get the car home: with the shaft-speed frame lost for good, the TCM holds
    its gear, brakes to a stop with the clutches open, and launches again in limp.launch_gear on
    the ABS speed through the engaged gear (the engine speed is still measured, so the launch
    slip is known). Its clutch-heat estimate keeps track, which shows the slip it used was right."""
    r, s = run("lost_shaft_speeds")        # the built-in scenario: STOP_AND_GO with this fault
    f = s["faults"][0]
    assert f["reaction"] == "limp_home" and f["reaction_after_s"] <= 0.1, f
    tr = r.trace
    assert np.all(window(tr, "drive_mode", 6.1, 30.0) == 6)                # LimpHome all the way
    assert np.all(window(tr, "v_kmh", 14.0, 17.0) < 0.1)                   # stopped
    assert np.all(window(tr, "shift_phase", 17.4, 18.0) == 5)              # launching again (LAUNCH)
    assert np.all(window(tr, "gear", 14.0, 30.0) == CAL.limp.launch_gear)
    assert window(tr, "v_kmh", 29.0, 30.0)[-1] > 35.0
    assert window(tr, "locked_c2", 25.0, 30.0).all()                       # launch over: 2nd locked
    assert not s["stalled"]
    gap = np.abs(tr["clutch_temp_est_c2_c"] - tr["clutch_temp_c2_c"])
    assert np.max(gap) < 5.0, np.max(gap)


def test_limp_home_over_before_the_launch_launches_in_first(run):
    """Shaft speeds lost for 1 s at rest: limp-home readies its launch gear, and once the frames
    are back for recover_s it goes back to 1st, launches there and shifts 1-2 as usual."""
    r, s = run("shafts-gap-at-rest", """duration_s = 9.0
app_pct = [[0.0, 0.0], [4.0, 0.0], [4.2, 40.0]]
lever = [[0.0, "D"]]
[[faults]]
message = "HIL_ShaftSpeeds"
kind = "drop"
start_s = 1.0
end_s = 2.0
""")
    tr = r.trace
    assert np.all(window(tr, "limp_home", 1.1, 2.0) == 1)
    assert np.all(window(tr, "gear", 1.2, 2.0) == CAL.limp.launch_gear)
    assert np.all(window(tr, "limp_home", 3.1, 9.0) == 0)                  # recover_s after the gap
    assert np.all(window(tr, "gear", 3.2, 4.5) == 1)
    assert [(x["from_gear"], x["to_gear"]) for x in s["shifts"]][:1] == [(1, 2)], s["shifts"]


def test_lost_engine_data_at_a_stop_never_launches_blind(run):
    """Engine speed lost: the launch slip is unknown (no locked clutch to substitute the engine
    from), so the car stays at rest with its clutches open instead of slipping a clutch blind,
    and the TCM asks the engine for no net torque meanwhile: with the pedal down it used to
    free-rev to the fuel cut (6790 rpm) against the open clutches."""
    r, s = run("engine-stop-and-go", STOP_AND_GO.format(message="ECM_EngineData"))
    tr = r.trace
    assert np.all(window(tr, "drive_mode", 6.1, 30.0) == 6)
    assert np.all(window(tr, "force_c1_set_n", 17.0, 30.0) == 0.0)
    assert np.all(window(tr, "force_c2_set_n", 17.0, 30.0) == 0.0)
    assert np.all(window(tr, "v_kmh", 17.0, 30.0) < 0.5) and not s["stalled"]
    assert np.max(window(tr, "engine_rpm", 17.0, 30.0)) < 1200.0              # held near idle


def test_lost_vehicle_speed_uses_output_shaft(run):
    r, s = _fault_run(run, "drop", "ABS_VehicleData", start=2.0)
    f = s["faults"][0]
    assert f["reaction"] == "vehicle_speed_from_output_shaft" and f["detected_after_s"] <= 0.04 + 1e-9
    assert any(x["t_start_s"] > 2.1 and x["to_gear"] > x["from_gear"] for x in s["shifts"]), s["shifts"]
    assert not np.any(r.trace["limp_home"] == 1)


def test_lost_tcm_commands_open_both_clutches_and_recover(run):
    r, s = run("lost_tcm_commands")
    f = s["faults"][0]
    assert f["reaction"] == "clutches_open"
    assert f["detected_after_s"] <= 0.04 + 1e-9 and f["reaction_after_s"] <= 0.15
    tr = r.trace
    held = window(tr, "sync_p1", 10.0, 13.0), window(tr, "sync_p2", 10.0, 13.0)
    assert all(np.all(h == h[0]) for h in held)                            # synchronizers stay put
    assert np.all(window(tr, "force_c1_n", 10.2, 13.0) == 0) and np.all(window(tr, "force_c2_n", 10.2, 13.0) == 0)
    assert np.any(window(tr, "locked_c1", 14.0, 20.0) + window(tr, "locked_c2", 14.0, 20.0) > 0)   # drives on
    assert not s["stalled"]


def test_critical_clutch_temperature_refuses_launch(run):
    """With the critical threshold lowered, the repeated hill launches reach it: the TCM refuses
    the next launch slip (reported on the bus) and flags the critical fault instead of cooking the
    clutch (it cools at ~0.2 K/s, so no second launch comes within this run)."""
    r, s = run("hill_launches", None, **{"thermal.critical_c": 110.0, "thermal.recover_c": 100.0,
                                          "thermal.warning_c": 90.0})
    tr = r.trace
    over = [x for x in s["refused_requests"] if x["reason"] == "ClutchOverTemp"]
    assert over, s["refused_requests"]
    assert np.any(tr["clutch_temp_critical"] == 1)
    i = int(np.searchsorted(tr["t_s"], over[0]["t_s"]))
    # while refused the clutch stays open although the pedal is down
    j = i + 50
    assert tr["app_pct"][j] > 0 and tr["force_c1_n"][j] == 0.0
    assert s["clutch_temp_max_c"]["c1"] < 110.0 + 25.0


def test_short_lever_gap_keeps_the_gear_long_loss_keeps_driving_while_moving(run):
    """GSM_Lever lost 0.3 s, then 2 s, at 40 % pedal: the gear is kept through both (past
    driver.lever_hold_s the drive mode is kept while the car moves: it went to N at speed and
    re-engaged when the lever came back), the upshifts go on, and TCM_Status.FaultLever is set
    exactly while the lever message is lost."""
    text = """duration_s = 14.0
app_pct = [[0.0, 0.0], [0.5, 40.0]]
lever = [[0.0, "D"]]
[[faults]]
message = "GSM_Lever"
kind = "drop"
start_s = 6.0
end_s = 6.3
[[faults]]
message = "GSM_Lever"
kind = "drop"
start_s = 9.0
end_s = 11.0
"""
    r, s = run("lever_gap", text)
    tr = r.trace
    assert np.all(window(tr, "gear", 5.9, 14.0) > 0)          # both gaps: still driving
    assert np.all(window(tr, "locked_c1", 9.6, 11.0) + window(tr, "locked_c2", 9.6, 11.0) > 0) or \
        np.any(np.diff(window(tr, "gear", 9.0, 11.0)) != 0)   # in gear, or shifting
    assert window(tr, "v_kmh", 9.0, 11.0).min() > 20.0
    assert np.all(np.diff(window(tr, "v_kmh", 9.0, 11.0)) > -0.05)   # the pull goes on
    # TCM_Status.FaultLever, in the trace: set while the lever message is lost, clear otherwise
    assert np.all(window(tr, "fault_lever", 1.0, 5.99) == 0)
    assert np.any(window(tr, "fault_lever", 6.0, 6.4) == 1) and np.all(window(tr, "fault_lever", 6.6, 8.9) == 0)
    assert np.all(window(tr, "fault_lever", 9.3, 11.0) == 1)
    assert np.all(window(tr, "fault_lever", 11.5, 14.0) == 0)


def test_a_lever_lost_while_driving_keeps_the_mode_until_the_car_is_at_rest():
    """GSM_Lever lost from 9 s to 22 s: the car drives on and shifts (2-3-4) on the lost lever's D,
    brakes to rest (3rd and down as usual), and at rest the TCM goes to N: the pedal at 17 s
    neither creeps nor launches the car (the free engine is held at the neutral limit), and
    once the lever is back it launches."""
    from hil.testing import Rig, ScenarioBuilder
    sb = (ScenarioBuilder("lever_lost_drive", duration_s=24.0).lever(0.0, "D").pedal(0.5, 40.0)
          .fault("GSM_Lever", "drop", 9.0, 22.0).pedal(12.0, 0.0).brake(13.0, 60.0)
          .pedal(17.0, 50.0).brake(17.0, 0.0))
    d = Rig().run(sb)
    tr, t = d.trace, d.t
    lost = (t > 9.0 + CAL.driver.lever_hold_s + 0.05) & (t < 22.0)
    moving = lost & (tr["v_kmh"] > CAL.driver.lever_lost_rest_kmh + 1.0)
    assert moving.sum() > 200 and np.all(tr["gear"][moving] > 0)
    assert tr["gear"][moving].max() > tr["gear"][(t > 8.0) & (t < 9.0)].max()     # upshifted while lost
    at_rest = lost & (t > 15.0)
    assert np.all(tr["v_kmh"][at_rest] < 0.5)                   # the pedal from 17 s moves nothing
    assert np.all(tr["gear"][(t > 15.5) & (t < 22.0)] == 0)
    assert np.all(tr["force_c1_n"][at_rest] <= 0.0) and np.all(tr["force_c2_n"][at_rest] <= 0.0)
    assert tr["engine_rpm"][(t > 18.0) & (t < 22.0)].max() < CAL.driver.neutral_engine_speed_max_rpm + 100.0
    assert np.all(tr["fault_lever"][lost] == 1)
    assert tr["v_kmh"][-1] > 10.0                               # the lever back: it launches


def test_tcm_restart_at_speed_never_overspins_the_free_shaft():
    """Our TCM reset at 136 km/h in 4th (a new TcmNode mid-drive, as a watchdog reset would give):
    it takes over the locked clutch from the actuator feedback (warm start: no flare, no dip in
    the pull; a relaunch used to flare the engine ~330 rpm and drop the pull by 1.1 m/s^2), and
    the gear it preselects on the free shaft is one that keeps the shaft below
    gearbox.preselect_max_shaft_rpm -- the next lower one, 3rd, would spin P1 to ~7200 rpm; the
    next higher one is taken."""
    from hil.rig.runner import LockstepSession
    from tcm.node import TcmNode

    session = LockstepSession(load_scenario("case1"))
    try:
        while session.step():
            if abs(session.t_s - 20.0) < 1e-9:
                session.tcm = TcmNode(session.tcm.controller.cal)
        tr = session.result().trace
    finally:
        session.close()
    after = tr["t_s"] > 20.0
    assert np.all(window(tr, "gear", 19.5, 20.0) == 4) and tr["v_kmh"][after][0] > 130.0
    # 4th turns P2; P1 is the free shaft while the TCM takes hold
    assert np.max(window(tr, "input1_rpm", 20.0, 22.0)) <= CAL.gearbox.preselect_max_shaft_rpm
    assert np.all(window(tr, "gear", 20.0, 25.0) == 4)                 # driving on in its gear
    assert np.all(window(tr, "locked_c2", 19.5, 22.0) == 1)              # C2 never let go
    flare = window(tr, "engine_rpm", 20.0, 22.0) - window(tr, "input2_rpm", 20.0, 22.0)
    assert np.max(np.abs(flare)) < 5.0, np.max(np.abs(flare))
    pull = window(tr, "accel_m_s2", 19.8, 20.0).mean()
    assert np.min(window(tr, "accel_m_s2", 20.0, 21.0)) > pull - 0.1     # no dip in the pull


@pytest.mark.parametrize("slip_rpm, force_n, resumes", [(0.0, 2500.0, True), (300.0, 2500.0, False),
                                                        (0.0, 100.0, False)])
def test_warm_start_takes_over_only_a_clutch_that_is_locked(slip_rpm, force_n, resumes):
    """A fresh TCM resumes DRIVE from the feedback only when a clutch is clamped (at least the
    minimum clamp force) on an engaged gear with the engine turning with that shaft; a slipping
    or open clutch gets the normal start (STANDSTILL, then a launch or the gear that fits)."""
    from dbc.enums import Lever
    from tcm.controller import Phase, TcmController
    from tcm.inputs import TcmInputs
    from tcm.plausibility import input_per_output
    w_out = 40.0
    w_in2 = w_out * input_per_output(4, CAL)
    inp = TcmInputs(t_s=5.0, omega_engine_rad_s=w_in2 + slip_rpm * 2 * np.pi / 60, torque_engine_nm=80.0,
                    torque_demand_nm=80.0, app=0.3, v_vehicle_m_s=w_out * CAL.vehicle.output_radius_m_per_rad,
                    lever=Lever.D, omega_in1_rad_s=w_out * input_per_output(5, CAL), omega_in2_rad_s=w_in2,
                    omega_out_rad_s=w_out, force_c2_n=force_n, sync_p1=5, sync_p2=4, engine_valid=True,
                    vehicle_valid=True, lever_valid=True, shafts_valid=True, feedback_valid=True)
    c = TcmController(CAL)
    out = c.update(inp)
    if resumes:            # driving in 4th (its schedule may already ask for another gear)
        assert c.s.gear == 4 and c.s.phase not in (Phase.NEUTRAL, Phase.STANDSTILL, Phase.LAUNCH)
        assert abs(out.force_c2_n - force_n) <= CAL.clutch.clamp_ramp_n_s * 0.01 + 1e-9
    else:
        assert c.s.phase is Phase.STANDSTILL and out.force_c2_n == 0.0


HILL_ACTUATOR_LOSS = """duration_s = 8.0
app_pct = [[0.0, 0.0], [0.5, 55.0]]
grade_rad = [[0.0, 0.15]]
lever = [[0.0, "D"]]
[[faults]]
message = "TCM_ClutchCmd"
kind = "drop"
start_s = 1.5
end_s = 2.0
"""


def test_actuator_loss_during_a_hill_launch_re_engages_without_a_slam(run):
    """TCM_ClutchCmd lost for 0.5 s mid-launch on 0.15 rad: the plant opens the clutch. The TCM
    sees its clutch not following (feedback far below the command): it asks the engine for no net
    torque (it used to flare to 4140 rpm) and keeps its launch reference on the engine, so the
    launch goes on from there when the actuator is back. A wound-up PI used to slam the clutch
    shut: 10.2 m/s^2; now ~3, as before the loss (2.7)."""
    r, s = run("hill-launch-actuator-loss", HILL_ACTUATOR_LOSS)
    tr = r.trace
    assert np.all(window(tr, "commands_lost", 1.6, 2.0) == 1)
    w_loss = window(tr, "engine_rpm", 1.5, 1.55)[0]
    assert np.max(window(tr, "engine_rpm", 1.55, 2.05)) < w_loss + 300.0  # no flare
    assert np.max(np.abs(window(tr, "engine_torque_nm", 1.7, 2.0))) < 5.0  # the limit held
    assert np.max(window(tr, "accel_m_s2", 2.0, 5.0)) < 4.0
    assert tr["v_kmh"][-1] > 20.0 and not s["stalled"]


def test_actuator_watch_thresholds_are_calibration(run):
    """The same loss with clutch.actuator_lag_fraction = 0 (feedback never counts as lagging): the
    watch never fires, and the engine flares against the open clutch as it did before the watch."""
    r, _ = run("hill-launch-actuator-loss-unwatched", HILL_ACTUATOR_LOSS, **{"clutch.actuator_lag_fraction": 0.0})
    tr = r.trace
    w_loss = window(tr, "engine_rpm", 1.5, 1.55)[0]
    assert np.max(window(tr, "engine_rpm", 1.55, 2.05)) > w_loss + 1000.0


FULL_LOAD_80 = 'duration_s = {d}\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 80.0]]\nlever = [[0.0, "D"]]\n'
KICKDOWN_30_100 = ('duration_s = 16.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 30.0], [11.0, 30.0], [11.2, 100.0]]\n'
                   'lever = [[0.0, "D"]]\n')


def _drop(message, start_s, end_s):
    return f'[[faults]]\nmessage = "{message}"\nkind = "drop"\nstart_s = {start_s}\nend_s = {end_s}\n'


def test_clutch_commands_lost_mid_upshift_hold_the_engine_and_re_engage_the_next_gear(run):
    """TCM_ClutchCmd lost for 2 s just after the 1-2 at 80 % pedal began: the plant opens both
    clutches. The TCM sees the shift's clutches not following, gives the shift up and re-engages
    2nd (preselected already) under engine-speed control, asking the engine for no net torque
    meanwhile. The shift used to run on blind: the engine flared into its fuel cut (6936 rpm, 36 N m
    still asked), the shift was aborted after 2.5 s, 1st was slammed shut (6.5 m/s^2) and shaft 1
    spun to 7411 rpm."""
    r, s = run("upshift-commands-lost", FULL_LOAD_80.format(d=10.0) + _drop("TCM_ClutchCmd", 4.38, 6.38))
    tr = r.trace
    assert s["shifts"][0]["t_start_s"] < 4.38                                 # the loss hits the shift
    assert np.all(window(tr, "commands_lost", 4.5, 6.38) == 1)
    assert np.max(tr["engine_rpm"]) < 6700.0                                  # never in the fuel cut
    assert np.max(np.abs(window(tr, "engine_torque_nm", 4.6, 6.3))) < 5.0    # the limit held
    assert np.all(window(tr, "gear", 4.5, 6.3) == 2)                         # handed over to 2nd
    assert np.max(window(tr, "input1_rpm", 4.4, 8.0)) < 6700.0               # 1st left on the free shaft
    assert np.max(window(tr, "accel_m_s2", 6.3, 8.0)) < 5.0                  # no slam when back
    locked = window(tr, "locked_c2", 7.9, 8.0)
    assert np.all(locked == 1) and np.all(window(tr, "gear", 7.9, 8.0) == 2)


def test_feedback_lost_in_a_held_gear_keeps_the_engine_off_its_fuel_cut(run):
    """HIL_ActuatorFeedback lost for 2 s as the 1-2 falls due at 80 % pedal: without the
    synchronizers' feedback the TCM shifts nothing and holds 1st, and limits the engine to
    limp.hold_engine_speed_max_rpm. It used to run into the fuel cut (6851 rpm): the 1-2 once the
    feedback was back began with no engine torque, the car pushed shaft 1 past the governed engine
    (negative off-going torque) and the shift took 1.05 s."""
    r, s = run("feedback-lost-held-gear", FULL_LOAD_80.format(d=10.0) + _drop("HIL_ActuatorFeedback", 4.3, 6.3))
    tr = r.trace
    assert np.all(window(tr, "gear", 4.4, 6.3) == 1)                         # held
    assert np.max(window(tr, "engine_rpm", 4.3, 6.3)) < CAL.limp.hold_engine_speed_max_rpm + 50.0
    up = next(x for x in s["shifts"] if (x["from_gear"], x["to_gear"]) == (1, 2))
    assert up["t_start_s"] >= 6.3 and not up["negative_offgoing_torque"] and up["duration_s"] < 0.8, up


@pytest.mark.parametrize("start_s, end_s", [(10.88, 11.38), (10.78, 12.78)])
def test_a_kickdown_while_the_clutch_commands_are_lost_re_engages_onto_the_shaft(run, start_s, end_s):
    """TCM_ClutchCmd lost 0.5 or 2 s during the 2-3 at 30 % pedal, the driver kicking down to 100 %
    meanwhile: the re-engagement of 3rd on the moving car aims the engine at the clutch's shaft,
    or at launch.reengage_shaft_rpm below it, not at eq. 4.1's 3200 rpm for a full pedal, which
    kept the clutch slipping until the car caught up: 42 kJ in the clutches then. The 2 s loss
    leaves shaft 1 at 1496 rpm when the commands come back: with the shaft speed a switch between
    the two aims (at 1500 rpm), it slipped 2.7 s and took 47 kJ. The heat counted is the
    re-engagement's own, from the loss to 0.1 s after the relock (2-3 kJ, or 0.2 kJ where the 2-3
    was given up before the off-going let go and 2nd was re-engaged); what the kickdown asks for
    after it (then a 2-1 and a full-load 1-2, 20 kJ to 16 s) is the driver's."""
    r, s = run(f"kickdown-commands-lost-{end_s - start_s:.1f}", KICKDOWN_30_100 + _drop("TCM_ClutchCmd", start_s, end_s))
    tr = r.trace
    t = tr["t_s"]
    relock = t[(t > end_s) & ((tr["locked_c1"] == 1) | (tr["locked_c2"] == 1))]
    assert relock.size and relock[0] < end_s + 0.9, relock[:1]
    i0, i1 = np.searchsorted(t, [start_s - 0.1, relock[0] + 0.1])
    heat = sum(tr[f"friction_energy_c{c}_j"][i1] - tr[f"friction_energy_c{c}_j"][i0] for c in (1, 2))
    assert heat < 6e3, heat
    assert not s["stalled"]


def test_commands_lost_in_a_full_load_torque_phase_keep_the_engine_off_its_fuel_cut(run):
    """TCM_ClutchCmd lost 0.5 s in the torque phase of the 2-3 at 100 % pedal: the shift is given up
    and 3rd re-engaged, the engine asked for no net torque meanwhile. The upshift's torque cut,
    ramping out after the shift was given up, held the request instead of that limit: the engine
    flared against the open clutches into its fuel cut (6967 rpm) and the re-engagement then had
    it all to pull down (the 2-3 took 2.1 s, 38 kJ)."""
    r, s = run("full-load-torque-phase-commands-lost",
               'duration_s = 10.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 100.0]]\nlever = [[0.0, "D"]]\n'
               + _drop("TCM_ClutchCmd", 6.26, 6.76))
    up = next(x for x in s["shifts"] if (x["from_gear"], x["to_gear"]) == (2, 3))
    assert up["t_start_s"] < 6.2 and up["duration_s"] is not None, up
    assert np.max(window(r.trace, "engine_rpm", 6.2, 8.0)) < 6700.0, up
    assert up["friction_energy_j"] < 25e3 and up["duration_s"] < 1.8, up


def test_a_flared_engine_is_re_engaged_with_the_torque_cut_and_no_surge(run):
    """TCM_ClutchCmd lost 0.5 s as the 2-3 falls due at 100 % pedal: the shift is given up and 3rd
    re-engaged with the engine held at 6700 rpm, 2600 rpm above shaft 1. Brought down at eq. 4.1's
    rate (1530 rpm/s) it slipped 1.3 s, 30 kJ from the commands' return to the relock, 17 kJ more
    than the drive without the fault. Now it comes down at a power-on upshift's inertia rate, the
    engine giving up the torque that decelerates its own inertia (as in an upshift's inertia phase),
    so the clutch gives the wheels what the actuator watch's ramp allows and no more: relocked
    within 0.6 s, 7 kJ, and the car's acceleration no higher than before (2.6 against 3.1 m/s^2
    low-passed)."""
    from hil.testing.lowpass import filtfilt_lowpass
    back_s = 6.42
    r, s = run("full-load-2-3-commands-lost",
               'duration_s = 9.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 100.0]]\nlever = [[0.0, "D"]]\n'
               + _drop("TCM_ClutchCmd", back_s - 0.5, back_s))
    tr = r.trace
    t = tr["t_s"]
    assert np.max(window(tr, "engine_rpm", 6.3, 6.42)) - np.max(window(tr, "input1_rpm", 6.3, 6.42)) > 2000.0
    relock = t[(t > back_s) & (tr["locked_c1"] == 1)]
    assert relock.size and relock[0] < back_s + 0.8, relock[:1]
    i0, i1 = np.searchsorted(t, [back_s, relock[0] + 0.1])
    heat = sum(tr[f"friction_energy_c{c}_j"][i1] - tr[f"friction_energy_c{c}_j"][i0] for c in (1, 2))
    assert heat < 12e3, heat
    a = filtfilt_lowpass(tr["accel_m_s2"], 10.0, 1.0 / (t[1] - t[0]))
    assert np.max(a[(t >= back_s) & (t < back_s + 2.0)]) < 2.9
    assert not s["stalled"] and np.max(tr["engine_rpm"]) < 6800.0


def test_a_car_rolling_with_its_clutch_open_waits_in_the_gear_that_fits_its_speed(run):
    """TCM_ClutchCmd lost 0.5 s in the 5-4 as the car brakes from 36 km/h, pedal off: the shift is
    given up and the car rolls on with its clutch open (STANDSTILL), down to rest. The gear it
    waits in follows the speed down to 1st, so the launch at 40 % pedal is the usual one. It used
    to wait in 4th: the launch slipped 4th for 7 s, 53 kJ, and reached 11 km/h."""
    r, s = run("braked-5-4-commands-lost",
               'duration_s = 34.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 70.0], [14.0, 70.0], [14.3, 0.0], '
               '[27.0, 0.0], [27.0, 40.0]]\nbrake_pct = [[0.0, 0.0], [14.5, 0.0], [14.8, 25.0], [26.0, 25.0], '
               '[26.2, 0.0]]\nlever = [[0.0, "D"]]\n' + _drop("TCM_ClutchCmd", 19.85, 20.35))
    tr = r.trace
    assert any((x["from_gear"], x["to_gear"]) == (5, 4) and x["t_start_s"] < 19.85 + 0.1 for x in s["shifts"])
    assert np.all(window(tr, "v_kmh", 25.0, 26.5) < 0.5) and np.all(window(tr, "gear", 25.0, 27.0) == 1)
    heat = window(tr, "friction_energy_c1_j", 33.9, 34.0)[0] + window(tr, "friction_energy_c2_j", 33.9, 34.0)[0] \
        - window(tr, "friction_energy_c1_j", 26.9, 27.0)[0] - window(tr, "friction_energy_c2_j", 26.9, 27.0)[0]
    assert heat < 20e3, heat
    assert tr["v_kmh"][-1] > 25.0 and not s["stalled"]


def test_a_downshift_s_flare_goes_on_when_the_off_going_stops_following(run):
    """The commands lost for 0.1 s in the 3-2 kickdown's inertia phase, where the off-going clutch
    holds the flaring engine back: its letting go only flares the engine sooner, so the downshift
    goes on. Handed over to a re-engagement of 2nd instead, the launch's final approach met the
    engine flaring through the shaft's speed and clamped C2 at 5500 N: 91 m/s^3 low-passed."""
    r, s = run("kickdown-flare-commands-lost", KICKDOWN_30_100 + _drop("TCM_ClutchCmd", 11.64, 11.74))
    down = [x for x in s["shifts"] if (x["from_gear"], x["to_gear"]) == (3, 2)]
    assert down and down[0]["kind"] == "power_on_downshift" and down[0]["t_start_s"] < 11.64, down
    assert down[0]["max_abs_jerk_lp_m_s3"] < 60.0 and np.max(window(r.trace, "force_c2_n", 11.6, 12.2)) < 5000.0, down


def test_no_shift_is_begun_while_the_gear_s_clutch_does_not_follow(run):
    """The commands lost 2 s from the 2-3's start, the driver kicking down meanwhile: the TCM waits
    in 2nd (feedback and speeds are all there, only its clutch does not follow) and kicks down
    once the clutch follows again. It used to begin a 2-1 every few cycles, each given up at once."""
    r, s = run("kickdown-commands-lost-2s", KICKDOWN_30_100 + _drop("TCM_ClutchCmd", 10.68, 12.68))
    # the 2-3 the TCM had due at 10.74 is begun (and given up) only if the plant had not yet opened
    # the clutch then: since the plant notices the loss at the third missing frame (10.71) it is
    # not; either way no 2-1 is begun while the clutch does not follow
    begun = [x for x in s["shifts"] if 10.7 <= x["t_start_s"] < 12.68]
    assert len(begun) <= 1 and all((x["from_gear"], x["to_gear"]) == (2, 3) for x in begun), begun
    later = [x for x in s["shifts"] if x["t_start_s"] >= 12.68]
    assert later and (later[0]["from_gear"], later[0]["to_gear"]) == (2, 1) and later[0]["duration_s"] is not None


def _launch_80(faults=""):
    sc = parse_scenario('name = "launch"\nduration_s = 5.0\napp_pct = [[0.0, 0.0], [0.5, 80.0]]\nlever = [[0.0, "D"]]\n'
                        + faults, "launch")
    r = run_lockstep(sc)
    return r, run_summary(r, None)


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_sensor_frames_jittered_by_a_cycle_do_not_upset_the_launch(seed):
    """ECM_EngineData and HIL_ShaftSpeeds each held 0-12 ms at random (a bus with jitter, or
    sender and TCM at nearly the same phase): some cycles bring no new frame, the next two. The
    TCM takes a frame not renewed as no new sample (derivative over the real spacing, speeds
    brought forward by their acceleration), and judges its actuator against the rate it can
    rise at. Seed 3 used to jolt the lock-up: the clutch command swung 31 -> 4066 -> 0 N, the
    actuator watch took the healthy clutch for lost and cut the engine to 1 N m, and the 1-2
    came 0.12 s late, 1.2 km/h slower (seen in a real-time run too: 0.47 s late)."""
    _, ref = _launch_80()
    jit = "".join(f'[[faults]]\nmessage = "{m}"\nkind = "jitter"\njitter_s = 0.012\nseed = {seed + k}\nstart_s = 0.0\n'
                  for k, m in enumerate(["HIL_ShaftSpeeds", "ECM_EngineData"]))
    r, s = _launch_80(jit)
    tr = r.trace
    assert abs(s["shifts"][0]["t_start_s"] - ref["shifts"][0]["t_start_s"]) <= 0.02, s["shifts"]
    assert np.min(window(tr, "engine_torque_nm", 1.0, 3.0)) > 100.0      # no torque cut at lock-up
    v25 = window(tr, "v_kmh", 2.5, 2.51)[0]
    assert abs(v25 - window(_launch_80()[0].trace, "v_kmh", 2.5, 2.51)[0]) < 0.6, v25


def test_actuator_watch_judges_a_step_by_the_rate_the_actuator_can_rise_at():
    """A command step to 4000 N: a healthy actuator rises at 20000 N/s and its feedback comes two
    cycles late, so it is far below the step for 0.2 s -- not lost. One whose feedback stays at
    0 N is lost within actuator_lost_s of the expected force passing the margin."""
    from tcm.inputs import TcmInputs
    from tcm.protection import Protection
    rate = CAL.clutch.actuator_rise_rate_n_s

    def run(feedback):
        p = Protection(CAL)
        lost_at = None
        for k in range(40):
            t = 0.01 * k
            force_cmd = [4000.0, 0.0]                           # the step, from t = 0
            inp = TcmInputs(t_s=t, force_c1_n=feedback(t), feedback_valid=True)
            p.watch_actuators(inp, force_cmd, 0.01)
            if lost_at is None and p.not_following_h(0):
                lost_at = t
        return lost_at

    healthy = run(lambda t: min(4000.0, rate * max(t - 0.02, 0.0)))
    dead = run(lambda t: 0.0)
    assert healthy is None
    assert dead is not None and dead <= 0.01 * round((2 * CAL.clutch.actuator_lag_margin_n / rate) / 0.01) \
        + CAL.clutch.actuator_lost_s + 0.02, dead


def test_a_downshift_while_braking_to_a_stop_ends_at_rest(run):
    """hill_launches without the climb's upshift hold (roadload.enabled = false: the pedal's lift
    upshifts 1-2 just before the brake; with it the car stays in 1st) brakes to a stop in 2nd after
    each launch: the TCM decides a 2-1 and waits in 1st with both clutches open. That shift ends
    when the car comes to rest, not at the next launch's lock-up, and the stop's own shock (the
    brakes' ~500 m/s^3) is not its jerk."""
    r, s = run("hill_launches", None, **{"roadload.enabled": False})
    tr = r.trace
    t, v = tr["t_s"], tr["v_kmh"]
    jerk = np.gradient(tr["accel_m_s2"], t[1] - t[0])
    rest = [x for x in s["shifts"] if x["ended_at_rest"]]
    assert len(rest) >= 8 and all((x["from_gear"], x["to_gear"]) == (2, 1) for x in rest), s["shifts"]
    for x in rest:
        i = int(np.searchsorted(t, x["t_start_s"] - 1e-9))
        stop = i + int(np.flatnonzero(np.abs(v[i:]) <= 0.05)[0])       # found here, independently
        assert x["t_start_s"] + x["duration_s"] == pytest.approx(t[stop], abs=1e-6), x
        assert np.max(np.abs(jerk[stop - 1:stop + 2])) > 300.0          # the stop is in the trace...
        assert x["max_abs_jerk_m_s3"] < 100.0, x                        # ...and not in the shift
        assert x["max_abs_jerk_m_s3"] == pytest.approx(np.max(np.abs(jerk[i:stop - 1])), abs=1e-3)
        assert x["friction_energy_j"] < 1000.0, x                       # not the next launch's ~40 kJ
        assert x["max_abs_jerk_lp_m_s3"] < 100.0, x                     # filtered up to the stop, not across it
    later = [x for x in s["shifts"] if not x["ended_at_rest"]]
    assert later and all(x["ended_at_rest"] is False for x in later if x["kind"] != "incomplete")
    _, c1 = run("case1")
    assert not any(x["ended_at_rest"] for x in c1["shifts"])


def _downshift_locking_before_a_stop():
    """A 2-1 on a hand-made 10 ms trace: decided at frame 10, C1 locks at frame 40, the car
    (braked at -3 m/s^2 with a gentle 5 m/s^3 ramp) stops at frame 50, inside the 0.3 s tail."""
    n = 100
    i = np.arange(n)
    t = 0.01 * i
    accel = np.where(i < 50, -3.0 - 0.05 * np.minimum(i, 20), 0.0)
    v = np.where(i < 50, 0.108 * (50 - i), 0.0)                          # km/h, -3 m/s^2
    return {"t_s": t, "gear": np.where(i < 40, 2, 1), "target_gear": np.where(i < 10, 2, 1),
            "accel_m_s2": accel, "v_kmh": v,
            "locked_c1": (i >= 40).astype(int), "locked_c2": (i < 10).astype(int),
            "force_c1_n": np.where(i >= 20, 800.0, 0.0), "force_c2_n": np.where(i < 20, 600.0, 0.0),
            "torque_c1_nm": np.where(i >= 20, 20.0, 0.0), "torque_c2_nm": np.where(i < 20, 20.0, 0.0),
            "torque_c1_min_nm": np.where(i >= 20, 20.0, 0.0), "torque_c2_min_nm": np.where(i < 20, 20.0, 0.0),
            "engine_torque_nm": np.full(n, 20.0),
            "friction_energy_c1_j": np.zeros(n), "friction_energy_c2_j": np.zeros(n)}


def test_a_downshift_that_locks_just_before_a_stop_leaves_the_stop_out_of_its_jerk():
    """The on-coming clutch locks 0.1 s before the car stops, inside the 0.3 s tail after the lock:
    the tail ends at the stop, as a shift that ends at rest does (a both-feet stop's 2-1 read
    249 m/s^3, the brakes taking the car to rest within a frame)."""
    from hil.testing.metrics import _jerk, shift_events
    tr = _downshift_locking_before_a_stop()
    jerk = _jerk(tr["accel_m_s2"], 0.01)
    (x,) = shift_events(tr)
    assert (x["from_gear"], x["to_gear"], x["ended_at_rest"]) == (2, 1, False)
    assert x["duration_s"] == pytest.approx(0.30)
    assert np.max(np.abs(jerk[48:52])) > 100.0                                # the stop is in the trace...
    assert x["max_abs_jerk_m_s3"] == pytest.approx(np.max(np.abs(jerk[10:49])), abs=1e-9)   # ...not in the shift
    assert x["max_abs_jerk_m_s3"] < 10.0
    assert x["max_abs_jerk_lp_m_s3"] < 10.0                                   # nor in its low-passed jerk
    assert x["min_accel_m_s2"] == pytest.approx(np.min(tr["accel_m_s2"][10:50]))


BRAKE_TO_REST = """name = "brake_to_rest"
duration_s = 9.0
lever = [[0.0, "D"]]
app_pct = [[0.0, 0.0], [0.5, 40.0], [5.0, 40.0], [5.1, 0.0], [7.5, 40.0]]
brake_pct = [[0.0, 0.0], [5.2, 0.0], [5.5, 60.0]]
"""


def test_both_feet_at_a_stop_do_not_stall_the_engine(run):
    """Braking at 60 % from 2nd with the pedal coming back: the power-on 2-1 locked C1 at 2443 N at
    2 km/h and dragged the engine to a stall. The engine pulled below the disengage speed at a
    crawl with the pedal pressed hands the start gear to engine-speed control (as a launch), and the
    launch's final approach waits for its shaft to turn 700 rpm: the car stands on the brake with
    the clutch slipping and the engine at the pedal's launch speed."""
    r, s = run("brake_to_rest", BRAKE_TO_REST)
    tr = r.trace
    t = tr["t_s"]
    after = t > 5.5
    assert not s["stalled"]
    assert np.min(tr["engine_rpm"][after]) > 700.0
    stood = (t > 8.0) & (np.abs(tr["v_kmh"]) < 0.05)
    assert stood.sum() > 50                                                   # held by the brake
    assert np.all(tr["shift_phase"][stood] == 5) and np.all(tr["locked_c1"][stood] == 0)
    assert np.all(tr["engine_rpm"][stood] > 1500.0)                           # at the launch speed


def test_both_feet_2_1_hands_over_before_the_oncoming_drags_the_engine_down(run):
    """The 2-1 of brake_to_rest (60 % brake, the pedal coming back at ~18 %) ends in a torque phase
    with shaft 1 falling below launch.close_min_shaft_rpm: locking 1st there would drag the engine
    under idle. The on-coming used to go on into an inertia phase, clamp C1 from 324 to 1124 N
    against the engine (918 -> 828 rpm), and the stall guard then let it go 1124 -> 70 N in 40 ms:
    57 m/s^3 low-passed at 4 km/h. The launch's engine-speed control takes 1st over as the shaft
    passes that speed."""
    r, s = run("brake_to_rest", BRAKE_TO_REST)
    (x,) = [x for x in s["shifts"] if (x["from_gear"], x["to_gear"]) == (2, 1)]
    tr = r.trace
    t = tr["t_s"]
    w = (t >= x["t_start_s"]) & (np.abs(tr["v_kmh"]) > 0.05)
    assert np.max(tr["force_c1_n"][w]) < 500.0
    assert np.min(tr["engine_rpm"][w]) > CAL.launch.disengage_engine_rpm
    assert x["max_abs_jerk_lp_m_s3"] < 35.0


def _creep_inputs(t_s, v_kmh, brake=False):
    from tcm.inputs import RAD_S_PER_RPM, TcmInputs
    return TcmInputs(t_s=t_s, omega_engine_rad_s=800 * RAD_S_PER_RPM, omega_in1_rad_s=300 * RAD_S_PER_RPM,
                     omega_out_rad_s=100.0, v_vehicle_m_s=v_kmh / 3.6, brake_pressed=brake, sync_p1=1,
                     engine_valid=True, shafts_valid=True, feedback_valid=True, vehicle_valid=True,
                     lever_valid=True, engine_running=True)


def test_creep_does_not_chatter_at_its_speed_limit():
    """A car rolling at creep.max_kmh (after a lift-off in a reverse launch it hovered at 7.9-8.0
    km/h): the creep force used to ramp up and drop to 0 every 60 ms. Once creeping it creeps on up
    to max_kmh + hysteresis_kmh; above that it ramps out at the creep ramp; the brake releases it
    at the release rate."""
    from tcm.controller import Phase, TcmController
    c = TcmController(CAL)
    c.s.phase, c.s.gear = Phase.STANDSTILL, 1
    target = CAL.creep.torque_nm / CAL.clutch.torque_per_force_slip_nm_n
    step = CAL.creep.ramp_n_s * 0.01
    forces = []
    for k in range(60):
        c.launch.step_standstill(_creep_inputs(0.01 * k, CAL.creep.max_kmh + (0.05 if k % 6 < 3 else -0.05)), 0.01)
        forces.append(c.cmd.force_n[0])
    assert np.all(np.diff(forces) >= 0.0) and forces[-1] == pytest.approx(target), np.round(forces)
    for k in range(3):                                     # faster than the hysteresis: ramps out
        c.launch.step_standstill(_creep_inputs(0.6 + 0.01 * k, CAL.creep.max_kmh + CAL.creep.hysteresis_kmh + 0.5), 0.01)
        assert c.cmd.force_n[0] == pytest.approx(target - (k + 1) * step)
    before = c.cmd.force_n[0]
    c.launch.step_standstill(_creep_inputs(0.7, 5.0, brake=True), 0.01)
    assert c.cmd.force_n[0] == pytest.approx(max(0.0, before - CAL.shift.release_rate_n_s * 0.01))   # braking: released


def test_reverse_lift_off_mid_launch_is_smooth(run):
    """The reverse scenario lifts the pedal while the reverse launch still slips (6.0-6.3 s), then
    rolls back at ~8 km/h. The lift used to clamp the clutch (+549 N in a cycle, 39.9 m/s^3); now
    it hands over to creep without a shock."""
    r, _ = run("reverse")
    tr = r.trace
    t = tr["t_s"]
    w = (t >= 5.9) & (t < 7.0)
    jerk = np.gradient(tr["accel_m_s2"], t[1] - t[0])
    assert np.max(np.abs(jerk[w])) < 15.0
    assert np.max(np.abs(np.diff(tr["force_c2_set_n"][w]))) <= 100.0


def test_hill_start_stops_rolling_back(run):
    """hill_launches: brake released on a 0.15 rad climb, 55 % pedal 0.2 s later. The launch floor's
    roll-back correction has an integral (launch.rollback_ki_nm_m): the floor keeps the torque the
    slope needs. Proportional alone, the car rolled back at ~0.95 km/h until the engine reached its
    launch speed, 23 cm in all."""
    r, _ = run("hill_launches")
    tr = r.trace
    t, v = tr["t_s"], tr["v_kmh"] / 3.6
    for k in range(10):                                    # every launch of the ten
        w = (t >= 1.0 + 12 * k) & (t < 4.0 + 12 * k)
        rolled_m = -np.sum(np.minimum(v[w], 0.0)) * (t[1] - t[0])
        assert rolled_m < 0.12 and np.min(v[w]) * 3.6 > -0.6, (k, rolled_m, np.min(v[w]) * 3.6)
        assert np.any(v[w] * 3.6 > 5.0)                    # and it pulls away


HILL40 = ('name = "hill40"\nduration_s = 9.0\ngrade_rad = [[0.0, 0.12]]\nlever = [[0.0, "D"]]\n'
          'brake_pct = [[0.0, 100.0], [1.0, 100.0], [1.2, 0.0]]\napp_pct = [[0.0, 0.0], [1.3, 0.0], [1.5, 40.0]]\n')


@pytest.mark.parametrize("name,text,max_jerk", [("hill40", HILL40, 15.0), ("case1", None, 25.0),
                                               ("reverse", None, 15.0)])
def test_the_launch_floor_does_not_wind_up_the_pi(run, name, text, max_jerk):
    """While the launch's torque floor (creep torque plus the roll-back hold) holds the clutch and
    the engine lags its speed reference, the PI's integral must not wind up: it went to -150 N m on
    a 12 % hill at 40 % pedal, the engine flared 300 rpm past eq. 4.1's target (2108 rpm against
    1800) and the clutch then took it in one go (33 -> 85 N m in 0.1 s: a lurch of 28 m/s^3). The
    engine now stays within 50 rpm of its target, and the whole launch's jerk fell: on the hill
    28.2 -> 11.7 m/s^3, in reverse 38.8 -> 5.2, in Case 1 60.0 -> 31.8 (its pull-away at 80 %
    pedal: the clutch now rises from 0.49 s as the engine comes up, where it used to hold at the
    floor to 0.67 s and then jump), and 17.5 since eq. 4.1's rise is held to what the engine can
    follow (the next test)."""
    from tcm import laws
    r, s = run(name, text)
    tr = r.trace
    for lc in s["launches"][:1]:                     # the first (reverse: the launch in R)
        i0 = int(round(lc["t_start_s"] / 0.01))
        i1 = i0 + int(round(lc["duration_s"] / 0.01))
        app = float(np.max(tr["app_pct"][i0:i1])) / 100.0
        target_rpm = laws.launch_target_speed_rad_s(app, CAL) / laws.RAD_S_PER_RPM
        peak = float(np.max(tr["engine_rpm"][i0:i1]))
        assert peak < target_rpm + 50.0, (lc, peak, target_rpm)
        assert lc["max_abs_jerk_m_s3"] < max_jerk, lc


def test_a_gentle_launch_does_not_chatter_where_the_floor_ends(run):
    """20 % pedal on the flat: the engine cannot follow eq. 4.1's reference (J_e x 160 rad/s^2 is
    more than its 21 N m), so the PI asks for less than the creep floor. The floor used to end in a
    step at launch.hold_kmh: the clutch chattered 0 <-> 212 N at 2 km/h (+-0.4 m/s^2 every 60 ms,
    25 m/s^3). It fades out now, and the command moves smoothly through."""
    text = 'name = "flat20"\nduration_s = 7.0\nlever = [[0.0, "D"]]\napp_pct = [[0.0, 0.0], [0.5, 20.0]]\n'
    r, s = run("flat20", text)
    tr = r.trace
    (lc,) = s["launches"]
    assert lc["duration_s"] is not None and lc["max_abs_jerk_m_s3"] < 10.0, lc
    w = (tr["v_kmh"] > 1.5) & (tr["v_kmh"] < 4.5) & (tr["shift_phase"] == 5)
    assert w.sum() > 50
    assert np.max(np.abs(np.diff(tr["force_c1_set_n"][w]))) < 40.0


def test_the_launch_reference_rises_no_faster_than_the_engine_can(run):
    """Eq. 4.1's engine-speed reference rises at launch.engine_accel_rad_s2, but no faster than the
    engine's torque less the clutch's floor allows (over J_e). Case 1's pedal comes in over 0.5 s
    and the engine's torque lags it: the reference ran ahead, the engine lagged 300 rpm behind it
    and the PI then closed the gap with the clutch in a rush (31.8 m/s^3 at the pull-away), the
    engine slipping at a higher speed meanwhile: 22.3 kJ of launch heat, now 18.5."""
    from tcm import laws
    ref = laws.launch_speed_reference(100.0, 200.0, 0.01, CAL)
    assert ref == pytest.approx(100.0 + CAL.launch.engine_accel_rad_s2 * 0.01)
    assert laws.launch_speed_reference(100.0, 200.0, 0.01, CAL, 40.0) == pytest.approx(100.4)
    assert laws.launch_speed_reference(200.0, 100.0, 0.01, CAL, 0.0) < 200.0        # falling: not held
    _, s = run("case1")
    lc = s["launches"][0]
    assert lc["friction_energy_j"] < 20000.0 and lc["max_abs_jerk_m_s3"] < 25.0, lc
    assert 2400.0 <= lc["engagement_force_n"] <= 2600.0                   # the thesis's 2500 N, as before


def test_the_launch_floor_fades_out_above_its_hold_speed():
    from tcm import laws
    hold, fade = CAL.launch.hold_kmh / 3.6, CAL.launch.hold_fade_kmh / 3.6
    full = laws.launch_min_torque_nm(0.5 * hold, False, CAL)
    assert full == CAL.launch.min_torque_nm
    assert laws.launch_min_torque_nm(hold, False, CAL) == pytest.approx(full)          # continuous at hold_kmh
    assert laws.launch_min_torque_nm(hold + 0.5 * fade, False, CAL) == pytest.approx(0.5 * full)
    assert laws.launch_min_torque_nm(hold + fade, False, CAL) == 0.0
    assert laws.launch_min_torque_nm(-(hold + 0.5 * fade), True, CAL) == pytest.approx(0.5 * full)   # in R


def test_the_roll_back_integral_grows_back_shrinks_forward_and_stops_at_its_cap():
    """laws.rollback_hold_step integrates the speed against the gear beyond the deadband (both
    ways, never below 0), and grows no further than the cap lets the floor use it (no wind-up);
    laws.launch_min_torque_nm lets it raise the floor only up to the cap, never below the
    proportional floor; laws.launch_torque_cap_nm is the engine's torque at lug_engine_rpm, more
    above it, less below."""
    from tcm import laws
    db = CAL.launch.rollback_deadband_kmh / 3.6
    ki = CAL.launch.rollback_ki_nm_m
    i = laws.rollback_hold_step(0.0, -(db + 0.1), False, 0.01, CAL)            # rolling back in D
    assert i == pytest.approx(ki * 0.1 * 0.01)
    assert laws.rollback_hold_step(0.0, db + 0.1, True, 0.01, CAL) == pytest.approx(i)   # in R: forward is back
    assert laws.rollback_hold_step(i, 0.5 * db, False, 0.01, CAL) == i           # inside the deadband: kept
    assert laws.rollback_hold_step(i, db + 1.0, False, 0.01, CAL) == 0.0         # moving off: shrinks, not below 0
    p_floor = CAL.launch.min_torque_nm + CAL.launch.rollback_gain_nm_s_m * 0.2
    assert laws.launch_min_torque_nm(-0.2, False, CAL, 30.0) == pytest.approx(p_floor + 30.0)
    assert laws.launch_min_torque_nm(-0.2, False, CAL, 30.0, torque_cap_nm=p_floor + 10.0) == pytest.approx(p_floor + 10.0)
    assert laws.launch_min_torque_nm(-0.2, False, CAL, 30.0, torque_cap_nm=0.0) == pytest.approx(p_floor)
    assert laws.launch_min_torque_nm(1.2, False, CAL, 30.0) == 0.0               # moving off (4.3 km/h): no floor
    # the integral's wind-up: it stops where the floor stops using it, and is not shrunk by the cap
    cap = p_floor + 5.0
    assert laws.rollback_hold_step(4.99, -0.2, False, 0.01, CAL, cap) == pytest.approx(5.0)
    assert laws.rollback_hold_step(5.0, -0.2, False, 0.01, CAL, cap) == 5.0
    assert laws.rollback_hold_step(9.0, -0.2, False, 0.01, CAL, cap) == 9.0
    assert laws.rollback_hold_step(9.0, -0.2, False, 0.01, CAL) > 9.0         # no cap: it grows
    # inside the speed deadband only until the car is rollback_deadband_m behind: then it grows
    slow = -0.5 * db
    behind = CAL.launch.rollback_deadband_m
    assert laws.rollback_hold_step(i, slow, False, 0.01, CAL, behind_m=0.5 * behind) == i
    assert laws.rollback_hold_step(i, slow, False, 0.01, CAL, behind_m=behind) == pytest.approx(i + ki * 0.5 * db * 0.01)
    assert laws.rollback_hold_step(i, -slow, False, 0.01, CAL, behind_m=behind) == i     # forward in it: kept
    lug = CAL.launch.lug_engine_rpm * laws.RAD_S_PER_RPM
    k = CAL.launch.lug_gain_nm_s_rad
    assert laws.launch_torque_cap_nm(lug, 40.0, CAL) == pytest.approx(40.0)
    assert laws.launch_torque_cap_nm(lug + 10.0, 40.0, CAL) == pytest.approx(40.0 + 10.0 * k)
    assert laws.launch_torque_cap_nm(lug - 10.0, 40.0, CAL) == pytest.approx(40.0 - 10.0 * k)


@pytest.mark.parametrize("slip_rpm, rate_rpm_s", [(250.0, -2100.0), (250.0, -270.0), (240.0, 0.0),
                                                   (250.0, -3000.0), (120.0, -500.0)])
def test_the_final_approach_path_starts_where_the_slip_is_and_ends_at_rest_past_zero(slip_rpm, rate_rpm_s):
    """laws.final_approach_reference over the duration laws.final_approach_duration_s picks: the
    slip and its rate at the start (the engine's acceleration reference continuous), the near
    slip falling at the end rate at the end; monotonic in between, its rate the derivative of its
    slip; then on at the end rate to close_past_rpm below zero, and held there."""
    from tcm import laws
    rpm = laws.RAD_S_PER_RPM
    s0, v0 = slip_rpm * rpm, rate_rpm_s * rpm
    big_t = laws.final_approach_duration_s(s0, v0, CAL)
    assert CAL.launch.close_time_min_s <= big_t <= CAL.launch.close_time_s
    assert laws.final_approach_reference(0.0, s0, v0, big_t, CAL) == pytest.approx((s0, v0))
    end_rate = -CAL.launch.close_end_rate_rpm_s * rpm
    near = CAL.launch.close_near_rpm * rpm
    assert laws.final_approach_reference(big_t - 1e-9, s0, v0, big_t, CAL) == pytest.approx((near, end_rate), abs=1e-5)
    t = np.linspace(0.0, big_t, 401)
    path = np.array([laws.final_approach_reference(x, s0, v0, big_t, CAL) for x in t])
    assert np.all(np.diff(path[:, 0]) <= 1e-9)                                  # never back up
    assert np.all(path[:, 1] <= 1e-9)
    np.testing.assert_allclose(np.gradient(path[:, 0], t), path[:, 1], atol=0.02 * max(abs(v0), 30.0))
    past = -CAL.launch.close_past_rpm * rpm
    t_past = big_t + (past - near) / end_rate
    assert laws.final_approach_reference(big_t + 0.5 * (t_past - big_t), s0, v0, big_t, CAL)[1] == pytest.approx(end_rate)
    assert laws.final_approach_reference(t_past + 0.1, s0, v0, big_t, CAL) == (past, 0.0)


def test_the_launch_speed_reference_eases_into_its_target():
    """eq. 4.1's reference rises at engine_accel_rad_s2 and eases into the target over
    target_approach_s: its acceleration falls to zero over cycles, never in one step (a reference
    stopping dead stepped the feed-forward J_e dw/dt by 32 N m at full pedal), and it reaches the
    target, never beyond."""
    from tcm import laws
    dt = 0.01
    target = laws.launch_target_speed_rad_s(1.0, CAL)
    w, accel = 1000.0 * laws.RAD_S_PER_RPM, []
    for _ in range(400):
        w_new = laws.launch_speed_reference(w, target, dt, CAL)
        accel.append((w_new - w) / dt)
        w = w_new
    a = CAL.launch.engine_accel_rad_s2
    assert max(accel) == pytest.approx(a)
    assert w <= target and w == pytest.approx(target, abs=0.05)
    assert np.max(-np.diff(accel)) < 0.15 * a, np.round(accel, 1)
    assert laws.launch_speed_reference(target + 10.0, target, dt, CAL) < target + 10.0   # and down to it


@pytest.mark.parametrize("slip_rpm", [10.0, 0.5, -15.0])
def test_a_final_approach_that_begins_nearly_locked_only_goes_down(slip_rpm):
    """A launch from a creep with the clutch already (nearly) locked begins its final approach
    at once, below close_near_rpm: the path is then the tail alone, from the slip down at the
    end rate, never up (a quintic up to close_near_rpm would speed the engine away from the
    shaft), and held at close_past_rpm below zero or the start's slip, whichever is lower."""
    from tcm import laws
    rpm = laws.RAD_S_PER_RPM
    s0 = slip_rpm * rpm
    big_t = laws.final_approach_duration_s(s0, -50.0, CAL)
    assert big_t == 0.0
    path = [laws.final_approach_reference(x, s0, -50.0, big_t, CAL)[0] for x in np.arange(0.0, 0.5, 0.01)]
    assert path[0] == pytest.approx(s0)
    assert np.all(np.diff(path) <= 0.0)
    assert path[-1] == pytest.approx(min(-CAL.launch.close_past_rpm * rpm, s0))


@pytest.mark.parametrize("rate_rad_s2", [300.0, 456.7, 871.9])
@pytest.mark.parametrize("offset", [0.1, 0.5, 0.9])
def test_the_inertia_phase_slip_path_does_not_stall_where_its_ease_begins(rate_rad_s2, offset):
    """laws.slip_reference_step ramps the slip down at ``rate`` and eases it below ease_slip_rpm.
    The step in which the ramp reaches the ease point falls between the ramp's rate and the
    ease's: it used to stop at the ease point, the rest of the cycle lost, so the engine's
    deceleration reference (and the on-coming clutch's command) dipped for one cycle (Case 1's
    1-2: -641, -530, -751 rad/s^2; commands 2408 -> 1998 -> 2742 N in a hill launch's 1-2)."""
    from tcm import laws
    dt = 0.01
    ease = CAL.shift.ease_slip_rpm * laws.RAD_S_PER_RPM
    slip = ease + (4.0 + offset) * rate_rad_s2 * dt         # the crossing falls inside step 5
    rates = []
    for _ in range(8):
        slip, d = laws.slip_reference_step(slip, rate_rad_s2, dt, CAL)
        rates.append(-d)
    ramp, crossing, eased = rates[3], rates[4], rates[5]
    assert ramp == pytest.approx(rate_rad_s2)
    ease_rate = (ease + 20.0 * laws.RAD_S_PER_RPM) / CAL.shift.ease_time_s   # the ease's own start
    lo, hi = min(ramp, eased), max(ramp, ease_rate)
    assert lo - 1e-6 <= crossing <= hi + 1e-6, np.round(rates, 1)


@pytest.mark.parametrize("lever, pedal_pct", [("N", 80.0), ("P", 100.0)])
def test_a_free_engine_in_p_or_n_is_held_below_the_neutral_limit(lever, pedal_pct):
    """The pedal pressed in P or N took the engine to its fuel cut (6700 rpm, 6936 with the
    limiter's overshoot). The TCM now asks for a torque limit that holds it at
    driver.neutral_engine_speed_max_rpm, and lets go as the pedal lifts."""
    from hil.testing import Rig, ScenarioBuilder
    d = Rig().run(ScenarioBuilder("free_rev", duration_s=6.0).lever(0.0, lever).pedal(1.0, pedal_pct).pedal(4.0, 0.0))
    rpm, t = d.trace["engine_rpm"], d.t
    w_max = CAL.driver.neutral_engine_speed_max_rpm
    assert w_max - 100.0 < rpm.max() < w_max + 100.0, rpm.max()
    mode = d.signal("TorqueRequestMode")
    assert np.all(mode[(t > 2.0) & (t < 4.0)] == 1)                 # LIMIT while the pedal holds it there
    assert np.all(mode[t > 4.2] == 0) and rpm[-1] < 0.6 * w_max     # none once the pedal is up


def test_a_lever_lost_at_rest_then_full_pedal_is_n_without_a_free_rev():
    """GSM_Lever lost at rest in D, the pedal at 80 % after it: the last lever for
    driver.lever_hold_s, then N (both clutches open, the car stays put), and the engine, free,
    held below the neutral limit, not at its fuel cut."""
    from hil.testing import Rig, ScenarioBuilder
    d = Rig().run(ScenarioBuilder("lever_lost", duration_s=6.0).lever(0.0, "D").brake(0.0, 30.0)
                  .fault("GSM_Lever", "drop", 1.0, 7.0).brake(2.0, 0.0).pedal(2.0, 80.0))
    t, rpm = d.t, d.trace["engine_rpm"]
    assert np.all(d.trace["gear"][t > 1.0 + CAL.driver.lever_hold_s + 0.1] == 0)
    assert np.all(np.abs(d.trace["v_kmh"]) < 0.5)
    assert rpm[t > 3.0].max() < CAL.driver.neutral_engine_speed_max_rpm + 100.0
    assert rpm.max() < 6700.0
    assert rpm[t > 3.0].min() > CAL.driver.neutral_engine_speed_max_rpm - 300.0   # the pedal is on


def test_a_lever_lost_in_1st_at_full_pedal_pulls_on():
    """GSM_Lever lost for 2 s in 1st at 80 % pedal: the car pulls on and shifts up on the lost
    lever's D (it used to go to N after driver.lever_hold_s, the engine free at the neutral limit)."""
    from hil.testing import Rig, ScenarioBuilder
    d = Rig().run(ScenarioBuilder("lever_lost_1st", duration_s=8.0).lever(0.0, "D").pedal(0.5, 80.0)
                  .fault("GSM_Lever", "drop", 4.3, 6.3))
    t, tr = d.t, d.trace
    lost = (t > 4.3) & (t < 6.3)
    assert np.all(tr["gear"][lost] > 0) and tr["gear"][lost].max() >= 2
    assert tr["v_kmh"][t < 6.3][-1] > tr["v_kmh"][t > 4.3][0] + 10.0
    assert tr["engine_rpm"].max() < 6700.0
