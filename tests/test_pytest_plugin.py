"""The dct-hil pytest plugin as a TCM engineer uses it in their own repository (pytester), the
scenario builder, and the assertions' failure messages."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET
from importlib.metadata import entry_points

import numpy as np
import pytest

from hil.testing.plugin import RT_LOST
from hil.rig.scenario import load_scenario
from hil.testing import HilAssertion, LaunchLimits, Rig, ScenarioBuilder, ShiftLimits

from test_realtime import GROUP, NETNS_SKIP, _in_netns

pytest_plugins = ["pytester"]


def test_registered_through_the_pytest11_entry_point():
    eps = [ep for ep in entry_points(group="pytest11") if ep.name == "dct_hil"]
    assert eps and eps[0].value == "hil.testing.plugin"


# ---- scenario builder ---------------------------------------------------------------------------
def test_builder_profiles_hold_and_ramp():
    b = (ScenarioBuilder("b", duration_s=20).pedal(1.0, 50, ramp_s=0.5).pedal(10.0, 0.0)
         .brake(11.0, 40, ramp_s=0.2).grade(0.0, 0.05).lever(15.0, "N").tip(3.0, "up"))
    s = b.build()
    assert s(0.5).app == 0.0 and s(1.25).app == pytest.approx(0.25) and s(5.0).app == pytest.approx(0.5)
    assert s(10.0).app == 0.0 and s(11.1).brake == pytest.approx(0.2) and s(12).brake == pytest.approx(0.4)
    assert s(0).grade_rad == pytest.approx(0.05) and s(14.9).lever.name == "D" and s(15).lever.name == "N"
    assert s(3.05).tip_up and not s(3.2).tip_up
    with pytest.raises(ValueError, match="before the last one"):
        ScenarioBuilder().pedal(5, 10).pedal(4, 20)


def test_builder_to_toml_is_a_scenario_file_dct_hil_runs(tmp_path):
    b = (ScenarioBuilder("roundtrip", duration_s=12).pedal(0.5, 80, ramp_s=0.2).lever(10, "N")
         .fault("ECM_EngineData", "stuck_at", start_s=5.0, end_s=6.0, signal="EngineSpeed", value=2000.0))
    p = tmp_path / "s.toml"
    p.write_text(b.to_toml())
    a, c = b.build(), load_scenario(str(p))
    for t in np.linspace(0, 12, 97):
        assert a(t) == c(t)
    assert c.faults == a.faults and c.faults[0].signal == "EngineSpeed"


def test_builder_errors_are_the_scenario_file_errors():
    from hil.rig.scenario import ScenarioError
    with pytest.raises(ScenarioError, match="app_pct value 120.0"):
        ScenarioBuilder().pedal(1, 120).build()
    with pytest.raises(ScenarioError, match="faults\\[0\\]"):
        ScenarioBuilder().fault("NoSuchMessage", "drop", start_s=1).build()


# ---- the drive and its assertions -------------------------------------------------------------
@pytest.fixture(scope="module")
def drive():
    return Rig().run(ScenarioBuilder("short_case1", duration_s=9).pedal(0.5, 80))


def test_expect_shift_and_its_failure_message(drive):
    s = drive.expect_shift(1, 2, within_s=6)
    assert s["kind"] == "power_on_upshift" and 3.5 < s["t_start_s"] < 5.0
    drive.expect_shift(2, 3, after_s=s["t_start_s"])
    with pytest.raises(HilAssertion, match=r"expected shift 3-4 after 0 s; shifts seen: shift 1-2 at 4\.\d\d s"):
        drive.expect_shift(3, 4)
    with pytest.raises(HilAssertion, match="expected shift 1-2 between 0 s and 2 s"):
        drive.expect_shift(1, 2, within_s=2)
    with pytest.raises(HilAssertion, match="a power_off_upshift 1-2"):
        drive.expect_shift(1, 2, kind="power_off_upshift")
    drive.expect_shifts([(1, 2), (2, 3)])
    with pytest.raises(HilAssertion, match="expected shifts 1-2, saw 1-2 2-3|expected shifts 1-2 saw"):
        drive.expect_shifts([(1, 2)])


def test_shift_quality_message_names_the_shift_and_its_figures(drive):
    drive.check_shift_quality(ShiftLimits(max_duration_s=0.8, no_negative_offgoing_torque=True))
    with pytest.raises(HilAssertion) as e:
        drive.check_shift_quality(ShiftLimits(max_duration_s=0.3, max_jerk_m_s3=5.0))
    msg = str(e.value)
    assert "2 shift(s) outside the shift-quality limits" in msg
    assert "shift 1-2 at 4." in msg and "power_on_upshift" in msg
    assert "duration 0.6" in msg and "> max 0.3 s" in msg and "> max 5 m/s^3" in msg
    # limits by kind leave the others alone
    drive.check_shift_quality(ShiftLimits(max_duration_s=0.01, kinds=("power_off_downshift",)))


def test_signal_predicates_on_trace_and_bus(drive):
    drive.expect_always(lambda s: s["engine_rpm"] < 6800, what="no over-rev")
    t = drive.expect_eventually(lambda s: s["v_kmh"] > 50, what="50 km/h")
    assert 4.0 < t < 9.0
    # the DBC's EngineSpeed on the bus agrees with the plant's engine speed (one frame, 0.25 rpm steps)
    bus, plant = drive.signal("EngineSpeed")[10:], drive.signal("engine_rpm")[10:]
    assert np.nanmax(np.abs(bus - plant)) < 60.0
    assert drive.at("CurrentGear", 8.9) == drive.at("gear", 8.9) == 3
    with pytest.raises(HilAssertion, match=r"expected v below 30 km/h to hold: false first at t=\d\.\d\d s .*v_kmh=3"):
        drive.expect_always(lambda s: s["v_kmh"] < 30, what="v below 30 km/h")
    with pytest.raises(HilAssertion, match="expected reverse within 0-9 s: it never held"):
        drive.expect_eventually(lambda s: s["gear"] == 7, within=(0, 9), what="reverse")
    with pytest.raises(KeyError, match="did you mean EngineSpeed"):
        drive.signal("EngineSped")


def test_no_shift_while(drive):
    drive.expect_no_shift(during=(0.0, 3.0))
    drive.expect_no_shift(while_=lambda s: s["v_kmh"] > 90)
    with pytest.raises(HilAssertion, match="expected no shift in 0-9 s: shift 1-2"):
        drive.expect_no_shift(during=(0.0, 9.0))
    with pytest.raises(HilAssertion, match="expected no shift while the pedal is down: shift 1-2"):
        drive.expect_no_shift(while_=lambda s: s["app_pct"] > 50, what="while the pedal is down")


def test_launch_quality_passes_ours_and_fails_a_slammed_clutch(drive):
    """Our launch keeps the plugin's default launch limits; the same drive with a final approach
    that still closes at 6000 rpm/s from 150 rpm of slip on (a slammed clutch) fails them, and the
    message names the launch and its lock jerk."""
    from hil.testing.plugin import DEFAULT_LAUNCH_LIMITS
    limits = LaunchLimits(**DEFAULT_LAUNCH_LIMITS)
    lc = drive.expect_launch(within_s=1.0)
    assert lc is drive.launches[0] and lc["gear"] == 1 and lc["lock_jerk_m_s3"] < 15.0
    drive.check_launch_quality(limits)
    with pytest.raises(HilAssertion, match=r"launch in 1 at 0\.\d\d s from 0\.\d km/h \(1\.\d+ s, .*\): "
                                           r"duration 1\.\d+ s > max 1 s"):
        drive.check_launch_quality(LaunchLimits(max_duration_s=1.0))
    with pytest.raises(HilAssertion, match="expected a launch between 1 s and 2 s; launches seen: launch in 1 at 0.5"):
        drive.expect_launch(after_s=1.0, within_s=1.0)
    slam = Rig().run(ScenarioBuilder("slam", duration_s=5).pedal(0.5, 50),
                     launch__close_end_rate_rpm_s="6000", launch__close_near_rpm="150")
    with pytest.raises(HilAssertion, match=r"(?s)1 launch\(es\) outside .*: lock jerk \d\d\.\d+ m/s\^3 > max 20 m/s\^3"):
        slam.check_launch_quality(limits)


def test_launch_limits_need_a_launch_to_check():
    """A drive without a launch fails the launch check instead of passing it unchecked; rolling
    re-engagements (lever N to D at 22 km/h) are launches the TCM runs, left out by max_v_start_kmh."""
    still = Rig().run(ScenarioBuilder("no_pedal", duration_s=2).brake(0.0, 100))
    assert still.launches == []
    with pytest.raises(HilAssertion, match="no launch to check .*launches seen: none"):
        still.check_launch_quality(LaunchLimits(max_lock_jerk_m_s3=20.0))
    d = Rig().run("lever_pnd")
    rolling = [lc for lc in d.launches if lc["v_start_kmh"] > 10.0]
    assert len(d.launches) == 2 and len(rolling) == 1 and rolling[0]["gear"] == 2
    with pytest.raises(HilAssertion, match="1 launch"):
        d.check_launch_quality(LaunchLimits(max_duration_s=3.0, max_v_start_kmh=1.0))   # the first: 3.5 s
    with pytest.raises(HilAssertion, match="no launch to check"):
        d.check_launch_quality(LaunchLimits(max_duration_s=3.0, max_v_start_kmh=1.0), launches=rolling)


def test_a_shift_given_up_for_neutral_is_not_a_bad_shift():
    """lever_pnd: the 2-3 under way when the lever goes to N is `interrupted`; the quality check
    passes over it and expect_shift finds the 2-3 done after D comes back."""
    d = Rig().run("lever_pnd")
    kinds = [(s["from_gear"], s["to_gear"], s["kind"]) for s in d.shifts]
    assert kinds[1] == (2, 3, "interrupted") and kinds[2][:2] == (2, 3), kinds
    d.check_shift_quality(ShiftLimits(max_duration_s=1.0, kinds=("interrupted", "power_off_upshift")))
    s23 = d.expect_shift(2, 3)
    assert s23["kind"] == "power_off_upshift" and s23["t_start_s"] > 13.0
    assert "interrupted: given up at 10.5" in d._shift_list()


# ---- the plugin in a user's repository ------------------------------------------------------------
USER_TESTS = textwrap.dedent("""
    from hil.testing import ShiftLimits

    def test_passes(rig, scenario):
        scenario.duration_s = 6.0
        rig.run(scenario.pedal(0.5, 80)).expect_shift(1, 2, within_s=5)

    def test_fails_on_a_shift(rig, scenario):
        scenario.duration_s = 6.0
        d = rig.run(scenario.pedal(0.5, 80))
        d.check_shift_quality(ShiftLimits(max_duration_s=0.2))

    def test_limits_fixture(shift_limits, launch_limits, preselection_limits):
        assert shift_limits.max_duration_s == 0.5 and shift_limits.kinds == ("power_on_upshift",)
        assert launch_limits.max_lock_jerk_m_s3 == 12.0 and launch_limits.min_engine_rpm == 700.0
        assert preselection_limits.max_jerk_m_s3 == 25.0 and preselection_limits.max_duration_s is None
