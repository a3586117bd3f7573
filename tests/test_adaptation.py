"""Friction adaptation: the TCM learns each clutch's k-factor while it slips alone.

A dry facing's friction moves with temperature, wear and bedding-in. The TCM's k-factors are a new
clutch's; a clutch 20 % grabbier than that makes case1's 1-2 a tie-up (negative off-going torque,
1.0 s instead of 0.63). The TCM learns the ratio in the launch and the inertia phases from the
engine side (engine torque integrated, less J_e x the engine's speed change, over the actual
force integrated), and the plant's own clutch torque over force is the truth it is checked against.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from dbc.enums import ShiftPhase
from hil.testing.metrics import shift_events
from hil.rig.runner import run_lockstep
from hil.rig.scenario import load_scenario, scenario_from_dict
from plant.params import load_params
from tcm import laws
from tcm.calibration import load_calibration
from tcm.adaptation import AdaptWindow

CAL = load_calibration()
GRABBY = {"clutch.mu_static": "0.48", "clutch.mu_coulomb": "0.36"}     # +20 % on both facings
WEAK = {"clutch.mu_static": "0.32", "clutch.mu_coulomb": "0.24"}       # -20 %


def _run(plant=None, **cal):
    return run_lockstep(load_scenario("case1"), load_params().with_overrides(plant or {}), load_calibration(cal))


def _truth_ratio(tr, c):
    """The plant's own torque over force of clutch ``c`` where the TCM learns (slipping alone, in a
    launch or an inertia phase), over the TCM's calibrated k-factor."""
    f, torque = tr[f"force_c{c}_n"], tr[f"torque_c{c}_nm"]
    slip = tr["engine_rpm"] - tr[f"input{c}_rpm"]
    a = CAL.adaptation
    m = ((f > a.min_force_n) & (np.abs(slip) > a.min_slip_rpm) & (tr[f"force_c{3 - c}_n"] < a.max_other_force_n)
         & np.isin(tr["shift_phase"], [ShiftPhase.LAUNCH, ShiftPhase.INERTIA]))
    assert m.sum() > 20, f"C{c}: too few frames to judge by ({m.sum()})"
    return float(np.sum(torque[m]) / np.sum(f[m])) / CAL.clutch.torque_per_force_slip_nm_n


def test_the_law_measures_the_k_factor_filters_it_and_bounds_it():
    k = CAL.clutch.torque_per_force_slip_nm_n
    a = CAL.adaptation
    # 0.1 s at 1000 N transmitting 1.2 x k x 1000 N m: measured ratio 1.2
    r = laws.friction_ratio_step(1.0, 1.2 * k * 1000.0 * 0.1, 1000.0 * 0.1, 0.1, CAL)
    assert r == pytest.approx(1.0 + 0.2 * (1.0 - math.exp(-0.1 / a.time_constant_s)), rel=1e-12)
    r = 1.0
    for _ in range(200):                                    # 20 s of such windows: it gets there
        r = laws.friction_ratio_step(r, 1.2 * k * 100.0, 100.0, 0.1, CAL)
    assert r == pytest.approx(1.2, rel=1e-9)
    assert laws.friction_ratio_step(1.0, 10.0 * k * 100.0, 100.0, 100.0, CAL) == a.ratio_max
    assert laws.friction_ratio_step(1.0, 0.1 * k * 100.0, 100.0, 100.0, CAL) == a.ratio_min
    # the learned ratio scales both k-factors: slipping and static (clamp force)
    assert laws.force_for_torque_n(66.0, 1.0, CAL, 1.2) == pytest.approx(1000.0 / 1.2)
    assert laws.clamp_force_n(200.0, CAL, 1.2) == pytest.approx(laws.clamp_force_n(200.0, CAL) / 1.2)


