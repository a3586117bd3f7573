"""Skip downshifts: a power-on downshift the schedule wants two or more gears deep goes there in
one shift when that gear is on the other shaft (a DCT shifts between its shafts: 6-3 and 5-2 are
one shift, 6-4 is not), and one begun as the kickdown's pedal still came in takes the deeper gear
in its flare. The closed-loop figures come from the plant's trace; the target rule is checked on
the controller itself over the whole schedule."""
from __future__ import annotations

import numpy as np
import pytest

from hil.testing.summary import run_summary
from hil.testing.metrics import shift_events
from hil.rig.runner import run_lockstep
from hil.rig.scenario import parse_scenario
from tcm.calibration import load_calibration
from tcm.controller import TcmController
from tcm.inputs import TcmInputs
from tcm.schedule import desired_gear, shaft_of

# 60 % to 12 s, then 14 %: the lift-off upshifts take the car to 6th at ~64 km/h; full pedal at 28 s
# (over 0.1 s: the schedule wants a 6-5 at 57 % on the pedal's way up, 3rd at 100 %)
KICKDOWN_IN_6TH = """duration_s = 31.0
app_pct = [[0.0, 0.0], [0.5, 60.0], [12.0, 60.0], [12.5, 14.0], [28.0, 14.0], [28.1, 100.0]]
lever = [[0.0, "D"]]
"""


@pytest.fixture(scope="module")
def kickdown():
    out = {}
    for skip in (True, False):
        r = run_lockstep(parse_scenario(KICKDOWN_IN_6TH, "kickdown-6th"),
                         cal=load_calibration({"shift.skip_downshifts": skip}))
        out[skip] = (r, run_summary(r, None))
    return out


def _after(s, t0):
    return [x for x in s["shifts"] if x["t_start_s"] >= t0]


def test_kickdown_in_6th_is_one_6_3(kickdown):
    """One shift, 6-3, from the first cycle the schedule asked (6-5 at 57 %) to the lock: 3rd
    pulls 0.9 s after the pedal, where step by step (6-5-4-3) it pulled 1.9 s after, through three
    shifts' jerks. The 4th and 5th are never the gear."""
    r, s = kickdown[True]
    (sh,) = _after(s, 27.9)
    assert (sh["from_gear"], sh["to_gear"], sh["kind"]) == (6, 3, "power_on_downshift")
    assert sh["t_start_s"] < 28.1 and sh["duration_s"] < 1.0
    tr = r.trace
    after = tr["t_s"] >= 28.0
    assert not np.any(np.isin(tr["gear"][after], (4, 5)))
    t3 = float(tr["t_s"][after][np.argmax(tr["gear"][after] == 3)])
    r_seq, s_seq = kickdown[False]
    seq = _after(s_seq, 27.9)
    assert [(x["from_gear"], x["to_gear"]) for x in seq] == [(6, 5), (5, 4), (4, 3)]
    tr_seq = r_seq.trace
    after_seq = tr_seq["t_s"] >= 28.0
    t3_seq = float(tr_seq["t_s"][after_seq][np.argmax(tr_seq["gear"][after_seq] == 3)])
    assert t3 - 28.0 < 1.0 and t3_seq - t3 > 0.7
    # one shift's jerk, no more than the worst of the three; the heat about the three's together
    assert sh["max_abs_jerk_lp_m_s3"] <= max(x["max_abs_jerk_lp_m_s3"] for x in seq) + 1.0
    assert sh["friction_energy_j"] < 1.2 * sum(x["friction_energy_j"] for x in seq)
    assert float(np.max(tr["engine_rpm"][after])) < 6300.0 and not s["stalled"]


