"""The TCM's scalar table lookup (tcm.calibration.interp) against numpy.interp, bit for bit, on
every 1-D table of the shipped calibration; and table axes that cannot be looked up refused."""
from __future__ import annotations

import math
import random

import numpy as np
import pytest

from tcm.calibration import CalibrationError, interp, load_calibration

CAL = load_calibration()


def tables():
    """(name, axis, values) of every table the TCM looks up by pedal position."""
    out = []
    for sec in ("schedule", "schedule_sport"):
        t = getattr(CAL, sec)
        for kind in ("up_kmh", "down_kmh"):
            for i, row in enumerate(getattr(t, kind)):
                out.append((f"{sec}.{kind}[{i}]", t.app_pct, row))
    out.append(("launch.target_speed_rpm", CAL.launch.target_app_pct, CAL.launch.target_speed_rpm))
    out.append(("shift.inertia_time_s", CAL.shift.inertia_app_pct, CAL.shift.inertia_time_s))
    return out


@pytest.mark.parametrize("name,xp,fp", tables(), ids=[t[0] for t in tables()])
def test_interp_is_numpy_interp_bit_for_bit(name, xp, fp):
    rnd = random.Random(name)
    xs = [rnd.uniform(-20.0, 120.0) for _ in range(2000)] + [float(x) for x in xp]
    xs += [math.nextafter(float(x), -math.inf) for x in xp] + [math.nextafter(float(x), math.inf) for x in xp]
    xs += [-math.inf, math.inf, 0.0, -0.0, 100.0]
    ref = np.interp(np.array(xs), np.asarray(xp, float), np.asarray(fp, float))
    got = np.array([interp(x, xp, fp) for x in xs])
    assert got.tobytes() == ref.tobytes(), [(x, a, b) for x, a, b in zip(xs, got, ref) if a != b][:5]
    assert math.isnan(interp(math.nan, xp, fp)) and math.isnan(float(np.interp(math.nan, xp, fp)))
    assert all(type(interp(x, xp, fp)) is float for x in xs[:50])


@pytest.mark.parametrize("axis", ["schedule.app_pct", "launch.target_app_pct", "shift.inertia_app_pct"])
def test_a_table_axis_that_is_not_increasing_is_refused(axis):
    xp = list(load_calibration().flat[axis])
    xp[1], xp[2] = xp[2], xp[1]
    with pytest.raises(CalibrationError, match="strictly increasing"):
        load_calibration({axis: xp})
    xp = list(load_calibration().flat[axis])
    xp[1] = xp[0]
    with pytest.raises(CalibrationError, match=axis.replace(".", r"\.")):
        load_calibration({axis: xp})


def test_interp_steps_where_an_x_repeats():
    """A repeated x is a step (the rig's scenario profiles use interp too): before it the old
    value, from it on the new one -- and still numpy.interp's bits everywhere."""
    xp, fp = [0.0, 2.0, 5.0, 5.0, 8.0, 8.0, 10.0], [0.0, 30.0, 30.0, 80.0, 80.0, 10.0, 0.0]
    assert interp(math.nextafter(5.0, 0.0), xp, fp) == 30.0 and interp(5.0, xp, fp) == 80.0
    assert interp(8.0, xp, fp) == 10.0 and interp(9.0, xp, fp) == 5.0
    rnd = random.Random(5)
    xs = [rnd.uniform(-1.0, 11.0) for _ in range(5000)] + xp
    ref = np.interp(np.array(xs), np.array(xp), np.array(fp))
    assert np.array([interp(x, xp, fp) for x in xs]).tobytes() == ref.tobytes()


@pytest.mark.parametrize("value", [2.5, 0, 7, "two"])
def test_a_gear_in_the_calibration_is_a_forward_gear(value):
    with pytest.raises(CalibrationError, match=r"limp\.launch_gear"):
        load_calibration({"limp.launch_gear": value})


def test_a_gear_override_is_an_int():
    g = load_calibration({"limp.launch_gear": "1"}).limp.launch_gear
    assert g == 1 and type(g) is int