""")


def test_plugin_writes_artifacts_of_failing_drives_next_to_the_junit_xml(pytester):
    pytester.makepyfile(test_user=USER_TESTS)
    pytester.makefile(".toml", limits='max_duration_s = 0.5\nkinds = ["power_on_upshift"]\n'
                                     '[launch]\nmax_lock_jerk_m_s3 = 12.0\n'
                                     '[preselection]\nmax_jerk_m_s3 = 25.0\n')
    res = pytester.runpytest("-p", "no:cacheprovider", "--junitxml=reports/junit.xml", "--hil-limits=limits.toml")
    res.assert_outcomes(passed=2, failed=1)
    out = res.stdout.str()
    assert "shift 1-2 at 4." in out and "duration 0.6" in out and "> max 0.2 s" in out
    assert "dct-hil artifacts" in out
    root = pytester.path / "reports" / "hil-artifacts"
    dirs = [p for p in root.iterdir()]
    assert len(dirs) == 1 and "test_fails_on_a_shift" in dirs[0].name          # passing tests leave nothing
    run = next(dirs[0].iterdir())
    for name in ("trace.csv", "can.log", "summary.json", "scenario.toml", "plot.png"):
        assert (run / name).stat().st_size > 0, name
    assert json.loads((run / "summary.json").read_text())["shifts"][0]["from_gear"] == 1
    assert load_scenario(str(run / "scenario.toml")).duration_s == 6.0
    xml = ET.parse(pytester.path / "reports" / "junit.xml")
    props = {p.get("name"): p.get("value") for p in xml.iter("property")}
    assert props["hil_artifacts"] == str(dirs[0])


def test_plugin_launch_limits_file_errors_are_usage_errors(pytester):
    pytester.makepyfile(test_l="def test_l(launch_limits):\n    pass\n")
    pytester.makefile(".toml", bad='[launch]\nmax_lock_jerk = 12.0\n', flat='launch = 3\n')
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-limits=bad.toml")
    assert res.ret != 0 and "[launch]" in res.stderr.str() + res.stdout.str()
    assert "max_lock_jerk" in res.stderr.str() + res.stdout.str()
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-limits=flat.toml")
    assert res.ret != 0 and "'launch' must be a table" in res.stderr.str() + res.stdout.str()


def test_a_failing_tests_report_names_the_tcms_worst_silence():
    """The plugin's "TCM silent" text: only silences of the TCM's own (cause tcm), the worst named."""
    from types import SimpleNamespace
    from hil.testing.plugin import tcm_went_quiet
    eps = [{"t_s": 2.18, "gap_ms": 156.9, "messages": ["TCM_ClutchCmd", "TCM_Status"], "cause": "tcm"},
           {"t_s": 4.0, "gap_ms": 900.0, "messages": ["TCM_ClutchCmd"], "cause": "injected fault"},
           {"t_s": 5.33, "gap_ms": 160.6, "messages": ["TCM_ClutchCmd"], "cause": "tcm"}]
    d = SimpleNamespace(scenario=SimpleNamespace(name="drive"),
                        summary={"realtime": {"tcm_silences": {"min_gap_cycles": 2.5, "episodes": eps}}})
    text = tcm_went_quiet([d])
    assert text.startswith("drive: the TCM went quiet on the bus 2 time(s) for more than 2.5 cycles")
    assert "worst: 161 ms after t=5.33 s, TCM_ClutchCmd)" in text
    d.summary["realtime"]["tcm_silences"]["episodes"] = eps[1:2]
    assert tcm_went_quiet([d]) is None
    assert tcm_went_quiet([SimpleNamespace(scenario=d.scenario, summary={})]) is None      # lockstep


def test_plugin_artifacts_always_and_explicit_dir(pytester):
    pytester.makepyfile(test_user=USER_TESTS)
    res = pytester.runpytest("-p", "no:cacheprovider", "-k", "test_passes", "--hil-artifacts=art",
                             "--hil-artifacts-always")
    res.assert_outcomes(passed=1)
    assert list((pytester.path / "art").glob("*/*/trace.csv"))


def test_plugin_options_reach_the_rig(pytester):
    pytester.makepyfile(test_opts="""
        def test_opts(rig):
            assert rig.calibration == {"shift.torque_phase_s": "0.2"}
            assert rig.params == {"vehicle.mass_kg": "1600"}
            assert rig.mode == "lockstep, our TCM"
    """)
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-set", "tcm.shift.torque_phase_s=0.2",
                             "--hil-set", "plant.vehicle.mass_kg=1600")
    res.assert_outcomes(passed=1)


def test_ours_only_tests_skip_with_their_reason_on_an_external_tcm(pytester):
    """A test marked ours_only runs on our TCM and is skipped, naming why, under --tcm-command;
    the skip comes before any drive, so no TCM process is started (the command does not exist)."""
    pytester.makepyfile(test_mine="""
        import pytest

        @pytest.mark.ours_only("reads our TCM's adaptation")
        def test_ours(rig):
            assert rig.mode == "lockstep, our TCM"

        def test_any(rig):
            assert rig.tcm_command == "./no-such-tcm"
    """)
    res = pytester.runpytest("-p", "no:cacheprovider", "-rs", "-k", "ours")
    res.assert_outcomes(passed=1)
    res = pytester.runpytest("-p", "no:cacheprovider", "-rs", "--tcm-command", "./no-such-tcm")
    res.assert_outcomes(passed=1, skipped=1)
    res.stdout.fnmatch_lines(["SKIPPED*needs our TCM, not the external './no-such-tcm': reads our TCM's adaptation"])


def test_the_published_suites_ours_only_tests_skip_on_an_external_tcm(pytester):
    """The suite's tests that need our TCM (a live drive; RefuseReason's timing) skip with their
    reasons under --tcm-command, and only those: the rest are collected to run."""
    res = pytester.runpytest("-p", "no:cacheprovider", "--pyargs", "hil.suite", "-rs", "-k", "fourth or refusal",
                             "--tcm-command", "./no-such-tcm")
    res.assert_outcomes(skipped=2)
    res.stdout.fnmatch_lines(["*needs our TCM*a live drive (rig.live)*", "*needs our TCM*RefuseReason*"],
                             consecutive=False)
    import hil.suite.test_tcm_suite as suite
    marked = sorted(n for n, f in vars(suite).items()
                    if n.startswith("test_") and any(m.name == "ours_only" for m in getattr(f, "pytestmark", [])))
    assert marked == ["test_kickdown_from_fourth_when_it_gets_there", "test_reverse_refusal_is_reported_on_tcm_status"]


def test_tcm_overrides_with_an_external_tcm_are_a_usage_error(pytester):
    pytester.makepyfile(test_x="def test_x(rig):\n    pass\n")
    res = pytester.runpytest("-p", "no:cacheprovider", "--tcm-command", "./no-such-tcm",
                             "--hil-set", "tcm.shift.torque_phase_s=0.2")
    assert res.ret == pytest.ExitCode.USAGE_ERROR
    assert "tcm.* overrides are our TCM's calibration" in res.stderr.str()
    res = pytester.runpytest("-p", "no:cacheprovider", "--tcm-command", "./no-such-tcm",
                             "--hil-set", "plant.vehicle.mass_kg=1600")
    res.assert_outcomes(passed=1)


def test_rig_calibration_override_changes_the_drive():
    sc = ScenarioBuilder("cal", duration_s=6).pedal(0.5, 80)
    rig = Rig()
    base = rig.run(sc).expect_shift(1, 2)
    slow = rig.run(sc, shift__torque_phase_s="0.3").expect_shift(1, 2)
    assert slow["duration_s"] > base["duration_s"] + 0.05
    assert len(rig.drives) == 2


def _suite_in_netns(tmp_path, *args, timeout=300):
    return _in_netns([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--pyargs", "hil.suite",
                      "--hil-interface", "udp_multicast", "--hil-channel", GROUP, f"--rootdir={tmp_path}", *args],
                     timeout=timeout)


@pytest.mark.skipif(NETNS_SKIP is not None, reason=NETNS_SKIP or "")
def test_published_suite_against_an_external_tcm_in_virtual_time(tmp_path):
    """The suite run as a TCM engineer runs it against theirs: our TCM as an external command, in
    virtual time (the default with --tcm-command) on udp_multicast inside a private network
    namespace (two of its tests). Virtual time: no retry for a loaded machine is needed."""
    cmd = f"{sys.executable} -m hil tcm --virtual-time -q"
    r = _suite_in_netns(tmp_path, "-k", "full_load or lost_engine", "--tcm-command", cmd)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "2 passed" in r.stdout
    assert f"dct-hil rig: virtual time, external TCM {cmd!r} on udp_multicast {GROUP}" in r.stdout


@pytest.mark.slow
@pytest.mark.skipif(NETNS_SKIP is not None, reason=NETNS_SKIP or "")
def test_whole_published_suite_against_an_external_tcm_in_virtual_time(tmp_path):
    """All of it (python -m pytest -m slow): our TCM as an external process passes what it passes
    in lockstep; the tests that need our TCM itself are skipped with their reason, not failed."""
    cmd = f"{sys.executable} -m hil tcm --virtual-time -q"
    r = _suite_in_netns(tmp_path, "-rs", "--tcm-command", cmd, timeout=1200)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert " failed" not in r.stdout


def test_rig_modes_and_the_report_header(pytester):
    pytester.makepyfile("""
        def test_mode(rig):
            assert rig.mode == "virtual time, our TCM as a process on udp_multicast 239.74.163.9"
            assert rig.in_virtual_time
    """)
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-virtual-time", "--hil-interface", "udp_multicast",
                             "--hil-channel", "239.74.163.9")
    res.assert_outcomes(passed=1)
    res.stdout.fnmatch_lines(["dct-hil rig: virtual time, our TCM as a process on udp_multicast 239.74.163.9"])
    assert Rig(tcm_command="./c_tcm vcan0", interface="socketcan", channel="vcan0").mode == \
        "virtual time, external TCM './c_tcm vcan0' on socketcan vcan0"
    assert Rig(tcm_command="x", realtime=True, interface="socketcan", channel="vcan0").mode.startswith("real time")
    with pytest.raises(ValueError, match="real time or in virtual time"):
        Rig(realtime=True, virtual_time=True)
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-virtual-time", "--hil-realtime")
    assert res.ret != 0


def test_profile_interpolation_agrees_with_numpy_including_steps():
    """Scenario profiles are interpolated in pure Python (np.interp is slow per scalar): same values."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        n = int(rng.integers(1, 8))
        ts = np.sort(rng.choice(np.arange(0.0, 10.0, 0.5), n))        # repeated times are steps
        vs = rng.uniform(0, 100, n)
        sc = ScenarioBuilder("i", duration_s=10).build()
        sc._prof["app"] = (ts.tolist(), vs.tolist())
        for t in np.concatenate([rng.uniform(-1, 11, 50), ts]):
            assert sc._at("app", float(t)) == float(np.interp(t, ts, vs))


