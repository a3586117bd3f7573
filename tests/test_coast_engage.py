"""Coast engagement: D with the pedal and the brake off, the car rolling with its clutches open
(the lever back from N at speed, a clutch let go by lost commands): the TCM pulls the engine up to
the rolling gear's shaft and the car coasts on in gear, with engine braking. Before, the car sailed
with the engine at idle until the pedal came back. Every figure from the bus-decoded status or the
plant's state in the trace."""
from __future__ import annotations

import numpy as np
import pytest

from hil.testing.summary import run_summary
from hil.rig.runner import run_lockstep
from hil.rig.scenario import parse_scenario
from tcm.calibration import load_calibration

# 50 % pedal to 12 s (3rd, ~56 km/h), lifted: the lift-off upshifts to 5th; N from 14 to 16 s
LEVER_N_AT_SPEED = """duration_s = 20.0
app_pct = [[0.0, 0.0], [0.5, 50.0], [12.0, 50.0], [12.5, 0.0]{pedal}]
brake_pct = [[0.0, 0.0]{brake}]
lever = [[0.0, "D"], [14.0, "N"], [16.0, "D"]]
"""

# coasting in 6th at ~70 km/h, TCM_ClutchCmd lost 0.5 s: the plant opens both clutches
COMMANDS_LOST_COASTING = """duration_s = 19.0
app_pct = [[0.0, 0.0], [0.5, 60.0], [12.0, 60.0], [12.5, 0.0]]
lever = [[0.0, "D"]]
[[faults]]
message = "TCM_ClutchCmd"
kind = "drop"
start_s = 15.0
end_s = 15.5
"""


@pytest.fixture(scope="module")
def run():
    cache = {}

    def get(text, **cal_over):
        key = (text, tuple(sorted(cal_over.items())))
        if key not in cache:
            r = run_lockstep(parse_scenario(text, "coast-engage"),
                             cal=load_calibration(cal_over) if cal_over else None)
            cache[key] = (r, run_summary(r, None))
        return cache[key]
    return get


def _lever(pedal: str = "", brake: str = "") -> str:
    return LEVER_N_AT_SPEED.format(pedal=pedal, brake=brake)


def _at(tr, name, t):
    return float(tr[name][np.searchsorted(tr["t_s"], t - 1e-9)])


def _engagement(s, t0):
    """The launch event the rolling engagement is reported as (metrics.launch_events)."""
    evs = [e for e in s["launches"] if e["t_start_s"] >= t0]
    assert len(evs) == 1, s["launches"]
    return evs[0]


def _shaft_rpm(tr, gear, t):
    return _at(tr, "input1_rpm" if gear % 2 else "input2_rpm", t)


def test_lever_back_to_d_at_speed_engages_the_rolling_gear(run):
    """N -> D at 55 km/h, pedal off: within 1.5 s the TCM's gear is engaged and locked, the engine
    turning with its shaft well above idle and the car slowing by the engine's drag, gently."""
    r, s = run(_lever())
    tr = r.trace
    gear = int(_at(tr, "gear", 18.0))
    assert 4 <= gear <= 6
    assert _at(tr, "engine_rpm", 18.0) > 1200.0
    assert abs(_at(tr, "engine_rpm", 18.0) - _shaft_rpm(tr, gear, 18.0)) < 30.0      # locked
    ev = _engagement(s, 15.0)
    assert ev["gear"] == gear and ev["v_start_kmh"] > 50.0
    assert ev["duration_s"] < 1.5
    assert ev["friction_energy_j"] < 3000.0
    assert ev["max_abs_jerk_lp_m_s3"] < 10.0
    assert ev["engine_rpm_min"] > 700.0 and not s["stalled"]
    # engine braking: the car slows faster in gear than it did sailing in N
    sailing = _at(tr, "accel_m_s2", 15.9)
    assert _at(tr, "accel_m_s2", 19.0) < sailing - 0.03


def test_without_coast_engagement_the_car_sails_at_idle(run):
    """coast_engage.enabled = false: the old behaviour, the engine at idle and the clutches open
    until the pedal comes back (what the test above fails on)."""
    r, _ = run(_lever(), **{"coast_engage.enabled": False})
    tr = r.trace
    assert _at(tr, "engine_rpm", 19.0) < 850.0
    assert _at(tr, "force_c1_n", 19.0) == 0.0 and _at(tr, "force_c2_n", 19.0) == 0.0


