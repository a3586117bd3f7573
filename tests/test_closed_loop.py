"""Closed loop on the virtual bus: the thesis's chapter 5 cases, determinism and invariants."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hil.testing.summary import run_summary
from hil.testing.metrics import shift_events, summarize
from hil.rig.runner import run_lockstep, write_can_log, write_trace_csv
from hil.rig.scenario import load_scenario, parse_scenario
from plant.params import load_params


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(name):
        if name not in cache:
            r = run_lockstep(load_scenario(name))
            cache[name] = (r, run_summary(r, load_params()))
        return cache[name]
    return get


def _shifts(summary, frm, to):
    return [s for s in summary["shifts"] if s["from_gear"] == frm and s["to_gear"] == to]


def test_case1_thesis_figures(runs):
    r, s = runs("case1")
    assert s["time_0_100_kmh_s"] is not None and s["time_0_100_kmh_s"] <= 15.5, s["time_0_100_kmh_s"]
    assert s["gear_at_100_kmh"] == 3
    one_two = _shifts(s, 1, 2)
    assert len(one_two) == 1 and one_two[0]["kind"] == "power_on_upshift"
    assert 0.4 <= one_two[0]["duration_s"] <= 0.8, one_two[0]
    ups = [x for x in s["shifts"] if x["kind"] == "power_on_upshift"]
    assert len(ups) >= 3
    assert not any(x["negative_offgoing_torque"] for x in ups), ups
    assert not s["stalled"]
    assert abs(s["energy_balance_error"]) < 0.005
    # the launch: engagement force in the region of the thesis's 2500 N
    assert 2000 <= s["launch"]["engagement_force_n"] <= 3000, s["launch"]
    assert s["frames"]["errors"] == 0 and s["frames"]["sent"] > 30000


def test_case2_shift_sequence(runs):
    r, s = runs("case2")
    seq = [(x["from_gear"], x["to_gear"], x["kind"]) for x in s["shifts"]]
    firsts = seq[:3]
    assert firsts == [(1, 2, "power_off_upshift"), (2, 3, "power_off_upshift"), (3, 4, "power_off_upshift")], seq
    assert (4, 3, "power_on_downshift") in seq, seq
    i43 = seq.index((4, 3, "power_on_downshift"))
    assert (3, 4, "power_on_upshift") in seq[i43:], seq
    i45 = next(i for i, x in enumerate(seq) if x[:2] == (4, 5))
    assert seq[i45 + 1][:2] == (5, 6), seq
    a, b = s["shifts"][i45], s["shifts"][i45 + 1]
    together = b["t_start_s"] + b["duration_s"] - a["t_start_s"]
    assert together <= 1.3, together
    assert not s["stalled"]
    assert abs(s["energy_balance_error"]) < 0.005


def test_case3_power_off_downshifts_without_stall(runs):
    r, s = runs("case3")
    downs = [x for x in s["shifts"] if x["to_gear"] < x["from_gear"]]
    assert downs and all(x["kind"] == "power_off_downshift" for x in downs), downs
    assert min(x["to_gear"] for x in downs) <= 2
    idle = load_params()["engine.idle_speed_rpm"]
    assert float(np.min(r.trace["engine_rpm"])) >= idle - 100
    assert not s["stalled"]
    assert r.trace["v_kmh"][-1] < 1.0          # the car came to a stop on the climb


@pytest.mark.parametrize("name", ["case1", "case2", "case3"])
def test_invariants(runs, name):
    r, _ = runs(name)
    tr = r.trace
    assert not np.any((tr["locked_c1"] == 1) & (tr["locked_c2"] == 1)), "both clutches locked at once"
    # one gear per shaft, on its own shaft: P1 carries 0/1/3/5, P2 0/2/4/6/R, 8 = synchronizing
    assert set(np.unique(tr["sync_p1"])) <= {0, 1, 3, 5, 8}
    assert set(np.unique(tr["sync_p2"])) <= {0, 2, 4, 6, 7, 8}
    # a synchronizer never moves on a shaft whose clutch carries force
    moving1 = tr["sync_p1"] == 8
    moving2 = tr["sync_p2"] == 8
    assert np.all(tr["force_c1_n"][moving1] <= 100.0)
    assert np.all(tr["force_c2_n"][moving2] <= 100.0)


@pytest.mark.parametrize("name", ["case1", "case2", "case3"])
def test_launch_engages_without_chatter(runs, name):
    """The launch's final approach brings the slip to zero with a command that does not chatter,
    and the lock-up is felt as no shock. Before the final approach's feed-forward was low-passed
    (launch.close_accel_filter_s) the command swung by up to 995 N from one 10 ms cycle to the next
    on the input shaft's ringing, and the lock jerk was 21.6 m/s^3 in Case 1 (20.9 in Case 3)."""
    r, s = runs(name)
    tr = r.trace
    assert s["launch"]["lock_jerk_m_s3"] < 15.0, s["launch"]
    start = int(np.argmax(tr["shift_phase"] == 5))
    lock = start + int(np.argmax(tr["locked_c1"][start:] == 1))
    assert tr["locked_c1"][lock] == 1, "the launch never locked"
    cmd = tr["force_c1_set_n"][lock - 30:lock + 1]              # the last 0.3 s before the lock
    assert np.max(np.abs(np.diff(cmd))) < 300.0, np.round(np.diff(cmd))