# ---- live drives: wait on the bus, then act ------------------------------------------------------
def test_live_drive_waits_on_the_bus_and_acts():
    rig = Rig()
    with rig.live(ScenarioBuilder("live")) as live:
        live.pedal(40, ramp_s=0.3)
        t3 = live.run_until(lambda s: s["CurrentGear"] == 3, timeout_s=20, what="3rd gear")
        assert live.value("CurrentGear") == 3 == live.value("gear")           # bus and trace agree
        assert abs(live.value("EngineSpeed") - live.value("engine_rpm")) < 60
        live.pedal(0, ramp_s=0.2).brake(50, ramp_s=0.3)
        t_stop = live.run_until(lambda s: s["v_kmh"] < 0.3, timeout_s=20, what="a stop")
        live.run_for(1.0)
    d = live.drive
    assert rig.drives == [d] and d.t[-1] == pytest.approx(t_stop + 1.0, abs=0.011)
    s23 = d.expect_shift(2, 3)
    assert s23["t_start_s"] < t3                          # 3rd reported after the decision
    assert d.expect_eventually(lambda s: s["brake_pct"] > 0) > t3    # the brake came after the wait
    # the drive as a time-based scenario gives the same drive again
    again = rig.run(d.builder)
    assert np.array_equal(again.trace["gear"], d.trace["gear"])
    assert np.array_equal(again.trace["engine_rpm"], d.trace["engine_rpm"])


