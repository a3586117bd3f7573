"""Speed-signal plausibility (tcm.plausibility): a wrong value inside a perfect frame.

Closed loops through the bus with stuck_at / freeze_value faults: the TCM detects the bad sensor
within its debounce time (plus one status frame), shows it on TCM_Status, reacts (substitute or
limp-home) and never over-revs the engine; healthy drives raise no flag. Unit tests of the blame
rule, the debounce and the guards.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.enums import TorqueRequestMode
from hil.testing.summary import run_summary
from hil.rig.runner import run_lockstep
from hil.testing.metrics import SYNCHRONIZING
from hil.rig.scenario import load_scenario, parse_scenario
from tcm import plausibility as P
from tcm import substitutes as S
from tcm.calibration import load_calibration
from tcm.controller import TcmController
from tcm.inputs import TcmInputs

P_NONE = TorqueRequestMode.NONE

CAL = load_calibration()
RAD = 2.0 * math.pi / 60.0
FUEL_CUT_RPM = 6800.0            # the engine's red line (fuel cut from 6700 rpm)
STATUS_S = 0.02                  # the TCM's decision reaches the trace with its next status frame
DRIVE = """duration_s = 16.0
app_pct = [[0.0, 0.0], [0.5, {app}]]
lever = [[0.0, "D"]]
"""
FLAGS = ("fault_engine", "fault_shafts", "fault_vehicle", "limp_home")


def fault(message, signal, start_s, kind="stuck_at", value=None, end_s=None):
    lines = ["[[faults]]", f'message = "{message}"', f'kind = "{kind}"', f'signal = "{signal}"', f"start_s = {start_s}"]
    if value is not None:
        lines.append(f"value = {value}")
    if end_s is not None:
        lines.append(f"end_s = {end_s}")
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def run():
    cache = {}

    def get(faults="", app=80.0):
        key = (faults, app)
        if key not in cache:
            r = run_lockstep(parse_scenario(DRIVE.format(app=app) + faults, "plausibility"))
            cache[key] = (r, run_summary(r, None))
        return cache[key]
    return get


def first(tr, col, t0=0.0):
    t = tr["t_s"]
    idx = np.flatnonzero((tr[col] == 1) & (t >= t0 - 1e-9))
    return float(t[idx[0]]) if idx.size else None


def window(tr, col, t0, t1):
    t = tr["t_s"]
    return tr[col][(t >= t0 - 1e-9) & (t < t1 - 1e-9)]


def pairs(summary, after_s=0.0):
    return [(s["from_gear"], s["to_gear"]) for s in summary["shifts"] if s["t_start_s"] >= after_s]


# ---- engine speed --------------------------------------------------------------------------------

def test_stuck_engine_speed_is_caught_by_the_locked_input_shaft_and_limps_home_below_the_red_line(run):
    """The colleague's case: ECM engine speed stuck at 2000 rpm at 6 s in 2nd (80 % pedal). Before,
    the TCM took the 3000 rpm "slip" for a slipping clutch, re-engaged it under engine-speed control
    and held 2nd at the fuel cut with C2 slipping, no flag. Now: engine vs the locked input shaft
    fails, the input shaft agrees with the output shaft: the engine speed is blamed within
    debounce_engine_s; limp-home on TCM_Status, 2nd held with the clutch locked, the engine kept at
    limp.engine_speed_max_rpm by the torque limit (the engine speed in use: the locked input shaft)."""
    r, s = run(fault("ECM_EngineData", "EngineSpeed", 6.0, value=2000.0))
    tr = r.trace
    t_det = first(tr, "fault_engine", 6.0)
    assert t_det is not None and t_det - 6.0 <= CAL.plausibility.debounce_engine_s + STATUS_S
    assert first(tr, "limp_home", 6.0) == t_det
    after = t_det + 0.01
    assert np.all(window(tr, "drive_mode", after, 16.0) == 6)                 # LimpHome
    assert np.all(window(tr, "gear", after, 16.0) == 2)                       # holds its gear
    assert np.all(window(tr, "locked_c2", after, 16.0) == 1)                  # clutch locked, not slipping
    assert float(np.max(tr["engine_rpm"])) < FUEL_CUT_RPM
    # above the limp limit at detection: the torque limit ramps in (no shuffle), the engine rises a
    # little more meanwhile, then coasts down to the limit
    rpm_det = float(window(tr, "engine_rpm", t_det, t_det + 0.01)[0])
    assert float(np.max(window(tr, "engine_rpm", t_det, 16.0))) <= rpm_det + 200.0
    assert float(np.max(window(tr, "engine_rpm", 14.0, 16.0))) <= CAL.limp.engine_speed_max_rpm + 50.0
    assert not r.plant.powertrain.stalled
    (f,) = s["faults"]
    assert f["fault_class"] == "value" and f["expected_reaction"] == "limp_home" and f["as_expected"]


def test_frozen_engine_speed_is_caught_once_the_engine_moves_away(run):
    """freeze_value holds the right value at first: the check fails once the real speed has left
    it by the tolerance (250 rpm or 5 %); at 80 % in 1st that takes ~0.15 s, so flagged within
    0.35 s here."""
    r, s = run(fault("ECM_EngineData", "EngineSpeed", 3.0, kind="freeze_value"))
    tr = r.trace
    t_det = first(tr, "fault_engine", 3.0)
    assert t_det is not None and t_det - 3.0 <= 0.35
    assert first(tr, "limp_home", 3.0) == t_det
    assert float(np.max(tr["engine_rpm"])) < FUEL_CUT_RPM
    assert s["faults"][0]["as_expected"]


def test_engine_speed_frozen_in_an_upshift_is_caught_by_the_torque_balance():
    """EngineSpeed frozen 2 s from 4.38 s, just after the 1-2 at 80 % pedal began: no clutch is
    locked in the shift, so no speed check can see it; the torque balance does (engine_moves: the
    off-going, released below the engine's torque, cannot hold it, so the engine must run away).
    Back in 1st the engine would over-rev, so limp-home holds 2nd (1st held at 6500 rpm sat 1.7 s
    in the fuel cut). Before: no flag; the shift's slip control clamped C2 to its limit on a speed
    that did not move (123 m/s^3 low-passed), the shift hung in its torque phase 1.8 s with the
    driveline shuffling, and shaft 1, still in 1st, ran to 8300 rpm."""
    text = 'duration_s = 10.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 80.0]]\nlever = [[0.0, "D"]]\n'
    r = run_lockstep(parse_scenario(text + fault("ECM_EngineData", "EngineSpeed", 4.38, kind="freeze_value",
                                                 end_s=6.38), "frozen-1-2"))
    s = run_summary(r, None)
    tr = r.trace
    t_det = first(tr, "fault_engine", 4.38)
    assert t_det is not None and t_det - 4.38 <= 0.5
    assert first(tr, "limp_home", 4.38) == t_det
    assert np.all(window(tr, "gear", t_det + 0.01, 6.38) == 2)               # the on-coming holds 2nd
    up = s["shifts"][0]
    assert (up["from_gear"], up["to_gear"]) == (1, 2) and up["duration_s"] is not None and up["duration_s"] < 1.3, up
    assert up["max_abs_jerk_lp_m_s3"] < 60.0 and not up["negative_offgoing_torque"], up
    assert float(np.max(window(tr, "input1_rpm", 4.3, 8.0))) < 7000.0
    assert float(np.max(tr["engine_rpm"])) < 6700.0                         # never in the fuel cut
    assert s["faults"][0]["as_expected"]


COAST_AND_RELAUNCH = ('duration_s = 34.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 70.0], [14.0, 70.0], [14.3, 0.0], '
                      '[27.0, 0.0], [27.0, 40.0]]\nbrake_pct = [[0.0, 0.0], [14.5, 0.0], [14.8, 25.0], [26.0, 25.0], '
                      '[26.2, 0.0]]\nlever = [[0.0, "D"]]\n')


def test_an_engine_speed_frozen_in_an_inertia_phase_is_brought_down_open_loop():
    """The relaunch's 1-2 at 40 % pedal (from 31.01 s), EngineSpeed frozen 2 s from 31.06: caught
    by engine_moves in the inertia phase, limp-home holds 2nd, and the on-coming takes the engine
    the rest of the way along the slip reference it had, open loop (limp_hold_s). Before, DRIVE
    ramped it straight to the limp clamp: 230 N m yanked the engine 900 rpm down onto its shaft,
    79 m/s^3 low-passed; and engine_moves' blame waited out debounce_engine_s (0.1 s) on top of
    the frozen move, so the freeze was confirmed 0.32 s in, in the shift's last part."""
    r = run_lockstep(parse_scenario(COAST_AND_RELAUNCH + fault("ECM_EngineData", "EngineSpeed", 31.06,
                                                               kind="freeze_value", end_s=33.06), "frozen-relaunch-1-2"))
    s = run_summary(r, None)
    tr = r.trace
    t_det = first(tr, "fault_engine", 31.06)
    assert t_det is not None and t_det - 31.06 <= 0.27, t_det
    assert first(tr, "limp_home", 31.06) == t_det
    assert np.all(window(tr, "gear", t_det + 0.01, 33.06) == 2)
    up = next(x for x in s["shifts"] if x["t_start_s"] > 30.0)
    assert (up["from_gear"], up["to_gear"]) == (1, 2) and up["duration_s"] is not None and up["duration_s"] < 0.8, up
    assert up["max_abs_jerk_lp_m_s3"] < 40.0 and not up["negative_offgoing_torque"], up
    # the on-coming's command follows the reference, not a ramp to the 3500 N clamp, while it
    # slips (before: 3322 N at the lock), and locks on the engine's torque
    locked = np.flatnonzero((tr["t_s"] > t_det) & (tr["locked_c2"] == 1))
    cmd = window(tr, "force_c2_set_n", t_det - 0.01, float(tr["t_s"][locked[0]]))
    assert np.max(cmd) < 2500.0 and cmd[-1] < 2000.0, np.round(cmd)


def test_engine_moves_confirms_its_blame_faster_than_a_speed_check():
    """The frozen move engine_moves accumulates (frozen_engine_move_rpm) is its debounce already:
    its blame is confirmed debounce_frozen_engine_s after the check first fails, not after the
    debounce_engine_s a speed check's blame waits (with it, 0.1 s more: the relaunch's 1-2 above
    had reached its end)."""
    p = CAL.plausibility
    assert p.debounce_frozen_engine_s < p.debounce_engine_s

    def confirmed_after(inputs):
        st = P.PlausibilityState()
        for k in range(60):
            P.monitor_step(st, inputs(k), None, 0.01, CAL)
            if st.failed("engine"):
                return k
        return None

    frozen = dict(engine_valid=True, engine_running=True, feedback_valid=True, shafts_valid=True,
                  omega_engine_rad_s=600.0, omega_in2_rad_s=400.0, torque_engine_nm=60.0, force_c2_n=4000.0)
    a = abs(60.0 - 4000.0 * CAL.clutch.torque_per_force_slip_nm_n) / CAL.model.engine_inertia_kgm2
    n_move = math.ceil(p.frozen_engine_move_rpm * RAD / (a * 0.01) - 1e-9)      # samples to the failing check
    k = confirmed_after(lambda k: TcmInputs(t_s=k * 0.01, engine_rx_s=k * 0.01, **frozen))
    assert k == n_move + round(p.debounce_frozen_engine_s / 0.01) - 1, (k, n_move)


def test_an_engine_speed_failed_on_the_way_to_rest_heals_at_idle():
    """EngineSpeed frozen 0.3 s in the 3-2 of a braked coast-down: blamed by engine_moves, limp-home.
    No clutch locks again before the car stops, so engine_vs_input cannot heal it; idling with both
    clutches open in its idle band (engine_idle) does, after heal_s, and the next launch is the
    usual one. (Without engine_idle the car never drove off again: no launch without a plausible
    engine speed.)"""
    text = ('duration_s = 34.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 70.0], [14.0, 70.0], [14.3, 0.0], '
            '[27.0, 0.0], [27.0, 40.0]]\nbrake_pct = [[0.0, 0.0], [14.5, 0.0], [14.8, 25.0], [26.0, 25.0], '
            '[26.2, 0.0]]\nlever = [[0.0, "D"]]\n')
    r = run_lockstep(parse_scenario(text + fault("ECM_EngineData", "EngineSpeed", 21.51, kind="freeze_value",
                                                 end_s=21.81), "frozen-braked-3-2"))
    tr = r.trace
    t_det = first(tr, "fault_engine", 21.51)
    assert t_det is not None and t_det < 22.0
    assert np.all(window(tr, "fault_engine", 26.0, 34.0) == 0)               # healed at rest
    assert np.all(window(tr, "limp_home", 27.0, 34.0) == 0)
    assert tr["v_kmh"][-1] > 25.0 and not r.plant.powertrain.stalled


def test_engine_moves_fails_a_value_frozen_against_the_clutch_torque():
    """The rule: with the clutch carrying force and slipping, J_e a = T_e - F k ratio; a value that
    stays bit-identical over new samples accumulates how far the engine should have moved, and
    fails once that passes frozen_engine_move_rpm. A changed value starts again; no new sample
    (the same frame) adds nothing; a clutch at its shaft's speed may be locked (no prediction)."""
    st = P.PlausibilityState()
    base = dict(engine_valid=True, engine_running=True, feedback_valid=True, shafts_valid=True,
                omega_engine_rad_s=600.0, omega_in2_rad_s=400.0, torque_engine_nm=60.0, force_c2_n=4000.0)
    # (60 - 4000 x 0.066) / 0.2 = -1020 rad/s^2: 300 rpm (31.4 rad/s) in ~31 ms of frozen samples
    a = abs(60.0 - 4000.0 * CAL.clutch.torque_per_force_slip_nm_n) / CAL.model.engine_inertia_kgm2
    limit = CAL.plausibility.frozen_engine_move_rpm * RAD
    results = []
    for k in range(8):
        results.append(P.engine_moves_check(st, TcmInputs(t_s=k * 0.01, engine_rx_s=k * 0.01, **base), (1.0, 1.0), CAL))
    n_fail = next(k for k, c in enumerate(results) if c is not None)
    assert n_fail == math.ceil(limit / (a * 0.01) - 1e-9)
    assert results[n_fail] == P.Check("engine_moves", frozenset({"engine"}), False)
    # the same frame again: nothing new; a new value: starts again
    st2 = P.PlausibilityState()
    for k in range(3):
        P.engine_moves_check(st2, TcmInputs(t_s=k * 0.01, engine_rx_s=0.0, **base), (1.0, 1.0), CAL)
    assert st2.engine_frozen_move_rad_s == 0.0
    P.engine_moves_check(st2, TcmInputs(t_s=0.03, engine_rx_s=0.01, **base), (1.0, 1.0), CAL)
    assert st2.engine_frozen_move_rad_s == pytest.approx(a * 0.01)
    moved = {**base, "omega_engine_rad_s": 590.0}
    P.engine_moves_check(st2, TcmInputs(t_s=0.04, engine_rx_s=0.02, **moved), (1.0, 1.0), CAL)
    assert st2.engine_frozen_move_rad_s == 0.0
    # at the shaft's speed the clutch may be locked: nothing predicted, however long it stays
    st3 = P.PlausibilityState()
    locked = {**base, "omega_in2_rad_s": 600.0}
    for k in range(20):
        assert P.engine_moves_check(st3, TcmInputs(t_s=k * 0.01, engine_rx_s=k * 0.01, **locked), (1.0, 1.0), CAL) is None
    # at its shaft's speed but clamped too lightly for the engine's torque (static capacity
    # 500 x 0.078 = 39 N m < 150): it slips, the engine's way (a downshift's flare, a release)
    st5 = P.PlausibilityState()
    weak = {**base, "omega_in2_rad_s": 600.0, "force_c2_n": 500.0, "torque_engine_nm": 150.0}
    for k in range(10):
        P.engine_moves_check(st5, TcmInputs(t_s=k * 0.01, engine_rx_s=k * 0.01, **weak), (1.0, 1.0), CAL)
    a_weak = (150.0 - 500.0 * CAL.clutch.torque_per_force_slip_nm_n) / CAL.model.engine_inertia_kgm2
    assert st5.engine_frozen_move_rad_s == pytest.approx(9 * 0.01 * a_weak)
    # a stopped engine reads 0 against its friction: not a frozen sensor
    st4 = P.PlausibilityState()
    stopped = {**base, "engine_running": False, "omega_engine_rad_s": 0.0, "force_c2_n": 0.0, "torque_engine_nm": -20.0}
    for k in range(50):
        assert P.engine_moves_check(st4, TcmInputs(t_s=k * 0.01, engine_rx_s=k * 0.01, **stopped), (1.0, 1.0), CAL) is None
    # a residual within the model's error (frozen_engine_min_accel_rad_s2) moves nothing however
    # long it lasts: a launch held at the idle governor's speed on a climb
    st6 = P.PlausibilityState()
    a_min = CAL.plausibility.frozen_engine_min_accel_rad_s2
    f_small = (60.0 - 0.5 * a_min * CAL.model.engine_inertia_kgm2) / CAL.clutch.torque_per_force_slip_nm_n
    held = {**base, "force_c2_n": f_small}
    for k in range(3000):
        assert P.engine_moves_check(st6, TcmInputs(t_s=k * 0.01, engine_rx_s=k * 0.01, **held), (1.0, 1.0), CAL) is None
    assert st6.engine_frozen_move_rad_s == 0.0


def test_a_launch_held_on_a_climb_at_a_light_pedal_is_no_frozen_engine():
    """20 % pedal on an 8 % climb is too little to climb it: the launch holds the car, the
    engine at the idle governor's 800 rpm (its speed bit-identical frame after frame) for 40 s. The
    clutch model's residual there (~1.6 rad/s^2) summed to frozen_engine_move_rpm in 22 s, the
    engine was blamed, limp-home opened the clutch, and the car rolled back down the hill (N, its
    D refused rolling back): -79 km/h after 60 s. Now nothing is flagged and the car stays put."""
    sc = parse_scenario('name = "held_climb"\nduration_s = 40.0\napp_pct = [[0.0, 0.0], [0.5, 20.0]]\n'
                        'grade_rad = [[0.0, 0.0798]]\nlever = [[0.0, "D"]]\n')
    r = run_lockstep(sc)
    for col in FLAGS:
        assert not np.any(r.trace[col] == 1), col
    assert r.trace["v_kmh"].min() > -1.0
    assert np.all(r.trace["gear"][r.trace["t_s"] > 1.0] == 1)


def test_engine_idle_passes_only_idling_with_both_clutches_open():
    idle = TcmInputs(t_s=0.0, shafts_valid=True, feedback_valid=True, engine_valid=True, idle_active=True,
                     omega_engine_rad_s=800.0 * RAD)
    names = lambda inp: [c for c in P.speed_checks(inp, None, CAL) if c.name == "engine_idle"]  # noqa: E731
    assert names(idle) == [P.Check("engine_idle", frozenset({"engine"}), True)]
    assert names(idle._replace(omega_engine_rad_s=1300.0 * RAD)) == []      # out of the band: proves nothing
    assert names(idle._replace(idle_active=False)) == []
    assert names(idle._replace(force_c1_n=300.0)) == []                     # a clutch pressed: a load on it


# ---- input and output shafts ---------------------------------------------------------------------

def test_input_shaft_stuck_at_zero_is_substituted_and_the_drive_goes_on(run):
    """InputShaft2Speed stuck at 0 from 6 s, in 2nd. Before: the TCM saw a 5000 rpm slip, held 2nd
    at the red line, and preselected 1st on P1 (its over-speed guard computed from the dead sensor),
    spinning P1 to ~11000 rpm. Now: flagged within debounce_shaft_s, no limp-home (output shaft x
    ratio of the gear engaged on P2 is an exact substitute), the shifts of the healthy drive."""
    clean_r, clean = run()
    r, s = run(fault("HIL_ShaftSpeeds", "InputShaft2Speed", 6.0, value=0.0))
    tr = r.trace
    t_det = first(tr, "fault_shafts", 6.0)
    assert t_det is not None and t_det - 6.0 <= CAL.plausibility.debounce_shaft_s + STATUS_S
    assert not np.any(tr["limp_home"] == 1) and not np.any(tr["fault_engine"] == 1)
    assert np.all(window(tr, "fault_shafts", t_det, 16.0) == 1)
    assert pairs(s) == pairs(clean) == [(1, 2), (2, 3), (3, 4)]
    assert [x["t_start_s"] for x in s["shifts"]] == pytest.approx([x["t_start_s"] for x in clean["shifts"]], abs=0.05)
    assert float(np.max(tr["engine_rpm"])) < FUEL_CUT_RPM
    for col in ("input1_rpm", "input2_rpm"):                  # no shaft faster than in the healthy drive
        assert float(np.max(tr[col])) <= float(np.max(clean_r.trace[col])) + 50.0
    assert s["faults"][0]["reaction"] == "shaft_speed_substituted" and s["faults"][0]["as_expected"]


def test_a_healed_input_shaft_is_trusted_again_after_heal_s(run):
    """Healed heal_s after the sensor agrees again. A shaft whose synchronizer is changing gear
    has no ratio to check it against, so the healing counts from the end of such a change (here
    P2's 2 -> 4 preselection in 3rd, begun as the fault ends: 0.46 s at the gentle fork force)."""
    r, _ = run(fault("HIL_ShaftSpeeds", "InputShaft2Speed", 6.0, value=0.0, end_s=8.0))
    tr = r.trace
    heal = CAL.plausibility.heal_s
    t = tr["t_s"]
    syncing = (tr["sync_p2"] == SYNCHRONIZING) & (t >= 8.0 - 1e-9)
    checkable = 8.0
    if syncing.any():
        run_start = int(np.flatnonzero(syncing)[0])
        ends = np.flatnonzero(tr["sync_p2"][run_start:] != SYNCHRONIZING)
        checkable = max(checkable, float(t[run_start + int(ends[0])]))
    assert checkable < 9.0, checkable
    assert np.all(window(tr, "fault_shafts", 6.2, 8.0 + heal - 0.1) == 1)
    assert np.all(window(tr, "fault_shafts", checkable + heal + 0.2, 16.0) == 0), checkable


def test_output_shaft_stuck_at_zero_is_blamed_by_both_input_shafts_and_abs(run):
    clean_r, clean = run()
    r, s = run(fault("HIL_ShaftSpeeds", "OutputShaftSpeed", 6.0, value=0.0))
    tr = r.trace
    t_det = first(tr, "fault_shafts", 6.0)
    assert t_det is not None and t_det - 6.0 <= CAL.plausibility.debounce_shaft_s + STATUS_S
    assert not np.any(tr["fault_vehicle"] == 1) and not np.any(tr["limp_home"] == 1)
    assert pairs(s) == pairs(clean)
    assert float(np.max(tr["engine_rpm"])) < FUEL_CUT_RPM


def test_an_output_speed_frozen_in_a_braked_downshift_is_blamed_not_the_input_shafts():
    """OutputShaftSpeed frozen 2 s from the 4-3 of a braked coast-down. The ABS check (8 %, 6 km/h)
    still passed the frozen output while the shaft checks (3 %, 100 rpm) failed on it, and cleared
    it: input1 was blamed, then input2, two shaft sensors failed meant limp-home, whose 2nd held the
    car to rest and into the next launch (6 s of slip, +19 kJ, no 1-2). The output is blamed once
    both shaft checks fail on it, and the relaunch is the usual one from 1st."""
    text = ('duration_s = 34.0\napp_pct = [[0.0, 0.0], [0.5, 0.0], [0.5, 70.0], [14.0, 70.0], [14.3, 0.0], '
            '[27.0, 0.0], [27.0, 40.0]]\nbrake_pct = [[0.0, 0.0], [14.5, 0.0], [14.8, 25.0], [26.0, 25.0], '
            '[26.2, 0.0]]\nlever = [[0.0, "D"]]\n')
    failed = []
    orig = P.monitor_step

    def watch(st, *args, **kw):
        checks = orig(st, *args, **kw)
        failed.append(st.failed_set())
        return checks
    P.monitor_step = watch
    try:
        r = run_lockstep(parse_scenario(text + fault("HIL_ShaftSpeeds", "OutputShaftSpeed", 20.76, kind="freeze_value",
                                                     end_s=22.76), "frozen-output-braked-4-3"))
    finally:
        P.monitor_step = orig
    seen = frozenset().union(*failed)
    assert seen == {"output"}, seen
    tr = r.trace
    assert first(tr, "fault_shafts", 20.76) is not None
    assert not np.any(tr["limp_home"] == 1)
    s = run_summary(r, None)
    assert (1, 2) in pairs(s, after_s=27.0)
    launch_heat = tr["friction_energy_c1_j"][-1] + tr["friction_energy_c2_j"][-1] - (
        tr["friction_energy_c1_j"] + tr["friction_energy_c2_j"])[np.searchsorted(tr["t_s"], 27.0)]
    assert launch_heat < 15e3              # 12.4 kJ, as without the fault (limp's 2nd: 32 kJ to 33.8 s, no 1-2)


# ---- vehicle speed -------------------------------------------------------------------------------

def test_abs_speed_stuck_at_zero_at_65_kmh_no_downshift_no_overrev(run):
    """The colleague's case: ABS VehicleSpeed stuck at 0 at 66 km/h in 2nd. Before: 2-1 at once and
    the engine dragged to ~8500-10000 rpm. Now: no downshift while the speeds disagree, flagged within
    debounce_vehicle_s, the output-shaft speed used instead, the upshifts of the healthy drive."""
    _, clean = run()
    r, s = run(fault("ABS_VehicleData", "VehicleSpeed", 6.0, value=0.0))
    tr = r.trace
    assert 60.0 < float(window(tr, "v_kmh", 6.0, 6.01)[0]) < 70.0
    t_det = first(tr, "fault_vehicle", 6.0)
    assert t_det is not None and t_det - 6.0 <= CAL.plausibility.debounce_vehicle_s + STATUS_S
    assert not any(b < a for a, b in pairs(s, 6.0))
    assert pairs(s) == pairs(clean)
    assert float(np.max(tr["engine_rpm"])) < FUEL_CUT_RPM
    assert not np.any(tr["limp_home"] == 1)
    f = s["faults"][0]
    assert f["reaction"] == "vehicle_speed_from_output_shaft" and f["as_expected"]


def test_abs_speed_stuck_at_zero_where_first_would_not_overrev_still_no_downshift(run):
    """At 40 % pedal (2nd, 45 km/h) a 2-1 would stay below the over-rev limit, so the guard alone
    would let it happen and the TCM would shift back up after detection: shift decisions wait while
    a speed check is failing and not yet resolved."""
    r, s = run(fault("ABS_VehicleData", "VehicleSpeed", 6.0, value=0.0), app=40.0)
    assert int(window(r.trace, "gear", 6.0, 6.01)[0]) == 2
    assert not any(b < a for a, b in pairs(s, 5.9)), s["shifts"]
    assert first(r.trace, "fault_vehicle", 6.0) is not None


# ---- no false alarms -----------------------------------------------------------------------------

# ---- engine torque --------------------------------------------------------------------------------

def test_engine_torque_stuck_low_is_flagged_and_the_demand_stands_in(run):
    """EngineTorqueActual stuck at -50 N m from 6 s in 2nd at 80 % pedal (the engine gives ~140):
    against the driver demand of the same frame it fails after debounce_torque_s; FaultEngineData
    without limp-home (the speeds are good), the demand stands in, and the 2-3 and 3-4 are as in
    the healthy drive: power-on, within 10 % of its durations, no negative off-going torque.
    (With the -50 N m in use the TCM took the shifts for power-off and never completed the 1-2.)"""
    r, s = run(fault("ECM_EngineData", "EngineTorqueActual", 6.0, value=-50.0))
    _, healthy = run()
    tr = r.trace
    t_det = first(tr, "fault_engine", 6.0)
    assert t_det is not None and t_det - 6.0 <= CAL.plausibility.debounce_torque_s + STATUS_S + 0.01, t_det
    assert first(tr, "limp_home", 6.0) is None
    assert r.tcm.controller.signals.s.plaus.failed_set() == {"engine_torque"}
    after = [x for x in s["shifts"] if x["t_start_s"] > 6.0]
    ref = [x for x in healthy["shifts"] if x["t_start_s"] > 6.0]
    assert [(x["from_gear"], x["to_gear"], x["kind"]) for x in after] == \
        [(x["from_gear"], x["to_gear"], x["kind"]) for x in ref] == [(2, 3, "power_on_upshift"), (3, 4, "power_on_upshift")]
    for a, b in zip(after, ref):
        assert a["duration_s"] == pytest.approx(b["duration_s"], rel=0.10) and not a["negative_offgoing_torque"], (a, b)
    (f,) = s["faults"]
    assert f["expected_reaction"] == "engine_fault_flagged" and f["as_expected"], f


def test_a_torque_signal_that_agrees_again_is_trusted_after_heal_s(run):
    """The same fault ending at 8 s: the flag clears once actual and demand have agreed for
    heal_s, counted while the check can run (the 2-3 torque cut releases till ~8.2 s, then 0.3 s
    of settling)."""
    r, _ = run(fault("ECM_EngineData", "EngineTorqueActual", 6.0, value=-50.0, end_s=8.0))
    tr = r.trace
    on = window(tr, "fault_engine", 6.6, 8.0)
    assert on.size and np.all(on == 1)
    t = tr["t_s"]
    cleared = t[(t > 8.0) & (tr["fault_engine"] == 0)]
    assert cleared.size and 8.0 + CAL.plausibility.heal_s <= cleared[0] <= 8.0 + CAL.plausibility.heal_s + 0.5, cleared[:3]


def test_the_torque_check_runs_only_where_the_actual_should_follow_the_demand():
    base = TcmInputs(t_s=1.0, torque_engine_nm=100.0, torque_demand_nm=100.0, engine_valid=True)
    tol = CAL.plausibility
    assert P.torque_check(base, 1.0, CAL) is True
    off = max(tol.torque_tol_nm, tol.torque_tol_frac * 100.0)
    assert P.torque_check(base._replace(torque_engine_nm=100.0 + off - 0.1), 1.0, CAL) is True
    assert P.torque_check(base._replace(torque_engine_nm=100.0 - off - 0.1), 1.0, CAL) is False
    for why in ({"engine_valid": False}, {"engine_running": False}, {"idle_active": True},
                {"intervention_active": True}):
        assert P.torque_check(base._replace(torque_engine_nm=-50.0, **why), 1.0, CAL) is None, why
    assert P.torque_check(base._replace(torque_engine_nm=-50.0), tol.request_settle_s - 0.01, CAL) is None


@pytest.mark.parametrize("name", ["case2", "hill_launches", "lost_tcm_commands", "reverse"])
def test_healthy_speeds_raise_no_flag(name):
    """Downshifts, hill starts, a clutch re-engaging after lost commands (its driven plate rings
    and the halfshaft shuffles: the largest healthy residuals), reverse: no plausibility fault."""
    r = run_lockstep(load_scenario(name))
    for col in FLAGS:
        assert not np.any(r.trace[col] == 1), col
    assert not r.tcm.controller.signals.s.plaus.failed_set()


# ---- the rules -----------------------------------------------------------------------------------

def check(name, a, b, ok):
    return P.Check(name, frozenset((a, b)), ok)


def test_blame_is_the_one_sensor_in_every_failing_check_and_no_passing_one():
    e_bad = check("engine_vs_input", "engine", "input2", False)
    i1_ok, i2_ok = check("i1", "input1", "output", True), check("i2", "input2", "output", True)
    v_ok = check("v", "vehicle", "output", True)
    assert P.blame([e_bad, i1_ok, i2_ok, v_ok], frozenset())[0] == "engine"
    i2_bad = check("i2", "input2", "output", False)
    assert P.blame([e_bad, i1_ok, i2_bad, v_ok], frozenset())[0] == "input2"
    v_bad = check("v", "vehicle", "output", False)
    assert P.blame([i1_ok, i2_ok, v_bad], frozenset())[0] == "vehicle"
    i1_bad = check("i1", "input1", "output", False)
    assert P.blame([i1_bad, i2_bad, v_bad], frozenset())[0] == "output"
    # one failing check and neither of its sensors cleared: no one to blame
    assert P.blame([e_bad], frozenset())[0] is None
    # a check explained by a known bad sensor is set aside: a second fault is found
    assert P.blame([e_bad, i1_ok, i2_bad, v_ok], frozenset({"input2"}))[0] is None
    assert P.blame([e_bad, i1_bad, i2_bad, v_ok], frozenset({"input2"}))[0] == "input1"


def test_a_passing_check_clears_a_sensor_only_of_a_residual_larger_than_its_tolerance():
    """The output frozen in a braked downshift: input1_vs_output fails by 10 % while the ABS check,
    whose tolerance is 24 % of the speed there (6 km/h at 25 km/h), still passes. The ABS check
    cannot tell a 10 % error of the output's, so nothing is blamed yet (it blamed input1); with
    input2_vs_output failing too the output is. A residual larger than the ABS tolerance the
    output cannot have: input1 is blamed."""
    i1_bad = P.Check("input1_vs_output", frozenset(("input1", "output")), False, 0.10, 0.03)
    i2_bad = P.Check("input2_vs_output", frozenset(("input2", "output")), False, 0.12, 0.03)
    v_ok = P.Check("vehicle_vs_output", frozenset(("vehicle", "output")), True, 0.05, 0.24)
    assert P.blame([i1_bad, v_ok], frozenset())[0] is None
    assert P.blame([i1_bad, i2_bad, v_ok], frozenset())[0] == "output"
    assert P.blame([i1_bad._replace(resid_rel=0.30), v_ok], frozenset())[0] == "input1"
    # a shaft check as tight as the failing one clears the output: input1 is the one
    i2_ok = P.Check("input2_vs_output", frozenset(("input2", "output")), True, 0.0, 0.03)
    assert P.blame([i1_bad, i2_ok, v_ok], frozenset())[0] == "input1"
    # cleared still counts every passing check (the debounce's side)
    assert P.blame([i1_bad, v_ok], frozenset())[1] == {"vehicle", "output"}


def test_checks_carry_their_residual_and_tolerance_relative_to_the_speed():
    inp = TcmInputs(t_s=0.0, shafts_valid=True, feedback_valid=True, vehicle_valid=True, sync_p1=3,
                    omega_in1_rad_s=1200.0 * RAD, omega_out_rad_s=1000.0 * RAD / P.input_per_output(3, CAL),
                    v_vehicle_m_s=25.0 / 3.6)
    by_name = {c.name: c for c in P.speed_checks(inp, None, CAL)}
    c = by_name["input1_vs_output"]
    assert not c.ok and c.resid_rel == pytest.approx(200.0 / 1200.0)
    assert c.tol_rel == pytest.approx(max(CAL.plausibility.shaft_tol_rpm / 1200.0, CAL.plausibility.shaft_tol_frac))
    v = by_name["vehicle_vs_output"]
    v_out = inp.omega_out_rad_s * CAL.vehicle.output_radius_m_per_rad
    big = max(inp.v_vehicle_m_s, v_out)
    assert v.tol_rel == pytest.approx(max(CAL.plausibility.vehicle_tol_kmh / 3.6 / big, CAL.plausibility.vehicle_tol_frac))


def test_debounce_counts_up_down_confirms_and_heals():
    d = P.Debounce()
    for _ in range(5):
        P.debounce_step(d, True, False, True, 0.01, 0.1, 2.0)
    for _ in range(3):
        P.debounce_step(d, False, True, False, 0.01, 0.1, 2.0)       # cleared: counts down
    assert d.fail_s == pytest.approx(0.02) and not d.failed
    for _ in range(8):
        P.debounce_step(d, True, False, True, 0.01, 0.1, 2.0)
    assert d.failed
    for _ in range(150):
        P.debounce_step(d, False, True, False, 0.01, 0.1, 2.0)
    P.debounce_step(d, False, False, True, 0.01, 0.1, 2.0)           # in a failing check again
    assert d.failed and d.heal_s == 0.0
    for _ in range(200):
        P.debounce_step(d, False, True, False, 0.01, 0.1, 2.0)
    assert not d.failed


def test_checks_need_speed_and_a_surely_locked_clutch():
    inp = TcmInputs(t_s=0.0, shafts_valid=True, feedback_valid=True, engine_valid=True, vehicle_valid=True,
                    sync_p1=1, sync_p2=2)
    assert P.speed_checks(inp, 1, CAL) == []                          # at rest: no information
    assert not P.clutch_holds(500.0, 0.0, CAL)                        # below the minimum clamp
    assert not P.clutch_holds(2000.0, 150.0, CAL)                     # 156 N m capacity < 1.15 x 150
    assert P.clutch_holds(2500.0, 150.0, CAL)


def test_guard_uses_the_highest_plausible_speed_and_refuses_the_overrev():
    """ABS says 0, the shafts say 65 km/h: the guard believes the shafts (a sensor stuck low must
    not make a downshift look safe), so 1st would over-rev and 2nd is the lowest gear to engage."""
    w_out = 65.0 / 3.6 / CAL.vehicle.output_radius_m_per_rad
    w_in2 = w_out * P.input_per_output(2, CAL)
    inp = TcmInputs(t_s=1.0, omega_out_rad_s=w_out, omega_in2_rad_s=w_in2, omega_in1_rad_s=w_out * P.input_per_output(3, CAL),
                    v_vehicle_m_s=0.0, sync_p1=3, sync_p2=2, shafts_valid=True, feedback_valid=True,
                    vehicle_valid=True, engine_valid=True)
    st = P.PlausibilityState()
    assert S.guard_output_speed_rad_s(st, inp, CAL) == pytest.approx(w_out, rel=1e-6)
    c = TcmController(CAL)
    c.signals.s.guard_out_rad_s = S.guard_output_speed_rad_s(st, inp, CAL)
    assert c.signals.overrevs(1) and not c.signals.overrevs(2)
    assert c.strategy.start_gear(0.0, inp, c.s.reverse) == 2                # the schedule alone says 1st (v = 0)
    # a sensor confirmed bad no longer counts
    st.sensors["output"].failed = True
    assert S.guard_output_speed_rad_s(st, inp._replace(omega_out_rad_s=0.0), CAL) == pytest.approx(w_out, rel=1e-6)


def test_substitutes_come_from_the_redundant_sensors():
    w_out = 400.0
    inp = TcmInputs(t_s=1.0, omega_engine_rad_s=200.0, omega_in1_rad_s=0.0, omega_in2_rad_s=w_out * P.input_per_output(2, CAL),
                    omega_out_rad_s=w_out, v_vehicle_m_s=0.0, sync_p1=3, sync_p2=2, shafts_valid=True,
                    feedback_valid=True, engine_valid=True, vehicle_valid=True)
    st = P.PlausibilityState()
    for n in ("engine", "input1", "vehicle"):
        st.sensors[n].failed = True
    sub = S.substitute_speeds(st, inp, 2, CAL)
    assert sub["omega_in1_rad_s"] == pytest.approx(w_out * P.input_per_output(3, CAL))
    assert sub["omega_engine_rad_s"] == pytest.approx(inp.omega_in2_rad_s)         # the locked shaft
    assert sub["v_vehicle_m_s"] == pytest.approx(w_out * CAL.vehicle.output_radius_m_per_rad)
    assert st.engine_known
    # no clutch locked: no substitute for the engine speed, and the TCM knows it
    st2 = P.PlausibilityState()
    st2.sensors["engine"].failed = True
    assert "omega_engine_rad_s" not in S.substitute_speeds(st2, inp, None, CAL) and not st2.engine_known


def test_a_lost_shaft_speed_frame_is_substituted_from_abs_through_the_engaged_gears():
    """HIL_ShaftSpeeds lost: the output speed comes from the ABS speed (signed as the last good
    reading while moving), the engaged input shafts from it; without the ABS speed too, nothing
    is known."""
    v = 8.0
    w_out = v / CAL.vehicle.output_radius_m_per_rad
    inp = TcmInputs(t_s=1.0, omega_engine_rad_s=200.0, omega_in1_rad_s=123.0, omega_in2_rad_s=456.0,
                    omega_out_rad_s=-77.0, v_vehicle_m_s=v, sync_p1=3, sync_p2=0, shafts_valid=False,
                    feedback_valid=True, engine_valid=True, vehicle_valid=True)
    st = P.PlausibilityState()
    sub = S.substitute_speeds(st, inp, None, CAL)
    assert sub["omega_out_rad_s"] == pytest.approx(w_out) and st.output_known       # last good sign: +
    assert sub["omega_in1_rad_s"] == pytest.approx(w_out * P.input_per_output(3, CAL))
    assert sub["omega_in2_rad_s"] == 0.0             # P2 in neutral: no speed to give, none needed
    assert "v_vehicle_m_s" not in sub and st.engine_known
    back = P.PlausibilityState()                     # it was rolling backwards when the frame went
    S.substitute_speeds(back, inp._replace(t_s=0.99, shafts_valid=True, omega_out_rad_s=-w_out), None, CAL)
    assert S.substitute_speeds(back, inp, None, CAL)["omega_out_rad_s"] == pytest.approx(-w_out)
    lost = P.PlausibilityState()
    sub = S.substitute_speeds(lost, inp._replace(vehicle_valid=False), None, CAL)
    assert not lost.output_known and "omega_out_rad_s" not in sub and "v_vehicle_m_s" not in sub
    # the same frame healthy: nothing replaced
    ok = P.PlausibilityState()
    assert S.substitute_speeds(ok, inp._replace(shafts_valid=True), None, CAL) == {} and ok.output_known


def _abs_drive(profile_m_s, dt=0.01):
    """The signed output speed x r that substitute_speeds gives, HIL_ShaftSpeeds lost from the
    start, for a signed true speed profile: ABS sends its magnitude and the acceleration."""
    st = P.PlausibilityState()
    out = []
    for k, v in enumerate(profile_m_s):
        a = (v - profile_m_s[k - 1]) / dt if k else 0.0
        inp = TcmInputs(t_s=k * dt, v_vehicle_m_s=abs(v), accel_vehicle_m_s2=round(a, 1), shafts_valid=False,
                        vehicle_valid=True, engine_valid=True)
        sub = S.substitute_speeds(st, inp, None, CAL)
        out.append(sub["omega_out_rad_s"] * CAL.vehicle.output_radius_m_per_rad)
    return np.asarray(out)


def test_abs_speed_gets_its_direction_from_the_acceleration():
    """ABS gives a magnitude and a signed acceleration. A car that leaves rest rolling back reads
    backward; pulled forward through zero it reads forward; braked to rest from forward it never
    reads a backward speed; at speed a hard deceleration does not reverse it. (It used to keep the
    last good reading's sign: a roll-back read as moving forward.)"""
    t = np.arange(0.0, 6.0, 0.01)
    # rest 0.5 s; rolls back at -1.3 m/s^2 to -0.6 m/s; pulled forward at +0.8 m/s^2 through zero
    v = np.where(t < 0.5, 0.0, np.maximum(-1.3 * (t - 0.5), -0.6))
    t_pull = 0.5 + 0.6 / 1.3 + 0.5
    v = np.where(t < t_pull, v, -0.6 + 0.8 * (t - t_pull))
    got = _abs_drive(v.round(4))                 # ABS resolution 0.01 km/h
    moving = np.abs(v) > 0.02
    assert np.all(np.sign(got[moving]) == np.sign(v[moving])), t[moving][np.sign(got[moving]) != np.sign(v[moving])]
    assert np.allclose(np.abs(got), np.abs(v.round(4)), atol=1e-9)
    # forward at 20 m/s, braked at -8 m/s^2 to rest, held, then off forward again
    v2 = np.concatenate([np.full(50, 20.0), np.maximum(20.0 - 8.0 * 0.01 * np.arange(1, 301), 0.0),
                         np.zeros(50), 0.01 * 1.5 * np.arange(1, 101)])
    got2 = _abs_drive(v2)
    assert np.all(got2 >= 0.0), np.nonzero(got2 < 0)
    assert got2[-1] > 1.4


def test_limp_speed_limit_ramps_in_and_out():
    """The limit starts from the engine's torque and moves at the ramp rate; released once the
    driver asks for less than it."""
    c = TcmController(CAL)
    c.protection.s.limp = True
    w = (CAL.limp.engine_speed_max_rpm + 100.0) * RAD
    inp = TcmInputs(t_s=0.0, omega_engine_rad_s=w, torque_engine_nm=150.0, torque_demand_nm=150.0)
    got = []
    for k in range(40):
        c.cmd.request = (P_NONE, 0.0)
        c.protection.limp_speed_limit(inp._replace(t_s=0.01 * k), c.s.phase, c.cmd, c.signals.s.plaus, 0.01)
        got.append(c.cmd.request[1])
    ramp = CAL.limp.speed_limit_ramp_nm_s * 0.01
    assert got[0] == pytest.approx(150.0 - ramp)
    assert all(a - b == pytest.approx(ramp) for a, b in zip(got[:30], got[1:30]))
    assert got[-1] == 0.0
    c.cmd.request = (P_NONE, 0.0)
    c.protection.limp_speed_limit(inp._replace(torque_demand_nm=0.0), c.s.phase, c.cmd, c.signals.s.plaus, 0.01)
    assert c.cmd.request == (P_NONE, 0.0) and c.protection.s.limp_limit_nm is None


def test_limp_speed_limit_law():
    w_max = CAL.limp.engine_speed_max_rpm * RAD
    from tcm.laws import speed_limit_torque_nm
    assert speed_limit_torque_nm(w_max, CAL) == 0.0
    assert speed_limit_torque_nm(w_max + 10.0, CAL) == 0.0
    assert speed_limit_torque_nm(w_max - 10.0, CAL) == pytest.approx(10.0 * CAL.limp.speed_limit_gain_nm_s_rad)


ROLL_BACK_LOST_SHAFTS = """name = "roll_back_lost_shafts"
duration_s = 8.0
app_pct = [[0.0, 0.0], [1.4, 0.0], [1.5, 40.0]]
brake_pct = [[0.0, 50.0], [1.0, 50.0], [1.1, 0.0]]
grade_rad = [[0.0, 0.15]]
lever = [[0.0, "D"]]
[[faults]]
message = "HIL_ShaftSpeeds"
kind = "drop"
start_s = 0.5
"""


@pytest.mark.parametrize("launch_gear, v_min_kmh", [(1, -2.5), (2, -3.0)])
def test_limp_launch_on_a_hill_sees_the_roll_back(launch_gear, v_min_kmh):
    """Brake off on 0.15 rad with HIL_ShaftSpeeds lost, 40 % pedal 0.4 s later: the TCM reads the
    roll-back from the ABS acceleration and holds the car as it does with its sensors (-1.1 km/h
    at worst, 1st gear). Read as moving forward, the launch opened its clutch for 0.4 s while the
    car rolled back to -4.1 km/h (1st), and in 2nd ran back to -11 km/h for good."""
    r = run_lockstep(parse_scenario(ROLL_BACK_LOST_SHAFTS, "roll_back"),
                     cal=load_calibration({"limp.launch_gear": launch_gear}))
    tr = r.trace
    t = tr["t_s"]
    assert np.all(tr["limp_home"][t > 1.0] == 1)
    assert tr["v_kmh"].min() > v_min_kmh, tr["v_kmh"].min()
    cmd = tr["force_c1_set_n"] if launch_gear == 1 else tr["force_c2_set_n"]
    after = (t > 1.6) & (t < 4.0)
    assert np.all(cmd[after] > 100.0), t[after][cmd[after] <= 100.0][:5]      # never let go on the hill
    assert tr["engine_rpm"].min() > 600.0
    if launch_gear == 1:
        assert tr["v_kmh"][-1] > 5.0                # and pulls away