@pytest.mark.parametrize("name", ["case1", "case3", "manual_tips"])
def test_the_offgoing_only_lets_go_in_a_power_on_upshifts_torque_phase(runs, name):
    """Once the off-going clutch has broken loose (the release), the torque phase only takes its
    force down: it is never put back on, and never opened and then closed again. Before, the
    torque phase's feed-forward asked for the engine's whole torque at the dynamic k-factor, twice
    the force the clutch had just broken loose at (1051 -> 2010 N in Case 1's 1-2), which re-locked
    it; and the force took the sign of a slip the shaft's ringing read backwards (-0.3 rpm), which
    opened it for a tick: every power-on upshift of these drives re-applied it (by 47-959 N; 1155
    in case2's 3-4), and half of them went to 0 and back up."""
    r, s = runs(name)
    tr = r.trace
    t = tr["t_s"]
    ups = [x for x in s["shifts"] if x["kind"] == "power_on_upshift"]
    assert ups
    for x in ups:
        off = 1 if x["from_gear"] % 2 else 2
        cmd = tr[f"force_c{off}_set_n"]
        in_shift = (t >= x["t_start_s"] - 1e-9) & (t <= x["t_start_s"] + x["duration_s"])
        seg = cmd[in_shift & (tr["shift_phase"] == 2)]       # the bus's TORQUE: release + handover
        assert len(seg) >= 10, x
        rises = np.diff(seg)
        assert np.max(rises) <= 50.0, (x["from_gear"], x["to_gear"], np.round(rises))
        opened = np.flatnonzero(seg == 0.0)
        assert len(opened) == 0 or np.all(seg[opened[0]:] == 0.0), (x["from_gear"], x["to_gear"], seg)


def _launch_with_a_pedal_change(app_pct: float, to_pct: float, ramp_s: float, duration_s: float):
    """A launch at ``app_pct`` from 0.5 s; at 1.5 s, the clutch still slipping (checked), the pedal
    goes to ``to_pct`` over ``ramp_s``. The trace and the index of 1.5 s."""
    sc = parse_scenario(f'name = "pedal_change"\nduration_s = {duration_s}\nlever = [[0.0, "D"]]\n'
                        f'app_pct = [[0.0, 0.0], [0.5, {app_pct}], [1.5, {app_pct}], [{1.5 + ramp_s}, {to_pct}]]\n')
    tr = run_lockstep(sc).trace
    i = int(np.searchsorted(tr["t_s"], 1.5))
    assert tr["shift_phase"][i] == 5 and tr["locked_c1"][i] == 0      # still slipping
    return tr, i