def test_live_wait_timeout_says_what_and_the_values():
    with pytest.raises(HilAssertion, match=r"waited from 0.00 s for 6th gear: not within 3 s; at 3.00 s: CurrentGear=1"):
        with Rig().live(ScenarioBuilder("slow")) as live:
            live.pedal(10)
            live.run_until(lambda s: s["CurrentGear"] == 6, timeout_s=3, what="6th gear")
    assert live.drive is not None and live.drive.t[-1] == pytest.approx(3.0, abs=0.011)  # kept for the artifacts
    with pytest.raises(ValueError, match="live drives step the TCM"):
        Rig(tcm_command="./my_tcm", interface="socketcan", channel="vcan0").live()


def test_live_drive_artifacts_on_failure(pytester):
    pytester.makepyfile(test_live="""
        def test_live_fails(rig, scenario):
            with rig.live(scenario) as live:
                live.pedal(30)
                live.run_until(lambda s: s["CurrentGear"] == 5, timeout_s=2, what="5th")
    """)
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-artifacts=art")
    res.assert_outcomes(failed=1)
    assert "waited from 0.00 s for 5th" in res.stdout.str()
    assert list((pytester.path / "art").glob("*/*/plot.png")) and list((pytester.path / "art").glob("*/*/scenario.toml"))


