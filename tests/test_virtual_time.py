"""Virtual time: a TCM process in lockstep with the plant over udp_multicast, each drive in a private
network namespace of its own (the frames cannot leave it, and drives side by side never share a
channel). Nothing here depends on the wall clock: the TCM timeout is set far beyond any stall of a
loaded machine, except where a TCM that never answers is the point."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.rig.buses import netns_argv
from hil.rig.faults import Fault
from hil.rig.runner import run_lockstep
from hil.rig.scenario import load_scenario, parse_scenario
from hil.rig.virtual_time import VirtualTimeError
from hil.rig.vt_run import VtOptions, run_virtual_time
from hil.testing.metrics import summarize
from plant.params import load_params
from test_realtime import needs_netns

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
#: far beyond a stall of this machine under load: these tests judge behaviour, never the wall clock
PATIENT = "60"


pytestmark = needs_netns          # the same skip logic as the other udp_multicast tests

SHORT = textwrap.dedent("""\
    name = "case1_12s"
    description = "case 1 cut at 12 s: launch, 1-2 and 2-3"
    duration_s = 12.0
    app_pct = [[0.0, 0.0], [0.5, 80.0]]
    lever = [[0.0, "D"]]
""")


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    path = tmp_path_factory.mktemp("vt") / "case1_12s.toml"
    path.write_text(SHORT, encoding="utf-8")
    return path


def _netns(argv, timeout=180, shell=False):
    argv = ["sh", "-c", argv] if shell else [str(a) for a in argv]
    return subprocess.run(netns_argv(argv), capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def _run_vt(scenario, out, *extra, timeout=180):
    r = _netns([PY, "-m", "hil", "run", str(scenario), "--virtual-time", "-i", "udp_multicast",
                "--out", str(out), *extra], timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-2000:]
    return json.loads((out / "summary.json").read_text()), r


def _shifts(summary):
    return [(s["from_gear"], s["to_gear"], s["t_start_s"]) for s in summary["shifts"]]


@pytest.fixture(scope="module")
def first(short, tmp_path_factory):
    """case1_12s with our TCM as a process in virtual time: (out dir, summary, stdout)."""
    out = tmp_path_factory.mktemp("vt") / "a"
    s, r = _run_vt(short, out, "--tcm-timeout", PATIENT)
    return out, s, r.stdout


def test_our_tcm_as_a_process_twice_byte_identical_and_as_lockstep(short, first, tmp_path):
    out_a, a, stdout = first
    _run_vt(short, tmp_path / "b", "--tcm-timeout", PATIENT)
    for f in ("can.log", "trace.csv"):
        assert (out_a / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    vt = a["virtual_time"]
    assert vt["ticks"] == 1201 and vt["acks_missed"] == [] and vt["tcm_absent_ticks"] == 0
    assert vt["protocol_errors"]["ack_e2e_errors"] == {} and vt["protocol_errors"]["acks_of_other_ticks"] == 0
    assert vt["tcm_process"]["ticks_run"] == 1201 and vt["tcm_process"]["rc"] == 0
    assert a["frames"]["errors"] == 0
    assert "virtual time on udp_multicast" in stdout
    # the same shifts as our TCM in this process, in lockstep: one tick later at most (the plant's
    # frames start in tick 1 of virtual time)
    ref = summarize(run_lockstep(parse_scenario(SHORT, str(short))).trace)
    got, want = _shifts(a), [(s["from_gear"], s["to_gear"], s["t_start_s"]) for s in ref["shifts"]]
    assert [g[:2] for g in got] == [w[:2] for w in want] == [(1, 2), (2, 3)]
    for g, w in zip(got, want):
        assert abs(g[2] - w[2]) <= 0.0101, (got, want)
    assert a["launch"] is not None and abs(a["launch"]["duration_s"] - ref["launch"]["duration_s"]) <= 0.02
    # the log is simulated time: one clock and one ack per tick, in the order of the protocol
    lines = (out_a / "can.log").read_text().splitlines()
    assert lines[0].startswith("(0.000000) vcan0 6F0#") and lines[1].startswith("(0.000000) vcan0 6F1#")
    assert sum(" 6F0#" in ln for ln in lines) == sum(" 6F1#" in ln for ln in lines) == 1201


def test_plant_and_tcm_started_apart_give_the_bytes_of_run(short, first, tmp_path):
    """`dct-hil plant --virtual-time` and `dct-hil tcm --virtual-time` as two commands (here the plant
    first: the handshake makes the order irrelevant) give what `dct-hil run --virtual-time` gives."""
    out = tmp_path / "apart"
    script = (f"{PY} -m hil plant --virtual-time -i udp_multicast --scenario {short} --out {out} "
              f"--tcm-timeout {PATIENT} & P=$!; sleep 1; "
              f"{PY} -m hil tcm --virtual-time -i udp_multicast -q & T=$!; wait $P; rc=$?; kill $T; wait $T; exit $rc")
    r = _netns(script, shell=True)
    assert r.returncode == 0, r.stderr[-3000:]
    for f in ("can.log", "trace.csv"):
        assert (out / f).read_bytes() == (first[0] / f).read_bytes(), f


def test_a_tcm_that_dies_meets_the_fail_safe_in_simulated_time(short, tmp_path):
    """Our TCM told to stop after 3 s of simulated time: the rig reports the tick it missed and that
    the process had exited, waits no more, and the plant opens the clutches within 3 cycles."""
    cmd = f"{PY} -m hil tcm --virtual-time -q --duration 3"
    s, r = _run_vt(short, tmp_path / "d", "--tcm-command", cmd, "--tcm-timeout", PATIENT)
    vt = s["virtual_time"]
    assert vt["ticks"] == 1201
    assert len(vt["acks_missed"]) == 1
    miss = vt["acks_missed"][0]
    assert miss["tick"] == 301 and miss["tcm_process_exited"] is True
    assert set(miss["missing"]) == {"TCM_SimAck", "TCM_ClutchCmd", "TCM_Status", "TCM_TorqueRequest"}
    assert miss["waited_s"] < 5.0          # it did not wait the timeout out: the process had exited
    assert vt["tcm_absent_ticks"] == 1200 - 300
    lost = [e for e in s["plant_events"] if e["kind"] == "tcm_commands_lost"]
    assert lost and 3.0 < lost[0]["t_s"] <= 3.05, lost
    assert "tick 301" in r.stdout and "the TCM process had exited" in r.stdout


def test_an_ack_with_a_bad_crc_is_reported_and_never_skips_a_tick(short, tmp_path):
    cmd = f"{PY} {ROOT / 'tests' / 'vt_tcms.py'} bad_crc_ack"
    s, r = _run_vt(short, tmp_path / "c", "--tcm-command", cmd, "--tcm-timeout", PATIENT)
    vt = s["virtual_time"]
    assert vt["ticks"] == 1201 and vt["acks_missed"] == [] and vt["tcm_absent_ticks"] == 0
    assert vt["protocol_errors"]["ack_e2e_errors"] == {"checksum": 1201}
    assert "protocol errors: TCM_SimAck E2E" in r.stdout
    assert s["launch"] is None and s["shifts"] == []          # it never commanded: the car stands


def test_no_tcm_on_the_bus_is_a_clear_error(tmp_path):
    r = _netns([PY, "-m", "hil", "plant", "--virtual-time", "-i", "udp_multicast", "--scenario", "case1",
                "--out", str(tmp_path / "x"), "--wait-timeout", "1.5"], timeout=60)
    assert r.returncode == 2
    assert "no TCM acknowledged HIL_SimClock(0)" in r.stderr and "Traceback" not in r.stderr


def test_a_tcm_that_misses_a_tick_is_marked_absent_and_back(short, tmp_path):
    """A TCM that leaves tick 200 unacknowledged: one wait of --tcm-timeout, reported with what was
    missing; then ticks go on without waiting until its next ack, and it is present again."""
    cmd = f"{PY} {ROOT / 'tests' / 'vt_tcms.py'} skip:200"
    s, r = _run_vt(short, tmp_path / "q", "--tcm-command", cmd, "--tcm-timeout", "0.5")
    vt = s["virtual_time"]
    assert vt["ticks"] == 1201
    assert [m["tick"] for m in vt["acks_missed"]] == [200]
    assert vt["acks_missed"][0]["missing"][0] == "TCM_SimAck" and vt["acks_missed"][0]["tcm_process_exited"] is False
    assert [e["kind"] for e in vt["events"]] == ["tcm_absent", "tcm_back"]
    assert 1 <= vt["tcm_absent_ticks"] < 100
    assert "tick 200 (t=2.00 s): missing TCM_SimAck" in r.stdout


def test_faults_on_the_clock_are_refused(tmp_path):
    scn = load_scenario("case1")
    scn.faults = [Fault(message="HIL_SimClock", kind="drop", start_s=1.0, end_s=2.0)]
    cfg = {"interface": "udp_multicast", "channel": "239.74.163.2"}
    with pytest.raises(VirtualTimeError, match="HIL_SimClock: in virtual time"):
        run_virtual_time(scn, load_params(), cfg, tcm=None, opts=VtOptions())


def test_virtual_time_needs_a_bus_across_processes(tmp_path):
    r = subprocess.run([PY, "-m", "hil", "run", "case1", "--virtual-time", "-i", "virtual", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=60, cwd=ROOT, env=dict(os.environ))
    assert r.returncode == 2 and "crosses processes" in r.stderr and "Traceback" not in r.stderr


def _replay_vt(log, *extra):
    cmd = f"{PY} -m hil tcm --virtual-time -q"
    return _netns([PY, "-m", "hil", "replay-tcm", str(log), "--tcm-command", cmd, "-i", "udp_multicast",
                   "--virtual-time", *extra])


def test_replay_tcm_in_virtual_time_is_exact_on_a_virtual_time_recording(first):
    r = _replay_vt(first[0] / "can.log")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "TCM external, virtual time:" in r.stdout and "tolerances: time 0 ms" in r.stdout
    assert "first divergence: none" in r.stdout and r.stdout.rstrip().endswith("PASS")
    assert "not compared" not in r.stdout      # a virtual-time recording: every cycle compared


def test_replay_tcm_in_virtual_time_on_a_lockstep_recording(tmp_path):
    """A lockstep recording: every cycle but the first (the start-up tick's) compared at zero time
    tolerance; the shifts at the same times to the millisecond."""
    r = _replay_vt(ROOT / "tests" / "data" / "reference" / "ref_launch_upshifts.log.gz", "--json", tmp_path / "r.json")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert "the recording's first TCM cycle (t = 0) is not compared" in r.stdout
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["passed"] and not rep["divergences"] and rep["first_divergence"] is None
    assert [m["pair"] for m in rep["shift_matches"]] == ["1-2", "2-3"]
    assert all(abs(m["start_diff_s"]) < 1e-3 and abs(m["duration_diff_s"]) < 1e-3 for m in rep["shift_matches"])