@pytest.mark.parametrize("lift_to_pct", [8.0, 0.0])
def test_a_pedal_lift_in_a_launch_does_not_surge(lift_to_pct):
    """A launch at 40 % APP; at 1.5 s, while the clutch still slips, the driver lifts off (to 8 %,
    or off the pedal) over 0.2 s. The car must not pull harder as the pedal falls. The law used to
    bring the engine down to eq. 4.1's lower target with the clutch, feed-forward J_e x a included:
    the command rose 534 N in a cycle, the acceleration from 2.1 to 3.6 m/s^2."""
    tr, lift = _launch_with_a_pedal_change(40.0, lift_to_pct, 0.2, 4.0)
    t, a, cmd = tr["t_s"], tr["accel_m_s2"], tr["force_c1_set_n"]
    window = slice(lift, int(np.searchsorted(t, 2.0)))
    assert np.max(a[window]) <= a[lift] + 0.05, np.round(a[window], 2)
    assert np.max(np.diff(cmd[window])) <= 20.0, np.round(np.diff(cmd[window]))
    locked = np.flatnonzero((tr["locked_c1"] == 1) & (t > 1.5))
    assert locked.size and t[locked[0]] < 3.0                               # and it still engages
    assert summarize(tr)["launch"]["lock_jerk_m_s3"] < 15.0


@pytest.mark.parametrize("ramp_s", [0.0, 0.2])
def test_a_tip_in_during_a_launch_does_not_slow_the_car_first(ramp_s):
    """A launch at 30 % APP; at 1.5 s, the reference holding its target and the clutch slipping,
    the driver presses on to 70 %. Eq. 4.1's reference then rises again at once at its rate, and
    its feed-forward J_e x a let the clutch go for the engine to follow: 640 -> 245 N (146 N with
    a 0.2 s ramp), the car slowed from 1.2 to 0.5 (-0.15) m/s^2 before it surged; 45 (33) m/s^3.
    The clutch now keeps its torque until the PI asks for more."""
    tr, tip = _launch_with_a_pedal_change(30.0, 70.0, ramp_s, 5.0)
    t, a, cmd = tr["t_s"], tr["accel_m_s2"], tr["force_c1_set_n"]
    window = slice(tip, int(np.searchsorted(t, 2.2)))
    assert np.min(a[window]) >= a[tip] - 0.05, np.round(a[window], 2)
    assert np.min(cmd[window]) >= cmd[tip] - 5.0, np.round(cmd[window])
    (lc,) = summarize(tr)["launches"]
    assert lc["duration_s"] is not None and lc["max_abs_jerk_m_s3"] < 25.0, lc


def _launch_with_command_delay(app_pct: float, delay_s: float) -> dict:
    text = (f'name = "launch_delay"\nduration_s = 4.0\nlever = [[0.0, "D"]]\n'
            f'app_pct = [[0.0, 0.0], [0.5, {app_pct}]]\n')
    if delay_s:
        text += ('[[faults]]\nmessage = "TCM_ClutchCmd"\nkind = "delay"\nstart_s = 0.0\n'
                 f'end_s = 4.0\ndelay_s = {delay_s}\n')
    return summarize(run_lockstep(parse_scenario(text)).trace)["launch"]


def test_launch_engages_smoothly_with_one_tick_of_command_delay():
    """Two processes on a real bus add up to a tick of loop delay, depending on the phase of their
    ticks; the restart-pair drives locked the launch at 1.98-2.02 s with 38-55 m/s^3 instead of
    2.10 s and 7.4. Here the same in lockstep: TCM_ClutchCmd delayed by 10 ms. The final approach
    followed the measured shaft speed, whose ringing the PI fed back to the clutch: with the delay
    it dropped the command at the lock (2086 -> 1665 N), the clutch slipped again, the engine
    flared by 280 rpm and the PI slammed it shut at 2994 N: 2.01 s, 54.7 m/s^3."""
    launch = _launch_with_command_delay(80.0, 0.01)
    assert launch["lock_jerk_m_s3"] < 15.0, launch