def test_a_window_integrates_by_trapezoids():
    w = AdaptWindow(1.0, 300.0, 300.0, 100.0, 1000.0)
    w.add(290.0, 110.0, 1200.0, 0.01)
    w.add(280.0, 120.0, 1400.0, 0.01)
    assert w.duration_s == pytest.approx(0.02)
    assert w.torque_int_nm_s == pytest.approx(0.01 * (105.0 + 115.0))
    assert w.force_int_n_s == pytest.approx(0.01 * (1100.0 + 1300.0))
    assert (w.omega_start_rad_s, w.omega_last_rad_s) == (300.0, 280.0)


@pytest.mark.parametrize("plant,name", [(None, "as calibrated"), (GRABBY, "+20 %"), (WEAK, "-20 %")])
def test_the_learned_ratio_is_the_plants_friction(plant, name):
    """Case 1: the launch alone (2 s of C1 slipping) brings C1's ratio within 3 % of the plant's
    truth; C2 slips only in the 1-2 and 3-4 inertia phases (0.6 s), and gets most of the way."""
    r = _run(plant)
    s = r.tcm.controller.adaptation.s
    truth = [_truth_ratio(r.trace, 1), _truth_ratio(r.trace, 2)]
    assert s.adapted_s[0] > 1.5 and s.adapted_s[1] > 0.4, s.adapted_s
    assert s.friction_ratio[0] == pytest.approx(truth[0], abs=0.03), (name, s.friction_ratio, truth)
    start = CAL.adaptation.initial_ratio_c2
    assert abs(s.friction_ratio[1] - truth[1]) < 0.4 * abs(start - truth[1]) + 0.02, (name, s.friction_ratio, truth)


def _shift_12(tr):
    return next(s for s in shift_events(tr) if (s["from_gear"], s["to_gear"]) == (1, 2))


@pytest.fixture(scope="module")
def nominal_12():
    return _shift_12(_run().trace)


def test_a_grabby_clutch_without_adaptation_slows_the_1_2(nominal_12):
    """The shift the adaptation is for: the TCM's k-factors of a new clutch on facings 20 %
    grabbier, and the 1-2 takes longer (0.75 s against 0.62). It used to fight itself as well
    (negative off-going torque, 1.02 s): the release's floor counted the engine's torque, not the
    clutch's, and the grabby facing's static friction held the off-going clutch locked the
    longer. Since the floor counts what the clutch carries, that part is gone."""
    s12 = _shift_12(_run(GRABBY, **{"adaptation.enabled": "false"}).trace)
    assert s12["duration_s"] > 1.15 * nominal_12["duration_s"], (s12, nominal_12)


def test_learned_ratios_carried_to_the_next_drive_give_a_clean_1_2(nominal_12):
    """A production TCM keeps what it learned: the next drive starts from it (initial_ratio_*),
    and its 1-2 on the grabby clutch is clean and as quick as on the calibrated one, within 10 %;
    what the first drive learned is also kept, not unlearned."""
    first = _run(GRABBY).tcm.controller.adaptation.s.friction_ratio
    r = _run(GRABBY, **{"adaptation.initial_ratio_c1": str(first[0]), "adaptation.initial_ratio_c2": str(first[1])})
    s12 = _shift_12(r.trace)
    assert not s12["negative_offgoing_torque"], s12
    assert s12["duration_s"] == pytest.approx(nominal_12["duration_s"], rel=0.10), (s12, nominal_12)
    truth = _truth_ratio(r.trace, 2)
    assert r.tcm.controller.adaptation.s.friction_ratio[1] == pytest.approx(truth, abs=0.03)


