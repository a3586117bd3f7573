"""Preselections (``summary["preselections"]``): every synchronizer change, and the jerk it makes.

The synchronizer's cone torque spins the free shaft to its new gear's speed and is reacted through
that gear at the wheels: a preselection is felt, and one right after a downshift falls into that
shift's jerk window. The metric shows which part of a shift's jerk is the synchronizer's. The
second half: the shift fork's force (TCM_ClutchCmd SyncForceP1/P2) sets the cone torque, and our
TCM preselects gently when no shift waits for the gear.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from hil.testing.metrics import (JERK_TAIL_S, SYNCHRONIZING, format_preselections, preselection_events,
                         shift_events)
from hil.testing import HilAssertion, PreselectionLimits, Rig, describe_preselection
from plant.params import load_params


def _sync_trace(n=200):
    """3rd engaged on P1; P2's synchronizer changes 4 -> 2 over frames 100-119 (reports 2 at 120),
    and the car's acceleration drops by 0.8 m/s^2 meanwhile (jerk -40 m/s^3 at frames 99 and 100,
    +40 at 119 and 120: central differences over 10 ms frames)."""
    i = np.arange(n)
    sync_p2 = np.where(i < 100, 4, np.where(i < 120, SYNCHRONIZING, 2))
    accel = np.where((i >= 100) & (i < 120), -0.3, 0.5)
    return {"t_s": 0.01 * i, "gear": np.full(n, 3), "target_gear": np.full(n, 3),
            "sync_p1": np.full(n, 3), "sync_p2": sync_p2, "accel_m_s2": accel,
            "v_kmh": np.full(n, 50.0)}


def test_a_preselection_is_found_with_its_gears_duration_and_jerk():
    tr = _sync_trace()
    (e,) = preselection_events(tr, shifts=[])
    assert e == {"shaft": 2, "from_gear": 4, "to_gear": 2, "t_start_s": 1.0, "duration_s": 0.2,
                 "v_start_kmh": 50.0, "max_abs_jerk_m_s3": 40.0, "in_shift": False, "open_s": None}
    assert format_preselections([e]) == ("preselections: 1, largest jerk 40.0 m/s^3 "
                                         "(gear 2 on P2 at 1.00 s, 50 km/h, between shifts)")
    assert format_preselections([]) == "preselections: none"


def test_in_shift_means_inside_a_shifts_window_or_with_a_shift_pending():
    tr = _sync_trace()
    # a shift that locked 0.25 s before the change began: its 0.3 s tail holds the change's start
    lock = 1.0 - 0.25
    (e,) = preselection_events(tr, shifts=[{"t_start_s": 0.3, "duration_s": lock - 0.3}])
    assert lock + JERK_TAIL_S > 1.0 and e["in_shift"] is True
    (e,) = preselection_events(tr, shifts=[{"t_start_s": 0.1, "duration_s": 0.3}])    # long before
    assert e["in_shift"] is False
    (e,) = preselection_events(tr, shifts=[{"t_start_s": 0.1, "duration_s": None}])   # interrupted
    assert e["in_shift"] is False
    tr["target_gear"][110:130] = 2                 # the TCM decides a 3-2 while the change runs
    (e,) = preselection_events(tr, shifts=[])
    assert e["in_shift"] is True


def test_a_change_still_running_at_the_end_has_no_gear_or_duration():
    tr = _sync_trace(n=110)
    (e,) = preselection_events(tr, shifts=[])
    assert e["to_gear"] is None and e["duration_s"] is None and e["from_gear"] == 4
    assert e["open_s"] == 0.09                     # frames 100..109: it had run this long at least
    assert "(gear ? on P2 at 1.00 s" in format_preselections([e])
    tr["sync_p2"][:] = SYNCHRONIZING               # synchronizing from the trace's first frame
    (e,) = preselection_events(tr, shifts=[])
    assert e["from_gear"] is None and e["t_start_s"] == 0.0
    assert preselection_events({k: v[:1] for k, v in tr.items()}) == []


@pytest.fixture(scope="module")
def manual_tips():
    return Rig().run("manual_tips")


def test_manual_tips_preselections_are_the_plants_synchronizer_changes(manual_tips):
    """On a real drive: every change the trace shows is listed once, in order, with the gear it
    ends on; each moved a shaft whose clutch was open (section 4.5), took at least the plant's
    shortest change, and its jerk is the trace's own over the change."""
    tr, s = manual_tips.trace, manual_tips.summary
    ps = s["preselections"]
    params = load_params()
    t = tr["t_s"]
    changes = sum(int(np.sum((tr[f"sync_p{h}"][1:] == SYNCHRONIZING) & (tr[f"sync_p{h}"][:-1] != SYNCHRONIZING)))
                  for h in (1, 2))
    assert len(ps) == changes >= 6, ps
    assert [e["t_start_s"] for e in ps] == sorted(e["t_start_s"] for e in ps)
    jerk = np.gradient(tr["accel_m_s2"], 0.01)
    for e in ps:
        i0, i1 = np.searchsorted(t, [e["t_start_s"] - 1e-9, e["t_start_s"] + e["duration_s"] - 1e-9])
        sync = tr[f"sync_p{e['shaft']}"]
        assert np.all(sync[i0:i1] == SYNCHRONIZING) and sync[i1] == e["to_gear"] != e["from_gear"], e
        assert e["to_gear"] in ((1, 3, 5) if e["shaft"] == 1 else (2, 4, 6, 7)), e
        assert tr[f"force_c{e['shaft']}_n"][i0 - 1] <= params["gearbox.sync_open_force_n"], e
        assert e["duration_s"] >= params["gearbox.sync_time_min_s"] - 0.01, e
        assert e["max_abs_jerk_m_s3"] >= float(np.max(np.abs(jerk[i0:i1 + 1]))) - 1e-3, e
    # every shift's own window is told apart: the shifts the metric gives are the same with it
    assert s["shifts"] == shift_events(tr)
    assert preselection_events(tr) == ps