@pytest.mark.parametrize("app_pct", [30.0, 50.0, 100.0])
@pytest.mark.parametrize("delay_s", [0.0, 0.01])
def test_launch_lock_is_gentle_at_any_pedal_with_or_without_a_tick_of_delay(app_pct, delay_s):
    """The final approach over the pedal range, in lockstep and with one more tick of loop delay.
    Before its minimum-jerk slip path the lock jerks were 9.6 / 8.0 / 48.5 m/s^3 at 30 / 50 /
    100 % pedal, and 32.5 / 23.2 / 54.2 with the delay (at full pedal eq. 4.1's reference stopped
    dead at its target speed 0.3 s before the lock: a 32 N m step in the feed-forward)."""
    launch = _launch_with_command_delay(app_pct, delay_s)
    assert launch["duration_s"] is not None and launch["duration_s"] < 4.0, launch
    assert launch["lock_jerk_m_s3"] < 18.0, launch


def _upshift_trace(engine_nm, oncoming_nm, offgoing_min_nm, offgoing_force_n):
    """A 1-2 on a hand-made 10 ms trace: decided at frame 10, C1 slips from 20, C2 grips from 20
    and locks at 60; frames 30-39 carry the given engine, on-coming and off-going torques."""
    n = 100
    i = np.arange(n)
    tr = {"t_s": 0.01 * i, "gear": np.where(i < 60, 1, 2), "target_gear": np.where(i < 10, 1, 2),
          "accel_m_s2": np.full(n, 1.0), "v_kmh": np.full(n, 20.0),
          "locked_c1": (i < 20).astype(int), "locked_c2": (i >= 60).astype(int),
          "force_c1_n": np.where(i < 40, 1500.0, 0.0), "force_c2_n": np.where(i >= 20, 1000.0, 0.0),
          "torque_c1_nm": np.where(i < 20, 80.0, 0.0), "torque_c2_nm": np.where(i >= 20, 80.0, 0.0),
          "engine_torque_nm": np.full(n, 80.0),
          "friction_energy_c1_j": np.zeros(n), "friction_energy_c2_j": np.zeros(n)}
    w = (i >= 30) & (i < 40)
    tr["engine_torque_nm"][w], tr["torque_c2_nm"][w] = engine_nm, oncoming_nm
    tr["force_c1_n"][w] = offgoing_force_n
    tr["torque_c1_min_nm"] = np.where(w, offgoing_min_nm, tr["torque_c1_nm"])
    tr["torque_c2_min_nm"] = tr["torque_c2_nm"].copy()
    return tr


def test_negative_offgoing_torque_is_a_tie_up_not_the_engines_drag():
    """The flag means the clutches fight: the off-going clutch below -1 N m with force on it while
    the on-coming one carries more than the engine gives. After a tip-out the off-going clutch
    may carry the engine's drag (hill_launches: -1.5 N m at 20 N, engine -12 N m, on-coming at 0),
    which the flag used to count in every hill launch's 1-2."""
    tie_up = shift_events(_upshift_trace(engine_nm=80.0, oncoming_nm=100.0, offgoing_min_nm=-20.0,
                                         offgoing_force_n=500.0))
    drag = shift_events(_upshift_trace(engine_nm=-12.0, oncoming_nm=0.0, offgoing_min_nm=-1.5,
                                       offgoing_force_n=20.0))
    released = shift_events(_upshift_trace(engine_nm=80.0, oncoming_nm=100.0, offgoing_min_nm=-20.0,
                                           offgoing_force_n=0.0))
    assert [s["to_gear"] for s in tie_up + drag + released] == [2, 2, 2]
    assert tie_up[0]["negative_offgoing_torque"] is True
    assert drag[0]["negative_offgoing_torque"] is False
    assert released[0]["negative_offgoing_torque"] is False       # no force left on it: not a clutch's torque


