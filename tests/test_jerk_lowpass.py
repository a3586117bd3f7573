"""The low-passed jerk of hil.testing.metrics: its filter against scipy's, and what it is for (a figure
that small changes of the drive do not throw about, where the 10 ms jerk's ringing does)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from hil.testing.limits import LaunchLimits, ShiftLimits
from hil.testing.lowpass import butter2_lowpass, filtfilt_lowpass
from hil.testing.metrics import JERK_LOWPASS_HZ, shift_events


@pytest.mark.parametrize("fc_hz", [2.0, JERK_LOWPASS_HZ, 30.0])
def test_the_filter_is_scipys_butterworth_run_forward_and_back(fc_hz):
    (b0, b1, b2), (a1, a2) = butter2_lowpass(fc_hz, 100.0)
    b, a = butter(2, fc_hz, fs=100.0)
    assert np.allclose([b0, b1, b2], b, rtol=1e-12) and np.allclose([1.0, a1, a2], a, rtol=1e-12)
    rng = np.random.default_rng(7)
    sos = butter(2, fc_hz, fs=100.0, output="sos")
    for n in (10, 11, 37, 400):                         # 10: the shortest either takes (odd padding of 9)
        x = np.cumsum(rng.normal(size=n)) + 5.0 * np.sin(np.arange(n) * 0.9)
        assert np.allclose(filtfilt_lowpass(x, fc_hz, 100.0), sosfiltfilt(sos, x), rtol=0.0, atol=1e-10)
    with pytest.raises(ValueError, match="more than 9 samples"):
        filtfilt_lowpass(np.zeros(9), fc_hz, 100.0)


def test_ringing_at_a_lock_stays_out_of_the_low_passed_jerk_a_step_does_not():
    """A hand-made 1-2 (0.4 s from the decision to the lock at 0.5 s): the acceleration steps up by
    1 m/s^2 over 50 ms at the lock, then rings at 25 Hz (the shafts). The 10 ms jerk is the
    ringing's; the low-passed one is the step's, and with the ringing gone it stays."""
    n = 120
    i = np.arange(n)
    t = 0.01 * i
    step = np.clip((i - 50) / 5.0, 0.0, 1.0)
    ring = np.where(i >= 50, 0.6 * np.sin(2 * np.pi * 25.0 * (t - 0.5)) * np.exp(-(t - 0.5) / 0.1), 0.0)

    def trace(accel):
        return {"t_s": t, "gear": np.where(i < 50, 1, 2), "target_gear": np.where(i < 10, 1, 2),
                "accel_m_s2": accel, "v_kmh": np.full(n, 20.0),
                "locked_c1": (i < 10).astype(int), "locked_c2": (i >= 50).astype(int),
                "force_c1_n": np.where(i < 30, 600.0, 0.0), "force_c2_n": np.where(i >= 20, 800.0, 0.0),
                "torque_c1_nm": np.where(i < 30, 40.0, 0.0), "torque_c2_nm": np.where(i >= 20, 40.0, 0.0),
                "torque_c1_min_nm": np.where(i < 30, 40.0, 0.0), "torque_c2_min_nm": np.where(i >= 20, 40.0, 0.0),
                "engine_torque_nm": np.full(n, 40.0),
                "friction_energy_c1_j": np.zeros(n), "friction_energy_c2_j": np.zeros(n)}

    (clean,) = shift_events(trace(1.0 + step))
    (rung,) = shift_events(trace(1.0 + step + ring))
    assert clean["max_abs_jerk_m_s3"] == pytest.approx(20.0, abs=0.5)       # 1 m/s^2 in 50 ms
    assert rung["max_abs_jerk_m_s3"] > 3.0 * clean["max_abs_jerk_m_s3"]     # the ringing's
    assert 5.0 < clean["max_abs_jerk_lp_m_s3"] < 20.0                        # the step, smoothed
    assert rung["max_abs_jerk_lp_m_s3"] == pytest.approx(clean["max_abs_jerk_lp_m_s3"], rel=0.15)
    assert ShiftLimits(max_jerk_lp_m_s3=1.0).violations(rung) == \
        [f"low-passed jerk {rung['max_abs_jerk_lp_m_s3']:g} m/s^3 > max 1 m/s^3"]
    assert ShiftLimits(max_jerk_lp_m_s3=100.0).violations(rung) == []


def test_case1_low_passed_jerks_hold_still_when_the_clutch_friction_moves_a_little(runs_mu):
    """2.5 % more clutch friction: the 10 ms jerk of some shift of case1 moves by several m/s^3
    (its lock rings differently; 1-2 37.5 -> 44.9, 4-5 16.8 -> 19.9), the low-passed one of every
    shift by less than 5 % of itself (1-2 35.4 -> 36.6, the most: the torque phase starts from the
    force the off-going broke loose at, and that force is the friction's; the others move by
    under 1.5 %). A limit on it does not flake."""
    base, more = runs_mu(0.40), runs_mu(0.41)
    pairs = list(zip(base.shifts, more.shifts, strict=True))
    assert len(pairs) == 4
    assert max(abs(a["max_abs_jerk_m_s3"] - b["max_abs_jerk_m_s3"]) for a, b in pairs) > 5.0
    for a, b in pairs:
        assert abs(a["max_abs_jerk_lp_m_s3"] - b["max_abs_jerk_lp_m_s3"]) < 0.05 * a["max_abs_jerk_lp_m_s3"], (a, b)
        assert a["max_abs_jerk_lp_m_s3"] <= a["max_abs_jerk_m_s3"] + 1.0
    lc = base.launches[0]
    assert lc["max_abs_jerk_lp_m_s3"] is not None and lc["max_abs_jerk_lp_m_s3"] <= lc["max_abs_jerk_m_s3"] + 1.0
    assert LaunchLimits(max_jerk_lp_m_s3=0.1).violations(lc) == \
        [f"low-passed jerk {lc['max_abs_jerk_lp_m_s3']:g} m/s^3 > max 0.1 m/s^3"]


@pytest.fixture(scope="module")
def runs_mu():
    from hil.rig.scenario import load_scenario
    from hil.testing import Rig
    cache = {}

    def run(mu):
        if mu not in cache:
            cache[mu] = Rig().run(load_scenario("case1"), plant={"clutch.mu_static": mu})
        return cache[mu]
    return run
