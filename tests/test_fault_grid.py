"""The clutch commands (TCM_ClutchCmd) or the actuator feedback (HIL_ActuatorFeedback) lost for
0.1, 0.5 or 2 s, starting from 0.05 s before to 0.3 s into every shift of six drives: whatever the
TCM then does, the engine stays out of its fuel cut's overshoot, no off-going clutch is dragged
into negative torque, the engine does not stall and the car drives on. The grid found the blind
shift of session 14 (6936 rpm, a 6.5 m/s^2 slam), the 1-2 from the fuel cut after a feedback
loss (negative off-going torque), and a braked 5-4 given up with the pedal off that left the car
waiting in 4th down to rest (the next launch slipped 4th for 7 s and reached 11 km/h).

A second grid freezes EngineSpeed (a stuck value in a healthy frame) 0.3 or 2 s from just after
every shift's start: caught by the torque balance (tcm.plausibility's engine_moves) where no
clutch is locked. About 900 drives, ~13 min: ``pytest -m slow tests/test_fault_grid.py``.
"""
from __future__ import annotations

import numpy as np
import pytest

from hil.testing import Rig, ScenarioBuilder

pytestmark = pytest.mark.slow

#: the fuel cut starts at 6700 rpm; a decision of the TCM must never take the engine above this
MAX_ENGINE_RPM = 6800.0

DRIVES = {
    "full_load_80": lambda: ScenarioBuilder("f", duration_s=14).lever(0, "D").pedal(0.5, 80),
    "part_load_30": lambda: ScenarioBuilder("f", duration_s=20).lever(0, "D").pedal(0.5, 30),
    "kickdown": lambda: ScenarioBuilder("f", duration_s=16).lever(0, "D").pedal(0.5, 30).pedal(11, 100, 0.2),
    # cruising in 6th at 64 km/h, full pedal: the skip downshift 6-3 (decided as a 6-5, deepened)
    "kickdown_6th": lambda: ScenarioBuilder("f", duration_s=33).lever(0, "D").pedal(0.5, 60).pedal(12, 14, 0.5)
    .pedal(28, 100, 0.1),
    "lift_off": lambda: ScenarioBuilder("f", duration_s=16).lever(0, "D").pedal(0.5, 60).pedal(8, 0, 0.3),
    # braked to rest through 5-4..2-1 with the pedal off, then driven off again at 40 %
    "coast_brake": lambda: ScenarioBuilder("f", duration_s=34).lever(0, "D").pedal(0.5, 70).pedal(14, 0, 0.3)
    .brake(14.5, 25, 0.3).brake(26, 0, 0.2).pedal(27, 40),
}
OFFSETS_S = (-0.05, 0.05, 0.15, 0.3)
LOSSES_S = (0.1, 0.5, 2.0)


@pytest.fixture(scope="module")
def rig():
    return Rig()


@pytest.mark.parametrize("message", ["TCM_ClutchCmd", "HIL_ActuatorFeedback"])
@pytest.mark.parametrize("drive", sorted(DRIVES))
def test_a_lost_actuator_frame_around_any_shift_is_survived(rig, drive, message):
    base = rig.run(DRIVES[drive]())
    assert base.shifts, f"{drive}: no shift to hit"
    bad = []
    for shift in base.shifts:
        for off in OFFSETS_S:
            t0 = round(shift["t_start_s"] + off, 2)
            for loss in LOSSES_S:
                d = rig.run(DRIVES[drive]().fault(message, "drop", t0, t0 + loss))
                tr = d.trace
                where = f"{shift['from_gear']}-{shift['to_gear']} lost {t0:.2f}+{loss} s"
                rpm = float(np.max(tr["engine_rpm"]))
                if rpm >= MAX_ENGINE_RPM:
                    bad.append(f"{where}: engine {rpm:.0f} rpm")
                neg = [f"{x['from_gear']}-{x['to_gear']}" for x in d.shifts if x.get("negative_offgoing_torque")]
                if neg:
                    bad.append(f"{where}: negative off-going torque in {', '.join(neg)}")
                if d.summary.get("stalled"):
                    bad.append(f"{where}: stalled")
                if tr["v_kmh"][-1] < 20.0:
                    bad.append(f"{where}: {tr['v_kmh'][-1]:.1f} km/h at the end")
    assert not bad, f"{drive}, {message}:\n  " + "\n  ".join(bad)


@pytest.mark.parametrize("drive", ["full_load_80", "kickdown", "kickdown_6th", "coast_brake"])
def test_an_engine_speed_frozen_in_any_shift_is_survived(rig, drive):
    """No off-going clutch dragged into negative torque, no stall, no shift jerking beyond
    60 m/s^3 low-passed (before engine_moves: 133 and negative torque in the coast-down's 1-2 and
    3-4; before limp-home's open-loop inertia phase: 79 in the relaunch's 1-2, 68 in the kickdown's
    1-2, 62 in its 2-3; now at most 53), and the car drives on or off again (a 2 s freeze in the
    braked 2-1 stranded it at rest)."""
    base = rig.run(DRIVES[drive]())
    bad = []
    for shift in base.shifts:
        t0 = round(shift["t_start_s"] + 0.05, 2)
        for freeze in (0.3, 2.0):
            d = rig.run(DRIVES[drive]().fault("ECM_EngineData", "freeze_value", t0, t0 + freeze, signal="EngineSpeed"))
            where = f"{shift['from_gear']}-{shift['to_gear']} frozen {t0:.2f}+{freeze} s"
            neg = [f"{x['from_gear']}-{x['to_gear']}" for x in d.shifts if x.get("negative_offgoing_torque")]
            if neg:
                bad.append(f"{where}: negative off-going torque in {', '.join(neg)}")
            jerk = max([x["max_abs_jerk_lp_m_s3"] or 0.0 for x in d.shifts] + [0.0])
            if jerk >= 60.0:
                bad.append(f"{where}: {jerk:.0f} m/s^3")
            if d.summary.get("stalled"):
                bad.append(f"{where}: stalled")
            if d.trace["v_kmh"][-1] < 20.0:
                bad.append(f"{where}: {d.trace['v_kmh'][-1]:.1f} km/h at the end")
    assert not bad, f"{drive}:\n  " + "\n  ".join(bad)