def _two_launch_trace():
    """Two launches in 1st on a hand-made 10 ms trace: the TCM in its launch phase over frames
    10-59 (C1 locks at 50; a re-entry into the phase at 40-44 is the same launch) and 110-139 (a
    roll-back to -1.5 km/h at 112; C1 locks at 130); in 2nd locked between them, then at rest."""
    n = 200
    i = np.arange(n)
    phase = np.where(((i >= 10) & (i < 40)) | ((i >= 45) & (i < 60)) | ((i >= 110) & (i < 140)), 5, 0)
    locked = ((i >= 50) & (i < 100)) | (i >= 130)
    v = np.where((i >= 50) & (i < 100), 10.0, 0.0)
    v[112] = -1.5
    accel = np.zeros(n)
    accel[50] = 0.5                                   # the first lock's shock: jerk 25 m/s^3 at 49, 51
    tr = {"t_s": 0.01 * i, "gear": np.ones(n, dtype=int), "shift_phase": phase,
          "locked_c1": locked.astype(int), "locked_c2": np.zeros(n, dtype=int), "v_kmh": v,
          "accel_m_s2": accel, "engine_rpm": np.where((i >= 110) & (i < 130), 750.0, 1500.0),
          "force_c1_n": np.where(locked, 2000.0, 500.0), "force_c2_n": np.zeros(n),
          "friction_energy_c1_j": np.cumsum(np.where(phase == 5, 100.0, 0.0)),
          "friction_energy_c2_j": np.zeros(n)}
    return tr


def test_every_launch_is_reported_the_first_as_the_spine_gives_it():
    """``launches`` lists each launch from the entry into the launch phase to the lock; ``launch``
    keeps the first with the spine's keys. (Only the first was reported before: hill_launches' ten
    launches, the hot ones included, were one.)"""
    from hil.testing.metrics import LAUNCH_KEYS, launch_event, launch_events
    tr = _two_launch_trace()
    first, second = launch_events(tr)
    assert 0.0 < first.pop("max_abs_jerk_lp_m_s3") < first["max_abs_jerk_m_s3"]     # a step in 10 ms, smoothed
    assert first == {"t_start_s": 0.1, "gear": 1, "v_start_kmh": 0.0, "duration_s": 0.4,
                     "engagement_force_n": 2000.0, "friction_energy_j": 3500.0, "lock_jerk_m_s3": 25.0,
                     "max_abs_jerk_m_s3": 25.0, "rollback_kmh": 0.0, "engine_rpm_min": 1500.0}
    assert second["t_start_s"] == 1.1 and second["duration_s"] == 0.2 and second["rollback_kmh"] == 1.5
    assert second["engine_rpm_min"] == 750.0 and second["friction_energy_j"] == 2000.0
    assert second["lock_jerk_m_s3"] == 0.0
    tr["accel_m_s2"][12] = -0.8                      # a lurch early in the first, 0.38 s before its lock
    lurch = launch_events(tr)[0]
    assert lurch["lock_jerk_m_s3"] == 25.0 and lurch["max_abs_jerk_m_s3"] == 40.0
    assert launch_event(tr) == {k: first[k] for k in LAUNCH_KEYS}
    tr["locked_c1"][130:] = 0                        # the second never locks: the list ends with it
    assert launch_events(tr)[1]["duration_s"] is None and launch_events(tr)[1]["rollback_kmh"] == 1.5


def test_hill_launches_reports_its_ten_launches_and_the_hot_ones_shorter(runs):
    _, s = runs("hill_launches")
    ls = s["launches"]
    assert len(ls) == 10 and all(lc["gear"] == 1 and lc["duration_s"] for lc in ls), ls
    assert s["launch"]["duration_s"] == ls[0]["duration_s"]
    # from the clutch-temperature warning on (launch 9) the launch target speed is lower: shorter
    assert ls[-1]["duration_s"] < ls[0]["duration_s"] - 0.3, [lc["duration_s"] for lc in ls]
    assert all(lc["rollback_kmh"] < 2.0 and lc["engine_rpm_min"] > 700.0 for lc in ls), ls


