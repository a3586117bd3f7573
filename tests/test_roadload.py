"""The TCM's road-load estimate and the climb's upshift hold (tcm/roadload.py, calibration [roadload]).

The estimate is checked against the plant's own grade (the plant is the truth the TCM never sees:
it reads only the bus); the hold by the shift pattern it exists for: on a climb a light pedal's
upshift that cannot pull is undone at the down line, again and again (gear hunting).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from hil.rig.runner import LockstepSession, run_lockstep
from hil.rig.scenario import parse_scenario
from plant.params import load_params
from tcm.calibration import load_calibration
from tcm.roadload import equivalent_mass_kg, flat_road_force_n

CAL = load_calibration()


def _climb(grade_pct: float, pedal_pct: float, duration_s: float = 60.0, name: str = "climb"):
    return parse_scenario(f'name = "{name}"\nduration_s = {duration_s}\n'
                          f'app_pct = [[0.0, 0.0], [0.5, {pedal_pct}]]\n'
                          f'grade_rad = [[0.0, {math.atan(grade_pct / 100.0)!r}]]\nlever = [[0.0, "D"]]\n')


def _reversals(trace, within_s: float = 15.0) -> int:
    """Shifts undone (an upshift followed by a downshift, or the other way) within ``within_s``."""
    g, t = trace["gear"], trace["t_s"]
    ch = [(t[i], int(g[i]) - int(g[i - 1])) for i in range(1, len(g)) if g[i] != g[i - 1] and g[i] > 0 and g[i - 1] > 0]
    return sum(1 for a, b in zip(ch, ch[1:]) if a[1] * b[1] < 0 and b[0] - a[0] < within_s)


def test_the_calibrated_car_is_the_plant_car():
    """The TCM's car (its own calibration, as a calibration engineer measures it) against the
    plant's data sheet, computed here from the plant's parameters: the mass with the wheels and
    the engine side referred to it in 1st, and the flat road's load at 100 km/h."""
    p = load_params()
    r = p["vehicle.tyre_radius_m"]
    assert CAL.roadload.tyre_radius_m == pytest.approx(r)
    j_wheels = p["driveline.wheel_inertia_kgm2"] + p["driveline.non_driven_inertia_kgm2"]
    # the engine side through a locked 1st: engine, C1's driven plate, primary shaft P1
    j_in = p["engine.inertia_kgm2"] + p["clutch.output_inertia_kgm2"] + p["gearbox.p1_inertia_kgm2"]
    i1 = CAL.gearbox.overall_ratio[0]
    m1 = p["vehicle.mass_kg"] + (j_wheels + j_in * i1 ** 2) / r ** 2
    assert equivalent_mass_kg(i1, CAL) == pytest.approx(m1, rel=0.02)      # ~1950 kg: the engine side is 520 of it
    v = 100 / 3.6
    f = (p["vehicle.rolling_resistance"] * p["vehicle.mass_kg"] * p["vehicle.gravity_m_s2"]
         + 0.5 * p["vehicle.air_density_kg_m3"] * p["vehicle.drag_coefficient"] * p["vehicle.frontal_area_m2"] * v * v
         + p["gearbox.diff_drag_nm_s_rad"] * (v / r) / r)             # the final drive's drag at the wheels
    assert flat_road_force_n(v, CAL) == pytest.approx(f, rel=0.01)


@pytest.mark.parametrize("grade_pct,pedal_pct", [(0.0, 20.0), (0.0, 70.0), (4.0, 40.0), (8.0, 40.0), (12.0, 60.0)])
def test_the_estimate_reads_the_plants_grade(grade_pct, pedal_pct):
    """Driving on (launch, upshifts, the pull in each gear), the estimate, once known, reads the
    plant's grade (100 sin theta) within 1.5 % everywhere and 1 % at the end: on the flat at 70 %
    pedal it stays below climb_min_pct, through 4 m/s^2 in 1st (a filter started at rest read
    6 % there)."""
    ses = LockstepSession(_climb(grade_pct, pedal_pct, 30.0))
    est = []
    try:
        while ses.step():
            c = ses.tcm.controller
            if c.strategy.road.s.known:
                est.append(c.strategy.road.climb_pct())
    finally:
        ses.close()
    truth = 100.0 * math.sin(math.atan(grade_pct / 100.0))
    est = np.asarray(est)
    assert est.size > 2000                                     # known within the first ~7 s of 30
    assert np.abs(est - truth).max() < 1.5, (est.min(), est.max())
    assert abs(est[-1] - truth) < 1.0
    if grade_pct == 0.0:
        assert est.max() < CAL.roadload.climb_min_pct


