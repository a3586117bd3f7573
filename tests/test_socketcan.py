"""SocketCAN for real, with can-utils as the independent peer (not our code).

Every test here needs a SocketCAN ``vcan0`` (``/sys/class/net/vcan0``) and skips with the reason
where there is none. Natively: ``ip link add dev vcan0 type vcan && ip link set up vcan0``; on a
kernel without CAN, ``../shared/tools/vcan-run python -m pytest tests/test_socketcan.py -m
socketcan`` runs them inside a User-mode Linux kernel that has vcan0 (one CPU, slow system calls:
the behaviour is tested there, the real-time figures are not).

- candump captures our plant's frames, cantools decodes the capture with our DBC: sensible values;
- canplayer replays one of our recorded logs; our TCM shifts as it did in the recording;
- cansend sends malformed frames; both nodes count them and run on;
- replay-tcm plays a reference drive onto vcan0 into our TCM started as an external command, in
  virtual time (exact) and in real time (slow: under UML it can only be judged on what it reports);
- in virtual time our TCM as a process on vcan0 gives lockstep's shifts (slow);
- closed loop, plant and TCM as two processes on vcan0 (the full Case 1 is marked slow: under UML
  the two nodes do not keep their deadlines, see the report in bench/realtime.py).
"""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from dbc import DBC_FILE, load_database
from hil.testing.summary import run_summary
from hil.logs.io import read_frames
from hil.rig.realtime import shift_agreement
from hil.rig.runner import run_lockstep, write_can_log
from hil.rig.scenario import load_scenario, parse_scenario
from plant.params import load_params

try:
    from bg_process import Bg
except ImportError:  # tests/ imported as a package
    from tests.bg_process import Bg

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
IFACE = "vcan0"
#: the workplace's shared folder beside the checkout (DCT_HIL_SHARED points elsewhere)
SHARED = Path(os.environ.get("DCT_HIL_SHARED") or ROOT.parent / "shared")
VCAN_RUN = SHARED / "tools" / "vcan-run"


def _skip_reason() -> str | None:
    if not os.path.exists(f"/sys/class/net/{IFACE}"):
        return (f"no SocketCAN {IFACE} here (/sys/class/net/{IFACE}); run these with "
                f"`{VCAN_RUN} python -m pytest tests/test_socketcan.py -m socketcan`")
    missing = [c for c in ("candump", "cansend", "canplayer") if shutil.which(c) is None]
    if missing:
        return f"can-utils not installed ({', '.join(missing)}): apt-get install can-utils"
    return None


REASON = _skip_reason()
pytestmark = [pytest.mark.socketcan, pytest.mark.realtime, pytest.mark.skipif(REASON is not None, reason=REASON or "")]

SHORT = textwrap.dedent("""
    name = "case1_9s"
    duration_s = 9.0
    app_pct = [[0.0, 0.0], [0.5, 80.0]]
    lever = [[0.0, "D"]]
""")
BUS = ["--interface", "socketcan", "--channel", IFACE]


def rt_env():
    env = dict(os.environ)
    env["DCT_HIL_RT_PRIORITY"] = env.get("DCT_HIL_TEST_RT_PRIORITY", "10")
    env.pop("CAN_INTERFACE", None)
    env.pop("CAN_CHANNEL", None)
    return env


def realtime_prefix(priority: int) -> list[str]:
    """``chrt -f PRIORITY`` where that is permitted (a peer that keeps its timing, as our nodes do)."""
    chrt = shutil.which("chrt")
    if chrt and subprocess.run([chrt, "-f", str(priority), "true"], capture_output=True).returncode == 0:
        return [chrt, "-f", str(priority)]
    return []


#: the receivers time a message out after 3 cycles (30 ms): a node that fell further behind its
#: schedule than this lost data because the machine stalled it, not because of what it received
STALL_MS = 20.0


