"""replay-tcm: recorded plant-side frames into a TCM, its frames compared with the recording.

The reference logs in tests/data/reference were made by our own runs (tests/data/reference/make.sh);
replaying them into our TCM must give the recorded TCM frames byte for byte. A calibration
change, a lost message in the log or a jittered real-time recording must be reported as the
module documents.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.logs.io import read_frames, write_frames
from hil.testing.replay_compare import _window_diff
from hil.testing.replay_tcm import ShiftEvent, match_shifts, replay_tcm, split_log, status_shifts
from hil.rig.runner import run_lockstep
from hil.rig.scenario import load_scenario
from tcm.calibration import load_calibration

from test_realtime import GROUP, NETNS_SKIP, _in_netns

REF = Path(__file__).parent / "data" / "reference"
REFS = sorted(p.name[: -len(".log.gz")] for p in REF.glob("*.log.gz"))
REGEN = "regenerate with: sh tests/data/reference/make.sh (after checking the change is intended)"


def test_reference_logs_exist():
    assert set(REFS) >= {"ref_launch_upshifts", "ref_downshifts"}
    for name in REFS:
        assert (REF / f"{name}.toml").is_file(), f"{name}: the scenario that made the log is missing"
        assert (REF / f"{name}.log.gz").stat().st_size < 200_000, "keep the reference logs small"


@pytest.mark.parametrize("name", REFS)
def test_reference_replays_byte_identical_into_our_tcm(name):
    r = replay_tcm(REF / f"{name}.log.gz")
    assert r.passed, "\n".join(r.failures) + "\n" + REGEN
    assert r.replayed_tcm_frames == r.recorded_tcm_frames
    assert r.identical_frames == r.recorded_tcm_frames
    assert r.first_divergence is None
    assert len(r.recorded_shifts) >= 2
    assert [(s.from_gear, s.to_gear) for s in r.recorded_shifts] == [(s.from_gear, s.to_gear) for s in r.replayed_shifts]
    assert all(m["ok"] and m["start_diff_s"] == 0 and m["duration_diff_s"] == 0 for m in r.shift_matches)


@pytest.mark.parametrize("name", REFS)
def test_reference_log_is_what_its_scenario_gives_today(name):
    """The committed log is today's closed loop: same frames, same bytes, same times."""
    res = run_lockstep(load_scenario(str(REF / f"{name}.toml")))
    ref = read_frames(REF / f"{name}.log.gz")
    assert len(res.log) == len(ref), REGEN
    ids = np.array([m.arbitration_id for m in res.log], dtype=np.uint32)
    data = np.array([list(m.data) for m in res.log], dtype=np.uint8)
    t = np.array([m.timestamp for m in res.log])
    assert np.array_equal(ids, ref.can_id), REGEN
    assert np.array_equal(data, ref.data[:, :8]), REGEN
    assert np.allclose(t, ref.t, atol=1e-6), REGEN


def test_split_by_dbc_sender():
    fr = read_frames(REF / "ref_launch_upshifts.log.gz")
    plant, tcm = split_log(fr)
    assert len(plant) + len(tcm) == len(fr)
    assert set(np.unique(fr.can_id[tcm]).tolist()) == {0x80, 0xB0, 0x1A0}
    assert not set(np.unique(fr.can_id[plant]).tolist()) & {0x80, 0xB0, 0x1A0}


def test_calibration_change_is_caught_with_first_divergence_and_shift_figures():
    """A longer torque phase: the TCM's clutch commands change from the first torque phase on."""
    cal = load_calibration({"shift.torque_phase_s": "0.25"})
    r = replay_tcm(REF / "ref_launch_upshifts.log.gz", cal=cal)
    assert not r.passed
    first = r.first_divergence
    s12 = r.recorded_shifts[0]
    assert (s12.from_gear, s12.to_gear) == (1, 2)
    assert first["message"] == "TCM_ClutchCmd" and first["signal"].startswith("ClutchForceC")
    assert s12.t_start_s < first["t_s"] < s12.t_start_s + 0.3     # inside the 1-2 torque phase
    assert abs(first["recorded"] - first["replayed"]) > first["tolerance"]
    assert r.identical_frames < r.recorded_tcm_frames
    longer = [m for m in r.shift_matches if m["duration_diff_s"] and m["duration_diff_s"] > 0]
    assert longer, r.shift_matches
    assert any("ClutchForceC" in f for f in r.failures)