def test_plugin_preselection_limits_file_errors_are_usage_errors(pytester):
    pytester.makepyfile(test_p="def test_p(preselection_limits):\n    assert preselection_limits.max_jerk_m_s3 is None\n")
    pytester.makefile(".toml", bad='[preselection]\nmax_jerk = 12.0\n', flat='preselection = 3\n')
    res = pytester.runpytest("-p", "no:cacheprovider")
    res.assert_outcomes(passed=1)                          # no file: nothing checked
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-limits=bad.toml")
    assert res.ret != 0 and "[preselection]" in res.stderr.str() + res.stdout.str()
    assert "max_jerk" in res.stderr.str() + res.stdout.str()
    res = pytester.runpytest("-p", "no:cacheprovider", "--hil-limits=flat.toml")
    assert res.ret != 0 and "'preselection' must be a table" in res.stderr.str() + res.stdout.str()


def test_the_published_suite_fails_a_synchronizer_too_weak_to_preselect_in_time(pytester):
    """hil.suite's preselection test passes our TCM (CI runs the suite) and fails a drive whose
    synchronizers take over a second per change: the plant's cone torque at a tenth of its
    40 N m (a worn cone, or a fork force a TCM set far too low), naming a change that took too long."""
    res = pytester.runpytest("-p", "no:cacheprovider", "--pyargs", "hil.suite", "-k", "preselections",
                             "--hil-set", "plant.gearbox.sync_torque_nm=4")
    res.assert_outcomes(failed=1)
    out = res.stdout.str()
    assert "preselection(s) outside the limits" in out and "> max 1 s" in out, out