@pytest.mark.parametrize("grade_pct,pedal_pct", [(8.0, 30.0), (10.0, 30.0), (10.0, 45.0)])
def test_no_gear_hunting_on_a_climb(grade_pct, pedal_pct):
    """A steady pedal on a climb for 60 s: the schedule alone shifted 1-2, 2-1 every 3-10 s (8 %
    and 10 % at 30 %) or 2-3, 3-2, 2-3 (10 % at 45 %): an upshift the climb would not let pull.
    With the hold no shift is undone; without it (roadload.enabled = false) at least two are."""
    on = run_lockstep(_climb(grade_pct, pedal_pct))
    off = run_lockstep(_climb(grade_pct, pedal_pct), cal=load_calibration({"roadload.enabled": False}))
    assert _reversals(on.trace, 20.0) == 0
    assert _reversals(off.trace, 20.0) >= 2
    # held, the car climbs at least as fast as hunting let it
    assert on.trace["v_kmh"][-1] >= off.trace["v_kmh"][-1] - 1.0
    assert on.trace["engine_rpm"].max() < CAL.roadload.hold_max_engine_rpm + 400.0


def test_the_hold_leaves_the_flat_road_and_a_lifted_pedal_alone():
    """On the flat the upshifts come as the schedule says (the estimate stays below
    climb_min_pct); on a climb a pedal lifted pulls in no gear, so the lift-off upshift goes (the
    thesis's case 2: 4-5-6 at 10 % on its 5 % crest), and above hold_max_engine_rpm nothing is held."""
    flat_on = run_lockstep(_climb(0.0, 40.0, 30.0))
    flat_off = run_lockstep(_climb(0.0, 40.0, 30.0), cal=load_calibration({"roadload.enabled": False}))
    for col in ("gear", "engine_rpm", "v_kmh"):
        assert np.array_equal(flat_on.trace[col], flat_off.trace[col]), col
    lift = parse_scenario('name = "lift_on_climb"\nduration_s = 30.0\n'
                          'app_pct = [[0.0, 0.0], [0.5, 60.0], [18.0, 60.0], [18.2, 5.0]]\n'
                          'grade_rad = [[0.0, 0.06]]\nlever = [[0.0, "D"]]\n')
    r = run_lockstep(lift)
    g, t = r.trace["gear"], r.trace["t_s"]
    before = int(g[(t > 17.0) & (t < 18.0)].max())
    assert g[t > 18.2].max() > before                           # the lift upshifts
    assert g[-1] > before


def test_braked_hard_in_1st_the_clutch_holds_the_engine():
    """hill_launches' first launch: 55 % on 0.15 rad, held in 1st by the climb (2800 rpm), then the
    pedal lifted and 80 % brake: the engine side's inertia through 1st, ~73 N m, is the clutch's load;
    the clamp clamped for the engine's -20 N m (its 600 N minimum) and the clutch slipped 300 rpm,
    which the plausibility took for an engine speed error (limp-home). The clamp now counts the
    engine side's inertia x the car's deceleration through the gear: it slips no more than ~130 rpm
    for 0.1 s (the ABS deceleration lags the brake by a cycle or two), nothing flagged."""
    sc = parse_scenario('name = "brake_in_1st"\nduration_s = 12.0\n'
                        'app_pct = [[0.0, 0.0], [1.0, 0.0], [1.2, 55.0], [7.0, 55.0], [7.2, 0.0]]\n'
                        'brake_pct = [[0.0, 100.0], [0.9, 100.0], [1.0, 0.0], [7.2, 0.0], [7.5, 80.0]]\n'
                        'grade_rad = [[0.0, 0.15]]\nlever = [[0.0, "D"]]\n')
    r = run_lockstep(sc)
    tr, t = r.trace, r.trace["t_s"]
    braking = (t > 7.3) & (tr["v_kmh"] > 12.0)
    assert braking.sum() > 10 and np.all(tr["gear"][braking] == 1)
    assert np.abs(tr["engine_rpm"][braking] - tr["input1_rpm"][braking]).max() < 200.0
    for col in ("fault_engine", "limp_home"):
        assert not np.any(tr[col] == 1), col


def test_the_bundled_climb_10pct_shows_no_hunting():
    """The built-in scenario says what it shows: 1st held up the climb, no shift, the car at
    ~30 km/h; with the hold off the 1-2, 2-1 hunting; the energy balance held."""
    from hil.testing.summary import run_summary
    from hil.rig.scenario import load_scenario
    sc = load_scenario("climb_10pct")
    r = run_lockstep(sc)
    s = run_summary(r, None)
    assert s["shifts"] == [] and abs(s["energy_balance_error"]) < 1e-6 and not s["stalled"]
    assert r.trace["v_kmh"][-1] > 25.0
    off = run_lockstep(sc, cal=load_calibration({"roadload.enabled": False}))
    assert _reversals(off.trace, 20.0) >= 4