def test_the_flare_follows_its_reference_through_the_synchronizer(kickdown):
    """The deeper target's synchronizer moves while the engine flares: the engine keeps rising
    (no plateau: with the measured on-coming shaft's acceleration after the synchronizer the
    off-going held it flat for 0.15 s), and the car is never pulled back by more than the
    downshift's drive-drop bound allows (above -0.6 m/s^2)."""
    r, _ = kickdown[True]
    tr = r.trace
    t = tr["t_s"]
    w = (t >= 28.12) & (t < 28.55)
    rise = np.diff(tr["engine_rpm"][w])
    assert np.all(rise > 15.0), rise.min()              # > 1500 rpm/s every 10 ms
    assert float(np.min(tr["accel_m_s2"][(t >= 28.0) & (t < 29.0)])) > -0.6


def _controller_at(gear: int, v_kmh: float, cal) -> tuple[TcmController, TcmInputs]:
    c = TcmController(cal)
    c.s.gear = c.s.target = gear
    c.signals.s.guard_out_rad_s = v_kmh / 3.6 / cal.vehicle.output_radius_m_per_rad
    return c, TcmInputs(t_s=0.0, v_vehicle_m_s=v_kmh / 3.6)


def test_the_target_is_on_the_other_shaft_never_deeper_than_the_schedule_never_over_revving():
    """Strategy.downshift_target over 2nd-6th x 10-200 km/h x pedals: the next lower gear, or one on the
    other shaft at least three gears down that the schedule's down lines reach and that does not
    over-rev; the cases a driver meets: 6-3 at 64 km/h and 5-2 at 40 km/h at full pedal, 6-5 at
    85 km/h (4th wanted, on 6th's shaft), one step at a light pedal or with the skip off."""
    cal = load_calibration()
    skips = 0
    for gear in range(2, 7):
        for v in range(10, 201, 5):
            for app in (0.1, 0.3, 0.6, 1.0):
                c, inp = _controller_at(gear, float(v), cal)
                inp = inp._replace(app=app)
                target = c.strategy.downshift_target(inp, gear, c.s.reverse)
                low = gear - 1
                while low > 1 and desired_gear(cal, low, app, v / 3.6) < low:
                    low -= 1
                if target != gear - 1:
                    skips += 1
                    assert target <= gear - 3 and shaft_of(target) != shaft_of(gear), (gear, v, app, target)
                    assert target >= low and not c.signals.overrevs(target), (gear, v, app, target)
    assert skips > 10

    def target(gear, v_kmh, app, **over):
        k = load_calibration(over) if over else cal
        c, inp = _controller_at(gear, v_kmh, k)
        return c.strategy.downshift_target(inp._replace(app=app), gear, c.s.reverse)
    assert target(6, 64.0, 1.0) == 3
    assert target(5, 40.0, 1.0) == 2
    assert target(6, 85.0, 1.0) == 5
    assert target(6, 64.0, 0.02) == 5                        # pedal below launch.app_min_pct: no skip
    assert target(6, 64.0, 1.0, **{"shift.skip_downshifts": False}) == 5


def _downshift_trace(targets: dict[int, int]) -> dict[str, np.ndarray]:
    """A 6-x on a hand-made 10 ms trace: decided at frame 10, C2 (6th) slips from 20, C1 locks at
    60 with the gear the last target; ``targets``: frame -> target gear from there on."""
    n = 100
    i = np.arange(n)
    tgt = np.full(n, 6)
    for k, g in sorted(targets.items()):
        tgt[k:] = g
    tr = {"t_s": 0.01 * i, "gear": np.where(i < 60, 6, tgt[-1]), "target_gear": tgt,
          "accel_m_s2": np.full(n, 1.0), "v_kmh": np.full(n, 64.0),
          "locked_c2": (i < 20).astype(int), "locked_c1": (i >= 60).astype(int),
          "force_c2_n": np.where(i < 40, 1500.0, 0.0), "force_c1_n": np.where(i >= 20, 1000.0, 0.0),
          "torque_c2_nm": np.where(i < 20, 80.0, 0.0), "torque_c1_nm": np.where(i >= 20, 80.0, 0.0),
          "engine_torque_nm": np.full(n, 80.0),
          "friction_energy_c1_j": np.zeros(n), "friction_energy_c2_j": np.zeros(n)}
    tr["torque_c1_min_nm"] = tr["torque_c1_nm"].copy()
    tr["torque_c2_min_nm"] = tr["torque_c2_nm"].copy()
    return tr