def test_a_shift_the_tcm_gives_up_is_interrupted_and_the_next_one_counts():
    """A 1-2 decided at 0.10 s on the hand-made trace: the lever to N at 0.30 s (gear and target
    unknown) makes it `interrupted` there, without figures, and the shift list goes on from there;
    a new target at 0.30 s (4th) is a shift 1-4 of its own, locking at 0.60 s. lever_pnd's 2-3,
    given up for N, used to run 10.3 s to the next 2-3's lock, with 61 m/s^3."""
    neutral = _upshift_trace(engine_nm=80.0, oncoming_nm=80.0, offgoing_min_nm=0.0, offgoing_force_n=0.0)
    neutral["gear"][30:] = neutral["target_gear"][30:] = 0
    neutral["locked_c2"][:] = 0
    (s,) = shift_events(neutral)
    assert s["kind"] == "interrupted" and s["interrupted_at_s"] == 0.3 and s["duration_s"] is None
    mind = _upshift_trace(engine_nm=80.0, oncoming_nm=80.0, offgoing_min_nm=0.0, offgoing_force_n=0.0)
    mind["target_gear"][30:] = 4
    mind["gear"][60:] = 4
    first, second = shift_events(mind)
    assert (first["to_gear"], first["kind"], first["interrupted_at_s"]) == (2, "interrupted", 0.3)
    assert (second["from_gear"], second["to_gear"], second["t_start_s"]) == (1, 4, 0.3)
    assert second["duration_s"] == 0.3 and second["kind"].endswith("_upshift")      # C1 free by then: power-off
    stop = _upshift_trace(engine_nm=80.0, oncoming_nm=80.0, offgoing_min_nm=0.0, offgoing_force_n=0.0)
    stop["locked_c2"][:] = 0                       # never locks: the car comes to rest at 0.50 s first
    stop["gear"][40:] = 2
    stop["v_kmh"][50:] = 0.0
    (s,) = shift_events(stop)
    assert s["ended_at_rest"] is True and s["duration_s"] == 0.4, s


def test_same_scenario_twice_is_byte_identical(tmp_path, runs):
    first, _ = runs("case1")
    second = run_lockstep(load_scenario("case1"))
    for i, r in enumerate((first, second)):
        write_trace_csv(r.trace, tmp_path / f"trace{i}.csv")
        write_can_log(r.log, tmp_path / f"can{i}.log")
    assert (tmp_path / "trace0.csv").read_bytes() == (tmp_path / "trace1.csv").read_bytes()
    assert (tmp_path / "can0.log").read_bytes() == (tmp_path / "can1.log").read_bytes()
    a, b = summarize(first.trace), summarize(second.trace)
    assert a == b