def test_unchanged_calibration_value_is_not_a_divergence():
    cal = load_calibration({"shift.torque_phase_s": str(load_calibration().shift.torque_phase_s)})
    assert replay_tcm(REF / "ref_launch_upshifts.log.gz", cal=cal).passed


def test_lost_engine_frames_in_the_log_change_the_tcm(tmp_path):
    """ECM_EngineData missing for 0.5 s in the log: the TCM flags it (as it did not in the recording)."""
    fr = read_frames(REF / "ref_launch_upshifts.log.gz")
    rel = fr.t - fr.t0
    keep = ~((fr.can_id == 0x100) & (rel >= 3.0) & (rel < 3.5))
    path = tmp_path / "lost_ecm.blf"
    write_frames(fr.select(np.flatnonzero(keep)), path)
    r = replay_tcm(path)
    assert not r.passed
    flagged = [d for d in r.divergences if d["signal"] == "FaultEngineData"]
    assert flagged and 3.0 < flagged[0]["t_s"] <= 3.1          # 3 cycles: the DBC timeout
    assert r.first_divergence["t_s"] > 3.0


def test_jittered_real_time_recording_replays_exactly(tmp_path):
    """As `dct-hil record` stores a real-time drive: plant frames 0-2 ms late, the TCM's 3-6 ms after
    the 10 ms slot. Our TCM steps at the recorded TCM times and hears the same frames in each cycle."""
    fr = read_frames(REF / "ref_launch_upshifts.log.gz")
    rng = np.random.default_rng(7)
    plant, tcm = split_log(fr)
    t = fr.t.copy() + 1_700_000_000.0                # wall-clock timestamps as a recorder writes them
    t[plant] += rng.uniform(0.0, 0.002, len(plant))
    t[tcm] += rng.uniform(0.003, 0.006, len(tcm))
    fr.t = t
    order = np.argsort(fr.t, kind="stable")
    path = tmp_path / "jittered.asc"
    write_frames(fr.select(order), path)
    r = replay_tcm(path)
    assert r.passed, r.failures
    assert r.identical_frames == r.recorded_tcm_frames


def test_status_shifts_and_matching():
    t = np.arange(12) * 0.01
    cur = np.array([1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3])
    tgt = np.array([1, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 4])
    sh = status_shifts(t, cur, tgt)
    assert [(s.from_gear, s.to_gear, s.t_start_s, s.duration_s) for s in sh] == \
        [(1, 2, 0.01, 0.03), (2, 3, 0.06, 0.02), (3, 4, 0.11, None)]
    rec = [ShiftEvent(1, 2, 1.0, 0.6), ShiftEvent(2, 3, 3.0, 0.6)]
    ok, fail = match_shifts(rec, [ShiftEvent(1, 2, 1.02, 0.62), ShiftEvent(2, 3, 3.0, 0.6)], 0.05)
    assert not fail and all(m["ok"] for m in ok)
    _, fail = match_shifts(rec, [ShiftEvent(1, 2, 1.0, 0.70)], 0.05)
    assert any("lasts +100 ms" in f for f in fail) and any("no replayed 2-3" in f for f in fail)
    _, fail = match_shifts(rec[:1], [ShiftEvent(1, 2, 1.0, 0.6), ShiftEvent(2, 1, 2.0, 0.3)], 0.05)
    assert fail == ["extra shift 2-1 at 2.000 s in the replay"]