def test_metrics_count_a_deepened_downshift_once():
    """The status's target 5 at frame 10, 3 at 15 (the same free shaft, the on-coming not yet
    locked): one 6-3 from 0.10 s to the lock at 0.60 s. A new target on the other shaft (4th) is
    no deepening: the 6-5 is given up there, as any other new target."""
    (s,) = shift_events(_downshift_trace({10: 5, 15: 3}))
    assert (s["from_gear"], s["to_gear"], s["t_start_s"], s["duration_s"]) == (6, 3, 0.1, 0.5)
    assert s["kind"] == "power_on_downshift"
    first = shift_events(_downshift_trace({10: 5, 15: 4}))[0]
    assert (first["to_gear"], first["kind"], first["interrupted_at_s"]) == (5, "interrupted", 0.15)


def test_commands_lost_as_the_6_3_begins_re_engage_the_gear_that_is_in():
    """TCM_ClutchCmd lost 2 s from 0.05 s before the kickdown: the plant opens both clutches and
    its synchronizers hold (5th stays in on P1). The deepened shift cannot get 3rd in: held at the
    gear's speed, not blipped (it ran into the fuel cut, and the plant's ECM, raising torque past
    its rev limiter then, took it to 9373 rpm), it is given up for the 5th that is in, and that
    synchronizer is kept there when the commands come back (it moved 3rd in under the re-engaging
    clutch). Then a 5-4 (a 5-3 goes 5-4-3: 3rd shares 5th's shaft)."""
    # a second longer than the kickdown drive: a 6-3 begun at 30.5 s is through by 32 s
    text = KICKDOWN_IN_6TH.replace("duration_s = 31.0", "duration_s = 32.0") + """[[faults]]
message = "TCM_ClutchCmd"
kind = "drop"
start_s = 28.0
end_s = 30.0
"""
    r = run_lockstep(parse_scenario(text, "kickdown-6th-commands-lost"))
    s = run_summary(r, None)
    tr = r.trace
    t = tr["t_s"]
    assert float(np.max(tr["engine_rpm"][t > 27.0])) < 5500.0
    assert not s["stalled"]
    # commands back, the gear that is in re-engaging: 5th on C1 if the 6-5 had got as far as its
    # launch phase when the plant opened the clutches (it did when the plant noticed the loss at
    # the fourth missing frame), else 6th on C2 (at the third: the 6-5 is given up in its
    # preselection); either way its synchronizer is kept, and the next shift goes down from it
    back = (t >= 30.05) & (t < 30.5)
    gear = int(tr["gear"][back][0])
    assert gear in (5, 6) and np.all(tr["gear"][back] == gear)
    assert np.all(tr[f"sync_p{1 if gear == 5 else 2}"][back] == gear)
    after = [(x["from_gear"], x["to_gear"]) for x in s["shifts"] if x["t_start_s"] > 30.0]
    assert after[0] == ((5, 4) if gear == 5 else (6, 3)), s["shifts"]
    assert tr["v_kmh"][-1] > float(tr["v_kmh"][np.searchsorted(t, 30.0)]) + 2.0     # it pulls again


def test_the_bundled_kickdown_6th_shows_one_6_3():
    """The built-in scenario says what it shows: one 6-3 after the pedal, the energy balance held."""
    from hil.rig.scenario import load_scenario
    r = run_lockstep(load_scenario("kickdown_6th"))
    s = run_summary(r, None)
    assert [(x["from_gear"], x["to_gear"]) for x in _after(s, 27.9)] == [(6, 3)]
    assert abs(s["energy_balance_error"]) < 1e-6 and not s["stalled"]