def test_a_drives_plant_overrides_and_their_artifact_drive_it_again(tmp_path):
    """``rig.run(sc, plant={...})`` changes the plant of that drive only (on top of the rig's
    overrides); the artifacts' run.txt is the dct-hil command that drives it again, and it does:
    the same shifts."""
    sc = ScenarioBuilder("grabby", duration_s=6.0).pedal(0.5, 80)
    rig = Rig(params={"vehicle.mass_kg": "1500"})
    grabby = rig.run(sc, plant={"clutch.mu_static": 0.48, "clutch.mu_coulomb": 0.36},
                     adaptation__enabled="false")
    plain = rig.run(sc, adaptation__enabled="false")
    assert grabby.result.plant.powertrain.params["clutch.mu_coulomb"] == 0.36
    assert plain.result.plant.powertrain.params["clutch.mu_coulomb"] == 0.30     # this drive only
    assert grabby.shifts[0]["duration_s"] > plain.shifts[0]["duration_s"], (grabby.shifts, plain.shifts)
    out = tmp_path / "art"
    grabby.write_artifacts(out)
    cmd = (out / "run.txt").read_text().split()
    assert cmd[:3] == ["dct-hil", "run", "scenario.toml"]
    assert cmd[3:] == ["--set", "plant.vehicle.mass_kg=1500", "--set", "plant.clutch.mu_static=0.48",
                       "--set", "plant.clutch.mu_coulomb=0.36", "--set", "tcm.adaptation.enabled=false"]
    subprocess.run([sys.executable, "-m", "hil", *cmd[1:], "--out", str(out / "again")], cwd=out, check=True,
                   capture_output=True, timeout=120)
    again = json.loads((out / "again" / "summary.json").read_text())
    assert again["shifts"] == grabby.summary["shifts"]


def test_the_scenario_builders_docstring_examples_hold():
    import doctest

    import hil.rig.builder
    result = doctest.testmod(hil.rig.builder)
    assert result.attempted > 0 and result.failed == 0