def test_time_tolerance_enum_and_continuous():
    t_rec = np.array([0.0, 0.01, 0.02, 0.03])
    t_rep = t_rec + 0.01                                   # the replay is one cycle late
    ramp = np.array([0.0, 100.0, 200.0, 300.0])
    assert np.all(_window_diff(t_rec, ramp, t_rep, ramp, 0.0, True)[1:] == 100.0)
    assert np.all(_window_diff(t_rec, ramp, t_rep, ramp, 0.015, True) == 0.0)
    gear = np.array([1.0, 1.0, 2.0, 2.0])
    other = np.array([1.0, 3.0, 3.0, 2.0])
    # the enum must take the recorded value itself within the window, not pass between values
    d = _window_diff(t_rec, gear, t_rep, other, 0.015, False)
    assert d[1] == 0.0 and d[2] == 1.0
    assert np.isinf(_window_diff(t_rec, gear, np.array([]), np.array([]), 0.0, False)).all()


# ---- the command ------------------------------------------------------------------------------
def test_cli_pass_and_fail_exit_codes_and_json(tmp_path, capsys):
    ref = str(REF / "ref_launch_upshifts.log.gz")
    assert main(["replay-tcm", ref]) == 0
    out = capsys.readouterr().out
    assert "first divergence: none" in out and out.rstrip().endswith("PASS")
    js = tmp_path / "r.json"
    log = tmp_path / "replayed.log"
    assert main(["replay-tcm", ref, "--set", "tcm.shift.torque_phase_s=0.25", "--json", str(js), "-o", str(log)]) == 1
    out = capsys.readouterr().out
    assert "first divergence: t=4." in out and "FAIL" in out
    doc = json.loads(js.read_text())
    assert doc["passed"] is False and doc["first_divergence"]["message"] == "TCM_ClutchCmd"
    assert {"shift_matches", "divergences", "recorded_shifts", "tolerances"} <= set(doc)
    assert len(read_frames(log)) == doc["replayed_tcm_frames"]
    # a looser tolerance on the forces turns only those findings off
    assert main(["replay-tcm", ref, "--set", "tcm.shift.torque_phase_s=0.25", "--tol", "ClutchForceC1Setpoint=5000",
                 "--tol", "ClutchForceC2Setpoint=5000"]) == 1
    assert "ClutchForceC" not in "".join(l for l in capsys.readouterr().out.splitlines() if l.startswith("FAIL:"))


@pytest.mark.parametrize("argv, needle", [
    (["--tol", "Nope=1"], "--tol 'Nope=1'"),
    (["--tol", "ClutchForceC1Setpoint=-1"], ">= 0"),
    (["--set", "plant.vehicle.mass_kg=1500"], "replay-tcm has no plant"),
    (["--interface", "socketcan"], "for an external TCM"),
    (["--tcm-command", "true"], "--tcm-command needs --interface"),
    (["--tcm-command", "true", "-i", "virtual", "-c", "x"], "crosses processes"),
    (["--time-tol-s", "-0.1"], "--time-tol-s must be >= 0"),
])
def test_cli_bad_options(argv, needle, capsys):
    assert main(["replay-tcm", str(REF / "ref_launch_upshifts.log.gz"), *argv]) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_cli_unusable_logs(tmp_path, capsys):
    assert main(["replay-tcm", str(tmp_path / "missing.log")]) == 2
    assert "missing.log" in capsys.readouterr().err
    fr = read_frames(REF / "ref_launch_upshifts.log.gz")
    plant, tcm = split_log(fr)
    only_plant = tmp_path / "plant_only.log"
    write_frames(fr.select(plant), only_plant)
    assert main(["replay-tcm", str(only_plant)]) == 2
    assert "has no TCM frames" in capsys.readouterr().err
    only_tcm = tmp_path / "tcm_only.log"
    write_frames(fr.select(tcm), only_tcm)
    assert main(["replay-tcm", str(only_tcm)]) == 2
    assert "only TCM frames" in capsys.readouterr().err
    empty = tmp_path / "empty.log"
    empty.write_text("")
    assert main(["replay-tcm", str(empty)]) == 2
    assert "no CAN frames" in capsys.readouterr().err