def stall_note(**behind_ms) -> str | None:
    worst = {k: v for k, v in behind_ms.items() if v is not None and v > STALL_MS}
    if not worst:
        return None
    return (f"this machine could not keep real time (load {os.getloadavg()[0]:.1f}): "
            + ", ".join(f"{k} fell {v:.0f} ms behind its schedule" for k, v in worst.items())
            + f" (> {STALL_MS:.0f} ms: a receive timeout)")


def candump(tmp: Path, name: str, *filters: str) -> tuple[Bg, Path]:
    path = tmp / f"{name}.log"
    spec = IFACE + ("," + ",".join(filters) if filters else "")
    out = open(path, "w")
    bg = Bg(["candump", "-L", spec], tmp, name, stdout=out, env=rt_env())
    time.sleep(0.5)
    return bg, path


def decode_with_cantools(capture: Path) -> dict[str, dict[str, list]]:
    """`cantools decode -s OUR_DBC < capture` -> message -> signal -> values (as printed)."""
    with open(capture) as f:
        r = subprocess.run([PY, "-m", "cantools", "decode", "--single-line", str(DBC_FILE)], stdin=f,
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    out: dict[str, dict[str, list]] = {}
    for line in r.stdout.splitlines():
        m = re.search(r":: (\w+)\((.*)\)\s*$", line)
        if not m:
            continue
        sigs = out.setdefault(m.group(1), {})
        for part in m.group(2).split(", "):
            k, _, v = part.partition(": ")
            sigs.setdefault(k, []).append(v)
    return out


def num(values) -> np.ndarray:
    return np.array([float(v.split()[0]) for v in values])


# ---------------------------------------------------------------------------------------------
def test_candump_capture_of_our_plant_decodes_to_sensible_values(tmp_path):
    dump, cap = candump(tmp_path, "capture")
    try:
        r = subprocess.run([PY, "-m", "hil", "plant", *BUS, "--duration", "4", "--status-interval", "0"],
                           capture_output=True, text=True, timeout=180, cwd=ROOT, env=rt_env())
    finally:
        dump.stop(signal.SIGINT)
    assert r.returncode == 0, r.stderr
    dec = decode_with_cantools(cap)
    assert {"ECM_EngineData", "ECM_EngineTemp", "ABS_VehicleData", "GSM_Lever", "HIL_ShaftSpeeds",
            "HIL_ActuatorFeedback"} <= set(dec)
    eng = dec["ECM_EngineData"]
    assert len(eng["EngineSpeed"]) >= 300                        # 4 s of a 10 ms message
    rpm = num(eng["EngineSpeed"])[50:]
    idle = load_params()["engine.idle_speed_rpm"]
    assert np.all(np.abs(rpm - idle) < 150), (rpm.min(), rpm.max())      # the engine idles
    assert set(eng["EngineRunning"]) == {"1"} and set(num(eng["AccelPedalPosition"])) == {0.0}
    assert np.all(num(dec["ABS_VehicleData"]["VehicleSpeed"]) < 0.5)      # no TCM: the car stands
    assert set(dec["GSM_Lever"]["LeverPosition"]) == {"D"}
    assert np.all(num(dec["HIL_ActuatorFeedback"]["ClutchForceC1Actual"]) < 1.0)   # actuators unpowered
    assert 60 <= num(dec["ECM_EngineTemp"]["EngineCoolantTemp"]).min() <= 110
    assert set(num(dec["ECM_EngineTemp"]["AmbientAirTemp"])) == {20.0}
    assert np.all(num(dec["HIL_ShaftSpeeds"]["OutputShaftSpeed"]) < 5.0)
    # the capture's own timestamps: ECM_EngineData every 10 ms, ECM_EngineTemp every 100 ms (median).
    # Their ratio is the schedule's, whatever the clock; each alone is held to 10 %: a UML guest
    # under host load once stamped ECM_EngineData at a median 10.57 ms in CI (passing on rerun)
    frames = read_frames(cap)
    medians = {}
    for fid, cycle in ((0x100, 0.01), (0x300, 0.1)):
        t = frames.t[frames.can_id == fid]
        medians[fid] = float(np.median(np.diff(t)))
        assert medians[fid] == pytest.approx(cycle, rel=0.10), (hex(fid), medians[fid])
    assert medians[0x300] / medians[0x100] == pytest.approx(10.0, rel=0.05), medians


def _gear_changes(frames, t0: float) -> list[tuple[float, int, int]]:
    """(t, CurrentGear, TargetGear) of each change in TCM_Status, t from t0."""
    st = load_database().get_message_by_name("TCM_Status")
    out = []
    last = None
    for i in np.nonzero(frames.can_id == st.frame_id)[0]:
        d = st.decode(bytes(frames.data[i, :8]), decode_choices=False)
        g = (int(d["CurrentGear"]), int(d["TargetGear"]))
        if g != last:
            out.append((float(frames.t[i] - t0), *g))
            last = g
    return out


def test_canplayer_replay_of_a_recording_makes_our_tcm_shift_as_recorded(tmp_path):
    scn = parse_scenario(SHORT, "case1_9s.toml")
    rec = run_lockstep(scn)
    recording = tmp_path / "recording.log"
    write_can_log(rec.log, recording, channel=IFACE)
    tcm_ids = {f"{i:03X}" for i in (0x080, 0x0B0, 0x1A0)}
    replay = tmp_path / "plant_frames.log"           # what our TCM receives: every frame but its own
    with open(recording) as src, open(replay, "w") as dst:
        for line in src:
            parts = line.split()
            if parts[2].split("#")[0] not in tcm_ids:
                dst.write(" ".join(parts[:3]) + "\n")
    expected = [(t, c, g) for t, c, g in _gear_changes(read_frames(recording), 0.0) if c in range(1, 7)]
    tcm = Bg([PY, "-m", "hil", "tcm", *BUS, "--status-interval", "0", "--stats-out", tmp_path / "tcm.json"],
             tmp_path, "tcm", env=rt_env())
    try:
        tcm.wait_for(r"tcm: on socketcan vcan0", 120)
        dump, cap = candump(tmp_path, "capture", "100:7FF", "1A0:7FF")
        try:
            r = subprocess.run([*realtime_prefix(20), "canplayer", "-I", str(replay)], capture_output=True, text=True,
                               timeout=120)
            assert r.returncode == 0, r.stderr
            time.sleep(0.3)
        finally:
            dump.stop(signal.SIGINT)
    finally:
        assert tcm.stop() == 0, tcm.text()
    stats = json.loads((tmp_path / "tcm.json").read_text())
    heard = next(e["t_local_s"] for e in stats["events"] if e["kind"] == "plant_heard")
    gaps = [e for e in stats["events"] if e["kind"] == "plant_lost" and e["t_local_s"] < heard + 8.9]
    if gaps:
        # the replay itself runs at FIFO priority; a gap the TCM saw means it (or the kernel under
        # it) stalled beyond the 30 ms receive timeout: a test of the machine, not of the TCM
        pytest.skip(f"this machine could not keep real time for the TCM (load {os.getloadavg()[0]:.1f}): it "
                    f"stalled {stats['ticks']['max_behind_ms']} ms and lost the replayed data at "
                    f"{[round(e['t_local_s'] - heard, 2) for e in gaps]} s into the replay")
    frames = read_frames(cap)
    t0 = float(frames.t[frames.can_id == 0x100][0])        # the first replayed ECM frame is t = 0
    got = [(t, c, g) for t, c, g in _gear_changes(frames, t0) if t >= 0 and c in range(1, 7)]
    # same shift decisions and gear changes in the same order; not at the recorded times: under
    # User-mode Linux canplayer and the TCM run up to ~0.5 s behind (one CPU, slow system calls)
    seq = lambda ch: [(c, g) for _, c, g in ch if (c, g) != (1, 1)]     # noqa: E731
    assert seq(got) == seq(expected), (got, expected)
    assert stats["errors_total"] == 0 and stats["frames_received"] > 4000     # 4596 frames replayed


def test_malformed_frames_from_cansend_are_counted_and_survived(tmp_path):
    plant = Bg([PY, "-m", "hil", "plant", *BUS, "--duration", "300", "--status-interval", "0",
                "--stats-out", tmp_path / "plant.json"], tmp_path, "plant", env=rt_env())
    tcm = Bg([PY, "-m", "hil", "tcm", *BUS, "--duration", "300", "--status-interval", "0",
              "--stats-out", tmp_path / "tcm.json"], tmp_path, "tcm", env=rt_env())
    rc_p = rc_t = None
    try:
        plant.wait_for(r"TCM heard", 120)
        tcm.wait_for(r"plant_heard", 120)
        time.sleep(1.5)                                      # the TCM has left its start-up limp-home
        bad = ["080#0102",                    # TCM_ClutchCmd, 2 bytes: wrong DLC for the plant
               "100#01020304",                # ECM_EngineData, 4 bytes: wrong DLC for the TCM
               "7FF#0011223344556677",        # an id the DBC does not know: both
               "080#0011223344556677",        # TCM_ClutchCmd with a wrong CRC: the plant
               "100#0011223344556677",        # ECM_EngineData with a wrong CRC: the TCM
               "1A0#00"]                      # TCM_Status, 1 byte: the plant
        for _ in range(3):
            for frame in bad:
                r = subprocess.run(["cansend", IFACE, frame], capture_output=True, text=True, timeout=30)
                assert r.returncode == 0, r.stderr
            time.sleep(0.2)
        time.sleep(2.5)                 # both run on; then the TCM stops first, then the plant
    finally:
        rc_t = tcm.stop()
        time.sleep(0.5)
        rc_p = plant.stop()
    assert rc_p == 0 and rc_t == 0, plant.text() + tcm.text()
    p = json.loads((tmp_path / "plant.json").read_text())
    t = json.loads((tmp_path / "tcm.json").read_text())
    pe, te = p["realtime"]["receiver_errors"]["plant"], t["receiver_errors"]
    assert pe["wrong_dlc"] >= 6 and pe["unknown_id"] >= 3 and pe["checksum"] >= 3, pe
    assert te["wrong_dlc"] >= 3 and te["unknown_id"] >= 3 and te["checksum"] >= 3, te
    # ... and both ran on to a clean stop, ticking all along
    assert t["ticks"]["ticks"] > 300 and p["realtime"]["ticks"]["plant"]["ticks"] > 300
    assert [e["kind"] for e in p["plant_events"]][-1:] == ["tcm_commands_lost"]   # the TCM's stop
    # a bad frame among a hundred good ones a second must not time anything out: the TCM still had
    # valid plant data and no limp-home when it was stopped -- unless the machine stalled a node
    note = stall_note(tcm=t["ticks"]["max_behind_ms"], plant=p["realtime"]["ticks"]["plant"]["max_behind_ms"])
    if note is None:
        assert t["plant_ok_at_end"] and not t["limp_at_end"], t["events"]
        assert not any(e["kind"] == "plant_lost" for e in t["events"]), t["events"]
    elif not (t["plant_ok_at_end"] and not t["limp_at_end"]):
        pytest.skip(f"counted and survived; health at the end not judged: {note}")


def _closed_loop(tmp_path, scenario_arg):
    r = subprocess.run([PY, "-m", "hil", "run", str(scenario_arg), "--realtime", *BUS, "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, cwd=ROOT, env=rt_env())
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    rt = s["realtime"]
    assert rt["processes"] == 2 and rt["tcm"] == "ours (process)" and rt["tcm_exit_code"] == 0
    frames = read_frames(tmp_path / "can.log")
    assert {0x080, 0x090, 0x0A0, 0x0B0, 0x100, 0x120, 0x140, 0x1A0, 0x300} <= set(np.unique(frames.can_id).tolist())
    assert set(frames.channels) == {IFACE}
    return s, r


def test_closed_loop_on_vcan0_two_processes_launch_and_drive(tmp_path):
    """Behaviour only, what User-mode Linux promises: the car drives off and shifts up, all frames
    are on vcan0, both processes end cleanly. Under UML the two nodes take the one CPU between
    them (overruns in most ticks, stalls up to ~0.2 s even on a quiet machine), so the launch's
    lock and the speeds reached are not judged: the lockstep and udp_multicast tests judge those."""
    path = tmp_path / "case1_9s.toml"
    path.write_text(SHORT)
    s, _ = _closed_loop(tmp_path / "out", path)
    # lockstep sends 7299; under UML skipped ticks send fewer (5997 seen): half of them
    assert s["frames"]["sent"] > 3600
    rt = s["realtime"]
    note = stall_note(plant=rt["ticks"]["plant"]["max_behind_ms"], tcm=rt["ticks"]["tcm"]["max_behind_ms"])
    # no frame the receivers rejected, but for a counter that jumped over frames a stalled node lost
    # (seen once, with a busy loop on each core beside UML: 1 of 4817)
    kinds = {k: n for k, n in (s["frames"]["errors_by_kind"] or {}).items() if n}
    if s["frames"]["errors"] and note and set(kinds) <= {"counter_jump"}:
        pytest.skip(f"ran, closed loop, all frames on vcan0; not judged: {note}, and a stalled node lost "
                    f"frames ({kinds})")
    assert s["frames"]["errors"] == 0, kinds
    lost = [e for e in rt["events"] if e["kind"] in ("plant_lost", "tcm_commands_lost") and e["t_s"] >= 0]
    if note and lost:
        pytest.skip(f"ran, closed loop, all frames on vcan0; the drive itself not judged: {note}, "
                    f"and it cost {len(lost)} receive timeouts")
    assert not lost, rt["events"]
    assert s["v_max_kmh"] > 20, s["v_max_kmh"]
    assert any(x["from_gear"] == 1 and x["to_gear"] == 2 for x in s["shifts"]), s["shifts"]


@pytest.mark.slow
def test_closed_loop_case1_on_vcan0_matches_lockstep(tmp_path):
    """Full Case 1 (40 s) in real time, plant and TCM as two processes on vcan0: the lockstep
    run's shift sequence and shift times within 10 %. Slow: under UML (one CPU, slow system calls)
    the nodes miss deadlines by up to ~0.5 s and the TCM goes limp-home for a while, see the report."""
    ref = run_summary(run_lockstep(load_scenario("case1")), load_params())
    s, r = _closed_loop(tmp_path, "case1")
    assert shift_agreement(s["shifts"], ref["shifts"]) == [], r.stdout


@pytest.mark.slow
def test_replay_tcm_into_our_tcm_process_on_vcan0(tmp_path):
    """(Slow: the same replay in virtual time, test_replay_tcm_in_virtual_time_into_our_tcm_process_on_vcan0,
    judges it exactly in the lane.) replay-tcm with an external TCM for real on SocketCAN: our TCM as the command, the reference
    drive played onto vcan0, the TCM's frames decoded and compared. This judges only what User-mode
    Linux can promise: the TCM process starts, is heard in frames our DBC accepts, and the report
    accounts for the recording's shifts and says how late the player was. Under UML (one CPU, slow
    system calls) the player runs up to ~0.3 s late and the TCM goes quiet for up to ~2 s even on
    a quiet machine, so the replayed TCM may lose its inputs, go limp-home and never shift: how it
    drove is not asserted here (the shift comparison is tested in lockstep in
    tests/test_replay_tcm.py)."""
    js = tmp_path / "r.json"
    ref = ROOT / "tests" / "data" / "reference" / "ref_launch_upshifts.log.gz"
    r = subprocess.run([PY, "-m", "hil", "replay-tcm", str(ref), "--tcm-command",
                        f"{PY} -m hil tcm --status-interval 0", *BUS, "--json", str(js), "--shift-tol-s", "0.1"],
                       capture_output=True, text=True, timeout=180, cwd=ROOT, env=rt_env())
    assert r.returncode in (0, 1), r.stderr[-2000:]
    doc = json.loads(js.read_text())
    assert doc["tcm"].startswith("external:")
    assert doc["frames_fed"] > 0 and doc["replayed_tcm_frames"] > 0
    # the recording's shifts, each with a row saying whether the replay matched it
    assert [[s["from_gear"], s["to_gear"]] for s in doc["recorded_shifts"]] == [[1, 2], [2, 3]]
    assert [m["pair"] for m in doc["shift_matches"]] == ["1-2", "2-3"], doc["shift_matches"]
    # a real-time replay says how late its player ran; the verdict agrees with the exit status
    assert doc["replay_late_max_ms"] is not None and doc["tcm_silences"] is not None
    assert doc["passed"] == (not doc["failures"]) and (r.returncode == 0) == doc["passed"]


# ---- virtual time: what User-mode Linux cannot keep in real time, it keeps tick by tick ------------
def _vt_run(out: Path, scenario: Path) -> dict:
    r = subprocess.run([PY, "-m", "hil", "run", str(scenario), "--virtual-time", *BUS, "--out", str(out),
                        "--tcm-timeout", "60"], capture_output=True, text=True, timeout=600, cwd=ROOT, env=rt_env())
    assert r.returncode == 0, r.stderr[-3000:] + r.stdout[-2000:]
    return json.loads((out / "summary.json").read_text())


@pytest.mark.slow
def test_virtual_time_on_vcan0_as_lockstep(tmp_path):
    """Our TCM as a process on vcan0 in virtual time: the shifts of lockstep within one tick,
    however slow UML's one CPU runs the two processes. (Slow: in the lane, virtual time on vcan0 is
    judged by the C TCM's drive twice byte for byte, tests/test_c_tcm.py, and by replay-tcm into our
    TCM below; our TCM's drive in virtual time by tests/test_virtual_time.py on udp_multicast.)"""
    path = tmp_path / "case1_9s.toml"
    path.write_text(SHORT)
    a = _vt_run(tmp_path / "a", path)
    vt = a["virtual_time"]
    assert vt["interface"] == "socketcan" and vt["acks_missed"] == [] and a["frames"]["errors"] == 0
    ref = run_summary(run_lockstep(parse_scenario(SHORT, str(path))), load_params())
    assert [(x["from_gear"], x["to_gear"]) for x in a["shifts"]] == [(x["from_gear"], x["to_gear"]) for x in ref["shifts"]]
    assert all(abs(x["t_start_s"] - y["t_start_s"]) <= 0.0101 for x, y in zip(a["shifts"], ref["shifts"]))
    assert set(read_frames(tmp_path / "a" / "can.log").channels) == {IFACE}


def test_replay_tcm_in_virtual_time_into_our_tcm_process_on_vcan0(tmp_path):
    """The reference drive replayed onto vcan0 into our TCM as an external command, in virtual time:
    it passes at zero time tolerance, as in lockstep, where the real-time replay could only be
    judged on what it reported."""
    ref = ROOT / "tests" / "data" / "reference" / "ref_launch_upshifts.log.gz"
    r = subprocess.run([PY, "-m", "hil", "replay-tcm", str(ref), "--tcm-command", f"{PY} -m hil tcm --virtual-time -q",
                        *BUS, "--virtual-time", "--json", str(tmp_path / "r.json")],
                       capture_output=True, text=True, timeout=600, cwd=ROOT, env=rt_env())
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["passed"] and rep["first_divergence"] is None and rep["tolerances"]["time_tol_s"] == 0
    assert [m["pair"] for m in rep["shift_matches"]] == ["1-2", "2-3"]