def test_no_learning_without_its_signals_or_when_disabled():
    """Disabled: the ratios stay at their start values. The engine frame lost for the whole
    launch (limp-home, no slip control): nothing is learned from the substitutes."""
    r = _run(**{"adaptation.enabled": "false", "adaptation.initial_ratio_c1": "1.1"})
    assert r.tcm.controller.adaptation.s.friction_ratio == [1.1, 1.0] and r.tcm.controller.adaptation.s.adapted_s == [0.0, 0.0]
    sc = scenario_from_dict({"name": "lost_engine", "duration_s": 4.0, "app_pct": [[0.0, 0.0], [0.5, 80.0]],
                             "faults": [{"message": "ECM_EngineData", "kind": "drop", "start_s": 0.0}]})
    r = run_lockstep(sc, load_params(), load_calibration())
    assert r.tcm.controller.adaptation.s.adapted_s == [0.0, 0.0] and r.tcm.controller.adaptation.s.friction_ratio == [1.0, 1.0]


def test_the_learned_ratios_are_reported_and_carry_over_as_printed():
    """summary.json's tcm_adaptation, the line `dct-hil run` prints and the sweep's metrics say what
    the TCM learned; the printed --set options start a TCM from exactly that."""
    from hil.testing.summary import format_adaptation, run_summary
    from hil.tools.sweep import run_metrics
    r = _run(GRABBY)
    s = r.tcm.controller.adaptation.s
    adapt = run_summary(r, load_params())["tcm_adaptation"]
    assert adapt == {f"c{h + 1}": {"ratio": round(s.friction_ratio[h], 4), "learned_s": round(s.adapted_s[h], 2)}
                     for h in (0, 1)}
    line = format_adaptation(adapt)
    sets = dict(opt.removeprefix("tcm.").split("=") for opt in line.split("--set ")[1:] for opt in [opt.strip()])
    cal = load_calibration(sets)
    assert [cal.adaptation.initial_ratio_c1, cal.adaptation.initial_ratio_c2] == [adapt["c1"]["ratio"], adapt["c2"]["ratio"]]
    m = run_metrics(r)
    assert (m["friction_ratio_c1"], m["friction_ratio_c2"]) == (adapt["c1"]["ratio"], adapt["c2"]["ratio"])
    assert format_adaptation(None) is None


def test_a_locked_clutch_is_never_clamped_for_more_friction_than_calibrated():
    """A ratio learned upwards (a grabby facing, or an engine-torque signal that reads high) lowers
    the slipping force for a torque, but a locked clutch keeps the calibrated clamp: a wrong
    estimate must not let it slip. A ratio below 1 raises the clamp."""
    from tcm.controller import TcmController
    from tcm.inputs import TcmInputs
    inp = TcmInputs(t_s=0.0, torque_engine_nm=150.0, torque_demand_nm=150.0)
    forces = {}
    for r in (0.8, 1.0, 1.3):
        c = TcmController(load_calibration({"adaptation.initial_ratio_c1": str(r)}))
        forces[r] = (c.shift._clamp_target(inp, 1), c.adaptation.force_for_torque(1, 60.0, 1.0))
    assert forces[1.3][0] == forces[1.0][0] and forces[0.8][0] == pytest.approx(forces[1.0][0] / 0.8)
    assert forces[1.3][1] == pytest.approx(forces[1.0][1] / 1.3)


@pytest.mark.parametrize("over,needle", [
    ({"adaptation.initial_ratio_c1": "0"}, "initial_ratio_c1: must be within"),
    ({"adaptation.initial_ratio_c2": "1.5"}, "initial_ratio_c2: must be within"),
    ({"adaptation.ratio_min": "0"}, "ratio_min: must be > 0"),
    ({"adaptation.time_constant_s": "-1"}, "time_constant_s: must be > 0"),
    ({"adaptation.min_window_s": "0.2"}, "min_window_s: must not exceed"),
    ({"clutch.torque_per_force_slip_nm_n": "0"}, "torque_per_force_slip_nm_n: must be > 0"),
])
def test_a_calibration_the_adaptation_cannot_run_with_is_refused(over, needle):
    """A zero k-factor or ratio would divide by zero in the 10 ms cycle: refused when loaded, with
    the name, not as a traceback from the middle of a drive."""
    from tcm.calibration import CalibrationError
    with pytest.raises(CalibrationError, match=needle):
        load_calibration(over)