def test_the_cli_prints_the_preselection_that_was_felt_most(tmp_path):
    p = subprocess.run([sys.executable, "-m", "hil", "run", "manual_tips", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    line = next(ln for ln in p.stdout.splitlines() if ln.startswith("preselections: "))
    s = json.loads((tmp_path / "summary.json").read_text())
    worst = max(e["max_abs_jerk_m_s3"] for e in s["preselections"])
    assert f"largest jerk {worst:.1f} m/s^3" in line, line


def test_preselection_limits_name_the_change_that_was_felt(manual_tips):
    """The plugin's check: a limit between manual_tips' two roughest changes fails the roughest,
    and only it, named with its figures; at its own jerk nothing fails. ``between_shifts_only``
    passes over the changes within a shift's window."""
    ps = manual_tips.preselections
    worst = max(ps, key=lambda e: e["max_abs_jerk_m_s3"])
    limit = 0.5 * (worst["max_abs_jerk_m_s3"] + sorted(e["max_abs_jerk_m_s3"] for e in ps)[-2])
    with pytest.raises(HilAssertion) as exc:
        manual_tips.check_preselection_quality(PreselectionLimits(max_jerk_m_s3=limit))
    msg = str(exc.value)
    assert msg.startswith("1 preselection(s) outside the limits") and describe_preselection(worst) in msg, msg
    assert f"> max {limit:g} m/s^3" in msg
    manual_tips.check_preselection_quality(PreselectionLimits(max_jerk_m_s3=worst["max_abs_jerk_m_s3"]))
    strict_between = PreselectionLimits(max_jerk_m_s3=0.0, between_shifts_only=True)
    assert strict_between.violations(dict(worst, in_shift=True)) == []
    assert strict_between.violations(dict(worst, in_shift=False)) == [
        f"jerk {worst['max_abs_jerk_m_s3']:g} m/s^3 > max 0 m/s^3"]
    unended = dict(worst, duration_s=None, to_gear=None, open_s=None)
    assert PreselectionLimits().violations(unended) == ["the synchronizer never reported the gear"]
    assert describe_preselection(unended).startswith(f"preselection {worst['from_gear']}->? on P{worst['shaft']}")


def test_a_change_the_drives_end_cut_short_fails_only_once_it_ran_too_long():
    """A change still synchronizing at the drive's end (case1 ends in one, 0.22 s old) is judged by
    how long it had run: against max_duration_s, or UNENDED_MAX_S without one."""
    e = {"shaft": 2, "from_gear": 4, "to_gear": None, "t_start_s": 39.78, "duration_s": None,
         "v_start_kmh": 174.0, "max_abs_jerk_m_s3": 3.8, "in_shift": False, "open_s": 0.22}
    assert PreselectionLimits().violations(e) == []
    assert PreselectionLimits(max_duration_s=0.2).violations(e) == [
        "the synchronizer had not reported the gear 0.22 s after the change began (> 0.2 s), at the drive's end"]
    stuck = dict(e, open_s=PreselectionLimits.UNENDED_MAX_S + 0.5)
    assert PreselectionLimits().violations(stuck) == [
        "the synchronizer had not reported the gear 1.5 s after the change began (> 1 s), at the drive's end"]
    assert PreselectionLimits(max_duration_s=2.0).violations(stuck) == []
    assert "still synchronizing 0.220 s later, at the drive's end" in describe_preselection(e)


def test_a_sweep_reports_the_largest_preselection_jerk(manual_tips):
    from hil.tools.sweep import METRICS, run_metrics
    m = run_metrics(manual_tips.result)
    assert "max_preselection_jerk_m_s3" in METRICS
    assert m["max_preselection_jerk_m_s3"] == max(e["max_abs_jerk_m_s3"] for e in manual_tips.preselections)


# ---- the shift-fork force: gentle for a preselection nothing waits for ----------------------

def test_the_plant_takes_the_fork_force_from_tcm_clutchcmd():
    """SyncForceP1/P2 of TCM_ClutchCmd set each synchronizer's cone torque, proportional to the
    force up to the actuator's full force; 0 (what a TCM that does not know the signal sends)
    and anything above the full force are the full force."""
    from dbc import Encoder
    from plant import kernel as K
    from plant.node import PlantNode
    params = load_params()
    full_n, full_nm = params["gearbox.sync_force_max_n"], params["gearbox.sync_torque_nm"]
    node, enc = PlantNode(params), Encoder()
    node.step(0.0)
    for t, (f1, f2) in enumerate([(700.0, 0.0), (0.0, 350.0), (2550.0, full_n)], start=1):
        frame = enc.encode("TCM_ClutchCmd", {"ClutchForceC1Setpoint": 0.0, "ClutchForceC2Setpoint": 0.0,
                                             "SyncTargetP1": 1, "SyncTargetP2": 2,
                                             "SyncForceP1": f1, "SyncForceP2": f2}, 0.01 * t)
        node.step(0.01 * t, [frame])          # the command, held over the next interval
        node.step(0.01 * t + 0.005)
        u = node.powertrain.u
        want = [full_nm * (min(f, full_n) / full_n if f > 0 else 1.0) for f in (f1, f2)]
        assert [u[K.U_SYNC_TQ1], u[K.U_SYNC_TQ2]] == pytest.approx(want, rel=1e-12), (f1, f2)
    assert node.receiver.errors_total == 0 and node.receiver.accepted == 3


@pytest.fixture(scope="module")
def manual_tips_fixed_k():
    """manual_tips without the friction adaptation: two drives that shift differently learn
    different k-factors, and the force comparison below is of the fork force alone."""
    return Rig().run("manual_tips", adaptation__enabled="false")


@pytest.fixture(scope="module")
def manual_tips_full_force():
    """manual_tips_fixed_k with every synchronizer change at the actuator's full force (the TCM
    before it commanded the fork force)."""
    return Rig().run("manual_tips", gearbox__preselect_sync_force_n="0", adaptation__enabled="false")


def test_our_tcm_preselects_gently_unless_a_shift_waits(manual_tips):
    """The fork force on the bus at each change's start: the calibration's gentle force for a
    preselection in gear with no shift wanted (after a downshift: the next lower gear), the full
    force (0) in a shift's preselect phase."""
    from tcm.calibration import load_calibration
    gentle = load_calibration().gearbox.preselect_sync_force_n
    d = manual_tips
    kinds = set()
    for e in d.preselections:
        t0 = e["t_start_s"] - 0.01                      # the command that started it
        force = d.at(f"SyncForceP{e['shaft']}", t0)
        waiting = d.at("shift_phase", t0) == 1 or d.at("target_gear", t0) != d.at("gear", t0)
        assert force == (0.0 if waiting else gentle), (e, force, waiting)
        kinds.add(waiting)
    assert kinds == {True, False}, "manual_tips has both kinds of change"


def test_gentle_preselection_softens_the_downshifts_and_slows_no_shift(manual_tips_fixed_k, manual_tips_full_force):
    """Against the full-force run of the same drive: the 4-3, whose 0.3 s tail held the 2nd's
    preselection (1.5 m/s^2 dip, 43 m/s^3), is down to its own jerk; no shift takes longer (by
    more than two 10 ms cycles: the drives part at the 4-3, and the 3-2 two seconds later can end
    a cycle or two apart, 0.69 s against 0.67) and none is rougher; the gentle change takes as
    long as J dw / T at its torque (the trace's speeds)."""
    manual_tips = manual_tips_fixed_k
    soft, hard = manual_tips.shifts, manual_tips_full_force.shifts
    assert [(s["from_gear"], s["to_gear"]) for s in soft] == [(s["from_gear"], s["to_gear"]) for s in hard]
    for a, b in zip(soft, hard):
        assert a["duration_s"] <= b["duration_s"] + 0.02, (a, b)
        assert a["max_abs_jerk_m_s3"] <= b["max_abs_jerk_m_s3"] + 0.5, (a, b)
    s43 = [(a, b) for a, b in zip(soft, hard) if (a["from_gear"], a["to_gear"]) == (4, 3)]
    assert s43 and all(a["max_abs_jerk_m_s3"] < 0.6 * b["max_abs_jerk_m_s3"] for a, b in s43), s43
    assert max(e["max_abs_jerk_m_s3"] for e in manual_tips.preselections) < \
        0.6 * max(e["max_abs_jerk_m_s3"] for e in manual_tips_full_force.preselections)
    # the gentle 4 -> 2 on P2: J dw / T, T = the full torque x gentle / full force
    from tcm.calibration import load_calibration
    params = load_params()
    gentle = load_calibration().gearbox.preselect_sync_force_n
    torque = params["gearbox.sync_torque_nm"] * gentle / params["gearbox.sync_force_max_n"]
    (e,) = [e for e in manual_tips.preselections if (e["from_gear"], e["to_gear"]) == (4, 2)]
    t, rpm = manual_tips.t, manual_tips.trace["input2_rpm"]
    i0, i1 = np.searchsorted(t, [e["t_start_s"] - 0.01 - 1e-9, e["t_start_s"] + e["duration_s"] - 1e-9])
    dw = abs(rpm[i1] - rpm[i0]) * np.pi / 30.0
    j = params["gearbox.p2_inertia_kgm2"] + params["clutch.output_inertia_kgm2"]
    assert e["duration_s"] == pytest.approx(j * dw / torque, abs=0.02), (e, j * dw / torque)



@pytest.mark.parametrize("v_kmh, app, gentle", [(50.0, 0.0, True), (50.0, 0.3, False), (0.0, 0.0, False)])
def test_standstill_rolling_with_the_pedal_off_changes_gears_gently(v_kmh, app, gentle):
    """STANDSTILL (D, clutches open) rolling above the creep speed with the pedal off: nobody waits
    for the rolling gear (a coast engagement takes its time), so the fork force is the gentle one
    (a gear stepped down at the full force after a limp-home gave -0.83 m/s^2 at 53 km/h, now
    -0.39); with the pedal (a launch waits) or at rest (the driver waits), the full force."""
    from dbc.enums import DriveMode
    from tcm.calibration import load_calibration
    from tcm.controller import TcmController
    from tcm.inputs import TcmInputs
    from tcm.state import Phase
    cal = load_calibration()
    c = TcmController(cal)
    c.s.phase, c.s.gear, c.s.target = Phase.STANDSTILL, 4, 4
    out = c._outputs(TcmInputs(t_s=0.0, v_vehicle_m_s=v_kmh / 3.6, app=app), DriveMode.D)
    want = cal.gearbox.preselect_sync_force_n if gentle else cal.gearbox.shift_sync_force_n
    assert out.sync_force_p1_n == want and out.sync_force_p2_n == want