def test_cli_run_writes_results(tmp_path):
    out = tmp_path / "c3"
    p = subprocess.run([sys.executable, "-m", "hil", "run", "case3", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert "power_off_downshift" in p.stdout
    s = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "duration_s", "wall_s", "realtime_factor", "time_0_100_kmh_s", "gear_at_100_kmh",
                "v_max_kmh", "stalled", "energy_balance_error", "launch", "shifts", "frames"):
        assert key in s
    assert set(s["launch"]) == {"duration_s", "engagement_force_n", "friction_energy_j", "lock_jerk_m_s3"}
    assert s["launches"][0].items() >= s["launch"].items()
    for sh in s["shifts"]:
        assert set(sh) >= {"from_gear", "to_gear", "kind", "t_start_s", "duration_s", "max_abs_jerk_m_s3",
                           "friction_energy_j", "min_accel_m_s2", "negative_offgoing_torque"}
    header = (out / "trace.csv").read_text().splitlines()[0].split(",")
    for col in ("t_s", "app_pct", "grade_rad", "gear", "target_gear", "engine_rpm", "input1_rpm", "input2_rpm",
                "v_kmh", "accel_m_s2", "force_c1_n", "force_c2_n", "torque_c1_nm", "torque_c2_nm"):
        assert col in header
    # the log is candump -L, readable by python-can's own reader
    import can
    msgs = list(can.CanutilsLogReader(str(out / "can.log")))
    assert len(msgs) == s["frames"]["sent"]


def test_cli_set_override_changes_the_run(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hil", "run", "case3", "--out", str(tmp_path / "x"),
                        "--set", "plant.vehicle.mass_kg=1800", "--set", "tcm.launch.engine_accel_rad_s2=120"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    bad = subprocess.run([sys.executable, "-m", "hil", "run", "case3", "--set", "plant.vehicle.nope=1"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "unknown plant parameter" in bad.stderr
    bad = subprocess.run([sys.executable, "-m", "hil", "run", "no_such_case"], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "case1" in bad.stderr


def test_params_json_has_reflected_inertia():
    p = subprocess.run([sys.executable, "-m", "hil", "params", "--json"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    ri = doc["reflected_inertia_kgm2"]
    assert abs(ri["1/2"] - 3.0299) / 3.0299 < 0.01
    assert abs(ri["6/5"] - 0.4119) / 0.4119 < 0.01
    assert "plant.vehicle.mass_kg" in doc["plant"] and "tcm.shift.torque_phase_s" in doc["tcm"]


def test_lever_p_n_d(runs):
    """P at rest, D and drive off, N while rolling, D again, brake hard to a stop, P."""
    r, s = runs("lever_pnd")
    tr = r.trace
    t = tr["t_s"]

    def at(name, t0, t1):
        m = (t >= t0) & (t < t1)
        return tr[name][m]

    assert np.all(at("gear", 0.1, 0.9) == 8)                      # Park on TCM_Status
    assert np.all(at("force_c1_n", 0.0, 2.0) == 0) and np.all(at("force_c2_n", 0.0, 2.0) == 0)
    assert np.max(at("v_kmh", 0.0, 2.0)) < 0.01
    assert np.max(at("v_kmh", 7.0, 10.0)) > 10.0                  # drove off in D
    # N while rolling: both clutches open within 0.2 s, gear Neutral, engine back to idle
    assert np.all(at("force_c1_n", 10.8, 13.0) == 0) and np.all(at("force_c2_n", 10.8, 13.0) == 0)
    assert np.all(at("gear", 10.8, 13.0) == 0)
    assert abs(float(np.mean(at("engine_rpm", 12.5, 13.0))) - 800.0) < 50.0
    assert np.all(at("v_kmh", 10.8, 13.0) > 15.0)                 # still rolling
    # D again, pedal: a clutch locks and carries the car within 1.5 s
    locked = at("locked_c1", 14.3, 15.8) + at("locked_c2", 14.3, 15.8)
    assert np.any(locked > 0)
    # hard braking to a stop: no stall, then P at standstill
    assert not s["stalled"]
    assert float(np.min(tr["engine_rpm"])) >= 700.0
    assert np.all(at("gear", 27.2, 30.0) == 8) and np.max(at("v_kmh", 27.2, 30.0)) < 0.01


def test_trace_shows_no_gear_while_the_tcm_status_is_not_heard():
    """TCM_Status dropped for 1 s: after its 3-cycle timeout the trace's TCM columns show 'unknown'
    (gear 8) instead of the last status, and the real status again with the first good frame."""
    from hil.rig.scenario import parse_scenario
    sc = parse_scenario("""
        name = "status_lost"
        duration_s = 8.0
        app_pct = [[0.0, 0.0], [0.5, 30.0]]
        [[faults]]
        message = "TCM_Status"
        kind = "drop"
        start_s = 6.0
        end_s = 7.0
    """)
    tr = run_lockstep(sc).trace
    t, gear = tr["t_s"], tr["gear"]
    before, after = gear[(t >= 5.9) & (t < 6.0)], gear[(t >= 7.0) & (t < 7.1)]
    assert set(before) | set(after) <= {1, 2, 3, 4, 5, 6}      # the TCM drives on (and may shift)
    assert np.all(gear[(t >= 6.0) & (t <= 6.025)] == before[-1])   # last frame 5.99 s: valid 30 ms
    assert np.all(gear[(t >= 6.025) & (t < 7.0)] == 8)