def test_no_coast_engagement_while_braking_then_after_the_release(run):
    """Braking from 15 to 18 s: the car waits with its clutches open (the stall guard's zone; the
    brakes slow it), and the rolling gear engages once the brake is released."""
    r, s = run(_lever(brake=", [15.0, 0.0], [15.2, 20.0], [18.0, 20.0], [18.2, 0.0]"))
    tr = r.trace
    t = tr["t_s"]
    braked = (t >= 16.0) & (t < 18.0)
    assert np.all(tr["force_c1_n"][braked] == 0.0) and np.all(tr["force_c2_n"][braked] == 0.0)
    gear = int(_at(tr, "gear", 19.5))
    assert abs(_at(tr, "engine_rpm", 19.5) - _shaft_rpm(tr, gear, 19.5)) < 30.0
    ev = _engagement(s, 18.0)
    assert ev["friction_energy_j"] < 1500.0 and not s["stalled"]


def test_pedal_mid_engagement_is_limited_until_the_lock(run):
    """The pedal (30 %) comes 0.5 s into the engagement: the engine gets no more torque than its
    own acceleration along the slip path needs (a clutch cannot hold an engine below its shaft
    back), so it is not caught flaring at the shaft; the driver's torque comes in after the lock."""
    r, s = run(_lever(pedal=", [16.5, 0.0], [16.7, 30.0]"))
    tr = r.trace
    ev = _engagement(s, 15.0)
    assert ev["max_abs_jerk_lp_m_s3"] < 8.0 and ev["lock_jerk_m_s3"] < 10.0
    assert _at(tr, "accel_m_s2", 19.0) > 0.0                  # then it pulls
    assert not s["stalled"]


def test_clutch_commands_lost_while_coasting_re_engage(run):
    """The commands lost 0.5 s coasting in 6th: the plant opens the clutch; once it follows again
    the TCM pulls the engine back up and coasts on in 6th (it used to sail at idle to the end)."""
    r, s = run(COMMANDS_LOST_COASTING)
    tr = r.trace
    assert np.all(tr["commands_lost"][(tr["t_s"] > 15.1) & (tr["t_s"] < 15.5)] == 1)
    gear = int(_at(tr, "gear", 18.0))
    assert gear == 6
    assert abs(_at(tr, "engine_rpm", 18.0) - _shaft_rpm(tr, gear, 18.0)) < 30.0
    ev = _engagement(s, 15.0)
    assert ev["duration_s"] < 1.0 and ev["max_abs_jerk_lp_m_s3"] < 8.0
    r_old, _ = run(COMMANDS_LOST_COASTING, **{"coast_engage.enabled": False})
    assert _at(r_old.trace, "engine_rpm", 18.0) < 850.0


def test_a_frozen_engine_speed_mid_engagement_cannot_wind_the_clutch_up(run):
    """EngineSpeed frozen 0.3 s into the engagement: the engine seems not to rise, and the slip PI
    asks for more and more until the freeze is confirmed (limp-home: the engagement is given up).
    The clutch never takes more than coast_engage.torque_margin x (the path's peak torque + the
    engine's drag): it wound up to 1195 N and yanked the engine up (-0.8 m/s^2)."""
    text = _lever() + """[[faults]]
message = "ECM_EngineData"
kind = "freeze_value"
signal = "EngineSpeed"
start_s = 16.3
end_s = 16.6
"""
    r, s = run(text)
    tr = r.trace
    t = tr["t_s"]
    w = (t >= 16.0) & (t < 17.0)
    assert float(np.max(tr["force_c1_n"][w])) < 850.0
    assert float(np.min(tr["accel_m_s2"][w])) > -0.65
    assert not s["stalled"]


def test_the_bundled_coast_engage_shows_the_engagement():
    """The built-in scenario says what it shows: a rolling engagement of 5th from 16 s, the engine
    locked with its shaft before the pedal comes at 20 s, the energy balance held."""
    from hil.rig.scenario import load_scenario
    r = run_lockstep(load_scenario("coast_engage"))
    s = run_summary(r, None)
    tr = r.trace
    ev = _engagement(s, 15.0)
    assert ev["gear"] == 5 and ev["duration_s"] < 1.5
    assert abs(_at(tr, "engine_rpm", 19.5) - _shaft_rpm(tr, 5, 19.5)) < 30.0
    assert abs(s["energy_balance_error"]) < 1e-6 and not s["stalled"]