def test_corrupt_lines_are_noted_and_the_rest_replayed(tmp_path, capsys):
    import gzip
    lines = gzip.decompress((REF / "ref_launch_upshifts.log.gz").read_bytes()).decode().splitlines()
    lines.insert(100, "(0.5) vcan0 garbage")
    p = tmp_path / "corrupt.log"
    p.write_text("\n".join(lines) + "\n")
    assert main(["replay-tcm", str(p)]) == 0
    out = capsys.readouterr().out
    assert "note: " in out and "line 101" in out


@pytest.mark.realtime
@pytest.mark.skipif(NETNS_SKIP is not None, reason=NETNS_SKIP or "")
def test_an_external_tcm_held_still_is_reported_quiet(tmp_path):
    """The same replay with our TCM held by SIGSTOP for 100 ms every 4 s (as a firmware that misses
    its cycle would be): the report lists the silences, cause `tcm`, and says so in its notes."""
    js = tmp_path / "stall.json"
    tcm = f"{sys.executable} -m hil tcm --status-interval 0"
    cmd = f"sh -c '{tcm} & p=$!; while kill -0 $p 2>/dev/null; do sleep 4; kill -STOP $p; sleep 0.1; kill -CONT $p; done'"
    r = _in_netns([sys.executable, "-m", "hil", "replay-tcm", str(REF / "ref_launch_upshifts.log.gz"),
                   "--tcm-command", cmd, "-i", "udp_multicast", "-c", GROUP, "--json", str(js)], timeout=120)
    assert r.returncode in (0, 1), r.stderr
    doc = json.loads(js.read_text())
    own = [q for q in doc["tcm_silences"] if q["cause"] == "tcm" and q["gap_ms"] >= 95.0]
    assert own and all(q["gap_ms"] < 1000.0 and "TCM_ClutchCmd" in q["messages"] for q in own), doc["tcm_silences"]
    assert any("the TCM went quiet" in n for n in doc["notes"]), doc["notes"]


@pytest.mark.realtime
@pytest.mark.skipif(NETNS_SKIP is not None, reason=NETNS_SKIP or "")
def test_external_tcm_process_in_real_time_on_udp_multicast(tmp_path):
    """Our TCM started as an external command (`python -m hil tcm`), the log played in real time on
    udp_multicast inside a private network namespace: the shifts match and the report passes at the
    external-TCM tolerances. A run whose player the machine held off the CPU beyond the receivers'
    timeouts (``replay_late_max_ms`` > 20), or whose TCM (ours, which does not stall by itself)
    went quiet for more than its 30 ms timeouts, is no verdict on the TCM: once more, then skip (it
    failed 2 times in 7 local full-suite runs, and once in 4 with a CPU hog, on code that passed
    alone)."""
    cmd = f"{sys.executable} -m hil tcm --status-interval 0"
    for attempt in range(2):
        js = tmp_path / f"ext{attempt}.json"
        r = _in_netns([sys.executable, "-m", "hil", "replay-tcm", str(REF / "ref_launch_upshifts.log.gz"),
                       "--tcm-command", cmd, "-i", "udp_multicast", "-c", GROUP, "--json", str(js)], timeout=120)
        assert r.returncode in (0, 1), r.stderr
        doc = json.loads(js.read_text())
        stalled = [q for q in doc["tcm_silences"] if q["gap_ms"] > 30.0]
        if doc["passed"] or (doc["replay_late_max_ms"] <= 20.0 and not stalled):
            break
    else:
        pytest.skip(f"the machine held the player or the TCM off the CPU in both runs (player "
                    f"{doc['replay_late_max_ms']} ms late at worst; TCM silences {stalled[:2]}): "
                    f"{doc['failures'][:2]}")
    seen = f"{doc['failures']}; notes: {doc['notes']}"
    assert doc["tcm"].startswith("external:")
    assert [m["pair"] for m in doc["shift_matches"]] == ["1-2", "2-3"], seen
    assert all(m["ok"] for m in doc["shift_matches"]), (doc["shift_matches"], seen)
    assert doc["replayed_tcm_frames"] >= 0.95 * doc["recorded_tcm_frames"], seen
    assert doc["passed"], seen
